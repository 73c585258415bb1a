"""2-D Monte Carlo of the SLAM back ends (issue 5), no rendering.

A random forest of 50 trees in 60 x 60 m, a circular loop of 120 m in 400 steps, a forward camera with a
60 degree field of view and 20 m range, odometry noise 2 % of distance and 1 degree per metre, bearing
sigma 0.5 degree, 10 % of detections missed, 20 % spurious ones added.

Per seed: the limit (batch LM over all bearings with the true association and no spurious detections,
started at the truth), gtsam and the EKF with their own association, the EKF with known association
(for the pose NEES), and odometry alone.

    .venv/bin/python benchmarks/bench_montecarlo.py --seeds 100:150

Config names (``--configs``) and the session-9 defaults: since session 9 the gtsam default runs the end-of-run
global re-association (``SlamParams(reassociate_rounds=3, reassociate_window_steps=10)``, docs/JOURNAL.md "Association
pass (session 9)"), so the ``gtsam/auto`` row is what sessions 7-8 called ``gtsam/auto/gra3/grw10`` (held out
1.572 m, 3.86x the limit, session 7), and the part ``gra0`` turns the rounds off: ``gtsam/auto/gra0`` is the
default of sessions 1-8 (2.148 m, 5.27x). A config that names any part of :func:`slam_parts` (``graN``,
``grwN``, ``grpNN``, ``grall``, ``blcN``, ``bjmN``, ``bjgN``, ``bjs``, ``bjpNN``, ``bjv``) keeps its session 7-8
meaning: its rounds and window start from 0 and None (every landmark), so ``gra3`` alone is still 3 rounds
without a window and ``blc2`` alone still the creation without the rounds. Other parts (``gm``, ...) now
sit on top of the rounds; add ``gra0`` for their session 1-8 meaning.

Since session 10 the gtsam default on bearing-only streams (this benchmark) also runs session 8's batch landmark
creation and loop closure by joint compatibility with session 10's candidates by visits
(``slam._backend.resolve_batch_stages``), so ``gtsam/auto`` is what session 10 called
``gtsam/auto/gra3/grw10/blc2/blf0.3/bjm3/bjs/bjv`` (held out 1.255 m, 3.08x). A name with any part of
:func:`slam_parts` also starts with those stages off (``gra3/grw10`` is session 9's default, ``gra0`` that of
sessions 1-8), and ``blcN`` without ``bl*`` settings keeps session 8's detection fraction 0.5.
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
from slam.association import CandidateParams, GateParams           # noqa: E402
from slam._ekf_inverse import InverseDepthParams                  # noqa: E402
from slam._batch_landmarks import BatchLandmarkParams           # noqa: E402
from slam._batch_gnc import GncParams                           # noqa: E402
from slam._loop_closure import LoopClosureParams                # noqa: E402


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


# "/init": landmark insertion for this world's odometry (1 degree per metre): heading slack of the candidate
# triangulation 0.01 rad/m (default 0.003), 2 degrees of parallax and 5 m sigma (defaults 5 and 1.5; the limit
# keeps landmarks with 2 degrees). Tuned on seeds 0..9 with known association (1.74x -> 1.07x the limit); with
# the own association it was worse there (6.3x -> 9.0x), so it is not the default.
INIT = dict(min_parallax_deg=2.0, max_init_sigma_m=5.0, heading_sigma_rad_per_m=0.01)     # CandidateParams
# "/lc" (gtsam): loop closure by map registration (AssociationParams.loop_closure); search radius 3 m + 3 sigma
# of the pose (this world's odometry covariance is the true one), 60-step windows (2026-12-17, session 4)
LC = dict(search_radius_m=3.0, search_pose_sigmas=3.0, window_steps=60, old_steps=60, every_steps=10)
# EKF: the known-association initialisation from cloned poses and R inflation, in auto mode too
CLONES = dict(ekf_clone_window_steps=60, ekf_max_relative_sigma_fraction=0.1)
# EKF: first-estimates ("fej"), observability-constrained ("oc") Jacobians, the invariant EKF ("inv", the
# bearing-only default with known association since 2026-12-17, with own association since session 10: ekf/auto
# is ekf/auto/inv, ekf/auto/std the sessions 1-9 ekf/auto) or the standard one ("std") (SlamParams.ekf_linearisation);
# "rel07" the R inflation threshold 0.07 (SlamParams.ekf_max_relative_sigma_fraction); "lag150" fixed-lag
# smoothing of the trajectory over 150 steps (SlamParams.ekf_smoother_lag_steps); "nogate" / "gate95" the
# chi-square test of the clone initialisation off / at 95 % (SlamParams.ekf_init_gate_probability; default
# 0.99 since 2026-12-17, session 5)
EKF_PARTS = {"fej": dict(ekf_linearisation="fej"), "oc": dict(ekf_linearisation="oc"),
             "inv": dict(ekf_linearisation="invariant"), "std": dict(ekf_linearisation="standard"),
             "rel07": dict(ekf_max_relative_sigma_fraction=0.07), "lag150": dict(ekf_smoother_lag_steps=150),
             "nogate": dict(ekf_init_gate_probability=1.0), "gate95": dict(ekf_init_gate_probability=0.95),
             # session 10: a match tested against the landmark's sightings of the last 20 steps, and the
             # bounded-lag re-decision (SlamParams.ekf_match_window_steps, ekf_redecide; ekf/auto/inv/mw20/rd)
             "mw20": dict(ekf_match_window_steps=20), "rd": dict(ekf_redecide=True)}


def assoc_parts(extra, wp):
    """AssociationParams groups of the config parts, {"gates": GateParams kw, "candidates": CandidateParams kw}:
    'ra' reject_ambiguous, 'mvN' min_views N, 'mpX' min_parallax_deg X."""
    kw = {"gates": {}, "candidates": {}}
    for part in extra:
        if part.startswith("mv") and part[2:].isdigit():    # online promotion, min_views N
            kw["candidates"]["min_views"] = int(part[2:])
        if part.startswith("mp") and part[2:].replace(".", "", 1).isdigit():   # its min_parallax_deg X
            kw["candidates"]["min_parallax_deg"] = float(part[2:])
        if part == "ra":                    # GateParams.reject_ambiguous
            kw["gates"]["reject_ambiguous"] = True
    return kw


def slam_parts(part):
    """SlamParams of the session-7 config parts: 'graN' the end-of-run global re-association, N rounds
    (SlamParams.reassociate_rounds; 'gra0' off, the session 1-8 default), 'grpNN' its gate probability 0.NN
    (reassociate_gate_probability), 'grwN' its window (reassociate_window_steps), 'grall' without its score
    test; the session-8 parts below. A config naming any of them starts from rounds 0 and no window (main)."""
    if part.startswith("gra") and part[3:].isdigit():
        return dict(reassociate_rounds=int(part[3:]))
    if part.startswith("grp") and part[3:].isdigit():
        return dict(reassociate_gate_probability=float("0." + part[3:]))
    if part.startswith("grw") and part[3:].isdigit():
        return dict(reassociate_window_steps=int(part[3:]))
    if part == "grall":
        return dict(reassociate_accept_better=False)
    if part.startswith("blc") and part[3:].isdigit():       # session 8: batch landmark creation, N rounds
        return dict(batch_landmark_rounds=int(part[3:]))
    if part.startswith("bjm") and part[3:].isdigit():       # session 8: batch merge, N pairs at least
        return dict(batch_merge_min_pairs=int(part[3:]))
    if part.startswith("bjg") and part[3:].isdigit():       # its gap, steps
        return dict(batch_merge_gap_steps=int(part[3:]))
    if part == "bjs":                                       # the loops the online association closed opened first
        return dict(batch_merge_split=True)
    if part == "bjv":                                       # session 10: its candidates by visits
        return dict(batch_merge_visits=True)
    if part.startswith("bjp") and part[3:].isdigit():       # its chi-square probability 0.NN
        return dict(batch_merge_probability=float("0." + part[3:]))
    return {}


def gnc_parts(extra):
    """GncParams of the session-11 config parts, None without 'gnc': 'gnc' the end-of-run GNC outlier rejection
    (SlamParams.batch_gnc, TLS, before the rounds), 'gncgm' Geman-McClure instead, 'gncend' / 'gncboth' after
    every stage / both, 'gnpNN' its inlier probability 0.NN, 'gnwNN' its weight threshold 0.NN."""
    if not any(part.startswith("gnc") for part in extra):
        return None
    kw = {}
    for part in extra:
        if part == "gncgm":
            kw["loss"] = "gm"
        if part in ("gncend", "gncboth"):
            kw["stage"] = part[3:]
        if part.startswith("gnp") and part[3:].isdigit():
            kw["inlier_probability"] = float("0." + part[3:])
        if part.startswith("gnw") and part[3:].isdigit():
            kw["weight_threshold"] = float("0." + part[3:])
    return GncParams(**kw)


def batch_parts(extra):
    """BatchLandmarkParams of the session-8 config parts: 'blvN' min_views N, 'blpX' min_parallax_deg X,
    'blhX' pose_heading_sigma_rad X degrees, 'blsX' max_sigma_m X, 'blfX' min_detection_fraction X."""
    kw = {}
    for part in extra:
        for prefix, name, conv in (("blv", "min_views", int), ("blp", "min_parallax_deg", float),
                                   ("blh", "pose_heading_sigma_rad", lambda v: math.radians(float(v))),
                                   ("bls", "max_sigma_m", float), ("blf", "min_detection_fraction", float)):
            if part.startswith(prefix) and part[3:].replace(".", "", 1).isdigit():
                kw[name] = conv(part[3:])
    return kw


def idp_parts(extra):
    """InverseDepthParams of the session-8 EKF config parts (ekf/known/idp, ekf/auto/idp/ida0), None without
    'idp' (the default: since session 11 the inverse-depth EKF with known association, the Euclidean one with
    own association; 'euc' forces the Euclidean EKF): 'idvN' min_views N, 'idaX'
    min_parallax_deg X, 'idsX' sigma_inverse_depth X (1/m), 'idrX' initial_inverse_depth X (1/m)."""
    if "idp" not in extra:
        return None
    kw = {}
    for part in extra:
        for prefix, name, conv in (("idv", "min_views", int), ("ida", "min_parallax_deg", float),
                                   ("ids", "sigma_inverse_depth", float), ("idr", "initial_inverse_depth", float)):
            if part.startswith(prefix) and part[3:].replace(".", "", 1).isdigit():
                kw[name] = conv(part[3:])
    return InverseDepthParams(**kw)


def run_backend(w, name, mode, params_kw=None, init=False, lc=None, keep=None, assoc_kw=None, inverse=None):
    """One back end over world ``w``; ``keep``: a dict that receives the back end; ``inverse``:
    InverseDepthParams, the EKF with inverse-depth landmarks (slam._ekf_inverse). Returns ATE, NEES, s,
    landmarks."""
    known = mode == "known"
    assoc_kw = assoc_kw or {}
    ap = AssociationParams(mode=mode, max_range_m=w.params.max_range_m,
                           gates=GateParams(**assoc_kw.get("gates", {})),
                           candidates=CandidateParams(**(INIT if init else {}), **assoc_kw.get("candidates", {})),
                           loop_closure=None if lc is None else LoopClosureParams(**lc))
    sp = SlamParams(association=ap, initial_pose=tuple(w.poses[0]), ekf_max_init_sigma_m=1.5,
                    ekf_inverse_depth=inverse, **(params_kw or {}))
    b = make_backend(name, sp)
    frame = lambda k: w.observations(k, known, keep_spurious=not known)
    if keep is not None:
        keep["backend"] = b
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="100:150", help="a:b (half-open range of seeds)")
    ap.add_argument("--json", help="write per-seed results here")
    ap.add_argument("--configs", nargs="*", default=["gtsam/auto", "ekf/auto", "ekf/known"],
                    help="back end/association pairs (default: gtsam/auto ekf/auto ekf/known; gtsam/auto runs "
                         "the end-of-run re-association since session 9, gtsam/auto/gra0 is the session 1-8 "
                         "default, and a config naming any gra/grw/grp/grall/blc/bj* part keeps its session 7-8 "
                         "meaning, see the module docstring); a third part "
                         "'init' "
                         "(gtsam/known/init) the landmark insertion settings INIT; 'clones' (ekf/auto/clones) "
                         "the EKF settings CLONES; 'fej', "
                         "'oc', 'inv', 'std', 'rel07', 'lag150', 'nogate', 'gate95' (ekf/known/std) the EKF settings EKF_PARTS; "
                         "since session 11 ekf/known is the inverse-depth EKF (the default with known association on "
                         "bearing-only streams) and 'euc' (ekf/known/euc, ekf/known/std/euc) the Euclidean EKF of "
                         "sessions 1-10; parts combine; 'lc' (gtsam/auto/lc) the "
                         "loop closure by map registration LC (gtsam only); 'gm' (gtsam/auto/gm) "
                         "SlamParams(robust_kernel='geman_mcclure'); 'graN' (gtsam/auto/gra3/grw10) the end-of-run global "
                         "re-association, N rounds (SlamParams.reassociate_rounds), 'grwN' its window of N steps, "
                         "'grpNN' its gate 0.NN, 'grall' without its score test (session 7); 'blcN' (gtsam/auto/gra3/grw10/blc2) batch landmark "
                         "creation from the unpaired detections, N rounds (SlamParams.batch_landmark_rounds), 'blvN', "
                         "'blpX', 'blhX', 'blsX', 'blfX' its views, parallax (deg), pose heading sigma (deg), max sigma (m), detection fraction; 'bjmN' in those rounds the loop closure by joint compatibility of >= N landmark pairs "
                         "(SlamParams.batch_merge_min_pairs), 'bjgN' its gap of N steps, 'bjs' the online closures opened first (SlamParams.batch_merge_split), 'bjpNN' its "
                         "probability 0.NN (session 8); 'bjv' its candidates by visits (SlamParams.batch_merge_visits, session 10); session 11: 'gnc' "
                         "(gtsam/auto/gnc) the end-of-run GNC outlier rejection (SlamParams.batch_gnc; 'gncgm', 'gncend', "
                         "'gncboth', 'gnpNN', 'gnwNN', see gnc_parts), 'remap' the map made again in batch "
                         "(SlamParams.batch_remap), 'ra' reject_ambiguous, 'mvN' / 'mpX' the "
                         "online promotion's views / parallax (assoc_parts)")
    a = ap.parse_args(argv)
    s0, s1 = (int(v) for v in a.seeds.split(":"))
    rows = []
    for seed in range(s0, s1):
        w = simulate_world(seed, World2DParams())
        r = {"seed": seed, "odometry": ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses),
             "limit": limit_ate(w)}
        for c in a.configs:
            name, mode, *extra = c.split("/")
            key = c.replace("/", "_")
            kw = dict(CLONES if "clones" in extra else {})
            if any(slam_parts(part) for part in extra):
                # a session 7-8 name: the rounds and the batch stages as they were then (0, no window, off)
                # unless the name sets them
                kw.update(reassociate_rounds=0, reassociate_window_steps=None, batch_landmark_rounds=0,
                          batch_merge_min_pairs=0, batch_merge_split=False, batch_merge_visits=False)
                if not batch_parts(extra):      # session 8's creation default (detection fraction 0.5)
                    kw["batch_landmarks"] = BatchLandmarkParams(fov_deg=w.params.fov_deg)
            if "gm" in extra:                 # gtsam: Geman-McClure observation kernel (session 5)
                kw["robust_kernel"] = "geman_mcclure"
            if "remap" in extra:              # gtsam: the map made again in batch at the optimum (session 11)
                kw["batch_remap"] = True
            gnc = gnc_parts(extra)
            if gnc is not None:               # gtsam: end-of-run GNC outlier rejection (session 11)
                kw["batch_gnc"] = gnc
            for part in extra:
                kw.update(EKF_PARTS.get(part, {}))
                kw.update(slam_parts(part))
            if batch_parts(extra):
                kw["batch_landmarks"] = BatchLandmarkParams(fov_deg=w.params.fov_deg, **batch_parts(extra))
            ate, nees, dt, nl = run_backend(w, name, mode, kw, init="init" in extra,
                                            lc=LC if "lc" in extra else None,
                                            assoc_kw=assoc_parts(extra, w.params),
                                            inverse=(False if "euc" in extra else idp_parts(extra))
                                            if name == "ekf" else None)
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
