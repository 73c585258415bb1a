"""A 2-D world without images: random forests, a loop trajectory, noisy odometry and bearings (optionally with
each trunk's angular width).

Used by the tests and the Monte Carlo benchmark to exercise the back ends without rendering.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from slam._observations import Observation

__all__ = ["World2DParams", "World2D", "random_forest", "circular_loop", "simulate_world", "run_world"]


@dataclass(frozen=True)
class World2DParams:
    """The 2-D Monte Carlo world (benchmarks/bench_montecarlo.py).

    Parameters
    ----------
    n_trees : int
        Trees in the forest.
    size_m : float
        Side of the square forest centred on the origin, metres.
    min_separation_m : float
        Smallest distance between two trees, metres.
    loop_length_m : float
        Circumference of the circular loop, metres.
    n_steps : int
        Odometry steps around the loop.
    fov_deg : float
        Horizontal field of view of the forward camera, degrees.
    max_range_m : float
        Trees farther than this are not detected, metres.
    min_range_m : float
        Trees closer than this are not detected (out of the image), metres.
    odometry_translation_fraction : float
        Standard deviation of dx and dy per metre travelled.
    odometry_rotation_deg_per_m : float
        Standard deviation of dtheta per metre, degrees per metre.
    bearing_sigma_deg : float
        Bearing noise, degrees.
    p_miss : float
        Probability that a visible tree is not detected.
    spurious_fraction : float
        Spurious detections per frame ~ Poisson(spurious_fraction * true detections), uniform in the FOV.
    trunk_radius_m : tuple of float, optional
        (low, high): each tree gets a trunk radius R uniform in it, metres, and each sighting an
        ``angular_width`` 2 asin(R / d) exp(e) at distance d. None (default): no radii, no widths.
    width_sigma_log : float
        Standard deviation of the log-width error e of one sighting (natural log).
    width_rho : float
        Correlation of a tree's log-width errors between consecutive steps (AR(1): rho^gap over a gap of
        steps), in [0, 1).
    false_alarm_width_px : tuple of float
        (low, high): a spurious detection's width, uniform in pixels of an ``image_width_px`` wide image with
        the field of view ``fov_deg``.
    image_width_px : int
        Width of that image, pixels.

    Notes
    -----
    The radii and the width errors come from their own random stream (``numpy.random.default_rng((seed,
    2))``): a world with widths has the same forest, odometry, bearings, misses and false alarms as the
    same seed without.
    """

    n_trees: int = 50
    size_m: float = 60.0
    min_separation_m: float = 2.0
    loop_length_m: float = 120.0
    n_steps: int = 400
    fov_deg: float = 60.0
    max_range_m: float = 20.0
    min_range_m: float = 0.5
    odometry_translation_fraction: float = 0.02
    odometry_rotation_deg_per_m: float = 1.0
    bearing_sigma_deg: float = 0.5
    p_miss: float = 0.1
    spurious_fraction: float = 0.2
    trunk_radius_m: tuple | None = None
    width_sigma_log: float = 0.19
    width_rho: float = 0.62
    false_alarm_width_px: tuple = (4.0, 40.0)
    image_width_px: int = 640

    def __post_init__(self):
        r = self.trunk_radius_m
        if r is not None and not (len(r) == 2 and all(isinstance(v, (int, float)) and math.isfinite(v) for v in r)
                                  and 0 < r[0] <= r[1]):
            raise ValueError(f"World2DParams.trunk_radius_m: expected None or (low, high) with 0 < low <= high "
                             f"metres, got {r!r}")
        if not (math.isfinite(self.width_sigma_log) and self.width_sigma_log >= 0):
            raise ValueError(f"World2DParams.width_sigma_log: expected a finite sigma >= 0, got "
                             f"{self.width_sigma_log!r}")
        if not 0 <= self.width_rho < 1:
            raise ValueError(f"World2DParams.width_rho: expected a correlation in [0, 1), got {self.width_rho!r}")
        fa = self.false_alarm_width_px
        if not (len(fa) == 2 and 0 < fa[0] <= fa[1]):
            raise ValueError(f"World2DParams.false_alarm_width_px: expected (low, high) with 0 < low <= high "
                             f"pixels, got {fa!r}")


@dataclass
class World2D:
    """One simulated run.

    Attributes
    ----------
    trees : (T, 2) true tree positions; poses : (N+1, 3) true poses; odometry : (N, 3) noisy odometry;
    true_odometry : (N, 3); frames : list (N+1) of lists of Observation with the true ``landmark_id``
    (None for a spurious detection); params : World2DParams; radii : (T,) trunk radii, metres, or None
    (no widths).
    """

    trees: np.ndarray
    poses: np.ndarray
    odometry: np.ndarray
    true_odometry: np.ndarray
    frames: list
    params: World2DParams
    radii: np.ndarray | None = None

    def observations(self, k: int, known: bool, keep_spurious: bool = True) -> list:
        """Frame k's observations: with ids (``known``) or anonymous; spurious ones optional."""
        out = []
        for o in self.frames[k]:
            if o.landmark_id is None and not keep_spurious:
                continue
            out.append(o if known else replace(o, landmark_id=None))
        return out


def random_forest(n_trees, size_m, rng, min_separation_m=2.0) -> np.ndarray:
    """Uniform random trees in [-size/2, size/2]^2, at least ``min_separation_m`` apart (rejection)."""
    pts = []
    tries = 0
    while len(pts) < n_trees:
        p = rng.uniform(-size_m / 2, size_m / 2, 2)
        tries += 1
        if tries > 100000:
            raise ValueError(f"random_forest: cannot place {n_trees} trees {min_separation_m} m apart in "
                             f"{size_m} m square")
        if all(np.hypot(*(p - q)) >= min_separation_m for q in pts):
            pts.append(p)
    return np.array(pts)


def circular_loop(loop_length_m, n_steps) -> np.ndarray:
    """Poses (n_steps + 1, 3) once around a counter-clockwise circle centred on the origin."""
    radius = loop_length_m / (2 * math.pi)
    a = np.linspace(0, 2 * math.pi, n_steps + 1) - math.pi / 2
    th = a + math.pi / 2
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.arctan2(np.sin(th), np.cos(th))])


def _between(p, q):
    c, s = math.cos(p[2]), math.sin(p[2])
    d = q[:2] - p[:2]
    dth = math.atan2(math.sin(q[2] - p[2]), math.cos(q[2] - p[2]))
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], dth])


def simulate_world(seed: int, params: World2DParams = World2DParams(), trees=None, poses=None) -> World2D:
    """Simulate one run: forest, loop, noisy odometry, bearings with misses and spurious detections."""
    rng = np.random.default_rng(seed)
    if trees is None:
        trees = random_forest(params.n_trees, params.size_m, rng, params.min_separation_m)
    if poses is None:
        poses = circular_loop(params.loop_length_m, params.n_steps)
    trees = np.asarray(trees, dtype=float)
    poses = np.asarray(poses, dtype=float)
    n = len(poses) - 1
    true_odo = np.array([_between(poses[k], poses[k + 1]) for k in range(n)])
    d = np.hypot(true_odo[:, 0], true_odo[:, 1])
    s_xy = params.odometry_translation_fraction * d
    s_th = math.radians(params.odometry_rotation_deg_per_m) * d
    odo = true_odo + np.column_stack([rng.normal(0, 1, n) * s_xy, rng.normal(0, 1, n) * s_xy,
                                      rng.normal(0, 1, n) * s_th])
    sb = math.radians(params.bearing_sigma_deg)
    half = math.radians(params.fov_deg) / 2
    widths = _Widths(seed, params, len(trees))
    frames = []
    for k in range(n + 1):
        x, y, th = poses[k]
        dx, dy = trees[:, 0] - x, trees[:, 1] - y
        r = np.hypot(dx, dy)
        b = np.arctan2(np.sin(np.arctan2(dy, dx) - th), np.cos(np.arctan2(dy, dx) - th))
        vis = np.flatnonzero((np.abs(b) <= half) & (r <= params.max_range_m) & (r >= params.min_range_m))
        obs = []
        for j in vis:
            if rng.random() < params.p_miss:
                continue
            obs.append(Observation(float(b[j] + rng.normal(0, sb)), sb, landmark_id=int(j),
                                   angular_width=widths.tree(k, int(j), float(r[j]))))
        n_sp = rng.poisson(params.spurious_fraction * len(obs)) if obs else 0
        for _ in range(n_sp):
            obs.append(Observation(float(rng.uniform(-half, half)), sb, angular_width=widths.false_alarm()))
        order = rng.permutation(len(obs))
        frames.append([obs[i] for i in order])
    return World2D(trees, poses, odo, true_odo, frames, params, widths.radii)


class _Widths:
    """Trunk radii and each sighting's angular width (``World2DParams.trunk_radius_m``).

    Notes
    -----
    1. Radii uniform in ``trunk_radius_m`` (``numpy.random.default_rng((seed, 2))``).
    2. A tree's log-width error follows an AR(1) over the steps it is seen at: e_k = rho^g e_prev +
       sqrt(1 - rho^(2 g)) sigma n_k after a gap of g steps, e_first = sigma n (``width_sigma_log``,
       ``width_rho``); its width is 2 asin(R / d) exp(e_k) at its true distance d.
    3. A spurious detection's width is uniform in ``false_alarm_width_px`` over the focal length
       (``image_width_px`` / 2) / tan(``fov_deg`` / 2).
    Without ``trunk_radius_m`` every width is None and no number is drawn.
    """

    def __init__(self, seed, params: World2DParams, n_trees: int):
        self.params = params
        self.on = params.trunk_radius_m is not None
        self.radii = None
        if not self.on:
            return
        self.rng = np.random.default_rng((seed, 2))
        self.radii = self.rng.uniform(*params.trunk_radius_m, n_trees)
        self.f_px = (params.image_width_px / 2.0) / math.tan(math.radians(params.fov_deg) / 2.0)
        self.state: dict[int, tuple] = {}            # tree -> (step last seen, its error then)

    def tree(self, k: int, j: int, d: float):
        """Width of tree ``j`` seen at step ``k`` from distance ``d``, radians (None without widths)."""
        if not self.on:
            return None
        s, prev = self.params.width_sigma_log, self.state.get(j)
        if prev is None:
            e = s * self.rng.normal()
        else:
            a = self.params.width_rho ** (k - prev[0])
            e = a * prev[1] + math.sqrt(1.0 - a * a) * s * self.rng.normal()
        self.state[j] = (k, e)
        return min(2.0 * math.asin(min(self.radii[j] / d, 1.0)) * math.exp(e), 3.0)

    def false_alarm(self):
        """Width of a spurious detection, radians (None without widths)."""
        return float(self.rng.uniform(*self.params.false_alarm_width_px)) / self.f_px if self.on else None


def run_world(world: World2D, backend: str, association: str = "known", keep_spurious=None, params=None,
              finalize: bool = True):
    """Stream a simulated world through a back end; return the back end.

    Parameters
    ----------
    world : World2D
    backend : str
        "ekf" or "gtsam".
    association : str
        "known" (observations carry the true ids; spurious ones dropped unless ``keep_spurious``) or
        "auto" (ids hidden).
    keep_spurious : bool, optional
        Default: False in known mode, True in auto mode.
    params : SlamParams, optional
        Default: :meth:`SlamParams.bearing_only` with this association mode, the world's sensor range and its
        first pose.
    finalize : bool
        Call ``finalize()`` at the end.
    """
    from slam.association import AssociationParams
    from slam._backend import make_backend
    from slam._params import SlamParams
    known = association == "known"
    if keep_spurious is None:
        keep_spurious = not known
    if params is None:
        params = SlamParams.bearing_only(AssociationParams(mode=association, max_range_m=world.params.max_range_m),
                                         initial_pose=tuple(world.poses[0]))
    b = make_backend(backend, params)
    b.update(world.observations(0, known, keep_spurious))
    for k, u in enumerate(world.odometry):
        b.predict(u)
        b.update(world.observations(k + 1, known, keep_spurious))
    if finalize:
        b.finalize()
    return b
