"""Data association shared by the EKF and the factor graph.

Mapped landmarks are matched to observations by chi-square gating on the innovation and global nearest
neighbour (one-to-one, ``scipy.optimize.linear_sum_assignment``). Observations that match no landmark
feed candidate tracks; a candidate becomes a landmark only once it has been seen often enough from
viewpoints with enough parallax to triangulate it, so detections that do not repeat never enter the map.
In known-association mode the landmark ids come from the caller and only the triangulation test applies.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from slam._loop_closure import LoopClosureParams, register_landmarks
from slam._observations import Observation

__all__ = ["AssociationParams", "Associator", "AssociationResult", "NewLandmark", "Ray", "association_noise",
           "predict_observation", "triangulate", "wrap_angle"]

_BIG = 1e12          # cost of a forbidden pairing in the assignment matrix
_MIN_GATING_RANGE_M = 0.25   # a landmark this close to the robot is not matched (bearing Jacobian ~ 1/r)


@functools.lru_cache(maxsize=None)
def _chi2_ppf(probability: float, dof: int) -> float:
    """chi2.ppf, cached (scipy's costs ~0.5 ms a call; the gates ask for a few values millions of times)."""
    return float(chi2.ppf(probability, dof))


def wrap_angle(a):
    """Wrap angles to (-pi, pi]: atan2(sin a, cos a)."""
    return np.arctan2(np.sin(a), np.cos(a))


def predict_observation(pose, landmark_xy, with_range: bool = False):
    """Predicted bearing (and range) of a landmark and the Jacobians of the measurement model.

    Parameters
    ----------
    pose : array_like, shape (3,)
        Robot pose (x, y, theta).
    landmark_xy : array_like, shape (2,)
        Landmark position in the world, metres.
    with_range : bool
        Also predict the range.

    Returns
    -------
    z : ndarray, shape (1,) or (2,)
        h(x, l) = [wrap(atan2(dy, dx) - theta), (sqrt(dx^2 + dy^2))].
    H_x : ndarray, shape (1, 3) or (2, 3)
        dh / d(x, y, theta).
    H_l : ndarray, shape (1, 2) or (2, 2)
        dh / d(l_x, l_y).
    """
    x, y, th = (float(v) for v in pose)
    dx, dy = float(landmark_xy[0]) - x, float(landmark_xy[1]) - y
    q = max(dx * dx + dy * dy, 1e-12)                       # q = dx^2 + dy^2
    r = math.sqrt(q)
    b = math.atan2(dy, dx) - th                             # bearing = atan2(dy, dx) - theta
    b = math.atan2(math.sin(b), math.cos(b))
    Hb_x = [dy / q, -dx / q, -1.0]                          # d bearing / d (x, y, theta)
    Hb_l = [-dy / q, dx / q]                                # d bearing / d (l_x, l_y)
    if not with_range:
        return np.array([b]), np.array([Hb_x]), np.array([Hb_l])
    Hr_x = [-dx / r, -dy / r, 0.0]                          # d range / d (x, y, theta)
    Hr_l = [dx / r, dy / r]
    return np.array([b, r]), np.array([Hb_x, Hr_x]), np.array([Hb_l, Hr_l])


def _z_and_R(obs: Observation, use_range: bool):
    if use_range:
        return (np.array([obs.bearing, obs.range]),
                np.diag([obs.sigma_bearing ** 2, obs.sigma_range ** 2]))
    return np.array([obs.bearing]), np.array([[obs.sigma_bearing ** 2]])


def _residual(z, zhat):
    y = z - zhat
    y[0] = math.atan2(math.sin(y[0]), math.cos(y[0]))      # bearing residual wrapped to (-pi, pi]
    return y


@dataclass(frozen=True)
class Ray:
    """One pending sighting: the step it was made at, the pose estimate then, the observation and its serial."""

    step: int
    pose: np.ndarray
    observation: Observation
    serial: int


def _inflated(rays, heading_sigma_per_m):
    """Rays whose bearing sigma includes the heading drift between each sighting and the last one."""
    if heading_sigma_per_m <= 0 or len(rays) < 2:
        return rays
    t_last = np.asarray(rays[-1].pose[:2], dtype=float)
    out = []
    for r in rays:
        d = float(np.hypot(*(np.asarray(r.pose[:2]) - t_last)))
        o = r.observation
        s = math.hypot(o.sigma_bearing, heading_sigma_per_m * d)      # sigma_eff^2 = sigma_b^2 + (a d)^2
        out.append(Ray(r.step, r.pose, Observation(o.bearing, s, o.range, o.sigma_range, o.landmark_id),
                       r.serial))
    return out


class DriftModel:
    """Prefix sums of the dead-reckoning noise, for the covariance of sightings made from drifting poses.

    ``add(odo_pose, Q_u)`` is called once per odometry step with the dead-reckoned pose after the step and
    the covariance of the step (robot frame of the previous pose).

    Notes
    -----
    The noise of step j (pose j-1 -> pose j) moves every later pose rigidly: a heading error delta_j
    rotates them about p_j, a translation error eps_j shifts them. Seen from a landmark anchored at pose
    k, a sighting from an earlier pose i (i < j <= k) then looks as if the landmark had moved by
    delta_j J (l - p_j) + eps_j (J the 90 degree rotation). A measurement row with gradient h = dz/dl
    therefore errs by a_j delta_j + h . eps_j with a_j = w . l - w . p_j, w = J^T h, and two rows r, r'
    share the noise of the steps after both their sightings:

        Sigma_rr' = sum_j q_j a_rj a_r'j + s_j h_r . h_r'

    with q_j = var(dtheta_j) and s_j = (var dx_j + var dy_j) / 2 (translation noise taken isotropic).
    Prefix sums of q, q p, q p p^T and s make each entry O(1).
    """

    def __init__(self):
        self._n = 0
        self._A0 = np.zeros(64)               # sum q_j
        self._A1 = np.zeros((64, 2))          # sum q_j p_j
        self._A2 = np.zeros((64, 2, 2))       # sum q_j p_j p_j^T
        self._B = np.zeros(64)                # sum s_j

    @property
    def steps(self) -> int:
        """Odometry steps recorded."""
        return self._n

    def add(self, odo_pose, Q_u):
        """Record one step: ``odo_pose`` the dead-reckoned pose after it, ``Q_u`` its 3x3 covariance."""
        n = self._n
        if n + 2 > len(self._A0):
            grow = len(self._A0)
            self._A0 = np.concatenate([self._A0, np.zeros(grow)])
            self._A1 = np.concatenate([self._A1, np.zeros((grow, 2))])
            self._A2 = np.concatenate([self._A2, np.zeros((grow, 2, 2))])
            self._B = np.concatenate([self._B, np.zeros(grow)])
        pj = np.asarray(odo_pose, dtype=float)[:2]
        q = float(Q_u[2, 2])
        self._A0[n + 1] = self._A0[n] + q
        self._A1[n + 1] = self._A1[n] + q * pj
        self._A2[n + 1] = self._A2[n] + q * np.outer(pj, pj)
        self._B[n + 1] = self._B[n] + 0.5 * float(Q_u[0, 0] + Q_u[1, 1])
        self._n = n + 1

    def covariance(self, steps, H_rows, xy, anchor):
        """Drift covariance of measurement rows taken at ``steps`` (one per row), landmark ``xy`` anchored
        at step ``anchor``; ``H_rows`` (m, 2) are the rows' gradients dz/dl."""
        st = np.clip(np.asarray(steps, dtype=int), 0, self._n)
        an = int(np.clip(anchor, 0, self._n))
        lo1, hi1 = np.minimum(st, an), np.maximum(st, an)          # steps (lo, hi] between sighting and anchor
        lo = np.maximum(lo1[:, None], lo1[None, :])                  # shared by two rows
        hi = np.minimum(hi1[:, None], hi1[None, :])
        same = (st[:, None] <= an) == (st[None, :] <= an)            # on the same side of the anchor
        ok = same & (hi > lo)
        hi = np.where(ok, hi, lo)
        dA0 = self._A0[hi] - self._A0[lo]
        dA1 = self._A1[hi] - self._A1[lo]
        dA2 = self._A2[hi] - self._A2[lo]
        dB = self._B[hi] - self._B[lo]
        H = np.asarray(H_rows, dtype=float)
        W = H @ np.array([[0.0, -1.0], [1.0, 0.0]])                  # w_r = J^T h_r, as rows
        c = W @ np.asarray(xy, dtype=float)                          # c_r = w_r . l
        WA1 = np.einsum("rsk,sk->rs", dA1, W)                        # w_r' . dA1
        out = (c[:, None] * c[None, :] * dA0 - c[:, None] * WA1 - c[None, :] * WA1.T
               + np.einsum("rk,rskl,sl->rs", W, dA2, W) + dB * (H @ H.T))
        return 0.5 * (out + out.T)


def triangulate(rays, iterations: int = 5, heading_sigma_per_m: float = 0.0, drift: DriftModel | None = None,
                anchor: int | None = None):
    """Least-squares landmark position from sightings at fixed poses.

    Parameters
    ----------
    rays : sequence of Ray
        Sightings (bearing, optional range) from known poses.
    iterations : int
        Gauss-Newton iterations after the linear initialisation.
    heading_sigma_per_m : float
        Without ``drift``: relative heading drift of the poses, rad per metre between a sighting and the
        last one, added to that sighting's bearing variance.
    drift : DriftModel, optional
        The dead-reckoning noise of the steps between the sightings: the measurement covariance becomes
        R + Sigma_drift (full, correlated; :class:`DriftModel`), so old sightings from drifted poses weigh
        less and the covariance returned is that of the point relative to the ``anchor`` pose.
    anchor : int, optional
        Step the point is expressed relative to (default: the last sighting's step).

    Returns
    -------
    xy : ndarray, shape (2,) or None
        The point, or None if the rays do not determine it.
    cov : ndarray, shape (2, 2) or None
        (J^T W J)^-1 at the solution, W = (R + Sigma_drift)^-1 (poses taken as exact without ``drift``).
    chi2_value : float
        y^T W y at the solution.

    Notes
    -----
    1. Initialise: with ranges, average t_i + r_i [cos phi_i, sin phi_i] (phi_i = theta_i + b_i); without,
       solve the linear system n_i . (l - t_i) = 0, n_i = (-sin phi_i, cos phi_i), in least squares.
    2. Gauss-Newton on the whitened bearing (and range) residuals of :func:`predict_observation`
       (generalised least squares with the drift covariance, re-evaluated at each iterate).
    """
    rays = list(rays)
    if drift is None and len(rays) >= 2 and not any(r.observation.has_range for r in rays):
        return _triangulate_bearings(rays, iterations, heading_sigma_per_m)
    rays = _inflated(rays, heading_sigma_per_m)
    if anchor is None and rays:
        anchor = max(r.step for r in rays)
    poses = np.array([r.pose for r in rays], dtype=float)
    phi = poses[:, 2] + np.array([r.observation.bearing for r in rays])
    ranged = [r for r in rays if r.observation.has_range]
    if ranged:
        pts = [r.pose[:2] + r.observation.range * np.array([math.cos(r.pose[2] + r.observation.bearing),
                                                             math.sin(r.pose[2] + r.observation.bearing)])
               for r in ranged]
        xy = np.mean(pts, axis=0)
    else:
        if len(rays) < 2:
            return None, None, math.inf
        N = np.column_stack([-np.sin(phi), np.cos(phi)])            # ray normals n_i
        A = N.T @ N                                                 # sum n_i n_i^T
        if np.linalg.cond(A) > 1e6:
            return None, None, math.inf
        xy = np.linalg.solve(A, np.einsum("ij,ij->i", N, poses[:, :2]) @ N)   # sum n_i n_i^T t_i

    def system(xy):
        ys, Hs, Rd, steps = [], [], [], []
        for r in rays:
            o = r.observation
            zhat, _, H_l = predict_observation(r.pose, xy, o.has_range)
            z, R = _z_and_R(o, o.has_range)
            ys.append(_residual(z, zhat))
            Hs.append(H_l)
            Rd.append(np.diag(R))
            steps += [r.step] * len(z)
        y, H, Rm = np.concatenate(ys), np.vstack(Hs), np.diag(np.concatenate(Rd))
        if drift is not None:
            Rm = Rm + drift.covariance(steps, H, xy, anchor)           # R + Sigma_drift
        W = np.linalg.inv(Rm)
        return y, H, W

    for _ in range(iterations):
        y, H, W = system(xy)
        JtJ = H.T @ W @ H                                           # J^T W J
        if np.linalg.cond(JtJ) > 1e10:
            return None, None, math.inf
        step = np.linalg.solve(JtJ, H.T @ W @ y)                    # (J^T W J) dl = J^T W y
        xy = xy + step
        if np.linalg.norm(step) < 1e-6:
            break
    # final covariance and chi-square at the solution
    y, H, W = system(xy)
    JtJ = H.T @ W @ H
    if np.linalg.cond(JtJ) > 1e10:
        return None, None, math.inf
    return xy, np.linalg.inv(JtJ), float(y @ W @ y)


def _cond2(A) -> float:
    """2-norm condition number of a symmetric 2x2 matrix: |lambda_max| / |lambda_min| (as np.linalg.cond)."""
    m = 0.5 * (A[0, 0] + A[1, 1])
    r = math.hypot(0.5 * (A[0, 0] - A[1, 1]), A[0, 1])            # eigenvalues m +- r
    lo = abs(m) - r if abs(m) >= r else r - abs(m)
    return math.inf if lo <= 0 else (abs(m) + r) / lo


def _triangulate_bearings(rays, iterations, heading_sigma_per_m):
    """:func:`triangulate` for bearing-only rays without the drift model, vectorised over the rays with the
    2x2 normal equations solved in closed form (the same steps and results, about 5x faster; candidate
    tracks call it at every extension)."""
    poses = np.array([r.pose for r in rays], dtype=float)
    tx, ty, th = poses[:, 0], poses[:, 1], poses[:, 2]
    b = np.array([r.observation.bearing for r in rays])
    s = np.array([r.observation.sigma_bearing for r in rays])
    if heading_sigma_per_m > 0:
        d = np.hypot(tx - tx[-1], ty - ty[-1])
        s = np.hypot(s, heading_sigma_per_m * d)                   # sigma_eff^2 = sigma_b^2 + (a d)^2
    w = 1.0 / (s * s)                                               # W = R^-1, diagonal
    phi = th + b
    nx, ny = -np.sin(phi), np.cos(phi)                              # ray normals n_i
    A = np.array([[nx @ nx, nx @ ny], [nx @ ny, ny @ ny]])          # sum n_i n_i^T
    if _cond2(A) > 1e6:
        return None, None, math.inf
    c = nx * tx + ny * ty                                           # n_i . t_i
    xy = _solve2(A, np.array([nx @ c, ny @ c]))                     # (sum n n^T) l = sum n n^T t

    def system(xy):
        dx, dy = xy[0] - tx, xy[1] - ty
        q = np.maximum(dx * dx + dy * dy, 1e-12)
        y = b - (np.arctan2(dy, dx) - th)
        y = np.arctan2(np.sin(y), np.cos(y))                        # y = wrap(z - h(x, l))
        h1, h2 = -dy / q, dx / q                                    # d bearing / d (l_x, l_y)
        wh1, wh2 = w * h1, w * h2
        JtJ = np.array([[wh1 @ h1, wh1 @ h2], [wh1 @ h2, wh2 @ h2]])   # J^T W J
        return y, JtJ, np.array([wh1 @ y, wh2 @ y])                 # J^T W y

    for _ in range(iterations):
        y, JtJ, g = system(xy)
        if _cond2(JtJ) > 1e10:
            return None, None, math.inf
        step = _solve2(JtJ, g)                                      # (J^T W J) dl = J^T W y
        xy = xy + step
        if math.hypot(step[0], step[1]) < 1e-6:
            break
    y, JtJ, _ = system(xy)
    if _cond2(JtJ) > 1e10:
        return None, None, math.inf
    det = JtJ[0, 0] * JtJ[1, 1] - JtJ[0, 1] * JtJ[1, 0]
    cov = np.array([[JtJ[1, 1], -JtJ[0, 1]], [-JtJ[1, 0], JtJ[0, 0]]]) / det     # (J^T W J)^-1
    return xy, cov, float(w @ (y * y))


def _inverse_depth_chi2(rays, heading_sigma_per_m: float = 0.0, iterations: int = 8) -> float:
    """Smallest chi-square of bearing-only sightings over points in front of the last viewpoint, in inverse
    depth (Civera, Davison and Montiel, IEEE T-RO 24(5), 2008).

    Notes
    -----
    The point is t_a + u(phi) / rho, t_a the last sighting's position, u = (cos phi, sin phi), rho >= 0
    (rho = 0: at infinity). Seen from t_i its world bearing is atan2(v), v = u(phi) + rho (t_a - t_i), smooth
    in (phi, rho) down to rho = 0. Gauss-Newton on the whitened residuals wrap(theta_i + b_i - atan2(v_i)),
    from rho = 0, 0.1 and 0.5 (points at infinity, 10 and 2 m), rho clamped to >= 0; the smallest
    chi-square reached. Bearing sigmas inflated as :func:`triangulate` does (``heading_sigma_per_m``).
    """
    poses = np.array([r.pose for r in rays], dtype=float)
    b = np.array([r.observation.bearing for r in rays])
    s = np.array([r.observation.sigma_bearing for r in rays])
    t = poses[:, :2]
    if heading_sigma_per_m > 0:
        s = np.hypot(s, heading_sigma_per_m * np.hypot(*(t - t[-1]).T))
    w = 1.0 / s
    phi_obs = poses[:, 2] + b
    d = t[-1] - t                                                   # t_a - t_i
    best = math.inf
    for rho0 in (0.0, 0.1, 0.5):
        x = np.array([phi_obs[-1], rho0])
        for _ in range(iterations):
            u = np.array([math.cos(x[0]), math.sin(x[0])])
            v = u[None, :] + x[1] * d                               # v_i = u(phi) + rho (t_a - t_i)
            q = np.maximum(np.einsum("ij,ij->i", v, v), 1e-12)
            r = wrap_angle(phi_obs - np.arctan2(v[:, 1], v[:, 0])) * w
            g = np.column_stack([-v[:, 1], v[:, 0]]) / q[:, None]    # d atan2(v) / d v
            J = np.column_stack([g @ np.array([-u[1], u[0]]), np.einsum("ij,ij->i", g, d)]) * w[:, None]
            A = J.T @ J + 1e-9 * np.eye(2)
            dx = _solve2(A, J.T @ r)                                 # (J^T J) dx = J^T r
            x = x + dx
            x[1] = max(x[1], 0.0)
            if abs(dx[0]) < 1e-7 and abs(dx[1]) < 1e-7:
                break
        u = np.array([math.cos(x[0]), math.sin(x[0])])
        v = u[None, :] + x[1] * d
        r = wrap_angle(phi_obs - np.arctan2(v[:, 1], v[:, 0])) * w
        best = min(best, float(r @ r))
    return best


def _solve2(A, v):
    """Solve the 2x2 system A x = v (Cramer's rule)."""
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return np.array([A[1, 1] * v[0] - A[0, 1] * v[1], A[0, 0] * v[1] - A[1, 0] * v[0]]) / det


@dataclass(frozen=True)
class AssociationParams:
    """Gating, assignment and landmark-initialisation settings.

    Parameters
    ----------
    mode : str
        "auto" (the association is inferred) or "known" (observations carry landmark ids).
    gate_probability : float
        Chi-square gate on the innovation, probability (dof = measurement dimension).
    max_range_m : float
        Landmarks predicted farther than this are not matched, metres (the sensor's range).
    min_range_m : float
        A triangulated point closer than this to any of its viewpoints is rejected, metres.
    use_range : bool
        Use observation ranges when present (False: bearings only, whatever the observations carry).
    min_views : int
        Bearing-only sightings a candidate needs before it may become a landmark.
    min_views_range : int
        Sightings with range a candidate needs (1 lets a single range-bearing sighting initialise). 3 by
        default: a range near the horizon is so loose that two false alarms at about the same bearing in
        nearby frames make a consistent pair (on ``park``, 0.3 false alarms per frame: 10 spurious
        landmarks: 9 with 2 sightings, 1 with 3).
    min_parallax_deg : float
        Bearing-only: smallest spread of viewing directions at the triangulated point, degrees.
    max_init_sigma_m : float
        Bearing-only: largest standard deviation (major axis) of a triangulated point that may enter the
        map, metres (a sighting with a range always constrains the point). The EKF caps it further
        (``SlamParams.ekf_max_init_sigma_m``).
    candidate_timeout_steps : int
        A candidate not seen for this many steps is dropped.
    candidate_bearing_slack_rad : float
        Single-ray candidates: extra tolerance on the change of world bearing between two sightings, rad.
    relative_pose_sigma_m : float
        Drift of the pose estimate over a candidate's life, added to its triangulation covariance, metres.
    ray_heading_sigma_rad_per_m : float
        Heading drift of dead reckoning per metre between two sightings of a candidate, rad/m (inflates
        the bearing sigmas of the triangulation).
    new_landmark_gate_probability : float
        A triangulated candidate this close (chi-square, 2 dof) to a mapped landmark is not inserted.
    drift_bearing_only : bool
        Candidate tracks with ranges are weighed and gated with the drift of dead reckoning between their
        sightings (:class:`DriftModel`, from the odometry covariances the back end is given) instead of
        the fixed ``ray_heading_sigma_rad_per_m`` and ``relative_pose_sigma_m``. True does the same for
        bearing-only tracks. Off by default: measured on the small 2-D test world (odometry noise twice
        what the back end is told), the EKF's own-association ATE went from 0.34 to 0.51-0.66 m with it
        (the EKF feeds the model only with ``SlamParams.ekf_drift_model``).
    gate_sigma_bearing_rad : float, optional
        Bearing sigma used for association only (gates, candidate tracks, triangulation tests; in known
        mode the triangulation tests that decide when a landmark enters), rad; the back end's factors keep
        the observation's own sigma. None: the observation's. For a sensor whose
        stated noise is far looser than its real one (Victoria Park: 0.2 rad stated, residuals at the
        reference solution 0.048 rad RMS), so that the gates are not tens of degrees wide.
    gate_sigma_range_m : float, optional
        Range sigma used for association only, metres (None: the observation's).
    epipolar_candidates : bool
        A single-ray bearing-only candidate is extended only by a bearing on the image of its ray between
        depths ``min_range_m`` and 1.1 ``max_range_m`` (2-D epipolar constraint), instead of a symmetric
        window of 3 sigma + ``candidate_bearing_slack_rad`` + baseline / 2 (13 degrees at 0.3 m steps).
    gate_scale_landmark_cov : bool
        With ``gate_sigma_bearing_rad``: the gate also scales a mapped landmark's covariance (which the
        back end computed with the stated sigma) by the ratio of the two (``Associator._cov_scale``).
        Off by default: on Victoria Park it made the gates too tight for the pose drift before the first
        loop closures (gtsam auto: 114 of 151 trees bad with it, 86 without).
    reject_ambiguous : bool
        An observation inside the gate of two or more mapped landmarks is not associated, and one inside
        the gate of a mapped landmark that the assignment gave to another observation does not start or
        extend a candidate track: both are set aside (neither matched nor pending), so an ambiguous
        sighting can neither merge two trees nor split one.
    joint_compatibility : bool
        Observations are matched to mapped landmarks by joint compatibility branch and bound
        (:meth:`Associator._jcbb`: the largest set of pairings whose stacked innovation passes the
        chi-square test with the pose error shared by all of them) instead of global nearest neighbour
        on single pairings. Where the pose is uncertain (a loop closure) every single gate is wide
        and the nearest neighbour may pick the tree next to the right one; the frame as a whole is then
        shifted, which the joint test refuses.
    revisit_min_pairings : int
        With ``joint_compatibility``: a landmark not associated for more than ``candidate_timeout_steps``
        (a revisit, a loop closure) is matched only in a frame whose jointly compatible hypothesis pairs
        at least this many such landmarks; otherwise its sightings are set aside (neither matched nor
        starting a candidate track, which would duplicate the landmark). 1: no condition.
    gate_pose_sigma_scale : float
        Auto association only: the pose's standard deviations relative to the map are multiplied by this
        in the gates (P_xx -> k^2 P_xx, P_xl -> k P_xl), for a back end whose odometry covariance is
        overconfident (Victoria Park: at the first revisit the iSAM2 pose is 15 m and 0.39 rad off the
        reference with sigmas 1.2 m and 0.043 rad, 9-12x). 1: the back end's covariance.
    gate_fov_margin_deg : float or None
        Auto association: a mapped landmark whose predicted bearing from the back end's pose lies outside
        the field of view (``fov_deg``) by more than this margin, |atan2(d_y, d_x) - theta| > fov / 2 +
        margin, is not gated against the frame (besides the range test). The chi-square gate alone let a
        landmark predicted 1.4 m away at -101 degrees take a detection at -18 degrees (60-degree field of
        view, 2-D Monte Carlo tuning seed 0, inverse-depth EKF): the linearised S = H P H^T + R is
        meaningless when the landmark's sigma (1.1 m) is of the order of its range, and a tree predicted
        behind the camera cannot be the one detected (session 8, "EKF pass (session 8)" in docs/JOURNAL.md).
        None (default): no bearing test. 2-D Monte Carlo, tuning seeds 0..29, own association, mean
        (median) ATE with margin 5 degrees: inverse-depth EKF (``ekf/auto/idp/ida0/inv``) 2.657 (1.645) ->
        2.148 (1.751) m, with ``gate_max_landmark_bearing_sigma_deg`` 20 too 1.969 (1.614) m (10: 2.216 m);
        Euclidean EKF 3.028 -> 3.368 m (margin 0: 3.055 m); gtsam 2.159 (1.799) -> 1.777 (1.632) m.
    gate_max_landmark_bearing_sigma_deg : float or None
        Auto association: a mapped landmark whose own bearing sigma from the pose, sqrt(H_l P_ll H_l^T)
        (H_l = (-d_y, d_x) / |d|^2, P_ll its position covariance), exceeds this is not gated: its 3-sigma
        gate spans most of the field of view, so whichever detection is nearest would be given to it
        (session 8, same trace). None (default): no test.
    loop_closure : LoopClosureParams, optional
        Auto association: loop closure by map-to-map registration (:meth:`Associator._register`,
        :func:`slam._loop_closure.register_landmarks`). Every ``every_steps`` steps, and at each promotion,
        the landmarks promoted within ``window_steps`` are matched as a whole to the landmarks not
        associated for ``old_steps``; an accepted registration's pairs are reported as merges (recent id ->
        old id) in :class:`AssociationResult` and the recent id is an alias of the old one from then on
        (the back end drops it from the landmarks it hands over). Needs the back end to pass
        ``map_landmarks`` to :meth:`Associator.associate` (gtsam does; the EKF refuses the option).
        None (default): off.
    lazy_window_steps : int
        gtsam, auto association: lazy (delayed) re-association (:meth:`slam._graph.GraphSlam._reassociate`).
        Each frame is associated again this many steps after it was seen, against the smoothed estimate
        of its pose and the landmarks then (gates and global nearest neighbour as at the time, with
        iSAM2's joint marginal of that pose and the landmarks); a changed pairing has its factor removed
        from iSAM2 and the new one added (a sighting that joined a candidate track leaves it). The EKF
        ignores it (a filter cannot revisit the past). 0 (default): off.
    track_score : bool
        Auto association: candidate tracks carry a sequential log-likelihood ratio (track against false
        alarms, :meth:`Associator._score`) and a track is promoted only once its score passes Wald's upper
        threshold ln((1 - ``score_beta``) / ``score_alpha``) (besides the geometric tests above); one
        that falls below ln(``score_beta`` / (1 - ``score_alpha``)) is deleted. Off by default.
    p_detection : float
        ``track_score``: probability that a tree in view is detected in a frame (P_D).
    false_alarm_density_per_rad : float
        ``track_score``: expected false alarms per frame per radian of field of view (beta_FA), 1/rad
        (the 2-D Monte Carlo: 0.48 a frame over 60 degrees = 0.46/rad).
    fov_deg : float
        ``track_score``: horizontal field of view, degrees; a track whose predicted point is inside it and
        inside [``min_range_m``, ``max_range_m``] and gets no sighting counts a miss.
    score_alpha, score_beta : float
        ``track_score``: the sequential probability ratio test's error probabilities (alpha: a false-alarm
        track confirmed; beta: a true tree deleted).
    tracklets : bool
        Auto association: tracklet-first matching (:meth:`Associator._associate_tracklets`). Every
        observation is first linked, independently of the map, to a tracklet (the candidate tracks of the
        odometry frame, one-to-one by predicted bearing); a tracklet bound to a landmark feeds it (each
        new sighting still gated, at ``tracklet_bound_gate_probability``; one that fails is cut); an
        unbound one with ``tracklet_min_bind`` sightings or more is tested as a whole against every mapped
        landmark in range (the stacked innovation of all its sightings, chi-square with dof = their rows,
        ``gate_probability``), bound when exactly one landmark passes by a margin, with all its earlier
        sightings (``AssociationResult.bound``), promoted as a new landmark when none passes (the usual
        tests), and kept waiting otherwise. A single-sighting tracklet is extended within the epipolar
        window of ``epipolar_candidates`` (implied). Off by default.
    tracklet_min_bind : int
        ``tracklets``: sightings an unbound tracklet needs before it is tested against the map (and before
        it may be promoted). 5, chosen on the 2-D Monte Carlo (tuning seeds 0..9, gtsam, mean ATE: 3:
        1.542, 4: 1.377, 5: 1.343, 7: 1.339 m; seeds 10..34: 5: 1.898, 7: 2.335 m): three bearings
        with one degree of freedom take two false alarms and a tree.
    tracklet_max_gap_steps : int
        ``tracklets``: a tracklet without a sighting for more than this many steps ends.
    tracklet_bound_gate_probability : float
        ``tracklets``: chi-square gate of a bound tracklet's new sighting against its landmark (looser than
        ``gate_probability``: the tracklet already says which tree it is; the gate only cuts a jump onto a
        neighbour).
    tracklet_ambiguity_margin : float
        ``tracklets``: a tracklet is bound only when the cost (d2 + ln det S) of the second landmark that
        passes the joint test exceeds the best one's by at least this; otherwise it waits for more
        sightings.
    tracklet_window : int
        ``tracklets``: sightings a bound tracklet keeps for its own prediction (the most recent ones).
    negative_min_misses : int or None
        Auto association, negative information (session 10): a mapped landmark predicted inside the view
        (bearing |wrap(atan2(d_y, d_x) - theta)| <= ``fov_deg`` / 2 - ``negative_fov_margin_deg``, distance
        in [``min_range_m``, ``max_range_m`` - ``negative_range_margin_m``]) that is given no detection
        counts a miss; after this many misses in a row since its last pairing it is *suspect*: it is not
        gated (:meth:`Associator._match_map`) and does not block a new landmark (:meth:`Associator._promote`)
        until it is paired again or ``negative_window_steps`` have passed since its last pairing (then a
        revisit may take it). With a detection probability P_D the chance that a landmark in the right
        place is set aside is (1 - P_D)^N (10^-3 for N = 3 at P_D = 0.9); a landmark that slid along its
        ray (head on, docs/JOURNAL.md "Association pass (session 9)", item 3) misses its tree every frame. Cf. the
        negative information of Montemerlo et al. (2002), FastSLAM, and the missed detections of the track
        score (Blackman 2004). None (default): off.
    negative_window_steps : int
        ``negative_min_misses``: steps after a landmark's last pairing during which misses count and it may
        be suspect.
    negative_fov_margin_deg : float
        ``negative_min_misses``: a miss counts only this far inside the field of view, degrees.
    negative_range_margin_m : float
        ``negative_min_misses``: and this far inside the sensor's range, metres.
    negative_view_sigmas : float
        ``negative_min_misses``: a miss counts only when the landmark is in view with that many sigmas to
        spare: |b| + k sigma_b <= fov / 2 - margin, with sigma_b^2 = H_x P_xx H_x^T + H_l P_ll H_l^T +
        2 H_x P_xl H_l^T the predicted bearing's variance (no R: whether the tree is in view), and r -+ k
        sigma_r inside the range window, sigma_r^2 = u^T (P_ll + P_tt) u along the ray u. A robot lost
        before a loop closure (its heading sigma of several degrees) then does not mark the trees it is
        about to re-see as suspect. 0: the predicted point alone.
    gate_landmark_ambiguity_margin : float or None
        Auto association (session 10): a mapped landmark whose gate holds two or more of a frame's
        detections gets none of them when the second best's Mahalanobis distance exceeds the best's by less
        than this (d2_2 - d2_1 < margin; 4 is two sigmas in one bearing): two trees on nearly one ray, or a
        tree and a false alarm beside it, that the landmark's gate (wide with the pose's heading sigma)
        cannot tell apart; the detections go on to the other landmarks and the candidate tracks. The
        landmark-side counterpart of ``reject_ambiguous`` (a validation region holding several
        measurements; Bar-Shalom, Willett and Tian 2011, Tracking and Data Fusion). Not with
        ``joint_compatibility``. None (default): off.
    promote_ray_clash_depth_m : float or None
        Auto association, duplicate guard (session 10): a candidate whose point x (map frame) lies on the
        ray from the current pose t through a mapped landmark l is not promoted yet: with
        u = (x - t) / |x - t| and n its normal, the lateral offset e = n . (x - l) passes
        e^2 / n^T (C_x + P_ll) n < chi2_p(1) (p = ``new_landmark_gate_probability``), l is in front ((l - t) . u > 0) and the depth offset |u . (x - l)| <= this, metres. Seen head on, a
        bearing cannot tell the landmark re-seen (its depth drifted along the ray) from a tree behind it;
        the track is kept (not dropped, unlike the 2-D clash) and tested again at each new sighting, until the
        parallax tells them apart (then x leaves the ray) or it times out. Suspect landmarks
        (``negative_min_misses``) do not block. None (default): off.
    gate_min_visibility : float or None
        Auto association, visibility gate (session 11): a mapped landmark is gated only when the
        probability that it is inside the sensor's view, P(r <= ``max_range_m``) (times
        P(|b| <= ``fov_deg`` / 2) with ``gate_visibility_fov``) under the prediction's Gaussian
        r ~ N(r_hat, sigma_r^2), b ~ N(b_hat, sigma_b^2) (the sigmas of :meth:`Associator._visibility`), is
        at least this. A tree out of view cannot be the source of a detection; bearing-only, the detection
        of a neighbour in front of a landmark just beyond the range passes that landmark's gate (session 11:
        of the wrong pairings of Monte Carlo seeds 3 and 14 whose landmark's tree went undetected that
        frame, 57 of 160 had the tree beyond the range and 77 outside the view). A state-dependent
        detection probability P_D(x) in the pairing likelihood (Blackman and Popoli 1999, Sec. 6.2;
        Montemerlo et al., FastSLAM 2.0, IJCAI 2003, uses the sensor's field of view likewise). Also in
        :meth:`Associator.gnn` with ``online_gate``. None (default): off (tuning seeds 0..29 with 0.1:
        1.144 m against the default's 1.090 m, 14 seeds better and 15 worse; docs/JOURNAL.md "Association pass
        (session 11)").
    gate_visibility_fov : bool
        ``gate_min_visibility`` with the field-of-view factor P(|b| <= ``fov_deg`` / 2) too. False (default):
        the range factor only. Given a detection at z inside the view and the landmark's prediction b_hat
        within the gate, the posterior of the landmark's bearing is centred near z, inside the view, so the
        prior factor P(|b| <= fov / 2) tells little; the range is not measured, so P(r <= r_max) is the
        factor the bearing gate cannot supply.
    """

    mode: str = "auto"
    gate_probability: float = 0.99
    max_range_m: float = 30.0
    min_range_m: float = 1.0
    use_range: bool = True
    min_views: int = 3
    min_views_range: int = 3
    min_parallax_deg: float = 5.0
    max_init_sigma_m: float = 1.5
    candidate_timeout_steps: int = 40
    candidate_bearing_slack_rad: float = 0.05
    relative_pose_sigma_m: float = 0.2
    ray_heading_sigma_rad_per_m: float = 0.003
    new_landmark_gate_probability: float = 0.999
    drift_bearing_only: bool = False
    gate_sigma_bearing_rad: float | None = None
    gate_sigma_range_m: float | None = None
    gate_scale_landmark_cov: bool = False
    reject_ambiguous: bool = False
    epipolar_candidates: bool = False
    joint_compatibility: bool = False
    revisit_min_pairings: int = 1
    gate_pose_sigma_scale: float = 1.0
    gate_fov_margin_deg: float | None = None
    gate_max_landmark_bearing_sigma_deg: float | None = None
    loop_closure: LoopClosureParams | None = None
    lazy_window_steps: int = 0
    track_score: bool = False
    p_detection: float = 0.9
    false_alarm_density_per_rad: float = 0.46
    fov_deg: float = 60.0
    score_alpha: float = 1e-3
    score_beta: float = 0.1
    tracklets: bool = False
    tracklet_min_bind: int = 5
    tracklet_max_gap_steps: int = 5
    tracklet_bound_gate_probability: float = 0.999
    tracklet_ambiguity_margin: float = 4.0
    tracklet_window: int = 10
    gate_landmark_ambiguity_margin: float | None = None
    negative_min_misses: int | None = None
    negative_window_steps: int = 30
    negative_fov_margin_deg: float = 3.0
    negative_range_margin_m: float = 2.0
    negative_view_sigmas: float = 3.0
    promote_ray_clash_depth_m: float | None = None
    gate_min_visibility: float | None = None
    gate_visibility_fov: bool = False

    def __post_init__(self):
        if self.mode not in ("auto", "known"):
            raise ValueError(f"AssociationParams.mode: expected 'auto' or 'known', got {self.mode!r}")
        for name in ("gate_probability", "new_landmark_gate_probability", "tracklet_bound_gate_probability"):
            p = getattr(self, name)
            if not 0 < p < 1:
                raise ValueError(f"AssociationParams.{name}: expected a probability in (0, 1), got {p}")
        for name in ("min_views", "min_views_range", "candidate_timeout_steps", "revisit_min_pairings",
                     "tracklet_min_bind", "tracklet_max_gap_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"AssociationParams.{name}: expected an integer >= 1, got {getattr(self, name)}")
        if self.min_views < 2:
            raise ValueError(f"AssociationParams.min_views: a bearing-only landmark needs >= 2 views, "
                             f"got {self.min_views}")
        for name in ("gate_sigma_bearing_rad", "gate_sigma_range_m"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"AssociationParams.{name}: expected None or a finite value > 0, got {v}")
        if self.revisit_min_pairings > 1 and not self.joint_compatibility:
            raise ValueError(f"AssociationParams.revisit_min_pairings: {self.revisit_min_pairings} needs "
                             "joint_compatibility=True (the rule counts the old landmarks of a jointly "
                             "compatible hypothesis); set joint_compatibility=True or revisit_min_pairings=1")
        for name in ("p_detection", "score_alpha", "score_beta"):
            v = getattr(self, name)
            if not 0 < v < 1:
                raise ValueError(f"AssociationParams.{name}: expected a probability in (0, 1), got {v}")
        if not self.score_alpha + self.score_beta < 1:
            raise ValueError(f"AssociationParams.score_alpha + score_beta: expected < 1 (Wald's thresholds), got "
                             f"{self.score_alpha} + {self.score_beta}")
        for name in ("false_alarm_density_per_rad", "fov_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"AssociationParams.{name}: expected > 0, got {getattr(self, name)}")
        if int(self.lazy_window_steps) != self.lazy_window_steps or self.lazy_window_steps < 0:
            raise ValueError(f"AssociationParams.lazy_window_steps: expected an integer >= 0 (steps), got "
                             f"{self.lazy_window_steps}")
        m = self.gate_fov_margin_deg
        if m is not None and not (math.isfinite(m) and m >= 0):
            raise ValueError(f"AssociationParams.gate_fov_margin_deg: expected None or degrees >= 0, got {m}")
        m = self.gate_max_landmark_bearing_sigma_deg
        if m is not None and not (math.isfinite(m) and m > 0):
            raise ValueError(f"AssociationParams.gate_max_landmark_bearing_sigma_deg: expected None or degrees > 0, "
                             f"got {m}")
        for name in ("max_range_m", "max_init_sigma_m", "gate_pose_sigma_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"AssociationParams.{name}: expected > 0, got {getattr(self, name)}")
        if int(self.tracklet_window) != self.tracklet_window or self.tracklet_window < 2:
            raise ValueError(f"AssociationParams.tracklet_window: expected an integer >= 2 (sightings), got "
                             f"{self.tracklet_window}")
        if not (math.isfinite(self.tracklet_ambiguity_margin) and self.tracklet_ambiguity_margin >= 0):
            raise ValueError(f"AssociationParams.tracklet_ambiguity_margin: expected a finite value >= 0, got "
                             f"{self.tracklet_ambiguity_margin}")
        m = self.negative_min_misses
        if m is not None and (isinstance(m, bool) or int(m) != m or m < 1):
            raise ValueError(f"AssociationParams.negative_min_misses: expected None or an integer >= 1 (frames), "
                             f"got {m}")
        if int(self.negative_window_steps) != self.negative_window_steps or self.negative_window_steps < 1:
            raise ValueError(f"AssociationParams.negative_window_steps: expected an integer >= 1 (steps), got "
                             f"{self.negative_window_steps}")
        for name in ("negative_fov_margin_deg", "negative_range_margin_m", "negative_view_sigmas"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"AssociationParams.{name}: expected a finite value >= 0, got {v}")
        m = self.gate_landmark_ambiguity_margin
        if m is not None and not (math.isfinite(m) and m > 0):
            raise ValueError(f"AssociationParams.gate_landmark_ambiguity_margin: expected None or a finite value > 0 "
                             f"(a difference of d2), got {m}")
        v = self.gate_min_visibility
        if v is not None and not 0.0 < float(v) < 1.0:
            raise ValueError(f"AssociationParams.gate_min_visibility: expected None or a probability in (0, 1), "
                             f"got {v}")
        m = self.promote_ray_clash_depth_m
        if m is not None and not (m > 0):
            raise ValueError(f"AssociationParams.promote_ray_clash_depth_m: expected None or metres > 0 "
                             f"(math.inf: any depth), got {m}")
        if self.loop_closure is not None and not isinstance(self.loop_closure, LoopClosureParams):
            raise TypeError(f"AssociationParams.loop_closure: expected None or LoopClosureParams, got "
                            f"{type(self.loop_closure).__name__}")


@dataclass
class NewLandmark:
    """A candidate promoted to the map: its id, triangulated position and covariance, and its sightings."""

    landmark_id: int
    xy: np.ndarray
    cov: np.ndarray
    rays: list


@dataclass
class AssociationResult:
    """Outcome of one frame.

    matches : list of (observation index, landmark id) for mapped landmarks.
    new_landmarks : candidates promoted this frame (the current sightings among their rays).
    pending : observation indices held in candidate tracks.
    merges : list of (recent landmark id, old landmark id) accepted by the loop-closure registration
        (``AssociationParams.loop_closure``): the two are one tree; the recent id is not used again.
    bound : list of (landmark id, list of Ray) (``AssociationParams.tracklets``): the earlier sightings of
        a tracklet bound to a mapped landmark this frame (its sighting of this frame is in ``matches``).
        A smoother adds them on their own poses; a filter, which cannot, drops them.
    """

    matches: list = field(default_factory=list)
    new_landmarks: list = field(default_factory=list)
    pending: list = field(default_factory=list)
    merges: list = field(default_factory=list)
    bound: list = field(default_factory=list)


@dataclass
class _Candidate:
    key: int
    rays: list
    last_step: int
    xy: np.ndarray | None = None
    cov: np.ndarray | None = None
    llr: float = 0.0                       # track score (``track_score``), natural log
    bound: int | None = None               # tracklets: the landmark this tracklet feeds
    fed: set = field(default_factory=set)  # tracklets: serials of its sightings given to the map
    hold: int = -1                         # tracklets: step at which a landmark passed without a binding
    history: list = field(default_factory=list)   # tracklets, diagnostics: [serial, landmark id, how]
    c2: float = 0.0                        # chi-square of the triangulation (tracklets: a loose point is not used)
    c2w: tuple | None = None               # tracklets: (rays key, chi2_min of the link window), a cache


def association_noise(o: Observation, params: "AssociationParams") -> Observation:
    """The observation with the association's sigmas where they are set.

    Parameters
    ----------
    o : Observation
    params : AssociationParams
        ``gate_sigma_bearing_rad`` and ``gate_sigma_range_m`` (None: keep ``o``'s own).

    Returns
    -------
    Observation
        ``o`` itself when neither is set, else a copy with those sigmas (the range sigma only for a
        sighting with a range); bearing, range and landmark id unchanged. The gates of the online
        association (:meth:`Associator._gate_obs`) and of the end-of-run stages
        (``SlamParams.reassociate_online_gate``) use it; the factors keep ``o``'s own sigmas.
    """
    if params.gate_sigma_bearing_rad is None and params.gate_sigma_range_m is None:
        return o
    sb = o.sigma_bearing if params.gate_sigma_bearing_rad is None else float(params.gate_sigma_bearing_rad)
    sr = o.sigma_range
    if o.has_range and params.gate_sigma_range_m is not None:
        sr = float(params.gate_sigma_range_m)
    return Observation(o.bearing, sb, o.range, sr, o.landmark_id)


class Associator:
    """Stateful data association: gating + GNN against the map, candidate tracks for the rest.

    Parameters
    ----------
    params : AssociationParams
    landmark_ids : iterable of int, optional
        Known-association mode: the ids the caller may use; any other id raises ValueError.
    """

    def __init__(self, params: AssociationParams = AssociationParams(), landmark_ids=None):
        if not isinstance(params, AssociationParams):
            raise TypeError(f"params: expected AssociationParams, got {type(params).__name__}")
        self.params = params
        self.allowed_ids = None if landmark_ids is None else frozenset(int(i) for i in landmark_ids)
        self._candidates: dict[int, _Candidate] = {}
        self._next_key = 0
        self._next_landmark_id = 0
        self.rejected_candidates = 0
        self.deferred_revisits = 0                 # revisit sightings set aside (revisit_min_pairings)
        self._last_seen: dict[int, int] = {}       # landmark id -> last step it was associated at
        self._misses: dict[int, int] = {}          # negative information: in-view misses since last paired
        self.suspect_skips = 0                     # negative information: landmarks not gated as suspect
        self.invisible_skips = 0                   # gate_min_visibility: landmarks not gated as out of view
        self.ray_clashes = 0                       # candidates not promoted by the ray clash test
        self.ambiguous_landmarks = 0               # landmark-frames refused (gate_landmark_ambiguity_margin)
        self.ambiguous_observations = 0
        self.drift = DriftModel()
        self._original: dict[int, tuple] = {}      # id(gate observation) -> (gate observation, observation)
        self._promoted: dict[int, int] = {}        # landmark id -> step it entered the map (loop closure)
        self._first_seen: dict[int, int] = {}      # landmark id -> step of its first sighting
        self._local_cov: dict[int, np.ndarray] = {}   # landmark id -> covariance at promotion (local)
        self.merged: dict[int, int] = {}           # recent id -> old id, merges accepted so far
        self.registrations = 0                     # loop-closure tests run
        self.last_registration = None              # the last Registration computed
        self.gate_log = None                       # diagnostics: a list -> (step, i, id, d2) of every gate
        self._tdrift = DriftModel()                # tracklets: drift of dead reckoning for the joint test
        self._lm_steps: dict[int, set] = {}        # tracklets: landmark id -> steps it has a sighting at
        self.tracklet_stats = {"bound": 0, "cut": 0, "ambiguous": 0, "bound_rays": 0}
        self.tracklet_log = None                   # diagnostics: a list -> history of every ended tracklet

    def motion(self, odo_pose, Q_u):
        """Record one odometry step (dead-reckoned pose after it, its 3x3 covariance): candidate tracks
        then weigh their sightings with the drift of dead reckoning between them (:class:`DriftModel`).
        Back ends call this from ``predict``; without it the fixed ``ray_heading_sigma_rad_per_m`` and
        ``relative_pose_sigma_m`` stand in."""
        self.drift.add(odo_pose, Q_u)
        self._tdrift.add(odo_pose, Q_u)

    def record_odometry(self, odo_pose, Q_u):
        """Record one odometry step for the tracklets' joint test only (``AssociationParams.tracklets``),
        leaving the candidate tracks' weighting as it is (a back end that does not call :meth:`motion`)."""
        self._tdrift.add(odo_pose, Q_u)

    def _drift_for(self, rays) -> bool:
        p = self.params
        return self.drift.steps > 0 and (p.drift_bearing_only or
                                         any(r.observation.has_range and p.use_range for r in rays))

    def _tri(self, rays, anchor=None, iterations=5):
        if self._drift_for(rays):
            return triangulate(rays, iterations, drift=self.drift, anchor=anchor,
                               heading_sigma_per_m=self.params.ray_heading_sigma_rad_per_m)
        return triangulate(rays, iterations, heading_sigma_per_m=self.params.ray_heading_sigma_rad_per_m)

    def _gate_obs(self, o: Observation) -> Observation:
        """The observation with the association sigmas (:func:`association_noise`), remembered for
        :meth:`_promote`."""
        g = association_noise(o, self.params)
        if g is not o:
            self._original[id(g)] = (g, o)
        return g

    def _cov_scale(self, o: Observation) -> float:
        """a = gate sigma / stated sigma of the bearing (1 without ``gate_sigma_bearing_rad``).

        A mapped landmark's uncertainty relative to the poses that saw it comes from its sightings, in
        proportion to their sigma, and the back end computed it with the stated one; the gate uses the
        joint covariance transformed by diag(I, a I): P_ll -> a^2 P_ll, P_xl -> a P_xl (positive
        semi-definite as the original). The pose block, from odometry, is kept."""
        got = self._original.get(id(o))
        if got is None or not self.params.gate_scale_landmark_cov:
            return 1.0
        return o.sigma_bearing / got[1].sigma_bearing

    def _factor_rays(self, rays):
        """Rays with the observations the caller gave (factor noise), not the association ones."""
        out = []
        for r in rays:
            got = self._original.pop(id(r.observation), None)
            out.append(r if got is None else Ray(r.step, r.pose, got[1], r.serial))
        return out

    # ---------------------------------------------------------------- checks
    def check_known(self, observations, mapped_ids):
        """Known mode: every observation needs a landmark id, and an allowed one."""
        for i, o in enumerate(observations):
            if o.landmark_id is None:
                raise ValueError(f"observations[{i}].landmark_id: known-association mode needs a landmark id "
                                 f"on every observation, got None; use association='auto' for anonymous ones")
            if o.landmark_id < 0:
                raise ValueError(f"observations[{i}].landmark_id: expected an id >= 0, got {o.landmark_id}")
            if self.allowed_ids is not None and o.landmark_id not in self.allowed_ids:
                raise ValueError(f"observations[{i}].landmark_id: unknown landmark id {o.landmark_id}; "
                                 f"the back end was given {len(self.allowed_ids)} ids (landmark_ids=...)")
        ids = [o.landmark_id for o in observations]
        if len(set(ids)) != len(ids):
            raise ValueError(f"observations: the same landmark id appears twice in one frame: {sorted(ids)}")

    def _use_range(self, o: Observation) -> bool:
        return self.params.use_range and o.has_range

    # ---------------------------------------------------------------- main entry
    def associate(self, step, pose, P_pose, landmarks, observations, serials=None,
                  odo_pose=None, landmark_cross=None, map_landmarks=None) -> AssociationResult:
        """Associate one frame of observations.

        Parameters
        ----------
        step : int
            Index of the current pose.
        pose : ndarray, shape (3,)
            Current pose estimate.
        P_pose : ndarray, shape (3, 3)
            Its covariance.
        landmarks : dict
            Mapped landmarks: ``{id: (xy (2,), P_ll (2, 2), P_xl (3, 2) or None)}``, P_xl the pose-landmark
            cross-covariance (None when the back end does not have it; it is then taken as zero).
        observations : list of Observation
        odo_pose : ndarray, shape (3,), optional
            The dead-reckoned (odometry-only) pose of this step. Candidate tracks live in this frame, where
            consecutive poses are consistent, unlike filter estimates that jump at updates; a promoted
            landmark is moved to the map frame through the current pose. Defaults to ``pose``.
        serials : list of int, optional
            The back end's running number of each observation, kept in the candidate rays so that the
            back end can tell which earlier sightings a new landmark was built from.
        landmark_cross : callable, optional
            ``landmark_cross(id_a, id_b)`` -> (2, 2) covariance of two mapped landmarks
            (``joint_compatibility``); None takes the landmarks as uncorrelated with each other.
        map_landmarks : callable, optional
            ``map_landmarks()`` -> ``{id: xy (2,)}`` of every mapped landmark (not only those in range), for
            the loop-closure registration (``loop_closure``); called only when the test runs.

        Returns
        -------
        AssociationResult
        """
        p = self.params
        if map_landmarks is not None and not callable(map_landmarks):
            raise TypeError(f"map_landmarks: expected None or a callable () -> {{id: xy}}, got "
                            f"{type(map_landmarks).__name__}")
        P_pose_in = np.asarray(P_pose, dtype=float)
        if landmark_cross is not None and not callable(landmark_cross):
            raise TypeError(f"landmark_cross: expected None or a callable (id_a, id_b) -> (2, 2) covariance, "
                            f"got {type(landmark_cross).__name__}")
        pose = np.asarray(pose, dtype=float)
        if p.gate_pose_sigma_scale != 1.0 and p.mode == "auto":
            # association only: the joint covariance congruent with diag(k I_3, I_2): P_xx -> k^2 P_xx,
            # P_xl -> k P_xl (positive semi-definite as the original; the factors are not touched)
            k = p.gate_pose_sigma_scale
            P_pose = k * k * np.asarray(P_pose, dtype=float)
            landmarks = {lid: (xy, P_ll, None if P_xl is None else k * np.asarray(P_xl))
                         for lid, (xy, P_ll, P_xl) in landmarks.items()}
        result = AssociationResult()
        if self._original:      # keep only the gate observations candidate tracks still hold
            live = {id(r.observation) for c in self._candidates.values() for r in c.rays}
            self._original = {k: v for k, v in self._original.items() if k in live}
        observations = [self._gate_obs(o) for o in observations]   # association noise (gate_sigma_*)
        if serials is None:
            serials = [-1 - i for i in range(len(observations))]      # unique within the frame
        opose = pose.copy() if odo_pose is None else np.asarray(odo_pose, dtype=float).copy()
        self._pose, self._opose = pose, opose
        self._step = step
        ids = list(landmarks.keys()) if isinstance(landmarks, dict) else []
        if p.mode == "known":
            self.check_known(observations, ids)
            unmatched = []
            for i, o in enumerate(observations):
                if o.landmark_id in landmarks:
                    result.matches.append((i, o.landmark_id))
                else:
                    unmatched.append(i)
            for i in unmatched:
                o = observations[i]
                c = self._candidates.get(o.landmark_id)
                if c is None:
                    c = self._candidates[o.landmark_id] = _Candidate(o.landmark_id, [], step)
                c.rays.append(Ray(step, opose.copy(), o, serials[i]))
                c.last_step = step
                result.pending.append(i)
            self._promote(step, result, landmarks, known=True)
            self._expire(step)
            return result
        if p.tracklets:
            self._associate_tracklets(step, pose, P_pose, landmarks, observations, serials, opose, result,
                                      landmark_cross)
            self._promote(step, result, landmarks, known=False)
            self._expire(step)
            lc = p.loop_closure
            if lc is not None and map_landmarks is not None and (result.new_landmarks or step % lc.every_steps == 0):
                result.merges = self._register(step, P_pose_in, map_landmarks)
            return result
        # ---------------- auto: gate + GNN against mapped landmarks
        unmatched = self._match_map(step, pose, P_pose, landmarks, ids, observations, landmark_cross, result)
        # ---------------- auto: remaining observations against candidate tracks
        self._extend_candidates(step, opose, observations, serials, unmatched, result)
        self._promote(step, result, landmarks, known=False)
        self._expire(step)
        lc = p.loop_closure
        if lc is not None and map_landmarks is not None and (result.new_landmarks or step % lc.every_steps == 0):
            result.merges = self._register(step, P_pose_in, map_landmarks)
        return result

    def _gateable(self, pose, xy, P_ll=None) -> bool:
        """Whether a mapped landmark at ``xy`` may be gated from ``pose``: its distance d = |xy - t| in
        [0.25 m, 1.1 ``max_range_m``] (closer, h(x) is singular: the bearing Jacobian ~ 1 / d); with
        ``gate_fov_margin_deg``, its predicted bearing |wrap(atan2(d_y, d_x) - theta)| <= fov / 2 + margin;
        with ``gate_max_landmark_bearing_sigma_deg`` (and ``P_ll``), H_l P_ll H_l^T <= that sigma^2."""
        p = self.params
        d = np.asarray(xy, dtype=float) - pose[:2]
        r2 = float(d @ d)
        if not _MIN_GATING_RANGE_M ** 2 <= r2 <= (p.max_range_m * 1.1) ** 2:
            return False
        if p.gate_fov_margin_deg is not None:
            b = math.atan2(float(d[1]), float(d[0])) - float(pose[2])
            b = math.atan2(math.sin(b), math.cos(b))
            if abs(b) > math.radians(p.fov_deg / 2 + p.gate_fov_margin_deg):
                return False
        if p.gate_max_landmark_bearing_sigma_deg is not None and P_ll is not None:
            H_l = np.array([-d[1], d[0]]) / r2                          # d bearing / d landmark
            if float(H_l @ np.asarray(P_ll) @ H_l) > math.radians(p.gate_max_landmark_bearing_sigma_deg) ** 2:
                return False
        return True

    def _gate_pair(self, pose, P_pose, xy, P_ll, P_xl, o: Observation, probability=None):
        """Chi-square gate of one observation against one mapped landmark.

        Returns (d2, cost, row): the Mahalanobis distance d2 = y^T S^-1 y, the GNN cost d2 + ln det S
        (-2 ln N(y; 0, S) + const) or None outside the gate, and (y, H_x, H_l, R, a) for joint
        compatibility. S = H P H^T + R with H = [H_x, H_l] over the joint (pose, landmark) covariance,
        the landmark block scaled by a = :meth:`_cov_scale`. ``probability``: the gate's (default
        ``gate_probability``).
        """
        ur = self._use_range(o)
        zhat, H_x, H_l = predict_observation(pose, xy, ur)
        z, R = _z_and_R(o, ur)
        y = _residual(z, zhat)
        a = self._cov_scale(o)
        PxlHl = (a * H_x @ P_xl @ H_l.T) if P_xl is not None else 0.0
        S = H_x @ P_pose @ H_x.T + a * a * H_l @ P_ll @ H_l.T + PxlHl + np.transpose(PxlHl) + R   # H P H^T + R
        d2 = float(y @ np.linalg.solve(S, y))                         # Mahalanobis y^T S^-1 y
        if d2 > _chi2_ppf(self.params.gate_probability if probability is None else probability, len(z)):
            return d2, None, None
        return d2, d2 + math.log(np.linalg.det(S)), (y, H_x, H_l, R, a)

    def _match_map(self, step, pose, P_pose, landmarks, ids, observations, landmark_cross, result):
        """Match a frame's observations to the mapped landmarks (auto mode): :meth:`_gate`, then joint
        compatibility or global nearest neighbour. Appends to ``result.matches``; returns the indices of
        the observations left for the candidate tracks (unmatched and not set aside)."""
        p = self.params
        unmatched = list(range(len(observations)))
        aside = set()
        if ids and observations:
            cost = np.full((len(observations), len(ids)), _BIG)
            d2m = np.full_like(cost, np.inf)        # Mahalanobis distances of the gated pairings
            rows_of = {}                            # (i, j) -> (y, H_x, H_l, R, a) of a gated pairing
            for j, lid in enumerate(ids):
                xy, P_ll, P_xl = landmarks[lid]
                if not self._gateable(pose, xy, P_ll):
                    continue                        # out of range or view, or so close that h(x) is singular
                if (p.gate_min_visibility is not None
                        and self._visibility(pose, xy, P_pose, P_ll, P_xl) < p.gate_min_visibility):
                    self.invisible_skips += 1
                    continue                        # most likely outside the view: cannot be the source
                if self._suspect(lid, step):
                    self.suspect_skips += 1
                    continue                        # negative information: missed in view N frames in a row
                for i, o in enumerate(observations):
                    d2, cost_ij, row = self._gate_pair(pose, P_pose, xy, P_ll, P_xl, o)
                    if self.gate_log is not None:
                        self.gate_log.append((step, i, lid, d2))
                    if cost_ij is not None:
                        cost[i, j] = cost_ij
                        d2m[i, j] = d2
                        rows_of[i, j] = row
            gated = np.sum(cost < _BIG, axis=1)
            if p.joint_compatibility:
                pairs = self._jcbb(cost, rows_of, ids, landmarks, P_pose, landmark_cross)
                pairs, old = self._defer_lone_revisits(pairs, ids, step)
                aside |= {i for i, _ in old}                # neither matched nor a new tree
                cost = np.full_like(cost, _BIG)
                for i, j in pairs:
                    cost[i, j] = 0.0                # the jointly compatible hypothesis, as an assignment
            elif p.reject_ambiguous:
                # inside two gates: which landmark it is cannot be told, so neither gets it
                aside = {int(i) for i in np.flatnonzero(gated >= 2)}
                cost[list(aside), :] = _BIG
            if p.gate_landmark_ambiguity_margin is not None and not p.joint_compatibility:
                # a landmark with two detections in its gate, d2_2 - d2_1 < margin: which is its tree cannot
                # be told, so it gets neither (the detections stay free for other landmarks and new tracks)
                for j in range(len(ids)):
                    d2s = np.sort(d2m[cost[:, j] < _BIG, j])
                    if len(d2s) >= 2 and d2s[1] - d2s[0] < p.gate_landmark_ambiguity_margin:
                        cost[:, j] = _BIG
                        self.ambiguous_landmarks += 1
            rows, cols = linear_sum_assignment(cost)
            taken = set()
            for i, j in zip(rows, cols):
                if cost[i, j] < _BIG:
                    result.matches.append((int(i), ids[j]))
                    taken.add(int(i))
            if p.reject_ambiguous:
                # inside a mapped landmark's gate but not given it (another observation was closer): not a
                # new tree either, or it would start a duplicate of that landmark
                aside |= {int(i) for i in np.flatnonzero(gated >= 1) if int(i) not in taken}
                self.ambiguous_observations += len(aside)
            unmatched = [i for i in unmatched if i not in taken and i not in aside]
            for i, lid in result.matches:
                self._last_seen[lid] = step
        if p.negative_min_misses is not None:
            self._count_misses(step, pose, P_pose, landmarks, ids, {lid for _, lid in result.matches})
        return unmatched

    def _predicted_in_view(self, pose, xy, P_pose=None, P_ll=None, P_xl=None) -> bool:
        """``negative_min_misses``: whether a landmark at ``xy`` is predicted well inside the view from
        ``pose``: |b| + k sigma_b <= fov / 2 - ``negative_fov_margin_deg`` (b = wrap(atan2(d_y, d_x) -
        theta)) and [r - k sigma_r, r + k sigma_r] inside [``min_range_m``, ``max_range_m`` -
        ``negative_range_margin_m``], d = xy - t, r = |d|, k = ``negative_view_sigmas``, sigma_b^2 =
        H_x P_xx H_x^T + H_l P_ll H_l^T + 2 H_x P_xl H_l^T, sigma_r^2 = u^T (P_ll + P_tt) u, u = d / r (the
        sigmas taken as 0 where the covariances are not given)."""
        p = self.params
        xy = np.asarray(xy, dtype=float)
        d = xy - pose[:2]
        r = math.hypot(float(d[0]), float(d[1]))
        if r < 1e-9:
            return False
        k = p.negative_view_sigmas
        sb = sr = 0.0
        if k > 0 and P_pose is not None and P_ll is not None:
            _, H_x, H_l = predict_observation(pose, xy)
            P_ll = np.asarray(P_ll, dtype=float)
            vb = float((H_x @ P_pose @ H_x.T + H_l @ P_ll @ H_l.T)[0, 0])       # H rows: (1, 3), (1, 2)
            if P_xl is not None:
                vb += 2.0 * float((H_x @ np.asarray(P_xl, dtype=float) @ H_l.T)[0, 0])
            u = d / r
            sb = math.sqrt(max(vb, 0.0))
            sr = math.sqrt(max(float(u @ (P_ll + np.asarray(P_pose)[:2, :2]) @ u), 0.0))
        if not (p.min_range_m <= r - k * sr and r + k * sr <= p.max_range_m - p.negative_range_margin_m):
            return False
        b = math.atan2(float(d[1]), float(d[0])) - float(pose[2])
        b = math.atan2(math.sin(b), math.cos(b))
        return abs(b) + k * sb <= math.radians(p.fov_deg / 2 - p.negative_fov_margin_deg)

    def _visibility(self, pose, xy, P_pose=None, P_ll=None, P_xl=None) -> float:
        """``gate_min_visibility``: the probability that a landmark at ``xy`` is inside the view from
        ``pose``, P(r <= ``max_range_m``) P(|b| <= ``fov_deg`` / 2) with r ~ N(r_hat, sigma_r^2) and
        b ~ N(b_hat, sigma_b^2) taken as independent: d = xy - t, r_hat = |d|, u = d / r_hat,
        b_hat = wrap(atan2(d_y, d_x) - theta), sigma_b^2 = H_x P_xx H_x^T + H_l P_ll H_l^T + 2 H_x P_xl H_l^T
        (as :meth:`_predicted_in_view`), sigma_r^2 = u^T (P_ll + P_tt - P_tl - P_tl^T) u with P_tl the
        translation rows of P_xl (zero where the covariances are not given: then 0 or 1)."""
        p = self.params
        xy = np.asarray(xy, dtype=float)
        d = xy - pose[:2]
        r = math.hypot(float(d[0]), float(d[1]))
        if r < 1e-9:
            return 0.0
        vb = vr = 0.0
        if P_pose is not None and P_ll is not None:
            P_pose = np.asarray(P_pose, dtype=float)
            P_ll = np.asarray(P_ll, dtype=float)
            _, H_x, H_l = predict_observation(pose, xy)
            vb = float((H_x @ P_pose @ H_x.T + H_l @ P_ll @ H_l.T)[0, 0])       # H rows: (1, 3), (1, 2)
            u = d / r
            C = P_ll + P_pose[:2, :2]
            if P_xl is not None:
                P_xl = np.asarray(P_xl, dtype=float)
                vb += 2.0 * float((H_x @ P_xl @ H_l.T)[0, 0])
                C = C - P_xl[:2, :] - P_xl[:2, :].T                              # cov(l - t)
            vr = float(u @ C @ u)
        sb, sr = math.sqrt(max(vb, 0.0)), math.sqrt(max(vr, 0.0))
        b = math.atan2(float(d[1]), float(d[0])) - float(pose[2])
        b = math.atan2(math.sin(b), math.cos(b))
        f = math.radians(p.fov_deg / 2)
        phi = lambda x, s: (1.0 if x >= 0 else 0.0) if s <= 0 else 0.5 * math.erfc(-x / (s * math.sqrt(2.0)))
        p_range = phi(p.max_range_m - r, sr)                                    # P(r <= r_max)
        if not p.gate_visibility_fov:
            return p_range
        p_fov = phi(f - b, sb) - phi(-f - b, sb)                                # P(-f <= b <= f)
        return p_range * max(p_fov, 0.0)

    def _count_misses(self, step, pose, P_pose, landmarks, ids, paired):
        """Negative information (``negative_min_misses``): a landmark paired this frame has its misses
        reset; one predicted in view (:meth:`_predicted_in_view`) within ``negative_window_steps`` of its
        last pairing, and given none, counts one more."""
        p = self.params
        for lid in ids:
            if lid in paired:
                self._misses[lid] = 0
                continue
            last = self._last_seen.get(lid)
            if last is None or step - last > p.negative_window_steps:
                self._misses.pop(lid, None)
                continue
            xy, P_ll, P_xl = landmarks[lid]
            if self._predicted_in_view(pose, xy, P_pose, P_ll, P_xl):
                self._misses[lid] = self._misses.get(lid, 0) + 1

    def _suspect(self, lid, step) -> bool:
        """``negative_min_misses``: the landmark missed that many frames in a row while predicted in view,
        within ``negative_window_steps`` of its last pairing (P(N misses | right place) = (1 - P_D)^N)."""
        p = self.params
        if p.negative_min_misses is None or self._misses.get(lid, 0) < p.negative_min_misses:
            return False
        last = self._last_seen.get(lid)
        return last is not None and step - last <= p.negative_window_steps

    def gnn(self, pose, P_pose, landmarks, observations, probability=None, online_gate: bool = False):
        """Gating and global nearest neighbour of one frame, without side effects (lazy re-association).

        Parameters
        ----------
        pose : ndarray, shape (3,)
        P_pose : ndarray, shape (3, 3)
        landmarks : dict
            ``{id: (xy, P_ll, P_xl)}`` as for :meth:`associate`.
        observations : list of Observation
        probability : float, optional
            The gate's chi-square probability (default ``gate_probability``).
        online_gate : bool
            Gate as :meth:`associate` does in auto mode (session 9): the association noise
            (``gate_sigma_bearing_rad`` / ``gate_sigma_range_m`` in R, the landmark block scaled by
            :meth:`_cov_scale` with ``gate_scale_landmark_cov``), the pose covariance congruent with
            diag(k I_3, I_2), k = ``gate_pose_sigma_scale`` (P_xx -> k^2 P_xx, P_xl -> k P_xl), and with
            ``reject_ambiguous`` an observation inside the gates of two or more landmarks gets None. False
            (session 7): the observations' own sigmas, the given covariance, no ambiguity rejection.

        Returns
        -------
        list
            The landmark id given to each observation, None where it is inside no gate, lost the
            assignment or (``online_gate`` with ``reject_ambiguous``) was ambiguous. The gate and cost of
            :meth:`_match_map` (:meth:`_gate_pair`: d2 = y^T S^-1 y <= chi2_p(dim y), cost d2 + ln det S)
            without joint compatibility.

        Notes
        -----
        On Victoria Park (stated bearing sigma 0.2 rad, association noise 0.05 rad) the stated sigmas make
        the gate four times wider than the online one; the end-of-run re-association with them merged 28
        trees (6 online), docs/JOURNAL.md "Association pass (session 9)".
        """
        p = self.params
        out = [None] * len(observations)
        ids = list(landmarks)
        if not ids or not observations:
            return out
        pose = np.asarray(pose, dtype=float)
        gate_obs = list(observations)
        if online_gate:
            gate_obs = [self._gate_obs(o) for o in observations]        # association noise (gate_sigma_*)
            k = float(p.gate_pose_sigma_scale)
            if k != 1.0:                                # P_xx -> k^2 P_xx, P_xl -> k P_xl
                P_pose = k * k * np.asarray(P_pose, dtype=float)
                landmarks = {lid: (xy, P_ll, None if P_xl is None else k * np.asarray(P_xl))
                             for lid, (xy, P_ll, P_xl) in landmarks.items()}
        cost = np.full((len(observations), len(ids)), _BIG)
        try:
            for j, lid in enumerate(ids):
                xy, P_ll, P_xl = landmarks[lid]
                if not self._gateable(pose, xy, P_ll):
                    continue
                if (online_gate and p.gate_min_visibility is not None
                        and self._visibility(pose, xy, P_pose, P_ll, P_xl) < p.gate_min_visibility):
                    continue
                for i, o in enumerate(gate_obs):
                    _, cost_ij, _ = self._gate_pair(pose, P_pose, xy, P_ll, P_xl, o, probability)
                    if cost_ij is not None:
                        cost[i, j] = cost_ij
        finally:
            if online_gate:                             # no side effect: forget the gate observations
                for g, o in zip(gate_obs, observations):
                    if g is not o:
                        self._original.pop(id(g), None)
        if online_gate and p.reject_ambiguous:
            # inside two gates: which landmark it is cannot be told, so neither gets it (as _match_map)
            cost[np.sum(cost < _BIG, axis=1) >= 2, :] = _BIG
        for i, j in zip(*linear_sum_assignment(cost)):
            if cost[i, j] < _BIG:
                out[int(i)] = ids[j]
        return out

    def remove_ray(self, serial) -> bool:
        """Take the sighting with this back-end serial out of the candidate track holding it (lazy
        re-association gave it to a mapped landmark); a track left empty is dropped. True if found."""
        for key, c in list(self._candidates.items()):
            keep = [r for r in c.rays if r.serial != serial]
            if len(keep) == len(c.rays):
                continue
            if not keep:
                del self._candidates[key]
                return True
            c.rays = keep
            if len(keep) > 1 or (keep[0].observation.has_range and self.params.use_range):
                c.xy, c.cov, _ = self._tri(keep)
            else:
                c.xy, c.cov = None, None
            return True
        return False

    def _extend_candidates(self, step, opose, observations, serials, unmatched, result):
        """The observations no landmark took, against the candidate tracks (one-to-one, one sighting per
        track and frame); the rest start new tracks. Appends to ``result.pending``; returns
        {observation index: key of the track it joined or started}.

        With ``tracklets`` the matching is a cascade: the mature tracklets (bound to a landmark, or with
        ``tracklet_min_bind`` sightings) take their observations first, the young ones share the rest (a
        young tracklet's wide single-ray window must not steal an established tracklet's sighting), and a
        bearing-only link to a tracklet of two sightings or more is decided by the rise of the chi-square
        of its best point (:meth:`_link_cost`); with ranges, the gate of the candidate stage and
        :meth:`_link_check`."""
        p = self.params
        link = {}
        cand = list(self._candidates.values())
        if p.tracklets and p.mode == "auto":
            mature = lambda c: c.bound is not None or len(c.rays) >= p.tracklet_min_bind
            tiers = [[c for c in cand if mature(c)], [c for c in cand if not mature(c)]]
        else:
            tiers = None
        for tier in tiers or [cand]:
            if not (unmatched and tier):
                continue
            cost = np.full((len(unmatched), len(tier)), _BIG)
            for jj, c in enumerate(tier):
                if c.last_step == step:
                    continue                                   # one sighting per candidate per frame
                for ii, i in enumerate(unmatched):
                    o = observations[i]
                    if tiers is not None and len(c.rays) >= 2 and not self._use_range(o) \
                            and not any(self._use_range(r.observation) for r in c.rays):
                        cost[ii, jj] = self._link_cost(c, step, opose, o)
                        continue
                    cost[ii, jj] = self._candidate_cost(c, opose, o)
                    if p.tracklets and p.mode == "auto" and cost[ii, jj] < _BIG and len(c.rays) >= 2:
                        cost[ii, jj] = self._link_check(c, step, opose, o, cost[ii, jj])
            rows, cols = linear_sum_assignment(cost)
            taken = set()
            for ii, jj in zip(rows, cols):
                if cost[ii, jj] < _BIG:
                    i = unmatched[ii]
                    c = tier[jj]
                    if p.track_score:
                        c.llr += self._hit_llr(c, opose, observations[i])
                    c.rays.append(Ray(step, opose.copy(), observations[i], serials[i]))
                    c.last_step = step
                    c.xy, c.cov, c.c2 = self._tri(c.rays)
                    taken.add(i)
                    result.pending.append(i)
                    link[i] = c.key
            unmatched = [i for i in unmatched if i not in taken]
        if p.track_score:
            self._score_misses(step, opose, cand)
        for i in unmatched:
            o = observations[i]
            key = self._next_key
            self._next_key += 1
            c = _Candidate(key, [Ray(step, opose.copy(), o, serials[i])], step)
            if o.has_range and p.use_range:
                c.xy, c.cov, _ = self._tri(c.rays)
            self._candidates[key] = c
            result.pending.append(i)
            link[i] = key
        return link

    # ---------------------------------------------------------------- tracklets
    def _associate_tracklets(self, step, pose, P_pose, landmarks, observations, serials, opose, result,
                             landmark_cross=None):
        """Tracklet-first association of one frame (``AssociationParams.tracklets``).

        Notes
        -----
        1. Link: every observation joins a tracklet or starts one, independently of the map
           (:meth:`_extend_candidates`: one-to-one by the bearing predicted from the tracklet's own
           triangulated point in the odometry frame, or for a single ray by the window of the candidate
           stage). A tracklet ends after ``tracklet_max_gap_steps`` steps without a sighting.
        2. Bound tracklets: the new sighting of a tracklet bound to landmark j is gated against L(j)
           (:meth:`_gate_pair` at ``tracklet_bound_gate_probability``); inside, it is matched to j (one
           tracklet per landmark and frame: the smaller d2); outside, or when j is no longer in range of the
           map, the tracklet ends there (cut) and the sighting starts a new one.
        3. Unbound tracklets with >= ``tracklet_min_bind`` sightings, one of them in this frame: the joint
           test against every mapped landmark in range not fed this frame (:meth:`_tracklet_joint`: d2 =
           y^T S^-1 y of all the tracklet's sightings, dof = their rows, gate ``gate_probability``, cost
           d2 + ln det S). A tracklet whose second-best landmark is within ``tracklet_ambiguity_margin`` of
           the best waits; the others are bound one-to-one (``linear_sum_assignment``; with
           ``joint_compatibility`` by :meth:`_jcbb` over the tracklets' stacked rows, the pose shared by all,
           and with ``revisit_min_pairings`` a binding to a landmark unseen for more than
           ``candidate_timeout_steps`` waits for a hypothesis with that many such landmarks). Bound: this
           frame's sighting is a match, the earlier ones go to ``result.bound`` (except on steps at which the
           landmark already has a sighting). A tracklet with a landmark passing but not bound waits (no
           promotion this frame); one with none is left to the promotion tests (:meth:`_promote`).
        4. ``result.pending``: the observations held in unbound tracklets.
        """
        p = self.params
        for key, c in list(self._candidates.items()):
            while c.bound is not None and c.bound in self.merged:
                c.bound = self.merged[c.bound]             # loop closure: the recent id is an alias
            if c.bound is not None and len(c.rays) >= p.tracklet_window:
                c.rays = c.rays[-(p.tracklet_window - 1):]   # a bound tracklet predicts from its recent rays
                c.xy, c.cov, c.c2 = self._tri(c.rays)
        n0 = len(result.pending)
        link = self._extend_candidates(step, opose, observations, serials, list(range(len(observations))), result)
        del result.pending[n0:]                             # rebuilt below (4.)
        for i, key in link.items():
            self._candidates[key].history.append([serials[i], None, None])
        # 2. bound tracklets feed their landmarks
        fed = {}                                            # landmark id -> (d2, observation index)
        for i in sorted(link):
            c = self._candidates[link[i]]
            if c.bound is None:
                continue
            lid = c.bound
            d2 = None
            if lid in landmarks:
                xy, P_ll, P_xl = landmarks[lid]
                d2, cost_ij, _ = self._gate_pair(pose, P_pose, xy, P_ll, P_xl, observations[i],
                                                 p.tracklet_bound_gate_probability)
                if cost_ij is None:
                    d2 = None
            if d2 is not None and lid in fed and fed[lid][0] > d2:
                self._cut(link, fed.pop(lid)[1], step, opose, observations, serials)
            if d2 is None or lid in fed:
                self._cut(link, i, step, opose, observations, serials)
                continue
            fed[lid] = (d2, i)
        for lid, (_, i) in fed.items():
            c = self._candidates[link[i]]
            self._feed(c, lid, step, [c.rays[-1]], "fed")
            result.matches.append((i, lid))
        # 3. unbound tracklets against the map, as a whole
        keys = sorted({link[i] for i in link})
        keys = [k for k in keys if self._candidates[k].bound is None
                and len(self._candidates[k].rays) >= p.tracklet_min_bind]
        lids = [lid for lid in landmarks if lid not in fed]
        if keys and lids:
            cost = np.full((len(keys), len(lids)), _BIG)
            rows_of = {}
            for a, key in enumerate(keys):
                c = self._candidates[key]
                for b, lid in enumerate(lids):
                    xy, P_ll, P_xl = landmarks[lid]
                    if not self._gateable(pose, xy, P_ll):
                        continue
                    got = self._tracklet_joint(c, step, pose, P_pose, opose, xy, P_ll, P_xl)
                    if got is not None:
                        cost[a, b] = got[1]
                        rows_of[a, b] = got[2]
                passing = np.sort(cost[a][cost[a] < _BIG])
                if len(passing):
                    c.hold = step                           # a landmark passes: not a new tree this frame
                if len(passing) >= 2 and passing[1] - passing[0] < p.tracklet_ambiguity_margin:
                    cost[a, :] = _BIG                       # ambiguous: wait for more sightings
                    self.tracklet_stats["ambiguous"] += 1
            if p.joint_compatibility:
                pairs = self._jcbb(cost, rows_of, lids, landmarks, P_pose, landmark_cross)
                pairs, _ = self._defer_lone_revisits(pairs, lids, step)     # deferred: the tracklets go on
            else:
                pairs = [(a, b) for a, b in zip(*linear_sum_assignment(cost)) if cost[a, b] < _BIG]
            for a, b in pairs:
                c, lid = self._candidates[keys[a]], lids[b]
                now = [r for r in c.rays if r.step == step]
                done = self._lm_steps.get(lid, set())
                earlier = [r for r in c.rays if r.step != step and r.step not in done]
                c.bound = lid
                self._feed(c, lid, step, now, "now")
                self._feed(c, lid, step, earlier, "earlier")
                result.matches.append((next(i for i in link if link[i] == keys[a]), lid))
                if earlier:
                    result.bound.append((lid, self._factor_rays(earlier)))
                self.tracklet_stats["bound"] += 1
                self.tracklet_stats["bound_rays"] += len(earlier)
        matched = {i for i, _ in result.matches}
        result.pending.extend(i for i in sorted(link) if i not in matched
                              and self._candidates[link[i]].bound is None)

    def _link_cost(self, c: _Candidate, step, opose, o: Observation) -> float:
        """``tracklets``, bearing-only: cost of linking observation o to tracklet c (>= 2 sightings).

        Notes
        -----
        With B the tracklet's last ``tracklet_window`` - 1 sightings and chi2_min(.) the smallest
        chi-square of a set of bearings over all points (:meth:`_min_chi2`), the link is refused when o is
        outside the epipolar window of the last sighting (:meth:`_epipolar_cost`, a cheap pre-gate), when
        chi2_min(B + o) exceeds chi2_0.99(|B| - 1), or when the rise chi2_min(B + o) - chi2_min(B) (the
        predictive test of o, chi-square with one degree of freedom under the tracklet's hypothesis)
        exceeds chi2_0.99(1); otherwise the cost is 1 + the rise. It needs no point estimate, so it holds for
        far trees straight ahead, whose triangulated point is metres off in depth.
        """
        p = self.params
        r0 = c.rays[-1]
        phi0 = r0.pose[2] + r0.observation.bearing
        phi1 = opose[2] + o.bearing
        base = float(np.linalg.norm(opose[:2] - r0.pose[:2]))
        s = math.hypot(o.sigma_bearing, r0.observation.sigma_bearing)
        if self._epipolar_cost(r0, opose, phi0, phi1, float(wrap_angle(phi1 - phi0)), base, s) >= _BIG:
            return _BIG
        B = c.rays[-(p.tracklet_window - 1):]
        key = (len(c.rays), c.rays[-1].serial, c.rays[0].serial)
        if c.c2w is None or c.c2w[0] != key:
            c.c2w = (key, self._min_chi2(B))
        new = self._min_chi2(B + [Ray(step, opose, o, -1)])
        rise = new - c.c2w[1]
        if new > _chi2_ppf(0.99, len(B) - 1) or rise > _chi2_ppf(0.99, 1):
            return _BIG
        return 1.0 + max(rise, 0.0)

    def _min_chi2(self, rays) -> float:
        """Smallest chi-square of bearing-only sightings over all points: the triangulation's when it passes
        at 99 % (dof = rays - 2), else the smaller of it and :func:`_inverse_depth_chi2`'s (nearly
        parallel rays, where Gauss-Newton on (x, y) lands anywhere). 0 for two sightings."""
        if len(rays) <= 2:
            return 0.0
        xy, _, c2 = self._tri(rays, iterations=10)
        if xy is not None and c2 <= _chi2_ppf(0.99, len(rays) - 2):
            return c2
        return min(c2, _inverse_depth_chi2(rays, self.params.ray_heading_sigma_rad_per_m))

    def _link_check(self, c: _Candidate, step, opose, o: Observation, cost: float) -> float:
        """``tracklets``: a link of observation o to tracklet c (>= 2 sightings) stands only if the tracklet's
        recent sightings with it are still consistent (:meth:`_consistent`): ``cost`` if so, ``_BIG`` if
        not (a false alarm or a neighbour's bearing that the tracklet's gate let through)."""
        rays = c.rays[-(self.params.tracklet_window - 1):] + [Ray(step, opose, o, -1)]
        return cost if self._consistent(rays) else _BIG

    def _consistent(self, rays, probability: float = 0.99) -> bool:
        """Whether sightings can be of one point: the chi-square of their residuals at the best point passes
        at ``probability`` (dof = rows - 2; True without a degree of freedom). Bearing-only:
        :func:`_inverse_depth_chi2` (well posed for nearly parallel rays, where Gauss-Newton on (x, y) lands
        anywhere); with ranges: the triangulation's."""
        dof = sum(2 if self._use_range(r.observation) else 1 for r in rays) - 2
        if dof <= 0:
            return True
        xy, _, c2 = self._tri(rays)
        if xy is not None and c2 <= _chi2_ppf(probability, dof):
            return True                                 # the cheap test passes (most links)
        if any(self._use_range(r.observation) for r in rays):
            return False
        return _inverse_depth_chi2(rays, self.params.ray_heading_sigma_rad_per_m) <= _chi2_ppf(probability, dof)

    def _loose(self, c: _Candidate) -> bool:
        """``tracklets``: a bearing-only tracklet's point is too loose to predict from when its triangulation
        fails the chi-square test at 99 % (Gauss-Newton on nearly parallel rays lands anywhere) or its rays
        meet at under 1 degree; its last ray's window is used instead."""
        rays = c.rays
        if any(self._use_range(r.observation) for r in rays):
            return False
        if len(rays) > 2 and c.c2 > _chi2_ppf(0.99, len(rays) - 2):
            return True
        phi = [math.atan2(c.xy[1] - r.pose[1], c.xy[0] - r.pose[0]) for r in (rays[0], rays[-1])]
        return abs(float(wrap_angle(phi[1] - phi[0]))) < math.radians(1.0)

    def _prune_rays(self, c: _Candidate):
        """``tracklets``, before a promotion: while a bearing-only tracklet of >= 4 sightings fails the
        chi-square test of its triangulation at 99 %, its sighting with the largest whitened residual
        leaves it (at most a quarter of them; a false alarm or a neighbour that the links let in)."""
        p = self.params
        if len(c.rays) < 4 or any(self._use_range(r.observation) for r in c.rays):
            return
        for _ in range(max(1, len(c.rays) // 4)):
            xy, _, c2 = self._tri(c.rays)
            if xy is None or c2 <= _chi2_ppf(0.99, len(c.rays) - 2):
                return
            res = [abs(float(wrap_angle(predict_observation(r.pose, xy)[0][0] - r.observation.bearing)))
                   / r.observation.sigma_bearing for r in c.rays]
            k = int(np.argmax(res))
            c.rays = c.rays[:k] + c.rays[k + 1:]
            c.xy, c.cov, c.c2 = self._tri(c.rays)

    def _feed(self, c: _Candidate, lid: int, step: int, rays, how: str):
        """Tracklet c gives ``rays`` to landmark ``lid`` (bookkeeping of the association only; ``how``, for the
        diagnostics of ``tracklet_log``: 'fed' by a bound tracklet, 'now' / 'earlier' at a binding)."""
        c.fed.update(r.serial for r in rays)
        self._lm_steps.setdefault(lid, set()).update(r.step for r in rays)
        self._last_seen[lid] = step
        given = {r.serial for r in rays}
        for h in c.history:
            if h[0] in given:
                h[1], h[2] = lid, how

    def _cut(self, link, i, step, opose, observations, serials):
        """A bound tracklet's sighting i failed its landmark's gate: the tracklet ends, i starts a new one."""
        old = self._candidates[link[i]]
        old.rays = [r for r in old.rays if r.serial != serials[i]]
        old.history = [h for h in old.history if h[0] != serials[i]]
        self._retire(old.key)
        key = self._next_key
        self._next_key += 1
        c = _Candidate(key, [Ray(step, opose.copy(), observations[i], serials[i])], step)
        c.history.append([serials[i], None, None])
        if self._use_range(observations[i]):
            c.xy, c.cov, _ = self._tri(c.rays)
        self._candidates[key] = c
        link[i] = key
        self.tracklet_stats["cut"] += 1

    def _tracklet_joint(self, c: _Candidate, step, pose, P_pose, opose, xy, P_ll, P_xl):
        """Joint test of all of a tracklet's sightings against one mapped landmark.

        Returns
        -------
        (d2, cost, row) or None
            d2 = y^T S^-1 y of the stacked innovation, the cost d2 + ln det S and the pairing's rows
            (y, H_c, H_l, R + Sigma_drift, 1) with the Jacobians in map axes (:meth:`_jcbb`), or None when
            d2 exceeds chi2_p(dim y), p = ``gate_probability``.

        Notes
        -----
        Computed in the odometry frame, where the tracklet's poses t_i lie. The landmark is moved there
        through the current pose: l_o = t_o + R(theta_o - theta) (l - t) (t, theta the current map pose,
        t_o, theta_o the odometry one), and the covariances with it. A sighting's pose is the current pose
        composed with the odometry between them, so an error (dx, dy, dtheta) of the current pose moves t_i
        by (dx, dy) + dtheta J (t_i - t_o) and its heading by dtheta: its row's Jacobian w.r.t. the current
        pose is H_c = [h_xy, h_theta + h_xy J (t_i - t_o)] (J the 90 degree rotation). Then

            S = H_c P_xx H_c^T + H_l P_ll H_l^T + H_c P_xl H_l^T + (H_c P_xl H_l^T)^T + R + Sigma_drift

        with Sigma_drift the correlated dead-reckoning drift of the sightings relative to the current step
        (:class:`DriftModel`, fed by :meth:`motion` / :meth:`record_odometry`; without it, a heading drift
        of ``ray_heading_sigma_rad_per_m`` per metre of distance and ``relative_pose_sigma_m``).
        """
        p = self.params
        rays = c.rays
        a = float(opose[2] - pose[2])
        ca, sa = math.cos(a), math.sin(a)
        Ra = np.array([[ca, -sa], [sa, ca]])                         # map axes -> odometry axes
        T = np.eye(3)
        T[:2, :2] = Ra
        l_o = opose[:2] + Ra @ (np.asarray(xy, dtype=float) - pose[:2])
        P_xx = T @ P_pose @ T.T
        P_l = Ra @ P_ll @ Ra.T
        P_xl_o = None if P_xl is None else T @ np.asarray(P_xl) @ Ra.T
        ys, Hc, Hl, Rd, steps = [], [], [], [], []
        for r in rays:
            o = r.observation
            ur = self._use_range(o)
            zhat, H_x, H_l = predict_observation(r.pose, l_o, ur)
            z, R = _z_and_R(o, ur)
            ys.append(_residual(z, zhat))
            dt = np.asarray(r.pose[:2], dtype=float) - opose[:2]
            Jdt = np.array([-dt[1], dt[0]])                          # J (t_i - t_o)
            Hc.append(np.column_stack([H_x[:, :2], H_x[:, 2] + H_x[:, :2] @ Jdt]))
            Hl.append(H_l)
            Rd.append(np.diag(R))
            steps += [r.step] * len(z)
        y, Hc, Hl = np.concatenate(ys), np.vstack(Hc), np.vstack(Hl)
        Rm = np.diag(np.concatenate(Rd))                             # R + Sigma_drift
        if self._tdrift.steps > 0:
            Rm = Rm + self._tdrift.covariance(steps, Hl, l_o, step)
        else:
            d = np.array([math.hypot(*(np.asarray(r.pose[:2]) - opose[:2])) for r in rays
                          for _ in range(2 if self._use_range(r.observation) else 1)])
            Rm = Rm + np.diag((p.ray_heading_sigma_rad_per_m * d) ** 2) \
                + p.relative_pose_sigma_m ** 2 * (Hl @ Hl.T) * (d[:, None] > 0) * (d[None, :] > 0)
        S = Hc @ P_xx @ Hc.T + Hl @ P_l @ Hl.T + Rm
        if P_xl_o is not None:
            X = Hc @ P_xl_o @ Hl.T
            S = S + X + X.T
        try:
            d2 = float(y @ np.linalg.solve(S, y))
            sign, logdet = np.linalg.slogdet(S)
        except np.linalg.LinAlgError:
            return None
        if sign <= 0 or d2 > _chi2_ppf(p.gate_probability, len(y)):
            return None
        return d2, d2 + logdet, (y, Hc @ T, Hl @ Ra, Rm, 1.0)     # rows in map axes, for _jcbb

    def _hit_llr(self, c: _Candidate, pose, o: Observation) -> float:
        """Track-score increment of a sighting joining candidate c (``track_score``).

        Notes
        -----
        ln(P_D N(nu; 0, S) / beta_FA), nu = z - h(x, l) the bearing innovation against the track's
        triangulated point (odometry frame), S = H_l (P_l + sigma_rel^2 I) H_l^T + R as in the gate of the
        candidate stage. The first two bearings of a bearing-only track predict nothing (no point to
        triangulate before the second): increment 0.
        References: Blackman and Popoli, "Design and Analysis of Modern Tracking Systems", Artech House
        1999, ch. 6 (track score); Reid, "An algorithm for tracking multiple targets", IEEE TAC 24(6), 1979.
        """
        p = self.params
        if c.xy is None or c.cov is None or len(c.rays) < 2:
            return 0.0
        zhat, _, H_l = predict_observation(pose, c.xy)
        nu = float(wrap_angle(o.bearing - zhat[0]))
        if self._drift_for(c.rays):
            anchor = max(r.step for r in c.rays)
            S = ((H_l @ c.cov @ H_l.T).item() + o.sigma_bearing ** 2
                 + np.asarray(self.drift.covariance([self._step], H_l, c.xy, anchor)).item())
        else:
            S = (H_l @ (c.cov + p.relative_pose_sigma_m ** 2 * np.eye(2)) @ H_l.T).item() + o.sigma_bearing ** 2
        log_n = -0.5 * nu * nu / S - 0.5 * math.log(2 * math.pi * S)        # ln N(nu; 0, S)
        return math.log(p.p_detection) + log_n - math.log(p.false_alarm_density_per_rad)

    def _score_misses(self, step, opose, cand):
        """``track_score``: every track with a triangulated point in view (field of view ``fov_deg``, range
        [``min_range_m``, ``max_range_m``]) that got no sighting this frame adds ln(1 - P_D); a track whose
        score falls below Wald's lower threshold ln(beta / (1 - alpha)) is deleted."""
        p = self.params
        half = math.radians(p.fov_deg) / 2
        lower = math.log(p.score_beta / (1 - p.score_alpha))
        for c in cand:
            if c.last_step == step or c.xy is None:
                continue
            d = c.xy - opose[:2]
            r = math.hypot(d[0], d[1])
            b = float(wrap_angle(math.atan2(d[1], d[0]) - opose[2]))
            if p.min_range_m <= r <= p.max_range_m and abs(b) <= half:
                c.llr += math.log(1 - p.p_detection)
            if c.llr < lower:
                del self._candidates[c.key]
                self.rejected_candidates += 1

    def _register(self, step, P_pose, map_landmarks):
        """Loop closure by registration of the recent landmarks against the old ones (``loop_closure``).

        Notes
        -----
        1. A: landmarks promoted within ``window_steps``; B: landmarks not associated for more than
           ``old_steps``; a pair (A_i, B_j) only when B_j was last associated before A_i's first sighting
           (a tree cannot be two landmarks seen at the same time). Positions from the back end (``map_landmarks``),
           covariances those of the promotion (the triangulation relative to the pose then: local).
        2. :func:`slam._loop_closure.register_landmarks` with search radius ``search_radius_m`` +
           ``search_pose_sigmas`` x sqrt(largest eigenvalue of the pose's x-y covariance).
        3. Accepted pairs become merges: the recent id is an alias of the old one, which counts as seen now.
        """
        lc = self.params.loop_closure
        A = [lid for lid, s in self._promoted.items() if step - s <= lc.window_steps and lid not in self.merged]
        if len(A) < lc.min_pairs:
            return []
        first = max(self._first_seen[lid] for lid in A)
        Aset = set(A)
        B = [lid for lid, s in self._last_seen.items()
             if lid not in Aset and lid not in self.merged and step - s > lc.old_steps and s < first]
        if len(B) < lc.min_pairs:
            return []
        xy = map_landmarks()
        A = [lid for lid in A if lid in xy]
        B = [lid for lid in B if lid in xy]
        if len(A) < lc.min_pairs or len(B) < lc.min_pairs:
            return []
        radius = lc.search_radius_m
        if lc.search_pose_sigmas > 0:
            radius += lc.search_pose_sigmas * math.sqrt(max(float(np.max(np.linalg.eigvalsh(P_pose[:2, :2]))), 0.0))
        cov = lambda ids: np.array([self._local_cov.get(lid, np.zeros((2, 2))) for lid in ids])
        allowed = (np.array([self._first_seen[lid] for lid in A])[:, None]
                   > np.array([self._last_seen[lid] for lid in B])[None, :])    # never seen at the same time
        reg = register_landmarks(np.array([xy[lid] for lid in A]), cov(A), np.array([xy[lid] for lid in B]),
                                 cov(B), lc, search_radius_m=radius, allowed=allowed)
        self.registrations += 1
        self.last_registration = reg
        if not reg.accepted:
            return []
        merges = [(A[i], B[j]) for i, j in reg.pairs]
        for new, old in merges:
            self.merged[new] = old
            self._last_seen[old] = step
            self._last_seen.pop(new, None)
            self._promoted.pop(new, None)
        return merges

    # ---------------------------------------------------------------- internals
    def _defer_lone_revisits(self, pairs, ids, step):
        """``revisit_min_pairings``: a loop closure rests on several old landmarks at once, or waits.

        A single old landmark (not associated for more than ``candidate_timeout_steps``) in a wide gate
        may be the tree next to it, and one wrong closure shifts the whole map. ``pairs`` are (row,
        column) pairs, ``ids[column]`` the landmark ids. Returns (the pairs kept, the pairs deferred);
        the deferred ones are counted in ``deferred_revisits``.
        """
        p = self.params
        if p.revisit_min_pairings <= 1:
            return pairs, []
        old = [(i, j) for i, j in pairs if step - self._last_seen.get(ids[j], step) > p.candidate_timeout_steps]
        if not 0 < len(old) < p.revisit_min_pairings:
            return pairs, []
        self.deferred_revisits += len(old)
        return [ij for ij in pairs if ij not in old], old

    def _jcbb(self, cost, rows_of, ids, landmarks, P_pose, landmark_cross):
        """Joint compatibility branch and bound over one frame (``joint_compatibility``).

        Parameters
        ----------
        cost : ndarray, shape (m, n)
            Individual gating: < _BIG where observation i is inside landmark j's gate.
        rows_of : dict
            (i, j) -> (y, H_x, H_l, R, a) of each individually compatible pairing.
        ids : list of int
            Landmark id of each column.
        landmarks : dict
            {id: (xy, P_ll, P_xl)} as given to :meth:`associate`.
        P_pose : ndarray, shape (3, 3)
        landmark_cross : callable or None
            (id_a, id_b) -> P_{l_a l_b}; None: zero.

        Returns
        -------
        list of (i, j)
            The hypothesis with the most pairings whose stacked innovation passes the joint test, fewest
            joint Mahalanobis distance among those with as many.

        Notes
        -----
        1. A hypothesis H pairs some observations with distinct landmarks. Its stacked innovation y_H has
           covariance S_H = H_H P H_H^T + R_H, H_H = [H_x, H_l] rows over the joint covariance of the pose
           and the paired landmarks (the pose block is shared: one pose error moves every prediction of
           the frame together, which a test of single pairings ignores).
        2. H is jointly compatible when d2_H = y_H^T S_H^-1 y_H <= chi2_p(dim y_H), p =
           ``gate_probability``.
        3. Depth-first over the observations: pair observation i with each individually compatible,
           unused landmark (most compatible first) while H stays jointly compatible, then leave it unpaired
           if the remaining observations could still beat the best; keep the best (most pairings, then
           smallest d2_H). At most 5000 nodes (then the best found so far).
        References: Neira and Tardos, "Data association in stochastic mapping using the joint
        compatibility test", IEEE Trans. Robotics and Automation 17(6), 2001.
        """
        p = self.params
        m = cost.shape[0]
        options = [[j for j in np.argsort(cost[i]) if cost[i, j] < _BIG] for i in range(m)]
        best = {"pairs": [], "d2": math.inf}
        budget = [5000]

        def joint_d2(H):
            ys, blocks = [], []
            for i, j in H:
                y, H_x, H_l, R, a = rows_of[i, j]
                ys.append(y)
                blocks.append((H_x, H_l, R, a, ids[j]))
            n = [len(b[2]) for b in blocks]
            off = np.concatenate([[0], np.cumsum(n)])
            S = np.zeros((off[-1], off[-1]))
            for u, (Hxu, Hlu, Ru, au, lu) in enumerate(blocks):
                _, P_lu, P_xlu = landmarks[lu]
                for v, (Hxv, Hlv, Rv, av, lv) in enumerate(blocks):
                    _, P_lv, P_xlv = landmarks[lv]
                    # S_uv = Hx_u Pxx Hx_v^T + Hx_u P_xl_v Hl_v^T + Hl_u P_l_u_x Hx_v^T + Hl_u P_l_u_l_v Hl_v^T
                    Suv = Hxu @ P_pose @ Hxv.T
                    if P_xlv is not None:
                        Suv = Suv + av * Hxu @ P_xlv @ Hlv.T
                    if P_xlu is not None:
                        Suv = Suv + au * Hlu @ P_xlu.T @ Hxv.T
                    if u == v:
                        Suv = Suv + au * au * Hlu @ P_lu @ Hlu.T + Ru
                    elif landmark_cross is not None:
                        Suv = Suv + au * av * Hlu @ np.asarray(landmark_cross(lu, lv)) @ Hlv.T
                    S[off[u]:off[u + 1], off[v]:off[v + 1]] = Suv
            y = np.concatenate(ys)
            return float(y @ np.linalg.solve(S, y)), len(y)

        def search(i, H, d2, used):
            budget[0] -= 1
            if i == m:
                if len(H) > len(best["pairs"]) or (len(H) == len(best["pairs"]) and d2 < best["d2"]):
                    best["pairs"], best["d2"] = list(H), d2
                return
            if budget[0] <= 0:
                if len(H) > len(best["pairs"]):
                    best["pairs"], best["d2"] = list(H), d2
                return
            for j in options[i]:
                if j in used:
                    continue
                H2 = H + [(i, j)]
                d2_2, dim = joint_d2(H2)
                if d2_2 <= _chi2_ppf(p.gate_probability, dim):
                    search(i + 1, H2, d2_2, used | {j})
            if len(H) + sum(1 for k in range(i + 1, m) if options[k]) >= len(best["pairs"]):
                search(i + 1, H, d2, used)              # observation i unpaired (new tree or false alarm)

        search(0, [], 0.0, frozenset())
        return [(int(i), int(j)) for i, j in best["pairs"]]

    def _candidate_cost(self, c: _Candidate, pose, o: Observation) -> float:
        p = self.params
        ur = self._use_range(o)
        if c.xy is not None and not (p.tracklets and p.mode == "auto" and self._loose(c)):
            d = c.xy - pose[:2]
            if float(d @ d) > (p.max_range_m * 1.1) ** 2:
                return _BIG
            zhat, _, H_l = predict_observation(pose, c.xy, ur)
            z, R = _z_and_R(o, ur)
            y = _residual(z, zhat)
            if self._drift_for(c.rays):
                # triangulation (relative to the last sighting) + drift of dead reckoning since then
                anchor = max(r.step for r in c.rays)
                S = H_l @ c.cov @ H_l.T + R + self.drift.covariance([self._step] * len(z), H_l, c.xy, anchor)
            else:
                P = c.cov + (p.relative_pose_sigma_m ** 2) * np.eye(2)     # triangulation + local pose drift
                S = H_l @ P @ H_l.T + R
            d2 = float(y @ np.linalg.solve(S, y))
            return d2 if d2 <= _chi2_ppf(p.gate_probability, len(z)) else _BIG
        # a single bearing-only sighting: compare world bearings, allowing for the parallax of the baseline
        r0 = c.rays[-1]
        phi0 = r0.pose[2] + r0.observation.bearing
        phi1 = pose[2] + o.bearing
        dphi = float(wrap_angle(phi1 - phi0))
        base = float(np.linalg.norm(pose[:2] - r0.pose[:2]))
        s = math.hypot(o.sigma_bearing, r0.observation.sigma_bearing)
        if p.epipolar_candidates or (p.tracklets and p.mode == "auto"):
            return self._epipolar_cost(r0, pose, phi0, phi1, dphi, base, s)
        tol = 3.0 * s + p.candidate_bearing_slack_rad + base / 2.0      # parallax <= baseline / 2 m
        if abs(dphi) > tol:
            return _BIG
        # the two rays must not diverge: their intersection, if any, lies in front of both
        u0 = np.array([math.cos(phi0), math.sin(phi0)])
        u1 = np.array([math.cos(phi1), math.sin(phi1)])
        A = np.column_stack([u0, -u1])
        if abs(np.linalg.det(A)) > 1e-6:
            s0, s1 = np.linalg.solve(A, pose[:2] - r0.pose[:2])      # t0 + s0 u0 = t1 + s1 u1
            if (s0 < 0 or s1 < 0) and abs(dphi) > 3.0 * s:
                return _BIG
        return (dphi / s) ** 2 / 4.0 + 1.0

    def _epipolar_cost(self, r0, pose, phi0, phi1, dphi, base, s):
        """Single-ray candidate: the new bearing must lie on the image of the first ray (2-D epipolar
        constraint), i.e. between the bearings of its points at depths min_range_m and 1.1 max_range_m.

        psi(rho) = atan2(t0 + rho u0 - t1), u0 = (cos phi0, sin phi0), is monotonic in the depth rho; the
        sigma is that of the two bearings and of the heading drift over the baseline
        (``ray_heading_sigma_rad_per_m``). Cost: 1 + (distance outside [psi(rho_min), psi(rho_max)] / s)^2
        + (dphi / s)^2 / 16 (among bearings inside, the smaller change of world bearing wins).
        """
        p = self.params
        s = math.hypot(s, p.ray_heading_sigma_rad_per_m * base)
        u0 = np.array([math.cos(phi0), math.sin(phi0)])
        d = np.asarray(r0.pose[:2], dtype=float) - pose[:2]
        psi = []
        for rho in (p.min_range_m, 1.1 * p.max_range_m):
            q = d + rho * u0                                            # t0 + rho u0 - t1
            psi.append(float(wrap_angle(math.atan2(q[1], q[0]) - phi1)))   # relative to phi1
        lo, hi = min(psi), max(psi)
        if hi - lo > math.pi:
            return _BIG                                                 # the ray passes behind the new pose
        out = max(lo, 0.0) + max(-hi, 0.0)                              # 0 when phi1 lies in [lo, hi]
        if out > 3.0 * s:
            return _BIG
        return 1.0 + (out / s) ** 2 + (dphi / s) ** 2 / 16.0

    def _ready(self, c: _Candidate):
        p = self.params
        if p.track_score and p.mode == "auto" and c.llr < math.log((1 - p.score_beta) / p.score_alpha):
            return None                                         # not confirmed yet (Wald's upper threshold)
        rays = c.rays
        ranged = [r for r in rays if r.observation.has_range and p.use_range]
        if ranged:
            if len(rays) < p.min_views_range:
                return None
        elif len(rays) < p.min_views:
            return None
        if not p.use_range:
            rays = [Ray(r.step, r.pose, Observation(r.observation.bearing, r.observation.sigma_bearing,
                                                      landmark_id=r.observation.landmark_id), r.serial)
                    for r in rays]
        def consistent(rs):
            xy, cov, c2 = self._tri(rs)
            if xy is None:
                return None
            dof = sum(2 if r.observation.has_range else 1 for r in rs) - 2
            if dof > 0 and c2 > _chi2_ppf(0.999, dof):
                return None
            return xy, cov, c2

        got = consistent(rays)
        if got is None and len(rays) > (p.min_views_range if ranged else p.min_views):
            # one bad sighting (an outlier that joined the track) must not poison it: leave one out
            # (every subset for short tracks; for long ones, drop the largest whitened residual once)
            if len(rays) <= 8:
                drops = range(len(rays))
            else:
                xy0, _, _ = self._tri(rays)
                if xy0 is None:
                    drops = []
                else:
                    res = [abs(float(wrap_angle(predict_observation(r.pose, xy0)[0][0] - r.observation.bearing)))
                           / r.observation.sigma_bearing for r in rays]
                    drops = [int(np.argmax(res))]
            best = None
            for k in drops:
                g = consistent(rays[:k] + rays[k + 1:])
                if g is not None and (best is None or g[2] < best[0][2]):
                    best = (g, k)
            if best is not None:
                got, k = best
                drop = rays[k]
                c.rays = [r for r in c.rays if not (r.step == drop.step and r.serial == drop.serial)]
                rays = rays[:k] + rays[k + 1:]
        if got is None:
            return None
        xy, cov, _ = got
        dist = np.hypot(*(xy[None, :] - np.array([r.pose[:2] for r in rays])).T)
        if dist.min() < p.min_range_m or dist.max() > p.max_range_m * 1.2:
            return None                                             # on top of a viewpoint, or out of range
        if not ranged:
            phi = np.array([math.atan2(xy[1] - r.pose[1], xy[0] - r.pose[0]) for r in rays])
            spread = float(np.ptp(wrap_angle(phi - phi[0])))
            if math.degrees(spread) < p.min_parallax_deg:
                return None
            for r in rays:                                          # in front of every viewpoint
                zhat, _, _ = predict_observation(r.pose, xy)
                if abs(float(wrap_angle(zhat[0] - r.observation.bearing))) > 5 * r.observation.sigma_bearing:
                    return None
        if not ranged and math.sqrt(max(np.linalg.eigvalsh(cov))) > p.max_init_sigma_m:
            return None                                             # (a range-bearing sighting constrains)
        return xy, cov

    def _to_map(self, xy, cov):
        """Odometry frame -> map frame through the current pose: l = T_map T_odo^-1 p."""
        po, pm = self._opose, self._pose
        co, so = math.cos(po[2]), math.sin(po[2])
        d = xy - po[:2]
        m = np.array([co * d[0] + so * d[1], -so * d[0] + co * d[1]])     # robot frame
        a = pm[2] - po[2]
        Rm = np.array([[math.cos(pm[2]), -math.sin(pm[2])], [math.sin(pm[2]), math.cos(pm[2])]])
        Ra = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        return pm[:2] + Rm @ m, Ra @ cov @ Ra.T

    def _promote(self, step, result, landmarks, known: bool):
        p = self.params
        tr = p.tracklets and not known
        for key in list(self._candidates):
            c = self._candidates[key]
            if c.last_step != step:
                continue
            if tr and (c.bound is not None or c.hold == step or len(c.rays) < p.tracklet_min_bind):
                continue                    # tracklets: bound, waiting, or not yet tested against the map
            if tr:
                self._prune_rays(c)
            ready = self._ready(c)
            if ready is None:
                continue
            xy, cov = ready
            if len({r.step for r in c.rays}) > 1 and not self._drift_for(c.rays):
                cov = cov + (p.relative_pose_sigma_m ** 2) * np.eye(2)   # poses of old sightings drifted
            xy, cov = self._to_map(xy, cov)
            if not known:
                # a point on top of a mapped landmark is that landmark seen again, not a new one
                clash = on_ray = False
                a = self._cov_scale(c.rays[-1].observation)         # back end's covariance, gate noise
                for lid, (lxy, P_ll, _) in landmarks.items():
                    if self._suspect(lid, step):
                        continue                    # negative information: believed not where it is mapped
                    d = xy - np.asarray(lxy)
                    if p.promote_ray_clash_depth_m is not None and not on_ray:
                        on_ray = self._ray_clash(xy, cov, lxy, a * a * P_ll)
                    if float(d @ d) > 100.0:
                        continue
                    if float(d @ np.linalg.solve(cov + a * a * P_ll, d)) < _chi2_ppf(p.new_landmark_gate_probability, 2):
                        clash = True
                        break
                if clash:
                    self._retire(key)
                    self.rejected_candidates += 1
                    continue
                if on_ray:                          # kept, not promoted: tested again at its next sighting
                    self.ray_clashes += 1
                    continue
                lid = self._next_landmark_id
                self._next_landmark_id += 1
            else:
                lid = c.key
            result.new_landmarks.append(NewLandmark(lid, xy, cov, self._factor_rays(c.rays)))
            self._last_seen[lid] = step
            if not known:
                self._promoted[lid] = step
                self._first_seen[lid] = min(r.step for r in c.rays)
                self._local_cov[lid] = np.asarray(cov, dtype=float)
            if tr:                          # the tracklet goes on, feeding its new landmark
                c.bound = lid
                c.fed = {r.serial for r in c.rays}
                for h in c.history:
                    if h[0] in c.fed:
                        h[1], h[2] = lid, "promoted"
                self._lm_steps.setdefault(lid, set()).update(r.step for r in c.rays)
                continue
            del self._candidates[key]

    def _ray_clash(self, xy, cov, lxy, P_ll) -> bool:
        """``promote_ray_clash_depth_m``: whether a candidate point ``xy`` (covariance ``cov``, map frame)
        and a mapped landmark ``lxy`` (``P_ll``) lie on one ray from the current pose t: u = (x - t) / |x - t|,
        n = (-u_y, u_x); (n . (x - l))^2 / n^T (C_x + P_ll) n < chi2_p(1), (l - t) . u > 0 and
        |u . (x - l)| <= ``promote_ray_clash_depth_m``."""
        p = self.params
        t = self._pose[:2]
        v = np.asarray(xy, dtype=float) - t
        r = math.hypot(float(v[0]), float(v[1]))
        if r < 1e-9:
            return False
        u = v / r
        n = np.array([-u[1], u[0]])
        d = np.asarray(xy, dtype=float) - np.asarray(lxy, dtype=float)
        if float((np.asarray(lxy, dtype=float) - t) @ u) <= 0 or abs(float(u @ d)) > p.promote_ray_clash_depth_m:
            return False
        lat = float(n @ d)
        return lat * lat < _chi2_ppf(p.new_landmark_gate_probability, 1) * float(n @ (cov + P_ll) @ n)

    def _expire(self, step):
        p = self.params
        T = p.tracklet_max_gap_steps if (p.tracklets and p.mode == "auto") else p.candidate_timeout_steps
        for key in [k for k, c in self._candidates.items() if step - c.last_step > T]:
            self._retire(key)

    def _retire(self, key):
        """Delete a candidate track (tracklet), its history kept in ``tracklet_log`` when that is a list."""
        c = self._candidates.pop(key)
        if self.tracklet_log is not None and c.history:
            self.tracklet_log.append(list(c.history))

    @property
    def n_candidates(self) -> int:
        """Number of live candidate tracks."""
        return len(self._candidates)
