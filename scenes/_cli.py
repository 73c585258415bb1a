"""Subcommands contributed by the ``scenes`` package (see ``trunkslam.cli``)."""

from __future__ import annotations

__all__ = ["register"]


def register(subparsers) -> None:
    """Add this package's subcommands to the ``trunkslam`` parser."""
