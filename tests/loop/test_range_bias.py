"""Per-landmark range biases in the gtsam back end and the closed loop's map re-solve."""
import math
from dataclasses import replace

import numpy as np
import pytest
from gtsam.symbol_shorthand import B

from slam import AssociationParams, Observation
from slam import GraphParams, SlamParams, make_backend
from slam._types import compose
from trunkslam._map_resolve import rangeless_landmarks, resolve_landmarks, short_range_landmarks

TREES = np.array([[4.0, 9.0], [-6.0, -7.0], [0.5, 0.0]])
BIASED = 2                                  # this tree's ranges all read BIAS metres long
BIAS = 1.5
SIGMA_B, SIGMA_R = 0.005, 0.15              # bearing (rad) and range (m) noise of the sightings


def _drive(range_bias_sigma_m, seed=3, steps=160, bias=BIAS):
    """A 2-D robot on a circle of radius 5 m around the biased tree, twice, seeing every tree within 20 m
    with bearing and range (known association), the biased tree's ranges ``bias`` metres long; returns
    the back end, the true poses and its estimate."""
    rng = np.random.default_rng(seed)
    sp = SlamParams.ranged(AssociationParams(mode="known"), initial_pose=(5.0, 0.0, math.pi / 2))
    sp = replace(sp, graph=replace(sp.graph, range_bias_sigma_m=range_bias_sigma_m))
    be = make_backend("gtsam", sp, landmark_ids=range(len(TREES)))
    dth = 4 * math.pi / steps
    step = (2 * 5.0 * math.sin(dth / 2), 0.0, dth)       # chord of the circle, in the robot frame
    Q = np.diag([0.02 ** 2, 0.02 ** 2, 0.01 ** 2])
    truth = [np.array(sp.stream.initial_pose)]
    for k in range(steps + 1):
        if k > 0:
            truth.append(compose(truth[-1], step))
            be.predict(np.asarray(step) + rng.multivariate_normal(np.zeros(3), Q), Q)
        x = truth[-1]
        obs = []
        for j, (tx, ty) in enumerate(TREES):
            dx, dy = tx - x[0], ty - x[1]
            r = math.hypot(dx, dy)
            if r > 20.0:
                continue
            b = math.atan2(dy, dx) - x[2] + rng.normal(0, SIGMA_B)
            z = r + rng.normal(0, SIGMA_R) + (bias if j == BIASED else 0.0)
            obs.append(Observation(b, SIGMA_B, z, SIGMA_R, landmark_id=j))
        be.update(obs)
    be.finalize()
    return be, np.array(truth), be.estimate()


def test_range_bias_variable_absorbs_a_biased_tree():
    be0, truth, est0 = _drive(None)
    be1, _, est1 = _drive(0.5)
    ate0 = float(np.sqrt(np.mean(np.sum((est0.poses[:, :2] - truth[:, :2]) ** 2, axis=1))))
    ate1 = float(np.sqrt(np.mean(np.sum((est1.poses[:, :2] - truth[:, :2]) ** 2, axis=1))))
    assert ate1 < 0.5 * ate0, f"ATE with range biases {ate1:.3f} m, without {ate0:.3f} m: expected below half"
    vals = be1.values()
    b = [vals.atDouble(B(j)) for j in range(len(TREES))]
    assert abs(b[BIASED] - BIAS) < 0.3, f"estimated bias of the biased tree {b[BIASED]:.2f} m, expected {BIAS}"
    others = [abs(v) for j, v in enumerate(b) if j != BIASED]
    assert max(others) < 0.2, f"biases of the unbiased trees {np.round(b, 2)}, expected |b| < 0.2 m"
    err = np.hypot(*(est1.landmarks[BIASED][0] - TREES[BIASED]))
    assert err < 0.3, f"biased tree mapped {err:.2f} m from the truth with its bias free, expected < 0.3 m"
    assert not be0.values().exists(B(BIASED)), "the default graph has no range-bias keys"


def test_range_bias_is_off_by_default_and_checked():
    assert SlamParams().graph.range_bias_sigma_m is None and SlamParams.ranged().graph.range_bias_sigma_m is None
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="GraphParams.range_bias_sigma_m"):
            GraphParams(range_bias_sigma_m=bad)


def test_resolve_landmarks_recovers_a_displaced_landmark():
    rng = np.random.default_rng(0)
    poses = np.column_stack([np.linspace(0, 10, 30), np.zeros(30), np.zeros(30)])
    tree = np.array([12.0, 4.0])
    s = []
    for k, p in enumerate(poses):
        dx, dy = tree - p[:2]
        s.append((k, Observation(math.atan2(dy, dx) + rng.normal(0, 0.002), 0.002,
                                 math.hypot(dx, dy) + rng.normal(0, 0.05), 0.05)))
    cov = np.eye(2) * 0.3
    out = resolve_landmarks(poses, {7: s}, {7: (tree + [1.5, -1.0], cov), 8: (np.array([1.0, 1.0]), cov)})
    err = np.hypot(*(out[7][0] - tree))
    assert err < 0.05, f"re-solved landmark {out[7][0]} is {err:.3f} m from {tree}, expected < 0.05 m"
    np.testing.assert_array_equal(out[7][1], cov)
    np.testing.assert_array_equal(out[8][0], [1.0, 1.0])            # no sightings: unchanged
    with pytest.raises(ValueError, match="poses: expected an array of shape"):
        resolve_landmarks(poses[:, :2], {7: s}, {7: (tree, cov)})
    with pytest.raises(ValueError, match="outside the 5 poses"):
        resolve_landmarks(poses[:5], {7: s}, {7: (tree, cov)})


def test_map_sightings_moves_each_landmark_to_its_axis_by_the_median_radius():
    """Ranges measured to a trunk's foot (its near surface) are moved by the landmark's median radius;
    one sighting whose width gave a wrong radius does not move it; the re-solve's sigma replaces the
    back end's; with ranges already at the axis nothing moves."""
    from trunkslam._map_resolve import map_sightings

    R, R_wrong = 0.3, 2.0
    handed, handed_map, assignments = [], [], {}
    for i, r in enumerate([8.0, 10.0, 12.0, 14.0, 16.0]):
        handed.append((i, Observation(0.1, 0.01, r, 0.1 * r)))
        handed_map.append(Observation(0.1, 0.01, r + (R_wrong if i == 4 else R), 0.025 * r))
        assignments[i] = 7
    handed.append((5, Observation(-0.2, 0.01)))                     # bearing only: kept as it is
    handed_map.append(Observation(-0.2, 0.01))
    assignments[5] = 7
    out = map_sightings(assignments, handed, handed_map)
    assert [k for k, _ in out[7]] == [0, 1, 2, 3, 4, 5]
    moved = np.array([o.range - h.range for (_, o), (_, h) in zip(out[7][:5], handed[:5])])
    np.testing.assert_allclose(moved, R, atol=1e-12, err_msg=f"offsets {moved}, expected the median radius {R}")
    sig = [o.sigma_range for _, o in out[7][:5]]
    np.testing.assert_allclose(sig, [0.025 * r for r in (8, 10, 12, 14, 16)], err_msg=f"sigmas {sig}")
    assert not out[7][5][1].has_range and out[7][5][1].bearing == -0.2
    same = map_sightings(assignments, handed, handed_map, ranges_at_axis=True)
    moved0 = [o.range - h.range for (_, o), (_, h) in zip(same[7][:5], handed[:5])]
    assert moved0 == [0.0] * 5, f"ranges already at the axis moved by {moved0}"
    with pytest.raises(ValueError, match="handed_map: expected one observation per handed one"):
        map_sightings(assignments, handed, handed_map[:-1])


def test_loop_params_check_the_resolve_range_fraction():
    from trunkslam._closed_loop import LoopParams

    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="resolve_range_sigma_fraction"):
            LoopParams(resolve_range_sigma_fraction=bad)


def test_range_biases_name_the_landmark_whose_ranges_are_short():
    """A tree whose ranges all read 1.5 m short (bases found on the ground in front of it) is the one
    landmark below -0.5 m; the same tree read 1.5 m long is not judged; without biases there are none."""
    be, _, _ = _drive(0.5, bias=-BIAS)
    b = be.range_biases()
    assert sorted(b) == list(range(len(TREES))), f"biases of {sorted(b)}, expected every tree"
    assert abs(b[BIASED] + BIAS) < 0.3, f"bias of the short tree {b[BIASED]:.2f} m, expected {-BIAS}"
    assert short_range_landmarks(b, 0.5) == [BIASED], f"unresolved {short_range_landmarks(b, 0.5)} from {b}"
    long_be, _, _ = _drive(0.5, bias=BIAS)
    assert short_range_landmarks(long_be.range_biases(), 0.5) == [], long_be.range_biases()
    plain, _, _ = _drive(None)
    assert plain.range_biases() == {}, plain.range_biases()


def test_short_range_landmarks_checks_its_inputs():
    assert short_range_landmarks({1: -0.6, 2: -0.4, 3: 2.0, 4: -3.0}, 0.5) == [1, 4]
    assert short_range_landmarks({}, 0.0) == []
    for bad in (-0.1, float("nan"), True, "0.5"):
        with pytest.raises(ValueError, match="max_short_m: expected a number of metres >= 0"):
            short_range_landmarks({1: -1.0}, bad)
    with pytest.raises(ValueError, match="biases: expected finite range biases"):
        short_range_landmarks({1: float("nan")}, 0.5)


def test_loop_params_check_the_short_range_limit():
    from trunkslam._closed_loop import LoopParams

    assert LoopParams().resolve_max_short_range_m == 0.5 and LoopParams(resolve_max_short_range_m=None)
    for bad in (-0.1, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="resolve_max_short_range_m"):
            LoopParams(resolve_max_short_range_m=bad)


def test_rangeless_landmarks_are_those_seen_mostly_without_a_range():
    """A landmark most of whose sightings have no range (bases at or above the horizon) is named; one
    with half or more ranged, or without sightings, is not."""
    ranged, bare = Observation(0.1, 0.01, 8.0, 0.4), Observation(0.1, 0.01)
    s = {1: [(0, bare)] * 5 + [(1, ranged)] * 2,          # 2 of 7 ranged
         2: [(0, bare)] * 3 + [(1, ranged)] * 3,          # half
         3: [(0, ranged)] * 4, 4: []}
    assert rangeless_landmarks(s, 0.5) == [1], rangeless_landmarks(s, 0.5)
    assert rangeless_landmarks(s, 0.0) == [] and rangeless_landmarks(s, 1.0) == [1, 2]
    for bad in (-0.1, 1.5, float("nan"), None):
        with pytest.raises(ValueError, match="min_ranged_fraction: expected a fraction in"):
            rangeless_landmarks(s, bad)
    from trunkslam._closed_loop import LoopParams

    assert LoopParams().resolve_min_ranged_fraction == 0.5
    for bad in (-0.1, 1.5, float("nan"), True):
        with pytest.raises(ValueError, match="resolve_min_ranged_fraction"):
            LoopParams(resolve_min_ranged_fraction=bad)
