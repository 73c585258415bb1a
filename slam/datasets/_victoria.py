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
           "fill_missing_landmarks", "reference_residuals",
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
# graph (the reference's); the EKF with known association uses 100 (set on its ATE). Own association needs
# gates that cover the drift between visits: 30 for both back ends, chosen on the association score of the
# file itself among 1 / 3 / 10 / 20 / 30 / 50 / 100 (gtsam; 30 / 100 for the EKF): Victoria Park has no
# held-out part, and the outcome is bimodal in the scale.
VICTORIA_ODOMETRY_COV_SCALE = {("gtsam", "known"): 1.0, ("gtsam", "auto"): 30.0,
                               ("ekf", "known"): 100.0, ("ekf", "auto"): 30.0}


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
    from slam._params import SlamParams
    if association not in ("known", "auto"):
        raise ValueError(f"association: expected 'known' or 'auto', got {association!r}")
    if odometry_cov_scale is None:
        odometry_cov_scale = victoria_odometry_cov_scale(backend, association)
    if not odometry_cov_scale > 0:
        raise ValueError(f"odometry_cov_scale: expected a positive factor, got {odometry_cov_scale}")
    if params is None:
        params = SlamParams.victoria_park(association, bearing_only, backend=backend)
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
