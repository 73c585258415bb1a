"""The camera file: round trip, validation, and the undistortion of base points."""

import math

import numpy as np
import pytest

from sim import PinholeCamera, read_camera_yaml, write_camera_yaml

ROS_FILE = """image_width: 640
image_height: 480
camera_name: front
camera_matrix:
  rows: 3
  cols: 3
  data: [500.0, 0.0, 320.5, 0.0, 502.0, 240.25, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.2, 0.05, 0.001, -0.0005, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [500.0, 0.0, 320.5, 0.0, 0.0, 502.0, 240.25, 0.0, 0.0, 0.0, 1.0, 0.0]
mount:
  height_m: 0.8
  pitch_deg: 4.0
"""


def test_ros_file_is_read(tmp_path):
    p = tmp_path / "cam.yaml"
    p.write_text(ROS_FILE)
    cam = read_camera_yaml(p)
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 500.0, 502.0, 320.5, 240.25)
    assert cam.height_m == 0.8 and cam.pitch_rad == pytest.approx(math.radians(4.0), abs=1e-15)
    assert cam.distortion_model == "plumb_bob" and cam.distortion == (-0.2, 0.05, 0.001, -0.0005, 0.0)


@pytest.mark.parametrize("model, coeffs", [("plumb_bob", ()), ("plumb_bob", (-0.2, 0.05, 1e-3, -5e-4, 1e-5)),
                                           ("rational_polynomial", (-0.1, 0.01, 0, 0, 0, 0.02, 0, 0)),
                                           ("equidistant", (0.1, -0.01, 0.002, 0.0))])
def test_write_then_read_gives_the_same_camera(tmp_path, model, coeffs):
    cam = PinholeCamera(320, 240, 230.9401076758503, 230.9401076758503, 159.5, 119.5, 1.0,
                        math.radians(5.0), distortion_model=model, distortion=coeffs)
    back = read_camera_yaml(write_camera_yaml(tmp_path / "c.yaml", cam))
    expected = cam if coeffs else PinholeCamera(320, 240, cam.fx, cam.fy, cam.cx, cam.cy, 1.0, cam.pitch_rad,
                                                distortion=(0.0,) * 5)
    assert back == expected, f"{back} != {expected}"


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace("image_width: 640\n", ""), r"cam\.yaml: image_width: missing"),
    (lambda t: t.replace("data: [500.0, 0.0, 320.5", "data: [-500.0, 0.0, 320.5"),
     r"camera_matrix fx: expected a positive focal length"),
    (lambda t: t.replace("  data: [500.0, 0.0, 320.5, 0.0, 502.0, 240.25, 0.0, 0.0, 1.0]",
                         "  data: [500.0, 0.0, 320.5, 0.0, 502.0, 240.25]"), r"camera_matrix: expected a 3x3 matrix"),
    (lambda t: t.replace("plumb_bob", "kannala"), r"distortion_model: expected one of"),
    (lambda t: t.replace("cols: 5", "cols: 4").replace("0.001, -0.0005, 0.0]", "0.001, -0.0005]"),
     r"distortion_coefficients: expected a 1x5 matrix"),
    (lambda t: t.replace("  pitch_deg: 4.0\n", ""), r"mount: expected exactly one of pitch_deg and pitch_rad"),
    (lambda t: t.replace("height_m: 0.8", "height_m: 0"), r"mount\.height_m: expected a positive height"),
    (lambda t: t.split("mount:")[0], r"mount: missing"),
])
def test_bad_camera_files_are_refused_naming_file_and_field(tmp_path, edit, match):
    p = tmp_path / "cam.yaml"
    p.write_text(edit(ROS_FILE))
    with pytest.raises(ValueError, match=match):
        read_camera_yaml(p)


def test_zero_distortion_keeps_the_pinhole_numbers_bit_identical():
    plain = PinholeCamera(320, 240, 230.9, 230.9, 159.5, 119.5, 1.0, 0.087)
    zeros = PinholeCamera(320, 240, 230.9, 230.9, 159.5, 119.5, 1.0, 0.087, distortion=(0.0,) * 5)
    uv = np.array([[10.0, 200.0], [159.5, 150.25], [300.3, 239.0]])
    assert np.array_equal(plain.pixel_bearing(uv), zeros.pixel_bearing(uv))
    assert np.array_equal(plain.ground_point(uv), zeros.ground_point(uv))
    P = np.array([[5.0, 1.0, 0.0], [8.0, -2.0, 0.3]])
    assert np.array_equal(plain.project_robot(P)[0], zeros.project_robot(P)[0])


@pytest.mark.parametrize("model, coeffs", [("plumb_bob", (-0.25, 0.07, 1e-3, -5e-4, 0.0)),
                                           ("equidistant", (0.1, -0.02, 0.003, 0.0))])
def test_distorted_base_points_give_the_true_bearing_and_range(model, coeffs):
    cam = PinholeCamera(640, 480, 500.0, 500.0, 320.0, 240.0, 1.0, math.radians(5.0),
                        distortion_model=model, distortion=coeffs)
    ideal = PinholeCamera(640, 480, 500.0, 500.0, 320.0, 240.0, 1.0, math.radians(5.0))
    ground = np.array([[6.0, 2.0, 0.0], [10.0, -3.0, 0.0], [4.0, 0.5, 0.0]])
    uv, _ = cam.project_robot(ground)
    uv0, _ = ideal.project_robot(ground)
    assert np.max(np.abs(uv - uv0)) > 2.0, "the distortion should move the pixels"
    bearing = np.arctan2(ground[:, 1], ground[:, 0])
    err_b = np.max(np.abs(cam.pixel_bearing(uv) - bearing))
    err_r = np.max(np.abs(cam.ground_point(uv) - ground[:, :2]))
    assert err_b < 1e-7 and err_r < 1e-5, f"bearing error {err_b} rad, ground error {err_r} m"


def test_a_mount_only_file_gives_its_mount_and_a_whole_one_none(tmp_path):
    from sim import read_camera_mount

    p = tmp_path / "mount.yaml"
    p.write_text("camera_name: front\nmount: {height_m: 0.8, pitch_deg: 4.0}\n")
    h, pitch = read_camera_mount(p)
    assert h == 0.8 and pitch == pytest.approx(math.radians(4.0), abs=1e-15), (h, pitch)
    (tmp_path / "cam.yaml").write_text(ROS_FILE)
    assert read_camera_mount(tmp_path / "cam.yaml") is None
    p.write_text("image_width: 640\nmount: {height_m: 0.8, pitch_deg: 4.0}\n")
    with pytest.raises(ValueError, match=r"mount\.yaml: camera_matrix: missing while the file has the calibration's "
                                         r"fields \['image_width'\]"):
        read_camera_mount(p)
    p.write_text("mount: {height_m: -1, pitch_deg: 4.0}\n")
    with pytest.raises(ValueError, match=r"mount\.height_m: expected a positive height"):
        read_camera_mount(p)
