"""detect_trunks on drawn textured bars; Trunk JSON; overlays; the detect CLI."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from landmarks._verify import VerifyParams

from landmarks import Trunk, detect_trunks, read_detections, write_detections
from landmarks._detector import DetectorParams, run_detector

# (u centre, width, v top, v end (exclusive)) of the drawn bark bars; bar 1 is partly occluded
BARS = [(120, 40, 60, 420), (330, 28, 90, 400), (500, 34, 40, 440)]
POLE = (425, 30, 80, 430)  # a trunk-shaped pole painted blue (not bark-coloured)


def scene(seed: int = 0, H: int = 480, W: int = 640) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.empty((H, W, 3), np.float32)
    img[:] = (0.45, 0.62, 0.35)  # grass
    img[:200] = (0.62, 0.75, 0.9)  # sky
    img += rng.normal(0, 0.02, img.shape).astype(np.float32)
    for uc, w, v0, v1 in BARS:
        u0 = uc - w // 2
        rows = np.arange(v1 - v0)[:, None, None]
        tex = rng.normal(0, 0.04, (v1 - v0, w, 1)) + 0.05 * np.sin(rows / 3.0)  # bark texture
        img[v0:v1, u0 : u0 + w] = np.array([0.40, 0.28, 0.18]) + tex
    img[200:260, 300:370] = np.array([0.3, 0.5, 0.25]) + rng.normal(0, 0.02, (60, 70, 3))  # bush
    uc, w, v0, v1 = POLE
    img[v0:v1, uc - w // 2 : uc + w // 2] = np.array([0.2, 0.3, 0.8]) + rng.normal(0, 0.02, (v1 - v0, w, 3))
    return np.clip(img, 0, 1)


@pytest.fixture(scope="module")
def image():
    return scene()


@pytest.mark.parametrize("method", ["edgeflow", "gabor"])
def test_bars_give_the_right_trunks_and_no_trunk_on_the_pole(image, method):
    trunks = detect_trunks(image, method=method)
    bases = sorted((round(t.base[0], 1), round(t.base[1], 1)) for t in trunks)
    assert len(trunks) == len(BARS), f"{method}: expected {len(BARS)} trunks, got bases {bases}"
    for (uc, w, v0, v1), t in zip(BARS, sorted(trunks, key=lambda t: t.base[0])):
        exp = np.array([uc - 0.5, v1 - 1])  # centre of the bar's bottom row
        err = float(np.hypot(*(np.asarray(t.base) - exp)))
        assert err <= 3.0, f"{method}: base {t.base} vs expected {tuple(exp)}: {err:.1f} px > 3 px"
        assert abs(t.width - w) <= 3, f"{method}: width {t.width:.1f} vs {w}"
    pu = POLE[0]
    assert all(abs(t.base[0] - pu) > POLE[1] for t in trunks), f"{method}: a trunk on the pole: {bases}"


def test_asmar_baseline_has_no_colour_so_it_takes_the_pole(image):
    trunks = detect_trunks(image, method="asmar")
    assert any(abs(t.base[0] - POLE[0]) < POLE[1] / 2 for t in trunks), [t.base for t in trunks]


def test_no_trunks_gives_an_empty_list():
    rng = np.random.default_rng(1)
    img = np.empty((240, 320, 3), np.float32)
    img[:] = (0.45, 0.62, 0.35)
    img[:100] = (0.62, 0.75, 0.9)
    img = np.clip(img + rng.normal(0, 0.02, img.shape), 0, 1).astype(np.float32)
    for m in ("edgeflow", "gabor", "asmar"):
        assert detect_trunks(img, method=m) == [], m


def test_bad_arguments_raise():
    img = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="method"):
        detect_trunks(img, method="sobel")
    with pytest.raises(TypeError, match="DetectorParams"):
        detect_trunks(img, params={"x": 1})
    with pytest.raises(ValueError, match=r"image is grayscale .* needs an RGB image of shape \(H, W, 3\)"):
        detect_trunks(np.zeros((64, 64), np.uint8))


def test_trunk_json_round_trip(tmp_path):
    t = Trunk((10.5, 200.0), (11.0, 20.0), [[1, 20], [2, 200]], [[20, 20], [21, 200]], 19.0, 88.5)
    p = write_detections(tmp_path / "a.json", [t], image="frames/000000.png", method="gabor")
    doc = json.loads(p.read_text())
    assert doc["format"] == "trunkslam-detections/1" and doc["method"] == "gabor"
    assert doc["trunks"][0]["base"] == [10.5, 200.0] and doc["trunks"][0]["left"][1] == [2.0, 200.0]
    meta, back = read_detections(p)
    assert meta["image"] == "frames/000000.png"
    assert back[0].base == t.base and np.array_equal(back[0].right, t.right) and back[0].score == 88.5
    bad = tmp_path / "b.json"
    bad.write_text('{"format": "trunkslam-detections/1", "image": "x", "method": "gabor", "trunks": [{"base": [1, 2]}]}')
    with pytest.raises(ValueError, match="missing field"):
        read_detections(bad)
    with pytest.raises(ValueError, match="width"):
        Trunk((0, 0), (0, 1), [[0, 0]], [[1, 0]], -3, 0)


def test_detect_cli_writes_json_and_overlay_and_survives_a_corrupt_image(tmp_path, image):
    from trunkslam.cli import main

    good = tmp_path / "good.png"
    cv2.imwrite(str(good), cv2.cvtColor((image * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    out = tmp_path / "out"
    status = main(["detect", str(bad), str(good), "--method", "edgeflow", "--out", str(out), "--stages"])
    assert status == 1, "a corrupt image must give a non-zero exit status"
    meta, trunks = read_detections(out / "good.json")
    assert meta["method"] == "edgeflow" and len(trunks) == len(BARS)
    ov = cv2.imread(str(out / "good.png"))
    assert ov is not None and ov.shape[:2] == image.shape[:2]
    assert (out / "good_grouping.png").exists()
    assert not (out / "bad.json").exists()


def test_grouping_steps_are_kept(image):
    s = run_detector(image, method="gabor", params=DetectorParams())
    assert len(s.linked) >= len(s.continuity) >= 1
    assert len(s.symmetric) >= len(s.trunks)
    assert set(s.timings) >= {"edges_ms", "linking_ms", "total_ms"}
    assert s.stages.edgeflow_edges is None, "the gabor method should not compute the edge flow"
    full = run_detector(image, method="gabor", params=DetectorParams(), all_stages=True)
    assert full.stages.edgeflow_edges is not None and full.stages.gabor_edges is not None
    assert [t.to_dict() for t in full.trunks] == [t.to_dict() for t in s.trunks]


def test_eval_detector_cli_on_a_photo_folder(tmp_path, image, capsys):
    from trunkslam.cli import main

    (tmp_path / "images").mkdir()
    (tmp_path / "masks").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "0.png"), cv2.cvtColor((image * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
    mask = np.zeros(image.shape[:2], np.uint8)
    uc, w, v0, v1 = BARS[2]
    mask[v0:v1, uc - w // 2 : uc - w // 2 + w] = 255  # only bar 2 annotated
    cv2.imwrite(str(tmp_path / "masks" / "0.png"), mask)
    assert main(["eval-detector", str(tmp_path), "--method", "edgeflow", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    s = doc["methods"]["edgeflow"]
    assert doc["false_alarm_lower_bound"] is True
    assert (s["N"], s["C"], s["M"], s["clean"]) == (1, 1, 0, 1), s
    assert s["F"] == 0, "the other bars lie outside the annotated trunk's columns"
    assert main(["eval-detector", str(tmp_path), "--method", "edgeflow"]) == 0
    out = capsys.readouterr().out
    assert "lower bound" in out and "recall" in out


@pytest.mark.slow
def test_eval_detector_cli_on_a_simulated_run(tmp_path, capsys):
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from sim import read_run
    from sim._simulate import simulate

    from trunkslam.cli import main

    run = simulate("park", tmp_path / "run", frames=3, seed=5, progress=False)
    assert main(["eval-detector", str(run), "--method", "edgeflow", "--method", "asmar", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    r = read_run(run)
    n_salient = sum(t["salient"] for k in range(3) for t in r.labels(k)["trunks"])
    assert n_salient >= 3, f"precondition: the park frames should show salient trunks, got {n_salient}"
    for m in ("edgeflow", "asmar"):
        s = doc["methods"][m]
        assert s["frames"] == 3 and s["N"] == n_salient, f"{m}: {s}; expected 3 frames, N = {n_salient} (labels)"
        assert s["N"] == s["C"] + s["M"] and s["C"] == s["clean"] + s["noisy"], s
        # edgeflow finds 9 of 9 (asmar 9 of 9, 3 noisy) at this seed: at least half must be found
        assert s["C"] >= 0.5 * s["N"], f"{m}: {s['C']} of {s['N']} salient trunks found, expected >= half"
    assert doc["false_alarm_lower_bound"] is False


@pytest.mark.parametrize("size", [(320, 240), (960, 720)])
def test_other_sizes_work_at_640_and_map_back_to_input_pixels(image, size):
    W, H = size
    s = W / image.shape[1]
    small = cv2.resize(image, (W, H), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    steps = run_detector(small, method="edgeflow", params=DetectorParams(enlarge=True))
    assert steps.work_image.shape[:2] == (480, 640), steps.work_image.shape
    assert np.allclose(steps.scale, (1 / s, 1 / s)), steps.scale
    trunks = sorted(steps.trunks, key=lambda t: t.base[0])
    assert len(trunks) == len(BARS), f"{size}: expected {len(BARS)} trunks, got {[t.base for t in trunks]}"
    for (uc, w, v0, v1), t in zip(BARS, trunks):
        exp = (np.array([uc - 0.5, v1 - 1]) + 0.5) * s - 0.5  # the bar's bottom centre in input pixels
        err = float(np.hypot(*(np.asarray(t.base) - exp)))
        assert err <= 3.0 * max(s, 1), f"{size}: base {t.base} vs expected {tuple(exp)}: {err:.1f} px"
        assert abs(t.width - w * s) <= 3 * max(s, 1), f"{size}: width {t.width:.1f} vs {w * s}"
        assert t.left[:, 0].max() < small.shape[1] and t.left[:, 1].max() < small.shape[0]


def test_a_narrow_input_is_not_enlarged_by_default(image):
    small = cv2.resize(image, (320, 240), interpolation=cv2.INTER_AREA)
    steps = run_detector(small, method="edgeflow", params=DetectorParams(verify=VerifyParams(enabled=False)))
    assert steps.work_image.shape[:2] == (240, 320) and steps.scale == (1.0, 1.0), (steps.work_image.shape, steps.scale)
    assert len(steps.trunks) >= 1, "no trunk found at the input's own size"


def test_working_width_is_checked():
    with pytest.raises(ValueError, match="working_width"):
        DetectorParams(working_width=8)
    with pytest.raises(ValueError, match="presmooth"):
        DetectorParams(presmooth=-1.0)
