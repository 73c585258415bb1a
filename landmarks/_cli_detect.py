"""Subcommands of the ``landmarks`` package (registered from ``landmarks._cli``)."""

from __future__ import annotations

__all__ = ["register"]


def register(subparsers) -> None:
    """Add subcommands to the ``trunkslam`` parser."""
