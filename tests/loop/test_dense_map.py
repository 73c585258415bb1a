"""The dense stand's map rules: landmarks seen too few times, or whose ranges miss them, left out."""
import math

import numpy as np
import pytest

from slam import Observation
from trunkslam._loop_params import LoopParams
from trunkslam._map_resolve import few_sighting_landmarks, landmark_sightings, range_residual_landmarks

SIGMA_B, SIGMA_R = 0.005, 0.3


def _sight(pose, xy, rng, range_offset=0.0):
    """Bearing and range of tree ``xy`` from ``pose``, with noise; the range ``range_offset`` metres long."""
    dx, dy = xy[0] - pose[0], xy[1] - pose[1]
    b = math.atan2(dy, dx) - pose[2] + rng.normal(0, SIGMA_B)
    return Observation(b, SIGMA_B, math.hypot(dx, dy) + range_offset + rng.normal(0, 0.1), SIGMA_R)


def test_range_residual_landmarks_name_the_one_between_two_trees_on_a_ray():
    """A robot drives 6 m along x. Landmark 1 is one tree seen 30 times; landmark 2 took the sightings of
    two trees 3 m apart on nearly one ray, half and half, and sits between them: its ranges miss it by
    about 1.5 m, landmark 1's by the noise."""
    rng = np.random.default_rng(4)
    poses = np.array([[0.2 * k, 0.0, 0.0] for k in range(30)])
    near, far = np.array([10.0, 3.0]), np.array([13.0, 3.9])
    between = (near + far) / 2
    tree1 = np.array([8.0, -4.0])
    s = {1: [(k, _sight(p, tree1, rng)) for k, p in enumerate(poses)],
         2: [(k, _sight(p, near if k % 2 else far, rng)) for k, p in enumerate(poses)],
         3: [(k, Observation(0.3, SIGMA_B)) for k in range(5)]}          # bearings only: not judged
    lms = {1: (tree1, np.eye(2) * 0.01), 2: (between, np.eye(2) * 0.01), 3: (np.array([9.0, 3.0]), np.eye(2))}
    got = range_residual_landmarks(poses, s, lms, 0.8)
    assert got == [2], f"expected [2], got {got}"
    assert range_residual_landmarks(poses, s, lms, 2.0) == [], range_residual_landmarks(poses, s, lms, 2.0)
    e1 = np.median([abs(o.range - np.hypot(*(tree1 - poses[k, :2]))) for k, o in s[1]])
    assert e1 < 0.2, f"the clean tree's median |range residual| {e1:.3f} m, expected < 0.2"
    for bad in (0.0, -1.0, float("nan"), True, None):
        with pytest.raises(ValueError, match="max_residual_m: expected a positive number"):
            range_residual_landmarks(poses, s, lms, bad)
    with pytest.raises(ValueError, match="poses: expected an array of shape"):
        range_residual_landmarks(poses[:, :2], s, lms, 0.8)
    with pytest.raises(ValueError, match="frame 30 outside the 30 poses"):
        range_residual_landmarks(poses, {1: [(30, s[1][0][1])]}, lms, 0.8)


def test_landmark_sightings_group_the_serials_and_few_sighting_landmarks_count_them():
    o = Observation(0.1, SIGMA_B, 8.0, SIGMA_R)
    handed = [(k // 2, o) for k in range(12)]
    assign = {0: 5, 1: 7, 2: 5, 3: 5, 11: 9}
    s = landmark_sightings(assign, handed)
    assert {lid: [k for k, _ in v] for lid, v in s.items()} == {5: [0, 1, 1], 7: [0], 9: [5]}, s
    assert few_sighting_landmarks(s, 3) == [7, 9] and few_sighting_landmarks(s, 1) == []
    with pytest.raises(ValueError, match="serial 12 outside the 12 handed"):
        landmark_sightings({12: 1}, handed)
    for bad in (0, 2.5, True, None):
        with pytest.raises(ValueError, match="min_sightings: expected an integer >= 1"):
            few_sighting_landmarks(s, bad)


def test_loop_params_check_the_dense_stand_map_rules():
    assert LoopParams().resolve_min_sightings is None and LoopParams().resolve_max_range_residual_m is None
    d = LoopParams.dense_stand()
    assert (d.resolve_min_sightings, d.resolve_max_range_residual_m) == (8, 0.8), d
    assert LoopParams.dense_stand(resolve_min_sightings=None).resolve_min_sightings is None
    for bad in (0, -2, 3.0, True):
        with pytest.raises(ValueError, match="resolve_min_sightings"):
            LoopParams(resolve_min_sightings=bad)
    for bad in (0.0, -0.5, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="resolve_max_range_residual_m"):
            LoopParams(resolve_max_range_residual_m=bad)
