"""Subcommands contributed by the ``sim`` package (see ``trunkslam.cli``)."""

from __future__ import annotations

__all__ = ["register"]


def register(subparsers) -> None:
    """Add this package's subcommands to the ``trunkslam`` parser."""
    p = subparsers.add_parser(
        "simulate", help="render a traversal of a scene into a run directory",
        description="Render a traversal of a built-in scene (see `trunkslam scenes`) or a TOML spec "
                    "into a run directory (docs/formats.md).")
    p.add_argument("--scene", required=True, help="built-in scene name or path of a .toml spec")
    p.add_argument("--out", required=True, help="run directory to create (must not exist or be empty)")
    p.add_argument("--frames", type=int, default=None, help="number of frames (default: the spec's)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the spec's)")
    p.add_argument("--size", default=None, help="image size WIDTHxHEIGHT (default: the spec's, 640x480)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args) -> int:
    import sys

    from sim._simulate import simulate

    out = simulate(args.scene, args.out, frames=args.frames, size=args.size, seed=args.seed,
                   force=args.force, progress=not args.no_progress)
    print(f"wrote {out}", file=sys.stderr)
    return 0
