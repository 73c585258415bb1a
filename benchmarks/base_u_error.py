"""The base's u error of cached detections against the true base, on simulator runs.

For every detection that the evaluation protocol of docs/formats.md assigns to a labelled trunk
(``landmarks.evaluate_frame``), du = u of its base minus u of the labelled base (``base_uv``, the trunk's
axis at the ground), split into trunks cut by the image border (``trunkslam._closed_loop.cut_by_border``:
the border column stands in for a side) and the others, and those binned by range and by image width.
Also how the error carries over from one frame to the next within one tree's sightings: the lag-1
correlation of du, and the share of its variance that is a constant per tree (each tree's mean du).
The bearing of a base follows its u, so this is the error the back ends' bearings see.

Usage (one RUN:DETECTIONS pair per run; DETECTIONS is a loop cache's ``detections/`` folder)::

    .venv/bin/python benchmarks/base_u_error.py \\
        runs/park_s1_600f_640x480:cache/park_s1_600f_edgeflow/detections [...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _cache_pairs import run_detection_pairs  # noqa: E402

RANGE_BINS_M = (0.0, 8.0, 12.0, 16.0, 20.0, 30.0, 60.0)
WIDTH_BINS_PX = (0.0, 10.0, 15.0, 25.0, 40.0, 1000.0)


def measure(run_dir: Path, det_dir: Path, run_index: int) -> dict:
    """One row per assigned detection: run, frame, tree, range_m, width_px, border, du, dv."""
    from landmarks._evaluate import evaluate_frame
    from landmarks._io import read_detections
    from sim import read_run
    from trunkslam._closed_loop import cut_by_border

    run = read_run(run_dir)
    rows = {k: [] for k in ("run", "frame", "tree", "range_m", "width_px", "border", "du", "dv")}
    for i in range(run.n_frames):
        _, dets = read_detections(det_dir / f"{i:06d}.json")
        labels = run.labels(i)
        res = evaluate_frame(dets, run.mask(i), labels)
        info = {int(t["tree_id"]): t for t in labels["trunks"]}
        for j, tid in enumerate(res.assigned):
            t = info.get(int(tid)) if tid is not None and int(tid) >= 0 else None
            if t is None or t.get("base_uv") is None:
                continue
            for k, v in zip(rows, (run_index, i, int(tid), float(t["range"]), float(t["width_px"]),
                                   cut_by_border(dets[j], int(run.camera.width)),
                                   dets[j].base[0] - t["base_uv"][0], dets[j].base[1] - t["base_uv"][1])):
                rows[k].append(v)
    return {k: np.asarray(v) for k, v in rows.items()}


def summary(du: np.ndarray) -> str:
    a = np.abs(du)
    if not a.size:
        return "| 0 | | | | | | |"
    q50, q90, q99 = np.percentile(a, [50, 90, 99])
    return (f"| {a.size} | {du.mean():+.2f} | {np.sqrt(np.mean(du ** 2)):.2f} | {q50:.2f} | {q90:.2f} | {q99:.2f} "
            f"| {100 * np.mean(a > 3):.1f} |")


def carry_over(d: dict, sel: np.ndarray) -> tuple[int, float, float]:
    """(consecutive pairs, lag-1 correlation of du, share of du's variance that is each tree's mean)."""
    key = d["run"] * 100000 + d["tree"]
    o = np.lexsort((d["frame"], key))
    k, f, x, m = key[o], d["frame"][o], d["du"][o], sel[o]
    pair = (k[1:] == k[:-1]) & (f[1:] == f[:-1] + 1) & m[1:] & m[:-1]
    means = {kk: x[m & (k == kk)].mean() for kk in np.unique(k[m])}
    track_mean = np.array([means[kk] for kk in k[m]])
    return int(pair.sum()), float(np.corrcoef(x[:-1][pair], x[1:][pair])[0, 1]), float(np.var(track_mean) / np.var(x[m]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", help="RUN_DIR:DETECTIONS_DIR, one per run (a loop cache's detections/)")
    args = ap.parse_args(argv)
    pairs = run_detection_pairs(args.pairs)
    parts = [measure(r, d, i) for i, (r, d) in enumerate(pairs)]
    d = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    border = d["border"].astype(bool)
    head = "| {} | n | mean du px | rms px | \\|du\\| q50 | q90 | q99 | % over 3 px |\n|---|---|---|---|---|---|---|---|"
    print(head.format("detections"))
    print("| all " + summary(d["du"]))
    print("| cut by the border " + summary(d["du"][border]))
    print("| the others " + summary(d["du"][~border]))
    print("| the others, \\|dv\\| >= 3 px " + summary(d["du"][~border & (np.abs(d["dv"]) >= 3)]))
    for key, edges, unit in (("range_m", RANGE_BINS_M, "range m"), ("width_px", WIDTH_BINS_PX, "width px")):
        print("\n" + head.format(f"{unit} (not cut by the border)"))
        for lo, hi in zip(edges[:-1], edges[1:]):
            s = ~border & (d[key] >= lo) & (d[key] < hi)
            print(f"| {lo:g}-{hi:g} " + summary(d["du"][s]))
    n, r, share = carry_over(d, ~border)
    print(f"\nnot cut by the border: {n} consecutive-frame pairs, lag-1 correlation of du {r:.2f}, "
          f"share of du's variance that is each tree's mean {share:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
