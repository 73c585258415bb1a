"""SlamParams.ekf_match_window_steps / ekf_redecide (session 10): a match tested against the landmark's
recent sightings in the dead-reckoned frame, and the bounded-lag re-decision (slam._ekf.EkfSlam Notes, 2)."""

import copy
import math

import numpy as np
import pytest

from slam import AssociationParams, Observation, SlamParams, World2DParams, ate_rmse, make_backend, simulate_world
from slam._world2d import run_world


def _obs(x, off_deg=0.0):
    """The sighting of (10, 2) from (x, 0, 0), its bearing turned by off_deg."""
    return Observation(math.atan2(2.0, 10.0 - x) + math.radians(off_deg), math.radians(0.5),
                       math.hypot(10.0 - x, 2.0), 0.2)


def _straight(params, n=6):
    """A back end driven n steps of 0.5 m along x (exact odometry); a landmark 0 at (10, 2) whose sightings
    from poses 0..n-1 are filled in by hand (exact bearings and ranges, sigmas 0.5 degree and 0.2 m)."""
    b = make_backend("ekf", params)
    b._sightings[0] = []
    for k in range(n):
        if k > 0:
            b.predict((0.5, 0.0, 0.0))
        x = 0.5 * k
        b._sightings[0].append((k, _obs(x), 100 + k))
        b._matched_serials.add(100 + k)
        b._snaps[k] = {}
    b.predict((0.5, 0.0, 0.0))
    return b


def test_recent_sightings_test_accepts_the_tree_and_refuses_a_bearing_five_degrees_off():
    params = SlamParams(use_range=True, ekf_match_window_steps=20)
    b = _straight(params)
    x = 0.5 * b.step
    good, bad = _obs(x, 0.3), _obs(x, 5.0)
    ok_good, _ = b._recent_consistent(0, good)
    ok_bad, culprit = b._recent_consistent(0, bad)
    print("good", ok_good, "bad", ok_bad, culprit)
    assert ok_good and not ok_bad
    assert culprit is None                          # without ekf_redecide no earlier sighting is blamed
    # a window too short to hold two sightings: nothing to test against
    short = _straight(SlamParams(use_range=True, ekf_match_window_steps=1))
    assert short._recent_consistent(0, bad) == (True, None)


def test_redecide_blames_the_one_earlier_sighting_that_is_off():
    """Sighting 3 of the window is 5 degrees off: a new exact sighting fails with it and passes without it, so
    the re-decision blames (step 3, serial 103); a forbidden pairing is not blamed again."""
    b = _straight(SlamParams(use_range=True, ekf_match_window_steps=20, ekf_redecide=True))
    st, o, se = b._sightings[0][3]
    b._sightings[0][3] = (st, _obs(0.5 * st, 5.0), se)
    new = _obs(0.5 * b.step)
    ok, culprit = b._recent_consistent(0, new)
    print("ok", ok, "culprit", culprit)
    assert not ok and culprit == (3, 103), culprit
    b._forbidden.add((103, 0))
    assert b._recent_consistent(0, new) == (False, None)


def test_replay_from_a_snapshot_reproduces_the_run():
    """Roll back to the deep copy taken at a step and replay the same frames: the same state to the last bit
    (what the re-decision relies on when it forbids nothing new)."""
    w = simulate_world(3, World2DParams(n_steps=120))
    params = SlamParams(association=AssociationParams(max_range_m=w.params.max_range_m),
                        initial_pose=tuple(w.poses[0]), ekf_match_window_steps=20, ekf_redecide=True)
    b = make_backend("ekf", params)
    b.update(w.observations(0, False))
    for k in range(60):
        b.predict(w.odometry[k])
        b.update(w.observations(k + 1, False))
    snap = b._snapshot()
    inputs = []
    for k in range(60, 90):
        inputs.append((w.odometry[k], w.observations(k + 1, False)))
        b.predict(*inputs[-1][:1])
        b.update(inputs[-1][1])
    x1, P1, asg1 = b.kf.x.copy(), b.kf.P.copy(), dict(b.assignments)
    c = copy.copy(b)
    c.__dict__.update(snap)
    for u, obs in inputs:
        c.predict(u)
        c.update(obs)
    np.testing.assert_array_equal(c.kf.x, x1)
    np.testing.assert_array_equal(c.kf.P, P1)
    assert c.assignments == asg1


def test_redecide_on_the_small_world_ends_below_dead_reckoning(nees_world, told_the_truth):
    """Own association with 30 % false alarms on the NEES world (seed 0): the test refuses matches, the
    re-decision rolls back at least once, and the EKF ends below dead reckoning (measured: 6 refused, 1 replay,
    ATE 0.32 m against 0.48 m; with the inverse-depth test's 20 % the re-decision never fired: 3 refused,
    0 replays)."""
    from dataclasses import replace
    from slam import dead_reckoning
    w = nees_world(0)
    w = simulate_world(0, replace(w.params, spurious_fraction=0.3))
    p = told_the_truth(w, ekf_linearisation="invariant", ekf_match_window_steps=20, ekf_redecide=True)
    p = replace(p, association=replace(p.association, mode="auto"))
    b = run_world(w, "ekf", "auto", params=p)             # own association, false alarms kept, finalized
    ate = ate_rmse(b.estimate().poses, w.poses)
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    print("ATE", ate, "odometry", odo, "refused", b.refused_matches, "replays", b.replays)
    assert b.refused_matches > 0 and b.replays > 0, \
        f"refused {b.refused_matches}, replays {b.replays}: the test does not exercise the re-decision"
    assert ate < odo, (ate, odo)


def test_bad_match_window_settings_raise():
    with pytest.raises(ValueError, match="ekf_match_window_steps: expected None or an integer >= 1"):
        SlamParams(ekf_match_window_steps=0)
    with pytest.raises(ValueError, match="ekf_match_probability: expected a probability in"):
        SlamParams(ekf_match_probability=1.0)
