"""Associator.gnn(online_gate=True): the end-of-run re-association gates as the online stage does
(association noise and ambiguity rejection)."""

import math
from dataclasses import replace

import numpy as np

from slam import AssociationParams, Observation
from slam.association import Associator, GateParams, predict_observation

STATED = 0.2                  # rad, a loose stated bearing sigma (Victoria Park's file)
GATE = 0.05                   # rad, the association noise
AMBIGUOUS = AssociationParams(mode="auto", gates=GateParams(sigma_bearing_rad=GATE, reject_ambiguous=True))


def _mapped(xy, P=np.eye(2) * 1e-4):
    return (np.asarray(xy, dtype=float), P, np.zeros((3, 2)))


def _at(pose, xy, offset_rad=0.0, sigma=STATED):
    return Observation(float(predict_observation(pose, np.asarray(xy, dtype=float))[0][0]) + offset_rad, sigma)


def _tree(bearing_rad, r=10.0):
    return [r * math.cos(bearing_rad), r * math.sin(bearing_rad)]


def test_association_noise_keeps_a_false_alarm_out_of_a_neighbours_gate():
    """Trees A (0 rad) and B (0.3 rad) at 10 m; a bearing on B and a false alarm 0.15 rad from A. With the
    stated 0.2 rad the false alarm is inside A's gate (d2 = 0.56) and takes A; with the association noise of
    0.05 rad (d2 = 9 > chi2_0.99(1) = 6.63) it takes nothing, and B keeps its own bearing."""
    pose = np.zeros(3)
    lms = {1: _mapped(_tree(0.0)), 2: _mapped(_tree(0.3))}
    obs = [_at(pose, lms[2][0]), _at(pose, lms[1][0], 0.15)]
    a = Associator(AssociationParams(mode="auto", gates=GateParams(sigma_bearing_rad=GATE)))
    P = np.eye(3) * 1e-10
    loose = a.gnn(pose, P, lms, obs)
    tight = a.gnn(pose, P, lms, obs, online_gate=True)
    assert loose == [2, 1], f"stated sigmas: got {loose}, expected [2, 1]"
    assert tight == [2, None], f"association noise: got {tight}, expected [2, None]"


def test_reject_ambiguous_sets_a_bearing_between_two_gates_aside():
    """Trees 0.1 rad apart, a bearing half way (0.05 rad from each, d2 = 1 in the association noise): with
    reject_ambiguous it gets None, without it one of the two; a bearing on A alone keeps A."""
    pose = np.zeros(3)
    lms = {1: _mapped(_tree(0.0)), 2: _mapped(_tree(0.1))}
    obs = [_at(pose, lms[1][0], 0.05)]
    P = np.eye(3) * 1e-10
    rej = Associator(AMBIGUOUS)
    keep = Associator(AssociationParams(mode="auto", gates=GateParams(sigma_bearing_rad=GATE)))
    assert rej.gnn(pose, P, lms, obs, online_gate=True) == [None]
    got = keep.gnn(pose, P, lms, obs, online_gate=True)
    assert got[0] in (1, 2), f"without reject_ambiguous: got {got}, expected one of the two trees"
    got = rej.gnn(pose, P, lms, obs)
    assert got[0] in (1, 2), f"online_gate=False must not reject: got {got}"
    far = Associator(AMBIGUOUS)
    lms_far = {1: _mapped(_tree(0.0)), 2: _mapped(_tree(0.5))}
    assert far.gnn(pose, P, lms_far, [_at(pose, lms_far[1][0], 0.01)], online_gate=True) == [1]


def test_online_gate_is_the_same_without_association_settings():
    """With neither gates.sigma_* nor gates.reject_ambiguous set (the 2-D Monte Carlo) the online
    gate gives the same pairings as the observations' own sigmas."""
    rng = np.random.default_rng(3)
    a = Associator(AssociationParams(mode="auto"))
    for _ in range(20):
        pose = rng.normal(size=3)
        lms = {j: _mapped(pose[:2] + rng.uniform(-15, 15, 2), np.eye(2) * rng.uniform(0.01, 0.5))
               for j in range(6)}
        obs = [Observation(float(b), math.radians(2.0)) for b in rng.uniform(-0.6, 0.6, 5)]
        P = np.diag(rng.uniform(0.001, 0.05, 3))
        assert a.gnn(pose, P, lms, obs) == a.gnn(pose, P, lms, obs, online_gate=True)


def test_global_reassociation_passes_the_online_gate_and_is_unchanged_without_association_settings(
        monkeypatch, false_alarm_world):
    """The end-of-run re-association calls gnn with the online gate; with no association settings (the 2-D
    Monte Carlo) it gives the same pairings and trajectory (to 1e-9 m) as gnn without it."""
    from slam import SlamParams
    from slam.datasets import run_world
    w = false_alarm_world(3)
    seen = []
    orig = Associator.gnn

    def spy(self, *a, online_gate=False, **kw):
        seen.append(online_gate)
        return orig(self, *a, online_gate=online_gate and flag, **kw)
    monkeypatch.setattr(Associator, "gnn", spy)
    runs = {}
    for flag in (True, False):
        seen.clear()
        sp = SlamParams.bearing_only(AssociationParams(mode="auto", max_range_m=w.params.max_range_m),
                                     initial_pose=tuple(w.poses[0]))
        sp = replace(sp, end_of_run=replace(sp.end_of_run, reassociate_rounds=2, reassociate_window_steps=None))
        b = run_world(w, "gtsam", "auto", params=sp)
        assert seen and set(seen) == {True}, f"online_gate passed to gnn: {set(seen)}, expected {{True}}"
        runs[flag] = (dict(b.assignments), b.estimate().poses)
    assert runs[True][0] == runs[False][0], "pairings differ without association settings"
    err = float(np.max(np.abs(runs[True][1] - runs[False][1])))
    assert err < 1e-9, f"trajectories differ by {err} m"


def test_association_noise_of_the_batch_creation_replaces_only_the_set_sigmas():
    """slam.association.association_noise (the batch creation's rays and the online gate): the bearing (and range) sigma of the association where set, the
    observation's own otherwise; bearing and range untouched."""
    from slam.association import association_noise as _association_noise
    o = Observation(0.3, 0.2, 8.0, 0.63)
    got = _association_noise(o, AssociationParams(gates=GateParams(sigma_bearing_rad=0.05, sigma_range_m=0.25)))
    assert (got.bearing, got.sigma_bearing, got.range, got.sigma_range) == (0.3, 0.05, 8.0, 0.25), got
    got = _association_noise(o, AssociationParams(gates=GateParams(sigma_bearing_rad=0.05)))
    assert (got.sigma_bearing, got.sigma_range) == (0.05, 0.63), got
    b = Observation(0.3, 0.2)
    got = _association_noise(b, AssociationParams(gates=GateParams(sigma_range_m=0.25)))
    assert (got.sigma_bearing, got.range, got.sigma_range) == (0.2, None, None), got
