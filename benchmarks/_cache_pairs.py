"""The ``RUN:DETECTIONS`` arguments of the benchmarks that read a closed loop's cached detections."""
from __future__ import annotations

from pathlib import Path


def run_detection_pairs(specs) -> list[tuple[Path, Path]]:
    """Parse ``RUN:DETECTIONS`` arguments into (run directory, detections directory) pairs.

    Parameters
    ----------
    specs : iterable of str
        Each a run directory (holding ``run.json``) and the folder of its cached detection files, joined
        by a colon.

    Returns
    -------
    list of (Path, Path)

    Raises
    ------
    SystemExit
        Naming the first argument that has no colon, whose run has no ``run.json`` or whose detections
        folder does not exist.
    """
    pairs = []
    for p in specs:
        run_dir, sep, det_dir = p.partition(":")
        if not sep or not (Path(run_dir) / "run.json").exists() or not Path(det_dir).is_dir():
            raise SystemExit(f"pair {p!r}: expected RUN:DETECTIONS, a run directory with run.json and an "
                             f"existing folder of its detection files")
        pairs.append((Path(run_dir), Path(det_dir)))
    return pairs
