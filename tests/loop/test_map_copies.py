"""The forest map's end-of-run rules: a displaced copy of a nearer landmark, and a landmark its own bearings
place elsewhere, left out of the reported map; real trees on nearly shared rays kept."""
import math
from dataclasses import replace

import numpy as np
import pytest

from slam import Observation
from trunkslam._loop_params import LoopParams, ParallaxParams, ShadowParams
from trunkslam._map_resolve import parallax_landmarks, resolve_landmarks, shadowed_landmarks

SIGMA_B, SIGMA_R = 0.005, 0.3
SHADOW = dict(bearing_sigma_rad=math.radians(1.0), max_bearing_chi2=3.0, min_range_excess_m=1.0, co_sighting_deg=3.0)


def _sight(pose, xy, rng, range_factor=1.0):
    """Bearing and range of tree ``xy`` from ``pose``, with noise; the range ``range_factor`` times its length."""
    dx, dy = xy[0] - pose[0], xy[1] - pose[1]
    b = math.atan2(dy, dx) - pose[2] + rng.normal(0, SIGMA_B)
    return Observation(b, SIGMA_B, math.hypot(dx, dy) * range_factor + rng.normal(0, 0.1), SIGMA_R)


def _solved(poses, sightings, guess):
    """Each landmark where its own bearings and ranges put it (the back end's estimate at fixed poses)."""
    out = resolve_landmarks(poses, sightings, {lid: (np.asarray(g, float), np.eye(2) * 0.01) for lid, g in guess.items()})
    return out


def _poses(n=60, step=0.2):
    return np.array([[step * k, 0.0, 0.0] for k in range(n)])


def test_a_displaced_twin_behind_its_tree_is_left_out():
    """A robot drives 12 m along x past a tree 14 m ahead, 4 m to the left. In frames 20..39 (a third of
    them) its base was found up the trunk: those ranges are 40 % long, and the association made them a
    landmark of their own, which their ranges place about 3 m behind the tree. Its bearings point at the
    tree's landmark, its ranges are longer than that landmark's, and the two never share a frame: one
    landmark remains."""
    rng = np.random.default_rng(3)
    poses, tree = _poses(), np.array([14.0, 4.0])
    twin = list(range(20, 40))
    s = {1: [(k, _sight(p, tree, rng)) for k, p in enumerate(poses) if k not in twin],
         2: [(k, _sight(poses[k], tree, rng, 1.4)) for k in twin]}
    lms = _solved(poses, s, {1: tree, 2: tree + [3.0, 1.0]})
    behind = float(np.hypot(*(lms[2][0] - tree)))
    assert 2.0 < behind < 6.0, f"the twin should sit 2-6 m from the tree, got {behind:.2f} m"
    got = shadowed_landmarks(poses, s, lms, **SHADOW)
    assert got == {2: 1}, f"expected the twin 2 taken as a copy of 1, got {got}"
    assert parallax_landmarks(poses, s, {1: lms[1]}, 5.0, 1.0) == [], "the tree's own landmark was flagged"


def test_a_real_tree_behind_another_on_a_nearly_shared_ray_stays():
    """Two trees 3 m apart on one ray from the middle of the path (x = 6 m), never sighted in one frame
    (even frames the near one, odd frames the far one): over the 12 m of the path their bearings part by up
    to 14 degrees, so the far tree's bearings do not fit the near one and it stays."""
    rng = np.random.default_rng(5)
    poses = _poses()
    near = np.array([14.0, 4.0])
    u = (near - [6.0, 0.0]) / np.hypot(*(near - [6.0, 0.0]))
    far = near + 3.0 * u + [0.0, 0.05]
    s = {1: [(k, _sight(p, near, rng)) for k, p in enumerate(poses) if k % 2 == 0],
         2: [(k, _sight(p, far, rng)) for k, p in enumerate(poses) if k % 2 == 1]}
    lms = _solved(poses, s, {1: near, 2: far})
    assert shadowed_landmarks(poses, s, lms, **SHADOW) == {}, shadowed_landmarks(poses, s, lms, **SHADOW)
    assert parallax_landmarks(poses, s, lms, 5.0, 1.0) == [], parallax_landmarks(poses, s, lms, 5.0, 1.0)
    # Seen over the middle metre only, the far tree's bearings do fit the near one: then only a frame that
    # holds both trees tells them apart.
    mid = [k for k in range(25, 35)]
    s_mid = {1: [(k, o) for k, o in s[1] if k in mid], 2: [(k, o) for k, o in s[2] if k in mid]}
    assert shadowed_landmarks(poses, s_mid, lms, **SHADOW) == {2: 1}
    s_mid[2].append((26, _sight(poses[26], far, rng)))                     # one frame with both: two trees
    assert shadowed_landmarks(poses, s_mid, lms, **{**SHADOW, "co_sighting_deg": 5.0}) == {}


def test_a_copy_does_not_hide_a_third_landmark():
    """Landmark 2 is a copy of tree 1 (its ranges 30 % long); a real tree 3 stands 1.2 m behind where that
    copy sits, a little off the copy's rays, never sighted with either. Alone with the copy, tree 3 would be
    taken as the copy's copy; with tree 1 there, the copy is decided first (its bearings fit tree 1 best)
    and a landmark taken as a copy does not stand as another one's tree: tree 3 stays."""
    rng = np.random.default_rng(8)
    poses, tree = _poses(), np.array([14.0, 4.0])
    s = {1: [(k, _sight(poses[k], tree, rng)) for k in range(60) if k % 3 == 0],
         2: [(k, _sight(poses[k], tree, rng, 1.3)) for k in range(60) if k % 3 == 1]}
    lms = _solved(poses, s, {1: tree, 2: tree * 1.3})
    u = (lms[2][0] - [6.0, 0.0]) / np.hypot(*(lms[2][0] - [6.0, 0.0]))
    third = lms[2][0] + 1.2 * u + [0.0, 0.1]
    s[3] = [(k, _sight(poses[k], third, rng)) for k in range(60) if k % 3 == 2]
    lms.update(_solved(poses, {3: s[3]}, {3: third}))
    alone = shadowed_landmarks(poses, {2: s[2], 3: s[3]}, {2: lms[2], 3: lms[3]}, **SHADOW)
    assert alone == {3: 2}, f"without tree 1, tree 3 should fit the copy 2: got {alone}"
    got = shadowed_landmarks(poses, s, lms, **SHADOW)
    assert got == {2: 1}, f"expected only the copy 2 left out (of 1), got {got}"


def test_a_tree_read_long_everywhere_is_placed_elsewhere_by_its_bearings():
    """All of a tree's ranges 30 % long: its landmark sits metres behind the trunk, its ranges agree with
    it, and only its bearings' parallax over the path places it on the trunk."""
    rng = np.random.default_rng(11)
    poses = _poses()
    long_tree, clean = np.array([16.0, 2.0]), np.array([9.0, -3.0])
    s = {1: [(k, _sight(p, long_tree, rng, 1.3)) for k, p in enumerate(poses)],
         2: [(k, _sight(p, clean, rng)) for k, p in enumerate(poses)],
         3: [(k, Observation(0.3, SIGMA_B)) for k in range(5)]}             # one pose: no parallax, not judged
    lms = _solved(poses, {1: s[1], 2: s[2]}, {1: long_tree * 1.3, 2: clean})
    lms[3] = (np.array([9.0, 3.0]), np.eye(2))
    shift = float(np.hypot(*(lms[1][0] - long_tree)))
    assert shift > 2.0, f"the long-read landmark should sit metres behind the tree, got {shift:.2f} m"
    got = parallax_landmarks(poses, s, lms, 5.0, 1.0)
    assert got == [1], f"expected [1], got {got}"
    assert parallax_landmarks(poses, s, lms, 5.0, 50.0) == [], "a shift below min_shift_m was flagged"


def test_the_rules_check_their_parameters():
    poses = _poses(5)
    s = {1: [(0, Observation(0.1, SIGMA_B, 8.0, SIGMA_R))]}
    lms = {1: (np.array([8.0, 1.0]), np.eye(2))}
    for name in SHADOW:
        for bad in (-1.0, float("nan"), True):
            with pytest.raises(ValueError, match=name):
                shadowed_landmarks(poses, s, lms, **{**SHADOW, name: bad})
    with pytest.raises(ValueError, match="bearing_sigma_rad: expected a finite positive number"):
        shadowed_landmarks(poses, s, lms, **{**SHADOW, "bearing_sigma_rad": 0.0})
    with pytest.raises(ValueError, match="a frame outside the 5 poses"):
        shadowed_landmarks(poses, {1: [(5, s[1][0][1])]}, lms, **SHADOW)
    with pytest.raises(ValueError, match="poses: expected an array of shape"):
        shadowed_landmarks(poses[:, :2], s, lms, **SHADOW)
    with pytest.raises(ValueError, match="max_shift_sigma: expected a finite positive number"):
        parallax_landmarks(poses, s, lms, 0.0, 1.0)
    with pytest.raises(ValueError, match="min_shift_m: expected a finite number >= 0"):
        parallax_landmarks(poses, s, lms, 5.0, -1.0)
    with pytest.raises(ValueError, match="poses: expected an array of shape"):
        parallax_landmarks(poses[:, :2], s, lms, 5.0, 1.0)


def test_loop_params_check_the_copy_rules():
    assert LoopParams().resolve_shadowed is None and LoopParams().resolve_parallax is None
    d = LoopParams.dense_stand()
    assert (d.resolve_shadowed, d.resolve_parallax) == (ShadowParams(), ParallaxParams()), d
    for field, bad in (("bearing_sigma_deg", 0.0), ("max_bearing_chi2", -1.0), ("min_range_excess_m", -0.1),
                       ("co_sighting_deg", float("nan")), ("bearing_sigma_deg", True)):
        with pytest.raises(ValueError, match=f"ShadowParams.{field}: expected a finite number"):
            ShadowParams(**{field: bad})
    for field, bad in (("max_shift_sigma", 0.0), ("min_shift_m", -1.0), ("max_shift_sigma", float("inf"))):
        with pytest.raises(ValueError, match=f"ParallaxParams.{field}: expected a finite number"):
            ParallaxParams(**{field: bad})
    with pytest.raises(TypeError, match="resolve_shadowed: expected ShadowParams or None"):
        LoopParams(resolve_shadowed=5.0)
    with pytest.raises(TypeError, match="resolve_parallax: expected ParallaxParams or None"):
        LoopParams(resolve_parallax={"max_shift_sigma": 5.0})



def _scenarios():
    """The small ranged 2-D worlds of ``tests/slam/test_scenarios.py`` (its camera, pixel noise and helpers)."""
    import importlib.util
    import sys
    from pathlib import Path

    if "slam_scenarios" not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            "slam_scenarios", Path(__file__).resolve().parents[1] / "slam" / "test_scenarios.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules["slam_scenarios"] = mod
        spec.loader.exec_module(mod)
    return sys.modules["slam_scenarios"]


@pytest.mark.parametrize("seed", [2, 3, 5, 7])
def test_gtsam_own_association_with_a_third_of_a_trees_ranges_40_percent_long_maps_it_once(seed):
    """gtsam with its own association and the dense stand's back-end settings, on a ranged 2-D world seen
    through the simulator's camera (2 px of noise): a 15 m drive along +x past a tree at (14, 3), with the
    four trees beside the path of the scenario tests (one, at (12, 5), 2.8 m from it). In the middle third
    of the frames the tree's ranges read 40 % long (bases found up the trunk), and the association makes a
    second landmark of some of them, 1-2.5 m behind the tree. The copy rule leaves it out: one landmark
    within 2.5 m of the tree, and every other tree seen keeps its own."""
    from slam import make_backend
    from slam.datasets import World2D
    from trunkslam._loop_params import dense_stand_slam
    from trunkslam._map_resolve import landmark_sightings

    sc = _scenarios()
    trees = np.array([[14.0, 3.0]] + sc.SIDE)
    w = sc._ranged(sc._world(seed, trees, sc._straight((0.0, 0.0), (15.0, 0.0))), seed)
    n = len(w.poses)
    frames = [[replace(o, range=o.range * 1.4, sigma_range=o.sigma_range * 1.4)
               if o.landmark_id == 0 and o.has_range and n // 3 <= k < 2 * n // 3 else o for o in f]
              for k, f in enumerate(w.frames)]
    w = World2D(w.trees, w.poses, w.odometry, w.true_odometry, frames, w.params)
    p = dense_stand_slam()
    p = replace(p, association=replace(p.association, mode="auto", max_range_m=w.params.max_range_m),
                stream=replace(p.stream, initial_pose=tuple(w.poses[0])))
    b = make_backend("gtsam", p)
    handed = []
    for k in range(n):
        if k:
            b.predict(w.odometry[k - 1])
        obs = w.observations(k, known=False)
        handed += [(k, o) for o in obs]
        b.update(obs)
    b.finalize()
    est = b.estimate()
    own = landmark_sightings(b.assignments, handed)
    near = lambda lms: sorted(l for l, (xy, _) in lms.items() if np.hypot(*(xy - trees[0])) < 2.5)
    before = near(est.landmarks)
    got = shadowed_landmarks(est.poses, own, est.landmarks, **SHADOW)
    kept = {l: v for l, v in est.landmarks.items() if l not in got}
    print(f"seed {seed}: within 2.5 m of the tree {before}, copies {got}, kept {near(kept)}")
    assert len(before) == 2, f"expected the tree and its copy within 2.5 m of it, got landmarks {before}"
    assert len(near(kept)) == 1, f"expected one landmark within 2.5 m of the tree, got {near(kept)} (copies {got})"
    for j in sc._seen(w, 10)[1:]:
        d = min(np.hypot(*(xy - trees[j])) for xy, _ in kept.values())
        assert d < 1.0, f"tree {j} at {trees[j]} lost its landmark: nearest kept one {d:.2f} m away"
