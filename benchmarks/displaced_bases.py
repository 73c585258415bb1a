"""What covers the foot of the detected bases whose flat-ground range is far off, on simulator runs.

For every detection that the evaluation protocol of docs/formats.md assigns to a labelled trunk
(``landmarks.evaluate_frame``), off the image border (``trunkslam._closed_loop.cut_by_border``), whose tree is
within ``--max-range`` metres: its flat-ground range (the run's camera, ``ground_point`` of the base) against
the tree's true range. Those more than ``--off`` (a fraction) off are classed by the run's mask over the
detection's columns (its width at the base, centred on its base u) and the rows between its base and the true
foot (``base_uv``'s row):

    below the foot     the base lies below the true foot
    nearer trunk       at least 30 % of those pixels belong to a tree nearer than this one
    own trunk          at least half of them are this tree's own mask (the sides stopped on bark)
    not a tree         at least half of them are no tree's (a bush, a rock, the ground)
    mixed              the rest

The unassigned detections (false alarms) whose flat-ground range is within ``--max-range`` are counted too.

Usage (one RUN:DETECTIONS pair per run; DETECTIONS is a loop cache's ``detections/`` folder)::

    .venv/bin/python benchmarks/displaced_bases.py --step 5 \\
        runs/forest_s2_640f_640x480:cache/forest_s2_640f_edgeflow/detections [...]
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _cache_pairs import run_detection_pairs  # noqa: E402

CLASSES = ("below the foot", "nearer trunk", "own trunk", "not a tree", "mixed")


def classify(mask: np.ndarray, own: int, ranges: dict, u: float, v: float, width: float, foot_v: float,
             range_m: float) -> str:
    """The class of one displaced base (see the module's text); ``mask`` holds tree id + 1, 0 for no tree,
    ``ranges`` the true range of each mask value in the frame."""
    if v > foot_v:
        return CLASSES[0]
    H, W = mask.shape
    r0, r1 = int(round(v)) + 1, int(round(min(foot_v, H - 1)))
    hw = max(width / 2, 1.0)
    c0, c1 = int(max(0, np.floor(u - hw))), int(min(W - 1, np.ceil(u + hw)))
    band = mask[min(r0, r1):max(r0, r1) + 1, c0:c1 + 1].ravel()
    if band.size == 0:
        return CLASSES[4]
    other = band[(band > 0) & (band != own)]
    nearer = sum(1 for x in other if ranges.get(int(x), np.inf) < range_m) / band.size
    if nearer >= 0.3:
        return CLASSES[1]
    if np.mean(band == own) >= 0.5:
        return CLASSES[2]
    if np.mean(band == 0) >= 0.5:
        return CLASSES[3]
    return CLASSES[4]


def measure(run_dir: Path, det_dir: Path, step: int, max_range: float, off: float) -> dict:
    """Counts for one run: matched (within range), displaced, each class, false alarms within range."""
    from landmarks._evaluate import evaluate_frame
    from landmarks._io import read_detections
    from sim import read_run
    from trunkslam._closed_loop import cut_by_border

    run = read_run(run_dir)
    out = Counter()
    for i in range(0, run.n_frames, step):
        _, dets = read_detections(det_dir / f"{i:06d}.json")
        if not dets:
            continue
        mask, labels = run.mask(i), run.labels(i)
        info = {int(t["tree_id"]): t for t in labels["trunks"]}
        ranges = {k + 1: float(t["range"]) for k, t in info.items()}
        res = evaluate_frame(dets, mask, labels)
        r_det = np.linalg.norm(run.camera.ground_point(np.array([d.base for d in dets], dtype=float)), axis=1)
        for j, d in enumerate(dets):
            if cut_by_border(d, mask.shape[1]):
                continue
            tid = res.assigned[j]
            lab = info.get(int(tid)) if tid is not None and int(tid) >= 0 else None
            if lab is None:
                out["false alarms"] += int(r_det[j] <= max_range)
                continue
            if lab.get("base_uv") is None or lab["range"] > max_range:
                continue
            out["matched"] += 1
            if abs(r_det[j] / lab["range"] - 1) > off:
                out["displaced"] += 1
                out[classify(mask, int(tid) + 1, ranges, *d.base, d.width, lab["base_uv"][1], lab["range"])] += 1
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", help="RUN:DETECTIONS (a run directory and its cached detections)")
    ap.add_argument("--step", type=int, default=5, help="every STEP-th frame (default 5)")
    ap.add_argument("--max-range", type=float, default=20.0, help="trees (and false alarms) within this, metres")
    ap.add_argument("--off", type=float, default=0.2, help="a range more than this fraction off is displaced")
    a = ap.parse_args(argv)
    if a.step < 1 or not a.max_range > 0 or not a.off > 0:
        raise SystemExit(f"--step {a.step}, --max-range {a.max_range}, --off {a.off}: expected positive numbers")
    pairs = run_detection_pairs(a.pairs)
    total = Counter()
    cols = ("matched", "displaced", *CLASSES, "false alarms")
    print("| run | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for run_dir, det_dir in pairs:
        c = measure(run_dir, det_dir, a.step, a.max_range, a.off)
        total.update(c)
        print(f"| {run_dir.name} | " + " | ".join(str(c[k]) for k in cols) + " |", flush=True)
    print("| all | " + " | ".join(str(total[k]) for k in cols) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
