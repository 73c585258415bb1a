"""The detector commands: --preset, folders, grayscale files, output paths checked before the work."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from landmarks._cli_detect import check_output_dir, check_output_file, list_images, read_color_image
from landmarks._detector import DetectorParams, detect_trunks

sys.path.insert(0, str(Path(__file__).parent))
from test_part2_detector import BARS, scene  # noqa: E402

READ_ONLY = Path("/proc/trunkslam_out")  # not writable, not even by root


@pytest.fixture(scope="module")
def image():
    return scene()


def _png(path, rgb):
    cv2.imwrite(str(path), cv2.cvtColor((rgb * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
    return path


def _no_work(monkeypatch):
    """Make the detector and the colour fit fail loudly: a path check must stop the command first."""
    import landmarks._color_fit
    import landmarks._detector

    def boom(*a, **k):
        raise AssertionError("the work started before the output path was checked")

    monkeypatch.setattr(landmarks._detector, "run_detector", boom)
    monkeypatch.setattr(landmarks._color_fit, "fit_color_model", boom)


def test_every_option_of_the_detector_commands_has_a_help_line():
    from trunkslam.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for cmd in ("detect", "eval-detector", "train-color"):
        bare = [a.dest for a in sub.choices[cmd]._actions if not a.help]
        assert not bare, f"{cmd}: options without a help line: {bare}"


def test_detect_takes_a_folder_sorted_by_number_and_the_thesis_preset(tmp_path, image, capsys):
    from trunkslam.cli import main

    folder = tmp_path / "imgs"
    folder.mkdir()
    _png(folder / "10.png", image)
    _png(folder / "2.png", image)
    (folder / "notes.txt").write_text("not an image")
    assert [Path(f).name for f in list_images([folder])] == ["2.png", "10.png"]
    out = tmp_path / "out"
    assert main(["detect", str(folder), "--preset", "thesis", "--out", str(out)]) == 0
    printed = [ln.split(":")[0] for ln in capsys.readouterr().out.splitlines()]
    assert printed == [str(folder / "2.png"), str(folder / "10.png")], printed
    expected = [t.to_dict() for t in detect_trunks(
        cv2.cvtColor(cv2.imread(str(folder / "2.png")), cv2.COLOR_BGR2RGB), params=DetectorParams.thesis())]
    for stem in ("2", "10"):
        doc = json.loads((out / f"{stem}.json").read_text())
        assert doc["trunks"] == expected, f"{stem}.json: not the thesis preset's trunks"
    assert len(expected) == len(BARS), f"precondition: the thesis preset finds the {len(BARS)} bars"


def test_detect_on_a_folder_without_images_names_it(tmp_path):
    from trunkslam.cli import main

    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no image"):
        list_images([tmp_path / "empty"])
    assert main(["detect", str(tmp_path / "empty"), "--out", str(tmp_path / "out")]) == 2


def test_a_grayscale_png_is_refused_naming_the_file_and_the_others_are_detected(tmp_path, image, capsys):
    from trunkslam.cli import main

    gray = tmp_path / "gray.png"
    cv2.imwrite(str(gray), (image.mean(axis=2) * 255).astype(np.uint8))
    with pytest.raises(ValueError, match=r"gray\.png: grayscale image \(1 channel\).*colour original"):
        read_color_image(gray)
    good = _png(tmp_path / "good.png", image)
    out = tmp_path / "out"
    assert main(["detect", str(gray), str(good), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"{gray}: grayscale image" in err, err
    assert not (out / "gray.json").exists() and (out / "good.json").exists()
    assert read_color_image(good).shape == image.shape


def test_detect_out_that_is_a_file_is_refused_before_the_work(tmp_path, image, capsys, monkeypatch):
    from trunkslam.cli import main

    good = _png(tmp_path / "good.png", image)
    f = tmp_path / "out.txt"
    f.write_text("x")
    _no_work(monkeypatch)
    assert main(["detect", str(good), "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"--out '{f}' is an existing file, not a folder" in err, err
    assert main(["detect", str(good), "--out", str(f / "sub")]) == 2
    assert "is a file, so no folder can be made there" in capsys.readouterr().err


def test_detect_out_in_a_read_only_place_is_refused_before_the_work(tmp_path, image, capsys, monkeypatch):
    from trunkslam.cli import main

    good = _png(tmp_path / "good.png", image)
    _no_work(monkeypatch)
    with pytest.raises(ValueError, match=r"cannot write in '/proc'.*writable folder"):
        check_output_dir(READ_ONLY)
    assert main(["detect", str(good), "--out", str(READ_ONLY)]) == 2
    err = capsys.readouterr().err
    assert f"--out '{READ_ONLY}': cannot write in '/proc'" in err, err


def test_train_color_output_checked_before_the_fit(tmp_path, image, capsys, monkeypatch):
    from trunkslam.cli import main

    (tmp_path / "images").mkdir()
    _png(tmp_path / "images" / "0.png", image)
    _no_work(monkeypatch)
    cases = [
        (tmp_path, "is a folder; give the path of the file to write"),
        (tmp_path / "missing" / "m.json", "does not exist; create it first"),
        (READ_ONLY.parent / "m.json", "cannot write in '/proc'"),
    ]
    for target, msg in cases:
        assert main(["train-color", str(tmp_path / "images"), "-o", str(target)]) == 2, target
        err = capsys.readouterr().err
        assert f"-o '{target}'" in err and msg in err, f"{target}: {err!r}, expected {msg!r}"
    with pytest.raises(ValueError, match="is a folder"):
        check_output_file(tmp_path)
    assert check_output_file(tmp_path / "m.json") == tmp_path / "m.json"


def test_eval_detector_passes_the_preset_to_both_scorers(tmp_path, monkeypatch, capsys):
    import landmarks._evaluate
    import trunkslam._detector_eval
    from landmarks import DetectorScore

    from trunkslam.cli import main

    seen = []

    def fake(path, method, *, detector_params=None, **kw):
        seen.append(detector_params)
        return DetectorScore(method=method)

    monkeypatch.setattr(landmarks._evaluate, "evaluate_photos", fake)
    monkeypatch.setattr(trunkslam._detector_eval, "evaluate_detector_run", fake)
    photos = tmp_path / "photos"
    (photos / "images").mkdir(parents=True)
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}")
    for path in (photos, run):
        for preset, expected in (("thesis", DetectorParams.thesis()), ("default", DetectorParams())):
            seen.clear()
            assert main(["eval-detector", str(path), "--method", "edgeflow", "--preset", preset]) == 0
            assert seen == [expected], f"{path.name} --preset {preset}: detector_params {seen}"
            assert f"preset {preset}" in capsys.readouterr().out
