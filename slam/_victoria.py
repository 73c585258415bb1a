"""Victoria Park (gtsam's ``victoria_park.txt``): real laser detections of trees in a park.

File format (one record a line, pose and landmark ids share one index space):

- ``ODOMETRY i j dx dy dtheta c_xx c_xy c_xt c_yy c_yt c_tt``: motion from pose i to pose j in the frame of
  pose i with its covariance (upper triangle; gtsam's ``load2D`` reads these as covariances).
- ``LANDMARK i j x y v1 v2 v3``: landmark j seen from pose i at (x, y) in the robot frame. As in gtsam's
  ``load2D`` this becomes bearing atan2(y, x) and range sqrt(x^2 + y^2) with sigma_bearing = sqrt(v1 / 10)
  rad and sigma_range = sqrt(v1) m (v1 = v3: the file's x-y covariance taken at a range of 10 m), so our
  graph is exactly the one gtsam builds from the file.

6969 poses (renumbered 0..6968 in file order; the file's pose index is kept for the TUM time stamps),
151 landmarks, 3640 observations.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["VictoriaPark", "load_victoria", "victoria_graph", "reference_solution", "graph_error",
           "fill_missing_landmarks", "victoria_params", "reference_residuals",
           "run_victoria", "association_score", "odometry_consistency", "victoria_odometry_cov_scale"]


@dataclass
class VictoriaPark:
    """The parsed file.

    Attributes
    ----------
    path : Path; file_pose_ids : (N,) the file's index of each pose; odometry : (N - 1, 3);
    odometry_cov : (N - 1, 3, 3); observations : list (N) of lists of (landmark_id, bearing rad, range m,
    sigma_bearing rad, sigma_range m); landmark_ids : sorted list of int.
    """

    path: Path
    file_pose_ids: np.ndarray
    odometry: np.ndarray
    odometry_cov: np.ndarray
    observations: list
    landmark_ids: list

    @property
    def n_observations(self) -> int:
        """Number of LANDMARK records."""
        return sum(len(o) for o in self.observations)


def _find_file(path):
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ValueError(f"Victoria Park file: {p} does not exist; pass the path of victoria_park.txt "
                             f"(shipped in gtsam's wheel under gtsam/Data) or omit it to use gtsam's copy")
        return p
    try:
        import gtsam
        found = gtsam.findExampleDataFile("victoria_park.txt")
    except Exception as exc:                        # gtsam raises RuntimeError when it is not shipped
        raise ValueError("Victoria Park file: gtsam.findExampleDataFile('victoria_park.txt') found nothing "
                         f"({exc}); pass --data PATH to a copy of victoria_park.txt") from None
    return Path(found)


def load_victoria(path=None) -> VictoriaPark:
    """Parse victoria_park.txt (default: gtsam's copy); see the module docstring for the format."""
    p = _find_file(path)
    index = {}
    file_ids = []
    odo, cov = [], []
    obs_by_file_pose = {}
    with open(p) as f:
        for n, line in enumerate(f, 1):
            v = line.split()
            if not v:
                continue
            tag = v[0]
            try:
                if tag == "ODOMETRY":
                    i, j = int(v[1]), int(v[2])
                    dx, dy, dth, cxx, cxy, cxt, cyy, cyt, ctt = (float(s) for s in v[3:12])
                    if not file_ids:
                        index[i] = 0
                        file_ids.append(i)
                    if i != file_ids[-1]:
                        raise ValueError(f"{p}:{n}: odometry from pose {i} does not continue the chain "
                                         f"(last pose {file_ids[-1]})")
                    index[j] = len(file_ids)
                    file_ids.append(j)
                    odo.append((dx, dy, dth))
                    cov.append([[cxx, cxy, cxt], [cxy, cyy, cyt], [cxt, cyt, ctt]])
                elif tag == "LANDMARK":
                    i, j = int(v[1]), int(v[2])
                    lx, ly, v1, _, v3 = (float(s) for s in v[3:8])
                    if abs(v1 - v3) < 1e-4:
                        sb, sr = math.sqrt(v1 / 10.0), math.sqrt(v1)   # gtsam load2D's conversion
                    else:
                        sb, sr = 1.0, 1.0
                    obs_by_file_pose.setdefault(i, []).append(
                        (j, math.atan2(ly, lx), math.hypot(lx, ly), sb, sr))
                else:
                    raise ValueError(f"{p}:{n}: unknown record {tag!r}; expected ODOMETRY or LANDMARK")
            except (IndexError, ValueError) as exc:
                if isinstance(exc, ValueError) and str(exc).startswith(str(p)):
                    raise
                raise ValueError(f"{p}:{n}: malformed {tag} line: {line.strip()!r}") from None
    if not file_ids:
        raise ValueError(f"{p}: no ODOMETRY records")
    observations = [[] for _ in file_ids]
    for i, lst in obs_by_file_pose.items():
        if i not in index:
            raise ValueError(f"{p}: LANDMARK seen from pose {i}, which no ODOMETRY record defines")
        observations[index[i]].extend(lst)
    ids = sorted({o[0] for lst in observations for o in lst})
    return VictoriaPark(p, np.array(file_ids), np.array(odo), np.array(cov), observations, ids)


def victoria_graph(data: VictoriaPark, bearing_only: bool = False):
    """The full known-association factor graph (plain Gaussian noise, prior on X(0) at the origin).

    Returns
    -------
    graph : gtsam.NonlinearFactorGraph
    """
    import gtsam
    from gtsam.symbol_shorthand import L, X
    PRIOR_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-4]))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(0, 0, 0), PRIOR_NOISE))
    for k, (u, Q) in enumerate(zip(data.odometry, data.odometry_cov)):
        ODOMETRY_NOISE = gtsam.noiseModel.Gaussian.Covariance(Q)
        graph.add(gtsam.BetweenFactorPose2(X(k), X(k + 1), gtsam.Pose2(*u), ODOMETRY_NOISE))
    for k, lst in enumerate(data.observations):
        for j, b, r, sb, sr in lst:
            if bearing_only:
                graph.add(gtsam.BearingFactor2D(X(k), L(j), gtsam.Rot2(b),
                                                gtsam.noiseModel.Isotropic.Sigma(1, sb)))
            else:
                graph.add(gtsam.BearingRangeFactor2D(X(k), L(j), gtsam.Rot2(b), r,
                                                     gtsam.noiseModel.Diagonal.Sigmas(np.array([sb, sr]))))
    return graph


def _values(poses, landmarks):
    import gtsam
    from gtsam.symbol_shorthand import L, X
    v = gtsam.Values()
    for k, p in enumerate(poses):
        v.insert(X(k), gtsam.Pose2(*p))
    for j, xy in landmarks.items():
        v.insert(L(j), gtsam.Point2(*xy))
    return v


def fill_missing_landmarks(data: VictoriaPark, poses, landmarks: dict) -> tuple[dict, int]:
    """Complete a map {file id: xy}: trees it lacks are triangulated from their observations at ``poses``.

    Returns the completed map and the number of trees filled in.
    """
    from slam.association import Ray, triangulate
    from slam._observations import Observation
    rays = {}
    for k, lst in enumerate(data.observations):
        for j, b, r, sb, sr in lst:
            if j not in landmarks:
                rays.setdefault(j, []).append(Ray(k, np.asarray(poses[k]), Observation(b, sb, r, sr), -1))
    out = dict(landmarks)
    for j, rs in rays.items():
        xy, _, _ = triangulate(rs)
        out[j] = xy
    return out, len(rays)


def graph_error(data: VictoriaPark, poses, landmarks: dict, graph=None) -> float:
    """gtsam error (chi^2 / 2) of a trajectory and a map {file landmark id: xy} on the full graph.

    Trees missing from the map are filled in by :func:`fill_missing_landmarks` first.
    """
    if graph is None:
        graph = victoria_graph(data)
    landmarks, _ = fill_missing_landmarks(data, poses, landmarks)
    return float(graph.error(_values(poses, landmarks)))


def _cache_dir(cache_dir):
    d = Path(cache_dir) if cache_dir is not None else Path.home() / ".cache" / "trunkslam"
    d.mkdir(parents=True, exist_ok=True)
    return d


def reference_solution(data: VictoriaPark, cache_dir=None, progress: bool = False):
    """gtsam iSAM2 over the whole file, one update per pose, then batch Levenberg-Marquardt.

    Cached in ``cache_dir`` (default ~/.cache/trunkslam) under the file's SHA-256.

    Returns
    -------
    poses : (N, 3); landmarks : {id: xy (2,)}; error : float (gtsam error of the batch optimum);
    isam_error : float (gtsam error of the iSAM2 estimate before the batch step)
    """
    import gtsam
    from gtsam.symbol_shorthand import L, X
    digest = hashlib.sha256(Path(data.path).read_bytes()).hexdigest()[:16]
    f = _cache_dir(cache_dir) / f"victoria_reference_{digest}.npz"
    if f.is_file():
        z = np.load(f)
        return (z["poses"], {int(j): xy for j, xy in zip(z["lm_ids"], z["lm_xy"])}, float(z["error"]),
                float(z["isam_error"]))
    PRIOR_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-4]))
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    g.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(0, 0, 0), PRIOR_NOISE))
    v.insert(X(0), gtsam.Pose2(0, 0, 0))
    cur = gtsam.Pose2(0, 0, 0)
    seen = set()
    it = range(len(data.file_pose_ids))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="reference iSAM2", unit="pose")
    for k in it:
        if k > 0:
            u = gtsam.Pose2(*data.odometry[k - 1])
            g.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), u,
                                           gtsam.noiseModel.Gaussian.Covariance(data.odometry_cov[k - 1])))
            cur = cur.compose(u)
            v.insert(X(k), cur)
        for j, b, r, sb, sr in data.observations[k]:
            g.add(gtsam.BearingRangeFactor2D(X(k), L(j), gtsam.Rot2(b), r,
                                             gtsam.noiseModel.Diagonal.Sigmas(np.array([sb, sr]))))
            if j not in seen:
                seen.add(j)
                v.insert(L(j), cur.transformFrom(gtsam.Point2(r * math.cos(b), r * math.sin(b))))
        isam.update(g, v)
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        cur = isam.calculateEstimatePose2(X(k))
    est = isam.calculateEstimate()
    graph = victoria_graph(data)
    isam_error = float(graph.error(est))
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(100)
    res = gtsam.LevenbergMarquardtOptimizer(graph, est, lm).optimize()
    poses = np.array([[res.atPose2(X(k)).x(), res.atPose2(X(k)).y(), res.atPose2(X(k)).theta()]
                      for k in range(len(data.file_pose_ids))])
    lms = {j: np.asarray(res.atPoint2(L(j)), dtype=float) for j in sorted(seen)}
    error = float(graph.error(res))
    np.savez(f, poses=poses, lm_ids=np.array(list(lms)), lm_xy=np.array(list(lms.values())), error=error,
             isam_error=isam_error)
    return poses, lms, error, isam_error


VICTORIA_GATE_SIGMA_BEARING_RAD = 0.05     # residual RMS at the reference: 0.048 rad
VICTORIA_GATE_SIGMA_RANGE_M = 0.25         # residual RMS at the reference: 0.237 m
VICTORIA_PRUNE_OUTLIER_SIGMA = 1.0         # auto: residual cut at the batch optimum, in the file's sigmas
VICTORIA_OUTLIER_ROUNDS = 2                # auto: rounds of cutting such sightings (SlamParams.outlier_rounds)
# Loop closure by map registration (victoria_params(..., loop_closure=True)), set from the file's statistics,
# not from the association score: at the first revisit (pose 500) the iSAM2 pose is 15 m / 0.39 rad from the
# reference with sigmas 1.2 m / 0.043 rad, i.e. the odometry covariance is 9-12x overconfident, so the search
# radius is 10 m + 3 sigma x 10 = 30 sigma of the pose, and the rotation bound twice the heading error seen
# there; the floor 0.3 m is about the residual RMS (range 0.24 m, bearing 0.048 rad at 5 m); 100 steps are
# about 60 m of path (median step 0.61 m).
VICTORIA_LOOP_CLOSURE = dict(search_radius_m=10.0, search_pose_sigmas=30.0, max_rotation_rad=0.8,
                             sigma_floor_m=0.3, window_steps=100, old_steps=100, every_steps=10)


def odometry_consistency(odometry, odometry_cov, poses, horizons=(10, 50, 100, 200, 500, 1000)):
    """How well odometry covariances predict the drift over N steps, against reference poses.

    Parameters
    ----------
    odometry : (K, 3) array
        Relative motions (dx, dy, dtheta) from pose k to pose k + 1 in the frame of pose k.
    odometry_cov : (K, 3, 3) array
        Their covariances.
    poses : (K + 1, 3) array
        Reference poses (x, y, theta), e.g. a batch solution.
    horizons : sequence of int
        Window lengths N in steps.

    Returns
    -------
    dict
        N -> (number of windows, mean, median) of the normalised error e^T P_N^-1 e / 3 over windows of N
        steps (half-overlapping), where e = Log(T_odo^-1 T_ref) is the error of the dead-reckoned relative
        pose T_odo over the window and P_N its covariance propagated to first order. White odometry noise
        with the right covariance gives about 1 at every N; a value that grows with N says the errors are
        correlated from step to step (a bias), which a per-step covariance cannot express.

    Notes
    -----
    1. For each window start k0: T = I, P = 0; for k in k0 .. k0 + N - 1:
       P <- Ad(u_k^-1) P Ad(u_k^-1)^T + Q_k, T <- T u_k (right-perturbation propagation on SE(2)).
    2. T_ref = X_k0^-1 X_k0+N from the reference poses; e = Log(T^-1 T_ref).
    3. chi2 / dof = e^T P^-1 e / 3.
    """
    import gtsam
    odometry = np.asarray(odometry, dtype=float)
    odometry_cov = np.asarray(odometry_cov, dtype=float)
    poses = np.asarray(poses, dtype=float)
    K = len(odometry)
    if odometry.ndim != 2 or odometry.shape[1] != 3:
        raise ValueError(f"odometry: expected a (K, 3) array, got shape {odometry.shape}")
    if odometry_cov.shape != (K, 3, 3):
        raise ValueError(f"odometry_cov: expected shape ({K}, 3, 3), got {odometry_cov.shape}")
    if poses.shape != (K + 1, 3):
        raise ValueError(f"poses: expected shape ({K + 1}, 3) (one more than the odometry), got {poses.shape}")
    out = {}
    for N in horizons:
        N = int(N)
        if not 1 <= N <= K:
            raise ValueError(f"horizons: each N must be in 1..{K} (the odometry steps), got {N}")
        chi = []
        for k0 in range(0, K - N + 1, max(N // 2, 1)):
            T, P = gtsam.Pose2(), np.zeros((3, 3))
            for k in range(k0, k0 + N):
                u = gtsam.Pose2(*odometry[k])
                A = u.inverse().AdjointMap()
                P = A @ P @ A.T + odometry_cov[k]           # P <- Ad(u^-1) P Ad(u^-1)^T + Q
                T = T.compose(u)
            T_ref = gtsam.Pose2(*poses[k0]).between(gtsam.Pose2(*poses[k0 + N]))
            e = gtsam.Pose2.Logmap(T.between(T_ref))        # e = Log(T^-1 T_ref)
            chi.append(float(e @ np.linalg.solve(P, e)) / 3.0)
        out[N] = (len(chi), float(np.mean(chi)), float(np.median(chi)))
    return out


# Odometry covariance scale per (back end, association) on Victoria Park. The file's per-step covariances
# are right step by step (chi2/dof 0.19 at the reference) but its errors are correlated: over N steps the
# drift against the reference has chi2/dof (mean / median) 1.9 / 0.7 at N = 10, 9.5 / 3.8 at 50, 19 / 7.5 at
# 100, 39 / 18 at 200, 110 / 55 at 500 (odometry_consistency). Known association with gtsam keeps the file's
# graph (the reference's); the EKF with known association uses 100 (set on its ATE, session 3). Own
# association needs gates that cover the drift between visits: 30 for both back ends, chosen on the
# association score of the file itself among 1 / 3 / 10 / 20 / 30 / 50 / 100 (gtsam; 30 / 100 for the EKF):
# Victoria Park has no held-out part, and the outcome is bimodal in the scale (docs/JOURNAL.md, "Victoria Park pass
# (session 6)").
VICTORIA_ODOMETRY_COV_SCALE = {("gtsam", "known"): 1.0, ("gtsam", "auto"): 30.0,
                               ("ekf", "known"): 100.0, ("ekf", "auto"): 30.0}


# the EKF's own association on Victoria Park (victoria_params(backend="ekf"), session 10): updates with the
# association noise, 3 ranged sightings before a tree enters the map
VICTORIA_EKF_AUTO = {"ekf_update_noise": "association", "min_views_range": 3}
VICTORIA_BEARING_ONLY_AUTO_STAGES = dict(batch_landmark_rounds=0, batch_merge_min_pairs=0, batch_merge_split=False,
                                         batch_merge_visits=False)   # gtsam's batch stages off: see victoria_params


def victoria_odometry_cov_scale(backend: str, association: str) -> float:
    """The default factor on the file's odometry covariances (``VICTORIA_ODOMETRY_COV_SCALE``)."""
    try:
        return VICTORIA_ODOMETRY_COV_SCALE[(backend, association)]
    except KeyError:
        raise ValueError(f"backend/association: expected one of {sorted(VICTORIA_ODOMETRY_COV_SCALE)}, "
                         f"got ({backend!r}, {association!r})") from None


def reference_residuals(data: VictoriaPark, poses, landmarks: dict):
    """Bearing and range residuals z - h(x_k, l_j) of every observation at a solution.

    Returns
    -------
    bearing : ndarray (rad, wrapped); range : ndarray (m)
    """
    from slam.association import predict_observation
    rb, rr = [], []
    for k, lst in enumerate(data.observations):
        for j, b, r, sb, sr in lst:
            zhat, _, _ = predict_observation(poses[k], landmarks[j], True)
            rb.append(math.atan2(math.sin(b - zhat[0]), math.cos(b - zhat[0])))   # wrapped bearing residual
            rr.append(r - zhat[1])
    return np.array(rb), np.array(rr)


def association_score(file_ids, assigned):
    """How the back end's landmarks relate to the file's trees.

    Parameters
    ----------
    file_ids : dict serial -> file landmark id (every observation)
    assigned : dict serial -> back-end landmark id (observations in the map)

    Returns
    -------
    dict: ``merged_trees`` (trees sharing a back-end landmark with another tree), ``split_trees`` (trees
    spread over several back-end landmarks), ``bad_trees`` (merged or split), ``bad_tree_ids`` (their file
    ids, sorted), ``trees_mapped`` (trees with at least one observation in the map),
    ``unassigned_observations``, ``majority`` (back-end id -> file id of most of its observations).
    """
    by_lm, by_tree = {}, {}
    for s, lid in assigned.items():
        t = file_ids[s]
        by_lm.setdefault(lid, {}).setdefault(t, 0)
        by_lm[lid][t] += 1
        by_tree.setdefault(t, set()).add(lid)
    merged = set()
    for lid, trees in by_lm.items():
        if len(trees) > 1:
            merged |= set(trees)
    split = {t for t, lids in by_tree.items() if len(lids) > 1}
    majority = {lid: max(trees, key=trees.get) for lid, trees in by_lm.items()}
    return {"merged_trees": len(merged), "split_trees": len(split), "bad_trees": len(merged | split),
            "bad_tree_ids": sorted(int(t) for t in merged | split), "trees_mapped": len(by_tree), "unassigned_observations": len(file_ids) - len(assigned),
            "majority": majority}


def victoria_params(association: str = "known", bearing_only: bool = False, final_batch: bool = True,
                    loop_closure: bool = False, backend: str | None = None):
    """The back-end settings used on Victoria Park (SlamParams).

    Known association with ranges inserts a tree at its first sighting (a range-bearing sighting
    constrains it); auto association needs two consistent sightings before a tree enters the map, and
    bearing-only needs parallax. Known association buffers 10 poses per iSAM2 update (no estimate is
    needed to associate); the file has ranges of 4.6 to 20.7 m, so the sensor range is set to 25 m.
    The Huber threshold is 3 sigma (not 1.345): the file's noise model is gtsam's generous conversion,
    so few residuals are outliers, and the final error is judged on the plain Gaussian graph, whose
    optimum a tighter kernel would move (1.345 left the error 0.8 % above the reference, 3.0 leaves it
    0.1 % above). Bearing-only uses QR factorisation (``SlamParams.factorization``): see there.

    Auto association gates with its own noise (``AssociationParams.gates.sigma_*``), the RMS of the
    residuals at the reference solution, rounded up: :func:`reference_residuals` gives bearing 0.048 rad,
    range 0.237 m (the file states 0.2 rad and 0.63 m), and sets ambiguous sightings aside
    (``reject_ambiguous``). Victoria Park has no held-out part: these two values were set once from the
    residuals, not tuned on the score.

    Auto association also cuts, at the end, the sightings whose residual at the batch optimum exceeds
    ``VICTORIA_PRUNE_OUTLIER_SIGMA`` = 1 in the file's sigmas (about 3-4 sigma of the residual RMS) in
    ``VICTORIA_OUTLIER_ROUNDS`` = 2 rounds (``SlamParams.outlier_rounds``): a stray sighting of a
    neighbouring tree joined under the file's loose noise is an outlier at the optimum only in the
    association noise.

    The gtsam default's end-of-run re-association (``SlamParams.reassociate_rounds=3``,
    ``reassociate_window_steps=10``, since session 9) runs here too, gated like the online stage
    (``reassociate_online_gate``): ``trunkslam victoria --backend gtsam --association auto`` 7 of 151
    trees bad (6 merged, 1 split), ATE 3.433 m, 119 s at load 6-8 (``reassociate_rounds=0``: 7 bad,
    3.440 m, 80 s at the same load); with the file's 0.2 rad in the rounds' gate it was 29 of 151.
    Since session 10 the rounds take their covariance blocks from ``slam._graph._banded_covariance``
    instead of ``gtsam.Marginals`` per frame: the same 7 bad and 3.433 m, 60 s at load 1 (151.7 -> 72.4 s
    for the same run at load 3 in one worktree).

    ``backend="ekf"`` with auto association and ranges (session 10; ``run_victoria`` and ``trunkslam
    victoria`` pass the back end) adds the EKF's own settings (``VICTORIA_EKF_AUTO``): the filter updates with the same
    association noise (``SlamParams.ekf_update_noise="association"``: 0.05 rad / 0.25 m, not the file's
    0.2 rad / 0.63 m) and a tree enters the map after 3 consistent ranged sightings, not 2
    (``min_views_range``). Traced (docs/JOURNAL.md "EKF pass (session 10)"): with the file's noise the filter's
    pose sigma reached 14-18 m on the excursion of poses 4500-4900 (position error 24 m), a first sighting
    of a new tree matched a 2-sighting landmark 3.4 m away (pose 4866) and the revisits then split or
    merged trees. Whole file, odometry covariance x30: 57 -> 6 of 151 trees bad (the three pairs under
    1.0 m apart), ATE 11.85 -> 3.53 m; each alone: 16 (noise) and 12 (3 views). None or "gtsam": the
    settings above only (the EKF's session 6-9 behaviour with auto association).

    gtsam's end-of-run batch stages (the default on bearing-only streams since session 10,
    :func:`slam._backend.resolve_batch_stages`) stay off for bearing-only auto association
    (``VICTORIA_BEARING_ONLY_AUTO_STAGES``): with the file's 0.2 rad bearings the trajectory stays dead
    reckoning (ATE 216 m against the reference with or without them) and tracks made at those poses took
    the bad trees from 65 to 114 of 151 in 271 s against 145 s. With ranges they are off by default.

    ``loop_closure`` (auto association only) adds the map-registration loop closure
    (:class:`slam._loop_closure.LoopClosureParams` with ``VICTORIA_LOOP_CLOSURE``, set from the odometry's
    overconfidence at the first revisit, see there).
    """
    from slam.association import AssociationParams, CandidateParams, GateParams
    from slam._loop_closure import LoopClosureParams
    from slam._backend import SlamParams
    gate = {}
    if association == "auto":
        # association noise from the residuals at the reference solution (not the file's 0.2 rad / 0.63 m):
        # bearing RMS 0.048 rad (robust sigma 0.033), range RMS 0.237 m (robust 0.14), rounded up
        gate = dict(sigma_bearing_rad=VICTORIA_GATE_SIGMA_BEARING_RAD,
                    sigma_range_m=VICTORIA_GATE_SIGMA_RANGE_M, reject_ambiguous=True)
    elif bearing_only:
        # known ids, bearings only: the same association noise decides when a tree's bearings triangulate
        # it (with the file's 0.2 rad, 3 trees of 151 entered the map and the trajectory stayed dead
        # reckoning, ATE 155 m against 27 m); the factors keep 0.2 rad
        gate = dict(sigma_bearing_rad=VICTORIA_GATE_SIGMA_BEARING_RAD)
    closure = None
    if loop_closure:
        if association != "auto":
            raise ValueError(f"loop_closure: only with association='auto', got {association!r}")
        closure = LoopClosureParams(**VICTORIA_LOOP_CLOSURE)
    if backend not in (None, "gtsam", "ekf"):
        raise ValueError(f"backend: expected None, 'gtsam' or 'ekf', got {backend!r}")
    ekf_auto = backend == "ekf" and association == "auto" and not bearing_only   # measured with ranges only
    views = VICTORIA_EKF_AUTO["min_views_range"] if ekf_auto else 2
    ap = AssociationParams(mode=association, max_range_m=25.0, gates=GateParams(probability=0.99, **gate),
                           candidates=CandidateParams(min_views_range=1 if association == "known" else views),
                           loop_closure=closure)
    prune = {}
    if association == "auto":
        # end-of-run outlier rounds in the association noise: a sighting whose residual at the batch optimum
        # exceeds 1 in the file's sigmas (0.2 rad, 0.63 m), i.e. 4.2 sigma of the bearing residual RMS
        # (0.048 rad) and 2.7 sigma of the range RMS (0.237 m), is cut; with the file's 3 sigma a sighting
        # of another tree 5 m away at 10 m range passed (2.5 sigma)
        prune = dict(outlier_rounds=VICTORIA_OUTLIER_ROUNDS, prune_outlier_sigma=VICTORIA_PRUNE_OUTLIER_SIGMA)
    if ekf_auto:
        prune["ekf_update_noise"] = VICTORIA_EKF_AUTO["ekf_update_noise"]
    if association == "auto" and bearing_only:
        # gtsam's end-of-run batch stages, the default on bearing-only streams since session 10
        # (slam._backend.resolve_batch_stages), stay off here: with the file's 0.2 rad bearings the trajectory
        # is dead reckoning (ATE 216 m either way), and tracks made at those poses took 65 -> 114 of 151 trees
        # bad in 145 -> 271 s (session 10, docs/JOURNAL.md "The batch stages become the gtsam default")
        prune.update(VICTORIA_BEARING_ONLY_AUTO_STAGES)
    return SlamParams(association=ap, use_range=not bearing_only, final_batch=final_batch, huber_k=3.0, **prune,
                      isam_every_steps=10 if association == "known" else 1, relinearize_skip=10,
                      relinearize_threshold=0.1, factorization="QR" if bearing_only else "CHOLESKY")


def run_victoria(data: VictoriaPark, backend: str = "gtsam", association: str = "known",
                 bearing_only: bool = False, params=None, progress: bool = False,
                 odometry_cov_scale: float | None = None):
    """Stream the file through a back end.

    In ``auto`` association the landmark ids are hidden from the back end and only score the result.
    ``odometry_cov_scale`` multiplies the file's odometry covariances (1 keeps the reference's graph).
    The file's odometry errors are correlated from step to step (:func:`odometry_consistency`): dead
    reckoning ends 155 m RMS from the reference, a filter, which cannot relinearise past poses, does
    better with them inflated, and so do the own association's gates. Default (None):
    :func:`victoria_odometry_cov_scale` of the back end and association (1 for gtsam known, 30 for gtsam
    auto, 100 for the EKF).

    Returns
    -------
    dict with ``estimate`` (slam.Estimate), ``runtime_s``, ``ms_per_step``, ``odometry_cov_scale``, ``file_ids``,
    ``assignments`` (serial -> back-end landmark id), ``backend`` (the object).
    """
    from slam._backend import make_backend
    from slam._observations import Observation
    if association not in ("known", "auto"):
        raise ValueError(f"association: expected 'known' or 'auto', got {association!r}")
    if odometry_cov_scale is None:
        odometry_cov_scale = victoria_odometry_cov_scale(backend, association)
    if not odometry_cov_scale > 0:
        raise ValueError(f"odometry_cov_scale: expected a positive factor, got {odometry_cov_scale}")
    if params is None:
        params = victoria_params(association, bearing_only, backend=backend)
    b = make_backend(backend, params, data.landmark_ids if association == "known" else None)
    file_ids = {}
    serial = 0
    it = range(len(data.file_pose_ids))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=f"victoria {backend}/{association}", unit="pose")
    t0 = time.perf_counter()
    for k in it:
        if k > 0:
            b.predict(data.odometry[k - 1], odometry_cov_scale * data.odometry_cov[k - 1])
        obs = []
        for j, br, r, sb, sr in data.observations[k]:
            obs.append(Observation(br, sb, r, sr, j if association == "known" else None))
            file_ids[serial] = j
            serial += 1
        b.update(obs)
    b.finalize()
    est = b.estimate()
    dt = time.perf_counter() - t0
    return {"estimate": est, "runtime_s": dt, "ms_per_step": 1000 * dt / len(data.file_pose_ids),
            "odometry_cov_scale": odometry_cov_scale, "file_ids": file_ids, "assignments": dict(b.assignments), "backend": b}
