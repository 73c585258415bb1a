"""The box rule of docs/formats.md on drawn boxes and detections, and the YOLO label reader's errors."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from landmarks import evaluate_box_frame, evaluate_box_photos, read_yolo_boxes
from landmarks._evaluate_boxes import BoxEvalParams

# two trunks to find (80 px tall) and one far trunk below the 40 px threshold
BOXES = np.array([[100.0, 100.0, 120.0, 180.0],
                  [200.0, 120.0, 240.0, 200.0],
                  [300.0, 150.0, 305.0, 170.0]])


def _pair(u, v, top=40.0):
    return np.array([[u, v], [u, v - top]])


def test_a_base_at_the_box_bottom_is_correct_and_clean():
    r = evaluate_box_frame([_pair(110, 180), _pair(221, 199)], BOXES)
    assert (r.N, r.C, r.F, r.M, r.clean, r.noisy) == (2, 2, 0, 0, 2, 0), r


def test_widened_box_and_base_band_bound_a_correct_detection():
    # box 0: w = 20, h = 80 -> u in [95, 125], |v - 180| <= 20; clean within 10 px of (110, 180)
    ok = evaluate_box_frame([_pair(124, 198)], BOXES[:1])
    assert (ok.C, ok.F, ok.clean, ok.noisy) == (1, 0, 0, 1), ok
    for u, v in ((126, 180), (110, 201), (110, 159)):
        r = evaluate_box_frame([_pair(u, v)], BOXES[:1])
        assert (r.C, r.F, r.M) == (0, 1, 1), (u, v, r)


def test_pairing_is_one_to_one_and_small_boxes_are_ignored():
    # two detections on box 0: one correct, one false alarm; one on the small box: neither
    r = evaluate_box_frame([_pair(111, 180), _pair(108, 178), _pair(302, 170)], BOXES)
    assert (r.N, r.C, r.F, r.M) == (2, 1, 1, 1), r
    assert r.assigned[2] == 2 and r.false_alarm in ([0], [1]), r
    r = evaluate_box_frame([_pair(302, 170)], BOXES, BoxEvalParams(min_box_height_px=10))
    assert (r.N, r.C, r.F, r.M) == (3, 1, 0, 2), r


def test_no_detections_and_no_boxes():
    r = evaluate_box_frame([], BOXES)
    assert (r.N, r.C, r.F, r.M) == (2, 0, 0, 2), r
    r = evaluate_box_frame([_pair(10, 10)], np.zeros((0, 4)))
    assert (r.N, r.C, r.F, r.M) == (0, 0, 1, 0), r


def test_reader_gives_pixel_boxes(tmp_path):
    f = tmp_path / "a.txt"
    f.write_text("0 0.5 0.5 0.25 0.5\n\n0 0.1 0.9 0.1 0.2\n")
    b = read_yolo_boxes(f, (400, 200))
    np.testing.assert_allclose(b, [[75, 100, 125, 300], [10, 320, 30, 400]], atol=1e-9,
                               err_msg=f"got {b.tolist()}")


@pytest.mark.parametrize("line, match", [
    ("0 0.5 0.5 0.2", r"a\.txt:2: expected five numbers"),
    ("0 0.5 x 0.2 0.2", r"a\.txt:2: expected five numbers"),
    ("0 0.5 0.5 -0.1 0.2", r"a\.txt:2: box width and height must be >= 0"),
    ("0 0.95 0.5 0.3 0.2", r"a\.txt:2: box .* lies outside the 200 x 400 image"),
])
def test_reader_names_the_file_and_line(tmp_path, line, match):
    f = tmp_path / "a.txt"
    f.write_text("0 0.5 0.5 0.1 0.1\n" + line + "\n")
    with pytest.raises(ValueError, match=match):
        read_yolo_boxes(f, (400, 200))


def _folder(tmp_path: Path, labels: dict, images=()) -> Path:
    (tmp_path / "images").mkdir(parents=True)
    (tmp_path / "labels").mkdir()
    for stem in images:
        img = np.full((120, 160, 3), (60, 140, 60), np.uint8)
        cv2.rectangle(img, (70, 20), (90, 110), (40, 60, 90), -1)        # a dark bar: a trunk
        cv2.imwrite(str(tmp_path / "images" / f"{stem}.png"), img)
    for stem, text in labels.items():
        (tmp_path / "labels" / f"{stem}.txt").write_text(text)
    return tmp_path


def test_folder_scores_every_photo_and_writes_overlays(tmp_path):
    d = _folder(tmp_path / "p", {"a": "0 0.5 0.54 0.125 0.75\n", "b": ""}, images=("a", "b"))
    s = evaluate_box_photos(d, "edgeflow", overlay_dir=tmp_path / "ov")
    # photo a: its bar found at the box's bottom; photo b shows the same bar unlabelled: a false alarm
    assert (s.frames, s.N, s.C, s.clean, s.F) == (2, 1, 1, 1, 1), s
    assert sorted(p.name for p in (tmp_path / "ov").iterdir()) == ["a.png", "b.png"]


def test_folder_refuses_a_label_without_an_image(tmp_path):
    d = _folder(tmp_path / "p", {"a": "", "c": ""}, images=("a",))
    with pytest.raises(ValueError, match=r"c\.txt: a label without an image"):
        evaluate_box_photos(d)


def test_folder_checks_every_label_before_detecting(tmp_path):
    d = _folder(tmp_path / "p", {"a": "", "b": "0 0.5 0.5\n"}, images=("a", "b"))
    with pytest.raises(ValueError, match=r"b\.txt:1: expected five numbers"):
        evaluate_box_photos(d)
