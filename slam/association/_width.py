"""A trunk's angular width as an association cue for bearing-only sightings.

A tree has one diameter D; seen from distance d it subtends about alpha = D / d. A landmark (or a candidate
track) with a position and a diameter estimate therefore predicts the angular width of its next sighting, and
the log-width residual ln alpha - ln(D / d) is one more row of the gate (``GateParams.width_sigma_log``). Two
trees near one ray, at different distances or of different thickness, are then seen under different widths
where their bearings alone cannot tell them apart.
"""

from __future__ import annotations

import math

import numpy as np

from slam._observations import Observation

__all__ = ["log_diameter", "log_diameter_samples", "width_row"]


def log_diameter_samples(xy, rays) -> np.ndarray:
    """ln D_i = ln alpha_i + ln |xy - t_i| of the sightings with an angular width.

    Parameters
    ----------
    xy : array_like, shape (2,)
        The point (in the frame of the rays' poses), metres.
    rays : list of Ray
        Sightings (``pose``, ``observation``); those without an ``angular_width`` are skipped.

    Returns
    -------
    ndarray, shape (n,)
        One log-diameter per sighting with a width (ln metres).
    """
    xy = np.asarray(xy, dtype=float)
    out = [math.log(r.observation.angular_width) + 0.5 * math.log(max(float(np.sum((xy - r.pose[:2]) ** 2)), 1e-12))
           for r in rays if r.observation.angular_width is not None]
    return np.asarray(out, dtype=float)


def log_diameter(samples, sigma_log: float):
    """A diameter estimate from its samples: (median of ln D_i, sigma_log^2 / n), None without samples."""
    s = np.asarray(samples, dtype=float)
    if s.size == 0:
        return None
    return float(np.median(s)), sigma_log ** 2 / s.size


def width_row(pose, xy, o: Observation, log_d, sigma_log: float):
    """The log-width row of a bearing-only sighting's gate.

    Parameters
    ----------
    pose : array_like, shape (3,)
        Robot pose.
    xy : array_like, shape (2,)
        Landmark position, metres.
    o : Observation
        The sighting (its ``angular_width``).
    log_d : tuple (float, float) or None
        The landmark's ln D and its variance (:func:`log_diameter`).
    sigma_log : float
        Standard deviation of one sighting's log-width error.

    Returns
    -------
    tuple or None
        (y, H_x (3,), H_l (2,), R): residual y = ln alpha - (ln D - ln d), its Jacobians (of -y's prediction
        ln D - ln d, with ln d = ln |l - t|) with respect to the pose and the landmark, and its variance
        R = sigma_log^2 + var(ln D). None without a width or a diameter.

    Notes
    -----
    A cylinder of diameter D at distance d is seen under 2 asin(D / 2d), about D / d (within 1 % for
    d > 3 D).
    """
    if log_d is None or o.angular_width is None:
        return None
    d = np.asarray(xy, dtype=float) - np.asarray(pose, dtype=float)[:2]
    q = max(float(d @ d), 1e-12)
    y = math.log(o.angular_width) - (log_d[0] - 0.5 * math.log(q))
    H_l = -d / q                                   # d (ln D - ln d) / d l
    H_x = np.array([d[0] / q, d[1] / q, 0.0])      # d (ln D - ln d) / d (x, y, theta)
    return y, H_x, H_l, sigma_log ** 2 + log_d[1]
