"""EKF-SLAM on filterpy's ExtendedKalmanFilter: robot pose and landmark positions in one state.

State x = [x, y, theta, l1x, l1y, l2x, l2y, ..., c1x, c1y, c1theta, ...] (metres, radians), covariance P
over all of it: the robot pose, the mapped landmarks and clones of the poses at which sightings of
not-yet-mapped landmarks were made (stochastic cloning, used to initialise those landmarks consistently).

Besides x and P the filter keeps N (n, 3), a basis of the unobservable subspace of its linearised system
(global translation and rotation of the whole state, Huang, Mourikis and Roumeliotis 2008, 2010); the
right-invariant variant ("invariant", Barrau and Bonnabel 2015) re-reads P at each new estimate so that
its linearisation keeps that subspace unobservable (``EkfParams.linearisation``; :class:`SlamEKF`, Notes).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from slam.association import Ray, predict_observation, triangulate
from slam.ekf._diameter import width_measurement

__all__ = ["SlamEKF", "LINEARISATIONS"]

LINEARISATIONS = ("standard", "invariant")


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
        "standard": F and H at the latest estimates; "invariant": the right-invariant EKF (Notes).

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

    1. A block appended to the state by x_new = g(x) + e gets N_new = G N (G = dg/dx at the point where
       the filter linearised g): a clone N_r, a landmark inserted relative to the pose G_x N_r, a
       landmark initialised from its sightings -R1^-1 H1 N (:meth:`add_landmark_from_sightings`).
    2. "invariant": the right-invariant EKF (Barrau and Bonnabel 2015, 2017). The state is read as an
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
    In "standard" mode N is kept the same way, the subspace the filter would have to respect.
    3. A landmark may carry the log-diameter ln D of its trunk (``diameter``: id -> column): invariant to both
       motions (its rows of N are zero) and additive in "invariant" mode.

    References
    ----------
    G. P. Huang, A. I. Mourikis, S. I. Roumeliotis, "Analysis and improvement of the consistency of
    extended Kalman filter based SLAM", ICRA 2008; "Observability-based rules for designing consistent
    EKF SLAM estimators", IJRR 29(5), 2010. A. Barrau, S. Bonnabel, "An EKF-SLAM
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
        self.diameter = {}                                 # landmark id -> column of its ln D (Notes, 3)
        self.nis_total = 0.0                               # sum of the NIS of every update (slam._consistency)
        self.nis_rows = 0                                  # and their measurement rows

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
        self.N[:3] = _null_rows(self.x[:2, 0], True)                  # rows at the new position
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
        nis = float(yv @ self.SI @ yv)
        self.nis_total += nis
        self.nis_rows += len(yv)
        return nis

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
            self.x[rest, 0] += dx[rest]                               # headings: additive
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

    def observation_jacobian(self, cols, with_range):
        """dh/dx of one sighting at the latest estimate, restricted to ``cols`` = (pose columns, landmark
        columns): H, shape (m, 5)."""
        _, H_x, H_l = self._h(np.asarray(cols), with_range)
        return np.hstack([H_x, H_l])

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
        self.diameter = {lid: int(k - shift[k]) for lid, k in self.diameter.items() if not drop[k]}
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
        xy : ndarray, shape (2,) or (3,)
            World position (triangulated relative to the current pose estimate); a third value is the
            landmark's ln D (Notes of the class, 3).
        cov_rel : ndarray, shape (2, 2) or (3, 3)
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
        N_l = G_x N_r. With ln D the rows of G_x get a zero row for it (the diameter does not move with
        the pose).
        """
        xy = np.asarray(xy, dtype=float)
        t = self.x[:2, 0]
        th = float(self.x[2, 0])
        c, s = math.cos(th), math.sin(th)
        d = xy[:2] - t
        m = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])     # m = R^T (xy - t)
        G_x = np.array([[1.0, 0.0, -s * m[0] - c * m[1]],
                        [0.0, 1.0, c * m[0] - s * m[1]]])             # G_x = dg/dx_r
        if len(xy) == 3:
            G_x = np.vstack([G_x, np.zeros(3)])                       # ln D: no pose dependence
        P_lx = G_x @ self.P[:3, :]                                    # P_l* = G_x P_r*  (2, n)
        P_ll = G_x @ self.P[:3, :3] @ G_x.T + cov_rel                 # P_ll = G_x P_rr G_x^T + G_m S_m G_m^T
        self.index[landmark_id] = self._append(xy, P_lx, P_ll, G_x @ self.N[:3])   # N_l = G_x N_r
        if len(xy) == 3:
            self.diameter[landmark_id] = self.index[landmark_id] + 2

    def add_diameter(self, landmark_id, log_d: float, var: float):
        """Give a mapped landmark the state ln D ~ N(log_d, var), uncorrelated with the rest (a prior)."""
        self.diameter[landmark_id] = self._append([log_d], np.zeros((1, self.n)), np.array([[var]]))

    def diameter_columns(self, col, landmark_id):
        """The state columns (pose at col..col+2, l_x, l_y, ln D) of a landmark's log-width row."""
        c = self.index[landmark_id]
        return np.array([col, col + 1, col + 2, c, c + 1, self.diameter[landmark_id]])

    def update_width(self, col, landmark_id, angular_width: float, R: float) -> float:
        """EKF update by one log-width row ln alpha = ln D - ln d seen from the pose at col..col+2
        (:func:`slam.ekf._diameter.width_measurement`); returns the NIS."""
        cols = self.diameter_columns(col, landmark_id)
        h, H = width_measurement(self.x[cols[:3], 0], self.x[cols[3:5], 0], float(self.x[cols[5], 0]))
        self.z = np.array([math.log(angular_width)])
        return self.update_residual(np.array([math.log(angular_width) - h]), np.array([[R]]), H[None, :], cols)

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
        6. The landmark's rows of N are N_l = -R1^-1 H1 N_x.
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

    def remove_landmark(self, landmark_id):
        """Marginalise a landmark out of the state: drop its rows of x and rows/columns of P (and its ln D)."""
        spans = [(self.index.pop(landmark_id), 2)]
        if landmark_id in self.diameter:
            spans.append((self.diameter.pop(landmark_id), 1))
        self._remove(spans)
