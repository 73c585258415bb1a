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

**The measured detector's errors** (``--detector-model FILE``, a ``trunkslam-detector-errors/1`` model fitted by
``benchmarks/fit_error_model.py``): the same worlds, but each frame's detections are drawn by the measured
oracle (:class:`trunkslam.MeasuredOracle`: misses, base errors with their heavy tail and persistence, false
alarms that recur on the ground, splits, merges) and turned into bearings (and, with ``--ranges``, flat-ground
ranges) through a camera, as the closed loop does (:func:`measured_world`). The limit stays that of the world's
own clean bearings; with ``--ranges`` the back ends take their range-bearing settings (``SlamParams.ranged``).
Without a model, ``--ranges`` gives the world's own detections a range of sigma 10 % of the range
(:func:`ranged_world`).

    .venv/bin/python benchmarks/bench_montecarlo.py --seeds 100:150 --detector-model park_error_model.json --ranges

**Trunk widths** (``--widths``): the same worlds (the same bearings, misses and false alarms), each tree given a
trunk radius of 0.15-0.35 m and each sighting an angular width with the log-width error measured on ``park``
(``World2DParams.width_sigma_log``, ``width_rho``; ``benchmarks/width_noise.py``). The own-association runs use
them as the library does by default (``GateParams.width_sigma_log``; ``--width-gate SIGMA`` sets it, ``--width-gate
0`` turns it off), and the EKF, with its own association or the true ids, keeps each landmark's diameter in its
state (``EkfParams.diameter``, on by default on bearing-only streams: the widths give new landmarks their depth);
gtsam's runs with the true ids do not use widths.

    .venv/bin/python benchmarks/bench_montecarlo.py --seeds 100:150 --widths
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

from slam.association import GateParams                        # noqa: E402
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


def world_camera(w, model):
    """The camera of the measured worlds: the model's image size, the world's horizontal field of view, the
    simulator's mount (1.0 m, pitched down 5 degrees)."""
    from sim import PinholeCamera

    width, height = model.image_size
    f = (width / 2.0) / math.tan(math.radians(w.params.fov_deg) / 2.0)
    return PinholeCamera(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0, 1.0, math.radians(5.0))


def measured_world(w, model, seed: int, use_range: bool, radius_m: float = 0.2):
    """World ``w`` with its detections drawn from the measured detector-error model.

    Notes
    -----
    1. Each frame, the trees the world's sensor sees (inside its field of view and range) become labels: the
       projection of the tree's ground point through :func:`world_camera` (the axis at the ground), the range,
       the image width 2 f radius / range (``radius_m``), fully visible, salient when the base lies in the
       image (the 2-D world has no occlusion, so the model's "other" class never arises).
    2. :class:`trunkslam.MeasuredOracle` draws that frame's detections from the model at the true pose
       (``numpy.random.default_rng(seed)``).
    3. The drawn bases become observations through the same camera
       (``slam.observations_from_pixels``, the closed loop's 2 px pixel sigma; with ``use_range`` the
       flat-ground range, sigma 10 % of it, as the closed loop): a base displaced by dv pixels gives a range off
       by about r^2 dv / (f h) and a bearing off by about du / f. False alarms and splits carry no id.
    """
    from slam import ObservationParams, observations_from_pixels
    from slam.datasets._world2d import World2D
    from trunkslam._oracle_measured import MeasuredOracle

    cam = world_camera(w, model)
    oracle = MeasuredOracle(model, cam, np.random.default_rng(seed))
    obs_p = ObservationParams(pixel_sigma_px=2.0, use_range=use_range)
    half = math.radians(w.params.fov_deg) / 2
    frames = []
    for pose in w.poses:
        x, y, th = pose
        d = w.trees - pose[:2]
        c, sn = math.cos(th), math.sin(th)
        xr, yr = c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]
        r, b = np.hypot(xr, yr), np.arctan2(yr, xr)
        vis = np.flatnonzero((np.abs(b) <= half) & (r <= w.params.max_range_m) & (r >= w.params.min_range_m))
        uv, _ = cam.project_robot(np.column_stack([xr[vis], yr[vis], np.zeros(len(vis))]))
        trunks = [{"tree_id": int(j), "base_uv": [float(uv[i, 0]), float(uv[i, 1])], "range": float(r[j]),
                   "width_px": 2.0 * cam.fx * radius_m / float(r[j]), "visible_fraction": 1.0, "salient": True}
                  for i, j in enumerate(vis) if np.all(np.isfinite(uv[i]))]
        dets = oracle.frame({"trunks": trunks}, pose)
        bases = np.array([dd.base for dd in dets], dtype=float).reshape(-1, 2)
        frames.append(observations_from_pixels(bases, cam, obs_p, landmark_ids=[dd.tree_id for dd in dets]))
    return World2D(w.trees, w.poses, w.odometry, w.true_odometry, frames, w.params)


def ranged_world(w, seed: int, fraction: float = 0.1):
    """World ``w`` with a range on each of its own detections: the true range plus N(0, (``fraction`` r)^2),
    sigma ``fraction`` of the measured range; a spurious detection gets a range uniform in the sensor's
    interval [``min_range_m``, ``max_range_m``]. The bearings, misses and false alarms stay those of ``w``
    (the ranges are drawn with ``numpy.random.default_rng((seed, 1))``)."""
    from slam.datasets._world2d import World2D
    from slam._observations import Observation

    rng = np.random.default_rng((seed, 1))
    p = w.params
    frames = []
    for pose, frame in zip(w.poses, w.frames):
        out = []
        for o in frame:
            if o.landmark_id is None:
                r = float(rng.uniform(p.min_range_m, p.max_range_m))
            else:
                r_true = float(np.hypot(*(w.trees[o.landmark_id] - pose[:2])))
                r = max(r_true + float(rng.normal(0.0, fraction * r_true)), p.min_range_m)
            out.append(Observation(o.bearing, o.sigma_bearing, r, fraction * r, landmark_id=o.landmark_id))
        frames.append(out)
    return World2D(w.trees, w.poses, w.odometry, w.true_odometry, frames, p)


def run_backend(w, name, mode, ranged: bool = False, width_gate=None):
    """One back end over world ``w`` with the default settings of that association mode (range-bearing ones with
    ``ranged``; ``width_gate``: ``GateParams.width_sigma_log``, None its default, 0 off). Returns ATE, NEES, s,
    landmarks."""
    known = mode == "known"
    gates = GateParams() if width_gate is None else GateParams(width_sigma_log=width_gate or None)
    ap = AssociationParams(mode=mode, max_range_m=w.params.max_range_m, gates=gates)
    preset = SlamParams.ranged if ranged else SlamParams.bearing_only
    b = make_backend(name, preset(ap, initial_pose=tuple(w.poses[0])))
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
    ap.add_argument("--detector-model", default=None, metavar="JSON",
                    help="draw the detections from this measured detector-error model (trunkslam-detector-errors/1) "
                         "through a camera, in place of the world's own bearings")
    ap.add_argument("--ranges", action="store_true",
                    help="ranges as well as bearings (range-bearing settings): with --detector-model the flat-ground "
                         "ranges of the drawn bases, without it the world's own detections with a range of "
                         "sigma 10 %% of the range")
    ap.add_argument("--widths", action="store_true",
                    help="trees with trunk radii 0.15-0.35 m and sightings with angular widths (the log-width "
                         "noise measured on park); the bearings stay those of the same seed without")
    ap.add_argument("--width-noise", type=float, nargs=2, default=None, metavar=("SIGMA", "RHO"),
                    help="with --widths: the world's log-width sigma and frame-to-frame correlation (default "
                         "World2DParams', measured on park)")
    ap.add_argument("--width-gate", type=float, default=None, metavar="SIGMA",
                    help="with --widths: GateParams.width_sigma_log of the own-association runs, natural log "
                         "(default the library's; 0: the widths not used)")
    a = ap.parse_args(argv)
    if a.width_gate is not None and not (a.widths and a.width_gate >= 0):
        ap.error(f"--width-gate: expected a sigma >= 0 together with --widths, got {a.width_gate} "
                 f"{'with' if a.widths else 'without'} --widths")
    if a.width_noise is not None and not a.widths:
        ap.error("--width-noise: needs --widths")
    if a.widths and a.detector_model is not None:
        ap.error("--widths with --detector-model: the detector-error model draws bases without widths, so the "
                 "widths would be dropped; run one or the other")
    wkw = {} if a.width_noise is None else {"width_sigma_log": a.width_noise[0], "width_rho": a.width_noise[1]}
    try:
        world_params = World2DParams(trunk_radius_m=(0.15, 0.35) if a.widths else None, **wkw)
    except ValueError as exc:
        ap.error(f"--width-noise: {exc}")
    configs = {c: _config(c) for c in a.configs}          # checked before any run
    model = None
    if a.detector_model is not None:
        from trunkslam._error_model import load_error_model

        try:
            model = load_error_model(a.detector_model)
        except ValueError as exc:
            ap.error(f"--detector-model: {exc}")
    s0, s1 = (int(v) for v in a.seeds.split(":"))
    rows = []
    for seed in range(s0, s1):
        w = simulate_world(seed, world_params)
        r = {"seed": seed, "odometry": ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses),
             "limit": limit_ate(w)}
        if model is not None:
            w = measured_world(w, model, seed, a.ranges)
        elif a.ranges:
            w = ranged_world(w, seed)
        for c, (name, mode) in configs.items():
            key = c.replace("/", "_")
            ate, nees, dt, nl = run_backend(w, name, mode, ranged=a.ranges, width_gate=a.width_gate)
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
