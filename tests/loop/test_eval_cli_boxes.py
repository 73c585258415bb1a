"""``trunkslam eval-detector`` on a photo folder with YOLO labels: the box rule, overlays, photo ranges."""

import json

import cv2
import numpy as np

from trunkslam.cli import main


def _folder(root, stems=("IMG_1", "IMG_2", "IMG_3")):
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    for s in stems:
        img = np.full((120, 160, 3), (60, 140, 60), np.uint8)
        cv2.rectangle(img, (70, 20), (90, 110), (40, 60, 90), -1)
        cv2.imwrite(str(root / "images" / f"{s}.png"), img)
        (root / "labels" / f"{s}.txt").write_text("0 0.5 0.54 0.125 0.75\n")
    return root


def test_boxed_folder_scores_counts_false_alarms_and_writes_overlays(tmp_path, capsys):
    d = _folder(tmp_path / "p")
    status = main(["eval-detector", str(d), "--method", "edgeflow", "--photos", "2:", "--json",
                   "--overlays", str(tmp_path / "ov")])
    doc = json.loads(capsys.readouterr().out)
    s = doc["methods"]["edgeflow"]
    assert status == 0 and doc["kind"] == "boxed photos" and doc["false_alarm_lower_bound"] is False, doc
    assert (s["frames"], s["N"], s["C"], s["F"]) == (2, 2, 2, 0), s
    assert sorted(p.name for p in (tmp_path / "ov" / "edgeflow").iterdir()) == ["IMG_2.png", "IMG_3.png"]


def test_box_height_threshold_is_an_option(tmp_path, capsys):
    d = _folder(tmp_path / "p", stems=("IMG_1",))
    assert main(["eval-detector", str(d), "--method", "edgeflow", "--json", "--min-box-height", "100"]) == 0
    s = json.loads(capsys.readouterr().out)["methods"]["edgeflow"]
    assert (s["N"], s["C"], s["F"]) == (0, 0, 0), s          # the 90 px box is below 100 px: ignored


def test_bad_label_and_bad_range_are_refused_with_the_file(tmp_path, capsys):
    d = _folder(tmp_path / "p", stems=("IMG_1",))
    (d / "labels" / "IMG_1.txt").write_text("0 0.5 0.5 0.1\n")
    assert main(["eval-detector", str(d), "--method", "edgeflow"]) == 2
    assert "IMG_1.txt:1: expected five numbers" in capsys.readouterr().err
    assert main(["eval-detector", str(d), "--photos", "7:9"]) == 2
    assert "--photos 7:9: no photo" in capsys.readouterr().err
