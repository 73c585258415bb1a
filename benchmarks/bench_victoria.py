"""Victoria Park benchmark of the SLAM back ends.

Runs ``trunkslam victoria`` configurations in this process and prints one table: runtime (median of
``--repeats``), ms per step, gtsam graph error against the reference (iSAM2 + batch LM over the whole
file, cached in ~/.cache/trunkslam), ATE against the reference trajectory and, for auto association,
the number of trees merged or split.

    .venv/bin/python benchmarks/bench_victoria.py                 # all configurations
    .venv/bin/python benchmarks/bench_victoria.py --only gtsam/known --repeats 3
    .venv/bin/python benchmarks/bench_victoria.py --consistency --only gtsam/auto gtsam/auto/odo1

Config parts: ``/lc`` loop closure, ``/bearing-only``, ``/odoK`` the
odometry covariances times K (default: ``slam.datasets.victoria_odometry_cov_scale``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from slam import SlamParams                                      # noqa: E402
from slam._metrics import ate_rmse                              # noqa: E402
from slam.datasets import (association_score, graph_error, load_victoria, odometry_consistency,  # noqa: E402
                           reference_solution, run_victoria)

CONFIGS = ("gtsam/known", "ekf/known", "gtsam/auto", "ekf/auto", "gtsam/known/bearing-only", "gtsam/auto/lc")
# "/lc": loop closure by map registration (SlamParams.victoria_park(loop_closure=True), slam._params.VICTORIA_LOOP_CLOSURE)


def run_one(data, ref, config, repeats):
    parts = config.split("/")
    backend, association = parts[0], parts[1]
    bearing_only = "bearing-only" in parts
    params = None
    scale = None                 # "/odoK": the file's odometry covariances times K instead of the default
    for part in parts[2:]:
        if part.startswith("odo"):
            scale = float(part[3:])
    if "lc" in parts:
        params = SlamParams.victoria_park(association, bearing_only, loop_closure=True)
    times, r = [], None
    for _ in range(repeats):
        r = run_victoria(data, backend, association, bearing_only, params=params,
                         odometry_cov_scale=scale)   # None: the CLI's default (victoria_odometry_cov_scale)
        times.append(r["runtime_s"])
    est = r["estimate"]
    merged = getattr(r["backend"], "merged", None)
    row = {"config": config, "runtime_s_median": float(np.median(times)), "runtimes_s": times,
           "ms_per_step": 1000 * float(np.median(times)) / len(data.file_pose_ids),
           "landmarks": len(est.landmarks), "ate_vs_reference_m": ate_rmse(est.poses, ref[0]),
           "odometry_cov_scale": r["odometry_cov_scale"]}
    if merged is not None and "lc" in parts:
        row["loop_closure_merges"] = len(merged)
    if association == "known":
        by_file = {j: xy for j, (xy, _) in est.landmarks.items()}
    else:
        s = association_score(r["file_ids"], r["assignments"])
        by_file = {}
        for lid, fid in s.pop("majority").items():
            by_file.setdefault(fid, est.landmarks[lid][0])
        row["association"] = s
    err = graph_error(data, est.poses, by_file)
    row.update({"graph_error": err, "graph_error_ratio": err / ref[2]})
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=list(CONFIGS[:-1]),
                    help=f"configurations among {CONFIGS} (default: all but the last); parts combine "
                         f"(gtsam/auto/lc/odo30)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--consistency", action="store_true",
                    help="first print how well the file's odometry covariances predict the drift over N "
                         "steps against the reference (slam.datasets.odometry_consistency)")
    a = ap.parse_args(argv)
    data = load_victoria()
    t0 = time.perf_counter()
    ref = reference_solution(data, progress=True)
    print(f"reference: graph error {ref[2]:.1f} after batch LM ({ref[3]:.1f} after iSAM2 alone); "
          f"{time.perf_counter() - t0:.1f} s (cached after the first run)")
    if a.consistency:
        print("odometry drift over N steps against the reference, chi2 / dof (1 = consistent):")
        for N, (n, mean, med) in odometry_consistency(data.odometry, data.odometry_cov, ref[0]).items():
            print(f"  N = {N:5d}: {n:5d} windows, mean {mean:8.2f}, median {med:8.2f}")
    rows = []
    for c in a.only:
        row = run_one(data, ref, c, a.repeats)
        rows.append(row)
        extra = ""
        if "association" in row:
            s = row["association"]
            extra = (f"  merged {s['merged_trees']} split {s['split_trees']} (bad {s['bad_trees']} of "
                     f"{len(data.landmark_ids)}), {s['unassigned_observations']} obs unassigned")
            if "loop_closure_merges" in row:
                extra += f", {row['loop_closure_merges']} loop-closure merges"
        print(f"{c:28s} {row['runtime_s_median']:6.1f} s {row['ms_per_step']:5.2f} ms/step  error "
              f"{row['graph_error']:.4g} (x{row['graph_error_ratio']:.4f})  ATE {row['ate_vs_reference_m']:.3f} m  "
              f"{row['landmarks']} landmarks{extra}", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
