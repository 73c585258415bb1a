"""EKF-SLAM on filterpy's ExtendedKalmanFilter: robot pose and landmark positions in one state.

State x = [x, y, theta, l1x, l1y, l2x, l2y, ...] (metres, radians), covariance P over all of it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from slam._association import Associator, predict_observation
from slam._backend import Estimate, SlamParams, check_odometry, compose, landmarks_to_prune, strip_range

__all__ = ["EkfSlam", "SlamEKF"]


class SlamEKF(ExtendedKalmanFilter):
    """filterpy's ExtendedKalmanFilter with a growing SLAM state and structured predict/update.

    The attributes are filterpy's: ``x`` (n, 1), ``P`` (n, n), ``F`` and ``Q`` (here the 3x3 robot block of
    the last prediction: the map block of F is the identity and of Q zero), ``R``, ``y``, ``S``, ``K`` of
    the last update. ``predict_odometry`` and ``update_landmarks`` replace filterpy's dense ``predict`` and
    ``update``, which cost O(n^3) per call on an n-dimensional state; these exploit the sparsity of F and H
    and cost O(n^2), the same equations.
    """

    def __init__(self, pose0, P0):
        super().__init__(dim_x=3, dim_z=1)
        self.x = np.asarray(pose0, dtype=float).reshape(3, 1).copy()
        self.P = np.asarray(P0, dtype=float).copy()
        self.index = {}                                    # landmark id -> column of l_x in x

    @property
    def n(self) -> int:
        """State dimension."""
        return self.x.shape[0]

    def predict_odometry(self, u, Q_u):
        """Propagate the state through one odometry step.

        Parameters
        ----------
        u : ndarray, shape (3,)
            (dx, dy, dtheta) in the robot frame of the previous pose.
        Q_u : ndarray, shape (3, 3)
            Covariance of u.

        Notes
        -----
        1. x_r' = f(x_r, u): t' = t + R(theta) [dx, dy]^T, theta' = wrap(theta + dtheta); landmarks static.
        2. F = df/dx_r = [[1, 0, -s dx - c dy], [0, 1, c dx - s dy], [0, 0, 1]], G = df/du = diag(R(theta), 1).
        3. Q = G Q_u G^T.
        4. P_rr' = F P_rr F^T + Q; P_rm' = F P_rm (the pose-map cross-covariances move with the pose);
           P_mm' = P_mm.
        """
        dx, dy, dth = (float(v) for v in u)
        th = float(self.x[2, 0])
        c, s = math.cos(th), math.sin(th)
        F = np.array([[1.0, 0.0, -s * dx - c * dy],
                      [0.0, 1.0, c * dx - s * dy],
                      [0.0, 0.0, 1.0]])                                # F = df/dx_r
        G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])   # G = df/du
        self.F = F
        self.Q = G @ Q_u @ G.T                                        # Q = G Q_u G^T
        self.x[0, 0] += c * dx - s * dy                               # t' = t + R(theta) [dx, dy]
        self.x[1, 0] += s * dx + c * dy
        self.x[2, 0] = math.atan2(math.sin(th + dth), math.cos(th + dth))   # theta' = wrap(theta + dtheta)
        P = self.P
        P_rr = F @ P[:3, :3] @ F.T + self.Q                           # P_rr' = F P_rr F^T + Q
        P[:3, :3] = 0.5 * (P_rr + P_rr.T)                             # exactly symmetric
        if self.n > 3:
            P[:3, 3:] = F @ P[:3, 3:]                                 # P_rm' = F P_rm
            P[3:, :3] = P[:3, 3:].T
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()

    def update_landmarks(self, z, R, H_small, cols):
        """One EKF update with a measurement that involves the pose and one landmark.

        Parameters
        ----------
        z : ndarray, shape (m,)
            Measurement; z[0] is a bearing.
        R : ndarray, shape (m, m)
            Its covariance.
        H_small : ndarray, shape (m, 5)
            dh/d[x_r, l] (the only non-zero columns of H).
        cols : ndarray of int, shape (5,)
            Those columns' indices in the state.

        Notes
        -----
        1. y = z - h(x) with the bearing residual wrapped to (-pi, pi] (a bearing near +-pi must not
           produce a 2 pi innovation).
        2. S = H P H^T + R, K = P H^T S^-1, x <- x + K y.
        3. P <- (I - K H) P (I - K H)^T + K R K^T, the Joseph form: a sum of symmetric positive
           semi-definite terms, so rounding cannot make P indefinite over thousands of updates, and valid for
           any gain. Computed with the sparse H: B = P - K (H P), then P' = B - (B H^T) K^T + K R K^T.
        """
        P = self.P
        PHT = P[:, cols] @ H_small.T                                  # P H^T (n, m)
        self.S = H_small @ PHT[cols, :] + R                           # S = H P H^T + R
        self.SI = np.linalg.inv(self.S)
        self.K = PHT @ self.SI                                        # K = P H^T S^-1
        zhat, _, _ = self._h(cols, z.shape[0] == 2)
        y = z - zhat
        y[0] = math.atan2(math.sin(y[0]), math.cos(y[0]))             # wrapped bearing residual
        self.y = y.reshape(-1, 1)
        self.x = self.x + self.K @ self.y                             # x <- x + K y
        self.x[2, 0] = math.atan2(math.sin(self.x[2, 0]), math.cos(self.x[2, 0]))
        B = P - self.K @ PHT.T                                        # B = (I - K H) P  (H P = (P H^T)^T)
        BHT = B[:, cols] @ H_small.T                                  # B H^T
        P_new = B - BHT @ self.K.T + self.K @ R @ self.K.T            # (I-KH) P (I-KH)^T + K R K^T
        self.P = 0.5 * (P_new + P_new.T)
        self.R = R
        self.z = z.copy()
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()
        return float(y @ self.SI @ y)

    def _h(self, cols, with_range):
        pose = self.x[:3, 0]
        l = self.x[cols[3:], 0]
        return predict_observation(pose, l, with_range)

    def add_landmark(self, landmark_id, xy, cov_rel):
        """Append a landmark with the cross-covariances of its initialisation.

        Parameters
        ----------
        landmark_id : int
        xy : ndarray, shape (2,)
            World position (triangulated relative to the current pose estimate).
        cov_rel : ndarray, shape (2, 2)
            Its uncertainty relative to the robot (triangulation / range-bearing noise), world axes.

        Notes
        -----
        l = g(x_r, m) = t + R(theta) m with m = R(theta)^T (xy - t) the point in the robot frame.
        G_x = dg/dx_r = [[1, 0, -s m_x - c m_y], [0, 1, c m_x - s m_y]], G_m = R(theta).
        P_ll = G_x P_rr G_x^T + G_m Sigma_m G_m^T (= cov_rel in world axes), P_l* = G_x P_r*:
        the new landmark inherits the pose's correlation with everything else.
        """
        t = self.x[:2, 0]
        th = float(self.x[2, 0])
        c, s = math.cos(th), math.sin(th)
        d = np.asarray(xy, dtype=float) - t
        m = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])     # m = R^T (xy - t)
        G_x = np.array([[1.0, 0.0, -s * m[0] - c * m[1]],
                        [0.0, 1.0, c * m[0] - s * m[1]]])             # G_x = dg/dx_r
        n = self.n
        P_lx = G_x @ self.P[:3, :]                                    # P_l* = G_x P_r*  (2, n)
        P_ll = G_x @ self.P[:3, :3] @ G_x.T + cov_rel                 # P_ll = G_x P_rr G_x^T + G_m S_m G_m^T
        P = np.zeros((n + 2, n + 2))
        P[:n, :n] = self.P
        P[n:, :n] = P_lx
        P[:n, n:] = P_lx.T
        P[n:, n:] = 0.5 * (P_ll + P_ll.T)
        self.P = P
        self.x = np.vstack([self.x, np.asarray(xy, dtype=float).reshape(2, 1)])
        self.index[landmark_id] = n
        self.dim_x = n + 2
        self._I = np.eye(1)            # filterpy's dense identity is not used (see update_landmarks)

    def remove_landmark(self, landmark_id):
        """Marginalise a landmark out of the state: drop its two rows of x and rows/columns of P."""
        c = self.index.pop(landmark_id)
        keep = np.r_[0:c, c + 2:self.n]
        self.x = self.x[keep]
        self.P = self.P[np.ix_(keep, keep)]
        self.index = {lid: (k - 2 if k > c else k) for lid, k in self.index.items()}
        self.dim_x = self.n


class EkfSlam:
    """EKF-SLAM back end (``make_backend("ekf", ...)``).

    Parameters
    ----------
    params : SlamParams
    landmark_ids : iterable of int, optional
        Known association: allowed landmark ids.

    Notes
    -----
    Per frame: ``predict`` applies :meth:`SlamEKF.predict_odometry`; ``update`` associates the
    observations (:class:`slam.Associator`, gating with the joint pose-landmark covariance of the filter),
    applies one sequential update per matched observation, then initialises the landmarks promoted from
    candidate tracks (:meth:`SlamEKF.add_landmark`). The trajectory is the filtered pose of each frame.
    """

    def __init__(self, params: SlamParams, landmark_ids=None):
        self.params = params
        P0 = np.diag(np.square(np.asarray(params.prior_sigmas, dtype=float)))
        self.kf = SlamEKF(np.asarray(params.initial_pose, dtype=float), P0)
        ap = params.association
        if ap.max_init_sigma_m > params.ekf_max_init_sigma_m:
            ap = replace(ap, max_init_sigma_m=params.ekf_max_init_sigma_m)
        self.assoc = Associator(ap, landmark_ids)
        self.step = 0
        self._poses = [self.kf.x[:3, 0].copy()]
        self._pose_covs = [self.kf.P[:3, :3].copy()]
        self.n_obs: dict[int, int] = {}
        self.serial = 0
        self._odo = np.asarray(params.initial_pose, dtype=float).copy()   # dead-reckoned pose
        self.assignments: dict[int, int] = {}          # observation serial -> landmark id
        self._sightings: dict[int, list] = {}          # landmark id -> [(step, Observation, serial)]
        self.pruned: list[int] = []                     # landmarks dropped by finalize()

    def predict(self, odometry, covariance=None) -> None:
        """Odometry prediction; see :meth:`SlamEKF.predict_odometry`."""
        u, Q_u = check_odometry(odometry, covariance)
        if Q_u is None:
            Q_u = self.params.odometry.covariance(u)
        self._odo = compose(self._odo, u)
        if self.params.ekf_drift_model:
            self.assoc.motion(self._odo, Q_u)           # drift model of the candidate tracks
        self.kf.predict_odometry(u, Q_u)
        self.step += 1
        self._poses.append(self.kf.x[:3, 0].copy())
        self._pose_covs.append(self.kf.P[:3, :3].copy())

    def _landmark_table(self):
        kf = self.kf
        out = {}
        for lid, c in kf.index.items():
            out[lid] = (kf.x[c:c + 2, 0], kf.P[c:c + 2, c:c + 2], kf.P[:3, c:c + 2])
        return out

    def update(self, observations) -> list:
        """Associate and apply one frame of observations; return the landmark id of each (None: pending)."""
        obs = strip_range(observations, self.params.use_range)
        serials = list(range(self.serial, self.serial + len(obs)))
        self.serial += len(obs)
        out = [None] * len(obs)
        if obs:
            kf = self.kf
            res = self.assoc.associate(self.step, kf.x[:3, 0].copy(), kf.P[:3, :3].copy(),
                                       self._landmark_table(), obs, serials, self._odo)
            for i, lid in res.matches:
                o = obs[i]
                c = kf.index[lid]
                cols = np.array([0, 1, 2, c, c + 1])
                with_range = o.has_range
                _, H_x, H_l = kf._h(cols, with_range)
                if with_range:
                    z = np.array([o.bearing, o.range])
                    R = np.diag([o.sigma_bearing ** 2, o.sigma_range ** 2])
                else:
                    z = np.array([o.bearing])
                    R = np.array([[o.sigma_bearing ** 2]])
                kf.update_landmarks(z, R, np.hstack([H_x, H_l]), cols)
                out[i] = lid
                self.n_obs[lid] = self.n_obs.get(lid, 0) + 1
                self.assignments[serials[i]] = lid
                self._sightings.setdefault(lid, []).append((self.step, o, serials[i]))
            for nl in res.new_landmarks:
                if nl.landmark_id in kf.index:
                    continue
                kf.add_landmark(nl.landmark_id, nl.xy, nl.cov)
                self.n_obs[nl.landmark_id] = len(nl.rays)
                for r in nl.rays:
                    self.assignments[r.serial] = nl.landmark_id
                    self._sightings.setdefault(nl.landmark_id, []).append((r.step, r.observation, r.serial))
                    if r.step == self.step:
                        out[serials.index(r.serial)] = nl.landmark_id
        self._poses[-1] = self.kf.x[:3, 0].copy()
        self._pose_covs[-1] = self.kf.P[:3, :3].copy()
        return out

    def current_pose(self) -> np.ndarray:
        """The filtered pose of the latest frame (x, y, theta), O(1)."""
        return self.kf.x[:3, 0].copy()

    def estimate(self, pose_covariances: bool = True) -> Estimate:
        """Filtered poses of every frame, current landmark means and marginal covariances."""
        kf = self.kf
        lms = {lid: (kf.x[c:c + 2, 0].copy(), kf.P[c:c + 2, c:c + 2].copy()) for lid, c in kf.index.items()}
        return Estimate(np.array(self._poses), lms, np.array(self._pose_covs), dict(self.n_obs))

    def finalize(self) -> None:
        """Auto association: drop the landmarks with too few sightings or seen from one place only
        (:func:`slam._backend.landmarks_to_prune` without the residual test: a filter's past poses are
        not smoothed); the trajectory is left as filtered."""
        if self.params.association.mode != "auto":
            return
        kf = self.kf
        lms = {lid: kf.x[c:c + 2, 0] for lid, c in kf.index.items()}
        sightings = {lid: [(k, o) for k, o, _ in s] for lid, s in self._sightings.items()}
        for lid in landmarks_to_prune(self.params, np.array(self._poses), lms, sightings, check_residuals=False):
            kf.remove_landmark(lid)
            self.n_obs.pop(lid, None)
            for _, _, serial in self._sightings.pop(lid, []):
                self.assignments.pop(serial, None)
            self.pruned.append(lid)
