"""The gtsam end-of-run batch stages' default by the stream (session 10, slam._backend.resolve_batch_stages)."""

import numpy as np
import pytest

from slam import AssociationParams, SlamParams, ate_rmse, dead_reckoning
from slam._params import BATCH_DETECTION_FRACTION, resolve_batch_stages
from slam._world2d import run_world

STAGES = ("batch_landmark_rounds", "batch_merge_min_pairs")
BATCH_OFF = dict(batch_landmark_rounds=0, batch_merge_min_pairs=0)


def _stages(p):
    return tuple(getattr(p, k) for k in STAGES)


def test_none_resolves_on_for_bearing_only_and_off_with_ranges():
    assert _stages(SlamParams()) == (None, None), _stages(SlamParams())
    bo = resolve_batch_stages(SlamParams())
    assert _stages(bo) == (2, 3), _stages(bo)
    rb = resolve_batch_stages(SlamParams(use_range=True))
    assert _stages(rb) == (0, 0), _stages(rb)
    assert SlamParams().batch_landmarks.min_detection_fraction == BATCH_DETECTION_FRACTION == 0.3


def test_stated_stage_settings_are_kept():
    p = resolve_batch_stages(SlamParams(batch_landmark_rounds=1))
    assert _stages(p) == (1, 3), _stages(p)
    p = resolve_batch_stages(SlamParams(use_range=True, batch_merge_min_pairs=2))
    assert _stages(p) == (0, 2), _stages(p)
    off = SlamParams(**BATCH_OFF)
    assert resolve_batch_stages(off) is off


def test_resolve_batch_stages_bad_input_raises():
    with pytest.raises(TypeError, match="params: expected SlamParams"):
        resolve_batch_stages({"batch_landmark_rounds": 2})
    with pytest.raises(ValueError, match="SlamParams.batch_landmark_rounds"):
        SlamParams(batch_landmark_rounds=-1)


def test_the_default_runs_the_stages_on_a_bearing_only_world_and_off_is_one_setting_away(false_alarm_world):
    """On the small 30 %-false-alarm world (bearing-only): the default GraphSlam holds the resolved stages
    and creates landmarks from the unpaired detections at the end; ``BATCH_OFF`` runs none of them (no
    landmark created) and equals the session-9 default's run; both end below dead reckoning."""
    w = false_alarm_world(3)
    ap = AssociationParams(mode="auto", max_range_m=w.params.max_range_m)
    default = run_world(w, "gtsam", "auto", params=SlamParams(association=ap, initial_pose=tuple(w.poses[0])))
    assert _stages(default.params) == (2, 3), _stages(default.params)
    created = getattr(default, "batch_created", 0)
    print("created", created, "merges", getattr(default, "batch_merge_log", None))
    assert created > 0, "the default created no landmark at the end: the stages did not run"
    off = run_world(w, "gtsam", "auto", params=SlamParams(association=ap, initial_pose=tuple(w.poses[0]),
                                                           **BATCH_OFF))
    assert getattr(off, "batch_created", 0) == 0, off.batch_created
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    for name, b in (("default", default), ("off", off)):
        ate = ate_rmse(b.estimate().poses, w.poses)
        print(name, f"ATE {ate:.3f} m, dead reckoning {odo:.3f} m, {len(b.estimate().landmarks)} landmarks")
        assert ate < odo, f"{name}: ATE {ate:.3f} m, expected below dead reckoning {odo:.3f} m"
    assert np.isfinite(default.estimate().poses).all()


def test_with_ranges_the_default_runs_no_stage(false_alarm_world):
    """With ranges (use_range=True) the default resolves the stages off: no landmark is created at the end."""
    w = false_alarm_world(3)
    ap = AssociationParams(mode="auto", max_range_m=w.params.max_range_m)
    b = run_world(w, "gtsam", "auto", params=SlamParams(association=ap, initial_pose=tuple(w.poses[0]),
                                                         use_range=True))
    assert _stages(b.params) == (0, 0), _stages(b.params)
    assert getattr(b, "batch_created", 0) == 0, b.batch_created


def test_victoria_params_keep_the_stages_off_for_bearing_only_auto():
    """Victoria Park (session 10): bearing-only auto association pins the stages off; with ranges they are
    left to the default, which resolves them off; known association leaves them at the default."""
    from slam._victoria import victoria_params
    bo = victoria_params("auto", bearing_only=True)
    assert _stages(bo) == (0, 0), _stages(bo)
    rb = victoria_params("auto")
    assert _stages(resolve_batch_stages(rb)) == (0, 0), _stages(resolve_batch_stages(rb))
    assert _stages(victoria_params("known", bearing_only=True)) == (None, None)
