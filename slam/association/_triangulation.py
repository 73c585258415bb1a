"""Triangulation of a landmark from sightings at fixed poses, and the drift of dead reckoning between them."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from slam._observations import Observation
from slam.association._model import predict_observation, residual, z_and_R

__all__ = ["DriftModel", "Ray", "triangulate"]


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
        out.append(Ray(r.step, r.pose, replace(o, sigma_bearing=s), r.serial))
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
            z, R = z_and_R(o, o.has_range)
            ys.append(residual(z, zhat))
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


def _solve2(A, v):
    """Solve the 2x2 system A x = v (Cramer's rule)."""
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return np.array([A[1, 1] * v[0] - A[0, 1] * v[1], A[0, 0] * v[1] - A[1, 0] * v[0]]) / det
