"""ROS bags: a simulator run exported as a bag (ROS 2 sqlite3 and MCAP, ROS 1) gives the run directory's
detections and ATE; small bags written here exercise the reader's checks before any work."""

import json
import math

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.typesys import Stores, get_typestore  # noqa: E402

from sim import PinholeCamera, write_camera_yaml  # noqa: E402
from trunkslam._bag import bag_info, read_bag  # noqa: E402
from trunkslam._bag_export import _Messages, export_bag  # noqa: E402
from trunkslam._closed_loop import LoopParams, closed_loop  # noqa: E402
from trunkslam.cli import main  # noqa: E402


def _noise_args(run):
    return ["--odometry-noise", *(str(run.odometry_noise[k]) for k in
                                  ("xy_sigma_per_sqrt_m", "theta_sigma_per_sqrt_m", "theta_sigma_per_sqrt_rad"))]


def test_exported_bags_give_the_run_directory_detections_and_ate(small_run, tmp_path):
    ref = closed_loop(small_run, LoopParams(), tmp_path / "ref", progress=False)
    n_det = sum(len(d.bases) for d in ref.detections)
    assert n_det > 20, f"too few detections to compare ({n_det})"
    for fmt, images, name in (("ros2", "raw", "sqlite"), ("ros2-mcap", "png", "mcap"), ("ros1", "raw", "r1.bag")):
        bag = tmp_path / name
        assert main(["export-bag", str(small_run.path), str(bag), "--format", fmt, "--images", images,
                     "--quiet"]) == 0
        out = tmp_path / f"out-{fmt}"
        status = main(["run", "--bag", str(bag), "--camera", str(small_run.path / "camera.yaml"),
                       "--ground-truth-topic", "/ground_truth", *_noise_args(small_run), "--out", str(out),
                       "--quiet"])
        assert status == 0, fmt
        for i, d in enumerate(ref.detections):
            got = json.loads((out / "detections" / f"{i:06d}.json").read_text())
            bases = np.array([t["base"] for t in got["trunks"]], dtype=float).reshape(-1, 2)
            assert np.array_equal(bases, d.bases), (fmt, i, bases, d.bases)
        for be, r in ref.backends.items():
            m = json.loads((out / be / "metrics.json").read_text())
            assert abs(m["ate_rmse_m"] - r.metrics["ate_rmse_m"]) < 1e-9, (fmt, be, m["ate_rmse_m"],
                                                                           r.metrics["ate_rmse_m"])
            assert m["landmarks"] == r.metrics["landmarks"], (fmt, be, m["landmarks"], r.metrics["landmarks"])
        assert "ATE RMSE" in (out / "report.md").read_text()


def test_a_mount_only_camera_file_takes_the_bag_camera_info(small_run, tmp_path):
    bag = export_bag(small_run, tmp_path / "b", fmt="ros2-mcap", images="png")
    (tmp_path / "mount.yaml").write_text(f"mount: {{height_m: {small_run.camera.height_m!r}, "
                                         f"pitch_rad: {small_run.camera.pitch_rad!r}}}\n")
    seq = read_bag(bag, tmp_path / "mount.yaml")
    c, r = seq.camera, small_run.camera
    got = (c.width, c.height, c.fx, c.fy, c.cx, c.cy, c.height_m, c.pitch_rad)
    want = (r.width, r.height, r.fx, r.fy, r.cx, r.cy, r.height_m, r.pitch_rad)
    assert got == want, (got, want)
    assert seq.poses is None and np.allclose(seq.start_pose, 0.0), seq.start_pose
    np.testing.assert_allclose(seq.odometry, small_run.odometry, rtol=0, atol=1e-12)
    assert np.array_equal(seq.frame(7), small_run.frame(7))
    rows = {r["topic"]: r for r in bag_info(bag)}
    assert rows["/camera/image_raw/compressed"]["count"] == small_run.n_frames, rows
    dt = float(np.median(np.diff(small_run.times)))
    assert abs(rows["/odom"]["rate_hz"] - 1 / dt) < 1e-6, (rows["/odom"]["rate_hz"], 1 / dt)


# --- small bags written here ------------------------------------------------------------------------

W, H = 16, 12


def _write_bag(path, *, image_times=(10.0, 10.5, 11.0), odom=((9.0, 0, 0, 0), (10.2, 0.6, 0, 0.1), (12.0, 2, 0.4, 0.3)),
               encoding="rgb8", compressed=None, fmt="ros2"):
    """A bag with one image topic (raw images of ``encoding``, or the CompressedImage bytes of
    ``compressed``) and one odometry topic of (t, x, y, theta) poses."""
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer

        ts = get_typestore(Stores.ROS1_NOETIC)
        writer, ser = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        ts = get_typestore(Stores.ROS2_HUMBLE)
        writer, ser = Writer(path, version=8), ts.serialize_cdr
    M = _Messages(ts)
    ch = {"rgb8": 3, "mono8": 1, "mono16": 2, "bayer_rggb8": 1}[encoding]
    with writer:
        ctype = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
        ci = writer.add_connection("/cam/image", ctype, typestore=ts)
        co = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        record = sorted(o[0] for o in odom)      # recorded in order; the header stamps may go back
        for r, (t, x, y, th) in zip(record, odom):
            msg = M.odometry(t, (x, y, th))
            writer.write(co, int(round(r * 1e9)), ser(msg, msg.__msgtype__))
        for k, t in enumerate(image_times):
            if compressed:
                msg = M.compressed(t, compressed[k])
            else:
                msg = M.image(t, np.full((H, W, 3), 40 * k, np.uint8))
                msg.encoding, msg.step = encoding, W * ch
                msg.data = np.full(H * W * ch, 40 * k, np.uint8)
            writer.write(ci, int(round(t * 1e9)), ser(msg, msg.__msgtype__))
    return path


@pytest.fixture()
def cam(tmp_path):
    return write_camera_yaml(tmp_path / "cam.yaml", PinholeCamera(W, H, 20.0, 20.0, 7.5, 5.5, 1.0, 0.05))


def test_ros1_bags_read_back(tmp_path, cam):
    seq = read_bag(_write_bag(tmp_path / "a.bag", fmt="ros1"), cam)
    assert seq.n_frames == 3 and seq.images[1] == "/cam/image@10.500000000", seq.images
    img = seq.frame(2)
    assert img.shape == (H, W, 3) and np.all(img == 80), (img.shape, np.unique(img))
    f = 0.3 / 1.8                               # t = 10.5 lies 0.3 / 1.8 of the way from 10.2 to 12.0
    np.testing.assert_allclose(seq.odometry_poses[1], [0.6 + f * 1.4, 0.4 * f, 0.1 + f * 0.2], atol=1e-12)


@pytest.mark.parametrize("kwargs, run_args, match", [
    ({}, ["--image-topic", "/camera/image_raw"],
     r"--image-topic /camera/image_raw: no such topic; the bag holds /cam/image \(sensor_msgs/Image\), "
     r"/odom \(nav_msgs/Odometry\)"),
    ({}, ["--image-topic", "/odom"], r"--image-topic /odom is of type nav_msgs/Odometry, which trunkslam does not "
                                     r"read as the image"),
    ({"encoding": "bayer_rggb8"}, [], r"/cam/image: message 0: image encoding 'bayer_rggb8' is not read"),
    ({"encoding": "mono8"}, [], r"/cam/image: message 0: grayscale image \(encoding 'mono8'\); the detector needs "
                                r"colour \(RGB\) images"),
    ({"encoding": "mono16"}, [], r"/cam/image: message 0: grayscale image \(encoding 'mono16'\)"),
    ({"odom": ((9.0, 0, 0, 0), (10.2, math.nan, 0, 0), (12.0, 1, 0, 0))}, [],
     r"/odom: message 1 \(stamp 10\.2 s\): NaN or infinite value in the odometry"),
    ({"odom": ((9.0, 0, 0, 0), (12.0, 1, 0, 0), (11.0, 2, 0, 0))}, [],
     r"/odom: the odometry goes back in time at message 2 \(stamp 11\.0 s after 12\.0 s\)"),
    ({"odom": ((20.0, 0, 0, 0), (21.0, 1, 0, 0))}, [],
     r"do not overlap in time: .*:/cam/image spans \[10\.0, 11\.0\] s, .*:/odom spans \[20\.0, 21\.0\] s"),
])
def test_bad_bags_are_refused_before_the_work(tmp_path, cam, capsys, kwargs, run_args, match):
    bag = _write_bag(tmp_path / "b", **kwargs)
    assert main(["run", "--bag", str(bag), "--camera", str(cam), *run_args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert __import__("re").search(match, err), err
    assert not (tmp_path / "out").exists()


def test_images_of_another_size_than_the_calibration_are_refused(tmp_path):
    bag = _write_bag(tmp_path / "b")
    cam = write_camera_yaml(tmp_path / "c.yaml", PinholeCamera(32, 24, 20.0, 20.0, 15.5, 11.5, 1.0, 0.05))
    with pytest.raises(ValueError, match=r"/cam/image@10\.000000000: 16x12 pixels, the camera file says 32x24"):
        read_bag(bag, cam)


def test_grey_compressed_frames_are_refused_like_grey_image_files(tmp_path, cam):
    import cv2

    grey = [cv2.imencode(ext, np.full((H, W), 60, np.uint8))[1].tobytes() for ext in (".png", ".jpg", ".png")]
    bag = _write_bag(tmp_path / "b", compressed=grey)
    with pytest.raises(ValueError, match=r"/cam/image@10\.000000000: grayscale image \(1 channel\); the detector "
                                         r"needs colour \(RGB\) images"):
        read_bag(bag, cam)


def test_undecodable_compressed_frames_are_skipped_and_named(tmp_path, cam):
    import cv2

    good = [cv2.imencode(".png", np.full((H, W, 3), v, np.uint8))[1].tobytes() for v in (10, 20, 30)]
    jpeg = cv2.imencode(".jpg", np.full((H, W, 3), 50, np.uint8))[1].tobytes()
    frames = [good[0], jpeg[: len(jpeg) // 2], good[1], b"not an image", good[2]]
    bag = _write_bag(tmp_path / "b", image_times=(10.0, 10.25, 10.5, 10.75, 11.0), compressed=frames)
    seq = read_bag(bag, cam)
    assert seq.undecodable == ["/cam/image@10.250000000", "/cam/image@10.750000000"], seq.undecodable
    assert seq.n_frames == 3 and np.allclose(seq.times, [10.0, 10.5, 11.0]), seq.times
    assert int(seq.frame(1)[0, 0, 0]) == 20


def test_simulator_options_are_refused_with_a_recorded_sequence(tmp_path, cam, capsys):
    bag = _write_bag(tmp_path / "b")
    for extra in (["--scene", "forest"], ["--frames", "10"], ["--scene", "park", "--size", "320x240"]):
        assert main(["run", "--bag", str(bag), "--camera", str(cam), *extra, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert f"--bag and {extra[0]}" in err and "for a simulated run" in err, err
    assert main(["run", "--images", str(tmp_path), "--camera", str(cam), "--odometry", "x.tum", "--frames", "5",
                 "--out", str(tmp_path / "o")]) == 2
    assert "--images and --frames" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_bag_info_lists_topics_types_counts_and_rates(tmp_path, capsys):
    bag = _write_bag(tmp_path / "b", image_times=(10.0, 10.5, 11.0, 11.5))
    assert main(["bag-info", str(bag)]) == 0
    out = capsys.readouterr().out
    lines = {ln.split()[0]: ln.split() for ln in out.splitlines() if ln.startswith("/")}
    assert lines["/cam/image"][1:4] == ["sensor_msgs/Image", "4", "2.00"], out
    assert lines["/odom"][1:3] == ["nav_msgs/Odometry", "3"], out
    assert "image: /cam/image (the default)" in out, out
