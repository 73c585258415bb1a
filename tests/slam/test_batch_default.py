"""The factor graph's end-of-run batch stages by the kind of stream: on with the bearing-only preset, off with
the ranged one."""

from dataclasses import replace

import numpy as np
import pytest

from slam import AssociationParams, BatchLandmarkParams, EndOfRunParams, SlamParams, ate_rmse, dead_reckoning
from slam._end_of_run import BATCH_DETECTION_FRACTION
from slam.datasets import run_world


def _stages(p):
    return p.end_of_run.batch_landmark_rounds, p.end_of_run.merge_min_pairs


def _off(p):
    return replace(p, end_of_run=replace(p.end_of_run, batch_landmark_rounds=0, merge_min_pairs=0))


def test_batch_landmarks_detection_fraction_and_bad_values():
    assert SlamParams().end_of_run.batch_landmarks.min_detection_fraction == BATCH_DETECTION_FRACTION == 0.3
    assert BatchLandmarkParams().min_detection_fraction == 0.5
    with pytest.raises(ValueError, match="EndOfRunParams.batch_landmark_rounds"):
        EndOfRunParams(batch_landmark_rounds=-1)


def test_the_bearing_only_preset_runs_the_stages_and_off_is_one_setting_away(false_alarm_world):
    """On the small 30 %-false-alarm world (bearing-only): the bearing-only preset runs the stages and creates
    landmarks from the unpaired detections at the end; with the stages off none is created; both end below
    dead reckoning."""
    w = false_alarm_world(3)
    ap = AssociationParams(mode="auto", max_range_m=w.params.max_range_m)
    default = run_world(w, "gtsam", "auto", params=SlamParams.bearing_only(ap, initial_pose=tuple(w.poses[0])))
    assert _stages(default.params) == (2, 3), _stages(default.params)
    created = getattr(default, "batch_created", 0)
    print("created", created, "merges", getattr(default, "batch_merge_log", None))
    assert created > 0, "the default created no landmark at the end: the stages did not run"
    off = run_world(w, "gtsam", "auto", params=_off(SlamParams.bearing_only(ap, initial_pose=tuple(w.poses[0]))))
    assert getattr(off, "batch_created", 0) == 0, off.batch_created
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    for name, b in (("default", default), ("off", off)):
        ate = ate_rmse(b.estimate().poses, w.poses)
        print(name, f"ATE {ate:.3f} m, dead reckoning {odo:.3f} m, {len(b.estimate().landmarks)} landmarks")
        assert ate < odo, f"{name}: ATE {ate:.3f} m, expected below dead reckoning {odo:.3f} m"
    assert np.isfinite(default.estimate().poses).all()


def test_the_ranged_preset_runs_no_stage(false_alarm_world):
    """The ranged preset runs no stage: no landmark is created at the end."""
    w = false_alarm_world(3)
    ap = AssociationParams(mode="auto", max_range_m=w.params.max_range_m)
    b = run_world(w, "gtsam", "auto", params=SlamParams.ranged(ap, initial_pose=tuple(w.poses[0])))
    assert _stages(b.params) == (0, 0), _stages(b.params)
    assert getattr(b, "batch_created", 0) == 0, b.batch_created
