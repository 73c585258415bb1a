import math

import numpy as np
import pytest

from sim import PinholeCamera
from slam import Observation, ObservationParams, observations_from_pixels


def _camera():
    return PinholeCamera.from_fovy(640, 480, 60.0, height_m=1.0, pitch_rad=math.radians(5))


def test_bearing_matches_geometry_and_sign_convention():
    cam = _camera()
    pts = np.array([[6.0, 2.0, 0.0], [8.0, -3.0, 0.0], [10.0, 0.0, 0.0]])     # robot frame, on the ground
    uv, _ = cam.project_robot(pts)
    obs = observations_from_pixels(uv, cam)
    got = np.array([o.bearing for o in obs])
    want = np.arctan2(pts[:, 1], pts[:, 0])
    assert np.allclose(got, want, atol=1e-9), (got, want)
    assert got[0] > 0 > got[1]                                 # left positive
    assert all(o.range is None for o in obs)                   # bearing-only by default


def test_bearing_sigma_matches_monte_carlo_of_pixel_noise():
    cam = _camera()
    uv = np.array([[500.0, 300.0]])
    sigma_px = 2.0
    o = observations_from_pixels(uv, cam, ObservationParams(pixel_sigma_px=sigma_px))[0]
    rng = np.random.default_rng(0)
    samples = uv + rng.normal(0, sigma_px, (20000, 2))
    mc = np.std(cam.pixel_bearing(samples))
    assert abs(o.sigma_bearing - mc) / mc < 0.03, (o.sigma_bearing, mc)


def test_range_from_ground_and_its_sigma_grows_with_range():
    cam = _camera()
    pts = np.array([[4.0, 0.5, 0.0], [15.0, 0.5, 0.0]])
    uv, _ = cam.project_robot(pts)
    obs = observations_from_pixels(uv, cam, ObservationParams(use_range=True, pixel_sigma_px=1.0))
    for o, p in zip(obs, pts):
        assert abs(o.range - math.hypot(p[0], p[1])) < 1e-6, (o.range, p)
        assert o.sigma_range > o.range * o.sigma_bearing       # range is the weaker measurement
    assert obs[1].sigma_range > 2 * obs[0].sigma_range, (obs[0].sigma_range, obs[1].sigma_range)


def test_bad_inputs_raise():
    cam = _camera()
    with pytest.raises(ValueError, match="bases_uv"):
        observations_from_pixels([[np.nan, 3.0]], cam)
    with pytest.raises(ValueError, match="shape"):
        observations_from_pixels(np.zeros((3, 3)), cam)
    with pytest.raises(TypeError, match="camera"):
        observations_from_pixels([[1.0, 2.0]], object())
    with pytest.raises(ValueError, match="bearing"):
        Observation(float("inf"), 0.01)
    with pytest.raises(ValueError, match="sigma_bearing"):
        Observation(0.1, float("nan"))
    with pytest.raises(ValueError, match="sigma_range"):
        Observation(0.1, 0.01, range=5.0)
    with pytest.raises(ValueError, match="range"):
        Observation(0.1, 0.01, range=float("nan"), sigma_range=1.0)
