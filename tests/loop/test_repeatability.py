import math

import numpy as np
import pytest

from landmarks import Trunk
from landmarks._repeatability import RepeatabilityParams, repeatability_summary, sightings, write_repeatability


def _fake_trunk(t, du=0.0):
    """A detection lying on a labelled trunk, base shifted by du pixels."""
    (bu, bv), (tu, tv) = t["base_uv"], t["top_uv"]
    left = np.array([[tu - 2, tv], [bu - 2 + du, bv]])
    right = np.array([[tu + 2, tv], [bu + 2 + du, bv]])
    return Trunk((bu + du, bv), (tu, tv), left, right, 4.0, 1.0)


def test_perfect_detections_give_rate_one_and_zero_error(small_run, tmp_path):
    dets = [[_fake_trunk(t) for t in small_run.labels(i)["trunks"] if t["salient"]]
            for i in range(small_run.n_frames)]
    rec = sightings(small_run, dets)
    assert rec, "the test run should have salient trunks"
    s = repeatability_summary(rec)
    assert s["overall"]["detection_rate"] == 1.0, s["overall"]
    assert s["overall"]["base_err_px_median"] < 1e-9, s["overall"]
    assert s["overall"]["bearing_err_deg_median"] < 0.1, s["overall"]
    md = write_repeatability(tmp_path, s, rec, title="perfect")
    assert md.exists() and (tmp_path / "repeatability.png").exists()


def test_shifted_detections_report_the_shift_and_missing_ones_lower_the_rate(small_run):
    dets = []
    for i in range(small_run.n_frames):
        sal = [t for t in small_run.labels(i)["trunks"] if t["salient"]]
        dets.append([_fake_trunk(t, du=2.0) for t in sal[: max(len(sal) - 1, 0)]])
    rec = sightings(small_run, dets)
    s = repeatability_summary(rec)
    det = [r for r in rec if r["detected"]]
    assert det and all(abs(r["base_err_px"] - 2.0) < 1e-6 for r in det), [r["base_err_px"] for r in det][:5]
    expected_rate = len(det) / len(rec)
    assert s["overall"]["detection_rate"] == pytest.approx(expected_rate)
    assert s["overall"]["detection_rate"] < 1.0
    # 2 px to the right is a bearing to the right (negative): about atan(2 / fx)
    b = np.median([r["bearing_err_deg"] for r in det])
    assert b == pytest.approx(-math.degrees(math.atan(2.0 / small_run.camera.fx)), abs=0.05), b


def test_bad_inputs(small_run):
    with pytest.raises(ValueError, match="one list per frame"):
        sightings(small_run, [[]])
    with pytest.raises(ValueError, match="range_bins_m"):
        RepeatabilityParams(range_bins_m=(5.0, 1.0))
