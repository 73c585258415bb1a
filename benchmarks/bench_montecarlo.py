"""2-D Monte Carlo of the SLAM back ends, no rendering.

A random forest of 50 trees in 60 x 60 m, a circular loop of 120 m in 400 steps, a forward camera with a
60 degree field of view and 20 m range, odometry noise 2 % of distance and 1 degree per metre, bearing
sigma 0.5 degree, 10 % of detections missed, 20 % spurious ones added.

Per seed: the limit (batch LM over all bearings with the true association and no spurious detections,
started at the truth), gtsam and the EKF with their own association, the EKF with known association
(for the pose NEES), and odometry alone.

    .venv/bin/python benchmarks/bench_montecarlo.py --seeds 100:150

Config names (``--configs``): back end and association mode, ``gtsam/auto``, ``ekf/auto``, ``ekf/known`` (the
default set) or ``gtsam/known``, each with the default settings of a bearing-only stream.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gtsam                                                    # noqa: E402
from gtsam.symbol_shorthand import L, X                         # noqa: E402
from scipy.stats import chi2                                    # noqa: E402

from slam import (AssociationParams, SlamParams, make_backend, simulate_world, World2DParams,  # noqa: E402
                  ate_rmse, dead_reckoning, pose_nees)


def limit_ate(w) -> float:
    """Batch optimum with perfect association and no spurious detections, started at the truth."""
    p = w.params
    sb = math.radians(p.bearing_sigma_deg)
    graph = gtsam.NonlinearFactorGraph()
    init = gtsam.Values()
    PRIOR_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-4]))
    BEARING_NOISE = gtsam.noiseModel.Isotropic.Sigma(1, sb)
    graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*w.poses[0]), PRIOR_NOISE))
    for k, u in enumerate(w.odometry):
        d = math.hypot(u[0], u[1])
        s_xy = p.odometry_translation_fraction * d + 1e-3
        s_th = math.radians(p.odometry_rotation_deg_per_m) * d + 1e-4
        ODOMETRY_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.array([s_xy, s_xy, s_th]))
        graph.add(gtsam.BetweenFactorPose2(X(k), X(k + 1), gtsam.Pose2(*u), ODOMETRY_NOISE))
    for k, pose in enumerate(w.poses):
        init.insert(X(k), gtsam.Pose2(*pose))
    sightings = {}
    for k, frame in enumerate(w.frames):
        for o in frame:
            if o.landmark_id is not None:
                sightings.setdefault(o.landmark_id, []).append((k, o))
    for j, obs in sightings.items():
        phi = [math.atan2(w.trees[j][1] - w.poses[k][1], w.trees[j][0] - w.poses[k][0]) for k, _ in obs]
        spread = np.ptp(np.unwrap(phi)) if len(phi) > 1 else 0.0
        if len(obs) < 2 or math.degrees(spread) < 2.0:
            continue                                            # not determined by bearings alone
        init.insert(L(j), gtsam.Point2(*w.trees[j]))
        for k, o in obs:
            graph.add(gtsam.BearingFactor2D(X(k), L(j), gtsam.Rot2(o.bearing), BEARING_NOISE))
    res = gtsam.LevenbergMarquardtOptimizer(graph, init, gtsam.LevenbergMarquardtParams()).optimize()
    est = np.array([[res.atPose2(X(k)).x(), res.atPose2(X(k)).y(), res.atPose2(X(k)).theta()]
                    for k in range(len(w.poses))])
    return ate_rmse(est, w.poses)


def run_backend(w, name, mode):
    """One back end over world ``w`` with the default settings of that association mode. Returns ATE, NEES,
    s, landmarks."""
    known = mode == "known"
    ap = AssociationParams(mode=mode, max_range_m=w.params.max_range_m)
    b = make_backend(name, SlamParams.bearing_only(ap, initial_pose=tuple(w.poses[0])))
    frame = lambda k: w.observations(k, known, keep_spurious=not known)
    t0 = time.perf_counter()
    b.update(frame(0))
    for k, u in enumerate(w.odometry):
        b.predict(u)
        b.update(frame(k + 1))
    b.finalize()
    est = b.estimate(pose_covariances=(name == "ekf"))
    dt = time.perf_counter() - t0
    nees = float(np.mean(pose_nees(est.poses, est.pose_covariances, w.poses))) if name == "ekf" else math.nan
    return ate_rmse(est.poses, w.poses), nees, dt, len(est.landmarks)


def _config(c: str):
    """(back end, association mode) of a config name such as "gtsam/auto"."""
    parts = c.split("/")
    if len(parts) != 2 or parts[0] not in ("gtsam", "ekf") or parts[1] not in ("auto", "known"):
        raise ValueError(f"--configs: expected back end/association, e.g. gtsam/auto or ekf/known, got {c!r}")
    return parts[0], parts[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="100:150", help="a:b (half-open range of seeds)")
    ap.add_argument("--json", help="write per-seed results here")
    ap.add_argument("--configs", nargs="*", default=["gtsam/auto", "ekf/auto", "ekf/known"],
                    help="back end/association pairs: gtsam or ekf, auto (own association) or known "
                         "(default: gtsam/auto ekf/auto ekf/known)")
    a = ap.parse_args(argv)
    configs = {c: _config(c) for c in a.configs}          # checked before any run
    s0, s1 = (int(v) for v in a.seeds.split(":"))
    rows = []
    for seed in range(s0, s1):
        w = simulate_world(seed, World2DParams())
        r = {"seed": seed, "odometry": ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses),
             "limit": limit_ate(w)}
        for c, (name, mode) in configs.items():
            key = c.replace("/", "_")
            ate, nees, dt, nl = run_backend(w, name, mode)
            r[key] = ate
            r[f"{key}_s"] = dt
            r[f"{key}_landmarks"] = nl
            if name == "ekf" and mode == "known":
                r[f"nees_{key}"] = nees
        rows.append(r)
        parts = "  ".join(f"{c} {r[c.replace('/', '_')]:.2f}" for c in a.configs)
        nees = "".join(f"  NEES({k[5:]}) {v:.2f}" for k, v in r.items() if k.startswith("nees_"))
        print(f"seed {seed}: odo {r['odometry']:.2f}  limit {r['limit']:.2f}  {parts}{nees}", flush=True)
    n = len(rows)
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "seed"}
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0] if k != "seed"}
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n
    print(f"\n{n} seeds {s0}..{s1 - 1}; mean (median) ATE, m: odometry {mean['odometry']:.3f} "
          f"({med['odometry']:.3f}), limit {mean['limit']:.3f} ({med['limit']:.3f})")
    for c in a.configs:
        k = c.replace("/", "_")
        print(f"  {c}: {mean[k]:.3f} ({med[k]:.3f}) = {mean[k] / mean['limit']:.2f}x the limit; "
              f"below odometry on {sum(r[k] < r['odometry'] for r in rows)} of {n} seeds; "
              f"median runtime {med[k + '_s']:.2f} s")
    for k in (k for k in mean if k.startswith("nees_")):
        print(f"{k[5:]} pose NEES: mean {mean[k]:.2f}, median "
              f"{med[k]:.2f}; 95 % bounds for the mean of {n} runs x 3 dof (each run's "
              f"time-averaged NEES taken as one chi2(3) draw): [{lo:.2f}, {hi:.2f}]")
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "mean": mean, "median": med}, indent=1))


if __name__ == "__main__":
    main()
