import math

import numpy as np
import pytest

from sim import PinholeCamera, robot_to_world, world_to_robot


def make_cam(pitch=0.1):
    return PinholeCamera.from_fovy(640, 480, 60.0, height_m=1.2, pitch_rad=pitch)


def test_from_fovy_intrinsics():
    cam = make_cam()
    f = 240 / math.tan(math.radians(30))
    assert cam.fx == pytest.approx(f) and cam.fy == pytest.approx(f)
    assert (cam.cx, cam.cy) == (319.5, 239.5)


def test_project_then_ray_round_trip():
    rng = np.random.default_rng(0)
    cam = make_cam()
    P = np.column_stack([rng.uniform(2, 20, 50), rng.uniform(-5, 5, 50), rng.uniform(0, 3, 50)])
    uv, Z = cam.project_robot(P)
    assert np.all(Z > 0)
    d = cam.pixel_rays(uv)
    v = P - cam.t_robot_cam
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    err = np.abs(d - v).max()
    assert err < 1e-9, f"ray mismatch {err}"


def test_bearing_and_ground_point():
    cam = make_cam(pitch=0.2)
    base = np.array([[6.0, 2.0, 0.0]])
    uv, _ = cam.project_robot(base)
    b = cam.pixel_bearing(uv)[0]
    assert b == pytest.approx(math.atan2(2.0, 6.0), abs=1e-12), (b, math.atan2(2, 6))
    g = cam.ground_point(uv)[0]
    np.testing.assert_allclose(g, [6.0, 2.0], atol=1e-9)


def test_horizon_gives_nan_and_principal_point_on_axis():
    cam = make_cam(pitch=0.0)
    assert np.isnan(cam.ground_point([[320, 100]])).all()
    uv, _ = cam.project_robot([[10.0, 0.0, 1.2]])
    np.testing.assert_allclose(uv[0], [cam.cx, cam.cy], atol=1e-9)


def test_world_robot_frames_are_inverse():
    pose = (3.0, -1.0, 0.7)
    p = np.array([[1.0, 2.0], [-4.0, 0.5]])
    np.testing.assert_allclose(robot_to_world(world_to_robot(p, pose), pose), p, atol=1e-12)


def test_bad_camera_values_are_refused():
    with pytest.raises(ValueError, match="fx"):
        PinholeCamera(640, 480, -1.0, 500.0, 320, 240)
    with pytest.raises(ValueError, match="fovy_deg"):
        PinholeCamera.from_fovy(640, 480, 0.0)
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        make_cam().pixel_bearing([1.0, 2.0, 3.0])
