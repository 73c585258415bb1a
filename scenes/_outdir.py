"""The check every command makes of its output folder before it starts any work.

It lives in ``scenes``, the one package that ``sim``, ``landmarks``, ``slam`` and ``trunkslam`` may all
import, so that each command line refuses a bad output folder with the same sentence.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

__all__ = ["check_output_dir"]


def check_output_dir(path, option: str = "--out", *, refuse_run_dir: bool = True) -> Path:
    """Create the output folder ``path`` if needed and make sure files can be written into it.

    Parameters
    ----------
    path : str or Path
        The folder a command writes its outputs into (created with its parents when missing).
    option : str
        The name the user gave the folder by (a command-line option or a parameter), used in the
        messages.
    refuse_run_dir : bool
        Refuse a folder holding ``run.json``: a simulator run directory (docs/formats.md), whose files the
        outputs would be mixed with.

    Returns
    -------
    Path
        ``path``, now an existing writable folder.

    Raises
    ------
    ValueError
        ``path`` is a file; it holds ``run.json`` (with ``refuse_run_dir``); or it cannot be created or
        written (a file on the way, a read-only file system, no permission). The message names the
        option, the path, what is wrong and the fix.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{option}: {out} is a file, not a folder; give the path of a folder (it is created "
                         f"if missing)")
    if refuse_run_dir and (out / "run.json").is_file():
        raise ValueError(f"{option}: {out} is a simulator run directory (it holds run.json); the outputs "
                         f"would be mixed with the run's files: choose another folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):       # a probe file, removed on close
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ValueError(f"{option}: cannot create or write the folder {out} ({reason}); choose a folder "
                         f"you can write to") from None
    return out
