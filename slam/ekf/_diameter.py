"""A trunk's diameter as a state of an EKF landmark: the log-width measurement row and a new landmark's ln D.

A tree of diameter D seen from distance d subtends about alpha = D / d, so a bearing-only sighting with an
angular width carries ln alpha = ln D - ln d + e: with ln D in the state, the width measures the landmark's
depth and the diameter jointly, and the covariance keeps what each pairing implied (:class:`slam.ekf.EkfSlam`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["width_measurement", "fuse_widths"]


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


def fuse_widths(xy, cov, viewpoints, log_alpha, prior_log: float, prior_var: float, R: float,
                iterations: int = 5):
    """A new landmark's (l, ln D) from its point, the diameter prior and the log-widths of its sightings.

    Parameters
    ----------
    xy : array_like, shape (2,)
        The triangulated point, metres.
    cov : array_like, shape (2, 2)
        Its covariance relative to the robot (the bearings' information only).
    viewpoints : array_like, shape (n, 2)
        Positions the sightings were made from, in the frame of ``xy``, metres (held fixed relative to it).
    log_alpha : array_like, shape (n,)
        ln of each sighting's angular width (radians).
    prior_log, prior_var : float
        Mean and variance of the diameter prior's ln D.
    R : float
        Variance of one log-width row.
    iterations : int
        Relinearisations (an iterated EKF update of the prior by all rows).

    Returns
    -------
    s : ndarray, shape (3,)
        (l_x, l_y, ln D).
    P : ndarray, shape (3, 3)
        Its covariance.

    Notes
    -----
    1. Prior s0 = (xy, prior_log), P0 = diag(cov, prior_var): the bearings say nothing about D.
    2. Rows ln alpha_i = ln D - ln |l - t_i| + e_i (:func:`width_measurement`, the l and ln D columns),
       stacked; at the linearisation point s_k: r = z - h(s_k) - H (s0 - s_k), S = H P0 H^T + R I,
       K = P0 H^T S^-1, s_{k+1} = s0 + K r (Bell and Cathey 1993); P = (I - K H) P0 at the last point.
    3. Without sightings the result is the prior: a landmark enters with its point and the prior's ln D,
       uncorrelated.

    References
    ----------
    B. M. Bell, F. W. Cathey, "The iterated Kalman filter update as a Gauss-Newton method", IEEE TAC 38(2), 1993.
    """
    s0 = np.array([float(xy[0]), float(xy[1]), float(prior_log)])
    P0 = np.zeros((3, 3))
    P0[:2, :2] = np.asarray(cov, dtype=float)
    P0[2, 2] = float(prior_var)
    t = np.asarray(viewpoints, dtype=float).reshape(-1, 2)
    z = np.asarray(log_alpha, dtype=float).reshape(-1)
    if z.size == 0:
        return s0, P0
    s = s0.copy()
    for _ in range(max(int(iterations), 1)):
        rows = [width_measurement((ti[0], ti[1], 0.0), s[:2], s[2]) for ti in t]
        h = np.array([r[0] for r in rows])
        H = np.array([r[1][3:] for r in rows])                          # the l and ln D columns
        r = z - h - H @ (s0 - s)
        S = H @ P0 @ H.T + R * np.eye(len(z))
        K = P0 @ H.T @ np.linalg.inv(S)
        s_new = s0 + K @ r
        moved = float(np.max(np.abs(s_new - s)))
        s = s_new
        if moved < 1e-9:
            break
    rows = [width_measurement((ti[0], ti[1], 0.0), s[:2], s[2]) for ti in t]
    H = np.array([r[1][3:] for r in rows])
    K = P0 @ H.T @ np.linalg.inv(H @ P0 @ H.T + R * np.eye(len(z)))
    P = (np.eye(3) - K @ H) @ P0
    return s, 0.5 * (P + P.T)
