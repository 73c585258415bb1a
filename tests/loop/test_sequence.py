"""A recorded sequence (image folder + camera file + TUM odometry) through the loop, against the run it
was exported from; and the refusal of bad input before any work."""

import json
import math
import shutil

import numpy as np
import pytest

from sim import integrate_odometry
from trunkslam._closed_loop import LoopParams, closed_loop
from trunkslam._sequence import read_sequence, read_tum_poses
from trunkslam.cli import main


def _write_tum(path, t, poses):
    """TUM lines with every number as repr, so that the poses read back to the last bit but the yaw."""
    with open(path, "w") as f:
        for ti, (x, y, th) in zip(np.asarray(t, float).tolist(), np.asarray(poses, float).tolist()):
            f.write(f"{ti!r} {x!r} {y!r} 0.0 0.0 0.0 {math.sin(th / 2)!r} {math.cos(th / 2)!r}\n")
    return path


def export_sequence(run, d):
    """The run as a user would give it: images + times.csv, camera.yaml, odometry and ground truth as TUM."""
    img = d / "images"
    img.mkdir(parents=True)
    names = []
    for i in range(run.n_frames):
        names.append(f"frame_{i:04d}.png")
        shutil.copyfile(run.frame_path(i), img / names[-1])
    (img / "times.csv").write_text("image,t\n" + "".join(f"{n},{t!r}\n" for n, t in zip(names, run.times.tolist())))
    shutil.copyfile(run.path / "camera.yaml", d / "camera.yaml")
    _write_tum(d / "odom.tum", run.times, integrate_odometry(run.odometry, (1.0, -2.0, 0.3)))
    _write_tum(d / "gt.tum", run.times, run.poses)
    return img


def test_exported_run_gives_the_same_detections_and_ate(small_run, tmp_path):
    img = export_sequence(small_run, tmp_path / "seq")
    ref = closed_loop(small_run, LoopParams(), tmp_path / "ref", progress=False)
    noise = small_run.odometry_noise
    status = main(["run", "--images", str(img), "--camera", str(tmp_path / "seq" / "camera.yaml"),
                   "--odometry", str(tmp_path / "seq" / "odom.tum"), "--ground-truth",
                   str(tmp_path / "seq" / "gt.tum"), "--odometry-noise",
                   *(str(noise[k]) for k in ("xy_sigma_per_sqrt_m", "theta_sigma_per_sqrt_m",
                                             "theta_sigma_per_sqrt_rad")),
                   "--out", str(tmp_path / "out"), "--quiet"])
    assert status == 0
    seq = read_sequence(img, tmp_path / "seq" / "camera.yaml", tmp_path / "seq" / "odom.tum",
                        tmp_path / "seq" / "gt.tum")
    np.testing.assert_allclose(seq.odometry, small_run.odometry, rtol=0, atol=1e-12)
    n_det = sum(len(d.bases) for d in ref.detections)
    assert n_det > 20, f"too few detections to compare ({n_det})"
    for i, d in enumerate(ref.detections):
        got = json.loads((tmp_path / "out" / "detections" / f"{i:06d}.json").read_text())
        bases = np.array([t["base"] for t in got["trunks"]], dtype=float).reshape(-1, 2)
        assert np.array_equal(bases, d.bases), (i, bases, d.bases)
    for name, r in ref.backends.items():
        m = json.loads((tmp_path / "out" / name / "metrics.json").read_text())
        assert abs(m["ate_rmse_m"] - r.metrics["ate_rmse_m"]) < 1e-9, (name, m["ate_rmse_m"], r.metrics["ate_rmse_m"])
        assert m["landmarks"] == r.metrics["landmarks"], (name, m["landmarks"], r.metrics["landmarks"])
        assert m["trees_seen"] is None and m["map_rmse_m"] is None, m
    assert (tmp_path / "out" / "gtsam" / "ground_truth.tum").is_file()


def test_sequence_without_ground_truth_says_no_error_can_be_computed(small_run, tmp_path):
    img = export_sequence(small_run, tmp_path / "seq")
    params = LoopParams(backends=("ekf",))
    seq = read_sequence(img, tmp_path / "seq" / "camera.yaml", tmp_path / "seq" / "odom.tum")
    assert seq.poses is None and np.allclose(seq.start_pose, [1.0, -2.0, 0.3], rtol=0, atol=1e-12), seq.start_pose
    from trunkslam._report import write_sequence_report

    res = closed_loop(seq, params, tmp_path / "out", progress=False)
    report = write_sequence_report(seq, res, tmp_path / "out").read_text()
    assert "no error can be computed" in report and "Detections:" in report, report
    m = json.loads((tmp_path / "out" / "ekf" / "metrics.json").read_text())
    assert m["ate_rmse_m"] is None and m["landmarks"] == len(res.backends["ekf"].landmarks) > 0, m
    assert m["consistency"] in report and m["residual_dof"] > 0 and m["nees_pose_upper"] is None, m
    assert not (tmp_path / "out" / "ekf" / "ground_truth.tum").exists()
    t, P = read_tum_poses(tmp_path / "out" / "ekf" / "trajectory.tum")
    assert len(t) == seq.n_frames and np.allclose(P[0], seq.start_pose, atol=1e-6), P[0]


@pytest.fixture()
def tiny_sequence(tmp_path):
    """Three 16x12 images, a camera file and odometry: the cheapest sequence the reader accepts."""
    import cv2

    from sim import PinholeCamera, write_camera_yaml

    img = tmp_path / "img"
    img.mkdir()
    for i in range(3):
        cv2.imwrite(str(img / f"{i}.png"), np.zeros((12, 16, 3), np.uint8))
    (img / "times.csv").write_text("image,t\n0.png,10.0\n1.png,10.5\n2.png,11.0\n")
    write_camera_yaml(tmp_path / "cam.yaml", PinholeCamera(16, 12, 20.0, 20.0, 7.5, 5.5, 1.0, 0.05))
    _write_tum(tmp_path / "odom.tum", [9.0, 10.2, 12.0], [(0.0, 0.0, 0.0), (0.6, 0.0, 0.1), (2.0, 0.4, 0.3)])
    return tmp_path


def test_odometry_is_interpolated_to_the_image_times(tiny_sequence):
    d = tiny_sequence
    seq = read_sequence(d / "img", d / "cam.yaml", d / "odom.tum")
    assert seq.n_frames == 3 and seq.dropped == 0
    # t = 10.5 lies 0.3 / 1.8 of the way from 10.2 to 12.0
    f = 0.3 / 1.8
    expected = [0.6 + f * 1.4, 0.4 * f, 0.1 + f * 0.2]
    np.testing.assert_allclose(seq.odometry_poses[1], expected, atol=1e-12)
    assert np.all(seq.odometry[0] == 0)


@pytest.mark.parametrize("edit, match", [
    (lambda d: _write_tum(d / "odom.tum", [20.0, 21.0], [(0, 0, 0), (1, 0, 0)]),
     r"do not overlap in time: .*times\.csv spans \[10\.0, 11\.0\] s, .*odom\.tum spans \[20\.0, 21\.0\] s"),
    (lambda d: (d / "odom.tum").write_text("9.0 0 0 0 0 0 0 1\n10.0 nan 0 0 0 0 0 1\n12.0 1 0 0 0 0 0 1\n"),
     r"odom\.tum:2: NaN or infinite value in the odometry"),
    (lambda d: (d / "odom.tum").write_text("9.0 0 0 0 0 0 0 1\n12.0 1 0 0 0 0 0 1\n11.0 2 0 0 0 0 0 1\n"),
     r"odom\.tum:3: the odometry goes back in time"),
    (lambda d: __import__("cv2").imwrite(str(d / "img" / "1.png"), np.zeros((24, 32, 3), np.uint8)),
     r"1\.png: 32x24 pixels, the camera file says 16x12"),
    (lambda d: __import__("cv2").imwrite(str(d / "img" / "1.png"), np.full((12, 16), 90, np.uint8)),
     r"1\.png: grayscale image \(1 channel\); the detector needs colour \(RGB\) images"),
    (lambda d: (d / "img" / "times.csv").unlink(), r"times\.csv: missing"),
    (lambda d: (d / "cam.yaml").write_text((d / "cam.yaml").read_text().replace("image_height", "height")),
     r"cam\.yaml: image_height: missing"),
])
def test_bad_sequences_are_refused_before_the_work(tiny_sequence, edit, match):
    d = tiny_sequence
    edit(d)
    with pytest.raises(ValueError, match=match):
        read_sequence(d / "img", d / "cam.yaml", d / "odom.tum")


def test_run_cli_refuses_incomplete_sequence_options(tiny_sequence, capsys):
    d = tiny_sequence
    assert main(["run", "--images", str(d / "img"), "--odometry", str(d / "odom.tum"), "--out",
                 str(d / "out")]) == 2
    assert "--images: also give --camera" in capsys.readouterr().err
    assert main(["run", "--images", str(d / "img"), "--camera", str(d / "cam.yaml"), "--odometry",
                 str(d / "odom.tum"), "--detector", "oracle", "--out", str(d / "out")]) == 2
    assert "the oracle" in capsys.readouterr().err
    assert not (d / "out").exists()


def test_images_outside_the_odometry_are_left_out_and_ground_truth_must_cover_the_rest(tiny_sequence):
    d = tiny_sequence
    _write_tum(d / "odom.tum", [10.2, 11.5], [(0.0, 0.0, 0.0), (1.3, 0.0, 0.0)])
    seq = read_sequence(d / "img", d / "cam.yaml", d / "odom.tum")
    assert (seq.images, seq.dropped) == (["1.png", "2.png"], 1), (seq.images, seq.dropped)
    _write_tum(d / "gt.tum", [10.6, 12.0], [(0.0, 0.0, 0.0), (1.4, 0.0, 0.0)])
    with pytest.raises(ValueError, match=r"gt\.tum spans \[10\.6, 12\.0\] s and does not cover the images' "
                                         r"\[10\.5, 11\.0\] s"):
        read_sequence(d / "img", d / "cam.yaml", d / "odom.tum", d / "gt.tum")


def test_odometry_increments_give_the_ate_of_the_tum_poses_they_were_made_from(small_run, tmp_path):
    from trunkslam._sequence import odometry_increments, read_increments_csv

    img = export_sequence(small_run, tmp_path / "seq")
    t, P = read_tum_poses(tmp_path / "seq" / "odom.tum")
    inc = odometry_increments(P)
    inc[0] = (5.0, -3.0, 1.0)                   # the first row's motion, from before the file, is not used
    with open(tmp_path / "seq" / "odom.csv", "w") as f:
        f.write("t,dx,dy,dtheta\n" + "".join(f"{ti!r},{a!r},{b!r},{c!r}\n" for ti, (a, b, c) in zip(t.tolist(), inc.tolist())))
    t2, P2 = read_increments_csv(tmp_path / "seq" / "odom.csv")
    assert np.array_equal(t2, t) and np.allclose(P2[0], 0.0), P2[0]
    cam, gt = tmp_path / "seq" / "camera.yaml", tmp_path / "seq" / "gt.tum"
    a = read_sequence(img, cam, tmp_path / "seq" / "odom.tum", gt, small_run.odometry_noise)
    b = read_sequence(img, cam, tmp_path / "seq" / "odom.csv", gt, small_run.odometry_noise)
    np.testing.assert_allclose(b.odometry, a.odometry, rtol=0, atol=1e-12)
    ra = closed_loop(a, LoopParams(), tmp_path / "out", progress=False)
    rb = closed_loop(b, LoopParams(), tmp_path / "out", progress=False)     # the detections come from the cache
    for name in ra.backends:
        ea, eb = ra.backends[name].metrics["ate_rmse_m"], rb.backends[name].metrics["ate_rmse_m"]
        assert abs(ea - eb) < 1e-9, (name, ea, eb)
    (tmp_path / "bad.csv").write_text("t,x,y,theta\n0,0,0,0\n")
    with pytest.raises(ValueError, match=r"bad\.csv:1: expected the header t,dx,dy,dtheta .*extension \.tum"):
        read_increments_csv(tmp_path / "bad.csv")
    (tmp_path / "back.csv").write_text("t,dx,dy,dtheta\n1,0,0,0\n0.5,1,0,0\n")
    with pytest.raises(ValueError, match=r"back\.csv:3: the odometry goes back in time"):
        read_increments_csv(tmp_path / "back.csv")


def test_a_corrupt_jpeg_is_skipped_named_and_the_run_goes_on(small_run, tmp_path, capsys):
    import cv2

    img = export_sequence(small_run, tmp_path / "seq")
    jpeg = cv2.imencode(".jpg", cv2.imread(str(img / "frame_0005.png")))[1].tobytes()
    (img / "frame_0005.png").unlink()
    (img / "frame_0005.jpg").write_bytes(jpeg[: len(jpeg) // 2])               # cut off mid-file
    (img / "frame_0009.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))      # a header and nothing
    times = (img / "times.csv").read_text().replace("frame_0005.png", "frame_0005.jpg")
    (img / "times.csv").write_text(times)
    status = main(["run", "--images", str(img), "--camera", str(tmp_path / "seq" / "camera.yaml"), "--odometry",
                   str(tmp_path / "seq" / "odom.tum"), "--backend", "ekf", "--out", str(tmp_path / "out"), "--quiet"])
    assert status == 0
    err = capsys.readouterr().err
    assert "2 images cannot be decoded and are skipped: frame_0005.jpg, frame_0009.png" in err, err
    report = (tmp_path / "out" / "report.md").read_text()
    assert "Images that cannot be decoded, skipped: 2 (`frame_0005.jpg`, `frame_0009.png`)" in report, report
    assert f"{small_run.n_frames - 2} frames" in report.splitlines()[0], report.splitlines()[0]


def test_probe_image_sizes_whole_images_and_finds_damaged_ones():
    import cv2

    from trunkslam._sequence import probe_image

    img = (np.random.default_rng(0).random((30, 50, 3)) * 255).astype(np.uint8)
    png, jpg, bmp = (cv2.imencode(ext, img)[1].tobytes() for ext in (".png", ".jpg", ".bmp"))
    for data in (png, jpg, bmp):
        assert probe_image(data) == (50, 30, 3), (probe_image(data), data[:4])
    for ext in (".png", ".jpg", ".bmp"):                       # grey files: one channel (a BMP is read by OpenCV)
        grey = cv2.imencode(ext, img[..., 0])[1].tobytes()
        assert probe_image(grey) == (50, 30, 1), (ext, probe_image(grey))
    flipped = bytearray(png)
    flipped[png.index(b"IDAT") + 10] ^= 0xFF                     # a damaged byte: the chunk's CRC fails
    for bad in (png[: len(png) - 20], bytes(flipped), jpg[: len(jpg) // 2], b"\xff\xd8\xff" + bytes(40), b"", b"text"):
        assert probe_image(bad) is None, bad[:16]
