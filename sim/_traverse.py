"""The robot's traversal (closed paths sampled by arc length) and its noisy wheel odometry."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = ["Path2D", "make_path", "trajectory", "relative_motion", "OdometryNoise", "simulate_odometry",
           "integrate_odometry", "wrap_angle"]


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


@dataclass(frozen=True)
class Path2D:
    """A closed path as a dense polyline ``xy`` (M, 2) with cumulative arc length ``s`` (M,)."""

    xy: np.ndarray
    s: np.ndarray

    @property
    def length(self) -> float:
        """Length of one lap, metres."""
        return float(self.s[-1])

    def at(self, s) -> np.ndarray:
        """Poses (N, 3) (x, y, heading along the path) at arc lengths ``s`` (wrapped to one lap)."""
        s = np.mod(np.asarray(s, dtype=float), self.length)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        eps = 1e-3
        x2 = np.interp(np.mod(s + eps, self.length), self.s, self.xy[:, 0])
        y2 = np.interp(np.mod(s + eps, self.length), self.s, self.xy[:, 1])
        x1 = np.interp(np.mod(s - eps, self.length), self.s, self.xy[:, 0])
        y1 = np.interp(np.mod(s - eps, self.length), self.s, self.xy[:, 1])
        th = np.arctan2(y2 - y1, x2 - x1)
        return np.column_stack([x, y, th])

    @cached_property
    def _kdtree(self):
        from scipy.spatial import cKDTree

        return cKDTree(self.xy)

    def distance_to(self, pts) -> np.ndarray:
        """Distance (N,) from points (N, 2) to the polyline (to its dense vertices)."""
        d, _ = self._kdtree.query(np.asarray(pts, dtype=float).reshape(-1, 2))
        return d


def make_path(shape: str, size_xy, clockwise: bool = False, n: int = 20000) -> Path2D:
    """A closed path centred on the origin.

    Parameters
    ----------
    shape : str
        ``loop``: the ellipse x = a cos t, y = b sin t; ``figure8``: the lemniscate of Gerono
        x = a sin t, y = b sin 2t, which crosses itself at the origin; ``stadium``: two straights
        joined by half circles of radius b (a street driven down and back, turning at the ends with
        a radius the robot can drive, unlike a flat ellipse).
    size_xy : (float, float)
        Full extent (2a, 2b) in metres.
    clockwise : bool
        Drive the other way round.
    """
    a, b = float(size_xy[0]) / 2.0, float(size_xy[1]) / 2.0
    t = np.linspace(0.0, 2.0 * np.pi, n + 1)
    if shape == "loop":
        xy = np.column_stack([a * np.cos(t), b * np.sin(t)])
    elif shape == "figure8":
        xy = np.column_stack([a * np.sin(t), b * np.sin(2.0 * t)])
    elif shape == "stadium":
        if a < b:
            raise ValueError(f"size_xy: a stadium needs x extent >= y extent, got {size_xy}")
        c = a - b
        L = 4 * c + 2 * np.pi * b
        s = np.linspace(0.0, L, n + 1)
        arcs = [(0.0, np.pi / 2, c), (np.pi / 2, 3 * np.pi / 2, -c), (3 * np.pi / 2, 2 * np.pi, c)]
        qa = b * np.pi / 2                                          # quarter-circle length
        bounds = np.cumsum([0, qa, 2 * c, 2 * qa, 2 * c, qa])
        xy = np.zeros((len(s), 2))
        for k, (s0, s1) in enumerate(zip(bounds[:-1], bounds[1:])):
            m = (s >= s0) & (s <= s1)
            u = s[m] - s0
            if k == 0:
                phi = u / b
                xy[m] = np.column_stack([c + b * np.cos(phi), b * np.sin(phi)])
            elif k == 1:
                xy[m] = np.column_stack([c - u, np.full(m.sum(), b)])
            elif k == 2:
                phi = np.pi / 2 + u / b
                xy[m] = np.column_stack([-c + b * np.cos(phi), b * np.sin(phi)])
            elif k == 3:
                xy[m] = np.column_stack([-c + u, np.full(m.sum(), -b)])
            else:
                phi = 3 * np.pi / 2 + u / b
                xy[m] = np.column_stack([c + b * np.cos(phi), b * np.sin(phi)])
    else:
        raise ValueError(f"shape: expected 'loop', 'figure8' or 'stadium', got {shape!r}")
    if clockwise:
        xy = xy[::-1]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    return Path2D(xy, s)


def trajectory(traversal, path: Path2D | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Times (N,) and true poses (N, 3) of the frames of a ``TraversalSpec``.

    Frame k is at t_k = k dt and arc length s_k = start_phase L + v t_k (wrapping around the lap).
    """
    if path is None:
        path = make_path(traversal.path, traversal.size_m, traversal.clockwise)
    k = np.arange(int(traversal.frames))
    t = k * float(traversal.frame_dt_s)
    s = traversal.start_phase * path.length + traversal.speed_m_s * t
    return t, path.at(s)


def relative_motion(poses) -> np.ndarray:
    """True motion (N, 3) from pose k-1 to pose k in the robot frame of k-1; row 0 is zeros."""
    p = np.asarray(poses, dtype=float)
    out = np.zeros_like(p)
    if len(p) > 1:
        d = p[1:, :2] - p[:-1, :2]
        c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
        out[1:, 0] = c * d[:, 0] + s * d[:, 1]          # R(theta)^T (p_k - p_{k-1})
        out[1:, 1] = -s * d[:, 0] + c * d[:, 1]
        out[1:, 2] = wrap_angle(p[1:, 2] - p[:-1, 2])
    return out


@dataclass(frozen=True)
class OdometryNoise:
    """Odometry noise model: variances grow linearly with the distance (and angle) of each step.

    Parameters
    ----------
    xy_sigma_per_sqrt_m : float
        m / sqrt(m): per step, e_x, e_y ~ N(0, xy_sigma_per_sqrt_m^2 * d).
    theta_sigma_per_sqrt_m : float
        rad / sqrt(m): heading variance per metre.
    theta_sigma_per_sqrt_rad : float
        rad / sqrt(rad): heading variance per radian turned.
    scale_error : float
        Systematic: dx, dy read (1 + scale_error) times the truth.
    """

    xy_sigma_per_sqrt_m: float = 0.02
    theta_sigma_per_sqrt_m: float = 0.005
    theta_sigma_per_sqrt_rad: float = 0.02
    scale_error: float = 0.0

    @classmethod
    def from_spec(cls, odo) -> "OdometryNoise":
        """From an ``OdometrySpec`` (same field names)."""
        return cls(odo.xy_sigma_per_sqrt_m, odo.theta_sigma_per_sqrt_m, odo.theta_sigma_per_sqrt_rad,
                   odo.scale_error)

    def to_dict(self) -> dict:
        """``run.json``'s ``odometry_noise`` object (with the model written out)."""
        return {"model": "per step: e_xy ~ N(0, xy_sigma_per_sqrt_m^2 d), e_theta ~ N(0, "
                         "theta_sigma_per_sqrt_m^2 d + theta_sigma_per_sqrt_rad^2 |dtheta|), "
                         "d = step length; dx, dy scaled by (1 + scale_error)",
                "xy_sigma_per_sqrt_m": self.xy_sigma_per_sqrt_m,
                "theta_sigma_per_sqrt_m": self.theta_sigma_per_sqrt_m,
                "theta_sigma_per_sqrt_rad": self.theta_sigma_per_sqrt_rad,
                "scale_error": self.scale_error}

    def step_sigmas(self, motion) -> np.ndarray:
        """Standard deviations (N, 3) of the noise on each relative motion (N, 3)."""
        m = np.asarray(motion, dtype=float).reshape(-1, 3)
        d = np.hypot(m[:, 0], m[:, 1])
        sxy = self.xy_sigma_per_sqrt_m * np.sqrt(d)
        sth = np.sqrt(self.theta_sigma_per_sqrt_m ** 2 * d + self.theta_sigma_per_sqrt_rad ** 2 * np.abs(m[:, 2]))
        return np.column_stack([sxy, sxy, sth])


def simulate_odometry(poses, noise: OdometryNoise, rng: np.random.Generator) -> np.ndarray:
    """Noisy odometry (N, 3) from true poses (N, 3): rows as ``odometry.csv`` (frame 0 all zeros).

    Notes
    -----
    1. True step u_k = relative_motion(poses)[k] (robot frame of k-1).
    2. z_k = ((1 + scale) dx + e_x, (1 + scale) dy + e_y, dtheta + e_theta), e ~ N(0, diag(sigma_k^2))
       with sigma_k from :meth:`OdometryNoise.step_sigmas`; one normal draw per component per frame
       (so the stream is reproducible from the seed whatever the noise values).
    """
    if not isinstance(noise, OdometryNoise):
        raise TypeError(f"noise: expected an OdometryNoise, got {type(noise).__name__}")
    u = relative_motion(poses)
    e = rng.standard_normal(u.shape) * noise.step_sigmas(u)
    z = u.copy()
    z[:, :2] *= 1.0 + noise.scale_error
    z += e
    z[0] = 0.0
    z[:, 2] = wrap_angle(z[:, 2])
    return z


def integrate_odometry(odometry, start=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Dead-reckoned poses (N, 3) from odometry rows (N, 3), starting at ``start``."""
    z = np.asarray(odometry, dtype=float)
    out = np.zeros_like(z)
    x, y, th = (float(v) for v in start)
    for k in range(len(z)):
        if k > 0:
            c, s = math.cos(th), math.sin(th)
            x, y, th = x + c * z[k, 0] - s * z[k, 1], y + s * z[k, 0] + c * z[k, 1], th + z[k, 2]
        out[k] = (x, y, th)
    out[:, 2] = wrap_angle(out[:, 2])
    return out
