"""The ``trunkslam`` command: one entry point, one subcommand per job.

Each package contributes its subcommands through a private ``_cli`` module with a
``register(subparsers)`` function; handlers take the parsed ``argparse.Namespace`` and return an
exit code. Library code raises; this module turns exceptions into a one-line message on stderr and a
non-zero exit status.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from trunkslam import __version__

__all__ = ["build_parser", "main"]

# Packages that contribute subcommands, in the order they appear in ``trunkslam --help``.
_COMMAND_MODULES = ("scenes._cli", "sim._cli", "landmarks._cli", "slam._cli", "trunkslam._eval_cli", "trunkslam._loop_cli",
                    "trunkslam._recorded_cli")


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser with every package's subcommands registered."""
    parser = argparse.ArgumentParser(
        prog="trunkslam",
        description="Tree trunks as robot landmarks: simulate forests, detect trunks, run SLAM.",
    )
    parser.add_argument("--version", action="version", version=f"trunkslam {__version__}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except KeyboardInterrupt:
        print(f"trunkslam {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, TypeError, KeyError, OSError, RuntimeError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"trunkslam {args.command}: error: {msg}", file=sys.stderr)
        return 2
    return int(status or 0)
