"""EKF-SLAM on filterpy's ExtendedKalmanFilter: robot pose and landmark positions in one state.

State x = [x, y, theta, l1x, l1y, l2x, l2y, ..., c1x, c1y, c1theta, ...] (metres, radians), covariance P
over all of it: the robot pose, the mapped landmarks and clones of the poses at which sightings of
not-yet-mapped landmarks were made (stochastic cloning, used to initialise those landmarks consistently).

Besides x and P the filter keeps N (n, 3), a basis of the unobservable subspace of its linearised system
(global translation and rotation of the whole state, Huang, Mourikis and Roumeliotis 2008, 2010), used by
the first-estimates Jacobian ("fej") and observability-constrained ("oc") variants; the right-invariant
variant ("invariant", Barrau and Bonnabel 2015) re-reads P at each new estimate instead
(``SlamParams.ekf_linearisation``; :class:`SlamEKF`, Notes).
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from slam.association import Associator, DriftModel, Ray, association_noise, predict_observation, triangulate
from slam._backend import Estimate, SlamParams, check_odometry, compose, landmarks_to_prune, strip_range

__all__ = ["EkfSlam", "SlamEKF", "resolve_linearisation"]

LINEARISATIONS = ("standard", "fej", "oc", "invariant")


def resolve_linearisation(params: SlamParams) -> str:
    """The linearisation an :class:`EkfSlam` runs with (``SlamParams.ekf_linearisation``, None resolved).

    Parameters
    ----------
    params : SlamParams

    Returns
    -------
    str
        ``params.ekf_linearisation`` when set; for None, "invariant" (the right-invariant EKF, Barrau and
        Bonnabel 2015) on bearing-only streams (``use_range`` False), with known and own association alike
        (own association since session 10: Monte Carlo held out, seeds 100..149, mean ATE 2.878 -> 2.192 m,
        better on 32 of 50 seeds), and "standard" with ranges (Victoria Park known: 3.52 -> 4.49 m with
        "invariant", session 4). ``ekf_linearisation="standard"`` gives the old own-association default.
    """
    if not isinstance(params, SlamParams):
        raise TypeError(f"params: expected SlamParams, got {type(params).__name__}")
    lin = params.ekf_linearisation
    if lin is not None:
        return lin
    return "standard" if params.use_range else "invariant"


def _null_rows(q, pose: bool) -> np.ndarray:
    """Rows of N for a block whose linearisation point is at position q: a translation by a moves the
    point by a, a rotation by d alpha about the origin by J q d alpha (J = [[0, -1], [1, 0]]) and turns a
    heading by d alpha: pose [[1, 0, -q_y], [0, 1, q_x], [0, 0, 1]], point its first two rows."""
    rows = np.array([[1.0, 0.0, -float(q[1])], [0.0, 1.0, float(q[0])], [0.0, 0.0, 1.0]])
    return rows if pose else rows[:2]


class SlamEKF(ExtendedKalmanFilter):
    """filterpy's ExtendedKalmanFilter with a growing SLAM state and structured predict/update.

    The attributes are filterpy's: ``x`` (n, 1), ``P`` (n, n), ``F`` and ``Q`` (here the 3x3 robot block of
    the last prediction: the map block of F is the identity and of Q zero), ``R``, ``y``, ``S``, ``K`` of
    the last update. ``predict_odometry`` and ``innovation`` + ``update_residual`` replace filterpy's dense ``predict`` and
    ``update``, which cost O(n^3) per call on an n-dimensional state; these exploit the sparsity of F and H
    and cost O(n^2), the same equations.

    Besides the landmarks (``index``: id -> column) the state may hold clones of past robot poses
    (``clones``: step -> column of its x): static copies x_c = x_r made at that step, whose correlations
    with the rest of the state the filter keeps, so that sightings made from them can be used later
    (:meth:`add_landmark_from_sightings`).

    Parameters
    ----------
    pose0 : array_like, shape (3,)
        Initial robot pose (x m, y m, theta rad).
    P0 : array_like, shape (3, 3)
        Its covariance.
    linearisation : str
        "standard": F and H at the latest estimates; "fej": first-estimates Jacobians; "oc": H at the
        latest estimates made observability-constrained; "invariant": the right-invariant EKF (Notes).

    Notes
    -----
    Consistency (Huang, Mourikis and Roumeliotis 2008, 2010). Bearings and ranges depend on the state only
    through l - t and theta, so a translation or a rotation of the whole state about the origin is
    unobservable: the nonlinear system has a 3-dimensional unobservable subspace. Its linearised
    counterpart is spanned by N_k (n, 3), with the rows :func:`_null_rows` of each block at its
    linearisation point. It stays unobservable for the EKF only if H_k N_k = 0 at every update and
    N_{k+1} = F_k N_k at every prediction. The standard EKF evaluates F_k at x_{k|k} and the H of step k
    at x_{k|k-1} (then at each sequential estimate), so N_{k+1} != F_k N_k: the filter gains information
    about the global heading that the measurements do not carry, and becomes overconfident.

    1. "fej": F_k at (x_{k|k-1}, x_{k+1|k}): F = [[1, 0, -(y_{k+1|k} - y_{k|k-1})], [0, 1, x_{k+1|k} -
       x_{k|k-1}], [0, 0, 1]] (the standard F has x_{k|k}), and every H of step k at the robot's prior
       x_{k|k-1}, a clone at the robot's prior of its step, a landmark at its first estimate. Then
       N_{k+1} = F_k N_k and H_k N_k = 0 exactly (the rotation column of a bearing row is
       a . J (l - t) - 1 = 0 with a = [-d_y, d_x] / r^2, d = l - t, when H and N use the same l and t).
       The innovation is still z - h(x) at the latest estimate.
    2. "oc": F as in "fej" (so N is the same), and H the standard Jacobian at the latest estimate
       projected onto the constraint: H* = H (I - N_c (N_c^T N_c)^-1 N_c^T) (N_c the rows of N of H's
       columns), the H* nearest to H in the Frobenius norm with H* N = 0 (the observability-constrained
       EKF of Huang et al. 2010 and Hesch et al. 2014). It needs no first estimate of a landmark's
       depth, which for a bearing-only landmark may be metres off.
    3. A block appended to the state by x_new = g(x) + e gets N_new = G N (G = dg/dx at the point where
       the filter linearised g): a clone N_r, a landmark inserted relative to the pose G_x N_r, a
       landmark initialised from its sightings -R1^-1 H1 N (:meth:`add_landmark_from_sightings`), a range
       bias 0.
    4. "invariant": the right-invariant EKF (Barrau and Bonnabel 2015, 2017). The state is read as an
       element of SE_{1+L}(2) x SE(2)^C: the robot's rotation acts on the robot position and on every
       landmark, each clone has its own; the error is xi with true = exp(xi) * estimate, i.e. to first order
       delta_p = xi_p + J p^ xi_theta (p a position, theta the heading that owns it), delta_theta =
       xi_theta. In xi the unobservable subspace is the same at every estimate (translation: xi_p = a;
       rotation: every xi_theta = alpha, xi_p = 0), so F and H at the latest estimates keep it. P is
       stored in delta coordinates at the current estimate, where the prediction and the update are
       exactly the standard ones (F_delta = T(x)^-1 F_xi T(x), H_delta = H_xi T(x) at the same x); what
       differs is the step after an update: the mean moves by the group exponential (p+ = R(phi) p +
       V(phi) rho, rho = delta_p - J p phi, phi = delta_theta of the owner) and P, kept in xi, is re-read
       at the new estimate: P <- A P A^T, A = T(x+)^-1 T(x) = I + sum_p e_p (J (p+ - p)) e_theta(p)^T
       (:meth:`_retract`). N is then the nullspace at the current estimate.
    In "standard" mode N is kept the same way but not used.

    References
    ----------
    G. P. Huang, A. I. Mourikis, S. I. Roumeliotis, "Analysis and improvement of the consistency of
    extended Kalman filter based SLAM", ICRA 2008; "Observability-based rules for designing consistent
    EKF SLAM estimators", IJRR 29(5), 2010. J. A. Hesch et al., "Consistency analysis and improvement of
    vision-aided inertial navigation", IEEE T-RO 30(1), 2014. A. Barrau, S. Bonnabel, "An EKF-SLAM
    algorithm with consistency properties", arXiv:1510.06263, 2015; "The invariant extended Kalman filter as
    a stable observer", IEEE TAC 62(4), 2017.
    """

    def __init__(self, pose0, P0, linearisation: str = "standard"):
        if linearisation not in LINEARISATIONS:
            raise ValueError(f"linearisation: expected one of {LINEARISATIONS}, got {linearisation!r}")
        super().__init__(dim_x=3, dim_z=1)
        self.x = np.asarray(pose0, dtype=float).reshape(3, 1).copy()
        self.P = np.asarray(P0, dtype=float).copy()
        self.linearisation = linearisation
        self.N = _null_rows(self.x[:2, 0], True)          # unobservable subspace (Notes); x_{0|-1} = x0
        self.index = {}                                    # landmark id -> column of l_x in x
        self.clones = {}                                   # step -> column of the cloned pose's x
        self.bias = {}                                     # landmark id -> column of its range bias b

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
        1. x_r' = f(x_r, u): t' = t + R(theta) [dx, dy]^T, theta' = wrap(theta + dtheta); landmarks and
           pose clones static.
        2. F = df/dx_r = [[1, 0, -s dx - c dy], [0, 1, c dx - s dy], [0, 0, 1]], G = df/du = diag(R(theta), 1).
        3. Q = G Q_u G^T.
        4. P_rr' = F P_rr F^T + Q; P_rm' = F P_rm (the pose-map cross-covariances move with the pose);
           P_mm' = P_mm.
        5. "fej" and "oc" (class Notes): F = [[1, 0, -(y' - y_{k|k-1})], [0, 1, x' - x_{k|k-1}], [0, 0, 1]],
           with (x_{k|k-1}, y_{k|k-1}) the position before this step's updates (kept in N's robot rows);
           then N_r' = F N_r = rows at (x', y').
        """
        dx, dy, dth = (float(v) for v in u)
        th = float(self.x[2, 0])
        c, s = math.cos(th), math.sin(th)
        F = np.array([[1.0, 0.0, -s * dx - c * dy],
                      [0.0, 1.0, c * dx - s * dy],
                      [0.0, 0.0, 1.0]])                                # F = df/dx_r
        G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])   # G = df/du
        self.Q = G @ Q_u @ G.T                                        # Q = G Q_u G^T
        self.x[0, 0] += c * dx - s * dy                               # t' = t + R(theta) [dx, dy]
        self.x[1, 0] += s * dx + c * dy
        self.x[2, 0] = math.atan2(math.sin(th + dth), math.cos(th + dth))   # theta' = wrap(theta + dtheta)
        if self.linearisation in ("fej", "oc"):
            q = self.anchor(0)                                        # (x_{k|k-1}, y_{k|k-1})
            F[0, 2] = -(self.x[1, 0] - q[1])                          # -(y_{k+1|k} - y_{k|k-1})
            F[1, 2] = self.x[0, 0] - q[0]                             # x_{k+1|k} - x_{k|k-1}
        self.N[:3] = _null_rows(self.x[:2, 0], True)                  # N_r' = F N_r (fej / oc: exactly)
        self.F = F
        P = self.P
        P_rr = F @ P[:3, :3] @ F.T + self.Q                           # P_rr' = F P_rr F^T + Q
        P[:3, :3] = 0.5 * (P_rr + P_rr.T)                             # exactly symmetric
        if self.n > 3:
            P[:3, 3:] = F @ P[:3, 3:]                                 # P_rm' = F P_rm
            P[3:, :3] = P[:3, 3:].T
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()

    def update_residual(self, y, R, H_small, cols) -> float:
        """One EKF update given the innovation: H is zero outside the columns ``cols``.

        Parameters
        ----------
        y : ndarray, shape (m,)
            Innovation z - h(x) (angles already wrapped).
        R : ndarray, shape (m, m)
            Measurement covariance.
        H_small : ndarray, shape (m, k)
            dh/dx restricted to the columns ``cols``.
        cols : ndarray of int, shape (k,)
            Those columns' indices in the state.

        Returns
        -------
        float
            The normalised innovation squared y^T S^-1 y.

        Notes
        -----
        1. S = H P H^T + R, K = P H^T S^-1, x <- x + K y.
        2. P <- (I - K H) P (I - K H)^T + K R K^T, the Joseph form: a sum of symmetric positive
           semi-definite terms, so rounding cannot make P indefinite over thousands of updates, and valid for
           any gain. Computed with the sparse H: B = P - K (H P), then P' = B - (B H^T) K^T + K R K^T.
        3. Headings of the pose and of the clones wrapped to (-pi, pi].
        """
        P = self.P
        PHT = P[:, cols] @ H_small.T                                  # P H^T (n, m)
        self.S = H_small @ PHT[cols, :] + R                           # S = H P H^T + R
        self.SI = np.linalg.inv(self.S)
        self.K = PHT @ self.SI                                        # K = P H^T S^-1
        self.y = np.asarray(y, dtype=float).reshape(-1, 1)
        B = P - self.K @ PHT.T                                        # B = (I - K H) P  (H P = (P H^T)^T)
        BHT = B[:, cols] @ H_small.T                                  # B H^T
        P_new = B - BHT @ self.K.T + self.K @ R @ self.K.T            # (I-KH) P (I-KH)^T + K R K^T
        self.P = 0.5 * (P_new + P_new.T)
        self._retract((self.K @ self.y)[:, 0])                        # x <- x + K y ("invariant": exp)
        self.R = R
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()
        yv = self.y[:, 0]
        return float(yv @ self.SI @ yv)

    def _owners(self):
        """Position columns (x column of each 2-vector) and the heading column that owns each (Notes, 4):
        the robot's for the robot and the landmarks, a clone's own for the clone."""
        pos = [0] + list(self.index.values()) + list(self.clones.values())
        own = [2] * (1 + len(self.index)) + [c + 2 for c in self.clones.values()]
        return np.array(pos, dtype=int), np.array(own, dtype=int)

    def _retract(self, dx):
        """Apply a correction dx (n,) in delta coordinates: x <- x + dx, headings wrapped; "invariant":
        the group exponential and the re-reading of P at the new estimate (Notes, 4)."""
        if self.linearisation != "invariant":
            self.x[:, 0] += dx                                        # x <- x + K y
        else:
            pos, own = self._owners()
            p = np.stack([self.x[pos, 0], self.x[pos + 1, 0]], axis=1)              # (m, 2) positions
            phi = dx[own]                                             # phi = delta_theta of the owner
            rho = np.stack([dx[pos] + phi * p[:, 1], dx[pos + 1] - phi * p[:, 0]], axis=1)   # rho = dp - J p phi
            c, s = np.cos(phi), np.sin(phi)
            small = np.abs(phi) < 1e-9
            ph = np.where(small, 1.0, phi)
            a = np.where(small, 1.0 - phi ** 2 / 6.0, s / ph)         # V = [[a, -b], [b, a]]
            b = np.where(small, phi / 2.0, (1.0 - c) / ph)
            p_new = np.stack([c * p[:, 0] - s * p[:, 1] + a * rho[:, 0] - b * rho[:, 1],
                              s * p[:, 0] + c * p[:, 1] + b * rho[:, 0] + a * rho[:, 1]], axis=1)   # R p + V rho
            rest = np.ones(self.n, dtype=bool)
            rest[pos] = rest[pos + 1] = False
            self.x[rest, 0] += dx[rest]                               # headings, range biases: additive
            self.x[pos, 0], self.x[pos + 1, 0] = p_new[:, 0], p_new[:, 1]
            d = p_new - p                                             # p+ - p
            P = self.P                                                # in place (A leaves the heading
            for _ in range(2):                                        # rows alone), rows only:
                P_own = P[own, :]
                P[pos, :] -= d[:, 1:2] * P_own                        # A P, A = I + e_p (J d) e_theta^T,
                P[pos + 1, :] += d[:, 0:1] * P_own                    # J d = (-d_y, d_x)
                P = np.ascontiguousarray(P.T)                         # (A P)^T = P A^T; then A (P A^T)
            self.P = 0.5 * (P + P.T)
            self.N = np.zeros((self.n, 3))                            # the nullspace at the new estimate
            self.N[pos, 0] = self.N[pos + 1, 1] = 1.0                 # translation
            self.N[own, 2] = 1.0                                      # rotation: headings turn by 1,
            self.N[pos, 2], self.N[pos + 1, 2] = -self.x[pos + 1, 0], self.x[pos, 0]   # positions by J p
        for c in [0] + list(self.clones.values()):
            self.x[c + 2, 0] = math.atan2(math.sin(self.x[c + 2, 0]), math.cos(self.x[c + 2, 0]))

    def iterate(self, z, y, R, H_small, cols, iterations: int):
        """Iterated EKF update of one range-bearing sighting (Bell and Cathey 1993): relinearise h about
        the updated estimate of the columns it involves.

        Parameters
        ----------
        z : ndarray, shape (2,)
            Bearing and range.
        y, R, H_small, cols
            Innovation, its noise, dh/dx and the columns [x_r, l, (b)] at the prior estimate x^.
        iterations : int
            Linearisations in all (1: the plain EKF update).

        Returns
        -------
        y_eff : ndarray, shape (2,)
            z - h(x_i) - H_i (x^ - x_i) (bearing wrapped), to be applied with H_i by :meth:`update_residual`:
            x+ = x^ + K_i y_eff, K_i = P H_i^T (H_i P H_i^T + R)^-1.
        H_i : ndarray
            dh/dx at the last iterate x_i.

        Notes
        -----
        x_{i+1} = x^ + K_i (z - h(x_i) - H_i (x^ - x_i)); only the columns of H change, so the iterates
        are computed on those columns (K restricted to them: P_cc H_i^T S_i^-1). A range bias b in
        ``cols`` (the sixth column) predicts the range |l - t| + b.
        """
        P_cc = self.P[np.ix_(cols, cols)]
        x_hat = self.x[cols, 0].copy()
        x_i, H, y_eff = x_hat.copy(), H_small, np.asarray(y, dtype=float)
        for _ in range(int(iterations) - 1):
            S = H @ P_cc @ H.T + R                                    # S_i = H_i P H_i^T + R
            x_i = x_hat + P_cc @ H.T @ np.linalg.solve(S, y_eff)      # x_{i+1} = x^ + K_i y_eff
            zhat, H_x, H_l = predict_observation(x_i[:3], x_i[3:5], True)
            H = np.hstack([H_x, H_l] + ([np.array([[0.0], [1.0]])] if len(cols) == 6 else []))
            if len(cols) == 6:
                zhat = zhat + np.array([0.0, x_i[5]])                 # h_r = |l - t| + b
            dx = x_hat - x_i
            dx[2] = math.atan2(math.sin(dx[2]), math.cos(dx[2]))
            y_eff = z - zhat
            y_eff[0] = math.atan2(math.sin(y_eff[0]), math.cos(y_eff[0]))
            y_eff = y_eff - H @ dx                                    # z - h(x_i) - H_i (x^ - x_i)
        return y_eff, H

    def innovation(self, z, R, H_small, cols):
        """Innovation y = z - h(x) (bearing wrapped) and its covariance S = H P H^T + R, without updating.

        Parameters
        ----------
        z : ndarray, shape (m,)
            Measurement; z[0] is a bearing (m = 1), z[1] a range (m = 2).
        R : ndarray, shape (m, m)
            Its covariance.
        H_small : ndarray, shape (m, 5)
            dh/d[x_r, l] (the only non-zero columns of H).
        cols : ndarray of int, shape (5,)
            Those columns' indices in the state.

        Returns
        -------
        y : ndarray, shape (m,)
            The innovation, bearing residual wrapped to (-pi, pi] (a bearing near +-pi must not produce
            a 2 pi innovation).
        S : ndarray, shape (m, m)
            Its covariance.
        """
        zhat, _, _ = self._h(cols, z.shape[0] == 2)
        y = z - zhat
        y[0] = math.atan2(math.sin(y[0]), math.cos(y[0]))             # wrapped bearing residual
        P_c = self.P[np.ix_(cols, cols)]
        S = H_small @ P_c @ H_small.T + R                             # S = H P H^T + R
        return y, S

    def _h(self, cols, with_range):
        pose = self.x[cols[:3], 0]
        l = self.x[cols[3:], 0]
        return predict_observation(pose, l, with_range)

    def anchor(self, col) -> np.ndarray:
        """Position at which the block starting at ``col`` is linearised by "fej": from its rows of N,
        [[1, 0, -q_y], [0, 1, q_x], ...] (the robot: its prior x_{k|k-1}; a clone: the robot's prior of its
        step; a landmark: its first estimate)."""
        return np.array([self.N[col + 1, 2], -self.N[col, 2]])

    def observation_jacobian(self, cols, with_range):
        """dh/dx of one sighting, restricted to ``cols`` = (pose columns, landmark columns), as the mode says.

        Returns
        -------
        H : ndarray, shape (m, 5)
            "standard": at the latest estimate; "fej": at the first estimates (the anchors of the pose and
            of the landmark, the pose's heading being irrelevant to dh/dx); "oc": the standard H projected
            onto H N = 0 (class Notes, 2).
        """
        cols = np.asarray(cols)
        if self.linearisation == "fej":
            pose = np.r_[self.anchor(int(cols[0])), self.x[cols[2], 0]]
            _, H_x, H_l = predict_observation(pose, self.anchor(int(cols[3])), with_range)
            return np.hstack([H_x, H_l])
        _, H_x, H_l = self._h(cols, with_range)
        H = np.hstack([H_x, H_l])
        if self.linearisation == "oc":
            H = self.constrain(H, self.N[cols])
        return H

    @staticmethod
    def constrain(H, N_c):
        """H* = H (I - N_c (N_c^T N_c)^-1 N_c^T): the nearest H* (Frobenius) with H* N_c = 0."""
        return H - (H @ N_c) @ np.linalg.solve(N_c.T @ N_c, N_c.T)   # H - H N (N^T N)^-1 N^T

    def _append(self, x_new, P_cross, P_new, N_new=None):
        """Append rows to the state: mean x_new (k,), cross-covariance P_cross (k, n), covariance P_new, rows
        N_new (k, 3) of the unobservable subspace (None: zeros, a quantity invariant to both motions)."""
        n = self.n
        k = len(x_new)
        self.N = np.vstack([self.N, np.zeros((k, 3)) if N_new is None else np.asarray(N_new, dtype=float)])
        P = np.zeros((n + k, n + k))
        P[:n, :n] = self.P
        P[n:, :n] = P_cross
        P[:n, n:] = P_cross.T
        P[n:, n:] = 0.5 * (P_new + P_new.T)
        self.P = P
        self.x = np.vstack([self.x, np.asarray(x_new, dtype=float).reshape(k, 1)])
        self.dim_x = n + k
        self._I = np.eye(1)            # filterpy's dense identity is not used (see update_residual)
        return n

    def _remove(self, spans):
        """Marginalise state blocks out: drop the rows of x and rows/columns of P of ``spans`` [(col, width)]."""
        drop = np.zeros(self.n, dtype=bool)
        for c, w in spans:
            drop[c:c + w] = True
        keep = np.flatnonzero(~drop)
        shift = np.cumsum(drop)                          # columns dropped at or before each column
        self.x = self.x[keep]
        self.P = self.P[np.ix_(keep, keep)]
        self.N = self.N[keep]
        self.index = {lid: int(k - shift[k]) for lid, k in self.index.items()}
        self.clones = {st: int(k - shift[k]) for st, k in self.clones.items()}
        self.bias = {lid: int(k - shift[k]) for lid, k in self.bias.items()}
        self.dim_x = self.n

    def add_clone(self, step):
        """Clone the current robot pose into the state: x_c = x_r, P_cc = P_rr, P_c* = P_r*, N_c = N_r."""
        self.clones[step] = self._append(self.x[:3, 0].copy(), self.P[:3, :], self.P[:3, :3], self.N[:3].copy())

    def remove_clones(self, steps):
        """Marginalise the clones of ``steps`` out of the state."""
        spans = [(self.clones.pop(st), 3) for st in steps if st in self.clones]
        if spans:
            self._remove(spans)

    def add_landmark(self, landmark_id, xy, cov_rel):
        """Append a landmark with the cross-covariances of its initialisation relative to the current pose.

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
        the new landmark inherits the pose's correlation with everything else. This treats the relative
        position as independent of the pose error, which holds for a sighting from the current pose
        (range-bearing) but not for a point triangulated from earlier poses: their drift is part of the
        pose error too. :meth:`add_landmark_from_sightings` is the consistent way for those.
        N_l = G_x N_r; with "fej" G_x is taken at the robot's anchor (G_x = [[1, 0, -(l_y - q_y)],
        [0, 1, l_x - q_x]]), so that N_l = rows at l, the landmark's first estimate.
        """
        t = self.x[:2, 0]
        th = float(self.x[2, 0])
        c, s = math.cos(th), math.sin(th)
        d = np.asarray(xy, dtype=float) - t
        m = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])     # m = R^T (xy - t)
        G_x = np.array([[1.0, 0.0, -s * m[0] - c * m[1]],
                        [0.0, 1.0, c * m[0] - s * m[1]]])             # G_x = dg/dx_r
        if self.linearisation == "fej":
            d = np.asarray(xy, dtype=float) - self.anchor(0)
            G_x[:, 2] = [-d[1], d[0]]                                 # J (l - q_r)
        P_lx = G_x @ self.P[:3, :]                                    # P_l* = G_x P_r*  (2, n)
        P_ll = G_x @ self.P[:3, :3] @ G_x.T + cov_rel                 # P_ll = G_x P_rr G_x^T + G_m S_m G_m^T
        self.index[landmark_id] = self._append(xy, P_lx, P_ll, G_x @ self.N[:3])   # N_l = G_x N_r

    def add_landmark_from_sightings(self, landmark_id, sightings, iterations: int = 5, nis_gate: float | None = None):
        """Initialise a landmark from sightings made at poses in the state, and use all of them.

        Parameters
        ----------
        landmark_id : int
        sightings : list of (int, Observation)
            (column of the pose's x in the state: 0 for the current pose or a clone's, the observation).
        iterations : int
            Relinearisations of steps 2-4 (an iterated EKF update; 1 = a plain EKF update at l0).
        nis_gate : float, optional
            Chi-square test of step 3 (Notes, 7): when the normalised innovation squared of Q2^T r exceeds
            this value, the sightings are not used and the state is left unchanged.

        Returns
        -------
        float or None
            The normalised innovation squared of step 3 (m - 2 degrees of freedom for m measurement rows),
            or None if the sightings do not determine the point (the state is then unchanged). With
            ``nis_gate``, a value above the gate means that the test failed and nothing was appended.

        Notes
        -----
        The delayed initialisation of a landmark done consistently: the null-space initialisation of the
        MSCKF and "hybrid" filters (Mourikis and Roumeliotis 2007; Li and Mourikis 2012), with the poses
        of the sightings kept in the state as clones.

        1. Triangulate l0 from the sightings at the current estimates of their poses
           (:func:`slam.triangulate`); linearisation point (x_lin, l_lin) = (x0, l0), x0 the prior mean.
        2. Stack the whitened residuals and Jacobians of all sightings at the linearisation point:
           r = R^-1/2 (z - h(x_lin, l_lin)) + H_x (x_lin - x0) ~ H_x (x - x0) + H_l (l - l_lin) + n,
           n ~ N(0, I) (bearings wrapped).
        3. QR of H_l = [Q1 Q2] [R1; 0]: Q2^T r = H2 (x - x0) + n2, H2 = Q2^T H_x, does not involve the
           landmark; it is an ordinary EKF update of the state (dimension m - 2; none for two bearings):
           dx = K Q2^T r, K = P H2^T (H2 P H2^T + I)^-1.
        4. Q1^T r = R1 (l - l_lin) + H1 (x - x0) + n1, H1 = Q1^T H_x, with n1 independent of n2
           (Q orthonormal): l = l_lin + R1^-1 (Q1^T r - H1 dx), P_l* = -R1^-1 H1 P+,
           P_ll = R1^-1 (H1 P+ H1^T + I) R1^-T, P+ the covariance after step 3.
        5. Relinearise at (x0 + dx, l) and repeat 2-4 (``iterations`` times or until the point moves less
           than 1e-6 m); apply the last step 3 to the filter (Joseph form) and append the landmark.
        6. "fej" (:class:`SlamEKF`, Notes): the Jacobians of step 2 at the viewpoints' anchors and l_lin
           (the residual at the estimates), so that H_x N_x + H_l N_l = 0 with N_l the rows at l_lin, the
           landmark's first estimate. "oc": N_l the least-squares solution of H_l N_l = -H_x N_x and the
           stacked [H_x H_l] projected onto [H_x H_l] [N_x; N_l] = 0. Either way Q2^T H_l = 0 gives
           H2 N_x = 0 (the update of step 3 adds no information about the unobservable directions) and the
           landmark's rows of N are N_l = -R1^-1 H1 N_x.
        7. With ``nis_gate``: the residual Q2^T r is free of the landmark, so under the filter's model
           (the state's covariance right, the sightings of one point) its NIS
           (Q2^T r)^T (H2 P H2^T + I)^-1 (Q2^T r) is chi-square with m - 2 degrees of freedom. A larger
           value says the filter and the sightings disagree (an outlier, a point that the linearisation
           does not describe, or a state already off), and the update would then pull the pose by far
           more than its covariance allows: the chi-square (Mahalanobis) gating test that multi-state
           constraint filters apply to each feature's null-space residual before using it (msckf_vio,
           Sun et al. 2018, ``gatingTest`` at 95 %; OpenVINS, Geneva et al. 2020).

        With one iteration and a linear model this is exactly the joint EKF update of the state and a
        landmark with an infinitely wide prior by all the sightings (a unit test checks it). Each sighting
        is used once, and the landmark's error is correlated with the pose errors of all the viewpoints,
        which the relative-covariance initialisation (:meth:`add_landmark`) cannot express.

        References
        ----------
        A. I. Mourikis, S. I. Roumeliotis, "A multi-state constraint Kalman filter for vision-aided inertial
        navigation", ICRA 2007. M. Li, A. I. Mourikis, "Optimization-based estimator design for
        vision-aided inertial navigation", RSS 2012. K. Sun et al., "Robust stereo visual inertial odometry
        for fast autonomous flight", IEEE RA-L 3(2), 2018. P. Geneva et al., "OpenVINS: a research platform
        for visual-inertial estimation", ICRA 2020.
        """
        rays = [Ray(0, self.x[c:c + 3, 0].copy(), o, -1) for c, o in sightings]
        xy0, _, _ = triangulate(rays)
        if xy0 is None:
            return None
        ucols = sorted({c for c, _ in sightings})
        cols = np.concatenate([np.arange(c, c + 3) for c in ucols])   # state columns of the viewpoints
        where = {c: 3 * k for k, c in enumerate(ucols)}
        heads = np.arange(2, len(cols), 3)
        x0 = self.x[cols, 0].copy()
        P_cc = self.P[np.ix_(cols, cols)]
        x_lin, l_lin = x0.copy(), np.asarray(xy0, dtype=float)
        for _ in range(max(int(iterations), 1)):
            rs, Hls, Hxs = [], [], []
            for c, o in sightings:
                zhat, Hx, Hl = predict_observation(x_lin[where[c]:where[c] + 3], l_lin, o.has_range)
                if self.linearisation == "fej":                           # H at the viewpoint's anchor
                    _, Hx, Hl = predict_observation(np.r_[self.anchor(c), 0.0], l_lin, o.has_range)
                z = np.array([o.bearing, o.range]) if o.has_range else np.array([o.bearing])
                sig = np.array([o.sigma_bearing, o.sigma_range]) if o.has_range else np.array([o.sigma_bearing])
                y = z - zhat
                y[0] = math.atan2(math.sin(y[0]), math.cos(y[0]))     # wrapped bearing residual
                rs.append(y / sig)                                    # whitened: R^-1/2 (z - h)
                Hls.append(Hl / sig[:, None])
                row = np.zeros((len(z), len(cols)))
                row[:, where[c]:where[c] + 3] = Hx / sig[:, None]
                Hxs.append(row)
            H_x, H_l = np.vstack(Hxs), np.vstack(Hls)
            if self.linearisation == "oc":                                # Notes, 6
                N_x = self.N[cols]
                N_l = np.linalg.lstsq(H_l, -H_x @ N_x, rcond=None)[0]  # H_l N_l ~ -H_x N_x
                Hc = self.constrain(np.hstack([H_x, H_l]), np.vstack([N_x, N_l]))
                H_x, H_l = Hc[:, :len(cols)], Hc[:, len(cols):]
            d_lin = x_lin - x0
            d_lin[heads] = np.arctan2(np.sin(d_lin[heads]), np.cos(d_lin[heads]))
            r = np.concatenate(rs) + H_x @ d_lin                      # r = R^-1/2 (z - h) + H_x (x_lin - x0)
            m = len(r)
            Q, Rf = np.linalg.qr(H_l, mode="complete")                # H_l = [Q1 Q2] [R1; 0]
            R1 = Rf[:2, :2]
            if abs(np.linalg.det(R1)) < 1e-12 or np.linalg.cond(R1) > 1e8:
                return None
            Q1, Q2 = Q[:, :2], Q[:, 2:]
            H1, H2 = Q1.T @ H_x, Q2.T @ H_x                           # H1 = Q1^T H_x, H2 = Q2^T H_x
            R1i = np.linalg.inv(R1)
            if m > 2:
                S = H2 @ P_cc @ H2.T + np.eye(m - 2)                  # S = H2 P H2^T + I
                dx = P_cc @ H2.T @ np.linalg.solve(S, Q2.T @ r)       # dx = K Q2^T r (viewpoint columns)
            else:
                dx = np.zeros(len(cols))
            l_at = l_lin
            l_new = l_lin + R1i @ (Q1.T @ r - H1 @ dx)                # l = l_lin + R1^-1 (Q1^T r - H1 dx)
            moved = float(np.max(np.abs(l_new - l_lin)))
            x_lin, l_lin = x0 + dx, l_new
            if moved < 1e-6:
                break
        x_before = self.x[cols, 0].copy()
        nis = 0.0
        if m > 2 and nis_gate is not None:
            r2 = Q2.T @ r
            S = H2 @ self.P[np.ix_(cols, cols)] @ H2.T + np.eye(m - 2)  # S = H2 P H2^T + I
            nis_test = float(r2 @ np.linalg.solve(S, r2))              # (Q2^T r)^T S^-1 (Q2^T r)
            if nis_test > nis_gate:
                return nis_test                                         # Notes, 7: not used
        if m > 2:
            nis = self.update_residual(Q2.T @ r, np.eye(m - 2), H2, cols)   # Q2^T r = H2 dx + n2
        dx = self.x[cols, 0] - x_before
        dx[heads] = np.arctan2(np.sin(dx[heads]), np.cos(dx[heads]))
        l = l_at + R1i @ (Q1.T @ r - H1 @ dx)                         # l = l_lin + R1^-1 (Q1^T r - H1 dx)
        H1P = H1 @ self.P[cols, :]                                    # H1 P+  (2, n)
        P_lx = -R1i @ H1P                                             # P_l* = -R1^-1 H1 P+
        P_ll = R1i @ (H1P[:, cols] @ H1.T + np.eye(2)) @ R1i.T        # R1^-1 (H1 P+ H1^T + I) R1^-T
        N_l = -R1i @ H1 @ self.N[cols]                                # N_l = -R1^-1 H1 N_x (Notes, 6)
        self.index[landmark_id] = self._append(l, P_lx, P_ll, N_l)
        return nis

    def relative_sigma(self, landmark_id) -> float:
        """Largest standard deviation of the landmark's position relative to the robot's, metres.

        sqrt(lambda_max(P_ll - P_lt - P_tl + P_tt)), t the robot position: the uncertainty of l - t.
        """
        c = self.index[landmark_id]
        P = self.P
        P_rel = P[c:c + 2, c:c + 2] - P[c:c + 2, :2] - P[:2, c:c + 2] + P[:2, :2]   # cov(l - t)
        return math.sqrt(max(float(np.max(np.linalg.eigvalsh(P_rel))), 0.0))

    def add_range_bias(self, landmark_id, sigma_b):
        """Append a range bias b ~ N(0, sigma_b^2) to a landmark just initialised from ranged sightings.

        Notes
        -----
        The range of a sighting is z_r = |l - t| + b + n (a per-tree offset of the flat-ground range: a
        base found above or below the foot). The landmark was initialised as if b = 0, at l0 = l + b u
        (u the unit vector from the robot to it: a longer range puts it farther along the ray), so
        l = l0 - b u: P_ll <- P_ll + sigma_b^2 u u^T, P_lb = -sigma_b^2 u, P_bb = sigma_b^2, and b is
        uncorrelated with the rest of the state.
        """
        c = self.index[landmark_id]
        d = self.x[c:c + 2, 0] - self.x[:2, 0]
        u = d / max(float(np.hypot(*d)), 1e-9)
        s2 = float(sigma_b) ** 2
        self.P[c:c + 2, c:c + 2] += s2 * np.outer(u, u)               # P_ll + sigma_b^2 u u^T
        cross = np.zeros((1, self.n))
        cross[0, c:c + 2] = -s2 * u                                   # P_bl = -sigma_b^2 u^T
        self.bias[landmark_id] = self._append([0.0], cross, np.array([[s2]]))

    def remove_landmark(self, landmark_id):
        """Marginalise a landmark out of the state: drop its rows of x and rows/columns of P (and its bias)."""
        spans = [(self.index.pop(landmark_id), 2)]
        if landmark_id in self.bias:
            spans.append((self.bias.pop(landmark_id), 1))
        self._remove(spans)


class EkfSlam:
    """EKF-SLAM back end (``make_backend("ekf", ...)``).

    Parameters
    ----------
    params : SlamParams
    landmark_ids : iterable of int, optional
        Known association: allowed landmark ids.

    Notes
    -----
    Per frame:

    0. In a range-bearing stream (``SlamParams.use_range``) a sighting without a range is dropped before
       association (``SlamParams.ekf_drop_rangeless``): its base point is at or above the horizon, or
       beyond the sensor's range, which a trunk's foot on flat ground within range is not; a detector's
       false alarms on canopy outlines against the sky are exactly that. Their bearings fall near the
       bearings of the trees below them, and a filter that updates with them (or builds bearing-only
       landmarks from them) keeps the error for good: on the small park of ``tests/loop`` with the
       seeds-1, 4, 5 colour model (44 repeated false alarms, 75 rangeless sightings of which 31 false and
       36 on trunks but tens of pixels above the foot) the EKF's ATE went from 3.05 m to 0.22 m.
    1. ``predict`` applies :meth:`SlamEKF.predict_odometry`.
    2. ``update`` associates the observations (:class:`slam.Associator`, gating with the joint
       pose-landmark covariance of the filter) and applies one sequential update per matched
       observation.
       When the landmark's position relative to the robot is uncertain compared with its range,
       sigma_rel > f r (f = ``SlamParams.ekf_max_relative_sigma_fraction``, sigma_rel from
       :meth:`SlamEKF.relative_sigma`), the first-order update about the estimate is overconfident (the
       bearing's Jacobian varies as 1/r and turns with the point), so the R of a bearing-only sighting
       is inflated to R (sigma_rel / (f r))^8: such a sighting barely counts, yet the landmark is not frozen as it
       would be if the sighting were dropped (dropping them, tried first, left loosely initialised
       landmarks at their initial positions on the small test world). The exponent was chosen on the 2-D
       Monte Carlo, seeds 0-9, known association (mean pose NEES: exponent 2: 10.1, 4: 5.7, 8: 3.4,
       dropping: 3.1). A sighting with a range pins the relative position itself and is not inflated
       (on Victoria Park, range sigma 0.63 m, inflating it too left the filter on dead reckoning:
       ATE 197 m against the reference instead of 3.5 m). With ``SlamParams.ekf_update_gate_probability``
       a matched sighting of a landmark with at least ``ekf_gate_min_sightings`` sightings is refused
       when its normalised innovation y^T S^-1 y (S = H P H^T + R from the filter, before the update)
       exceeds the chi-square quantile: a second, per-update gate after the associator's. With
       ``SlamParams.ekf_update_iterations`` > 1 the update by a sighting with a range is iterated
       (:meth:`SlamEKF.iterate`, relinearised about the updated estimate).
       The R of a matched sighting is the observation's stated noise, or with
       ``SlamParams.ekf_update_noise="association"`` the association noise
       (:func:`slam.association.association_noise`: ``AssociationParams.gates.sigma_*`` where set), the
       noise the gate and the triangulation of a new landmark assume. On Victoria Park (stated 0.2 rad /
       0.63 m, residuals at the reference 0.048 rad / 0.237 m RMS) the stated noise let the filter take a
       quarter of the bearings' information, its pose sigma reached 14-18 m on the long excursion of
       poses 4500-4900, and single sightings then matched trees 3-13 m away.
       With ``SlamParams.ekf_match_window_steps`` W (auto association) a match is also tested against the
       landmark's sightings used in the last W steps (:meth:`_recent_consistent`): triangulated together
       from the dead-reckoned poses with the drift covariance between them, a chi-square above
       ``ekf_match_probability`` refuses it. The associator's gate uses the landmark's global uncertainty,
       which grows with the pose's; the recent sightings in the dead-reckoned frame are tied to each other
       far more tightly, so a tree or false alarm a degree or two off the landmark's recent bearings fails
       (the failure of the 2-D Monte Carlo's seed 0, docs/JOURNAL.md "EKF pass (session 8)": a false alarm and then
       two other trees matched to a landmark whose tree had left the view). With ``ekf_redecide`` the
       earlier matched sighting whose removal makes the rest consistent is blamed instead when there is
       one: the back end is rolled back to a deep copy of its state at that step (kept for W steps with the
       frames' inputs), the pairing (serial, landmark) is forbidden, and the frames since are replayed
       (bounded-lag re-decision; the filtered poses of those frames are the replayed ones).
    3. It initialises the landmarks promoted from candidate tracks. With a clone window > 0
       (``SlamParams.ekf_clone_window_steps``) the pose of every frame with a sighting held in a candidate
       track has been cloned into the state, and a promoted landmark is initialised from all its sightings
       whose poses are still there
       (:meth:`SlamEKF.add_landmark_from_sightings`: every sighting used once, correlations right). When
       fewer than two of its viewpoints are in the state, or with the window 0, it is inserted with the
       triangulation's covariance relative to the current pose (:meth:`SlamEKF.add_landmark`, the earlier
       sightings then being discarded).
       With ``SlamParams.ekf_init_gate_probability`` the initialisation from clones is first put to a
       chi-square test (:meth:`SlamEKF.add_landmark_from_sightings`, Notes 7): a landmark whose null-space
       residual is inconsistent with the filter is not inserted (``refused_inits``); with known
       association its sightings are kept and added to those of the next promotion of the same id.
       With ``SlamParams.ekf_range_bias_sigma_m`` a landmark promoted from ranged sightings also gets a
       range-bias state b (:meth:`SlamEKF.add_range_bias`); its ranges are predicted as |l - t| + b
       (H gains a 1 in b's column), and the associator is handed the point l + b u on the current ray
       (:meth:`_landmark_table`).
    4. Clones older than the window are marginalised out (dropped from x and P).
    5. Landmark existence (auto association, ``SlamParams.ekf_max_missed_frames``): a landmark predicted
       in view (:meth:`_predicted_visible`) and not matched for that many frames in a row, with fewer than
       ``ekf_existence_max_sightings`` sightings, is deleted: marginalised out of the state (its rows and
       columns of x and P dropped, which is the exact marginal of a Gaussian) and its sightings forgotten.
       The filtered poses keep what it did to them.
    6. Fixed-lag smoothing (``SlamParams.ekf_smoother_lag_steps`` L > 0): the pose of every frame is cloned
       into the state after its updates and kept for L steps; the later updates correct the clone through
       its correlation with the rest of the state (the clone's x and P are those of the smoothed pose
       given all measurements so far: an augmented-state fixed-lag smoother, exact for the linearised
       system). A frame's pose in the trajectory is its clone's when it leaves the window (or now, for the
       last L frames). Costs O((n + 3L)^2) per update.

    The trajectory is the filtered pose of each frame (smoothed over L frames with item 6).
    """

    def __init__(self, params: SlamParams, landmark_ids=None):
        self.params = params
        P0 = np.diag(np.square(np.asarray(params.prior_sigmas, dtype=float)))
        known = params.association.mode == "known"
        self.linearisation = resolve_linearisation(params)      # None: "invariant" without ranges
        self.kf = SlamEKF(np.asarray(params.initial_pose, dtype=float), P0, self.linearisation)
        ap = params.association
        if ap.candidates.max_init_sigma_m > params.ekf_max_init_sigma_m:
            ap = replace(ap, candidates=replace(ap.candidates, max_init_sigma_m=params.ekf_max_init_sigma_m))
        self.assoc = Associator(ap, landmark_ids)
        self.step = 0
        self._poses = [self.kf.x[:3, 0].copy()]
        self._pose_covs = [self.kf.P[:3, :3].copy()]
        self.n_obs: dict[int, int] = {}
        self.serial = 0
        self._odo = np.asarray(params.initial_pose, dtype=float).copy()   # dead-reckoned pose
        self._odo_poses = [self._odo.copy()]             # dead-reckoned pose of every step
        self.assignments: dict[int, int] = {}          # observation serial -> landmark id
        self._sightings: dict[int, list] = {}          # landmark id -> [(step, Observation, serial)]
        self.pruned: list[int] = []                     # landmarks dropped by finalize()
        self.init_nis: list[float] = []                 # NIS of each initialisation from clones
        self.refused_inits = 0                          # initialisations that failed the chi-square test
        self._deferred: dict[int, list] = {}            # known ids: rays of a refused initialisation
        self.downweighted_updates = 0                   # matched sightings with R inflated (Notes, 2)
        self.dropped_rangeless = 0                      # rangeless sightings dropped (Notes, 0)
        self.rejected_updates = 0                       # matched sightings refused by the update gate (Notes, 2)
        self.deleted: list[int] = []                    # landmarks deleted as not re-observed (Notes, 5)
        self._missed: dict[int, int] = {}               # landmark id -> frames predicted visible, not seen
        self._half_fov = 0.0                            # largest |bearing| observed so far, rad
        self._drop_rangeless = bool(params.use_range and params.ekf_drop_rangeless)
        g = params.ekf_update_gate_probability
        self._update_gate = None if g is None else {1: float(chi2.ppf(g, 1)), 2: float(chi2.ppf(g, 2))}
        W = params.ekf_clone_window_steps
        self._clone_window = int(W) if W is not None else (60 if known else 0)
        f = params.ekf_max_relative_sigma_fraction
        self._max_rel_fraction = float(f) if f is not None else (0.1 if known else math.inf)
        gi = params.ekf_init_gate_probability                     # Notes, 3; 1: no test
        self._init_gate = 0.99 if gi is None else (None if gi >= 1 else float(gi))
        self._lag = int(params.ekf_smoother_lag_steps)
        self._assoc_noise = params.ekf_update_noise == "association"   # Notes, 2: R of the updates
        mw = params.ekf_match_window_steps                        # Notes, 2: test against recent sightings
        self._match_window = int(mw) if mw is not None and params.association.mode == "auto" else None
        self.refused_matches = 0                        # matches refused by that test
        self._match_drift = DriftModel()
        self._redecide = bool(params.ekf_redecide) and self._match_window is not None
        self._snaps, self._inputs, self._forbidden = {}, {}, set()   # Notes, 2: re-decision
        self._matched_serials: set = set()
        self._replay = None
        self._last_odometry = None
        self.replays = 0                                # re-decisions (roll-backs) made
        self._iterations = int(params.ekf_update_iterations) if self.linearisation in (
            "standard", "invariant") else 1

    def predict(self, odometry, covariance=None) -> None:
        """Odometry prediction; see :meth:`SlamEKF.predict_odometry`."""
        u, Q_u = check_odometry(odometry, covariance)
        if Q_u is None:
            Q_u = self.params.odometry.covariance(u)
        self._last_odometry = (u, Q_u)                  # Notes, 2: kept for a re-decision's replay
        self._predict(u, Q_u)

    def _predict(self, u, Q_u) -> None:
        self._odo = compose(self._odo, u)
        self._odo_poses.append(self._odo.copy())
        if self._match_window is not None:
            self._match_drift.add(self._odo, Q_u)        # Notes, 2: drift between recent sightings
        if self.params.ekf_drift_model:
            self.assoc.motion(self._odo, Q_u)           # drift model of the candidate tracks
        self.kf.predict_odometry(u, Q_u)
        self.step += 1
        self._poses.append(self.kf.x[:3, 0].copy())
        self._pose_covs.append(self.kf.P[:3, :3].copy())

    def _landmark_table(self):
        """{id: (xy, P_ll, P_xl)} for the associator. A landmark with a range bias b is handed over as the
        point l' = l + b u on its current ray (u from the robot to l): same bearing, range |l - t| + b as
        predicted by the filter, with P' = J P_[l, b] J^T, J = [I, u] (first order)."""
        kf = self.kf
        out = {}
        for lid, c in kf.index.items():
            cb = kf.bias.get(lid)
            if cb is None:
                out[lid] = (kf.x[c:c + 2, 0], kf.P[c:c + 2, c:c + 2], kf.P[:3, c:c + 2])
                continue
            d = kf.x[c:c + 2, 0] - kf.x[:2, 0]
            u = d / max(float(np.hypot(*d)), 1e-9)
            J = np.hstack([np.eye(2), u[:, None]])                   # d l' / d [l, b]
            cc = np.array([c, c + 1, cb])
            out[lid] = (kf.x[c:c + 2, 0] + kf.x[cb, 0] * u, J @ kf.P[np.ix_(cc, cc)] @ J.T, kf.P[:3, cc] @ J.T)
        return out

    def _insert(self, nl) -> list | None:
        """Initialise a promoted landmark from its sightings with poses in the state, else relative.

        Returns the rays it was initialised from (with known association, those of an earlier promotion
        of the same id that failed the initialisation's chi-square test come first), or None when it
        failed the test (Notes, 3) and was not inserted."""
        kf = self.kf
        rays = list(nl.rays)
        if nl.landmark_id in self._deferred:                        # known ids: the refused sightings
            serials = {r.serial for r in rays}
            rays = [r for r in self._deferred.pop(nl.landmark_id) if r.serial not in serials] + rays
        sightings = []
        for r in rays:
            if r.step == self.step:
                sightings.append((0, r.observation))              # seen from the current pose
            elif r.step in kf.clones and r.step >= self.step - self._clone_window:
                sightings.append((kf.clones[r.step], r.observation))
        if self._clone_window > 0 and len({c for c, _ in sightings}) >= 2:
            m = sum(2 if o.has_range else 1 for _, o in sightings)  # measurement rows
            gate = None if self._init_gate is None or m <= 2 else float(chi2.ppf(self._init_gate, m - 2))
            nis = kf.add_landmark_from_sightings(nl.landmark_id, sightings, self.params.ekf_init_iterations,
                                                 nis_gate=gate)
            if nis is not None and gate is not None and nis > gate:
                self.refused_inits += 1                           # chi-square test failed: not inserted
                if self.params.association.mode == "known":
                    self._deferred[nl.landmark_id] = rays         # tried again at its next promotion
                return None
            if nis is not None:
                self.init_nis.append(nis)
                return rays
        kf.add_landmark(nl.landmark_id, nl.xy, nl.cov)
        return rays

    def _recent_consistent(self, lid, o):
        """Whether a sighting matched to ``lid`` triangulates with the landmark's sightings of the last
        ``ekf_match_window_steps`` steps (Notes, 2): rays from the dead-reckoned poses (consistent over a
        short window, unlike the filtered ones, which jump at updates), with the association noise and the
        dead-reckoning drift between them (:class:`slam.association.DriftModel`); the chi-square
        y^T W y of the fit (:func:`slam.association.triangulate`) against chi2_p(m - 2), m the measurement
        rows. Fewer than two recent sightings: consistent.

        Returns (ok, culprit): culprit, when not ok and ``ekf_redecide``, is (step, serial) of the one
        earlier *matched* sighting (not a promotion ray) whose removal makes the rest and the new one
        consistent (the smallest chi-square if several), else None."""
        ap = self.params.association
        w0 = self.step - self._match_window
        recent = [(st, oo, se) for st, oo, se in self._sightings.get(lid, ()) if st >= w0]
        if len(recent) < 2:
            return True, None
        new = Ray(self.step, self._odo, association_noise(o, ap), -1)

        def fit(rs):
            rays = [Ray(st, self._odo_poses[st], association_noise(oo, ap), -1) for st, oo, _ in rs] + [new]
            xy, _, c2 = triangulate(rays, drift=self._match_drift, anchor=self.step)
            if xy is None:
                return True, 0.0
            dof = sum(2 if r.observation.has_range else 1 for r in rays) - 2
            return dof <= 0 or c2 <= float(chi2.ppf(self.params.ekf_match_probability, dof)), c2

        ok, _ = fit(recent)
        if ok or not self._redecide:
            return ok, None
        best = None
        for j, (st, _, se) in enumerate(recent):
            if se not in self._matched_serials or st not in self._snaps or (se, lid) in self._forbidden:
                continue
            if len(recent) - 1 < 2:
                ok_j, c2 = True, 0.0
            else:
                ok_j, c2 = fit(recent[:j] + recent[j + 1:])
            if ok_j and (best is None or c2 < best[0]):
                best = (c2, st, se)
        return False, None if best is None else best[1:]

    def _snapshot(self):
        """A deep copy of the back end's state at the start of an update (Notes, 2: re-decision), without
        the re-decision's own bookkeeping; the associator's map of gate observations is re-keyed to the
        copies (it is keyed by object id)."""
        skip = ("_snaps", "_inputs", "_forbidden", "params", "_replay", "replays", "_last_odometry")
        snap = copy.deepcopy({k: v for k, v in self.__dict__.items() if k not in skip})
        a = snap["assoc"]
        if getattr(a, "_original", None):
            a._original = {id(g): (g, o) for g, o in a._original.values()}
        return snap

    def update(self, observations) -> list:
        """Associate and apply one frame of observations; return the landmark id of each (None: pending
        or not used). With ``ekf_redecide`` (Notes, 2) a match found inconsistent with one earlier match
        of the same landmark in the window rolls the state back to the step of that earlier match, forbids
        it, and replays the frames since (their poses are re-filtered)."""
        if not self._redecide:
            return self._update(observations)
        target = self.step
        self._inputs[target] = (self._last_odometry if target > 0 else None, list(observations))
        self._snaps[target] = self._snapshot()
        out = self._update(observations)
        while self._replay is not None:
            st0, serial, lid = self._replay
            self._replay = None
            self._forbidden.add((serial, lid))
            self.replays += 1
            self.__dict__.update(self._snaps[st0])             # the state at the start of update st0
            for st in range(st0, target + 1):
                u_q, obs = self._inputs[st]
                if st > st0:
                    self._predict(*u_q)
                self._snaps[st] = self._snapshot()
                out = self._update(obs)
                if self._replay is not None:
                    break
        for st in [st for st in self._snaps if st < self.step - self._match_window]:
            del self._snaps[st]
            self._inputs.pop(st, None)
        return out

    def _update(self, observations) -> list:
        obs_all = strip_range(observations, self.params.use_range)
        serials_all = list(range(self.serial, self.serial + len(obs_all)))
        self.serial += len(obs_all)
        if obs_all:
            self._half_fov = max(self._half_fov, max(abs(o.bearing) for o in obs_all))
        keep = list(range(len(obs_all)))
        if self._drop_rangeless:
            keep = [i for i in keep if obs_all[i].has_range]          # Notes, 0
            self.dropped_rangeless += len(obs_all) - len(keep)
        obs = [obs_all[i] for i in keep]
        serials = [serials_all[i] for i in keep]
        out = [None] * len(obs)
        matched = set()
        if obs:
            kf = self.kf
            res = self.assoc.associate(self.step, kf.x[:3, 0].copy(), kf.P[:3, :3].copy(),
                                       self._landmark_table(), obs, serials, self._odo)
            for i, lid in res.matches:
                o = obs[i]
                c = kf.index[lid]
                cols = np.array([0, 1, 2, c, c + 1])
                with_range = o.has_range
                H = kf.observation_jacobian(cols, with_range)       # dh/d[x_r, l] (SlamEKF Notes: mode)
                no = association_noise(o, self.params.association) if self._assoc_noise else o   # Notes, 2
                if with_range:
                    z = np.array([o.bearing, o.range])
                    R = np.diag([no.sigma_bearing ** 2, no.sigma_range ** 2])
                else:
                    z = np.array([o.bearing])
                    R = np.array([[no.sigma_bearing ** 2]])
                r_lm = max(math.hypot(*(kf.x[c:c + 2, 0] - kf.x[:2, 0])), 1e-9)
                ratio = kf.relative_sigma(lid) / (self._max_rel_fraction * r_lm)   # sigma_rel / (f r)
                if ratio > 1.0 and not with_range:
                    R = R * ratio ** 8                 # R' = R (sigma_rel / (f r))^8: see Notes, 2
                    self.downweighted_updates += 1
                y, S = kf.innovation(z, R, H, cols)
                cb = kf.bias.get(lid)
                if cb is not None and with_range:
                    cols = np.append(cols, cb)
                    H = np.hstack([H, np.array([[0.0], [1.0]])])          # d h_r / d b = 1
                    y = y - np.array([0.0, kf.x[cb, 0]])                   # h_r = |l - t| + b
                    S = H @ kf.P[np.ix_(cols, cols)] @ H.T + R             # S = H P H^T + R
                if self._update_gate is not None and self.n_obs.get(lid, 0) >= self.params.ekf_gate_min_sightings:
                    if float(y @ np.linalg.solve(S, y)) > self._update_gate[len(z)]:   # y^T S^-1 y > chi2
                        self.rejected_updates += 1
                        continue
                if self._redecide and (serials[i], lid) in self._forbidden:
                    continue                                  # Notes, 2: re-decided, not used
                if self._match_window is not None:
                    ok, culprit = self._recent_consistent(lid, o)
                    if not ok and culprit is not None:
                        self._replay = (culprit[0], culprit[1], lid)   # roll back to the earlier match
                        return [None] * len(obs_all)
                    if not ok:
                        self.refused_matches += 1            # Notes, 2: inconsistent with recent sightings
                        continue
                matched.add(lid)                       # existence: only a sighting the filter used counts
                kf.z = z.copy()
                if with_range and self._iterations > 1:
                    y, H = kf.iterate(z, y, R, H, cols, self._iterations)   # Notes, 2: iterated update
                kf.update_residual(y, R, H, cols)
                out[i] = lid
                self.n_obs[lid] = self.n_obs.get(lid, 0) + 1
                self.assignments[serials[i]] = lid
                self._sightings.setdefault(lid, []).append((self.step, o, serials[i]))
                if self._redecide:
                    self._matched_serials.add(serials[i])
            used_now = set()
            inserted, refused_now = set(), False
            for nl in res.new_landmarks:
                if nl.landmark_id in kf.index:
                    continue
                rays = self._insert(nl)
                if rays is None:                                    # refused (Notes, 3)
                    refused_now |= any(r.step == self.step for r in nl.rays)   # its clone is needed
                    continue
                inserted.add(nl.landmark_id)
                if self.params.ekf_range_bias_sigma_m is not None and any(r.observation.has_range for r in rays):
                    kf.add_range_bias(nl.landmark_id, self.params.ekf_range_bias_sigma_m)
                self.n_obs[nl.landmark_id] = len(rays)
                for r in rays:
                    self.assignments[r.serial] = nl.landmark_id
                    self._sightings.setdefault(nl.landmark_id, []).append((r.step, r.observation, r.serial))
                    if r.step == self.step:
                        out[serials.index(r.serial)] = nl.landmark_id
                        used_now.add(serials.index(r.serial))
            if self._clone_window > 0 and (refused_now or any(i not in used_now for i in res.pending)):
                kf.add_clone(self.step)                     # sightings held in candidate tracks
            matched |= inserted
        if self._lag > 0 and self.step not in self.kf.clones:
            self.kf.add_clone(self.step)                    # fixed-lag smoothing (Notes, 6)
        if self.params.ekf_max_missed_frames is not None and self.params.association.mode == "auto":
            self._existence(matched)
        old = [st for st in self.kf.clones if st < self.step - max(self._clone_window, self._lag)]
        if old:
            if self._lag > 0:                               # the pose as smoothed until it leaves the window
                for st in old:
                    c = self.kf.clones[st]
                    self._poses[st] = self.kf.x[c:c + 3, 0].copy()
                    self._pose_covs[st] = self.kf.P[c:c + 3, c:c + 3].copy()
            self.kf.remove_clones(old)                      # marginalised: dropped from x and P
        self._poses[-1] = self.kf.x[:3, 0].copy()
        self._pose_covs[-1] = self.kf.P[:3, :3].copy()
        out_all = [None] * len(obs_all)
        for j, i in enumerate(keep):
            out_all[i] = out[j]
        return out_all

    def _predicted_visible(self, lid) -> bool:
        """Whether the landmark should be in view: predicted bearing within ``ekf_visible_fraction`` of the
        largest |bearing| observed so far (the field of view, learned: a back end knows no camera), range
        between twice the associator's ``min_range_m`` and ``ekf_visible_fraction`` x its ``max_range_m``."""
        kf, p = self.kf, self.params
        c = kf.index[lid]
        zhat, _, _ = predict_observation(kf.x[:3, 0], kf.x[c:c + 2, 0], True)
        f = p.ekf_visible_fraction
        return (abs(float(zhat[0])) <= f * self._half_fov
                and 2.0 * p.association.candidates.min_range_m <= float(zhat[1]) <= f * p.association.max_range_m)

    def _existence(self, matched):
        """Landmark existence management (Notes, 5): count the frames in which each landmark is predicted
        in view and not matched (reset by a match); delete the landmarks whose count reaches
        ``ekf_max_missed_frames`` while they have fewer than ``ekf_existence_max_sightings`` sightings."""
        p = self.params
        for lid in list(self.kf.index):
            if lid in matched:
                self._missed[lid] = 0
                continue
            if not self._predicted_visible(lid):
                continue
            self._missed[lid] = self._missed.get(lid, 0) + 1
            if (self._missed[lid] >= p.ekf_max_missed_frames
                    and self.n_obs.get(lid, 0) < p.ekf_existence_max_sightings):
                self._delete(lid)
                self.deleted.append(lid)

    def _delete(self, lid):
        """Marginalise a landmark out of the state and forget its sightings (they no longer count)."""
        self.kf.remove_landmark(lid)
        self.n_obs.pop(lid, None)
        self._missed.pop(lid, None)
        for _, _, serial in self._sightings.pop(lid, []):
            self.assignments.pop(serial, None)

    def current_pose(self) -> np.ndarray:
        """The filtered pose of the latest frame (x, y, theta), O(1)."""
        return self.kf.x[:3, 0].copy()

    def estimate(self, pose_covariances: bool = True) -> Estimate:
        """Filtered poses of every frame (with ``ekf_smoother_lag_steps``: smoothed over that lag, Notes 6),
        current landmark means and marginal covariances."""
        kf = self.kf
        lms = {lid: (kf.x[c:c + 2, 0].copy(), kf.P[c:c + 2, c:c + 2].copy()) for lid, c in kf.index.items()}
        poses, covs = np.array(self._poses), np.array(self._pose_covs)
        if self._lag > 0:
            for st, c in kf.clones.items():
                poses[st], covs[st] = kf.x[c:c + 3, 0], kf.P[c:c + 3, c:c + 3]
        return Estimate(poses, lms, covs, dict(self.n_obs))

    def finalize(self) -> None:
        """Auto association: drop the landmarks with too few sightings or seen from one place only
        (:func:`slam._backend.landmarks_to_prune` without the residual test: a filter's past poses are
        not smoothed); the trajectory is left as filtered."""
        if self.params.association.mode != "auto":
            return
        kf = self.kf
        lms = {lid: kf.x[c:c + 2, 0] for lid, c in kf.index.items()}
        sightings = {lid: [(k, o) for k, o, _ in s] for lid, s in self._sightings.items()}
        poses = self.estimate().poses
        for lid in landmarks_to_prune(self.params, poses, lms, sightings, check_residuals=False):
            self._delete(lid)
            self.pruned.append(lid)
