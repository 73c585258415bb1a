"""The detector evaluation of docs/formats.md on hand-built masks and labels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from landmarks._evaluate import (
    DetectorScore,
    EvalParams,
    FrameResult,
    evaluate_frame,
    evaluate_photo_frame,
    overlap_matrix,
    photo_ground_truth,
)


def frame():
    m = np.zeros((200, 300), np.uint16)
    m[20:181, 50:71] = 1  # tree 0, salient, base (60, 180), width 21
    m[40:161, 150:161] = 3  # tree 2, visible but not salient
    m[30:191, 230:261] = 6  # tree 5, salient, base (245, 190), width 31
    labels = {"frame": 0, "trunks": [
        {"tree_id": 0, "base_uv": [60.0, 180.0], "width_px": 21.0, "salient": True},
        {"tree_id": 2, "base_uv": [155.0, 160.0], "width_px": 11.0, "salient": False},
        {"tree_id": 5, "base_uv": [245.0, 190.0], "width_px": 31.0, "salient": True},
    ]}
    return m, labels


def test_overlap_counts_points_within_3px_of_the_mask():
    m, _ = frame()
    # a vertical segment 3 px left of tree 0's left edge (u = 47): on the dilated mask
    O = overlap_matrix([((47.0, 180.0), (47.0, 20.0))], m, [0, 2, 5])
    assert O[0, 0] == 1.0 and O[0, 1] == 0 and O[0, 2] == 0, O
    O = overlap_matrix([((46.0, 180.0), (46.0, 20.0))], m, [0])  # 4 px away: off
    assert O[0, 0] == 0.0
    # half the points on the trunk: from v = 180 down to v = 340 (outside the image below)
    O = overlap_matrix([((60.0, 339.0), (60.0, 20.0))], m, [0])
    assert abs(O[0, 0] - 0.5) <= 0.05 + 1e-9, O


def test_frame_counts_C_F_M_clean_noisy():
    m, labels = frame()
    dets = [
        ((61.0, 178.0), (60.0, 25.0)),  # tree 0, clean (2.2 px < 10.5)
        ((60.0, 150.0), (60.0, 30.0)),  # tree 0 again: false alarm (one-to-one)
        ((155.0, 160.0), (155.0, 45.0)),  # non-salient tree 2: ignored
        ((120.0, 190.0), (120.0, 20.0)),  # background: false alarm
    ]
    r = evaluate_frame(dets, m, labels)
    assert (r.N, r.C, r.F, r.M, r.clean, r.noisy) == (2, 1, 2, 1, 1, 0), r
    assert r.assigned[0] == 0 and r.assigned[2] == 2 and r.assigned[1] == -1


def test_hungarian_prefers_the_one_to_one_assignment():
    m, labels = frame()
    # two detections fully on tree 5: one correct, one false alarm; the tie goes to the nearer base
    dets = [((245.0, 100.0), (245.0, 30.0)), ((245.0, 185.0), (245.0, 40.0))]
    r = evaluate_frame(dets, m, labels)
    assert r.C == 1 and r.F == 1 and r.M == 1
    assert r.correct == [1] and r.clean == 1 and r.noisy == 0, r


def test_score_rates():
    s = DetectorScore(method="x", N=10, C=8, F=2, M=2, clean=6, noisy=2)
    assert s.recall == 0.8 and s.false_alarm == 0.2 and s.miss == 0.2
    assert abs(s.precision - 0.8) < 1e-12 and abs(s.f1 - 0.8) < 1e-12 and s.clean_rate == 0.75
    assert np.isnan(DetectorScore().recall)


def test_labels_are_validated():
    m, _ = frame()
    with pytest.raises(ValueError, match="trunks"):
        evaluate_frame([], m, {"frame": 0})


def test_photo_variant_counts_false_alarms_only_near_annotations():
    tm = np.zeros((300, 200), bool)
    tm[50:251, 80:111] = True  # one annotated trunk: 31 px wide, bottom row 250
    tm[10:15, 10:15] = True  # a 25 px blob: not salient
    lab, labels = photo_ground_truth(tm, EvalParams())
    sal = [t for t in labels["trunks"] if t["salient"]]
    assert len(sal) == 1 and sal[0]["base_uv"] == [95.0, 250.0] and sal[0]["width_px"] == 31.0
    dets = [
        ((95.0, 249.0), (95.0, 60.0)),  # correct and clean
        ((96.0, 200.0), (96.0, 70.0)),  # second detection of the trunk: false alarm
        ((100.0, 40.0), (100.0, 0.0)),  # above it, inside its columns: false alarm
        ((170.0, 290.0), (170.0, 100.0)),  # elsewhere, not annotated: not counted
    ]
    r = evaluate_photo_frame(dets, tm)
    assert (r.N, r.C, r.F, r.M, r.clean) == (1, 1, 2, 0, 1), r


def test_a_trunk_masked_in_two_pieces_is_found_per_photo_and_its_base_judged_on_the_lower_piece():
    tm = np.zeros((300, 200), bool)
    tm[30:121, 80:111] = True  # upper piece, bottom row 120
    tm[131:251, 82:113] = True  # lower piece (a branch crosses rows 121..130), the trunk's base at row 250
    cases = {  # detections -> (pieces correct, photos found, base clean)
        "upper piece only": ([((95.0, 120.0), (95.0, 40.0))], 1, 1, 0),
        "base of the lower piece": ([((97.0, 249.0), (97.0, 140.0))], 1, 1, 1),
        "lower piece, base 40 px up": ([((97.0, 210.0), (97.0, 140.0))], 1, 1, 0),
        "nothing": ([], 0, 0, 0),
    }
    s = DetectorScore(method="x")
    for name, (dets, C, found, clean) in cases.items():
        r = evaluate_photo_frame(dets, tm)
        one = DetectorScore(method="x")
        one.add(r)
        got = (r.N, r.C, one.photos_annotated, one.photos_found, one.photos_base_clean)
        assert got == (2, C, 1, found, clean), f"{name}: (N, C, photos, found, base clean) {got}, expected {(2, C, 1, found, clean)}"
        s.add(r)
    assert (s.photo_found_rate, s.photo_base_clean_rate) == (0.75, 1 / 3), (s.photo_found_rate, s.photo_base_clean_rate)
    assert np.isnan(DetectorScore().photo_found_rate) and np.isnan(DetectorScore().photo_base_clean_rate)


def test_frames_of_a_run_count_no_photos():
    s = DetectorScore(method="x")
    s.add(FrameResult(N=2, C=1))
    assert s.photos_annotated == 0 and np.isnan(s.photo_found_rate)
    assert not {k for k in s.to_dict() if k.startswith("photo")}, s.to_dict()
    s.add(FrameResult(N=1, C=0, base_tree=0))
    assert s.to_dict()["photo_found_rate"] == 0.0 and s.to_dict()["photo_base_clean_rate"] is None, s.to_dict()


CHERRY = Path(__file__).resolve().parents[3] / "shared" / "data" / "cherry"


@pytest.mark.skipif(not (CHERRY / "masks").is_dir(), reason="../shared/data/cherry is absent")
def test_cherry_masks_give_one_salient_trunk_each():
    import cv2

    from landmarks._color_fit import trunk_mask_from_array

    masks = sorted((CHERRY / "masks").glob("*.png"))[:5]
    assert masks, "no masks in the cherry folder"
    for mp in masks:
        raw = cv2.cvtColor(cv2.imread(str(mp), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        _, labels = photo_ground_truth(trunk_mask_from_array(raw))
        sal = [t for t in labels["trunks"] if t["salient"]]
        assert len(sal) >= 1, f"{mp.name}: no salient trunk component"
