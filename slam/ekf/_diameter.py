"""A trunk's diameter as a state of an EKF landmark: the log-width measurement row and a new landmark's ln D.

A tree of diameter D seen from distance d subtends about alpha = D / d, so a bearing-only sighting with an
angular width carries ln alpha = ln D - ln d + e: with ln D in the state, the width measures the landmark's
depth and the diameter jointly, and the covariance keeps what each pairing implied (:class:`slam.ekf.EkfSlam`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["width_measurement", "triangulate_widths"]


def width_measurement(pose, xy, log_d: float):
    """The log-width prediction h = ln D - ln |l - t| and its Jacobian.

    Parameters
    ----------
    pose : array_like, shape (3,)
        Robot pose (x, y, theta).
    xy : array_like, shape (2,)
        Landmark position, metres.
    log_d : float
        The landmark's ln D (ln metres).

    Returns
    -------
    h : float
        ln D - ln d, d = |l - t| (the log of the angular width D / d, radians).
    H : ndarray, shape (6,)
        dh / d(x, y, theta, l_x, l_y, ln D) = (v / q, 0, -v / q, 1), v = l - t, q = |v|^2.

    Notes
    -----
    A cylinder of diameter D at distance d is seen under 2 asin(D / 2d), within 1 % of D / d for d > 3 D.
    """
    v = np.asarray(xy, dtype=float) - np.asarray(pose, dtype=float)[:2]
    q = max(float(v @ v), 1e-12)
    H = np.array([v[0] / q, v[1] / q, 0.0, -v[0] / q, -v[1] / q, 1.0])
    return float(log_d) - 0.5 * math.log(q), H


def triangulate_widths(viewpoints, bearings, sigmas, log_alpha, prior_log: float, prior_var: float, R: float,
                       starts, iterations: int = 20):
    """A new landmark's (l, ln D) from its sightings' bearings and log-widths and the diameter prior, jointly.

    Parameters
    ----------
    viewpoints : array_like, shape (n, 2)
        Positions the sightings were made from, metres (held fixed).
    bearings : array_like, shape (n,)
        World bearing of each sighting (heading + bearing), radians.
    sigmas : array_like, shape (n,)
        Their standard deviations, radians.
    log_alpha : array_like, shape (n,)
        ln of each sighting's angular width (radians); NaN where a sighting has none.
    prior_log, prior_var : float
        Mean and variance of the diameter prior's ln D.
    R : float
        Variance of one log-width row.
    starts : sequence of array_like, shape (2,)
        Points to start the Gauss-Newton iterations from; the solution of lowest cost is returned.
    iterations : int
        Gauss-Newton iterations from each start.

    Returns
    -------
    s : ndarray, shape (3,)
        (l_x, l_y, ln D), or None when no start gives a point in front of every viewpoint.
    P : ndarray, shape (3, 3)
        (J^T W J)^-1 at the solution, None with ``s``.

    Notes
    -----
    1. Rows: each bearing phi_i = atan2(l - t_i) + e (sigma_i); each width ln alpha_i = ln D - ln |l - t_i| + e
       (R, :func:`width_measurement`); the prior ln D = prior_log + e (prior_var).
    2. From each start (ln D at the prior), Gauss-Newton on the whitened rows with step halving while the cost
       rises; a point behind a viewpoint (a bearing residual over pi / 2) is not a solution. Of the starts'
       solutions the one of lowest cost is kept.
    3. At low parallax the bearings alone leave the depth to a cost that is nearly flat along the ray, whose
       minimum may lie metres off with a covariance computed there; here the widths and the prior decide it,
       and the covariance is that of all rows at the joint solution.

    References
    ----------
    J. Civera, A. J. Davison, J. M. M. Montiel, "Inverse depth parametrization for monocular SLAM", IEEE T-RO
    24(5), 2008 (Sec. III: a low-parallax point's depth is far from Gaussian in Euclidean coordinates).
    """
    t = np.asarray(viewpoints, dtype=float).reshape(-1, 2)
    phi = np.asarray(bearings, dtype=float).reshape(-1)
    sg = np.asarray(sigmas, dtype=float).reshape(-1)
    z = np.asarray(log_alpha, dtype=float).reshape(-1)
    n = len(t)
    if n == 0 or len(phi) != n or len(sg) != n or len(z) != n:
        raise ValueError(f"viewpoints, bearings, sigmas, log_alpha: expected one row each per sighting (n >= 1), got "
                         f"{n}, {len(phi)}, {len(sg)}, {len(z)}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(phi)) and np.all(sg > 0)):
        raise ValueError("viewpoints, bearings, sigmas: expected finite viewpoints and bearings and sigmas > 0; "
                         "drop the sightings without them")
    if not (prior_var > 0 and R > 0):
        raise ValueError(f"prior_var, R: expected variances > 0, got {prior_var!r}, {R!r}")
    starts = [np.asarray(x0, dtype=float).reshape(-1) for x0 in starts]
    if not starts or any(len(x0) != 2 or not np.all(np.isfinite(x0)) for x0 in starts):
        raise ValueError("starts: expected at least one finite point (x, y) to start from")
    wb = 1.0 / np.square(sg)
    has = np.isfinite(z)
    tw, zw = t[has], z[has]

    def system(s):
        v = s[:2][None, :] - t
        q = np.maximum(np.einsum("ij,ij->i", v, v), 1e-12)
        yb = np.arctan2(np.sin(phi - np.arctan2(v[:, 1], v[:, 0])), np.cos(phi - np.arctan2(v[:, 1], v[:, 0])))
        Jb = np.column_stack([-v[:, 1] / q, v[:, 0] / q, np.zeros(len(q))])
        vw, qw = v[has], q[has]
        yw = zw - (s[2] - 0.5 * np.log(qw))
        Jw = np.column_stack([-vw[:, 0] / qw, -vw[:, 1] / qw, np.ones(len(qw))])
        yp = prior_log - s[2]
        A = (Jb.T * wb) @ Jb + Jw.T @ Jw / R
        A[2, 2] += 1.0 / prior_var
        g = (Jb.T * wb) @ yb + Jw.T @ yw / R
        g[2] += yp / prior_var
        cost = float(wb @ (yb * yb) + yw @ yw / R + yp * yp / prior_var)
        return cost, A, g, float(np.max(np.abs(yb)))

    best = None
    for x0 in starts:
        s = np.array([float(x0[0]), float(x0[1]), float(prior_log)])
        cost, A, g, _ = system(s)
        for _ in range(max(int(iterations), 1)):
            try:
                ds = np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                break
            k = 0
            while k < 10:
                c2, A2, g2, _ = system(s + ds)
                if c2 <= cost:
                    break
                ds = ds / 2.0
                k += 1
            if k == 10:
                break
            s, cost, A, g = s + ds, c2, A2, g2
            if float(np.max(np.abs(ds))) < 1e-9:
                break
        cost, A, g, worst = system(s)
        if worst > math.pi / 2:
            continue                                               # behind a viewpoint
        if best is None or cost < best[2]:
            best = (s, A, cost)
    if best is None:
        return None, None
    s, A, _ = best
    P = np.linalg.inv(A)
    return s, 0.5 * (P + P.T)
