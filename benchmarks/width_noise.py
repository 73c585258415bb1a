"""Measure the noise of a detected trunk's angular width against its tree's true diameter.

For cached edgeflow detections of rendered runs (the closed loop's cache, ``OUT/detections/``), each detection
the evaluation protocol assigns to a tree (``landmarks.evaluate_frame``) is one sighting: its angular width
alpha as the closed loop computes it (:func:`trunkslam._map_resolve.base_width_px` at the base, through
``slam.observations_from_pixels``; detections cut by the image border dropped, as the loop does), the tree's
true range d (the label's, to the axis at the ground) and true diameter D = 2 radius (trees.csv). Printed: the
quantiles and the robust spread (1.4826 MAD) and standard deviation of e = ln(alpha d / D), overall and by range
bin, and the lag-1 correlation of e between consecutive frames of one tree (persistence of a track's width
error), which the 2-D Monte Carlo's width model (``World2DParams.width_sigma_log``, ``width_rho``) takes.

    .venv/bin/python benchmarks/width_noise.py RUN_DIR:DET_DIR [RUN_DIR:DET_DIR ...] --json out.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _cache_pairs import run_detection_pairs  # noqa: E402


def measure(run_dir: Path, det_dir: Path):
    """(tree id, frame, range d, e = ln(alpha d / D), salient) per assigned detection of one run."""
    from tqdm import tqdm

    from landmarks import read_detections
    from landmarks._evaluate import evaluate_frame
    from sim import read_run
    from slam import ObservationParams, observations_from_pixels
    from trunkslam._closed_loop import cut_by_border
    from trunkslam._map_resolve import base_width_px

    run = read_run(run_dir)
    radius = {t.tree_id: t.radius for t in run.trees if t.kind == "tree"}
    obs_p = ObservationParams(use_range=False)
    rows = []
    for i in tqdm(range(run.n_frames), desc=run_dir.name, unit="frame", leave=False):
        _, dets = read_detections(det_dir / f"{i:06d}.json")
        if not dets:
            continue
        res = evaluate_frame(dets, run.mask(i), run.labels(i))
        info = {int(t["tree_id"]): t for t in run.labels(i)["trunks"]}
        for d, tid in enumerate(res.assigned):
            if tid is None or int(tid) < 0 or int(tid) not in radius or int(tid) not in info:
                continue
            t = dets[d]
            if cut_by_border(t, int(run.camera.width)):
                continue
            o = observations_from_pixels(np.asarray(t.base, float)[None], run.camera, obs_p,
                                         widths_px=[base_width_px(t)])[0]
            if o.angular_width is None:
                continue
            dist = float(info[int(tid)]["range"])
            rows.append((int(tid), i, dist, math.log(o.angular_width * dist / (2.0 * radius[int(tid)])),
                         bool(info[int(tid)].get("salient"))))
    return rows


def lag1(rows) -> tuple[float, int]:
    """Correlation of e between the same tree's sightings in consecutive frames, and the pairs counted."""
    by = {(r[0], r[1]): r[3] for r in rows}
    pairs = [(e, by[(t, k + 1)]) for (t, k), e in by.items() if (t, k + 1) in by]
    if len(pairs) < 3:
        return math.nan, len(pairs)
    a = np.array(pairs)
    return float(np.corrcoef(a[:, 0], a[:, 1])[0, 1]), len(pairs)


def summary(e) -> dict:
    e = np.asarray(e, float)
    q = np.quantile(e, [0.05, 0.25, 0.5, 0.75, 0.95]) if len(e) else [math.nan] * 5
    return {"n": int(len(e)), "median": float(q[2]), "q05": float(q[0]), "q25": float(q[1]), "q75": float(q[3]),
            "q95": float(q[4]), "std": float(np.std(e)) if len(e) else math.nan,
            "mad_sigma": float(1.4826 * np.median(np.abs(e - q[2]))) if len(e) else math.nan}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", help="RUN_DIR:DET_DIR, a run directory and its cached detections "
                                             "(OUT/detections/NAME/detections)")
    ap.add_argument("--json", help="write the summary here")
    a = ap.parse_args(argv)
    pairs = run_detection_pairs(a.pairs)
    rows = []
    for n, (run_dir, det_dir) in enumerate(pairs):
        rows += [(1000 * n + t, k, d, e, s) for t, k, d, e, s in measure(run_dir, det_dir)]
    e = np.array([r[3] for r in rows])
    dist = np.array([r[2] for r in rows])
    out = {"all": summary(e), "salient": summary([r[3] for r in rows if r[4]]), "by_range": {}}
    for lo, hi in ((0, 4), (4, 8), (8, 12), (12, 16), (16, 20), (20, 45)):
        out["by_range"][f"{lo}-{hi}"] = summary(e[(dist >= lo) & (dist < hi)])
    rho, n_pairs = lag1(rows)
    sal = [r for r in rows if r[4]]
    rho_s, _ = lag1(sal)
    # the error's persistence within a track: the spread of each tree's mean error against the spread around it
    per_tree = {}
    for r in sal:
        per_tree.setdefault(r[0], []).append(r[3])
    means = np.array([np.mean(v) for v in per_tree.values() if len(v) >= 5])
    within = np.concatenate([np.asarray(v) - np.mean(v) for v in per_tree.values() if len(v) >= 5])
    out.update({"lag1_rho": rho, "lag1_pairs": n_pairs, "lag1_rho_salient": rho_s,
                "tree_mean_std": float(np.std(means)), "within_tree_std": float(np.std(within)),
                "trees": int(len(means))})
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
