import math

import numpy as np
import pytest

from scenes import load_scene
from sim import OdometryNoise, integrate_odometry, make_path, relative_motion, simulate_odometry, trajectory


def _wiggly_poses(n, seed=0):
    """A long drive with varying speed and turning."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(0.05, 0.4, n)
    w = rng.normal(0, 0.1, n)
    th = np.cumsum(w)
    xy = np.cumsum(np.column_stack([v * np.cos(th), v * np.sin(th)]), axis=0)
    return np.column_stack([xy, th])


def test_zero_noise_odometry_integrates_back_to_truth():
    P = _wiggly_poses(500)
    z = simulate_odometry(P, OdometryNoise(0, 0, 0, 0), np.random.default_rng(1))
    assert np.all(z[0] == 0)
    est = integrate_odometry(z, start=P[0])
    err = np.abs(est[:, :2] - P[:, :2]).max()
    assert err < 1e-9, err


def test_odometry_noise_statistics_match_config():
    P = _wiggly_poses(40000, seed=3)
    cfg = OdometryNoise(xy_sigma_per_sqrt_m=0.03, theta_sigma_per_sqrt_m=0.01, theta_sigma_per_sqrt_rad=0.04,
                        scale_error=0.02)
    z = simulate_odometry(P, cfg, np.random.default_rng(5))
    u = relative_motion(P)
    d = np.hypot(u[1:, 0], u[1:, 1])
    res = z[1:] - u[1:] * np.array([1.02, 1.02, 1.0])
    res[:, 2] = (res[:, 2] + np.pi) % (2 * np.pi) - np.pi
    # normalised by the configured sigma, every component is N(0, 1)
    sig_xy = 0.03 * np.sqrt(d)
    sig_th = np.sqrt(0.01 ** 2 * d + 0.04 ** 2 * np.abs(u[1:, 2]))
    for k, s in ((0, sig_xy), (1, sig_xy), (2, sig_th)):
        r = res[:, k] / s
        assert abs(r.mean()) < 0.03, (k, r.mean())
        assert abs(r.std() - 1.0) < 0.02, (k, r.std(), "expected 1")
    # variance grows linearly with distance: regress squared error on d
    slope = np.sum(res[:, 0] ** 2 * d) / np.sum(d ** 2)
    assert slope == pytest.approx(0.03 ** 2, rel=0.05), (slope, 0.03 ** 2)
    # the systematic scale error shows in the mean
    ratio = np.sum(z[1:, 0] * u[1:, 0]) / np.sum(u[1:, 0] ** 2)
    assert ratio == pytest.approx(1.02, abs=0.002), ratio


def test_odometry_is_seeded():
    P = _wiggly_poses(200)
    cfg = OdometryNoise()
    a = simulate_odometry(P, cfg, np.random.default_rng(11))
    b = simulate_odometry(P, cfg, np.random.default_rng(11))
    c = simulate_odometry(P, cfg, np.random.default_rng(12))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(TypeError, match="noise: expected an OdometryNoise"):
        simulate_odometry(P, {"xy": 1}, np.random.default_rng(0))


def test_path_is_sampled_at_constant_speed():
    tv = load_scene("park").traversal
    t, P = trajectory(tv)
    step = np.hypot(*np.diff(P[:, :2], axis=0).T)
    assert np.allclose(step, tv.speed_m_s * tv.frame_dt_s, rtol=0.02), (step.min(), step.max())
    assert np.allclose(np.diff(t), tv.frame_dt_s)
    # heading follows the path direction
    d = np.diff(P[:, :2], axis=0)
    hd = np.arctan2(d[:, 1], d[:, 0])
    diff = np.angle(np.exp(1j * (hd - P[:-1, 2])))
    assert np.abs(diff).max() < 0.05


def test_park_is_one_loop_and_forest_revisits():
    t, P = trajectory(load_scene("park").traversal)
    gap = math.hypot(*(P[-1, :2] - P[0, :2]))
    assert gap < 2.0, f"park should close one loop, end is {gap:.2f} m from the start"
    tf, F = trajectory(load_scene("forest").traversal)
    # some pair of frames far apart in time stands within 1.5 m and 30 degrees of each other
    D = np.hypot(F[:, None, 0] - F[None, :, 0], F[:, None, 1] - F[None, :, 1])
    A = np.abs(np.angle(np.exp(1j * (F[:, None, 2] - F[None, :, 2]))))
    idx = np.arange(len(F))
    far = np.abs(idx[:, None] - idx[None, :]) > 100
    assert np.any(far & (D < 1.5) & (A < math.radians(30))), "forest traversal never revisits a place"


def test_make_path_rejects_unknown_shape():
    with pytest.raises(ValueError, match="shape: expected 'loop', 'figure8' or 'stadium'"):
        make_path("spiral", (10, 10))


def test_builtin_paths_are_drivable():
    """No built-in path turns tighter than a 1.4 m radius (urban's street ends are half circles)."""
    from scenes import list_scenes

    for name in list_scenes():
        tv = load_scene(name).traversal
        path = make_path(tv.path, tv.size_m)
        P = path.at(np.linspace(0, path.length, 4000, endpoint=False))
        ds = path.length / 4000
        dth = np.abs(np.angle(np.exp(1j * np.diff(P[:, 2]))))
        radius = ds / max(dth.max(), 1e-12)
        assert radius >= 1.4, f"{name}: tightest turn radius {radius:.2f} m"
