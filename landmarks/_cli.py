"""Subcommands contributed by the ``landmarks`` package (see ``trunkslam.cli``)."""

from __future__ import annotations

__all__ = ["register"]


def register(subparsers) -> None:
    """Add this package's subcommands (train-color; detect, eval-detector) to the parser."""
    from landmarks import _cli_color, _cli_detect

    _cli_color.register(subparsers)
    _cli_detect.register(subparsers)
