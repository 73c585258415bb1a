"""What the SLAM back ends share: the estimate, the back-end interface and small functions on poses and sightings."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from slam.association import predict_observation
from slam._observations import Observation, check_observations
from slam._params import SlamParams

__all__ = ["Estimate", "Backend", "check_odometry", "compose", "strip_range", "sighting_residuals",
           "landmarks_to_prune"]


@dataclass
class Estimate:
    """What a back end knows now.

    Attributes
    ----------
    poses : ndarray, shape (N, 3)
        One pose per frame so far (EKF: filtered at that frame; gtsam: smoothed).
    landmarks : dict
        ``{landmark_id: (xy (2,), cov (2, 2))}``.
    pose_covariances : ndarray, shape (N, 3, 3) or None
        Marginal covariance of each pose (EKF: filtered; gtsam: only when asked for).
    n_obs : dict
        ``{landmark_id: number of observations used}``.
    """

    poses: np.ndarray
    landmarks: dict
    pose_covariances: np.ndarray | None = None
    n_obs: dict = field(default_factory=dict)


@runtime_checkable
class Backend(Protocol):
    """The interface both back ends implement."""

    def predict(self, odometry, covariance=None) -> None:
        """Move by ``odometry`` = (dx, dy, dtheta) in the previous robot frame (covariance 3x3 optional)."""

    def update(self, observations) -> list:
        """Use one frame of observations; return the landmark id given to each (None: not in the map yet)."""

    def estimate(self, pose_covariances: bool = False) -> Estimate:
        """The current estimate."""

    def current_pose(self) -> np.ndarray:
        """The estimate of the latest pose (x, y, theta), cheap (no full trajectory)."""

    def finalize(self) -> None:
        """End of the run (gtsam: optional batch optimisation)."""


def check_odometry(odometry, covariance=None):
    """Validate one odometry step; return (u (3,), Q_u (3, 3) or None)."""
    u = np.asarray(odometry, dtype=float).reshape(-1)
    if u.shape != (3,):
        raise ValueError(f"odometry: expected (dx, dy, dtheta), 3 numbers, got shape {np.shape(odometry)}")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"odometry: expected finite (dx m, dy m, dtheta rad), got {u.tolist()}")
    if covariance is None:
        return u, None
    Q = np.asarray(covariance, dtype=float)
    if Q.shape != (3, 3) or not np.all(np.isfinite(Q)):
        raise ValueError(f"odometry covariance: expected a finite 3x3 matrix, got shape {Q.shape}")
    Q = 0.5 * (Q + Q.T)
    if np.min(np.linalg.eigvalsh(Q)) <= 0:
        raise ValueError("odometry covariance: expected a positive definite matrix; its eigenvalues are "
                         f"{np.linalg.eigvalsh(Q).tolist()}")
    return u, Q


def compose(pose, u) -> np.ndarray:
    """pose (+) u: t' = t + R(theta) [dx, dy], theta' = wrap(theta + dtheta)."""
    x, y, th = (float(v) for v in pose)
    c, s = math.cos(th), math.sin(th)
    t = th + float(u[2])
    return np.array([x + c * u[0] - s * u[1], y + s * u[0] + c * u[1], math.atan2(math.sin(t), math.cos(t))])


def strip_range(observations, use_range: bool):
    """Bearing-only mode: drop the ranges of the observations."""
    obs = check_observations(observations)
    if use_range:
        return obs
    return [o if o.range is None else Observation(o.bearing, o.sigma_bearing, landmark_id=o.landmark_id)
            for o in obs]


def sighting_residuals(poses, xy, sightings) -> np.ndarray:
    """Largest whitened residual |z - h(x_k, l)| / sigma of each sighting (step, Observation) of a landmark."""
    out = np.empty(len(sightings))
    for n, (k, o) in enumerate(sightings):
        zhat, _, _ = predict_observation(poses[k], xy, o.has_range)
        rb = math.atan2(math.sin(o.bearing - zhat[0]), math.cos(o.bearing - zhat[0])) / o.sigma_bearing
        out[n] = abs(rb) if not o.has_range else max(abs(rb), abs(o.range - zhat[1]) / o.sigma_range)
    return out


def landmarks_to_prune(params: SlamParams, poses, landmarks: dict, sightings: dict, check_residuals: bool):
    """Auto association: the landmarks that are not kept at the end of a run.

    Parameters
    ----------
    params : SlamParams
    poses : (N, 3) estimated poses; landmarks : {id: xy}; sightings : {id: [(step, Observation), ...]}.
    check_residuals : bool
        Also judge the residuals (meaningful at a smoothed optimum, not for a filter's past poses).

    Notes
    -----
    1. With ``check_residuals``, a sighting is an inlier when its whitened residual is at most
       ``PruneParams.outlier_sigma``; a landmark with more than ``PruneParams.max_outlier_fraction`` outliers goes.
    2. A landmark with fewer than ``PruneParams.min_observations`` inliers goes (a false alarm that repeated
       a few times, never confirmed).
    3. A landmark whose inlier viewpoints all lie within ``PruneParams.min_baseline_m`` of the first goes
       (seen from one place only).
    """
    drop = []
    poses = np.asarray(poses, dtype=float)
    for lid, xy in landmarks.items():
        s = sightings.get(lid, [])
        if check_residuals and s:
            res = sighting_residuals(poses, np.asarray(xy, dtype=float), s)
            inl = [si for si, r in zip(s, res) if r <= params.prune.outlier_sigma]
            if len(s) - len(inl) > params.prune.max_outlier_fraction * len(s):
                drop.append(lid)
                continue
        else:
            inl = s
        if len(inl) < params.prune.min_observations:
            drop.append(lid)
            continue
        t = poses[[k for k, _ in inl], :2]
        if float(np.max(np.hypot(*(t - t[0]).T))) < params.prune.min_baseline_m:
            drop.append(lid)
    return drop
