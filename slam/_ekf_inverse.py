"""EKF-SLAM with inverse-depth bearing-only landmarks (the 2-D form of Civera, Davison and Montiel 2008).

A landmark seen by bearings only enters the filter as y = (a_x, a_y, phi, rho): the position a of the
viewpoint it was first seen from (the anchor), the world direction phi of that first ray and the inverse
depth rho along it, with a wide Gaussian on rho. The point is p = a + m(phi) / rho, m(phi) = (cos phi,
sin phi). A point at low parallax is close to Gaussian in these coordinates (Civera et al. 2008, Sec. III),
where its Euclidean position is not, so it constrains the heading from its first sightings and no parallax
wait is needed. Once its depth is well determined (the linearity index of Civera et al. 2008, Sec. VI,
below a threshold) it is converted to an ordinary (x, y) landmark of :class:`slam._ekf.SlamEKF`.

The default EKF with known association on bearing-only streams since session 11 (:func:`resolve_inverse_depth`);
opt-in with own association: ``make_backend("ekf", SlamParams(ekf_inverse_depth=InverseDepthParams()))`` returns
an :class:`InverseDepthEkfSlam`; ``benchmarks/bench_montecarlo.py`` configs with the part ``idp`` go through it,
and ``euc`` gives the Euclidean EKF. Bearing-only streams only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from slam.association import predict_observation
from slam._backend import Estimate, SlamParams, strip_range
from slam._ekf import EkfSlam, SlamEKF

__all__ = ["InverseDepthParams", "InverseDepthEKF", "InverseDepthEkfSlam", "resolve_inverse_depth"]


@dataclass(frozen=True)
class InverseDepthParams:
    """Settings of the inverse-depth landmarks.

    Parameters
    ----------
    initial_inverse_depth : float, optional
        Prior mean rho_0 of the inverse depth of a new landmark, 1/m. None: 2 / max_range (the
        association's ``max_range_m``; 0.1, i.e. 10 m, for the 20 m sensor of the 2-D Monte Carlo).
    sigma_inverse_depth : float, optional
        Prior standard deviation sigma_rho of the inverse depth, 1/m. None: 1 / max_range, so that
        rho_0 +- 2 sigma_rho = [0, 4 / max_range]: depths from a quarter of the sensor's range to infinity
        (Civera et al. 2008 take rho_0 = 0.1, sigma_rho = 0.5 for a camera that sees from about 1 m to
        infinity; a tree is first seen near the sensor's range, at the edge of the field of view, or both).
        Chosen on the 2-D Monte Carlo tuning seeds 0..29, known association (mean ATE 0.683 m; sigma_rho
        0.03 / 0.07 / 0.1 / 0.2: 0.664 (one seed above odometry) / 0.716 / 0.767 / 2.110 m; rho_0 0.08 /
        0.2: 0.708 / 0.884 m).
    min_inverse_depth : float
        After an update rho is kept at or above this value, 1/m (a point behind its anchor, rho < 0, is
        not a tree in view; the bearing model flips there).
    convert_linearity : float
        A landmark is converted to (x, y) once Civera's linearity index of the depth coding
        L_d = 4 sigma_d |cos alpha| / d_1 falls below this (sigma_d = sigma_rho / rho^2 the depth sigma
        along the anchor ray, d_1 the distance from the current pose, alpha the angle between the anchor
        ray and the current one; Civera et al. 2008, Sec. VI, switch at 10 %). 0: never converted.
    report_max_relative_sigma : float
        ``estimate()`` lists an unconverted landmark as a map point only if sigma_rho / rho is below this
        (its depth known to that fraction); the others stay in the filter but are not reported.
    min_views : int
        Auto association: bearing-only sightings a candidate track needs to be promoted (the associator's
        ``min_views``).
    min_parallax_deg : float
        Auto association: the associator's parallax test at promotion, degrees (its default is 5; the
        inverse depth does not need the parallax, only the consistency of the track).
    max_init_sigma_m : float
        Auto association: the associator's cap on the triangulated point's sigma at promotion, metres
        (its default is 1.5; here no cap by default, for the same reason).
    """

    initial_inverse_depth: float | None = None
    sigma_inverse_depth: float | None = None
    min_inverse_depth: float = 0.01
    convert_linearity: float = 0.1
    report_max_relative_sigma: float = 0.3
    min_views: int = 3
    min_parallax_deg: float = 1.0
    max_init_sigma_m: float = 1e6

    def __post_init__(self):
        for name in ("sigma_inverse_depth", "min_inverse_depth"):
            v = getattr(self, name)
            if v is None and name == "sigma_inverse_depth":
                continue
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"InverseDepthParams.{name}: expected a finite value > 0 (1/m), got {v}")
        r0 = self.initial_inverse_depth
        if r0 is not None and not (math.isfinite(r0) and r0 >= self.min_inverse_depth):
            raise ValueError(f"InverseDepthParams.initial_inverse_depth: expected None or a finite value >= "
                             f"min_inverse_depth ({self.min_inverse_depth}), got {r0}")
        for name in ("convert_linearity", "min_parallax_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"InverseDepthParams.{name}: expected a finite value >= 0, got {v}")
        if not self.max_init_sigma_m > 0:
            raise ValueError(f"InverseDepthParams.max_init_sigma_m: expected > 0, got {self.max_init_sigma_m}")
        if not self.report_max_relative_sigma > 0:
            raise ValueError(f"InverseDepthParams.report_max_relative_sigma: expected > 0, got "
                             f"{self.report_max_relative_sigma}")
        if int(self.min_views) != self.min_views or self.min_views < 2:
            raise ValueError(f"InverseDepthParams.min_views: expected an integer >= 2, got {self.min_views}")


def resolve_inverse_depth(params: SlamParams) -> "InverseDepthParams | None":
    """The inverse-depth settings :func:`slam.make_backend` builds an EKF with (``SlamParams.ekf_inverse_depth``,
    None resolved); None means the Euclidean EKF of :mod:`slam._ekf`.

    Parameters
    ----------
    params : SlamParams

    Returns
    -------
    InverseDepthParams or None
        ``params.ekf_inverse_depth`` when it is an :class:`InverseDepthParams`; None when it is False. For
        None (the default): ``InverseDepthParams()`` with known association on a bearing-only stream
        (``use_range`` False) when the EKF settings are ones the inverse-depth filter supports
        (``ekf_linearisation`` None, "standard" or "invariant", ``ekf_update_noise`` "stated", no smoother
        lag, no range biases, no drift model); otherwise None.

    Notes
    -----
    Why known association only (README "SLAM back ends"; the measurements in docs/JOURNAL.md, "EKF pass
    (session 8)" and "EKF pass (session 11)"):

    1. Known association, 2-D Monte Carlo: held out 100..149 mean ATE 1.332 -> 0.693 m (3.27x -> 1.70x the
       limit), mean pose NEES 3.51 -> 3.38 (inside the 95 % bounds [2.36, 3.72]), 3x faster (session 8);
       tuning 0..29 1.324 -> 0.683 m (session 11). A bearing-only point is close to Gaussian in inverse
       depth at low parallax, where its Euclidean position is not (Civera, Davison and Montiel 2008), so it
       constrains the heading from its first sightings.
    2. Own association: worse (held out 2.878 -> 3.850 m, session 8). The landmarks enter sooner with wide
       depth gates, and the wrong pairings the filter cannot undo get more chances. With oracle association
       it is the best EKF (tuning 0..29: 0.883 m, 2.09x, against 1.839 m for the Euclidean EKF), so what
       blocks it there is the association.
    """
    if not isinstance(params, SlamParams):
        raise TypeError(f"params: expected SlamParams, got {type(params).__name__}")
    v = params.ekf_inverse_depth
    if v is False:
        return None
    if v is not None:
        return v
    supported = (params.ekf_linearisation in (None, "standard", "invariant") and params.ekf_update_noise == "stated"
                 and not params.ekf_smoother_lag_steps and params.ekf_range_bias_sigma_m is None
                 and not params.ekf_drift_model)
    if params.association.mode == "known" and not params.use_range and supported:
        return InverseDepthParams()
    return None


class InverseDepthEKF(SlamEKF):
    """:class:`slam._ekf.SlamEKF` with inverse-depth landmarks (``inverse``: id -> column of a_x).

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

    def add_inverse(self, landmark_id, col, obs, rho0: float, sigma_rho: float):
        """Append an inverse-depth landmark from one bearing seen from the pose in columns col..col+2 (Notes, 1)."""
        pose = self.x[col:col + 3, 0]
        phi = math.atan2(math.sin(pose[2] + obs.bearing), math.cos(pose[2] + obs.bearing))
        G = np.zeros((4, 3))
        G[0, 0] = G[1, 1] = G[2, 2] = 1.0                                      # a = t, phi = theta + z
        P_cross = G @ self.P[col:col + 3, :]                                   # P_y* = G P_c*
        P_new = G @ self.P[col:col + 3, col:col + 3] @ G.T + np.diag([0.0, 0.0, obs.sigma_bearing ** 2,
                                                                      sigma_rho ** 2])
        self.inverse[landmark_id] = self._append([pose[0], pose[1], phi, rho0], P_cross, P_new,
                                                 G @ self.N[col:col + 3])
        return self.inverse[landmark_id]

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
        """Replace an inverse-depth landmark by its (x, y) point, same id (Notes, 4)."""
        p, J, cols = self.inverse_point(landmark_id)
        P_cross = J @ self.P[cols, :]                                          # P_p* = J P_y*
        P_new = J @ self.P[np.ix_(cols, cols)] @ J.T                           # P_pp = J P_yy J^T
        N_new = J @ self.N[cols]
        c = self.inverse.pop(landmark_id)
        self.index[landmark_id] = self._append(p, P_cross, P_new, N_new)
        self._remove([(c, 4)])


class InverseDepthEkfSlam(EkfSlam):
    """EKF-SLAM back end whose bearing-only landmarks start in inverse depth (the default with known association
    on bearing-only streams, :func:`resolve_inverse_depth`; ``SlamParams.ekf_inverse_depth`` with
    :func:`slam.make_backend`; ``idp`` in ``benchmarks/bench_montecarlo.py``).

    Parameters
    ----------
    params : SlamParams
        As for :class:`slam._ekf.EkfSlam`; bearing-only (``use_range`` False), ``ekf_linearisation`` None,
        "standard" or "invariant", without a smoother lag or range biases.
    landmark_ids : iterable of int, optional
        Known association: allowed landmark ids.
    inverse : InverseDepthParams, optional
        None (default): ``params.ekf_inverse_depth`` when it is an InverseDepthParams, otherwise
        ``InverseDepthParams()``.

    Notes
    -----
    Per frame, after the odometry prediction of :class:`EkfSlam`:

    1. Known association (undelayed, Civera et al. 2008): a sighting of an id not in the filter initialises
       an inverse-depth landmark from itself (:meth:`InverseDepthEKF.add_inverse`); a sighting of an
       inverse-depth landmark is an EKF update with its Jacobian (:meth:`InverseDepthEKF.update_inverse`);
       a sighting of a converted landmark is the bearing update of :class:`EkfSlam` (with its R inflation
       when the point is loose relative to the robot, ``ekf_max_relative_sigma_fraction``).
    2. Auto association (delayed by the candidate tracks, not by parallax): the associator gates the
       sightings against all landmarks; an inverse-depth landmark is handed to it as the point
       a + m / max(rho, 1 / (1.1 max_range)) with the covariance J P_yy J^T and cross-covariance
       P_xy J^T (the same first-order S as in inverse depth at that point). Candidate tracks are promoted
       after ``InverseDepthParams.min_views`` consistent sightings and ``min_parallax_deg``; the promoted
       landmark is initialised in inverse depth at its earliest sighting whose pose is still in the state
       (a clone, ``ekf_clone_window_steps``, default 60 here) and updated by each later one from its own
       pose, so every sighting is used once, with the right correlations (the clones of
       :class:`EkfSlam`).
    3. After the frame every inverse-depth landmark whose linearity index is below
       ``convert_linearity`` is converted to (x, y) (:meth:`InverseDepthEKF.convert`).
    """

    def __init__(self, params: SlamParams, landmark_ids=None, inverse: InverseDepthParams | None = None):
        if inverse is None:                 # make_backend("ekf", params) passes params.ekf_inverse_depth
            inverse = (params.ekf_inverse_depth if isinstance(params.ekf_inverse_depth, InverseDepthParams)
                       else InverseDepthParams())
        if not isinstance(inverse, InverseDepthParams):
            raise TypeError(f"inverse: expected InverseDepthParams, got {type(inverse).__name__}")
        if params.use_range:
            raise ValueError("params.use_range: the inverse-depth EKF is for bearing-only streams; use "
                             "make_backend('ekf', ...) with ranges")
        if params.ekf_smoother_lag_steps or params.ekf_range_bias_sigma_m is not None or params.ekf_drift_model:
            raise ValueError("params: ekf_smoother_lag_steps, ekf_range_bias_sigma_m and ekf_drift_model are not "
                             "supported by the inverse-depth EKF")
        if params.ekf_update_noise != "stated":
            raise ValueError(f"params.ekf_update_noise: the inverse-depth EKF updates with the stated sigmas "
                             f"only, got {params.ekf_update_noise!r}")
        self.inv = inverse
        known = params.association.mode == "known"
        if not known:
            ap = replace(params.association, candidates=replace(
                params.association.candidates, min_views=inverse.min_views, min_parallax_deg=inverse.min_parallax_deg,
                max_init_sigma_m=inverse.max_init_sigma_m))
            params = replace(params, association=ap, ekf_max_init_sigma_m=inverse.max_init_sigma_m,
                             ekf_clone_window_steps=60 if params.ekf_clone_window_steps is None
                             else params.ekf_clone_window_steps)
        super().__init__(params, landmark_ids)
        kf = InverseDepthEKF(np.asarray(params.initial_pose, dtype=float), self.kf.P.copy(), self.linearisation)
        kf.min_rho = inverse.min_inverse_depth
        self.kf = kf
        R = params.association.max_range_m
        self._rho0 = 2.0 / R if inverse.initial_inverse_depth is None else inverse.initial_inverse_depth
        self._sigma_rho = 1.0 / R if inverse.sigma_inverse_depth is None else inverse.sigma_inverse_depth
        self._rho0 = max(self._rho0, inverse.min_inverse_depth)
        self.conversions = 0

    # ------------------------------------------------------------------ association table
    def _landmark_table(self):
        kf = self.kf
        out = {lid: (kf.x[c:c + 2, 0], kf.P[c:c + 2, c:c + 2], kf.P[:3, c:c + 2]) for lid, c in kf.index.items()}
        floor = 1.0 / (1.1 * self.params.association.max_range_m)
        for lid in kf.inverse:
            p, J, cols = kf.inverse_point(lid, rho_floor=floor)
            out[lid] = (p, J @ kf.P[np.ix_(cols, cols)] @ J.T, kf.P[:3, cols] @ J.T)
        return out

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
        """Apply one sighting of a landmark in the filter from the pose at col (0: the robot)."""
        if lid in self.kf.inverse:
            self.kf.update_inverse(col, lid, o)
        else:
            self._update_point(lid, o, col)

    def _record(self, lid, step, o, serial):
        self.n_obs[lid] = self.n_obs.get(lid, 0) + 1
        self.assignments[serial] = lid
        self._sightings.setdefault(lid, []).append((step, o, serial))

    def _insert_rays(self, lid, rays):
        """Notes, 2: initialise at the earliest sighting whose pose is in the state, update by the others."""
        kf = self.kf
        usable = []
        for r in sorted(rays, key=lambda r: r.step):
            if r.step == self.step:
                usable.append((0, r))
            elif r.step in kf.clones and r.step >= self.step - self._clone_window:
                usable.append((kf.clones[r.step], r))
        col0, r0 = usable[0]
        kf.add_inverse(lid, col0, r0.observation, self._rho0, self._sigma_rho)
        for col, r in usable[1:]:
            kf.update_inverse(col, lid, r.observation)
        return [r for _, r in usable]

    def update(self, observations) -> list:
        """Associate and apply one frame (Notes); return the landmark id of each observation (None: pending)."""
        obs = strip_range(observations, False)
        serials = list(range(self.serial, self.serial + len(obs)))
        self.serial += len(obs)
        if obs:
            self._half_fov = max(self._half_fov, max(abs(o.bearing) for o in obs))
        out = [None] * len(obs)
        kf = self.kf
        if self.params.association.mode == "known":
            self.assoc.check_known(obs, list(kf.index) + list(kf.inverse))
            for i, o in enumerate(obs):
                lid = o.landmark_id
                if lid in kf.index or lid in kf.inverse:
                    self._use(lid, o)
                else:                                           # Notes, 1: undelayed initialisation
                    kf.add_inverse(lid, 0, o, self._rho0, self._sigma_rho)
                out[i] = lid
                self._record(lid, self.step, o, serials[i])
        elif obs:
            res = self.assoc.associate(self.step, kf.x[:3, 0].copy(), kf.P[:3, :3].copy(), self._landmark_table(),
                                       obs, serials, self._odo)
            for i, lid in res.matches:
                self._use(lid, obs[i])
                out[i] = lid
                self._record(lid, self.step, obs[i], serials[i])
            used_now = set()
            for nl in res.new_landmarks:
                if nl.landmark_id in kf.index or nl.landmark_id in kf.inverse:
                    continue
                for r in self._insert_rays(nl.landmark_id, nl.rays):
                    self._record(nl.landmark_id, r.step, r.observation, r.serial)
                    if r.step == self.step:
                        out[serials.index(r.serial)] = nl.landmark_id
                        used_now.add(serials.index(r.serial))
            if self._clone_window > 0 and any(i not in used_now for i in res.pending):
                kf.add_clone(self.step)                         # sightings held in candidate tracks
        if self.inv.convert_linearity > 0:                      # Notes, 3
            for lid in [lid for lid in kf.inverse if kf.linearity(lid) < self.inv.convert_linearity]:
                kf.convert(lid)
                self.conversions += 1
        old = [st for st in kf.clones if st < self.step - self._clone_window]
        if old:
            kf.remove_clones(old)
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

    def finalize(self) -> None:
        """Auto association: convert the well-determined inverse-depth landmarks (as ``estimate()`` reports
        them), then prune as :meth:`EkfSlam.finalize`."""
        if self.params.association.mode == "auto":
            for lid in [lid for lid in self.kf.inverse
                        if self.kf.depth_relative_sigma(lid) < self.inv.report_max_relative_sigma]:
                self.kf.convert(lid)
        super().finalize()
