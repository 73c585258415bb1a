"""Measurement model of a trunk sighting: predicted bearing (and range), its Jacobians, residuals, chi-square
quantiles."""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.stats import chi2

from slam._observations import Observation

__all__ = ["chi2_ppf", "predict_observation", "wrap_angle"]


@functools.lru_cache(maxsize=None)
def chi2_ppf(probability: float, dof: int) -> float:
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


def z_and_R(obs: Observation, use_range: bool):
    """Measurement vector z = [bearing, (range)] of a sighting and its noise covariance R (diagonal)."""
    if use_range:
        return (np.array([obs.bearing, obs.range]),
                np.diag([obs.sigma_bearing ** 2, obs.sigma_range ** 2]))
    return np.array([obs.bearing]), np.array([[obs.sigma_bearing ** 2]])


def residual(z, zhat):
    """Innovation y = z - zhat with the bearing row wrapped to (-pi, pi]."""
    y = z - zhat
    y[0] = math.atan2(math.sin(y[0]), math.cos(y[0]))      # bearing residual wrapped to (-pi, pi]
    return y
