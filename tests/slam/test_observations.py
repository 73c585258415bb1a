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
        assert abs(o.range - math.hypot(p[0], p[1])) < 1e-6, (o.range, math.hypot(p[0], p[1]))
        assert o.sigma_range > o.range * o.sigma_bearing       # range is the weaker measurement
    assert obs[1].sigma_range > 2 * obs[0].sigma_range, (obs[0].sigma_range, obs[1].sigma_range)


def test_bad_inputs_raise():
    cam = _camera()
    with pytest.raises(ValueError, match="bases_uv: expected finite pixel coordinates"):
        observations_from_pixels([[np.nan, 3.0]], cam)
    with pytest.raises(ValueError, match=r"bases_uv: expected an array of shape \(N, 2\).*got shape \(3, 3\)"):
        observations_from_pixels(np.zeros((3, 3)), cam)
    with pytest.raises(TypeError, match="camera: expected an object with a pixel_bearing"):
        observations_from_pixels([[1.0, 2.0]], object())
    with pytest.raises(ValueError, match="Observation.bearing: expected a finite angle"):
        Observation(float("inf"), 0.01)
    with pytest.raises(ValueError, match="Observation.sigma_bearing: expected a positive finite"):
        Observation(0.1, float("nan"))
    with pytest.raises(ValueError, match="Observation.sigma_range: a range needs a positive finite sigma"):
        Observation(0.1, 0.01, range=5.0)
    with pytest.raises(ValueError, match="Observation.range: expected a positive finite distance"):
        Observation(0.1, 0.01, range=float("nan"), sigma_range=1.0)


def _u_at_bearing(cam, v, b):
    """The column of row v whose pixel bearing is b (bisection; bearing falls as u grows)."""
    lo, hi = 0.0, cam.width - 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if cam.pixel_bearing([[mid, v]])[0] > b:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def test_range_to_axis_adds_the_radius_of_a_cylinder_seen_at_its_foot():
    cam = _camera()
    axis, R = np.array([12.0, 1.5]), 0.3
    d = float(np.hypot(*axis))
    foot = axis * (d - R) / d                                   # nearest point of the foot, on the line of sight
    uv, _ = cam.project_robot(np.array([[foot[0], foot[1], 0.0]]))
    b, half = math.atan2(axis[1], axis[0]), math.asin(R / d)    # tangents from the robot origin
    v = float(uv[0, 1])
    width = _u_at_bearing(cam, v, b - half) - _u_at_bearing(cam, v, b + half)
    p = ObservationParams(use_range=True, range_to_axis=True)
    o_axis = observations_from_pixels(uv, cam, p, widths_px=[width])[0]
    o_foot = observations_from_pixels(uv, cam, ObservationParams(use_range=True), widths_px=[width])[0]
    o_none = observations_from_pixels(uv, cam, p)[0]            # no widths: nothing to correct with
    assert abs(o_foot.range - (d - R)) < 1e-3, (o_foot.range, d - R)
    assert abs(o_axis.range - d) < 0.01, (o_axis.range, d)
    assert o_none.range == pytest.approx(o_foot.range), (o_none.range, o_foot.range)
    assert abs(o_axis.bearing - b) < 1e-6, (o_axis.bearing, b)
    o_nan = observations_from_pixels(uv, cam, p, widths_px=[float("nan")])[0]
    assert o_nan.range == pytest.approx(o_foot.range), (o_nan.range, o_foot.range)
    with pytest.raises(ValueError, match="widths_px: expected one width per base"):
        observations_from_pixels(uv, cam, p, widths_px=[1.0, 2.0])
    with pytest.raises(ValueError, match="widths_px: expected widths >= 0"):
        observations_from_pixels(uv, cam, p, widths_px=[-1.0])


def test_separate_u_and_v_sigmas_match_monte_carlo():
    cam = _camera()
    uv = np.array([[480.0, 330.0]])
    s_u, s_v = 0.7, 3.0
    o = observations_from_pixels(uv, cam, ObservationParams(pixel_sigma_px=s_u, pixel_sigma_v_px=s_v,
                                                            use_range=True, range_sigma_fraction=0.0,
                                                            min_range_sigma_m=1e-3))[0]
    rng = np.random.default_rng(1)
    samples = uv + rng.normal(0, 1, (40000, 2)) * [s_u, s_v]
    mc_b = np.std(cam.pixel_bearing(samples))
    mc_r = np.std(np.linalg.norm(cam.ground_point(samples), axis=1))
    assert abs(o.sigma_bearing - mc_b) / mc_b < 0.03, (o.sigma_bearing, mc_b)
    assert abs(o.sigma_range - mc_r) / mc_r < 0.05, (o.sigma_range, mc_r)
    iso = observations_from_pixels(uv, cam, ObservationParams(pixel_sigma_px=s_u, use_range=True,
                                                              range_sigma_fraction=0.0,
                                                              min_range_sigma_m=1e-3))[0]
    assert iso.sigma_range < o.sigma_range, (iso.sigma_range, o.sigma_range)
    with pytest.raises(ValueError, match="ObservationParams.pixel_sigma_v_px: expected a positive finite"):
        ObservationParams(pixel_sigma_v_px=0.0)


def test_range_to_axis_ignores_a_width_too_wide_for_one_trunk():
    cam = _camera()
    uv, _ = cam.project_robot(np.array([[10.0, 0.0, 0.0]]))
    p = ObservationParams(use_range=True, range_to_axis=True, max_radius_m=0.4)
    foot = observations_from_pixels(uv, cam, ObservationParams(use_range=True))[0].range
    wide = observations_from_pixels(uv, cam, p, widths_px=[150.0])[0].range     # R ~ 1.5 m: two trunks
    thin = observations_from_pixels(uv, cam, p, widths_px=[20.0])[0].range      # R ~ 0.2 m
    assert wide == pytest.approx(foot), (wide, foot)
    assert 0.1 < thin - foot < 0.4, (thin, foot)
