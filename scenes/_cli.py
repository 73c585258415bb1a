"""Subcommands contributed by the ``scenes`` package (see ``trunkslam.cli``)."""

from __future__ import annotations

__all__ = ["register"]


def register(subparsers) -> None:
    """Add this package's subcommands to the ``trunkslam`` parser."""
    p = subparsers.add_parser("scenes", help="list the built-in scenes, one line each",
                              description="List the built-in scenes with a one-line description.")
    p.set_defaults(func=_cmd_scenes)


def _cmd_scenes(args) -> int:
    from scenes import describe_scene, list_scenes

    names = list_scenes()
    w = max(len(n) for n in names)
    for n in names:
        print(f"{n:<{w}}  {describe_scene(n)}")
    return 0
