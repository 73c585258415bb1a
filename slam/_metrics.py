"""Trajectory and map metrics of a SLAM run (the keys of ``metrics.json`` in docs/formats.md)."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["anchor_to_first", "align_se2", "ate_rmse", "rpe_per_metre", "map_metrics", "pose_nees",
           "path_length", "dead_reckoning", "evaluate_run", "METRIC_KEYS"]

METRIC_KEYS = ("ate_rmse_m", "ate_rmse_aligned_m", "rpe_trans_per_m", "map_rmse_m", "landmarks",
               "spurious_landmarks", "trees_seen", "trees_mapped", "odometry_ate_rmse_m", "nees_pose_mean",
               "runtime_s", "ms_per_step", "distance_m")


def _poses(a, name):
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected poses of shape (N, 3) (x, y, theta), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite poses, got NaN/inf")
    return arr


def _pair(est, true):
    e, t = _poses(est, "estimate"), _poses(true, "truth")
    if len(e) != len(t) or len(e) == 0:
        raise ValueError(f"estimate and truth: expected the same number (> 0) of poses, got {len(e)} and "
                         f"{len(t)}")
    return e, t


def _se2(x, y, th):
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def _apply(T, poses):
    xy = poses[:, :2] @ T[:2, :2].T + T[:2, 2]
    th = poses[:, 2] + math.atan2(T[1, 0], T[0, 0])
    return np.column_stack([xy, np.arctan2(np.sin(th), np.cos(th))])


def anchor_to_first(est, true):
    """The SE(2) transform T (3x3) that puts the first estimated pose on the first true pose.

    T = T_true[0] T_est[0]^-1, applied to every estimated pose (and landmark).
    """
    e, t = _pair(est, true)
    return _se2(*t[0]) @ np.linalg.inv(_se2(*e[0]))


def align_se2(est_xy, true_xy):
    """Least-squares rigid 2-D alignment (rotation + translation, no scale) of est onto true (Umeyama).

    Returns T (3x3) minimising sum |R e_i + t - g_i|^2: R from the SVD of the centred cross-covariance.
    """
    a = np.asarray(est_xy, dtype=float)
    b = np.asarray(true_xy, dtype=float)
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    C = (b - mb).T @ (a - ma)                                     # cross-covariance
    U, _, Vt = np.linalg.svd(C)
    D = np.diag([1.0, np.sign(np.linalg.det(U @ Vt))])          # no reflection
    R = U @ D @ Vt
    T = np.eye(3)
    T[:2, :2] = R
    T[:2, 2] = mb - R @ ma
    return T


def ate_rmse(est, true, aligned: bool = False) -> float:
    """Absolute trajectory error RMSE of the positions, metres.

    ``aligned=False``: first pose anchored at the truth (no alignment); True: after SE(2) alignment.
    """
    e, t = _pair(est, true)
    T = align_se2(e[:, :2], t[:, :2]) if aligned else anchor_to_first(e, t)
    d = _apply(T, e)[:, :2] - t[:, :2]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))       # sqrt(mean |p_est - p_true|^2)


def path_length(poses) -> float:
    """Length of the path through the positions, metres."""
    p = _poses(poses, "poses")
    return float(np.sum(np.hypot(*np.diff(p[:, :2], axis=0).T))) if len(p) > 1 else 0.0


def rpe_per_metre(est, true, delta_m: float = 10.0) -> float:
    """Relative translation error per metre travelled.

    For each i, j is the first pose at least ``delta_m`` further along the true path;
    error_i = |(T_est_i^-1 T_est_j).t - (T_true_i^-1 T_true_j).t| / (path length i -> j); the mean over i.
    NaN if the path is shorter than ``delta_m``.
    """
    e, t = _pair(est, true)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(t[:, :2], axis=0).T))])
    errs = []
    for i in range(len(t)):
        j = int(np.searchsorted(s, s[i] + delta_m))
        if j >= len(t):
            break
        rel_e = np.linalg.inv(_se2(*e[i])) @ _se2(*e[j])
        rel_t = np.linalg.inv(_se2(*t[i])) @ _se2(*t[j])
        errs.append(np.hypot(*(rel_e[:2, 2] - rel_t[:2, 2])) / (s[j] - s[i]))
    return float(np.mean(errs)) if errs else float("nan")


def dead_reckoning(odometry, initial_pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Poses (N + 1, 3) from chaining odometry steps (dx, dy, dtheta) in the previous robot frame."""
    u = np.asarray(odometry, dtype=float).reshape(-1, 3)
    p = np.array(initial_pose, dtype=float)
    out = [p.copy()]
    for dx, dy, dth in u:
        c, s = math.cos(p[2]), math.sin(p[2])
        p = np.array([p[0] + c * dx - s * dy, p[1] + s * dx + c * dy, math.atan2(math.sin(p[2] + dth),
                                                                              math.cos(p[2] + dth))])
        out.append(p)
    return np.array(out)


def map_metrics(landmarks_xy, trees_xy, T=None, radius_m: float = 2.0):
    """Match landmarks to true trees one-to-one within ``radius_m`` (Hungarian on distance).

    Parameters
    ----------
    landmarks_xy : (M, 2) estimated landmarks; trees_xy : (K, 2) true trees;
    T : 3x3 transform applied to the landmarks first (the anchoring of the trajectory), optional.

    Returns
    -------
    dict with map_rmse_m (NaN if nothing matched), landmarks, spurious_landmarks (no tree within
    ``radius_m``), trees_mapped, and ``match`` (landmark index -> tree index).
    """
    lm = np.asarray(landmarks_xy, dtype=float).reshape(-1, 2)
    tr = np.asarray(trees_xy, dtype=float).reshape(-1, 2)
    if T is not None and len(lm):
        lm = lm @ T[:2, :2].T + T[:2, 2]
    if len(lm) == 0 or len(tr) == 0:
        return {"map_rmse_m": float("nan"), "landmarks": int(len(lm)), "spurious_landmarks": int(len(lm)),
                "trees_mapped": 0, "match": {}}
    D = np.hypot(lm[:, None, 0] - tr[None, :, 0], lm[:, None, 1] - tr[None, :, 1])
    cost = np.where(D <= radius_m, D, 1e9)
    rows, cols = linear_sum_assignment(cost)
    match = {int(r): int(c) for r, c in zip(rows, cols) if D[r, c] <= radius_m}
    d = np.array([D[r, c] for r, c in match.items()])
    return {"map_rmse_m": float(np.sqrt(np.mean(d ** 2))) if len(d) else float("nan"),
            "landmarks": int(len(lm)), "spurious_landmarks": int(np.sum(D.min(axis=1) > radius_m)),
            "trees_mapped": int(len(match)), "match": match}


def pose_nees(est, cov, true) -> np.ndarray:
    """Normalised estimation error squared of each pose: e^T P^-1 e, e = est - true (angle wrapped)."""
    e, t = _pair(est, true)
    P = np.asarray(cov, dtype=float)
    if P.shape != (len(e), 3, 3):
        raise ValueError(f"cov: expected shape ({len(e)}, 3, 3), got {P.shape}")
    d = e - t
    d[:, 2] = np.arctan2(np.sin(d[:, 2]), np.cos(d[:, 2]))
    return np.einsum("ni,ni->n", d, np.linalg.solve(P, d[:, :, None])[:, :, 0])


def evaluate_run(poses, true_poses, odometry, landmarks: dict, trees_xy, trees_seen: int,
                 pose_covariances=None, runtime_s: float = float("nan"), radius_m: float = 2.0,
                 rpe_delta_m: float = 10.0):
    """All metrics of docs/formats.md's metrics.json for one run.

    Parameters
    ----------
    poses, true_poses : (N, 3); odometry : (N - 1, 3) the odometry the back end got;
    landmarks : {id: (xy, cov)}; trees_xy : (K, 2) true trees (or reference landmarks);
    trees_seen : number of true trees observed at least once; pose_covariances : (N, 3, 3) or None;
    runtime_s : wall time of the back end.
    true_poses and trees_xy may be None (a recorded sequence without ground truth or without a map of
    its trees): the metrics that need them are NaN.

    Returns
    -------
    dict with exactly ``METRIC_KEYS`` (NaN where undefined, e.g. NEES without covariances), and the map
    matching under the private key ``"_match"`` (landmark id -> tree index), for the writers.
    """
    nan = float("nan")
    ids = list(landmarks)
    if true_poses is None:
        e = _poses(poses, "estimate")
        n_steps = max(len(e) - 1, 1)
        out = dict.fromkeys(METRIC_KEYS, nan)
        out.update({"landmarks": len(ids), "runtime_s": float(runtime_s),
                    "ms_per_step": float(runtime_s) * 1000.0 / n_steps, "_match": {}})
        return out
    e, t = _pair(poses, true_poses)
    T = anchor_to_first(e, t)
    lm_xy = np.array([landmarks[i][0] for i in ids]).reshape(-1, 2)
    if trees_xy is None:
        mm = {"map_rmse_m": nan, "landmarks": len(ids), "spurious_landmarks": nan, "trees_mapped": nan,
              "match": {}}
        trees_seen = nan
    else:
        mm = map_metrics(lm_xy, trees_xy, T, radius_m)
    odo = dead_reckoning(odometry, t[0])
    nees = (float(np.mean(pose_nees(e, pose_covariances, t))) if pose_covariances is not None
            else float("nan"))
    n_steps = max(len(e) - 1, 1)
    out = {"ate_rmse_m": ate_rmse(e, t), "ate_rmse_aligned_m": ate_rmse(e, t, aligned=True),
           "rpe_trans_per_m": rpe_per_metre(e, t, rpe_delta_m), "map_rmse_m": mm["map_rmse_m"],
           "landmarks": mm["landmarks"], "spurious_landmarks": mm["spurious_landmarks"],
           "trees_seen": trees_seen if trees_xy is None else int(trees_seen), "trees_mapped": mm["trees_mapped"],
           "odometry_ate_rmse_m": ate_rmse(odo, t), "nees_pose_mean": nees,
           "runtime_s": float(runtime_s), "ms_per_step": float(runtime_s) * 1000.0 / n_steps,
           "distance_m": path_length(t)}
    out["_match"] = {ids[k]: v for k, v in mm["match"].items()}
    return out
