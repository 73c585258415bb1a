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
without a window and ``blc2`` alone still the creation without the rounds. Other parts (``trk``, ``lazyN``,
``gm``, ...) now sit on top of the rounds; add ``gra0`` for their session 1-8 meaning.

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
from slam._association import Associator                       # noqa: E402
from slam._ekf_inverse import InverseDepthParams                  # noqa: E402
from slam._batch_landmarks import BatchLandmarkParams           # noqa: E402
from slam._batch_gnc import GncParams                           # noqa: E402
from slam._loop_closure import LoopClosureParams                # noqa: E402


class OracleAssociator(Associator):
    """Oracle ablations of the own association (gtsam/auto/ocand, /opure, /omatch; session 5).

    The observations keep the world's true tree id (``landmark_id``, None for a false alarm), which the
    plain associator ignores in auto mode. ``cand``: the candidate tracks are grouped by the true id and
    false alarms never start one (promotion still by the associator's geometric tests); ``pure``: the
    associator's own tracks, but only pure ones (one true tree, no false alarm) may be promoted; ``match``:
    an observation is matched to the mapped landmark whose promotion sightings are mostly of its tree (the
    oldest if several), false alarms and trees not mapped go to the candidate stage. Each landmark's tree
    (``tree_of``) is the majority of its promotion sightings.
    """

    def __init__(self, params, cand=False, pure=False, match=False, veto_fa=False, veto_tree=False,
                 add_missed=False, fa_out=False, ids=False):
        super().__init__(params)
        self.o_cand, self.o_pure, self.o_match = cand, pure, match
        self.fa_out = fa_out                  # 'ofa': false alarms never enter the candidate stage
        self.veto_fa, self.veto_tree, self.add_missed = veto_fa, veto_tree, add_missed
        self.tree_of = {}                     # landmark id -> majority true id of its promotion sightings
        self.truth = {}                       # step -> true id of each observation of the frame
        self._key_of_tree = {}

    @staticmethod
    def _majority(rays):
        ids = [r.observation.landmark_id for r in rays]
        return max(set(ids), key=lambda t: (ids.count(t), t is not None))

    def _match_map(self, step, pose, P_pose, landmarks, ids, observations, landmark_cross, result):
        self.truth[step] = [o.landmark_id for o in observations]
        if not self.o_match:
            n0 = len(result.matches)
            unmatched = super()._match_map(step, pose, P_pose, landmarks, ids, observations, landmark_cross,
                                           result)
            keep = []
            for i, lid in result.matches[n0:]:
                t = observations[i].landmark_id
                if (self.veto_fa and t is None) or (self.veto_tree and t is not None and t != self.tree_of.get(lid)):
                    unmatched.append(i)       # the oracle refuses it: to the candidate stage
                else:
                    keep.append((i, lid))
            result.matches[n0:] = keep
            if self.add_missed:               # true pairs the gates missed, when the landmark is still free
                used = {lid for _, lid in keep}
                lid_of_tree = self._lid_of_tree(pose, landmarks, ids)
                for i in list(unmatched):
                    lid = lid_of_tree.get(observations[i].landmark_id)
                    if observations[i].landmark_id is not None and lid is not None and lid not in used:
                        result.matches.append((i, lid))
                        used.add(lid)
                        unmatched.remove(i)
                        self._last_seen[lid] = step
            return sorted(unmatched)
        if self.gate_log is not None:         # the gates of the current code, for the consistency check
            super()._match_map(step, pose, P_pose, landmarks, ids, observations, landmark_cross,
                               type(result)())
        lid_of_tree = self._lid_of_tree(pose, landmarks, ids)
        unmatched = []
        for i, o in enumerate(observations):
            lid = lid_of_tree.get(o.landmark_id) if o.landmark_id is not None else None
            if lid is None:
                unmatched.append(i)
            else:
                result.matches.append((i, lid))
                self._last_seen[lid] = step
        return unmatched

    def _lid_of_tree(self, pose, landmarks, ids):
        """{true tree id: the oldest mapped landmark in range whose promotion sightings are mostly of it}"""
        out = {}
        for lid in sorted(ids):
            d = np.asarray(landmarks[lid][0]) - pose[:2]
            if self.tree_of.get(lid) is not None and float(d @ d) <= (self.params.max_range_m * 1.1) ** 2:
                out.setdefault(self.tree_of[lid], lid)
        return out

    def _extend_candidates(self, step, opose, observations, serials, unmatched, result):
        if self.fa_out and not self.o_cand:   # own grouping of the true sightings only
            unmatched = [i for i in unmatched if observations[i].landmark_id is not None]
        if not self.o_cand:
            return super()._extend_candidates(step, opose, observations, serials, unmatched, result)
        from slam._association import Ray, _Candidate
        for i in unmatched:
            t = observations[i].landmark_id
            if t is None:
                continue                      # a false alarm never starts a track
            key = self._key_of_tree.get(t)
            if key not in self._candidates:
                key = self._key_of_tree[t] = self._next_key
                self._next_key += 1
                self._candidates[key] = _Candidate(key, [], step)
            c = self._candidates[key]
            c.rays.append(Ray(step, opose.copy(), observations[i], serials[i]))
            c.last_step = step
            c.xy, c.cov, _ = self._tri(c.rays)
            result.pending.append(i)

    def _ready(self, c):
        got = super()._ready(c)
        ids = [r.observation.landmark_id for r in c.rays]
        if got is not None and self.o_pure and not (ids[0] is not None and all(t == ids[0] for t in ids)):
            return None                       # an impure track waits (and times out)
        return got

    def _promote(self, step, result, landmarks, known):
        n0 = len(result.new_landmarks)
        super()._promote(step, result, landmarks, known)
        for nl in result.new_landmarks[n0:]:
            self.tree_of[nl.landmark_id] = self._majority(nl.rays)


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
INIT = dict(min_parallax_deg=2.0, max_init_sigma_m=5.0, ray_heading_sigma_rad_per_m=0.01)
# "/jc": joint compatibility (JCBB) against the map, and a loop closure only on two old landmarks at once
# (AssociationParams.joint_compatibility, revisit_min_pairings); chosen on seeds 0..49 (2026-12-14, session 3)
JC = dict(joint_compatibility=True, revisit_min_pairings=2)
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
    """AssociationParams of the session-5 and -6 config parts: 'lazyN' lazy_window_steps=N; 'score' the track
    score with this world's P_D, false-alarm density and field of view ('scoreA' alpha = 10^-A); 'trk'
    tracklet-first association (AssociationParams.tracklets), with 'tbN' tracklet_min_bind, 'tgN'
    tracklet_max_gap_steps, 'tmX' tracklet_ambiguity_margin, 'twN' tracklet_window, 'tpNN'
    tracklet_bound_gate_probability 0.NN; 'epi' epipolar_candidates; 'fovX' gate_fov_margin_deg X with this
    world's field of view, 'lbsX' gate_max_landmark_bearing_sigma_deg X (session 8); 'nmN' negative_min_misses N
    with this world's field of view, 'nwN' negative_window_steps N, 'rcX' promote_ray_clash_depth_m X, 'lamX'
    gate_landmark_ambiguity_margin X (session 10); 'visNN' gate_min_visibility 0.NN with this world's field of
    view, 'ra' reject_ambiguous, 'mvN' min_views N, 'mpX' min_parallax_deg X (session 11)."""
    kw = {}
    for part in extra:
        if part.startswith("lazy") and part[4:].isdigit():
            kw["lazy_window_steps"] = int(part[4:])
        if part == "trk":                   # tracklet-first association (session 6)
            kw["tracklets"] = True
        if part == "epi":                   # epipolar single-ray candidate gate (session 3)
            kw["epipolar_candidates"] = True
        for prefix, name, conv in (("tb", "tracklet_min_bind", int), ("tg", "tracklet_max_gap_steps", int),
                                   ("tm", "tracklet_ambiguity_margin", float), ("tw", "tracklet_window", int)):
            if part.startswith(prefix) and part[len(prefix):].replace(".", "", 1).isdigit():
                kw[name] = conv(part[len(prefix):])
        if part.startswith("tp") and part[2:].isdigit():
            kw["tracklet_bound_gate_probability"] = float("0." + part[2:])
        if part.startswith("fov") and part[3:].replace(".", "", 1).isdigit():   # session 8: bearing test
            kw.update(gate_fov_margin_deg=float(part[3:]), fov_deg=wp.fov_deg)
        if part.startswith("lbs") and part[3:].replace(".", "", 1).isdigit():   # landmark bearing sigma cap, deg
            kw["gate_max_landmark_bearing_sigma_deg"] = float(part[3:])
        if part.startswith("nm") and part[2:].isdigit():    # session 10: negative information, N misses
            kw.update(negative_min_misses=int(part[2:]), fov_deg=wp.fov_deg)
        if part.startswith("nw") and part[2:].isdigit():    # its window, steps
            kw["negative_window_steps"] = int(part[2:])
        if part.startswith("rc") and part[2:].replace(".", "", 1).isdigit():   # ray clash depth, m
            kw["promote_ray_clash_depth_m"] = float(part[2:])
        if part.startswith("mv") and part[2:].isdigit():    # session 11: online promotion, min_views N
            kw["min_views"] = int(part[2:])
        if part.startswith("mp") and part[2:].replace(".", "", 1).isdigit():   # its min_parallax_deg X
            kw["min_parallax_deg"] = float(part[2:])
        if part == "ra":                    # session 11 on the current default: AssociationParams.reject_ambiguous
            kw["reject_ambiguous"] = True
        if part.startswith("vis") and part[3:].isdigit():   # session 11: visibility gate, P >= 0.NN
            kw.update(gate_min_visibility=float("0." + part[3:]), fov_deg=wp.fov_deg)
        if part.startswith("lam") and part[3:].replace(".", "", 1).isdigit():  # landmark-side ambiguity margin
            kw["gate_landmark_ambiguity_margin"] = float(part[3:])
        if part.startswith("score"):
            kw.update(track_score=True, **SCORE_WORLD(wp))
            if part[5:].isdigit():
                kw["score_alpha"] = 10.0 ** -int(part[5:])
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


def SCORE_WORLD(wp):
    """Track-score parameters of a World2DParams: P_D = 1 - p_miss; false alarms per frame per radian =
    spurious_fraction x the mean detections of a frame (2.5 true ones in this world, measured over seeds
    0..4: 2.99 detections a frame of which 0.48 false) / the field of view."""
    fov = math.radians(wp.fov_deg)
    return dict(p_detection=1 - wp.p_miss, false_alarm_density_per_rad=wp.spurious_fraction * 2.5 / fov,
                fov_deg=wp.fov_deg)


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


def run_backend(w, name, mode, params_kw=None, drift=False, init=False, jc=False, lc=None, oracle=None,
                keep=None, assoc_kw=None, inverse=None):
    """One back end over world ``w``; ``oracle``: OracleAssociator flags (auto mode; the observations then
    carry their true ids); ``keep``: a dict that receives the back end; ``inverse``: InverseDepthParams, the
    EKF with inverse-depth landmarks (slam._ekf_inverse). Returns ATE, NEES, s, landmarks."""
    known = mode == "known"
    ap = AssociationParams(mode=mode, max_range_m=w.params.max_range_m, drift_bearing_only=drift,
                           **(INIT if init else {}), **(JC if jc else {}),
                           **({} if lc is None else {"loop_closure": LoopClosureParams(**lc)}),
                           **(assoc_kw or {}))
    sp = SlamParams(association=ap, initial_pose=tuple(w.poses[0]), ekf_drift_model=drift,
                    ekf_max_init_sigma_m=0.5 if drift else 1.5, ekf_inverse_depth=inverse, **(params_kw or {}))
    b = make_backend(name, sp)
    frame = lambda k: w.observations(k, known, keep_spurious=not known)
    if oracle is not None:
        b.assoc = OracleAssociator(ap, **oracle)
        frame = lambda k: list(w.frames[k])               # true ids kept, false alarms included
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
                         "'drift' (ekf/known/drift) sets AssociationParams(drift_bearing_only=True) and "
                         "SlamParams(ekf_drift_model=True, ekf_max_init_sigma_m=0.5); 'init' "
                         "(gtsam/known/init) the landmark insertion settings INIT; 'clones' (ekf/auto/clones) "
                         "the EKF settings CLONES; 'jc' (gtsam/auto/jc) the association settings JC; 'fej', "
                         "'oc', 'inv', 'std', 'rel07', 'lag150', 'nogate', 'gate95' (ekf/known/std) the EKF settings EKF_PARTS; "
                         "since session 11 ekf/known is the inverse-depth EKF (the default with known association on "
                         "bearing-only streams) and 'euc' (ekf/known/euc, ekf/known/std/euc) the Euclidean EKF of "
                         "sessions 1-10; parts combine "
                         "(ekf/auto/clones/jc: the EKF passes its landmark cross-covariances to JC); 'lc' (gtsam/auto/lc) the "
                         "loop closure by map registration LC (gtsam only); oracle ablations (auto mode, OracleAssociator): 'ocand' "
                         "candidate tracks grouped by the true tree, 'opure' only pure tracks promoted, 'omatch' "
                         "matching to the map by the true tree, 'ovetofa' / 'ovetotree' the associator's matching with "
                         "its false-alarm / wrong-tree pairings refused, 'oaddmiss' with the true pairings it missed added; 'lazyN' (gtsam/auto/lazy5) the lazy "
                         "re-association of each frame N steps later (AssociationParams.lazy_window_steps); 'score' "
                         "(gtsam/auto/score, 'score2': alpha 1e-2) the candidate track score (AssociationParams.track_score); 'gm' (gtsam/auto/gm) "
                         "SlamParams(robust_kernel='geman_mcclure'); 'graN' (gtsam/auto/trk/gra3/grw10) the end-of-run global "
                         "re-association, N rounds (SlamParams.reassociate_rounds), 'grwN' its window of N steps, "
                         "'grpNN' its gate 0.NN, 'grall' without its score test (session 7); 'blcN' (gtsam/auto/gra3/grw10/blc2) batch landmark "
                         "creation from the unpaired detections, N rounds (SlamParams.batch_landmark_rounds), 'blvN', "
                         "'blpX', 'blhX', 'blsX', 'blfX' its views, parallax (deg), pose heading sigma (deg), max sigma (m), detection fraction; 'bjmN' in those rounds the loop closure by joint compatibility of >= N landmark pairs "
                         "(SlamParams.batch_merge_min_pairs), 'bjgN' its gap of N steps, 'bjs' the online closures opened first (SlamParams.batch_merge_split), 'bjpNN' its "
                         "probability 0.NN (session 8); 'bjv' its candidates by visits (SlamParams.batch_merge_visits, session 10); session 11: 'gnc' "
                         "(gtsam/auto/gnc) the end-of-run GNC outlier rejection (SlamParams.batch_gnc; 'gncgm', 'gncend', "
                         "'gncboth', 'gnpNN', 'gnwNN', see gnc_parts), 'remap' the map made again in batch "
                         "(SlamParams.batch_remap), 'visNN' the visibility gate, 'ra' reject_ambiguous, 'mvN' / 'mpX' the "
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
            orc = {f: True for f, part in (("cand", "ocand"), ("pure", "opure"), ("match", "omatch"),
                                                ("veto_fa", "ovetofa"), ("veto_tree", "ovetotree"), ("add_missed", "oaddmiss"),
                                                ("fa_out", "ofa"), ("ids", "oids"))
                   if part in extra} or None
            ate, nees, dt, nl = run_backend(w, name, mode, kw, drift="drift" in extra, init="init" in extra,
                                            jc="jc" in extra, lc=LC if "lc" in extra else None, oracle=orc,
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
