"""Head-on, collinear trees (session 10): negative information (AssociationParams.negative_min_misses) and the
ray-clash duplicate guard (promote_ray_clash_depth_m) in the online association."""

import math

import numpy as np
import pytest

from slam import AssociationParams, Observation
from slam._association import Associator, predict_observation

SIGMA = math.radians(0.5)     # the 2-D Monte Carlo's bearing sigma
P_POSE = np.eye(3) * 1e-8


def _at(pose, xy, sigma=SIGMA):
    return Observation(float(predict_observation(np.asarray(pose, dtype=float), np.asarray(xy, dtype=float))[0][0]),
                       sigma)


def _mapped(xy, P=np.eye(2) * 1e-3):
    return (np.asarray(xy, dtype=float), P, np.zeros((3, 2)))


def _drive_at(params, misses, extra_frames=()):
    """A landmark mapped 6 m ahead on the robot's ray, paired at step 0, then ``misses`` frames in which the
    robot (standing still, facing it) detects nothing, then one detection on that ray: the tree behind it,
    or the landmark itself. Returns the last frame's matches."""
    pose = np.zeros(3)
    lms = {0: _mapped([6.0, 0.0])}
    a = Associator(params)
    first = a.associate(0, pose, P_POSE, lms, [_at(pose, lms[0][0])])
    assert first.matches == [(0, 0)], f"step 0: {first.matches}, expected the landmark paired"
    for k in range(1, misses + 1):
        a.associate(k, pose, P_POSE, lms, list(extra_frames))
    return a, a.associate(misses + 1, pose, P_POSE, lms, [_at(pose, [11.0, 0.0])]).matches


def test_negative_information_sets_a_landmark_missed_in_view_aside():
    """Three frames with the landmark predicted 6 m ahead and no detection: with negative_min_misses=3 it is
    suspect and the next bearing on its ray (the tree 5 m behind) is not given to it; with 2 misses, or off,
    it is. (1 - P_D)^3 = 10^-3 for the Monte Carlo's P_D = 0.9.)"""
    on = AssociationParams(mode="auto", min_range_m=1.0, max_range_m=20.0, negative_min_misses=3)
    off = AssociationParams(mode="auto", min_range_m=1.0, max_range_m=20.0)
    a, got = _drive_at(on, 3)
    assert got == [], f"3 misses in view: got {got}, expected no pairing (suspect)"
    assert a.suspect_skips == 1, f"suspect skips: {a.suspect_skips}, expected 1"
    _, got = _drive_at(on, 2)
    assert got == [(0, 0)], f"2 misses: got {got}, expected the landmark still paired"
    _, got = _drive_at(off, 3)
    assert got == [(0, 0)], f"off (the default): got {got}, expected the landmark paired as before"


def test_negative_information_counts_only_in_view_and_expires_with_the_window():
    """Misses count only with the landmark predicted inside the view: turned 90 degrees away for 5 frames it
    stays gateable. After negative_window_steps without a pairing the suspicion lapses (a revisit). With a
    heading sigma of 10 degrees the landmark may be out of view (negative_view_sigmas=3): no miss counts."""
    p = AssociationParams(mode="auto", min_range_m=1.0, max_range_m=20.0, negative_min_misses=3,
                          negative_window_steps=10, fov_deg=60.0)
    a = Associator(p)
    lms = {0: _mapped([6.0, 0.0])}
    assert a.associate(0, np.zeros(3), P_POSE, lms, [_at(np.zeros(3), [6.0, 0.0])]).matches == [(0, 0)]
    away = np.array([0.0, 0.0, math.pi / 2])
    for k in range(1, 6):
        a.associate(k, away, P_POSE, lms, [])
    assert a._misses.get(0, 0) == 0, f"misses out of view: {a._misses.get(0)}, expected 0"
    got = a.associate(6, np.zeros(3), P_POSE, lms, [_at(np.zeros(3), [6.0, 0.0])]).matches
    assert got == [(0, 0)], f"after frames out of view: {got}, expected paired"
    for k in range(7, 10):                                   # 3 misses in view: suspect
        a.associate(k, np.zeros(3), P_POSE, lms, [])
    assert a._suspect(0, 10), "3 misses in view within the window: expected suspect"
    assert not a._suspect(0, 6 + 11), "11 steps after the last pairing (window 10): expected not suspect"
    got = a.associate(17, np.zeros(3), P_POSE, lms, [_at(np.zeros(3), [6.0, 0.0])]).matches
    assert got == [(0, 0)], f"a revisit after the window: {got}, expected paired"
    # a lost robot (heading sigma 10 degrees: 3 sigma = 30 > 27 degrees of margin) counts no miss: no suspect
    lost = np.diag([1e-4, 1e-4, math.radians(10.0) ** 2])
    a = Associator(p)
    assert a.associate(0, np.zeros(3), lost, lms, [_at(np.zeros(3), [6.0, 0.0])]).matches == [(0, 0)]
    for k in range(1, 5):
        a.associate(k, np.zeros(3), lost, lms, [])
    assert a._misses.get(0, 0) == 0, f"misses with a 10-degree heading sigma: {a._misses.get(0)}, expected 0"
    a = Associator(AssociationParams(mode="auto", min_range_m=1.0, max_range_m=20.0, negative_min_misses=3,
                                     negative_view_sigmas=0.0))
    a.associate(0, np.zeros(3), lost, lms, [_at(np.zeros(3), [6.0, 0.0])])
    for k in range(1, 5):
        a.associate(k, np.zeros(3), lost, lms, [])
    assert a._misses.get(0, 0) == 4, f"negative_view_sigmas=0: misses {a._misses.get(0)}, expected 4"
    for name, v in (("negative_min_misses", 0), ("negative_min_misses", 2.5), ("negative_window_steps", 0),
                    ("negative_fov_margin_deg", -1.0), ("negative_range_margin_m", math.nan)):
        with pytest.raises(ValueError, match=name):
            AssociationParams(**{name: v})


def _collinear_track(params):
    """Tree T at (10, 0); the robot at (0, -3), (0, -1.5), (0, 0) facing +x (parallax 16.7 degrees at T). A
    landmark is mapped at (6, 0.25): on the current ray to T (0.25 m off it) but outside the gate of the
    last bearing (2.4 degrees off, d2 ~ 20), 4 m short of T along the ray and outside the 2-D clash test
    (depth sigma 0.5 m). Returns the associator and the new landmarks of the three frames."""
    T = np.array([10.0, 0.0])
    lms = {0: _mapped([6.0, 0.25], np.diag([0.25, 4e-4]))}
    a = Associator(params)
    new = []
    for k, y in enumerate((-3.0, -1.5, 0.0)):
        pose = np.array([0.0, y, 0.0])
        r = a.associate(k, pose, P_POSE, lms, [_at(pose, T)])
        assert r.matches == [], f"step {k}: the bearing on T paired with {r.matches}, expected none"
        new += r.new_landmarks
    return a, new


def test_ray_clash_keeps_a_track_on_a_mapped_landmarks_ray_out_of_the_map():
    """The candidate of T is on the mapped landmark's ray from the current pose: with
    promote_ray_clash_depth_m=5 (depth offset 4 m) it is not promoted but kept; off, or with 3 m, it is
    promoted (at T)."""
    base = dict(mode="auto", min_range_m=1.0, max_range_m=20.0)
    a, new = _collinear_track(AssociationParams(**base, promote_ray_clash_depth_m=5.0))
    assert new == [], f"ray clash 5 m: {len(new)} new landmarks, expected none"
    assert a.ray_clashes == 1, f"ray clashes: {a.ray_clashes}, expected 1"
    assert a.n_candidates == 1 and a.rejected_candidates == 0, \
        f"{a.n_candidates} tracks, {a.rejected_candidates} rejected: expected the track kept for more parallax"
    for kw in ({}, {"promote_ray_clash_depth_m": 3.0}):
        a, new = _collinear_track(AssociationParams(**base, **kw))
        assert len(new) == 1, f"{kw or 'off'}: {len(new)} new landmarks, expected 1"
        err = float(np.hypot(*(new[0].xy - [10.0, 0.0])))
        assert err < 0.05, f"{kw or 'off'}: new landmark {new[0].xy} is {err:.3f} m from T, expected < 0.05"
        assert a.ray_clashes == 0, f"{kw or 'off'}: ray clashes {a.ray_clashes}, expected 0"
    with pytest.raises(ValueError, match="promote_ray_clash_depth_m"):
        AssociationParams(promote_ray_clash_depth_m=0.0)


def test_a_suspect_landmark_does_not_block_a_new_one():
    """The same collinear track with the mapped landmark suspect (paired at step 0, then missed in view in the
    track's three frames, negative_min_misses=3, the fov margin 0 and no sigma margin so that it is in view
    at 28 degrees from (0, -3)): the ray clash does not count it and T enters the map."""
    p = AssociationParams(mode="auto", min_range_m=1.0, max_range_m=20.0, promote_ray_clash_depth_m=5.0,
                          negative_min_misses=3, negative_fov_margin_deg=0.0, negative_view_sigmas=0.0)
    T = np.array([10.0, 0.0])
    lms = {0: _mapped([6.0, 0.25], np.diag([0.25, 4e-4]))}
    a = Associator(p)
    assert a.associate(0, np.zeros(3), P_POSE, lms, [_at(np.zeros(3), lms[0][0])]).matches == [(0, 0)]
    new = []
    for k, y in enumerate((-3.0, -1.5, 0.0), start=1):
        pose = np.array([0.0, y, 0.0])
        new += a.associate(k, pose, P_POSE, lms, [_at(pose, T)]).new_landmarks
    assert a._suspect(0, 3), f"misses {a._misses.get(0)}: expected the landmark suspect"
    assert len(new) == 1 and a.ray_clashes == 0, \
        f"{len(new)} new landmarks, {a.ray_clashes} ray clashes: expected T promoted, no clash"


def test_landmark_ambiguity_margin_refuses_a_landmark_with_two_trees_in_its_gate():
    """Two trees 8 and 14 m ahead on nearly one ray (bearings 0 and 2 degrees), a landmark mapped at 10 m,
    0.5 degrees, and a heading sigma of 3 degrees (its gate spans both: d2 = 0.03 and 0.25). With
    gate_landmark_ambiguity_margin=4 it gets neither (both detections left for the candidate tracks);
    off it takes the nearer bearing. With a heading sigma of 5 degrees and the second detection 12 degrees
    off (d2 = 0.01 and 5.2, inside the 0.99 gate of 6.63 but 5.2 apart) it takes the first."""
    pose = np.zeros(3)
    P = np.diag([1e-4, 1e-4, math.radians(3.0) ** 2])
    lms = {0: _mapped(10.0 * np.array([math.cos(math.radians(0.5)), math.sin(math.radians(0.5))]), np.eye(2) * 1e-4)}
    near, behind = [8.0, 0.0], 14.0 * np.array([math.cos(math.radians(2.0)), math.sin(math.radians(2.0))])
    obs = [_at(pose, near), _at(pose, behind)]
    on = Associator(AssociationParams(mode="auto", max_range_m=20.0, gate_landmark_ambiguity_margin=4.0))
    r = on.associate(0, pose, P, lms, obs)
    assert r.matches == [] and sorted(r.pending) == [0, 1], \
        f"margin 4: matches {r.matches}, pending {r.pending}; expected no match, both pending"
    assert on.ambiguous_landmarks == 1, f"ambiguous landmarks: {on.ambiguous_landmarks}, expected 1"
    r = Associator(AssociationParams(mode="auto", max_range_m=20.0)).associate(0, pose, P, lms, obs)
    assert r.matches == [(0, 0)], f"off: {r.matches}, expected the nearer bearing (0) paired"
    P_wide = np.diag([1e-4, 1e-4, math.radians(5.0) ** 2])
    far = 14.0 * np.array([math.cos(math.radians(12.0)), math.sin(math.radians(12.0))])
    r = on.associate(1, pose, P_wide, lms, [_at(pose, near), _at(pose, far)])
    assert r.matches == [(0, 0)], f"second detection 12 degrees off: {r.matches}, expected (0, 0)"
    r = on.associate(2, pose, P, lms, [_at(pose, near)])
    assert r.matches == [(0, 0)], f"one detection: {r.matches}, expected (0, 0)"
    with pytest.raises(ValueError, match="gate_landmark_ambiguity_margin"):
        AssociationParams(gate_landmark_ambiguity_margin=0.0)
