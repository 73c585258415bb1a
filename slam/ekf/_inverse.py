"""EKF-SLAM with inverse-depth bearing-only landmarks (the 2-D form of Civera, Davison and Montiel 2008).

A landmark seen by bearings only enters the filter as y = (a_x, a_y, phi, rho): the position a of the
viewpoint it was first seen from (the anchor), the world direction phi of that first ray and the inverse
depth rho along it, with a wide Gaussian on rho. The point is p = a + m(phi) / rho, m(phi) = (cos phi,
sin phi). A point at low parallax is close to Gaussian in these coordinates (Civera et al. 2008, Sec. III),
where its Euclidean position is not, so it constrains the heading from its first sightings and no parallax
wait is needed. Once its depth is well determined (the linearity index of Civera et al. 2008, Sec. VI,
below a threshold) it is converted to an ordinary (x, y) landmark of :class:`slam.ekf.SlamEKF`.

The EKF with known association on bearing-only streams (:func:`resolve_inverse_depth`).
"""

from __future__ import annotations

import math
import numpy as np

from slam._params import InverseDepthParams, SlamParams
from slam._types import Estimate, strip_range
from slam.ekf._filter import SlamEKF
from slam.ekf._slam import EkfSlam

__all__ = ["InverseDepthParams", "InverseDepthEKF", "InverseDepthEkfSlam", "resolve_inverse_depth"]


def resolve_inverse_depth(params: SlamParams) -> "InverseDepthParams | None":
    """The inverse-depth settings :func:`slam.make_backend` builds an EKF with; None means the Euclidean EKF
    of :mod:`slam.ekf._slam`.

    Parameters
    ----------
    params : SlamParams

    Returns
    -------
    InverseDepthParams or None
        ``params.ekf.inverse_depth`` with known association on a bearing-only stream (``use_range`` False)
        whose updates use the stated noise (``EkfParams.update_noise`` "stated"); otherwise None.

    Notes
    -----
    A bearing-only point is close to Gaussian in inverse depth at low parallax, where its Euclidean
    position is not (Civera, Davison and Montiel 2008), so it constrains the heading from its first
    sightings. With own association the Euclidean EKF is used: the landmarks would enter sooner with wide
    depth gates, and the wrong pairings the filter cannot undo would get more chances.
    """
    if not isinstance(params, SlamParams):
        raise TypeError(f"params: expected SlamParams, got {type(params).__name__}")
    if params.association.mode == "known" and not params.stream.use_range and params.ekf.update_noise == "stated":
        return params.ekf.inverse_depth
    return None


class InverseDepthEKF(SlamEKF):
    """:class:`slam.ekf.SlamEKF` with inverse-depth landmarks (``inverse``: id -> column of a_x).

    Parameters
    ----------
    pose0, P0, linearisation
        As for :class:`SlamEKF`; "standard" or "invariant" only.

    Notes
    -----
    1. Initialisation from one bearing z (sigma_z) seen from the pose (t, theta) in columns c..c+2 (the
       robot, 0, or a clone): y = (a, phi, rho) = (t, theta + z, rho_0). G = dy/d(t, theta) =
       [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]]; P_y* = G P_c*, P_yy = G P_cc G^T + diag(0, 0,
       sigma_z^2, sigma_rho^2) (Civera et al. 2008, Sec. IV). N_y = G N_c: the anchor moves with the
       global translation and rotation like a point, phi turns with the rotation, rho is invariant.
    2. Bearing from the pose (t, theta): q = m(phi) - rho (t - a) = rho (p - t) (the direction to p, scaled),
       h = atan2(q_y, q_x) - theta. With g = [-q_y, q_x] / |q|^2:
       dh/dt = -rho g, dh/dtheta = -1, dh/da = rho g, dh/dphi = g . (-sin phi, cos phi), dh/drho = g . (a - t).
       H N = 0 for the global translation (dh/dt + dh/da = 0) and rotation (q turns with it).
    3. "invariant": the anchor is a position owned by the robot's heading, phi and rho are additive
       (their rows of the unobservable subspace, 1 and 0 in the rotation, do not depend on the estimate).
    4. Conversion: p = a + m / rho, J = dp/dy = [I, m_perp / rho, -m / rho^2] (m_perp = (-sin phi, cos phi));
       the 4 rows become 2: P_p* = J P_y*, P_pp = J P_yy J^T, N_p = J N_y (Civera et al. 2008, Sec. VI).
    5. With a diameter (``add_inverse(..., diameter=...)``) the landmark carries ln D as well (a fifth state,
       in ``diameter``), and its first sighting's angular width alpha sets the depth: ln D ~ N(mu_D, s_D^2)
       (the prior), rho = alpha / D, so P_rho,lnD = -rho s_D^2 and P_rho,rho = rho^2 (s_D^2 + R_w) (R_w the
       variance of the log-width row), in place of the wide prior on rho. A later width is the row
       h = ln D - ln d = ln D - ln |q| + ln rho: dh/dt = rho g2, dh/da = -rho g2, dh/dphi = -g2 . m_perp,
       dh/drho = 1 / rho - g2 . (a - t), dh/dlnD = 1, g2 = q / |q|^2. Conversion keeps ln D (J gets a third
       row for it).

    References
    ----------
    J. Civera, A. J. Davison, J. M. M. Montiel, "Inverse depth parametrization for monocular SLAM",
    IEEE T-RO 24(5), 2008.
    """

    def __init__(self, pose0, P0, linearisation: str = "standard"):
        if linearisation not in ("standard", "invariant"):
            raise ValueError(f"linearisation: the inverse-depth EKF supports 'standard' or 'invariant', got "
                             f"{linearisation!r}")
        super().__init__(pose0, P0, linearisation)
        self.inverse = {}                                  # landmark id -> column of a_x of (a, phi, rho)
        self.min_rho = 0.0

    def _owners(self):
        pos, own = super()._owners()
        anchors = list(self.inverse.values())
        return np.r_[pos, np.array(anchors, dtype=int)], np.r_[own, np.full(len(anchors), 2, dtype=int)]

    def _retract(self, dx):
        super()._retract(dx)
        for c in self.inverse.values():
            self.x[c + 2, 0] = math.atan2(math.sin(self.x[c + 2, 0]), math.cos(self.x[c + 2, 0]))
            self.x[c + 3, 0] = max(float(self.x[c + 3, 0]), self.min_rho)     # rho >= rho_min
            if self.linearisation == "invariant":                             # Notes, 3
                self.N[c + 2] = (0.0, 0.0, 1.0)
                self.N[c + 3] = 0.0

    def _remove(self, spans):
        drop = np.zeros(self.n, dtype=bool)
        for c, w in spans:
            drop[c:c + w] = True
        shift = np.cumsum(drop)
        inverse = {lid: int(k - shift[k]) for lid, k in self.inverse.items() if not drop[k]}
        super()._remove(spans)
        self.inverse = inverse

    def add_inverse(self, landmark_id, col, obs, rho0: float, sigma_rho: float, diameter=None):
        """Append an inverse-depth landmark from one bearing seen from the pose in columns col..col+2 (Notes, 1);
        ``diameter`` (mu_D, s_D^2, R_w) with an ``obs.angular_width``: with ln D, its depth from the width
        (Notes, 5)."""
        pose = self.x[col:col + 3, 0]
        phi = math.atan2(math.sin(pose[2] + obs.bearing), math.cos(pose[2] + obs.bearing))
        wide = diameter is not None and obs.angular_width is not None
        k = 5 if wide else 4
        G = np.zeros((k, 3))
        G[0, 0] = G[1, 1] = G[2, 2] = 1.0                                      # a = t, phi = theta + z
        P_cross = G @ self.P[col:col + 3, :]                                   # P_y* = G P_c*
        P_new = G @ self.P[col:col + 3, col:col + 3] @ G.T
        P_new[2, 2] += obs.sigma_bearing ** 2
        y = [pose[0], pose[1], phi, rho0]
        if wide:                                                               # Notes, 5: rho = alpha / D
            mu, vd, rw = diameter
            rho = max(obs.angular_width * math.exp(-mu), self.min_rho)
            y = [pose[0], pose[1], phi, rho, mu]
            P_new[3, 3] += rho ** 2 * (vd + rw)
            P_new[3, 4] = P_new[4, 3] = -rho * vd
            P_new[4, 4] += vd
        else:
            P_new[3, 3] += sigma_rho ** 2
        self.inverse[landmark_id] = self._append(y, P_cross, P_new, G @ self.N[col:col + 3])
        if wide:
            self.diameter[landmark_id] = self.inverse[landmark_id] + 4
        return self.inverse[landmark_id]

    def inverse_width_jacobian(self, col, landmark_id):
        """Predicted log-width ln D - ln d of an inverse-depth landmark with ln D from the pose at columns
        col..col+2 and dh/d[pose, y, ln D] (1, 8), Notes 5."""
        c, cd = self.inverse[landmark_id], self.diameter[landmark_id]
        t = self.x[col:col + 2, 0]
        a, phi, rho = self.x[c:c + 2, 0], float(self.x[c + 2, 0]), max(float(self.x[c + 3, 0]), 1e-9)
        m = np.array([math.cos(phi), math.sin(phi)])
        q = m - rho * (t - a)
        qq = max(float(q @ q), 1e-18)
        g2 = q / qq                                                            # d ln|q| / dq
        H = np.zeros((1, 8))
        H[0, 0:2] = rho * g2                                                   # dh/dt
        H[0, 3:5] = -rho * g2                                                  # dh/da
        H[0, 5] = -g2 @ np.array([-m[1], m[0]])                                # dh/dphi
        H[0, 6] = 1.0 / rho - g2 @ (a - t)                                     # dh/drho
        H[0, 7] = 1.0                                                          # dh/dlnD
        return float(self.x[cd, 0]) - 0.5 * math.log(qq) + math.log(rho), H

    def update_inverse_width(self, col, landmark_id, angular_width: float, R: float) -> float:
        """EKF update by the log-width row of an inverse-depth landmark with ln D (Notes, 5); returns the NIS."""
        h, H = self.inverse_width_jacobian(col, landmark_id)
        c = self.inverse[landmark_id]
        cols = np.r_[np.arange(col, col + 3), np.arange(c, c + 4), self.diameter[landmark_id]]
        self.z = np.array([math.log(angular_width)])
        return self.update_residual(np.array([math.log(angular_width) - h]), np.array([[R]]), H, cols)

    def inverse_jacobian(self, col, landmark_id):
        """Predicted bearing of an inverse-depth landmark from the pose at columns col..col+2 and dh/d[pose, y]
        (1, 7), Notes 2."""
        c = self.inverse[landmark_id]
        t, th = self.x[col:col + 2, 0], float(self.x[col + 2, 0])
        a, phi, rho = self.x[c:c + 2, 0], float(self.x[c + 2, 0]), float(self.x[c + 3, 0])
        m = np.array([math.cos(phi), math.sin(phi)])
        q = m - rho * (t - a)                                                  # q = m - rho (t - a)
        g = np.array([-q[1], q[0]]) / float(q @ q)                             # d atan2(q) / dq
        H = np.empty((1, 7))
        H[0, 0:2] = -rho * g                                                   # dh/dt
        H[0, 2] = -1.0                                                         # dh/dtheta
        H[0, 3:5] = rho * g                                                    # dh/da
        H[0, 5] = g @ np.array([-m[1], m[0]])                                  # dh/dphi
        H[0, 6] = g @ (a - t)                                                  # dh/drho
        zhat = math.atan2(q[1], q[0]) - th
        return math.atan2(math.sin(zhat), math.cos(zhat)), H

    def update_inverse(self, col, landmark_id, obs) -> float:
        """EKF update (Joseph form) by one bearing of an inverse-depth landmark from the pose at col..col+2;
        returns the NIS."""
        zhat, H = self.inverse_jacobian(col, landmark_id)
        c = self.inverse[landmark_id]
        cols = np.r_[np.arange(col, col + 3), np.arange(c, c + 4)]
        y = obs.bearing - zhat
        y = math.atan2(math.sin(y), math.cos(y))                               # wrapped residual
        self.z = np.array([obs.bearing])
        return self.update_residual(np.array([y]), np.array([[obs.sigma_bearing ** 2]]), H, cols)

    def inverse_point(self, landmark_id, rho_floor: float = 0.0):
        """(p, J, cols): the Euclidean point a + m / rho (rho at least ``rho_floor``) and J = dp/dy (Notes, 4)."""
        c = self.inverse[landmark_id]
        a, phi = self.x[c:c + 2, 0], float(self.x[c + 2, 0])
        rho = max(float(self.x[c + 3, 0]), rho_floor, 1e-9)
        m = np.array([math.cos(phi), math.sin(phi)])
        J = np.hstack([np.eye(2), (np.array([-m[1], m[0]]) / rho)[:, None], (-m / rho ** 2)[:, None]])
        return a + m / rho, J, np.arange(c, c + 4)

    def depth_relative_sigma(self, landmark_id) -> float:
        """sigma_rho / rho of an inverse-depth landmark (= sigma_d / d to first order)."""
        c = self.inverse[landmark_id]
        return math.sqrt(max(float(self.P[c + 3, c + 3]), 0.0)) / max(float(self.x[c + 3, 0]), 1e-9)

    def linearity(self, landmark_id) -> float:
        """Civera's linearity index of the depth coding, L_d = 4 sigma_d |cos alpha| / d_1 (Params)."""
        c = self.inverse[landmark_id]
        rho = max(float(self.x[c + 3, 0]), 1e-9)
        p, _, _ = self.inverse_point(landmark_id)
        d1 = p - self.x[:2, 0]
        n1 = max(float(np.hypot(*d1)), 1e-9)
        phi = float(self.x[c + 2, 0])
        cos_a = (math.cos(phi) * d1[0] + math.sin(phi) * d1[1]) / n1
        sigma_d = math.sqrt(max(float(self.P[c + 3, c + 3]), 0.0)) / rho ** 2   # sigma_d = sigma_rho / rho^2
        return 4.0 * sigma_d * abs(cos_a) / n1

    def convert(self, landmark_id):
        """Replace an inverse-depth landmark by its (x, y) point, same id (Notes, 4); ln D is kept (Notes, 5)."""
        p, J, cols = self.inverse_point(landmark_id)
        spans = [(self.inverse[landmark_id], 4)]
        cd = self.diameter.pop(landmark_id, None)
        if cd is not None:                                                     # (p, ln D) from (y, ln D)
            J = np.vstack([np.hstack([J, np.zeros((2, 1))]), np.eye(1, 5, 4)])
            cols = np.r_[cols, cd]
            p = np.r_[p, self.x[cd, 0]]
            spans.append((cd, 1))
        P_cross = J @ self.P[cols, :]                                          # P_p* = J P_y*
        P_new = J @ self.P[np.ix_(cols, cols)] @ J.T                           # P_pp = J P_yy J^T
        N_new = J @ self.N[cols]
        self.inverse.pop(landmark_id)
        self.index[landmark_id] = self._append(p, P_cross, P_new, N_new)
        if cd is not None:
            self.diameter[landmark_id] = self.index[landmark_id] + 2
        self._remove(spans)


class InverseDepthEkfSlam(EkfSlam):
    """EKF-SLAM back end with known association whose bearing-only landmarks start in inverse depth (the EKF
    with known association on bearing-only streams, :func:`resolve_inverse_depth`).

    Parameters
    ----------
    params : SlamParams
        As for :class:`slam.ekf.EkfSlam`; known association, bearing-only (``use_range`` False), updates
        with the stated noise (``EkfParams.update_noise`` "stated").
    landmark_ids : iterable of int, optional
        Known association: allowed landmark ids.
    inverse : InverseDepthParams, optional
        None (default): ``params.ekf.inverse_depth``.

    Notes
    -----
    Per frame, after the odometry prediction of :class:`EkfSlam`:

    1. Known association (undelayed, Civera et al. 2008): a sighting of an id not in the filter initialises
       an inverse-depth landmark from itself (:meth:`InverseDepthEKF.add_inverse`); a sighting of an
       inverse-depth landmark is an EKF update with its Jacobian (:meth:`InverseDepthEKF.update_inverse`);
       a sighting of a converted landmark is the bearing update of :class:`EkfSlam` (with its R inflation
       when the point is loose relative to the robot, ``EkfParams.max_relative_sigma_fraction``).
    2. After the frame every inverse-depth landmark whose linearity index is below
       ``convert_linearity`` is converted to (x, y) (:meth:`InverseDepthEKF.convert`).
    3. With ``EkfParams.diameter`` (and a log-width sigma), a landmark first seen with an ``angular_width``
       carries ln D: its depth from the width and the diameter prior (:class:`InverseDepthEKF`, Notes 5), and
       each later width is one more update after the bearing, before and after its conversion.
    """

    def __init__(self, params: SlamParams, landmark_ids=None, inverse: InverseDepthParams | None = None):
        if inverse is None:
            inverse = params.ekf.inverse_depth
        if not isinstance(inverse, InverseDepthParams):
            raise TypeError(f"inverse: expected InverseDepthParams, got {type(inverse).__name__}")
        if params.stream.use_range:
            raise ValueError("params.stream.use_range: the inverse-depth EKF is for bearing-only streams; use "
                             "make_backend('ekf', ...) with ranges")
        if params.association.mode != "known":
            raise ValueError(f"params.association.mode: the inverse-depth EKF is for known association, got "
                             f"{params.association.mode!r}; use make_backend('ekf', ...)")
        if params.ekf.update_noise != "stated":
            raise ValueError(f"params.ekf.update_noise: the inverse-depth EKF updates with the stated sigmas "
                             f"only, got {params.ekf.update_noise!r}")
        self.inv = inverse
        super().__init__(params, landmark_ids)
        kf = InverseDepthEKF(np.asarray(params.stream.initial_pose, dtype=float), self.kf.P.copy(), self.linearisation)
        kf.min_rho = inverse.min_inverse_depth
        self.kf = kf
        R = params.association.max_range_m
        self._rho0 = 2.0 / R if inverse.initial_inverse_depth is None else inverse.initial_inverse_depth
        self._sigma_rho = 1.0 / R if inverse.sigma_inverse_depth is None else inverse.sigma_inverse_depth
        self._rho0 = max(self._rho0, inverse.min_inverse_depth)
        self.conversions = 0
        d = self._diam                                          # Notes, 3 (EkfSlam's, Notes 5)
        self._diam_init = None if d is None else (d.prior_log, d.prior_sigma_log ** 2, self._diam_R)

    def _update_point(self, lid, o, col=0):
        """Bearing update of a converted (x, y) landmark from the pose at col..col+2, as in
        :meth:`EkfSlam.update` (R inflation, with the landmark's sigma relative to the robot)."""
        kf = self.kf
        c = kf.index[lid]
        cols = np.array([col, col + 1, col + 2, c, c + 1])
        H = kf.observation_jacobian(cols, False)
        z = np.array([o.bearing])
        R = np.array([[o.sigma_bearing ** 2]])
        r_lm = max(math.hypot(*(kf.x[c:c + 2, 0] - kf.x[col:col + 2, 0])), 1e-9)
        ratio = kf.relative_sigma(lid) / (self._max_rel_fraction * r_lm)
        if ratio > 1.0:
            R = R * ratio ** 8                                  # EkfSlam Notes, 2
            self.downweighted_updates += 1
        y, _ = kf.innovation(z, R, H, cols)
        kf.z = z.copy()
        kf.update_residual(y, R, H, cols)

    def _use(self, lid, o, col=0):
        """Apply one sighting of a landmark in the filter from the pose at col (0: the robot), and its width
        when the landmark carries ln D (Notes, 3)."""
        kf = self.kf
        if lid in kf.inverse:
            kf.update_inverse(col, lid, o)
            if lid in kf.diameter and o.angular_width is not None:
                kf.update_inverse_width(col, lid, o.angular_width, self._diam_R)
        else:
            self._update_point(lid, o, col)
            if lid in kf.diameter and o.angular_width is not None:
                kf.update_width(col, lid, o.angular_width, self._diam_R)

    def _record(self, lid, step, o, serial):
        self.n_obs[lid] = self.n_obs.get(lid, 0) + 1
        self.assignments[serial] = lid
        self._sightings.setdefault(lid, []).append((step, o, serial))

    def update(self, observations) -> list:
        """Associate and apply one frame (Notes); return the landmark id of each observation (None: pending)."""
        obs = strip_range(observations, False)
        serials = list(range(self.serial, self.serial + len(obs)))
        self.serial += len(obs)
        out = [None] * len(obs)
        kf = self.kf
        self.assoc.check_known(obs, list(kf.index) + list(kf.inverse))
        for i, o in enumerate(obs):
            lid = o.landmark_id
            if lid in kf.index or lid in kf.inverse:
                self._use(lid, o)
            else:                                               # Notes, 1: undelayed initialisation
                kf.add_inverse(lid, 0, o, self._rho0, self._sigma_rho, diameter=self._diam_init)
            out[i] = lid
            self._record(lid, self.step, o, serials[i])
        if self.inv.convert_linearity > 0:                      # Notes, 2
            for lid in [lid for lid in kf.inverse if kf.linearity(lid) < self.inv.convert_linearity]:
                kf.convert(lid)
                self.conversions += 1
        self._poses[-1] = kf.x[:3, 0].copy()
        self._pose_covs[-1] = kf.P[:3, :3].copy()
        return out

    def estimate(self, pose_covariances: bool = True) -> Estimate:
        """As :meth:`EkfSlam.estimate`, plus the inverse-depth landmarks whose sigma_rho / rho is below
        ``report_max_relative_sigma``, as points a + m / rho with J P_yy J^T."""
        est = super().estimate(pose_covariances)
        kf = self.kf
        for lid in kf.inverse:
            if kf.depth_relative_sigma(lid) < self.inv.report_max_relative_sigma:
                p, J, cols = kf.inverse_point(lid)
                est.landmarks[lid] = (p.copy(), J @ kf.P[np.ix_(cols, cols)] @ J.T)
        return est
