"""AssociationParams.gate_min_visibility: a mapped landmark most likely beyond the sensor's range is not gated
(session 11)."""

import math

import numpy as np
import pytest

from slam import AssociationParams, Observation
from slam._association import Associator, predict_observation

SIGMA = math.radians(0.5)       # rad, bearing sigma of the observations
R_MAX = 20.0                    # m, the sensor's range


def _mapped(xy, P=np.eye(2) * 1e-4):
    return (np.asarray(xy, dtype=float), P, np.zeros((3, 2)))


def _at(pose, xy, offset_rad=0.0):
    return Observation(float(predict_observation(pose, np.asarray(xy, dtype=float))[0][0]) + offset_rad, SIGMA)


def _params(**kw):
    return AssociationParams(mode="auto", max_range_m=R_MAX, use_range=False, **kw)


def test_visibility_is_the_gaussian_probability_of_the_range_and_the_view():
    """Landmark straight ahead at R_MAX + sigma_r (sigma_r = 0.5 m from an isotropic P_ll, pose exact):
    P(r <= R_MAX) = Phi(-1) = 0.1587; at R_MAX exactly 0.5; with the field of view (gate_visibility_fov), a
    landmark predicted on the edge of a 60 degree view (30 degrees off the heading) keeps half of its range
    factor 1; without it (the default) the range factor alone, 1."""
    a = Associator(_params(gate_min_visibility=0.1, fov_deg=60.0, gate_visibility_fov=True))
    pose, P0 = np.zeros(3), np.zeros((3, 3))
    P_ll = np.eye(2) * 0.25
    got = a._visibility(pose, [R_MAX + 0.5, 0.0], P0, P_ll, np.zeros((3, 2)))
    want = 0.5 * math.erfc(1.0 / math.sqrt(2.0))
    assert abs(got - want) < 1e-9, f"P(r <= r_max) at r_max + sigma: got {got}, expected {want}"
    got = a._visibility(pose, [R_MAX, 0.0], P0, P_ll, None)
    assert abs(got - 0.5) < 1e-9, f"at r_max: got {got}, expected 0.5"
    edge = 15.0 * np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    got = a._visibility(pose, edge, P0, P_ll, None)
    assert abs(got - 0.5) < 1e-6, f"on the edge of the view, well inside the range: got {got}, expected 0.5"
    a = Associator(_params(gate_min_visibility=0.1, fov_deg=60.0))
    got = a._visibility(pose, edge, P0, P_ll, None)
    assert abs(got - 1.0) < 1e-6, f"range only, on the edge of the view: got {got}, expected 1.0"


def test_a_landmark_beyond_the_range_does_not_take_a_detection_in_front_of_it():
    """A landmark 21.5 m straight ahead (sigma_r 0.1 m: P(r <= 20 m) ~ 0) and a detection on its bearing
    (a tree in front of it, not mapped): without the visibility gate the landmark takes it; with it the
    detection goes to the candidate tracks. A landmark at 15 m keeps its detection either way."""
    pose, P = np.zeros(3), np.eye(3) * 1e-8
    far = {7: _mapped([21.5, 0.0], np.eye(2) * 0.01)}
    near = {8: _mapped([15.0, 0.0], np.eye(2) * 0.01)}
    for lms, gated, label in ((far, [], "beyond the range"), (near, [(0, 8)], "inside the range")):
        obs = [_at(pose, lms[next(iter(lms))][0])]
        plain = Associator(_params()).associate(0, pose, P, lms, obs)
        want_plain = [(0, next(iter(lms)))]
        assert plain.matches == want_plain, f"{label}, no visibility gate: got {plain.matches}, expected {want_plain}"
        a = Associator(_params(gate_min_visibility=0.05, fov_deg=60.0))
        vis = a.associate(0, pose, P, lms, obs)
        assert vis.matches == gated, f"{label}, visibility gate: got {vis.matches}, expected {gated}"
        want_pending = [] if gated else [0]
        assert vis.pending == want_pending, f"{label}: pending {vis.pending}, expected {want_pending}"
        assert a.invisible_skips == (0 if gated else 1), f"{label}: {a.invisible_skips} landmarks skipped"


def test_gnn_applies_the_visibility_gate_only_with_the_online_gate():
    pose, P = np.zeros(3), np.eye(3) * 1e-8
    lms = {3: _mapped([21.5, 0.0], np.eye(2) * 0.01)}
    obs = [_at(pose, lms[3][0])]
    a = Associator(_params(gate_min_visibility=0.05, fov_deg=60.0))
    assert a.gnn(pose, P, lms, obs) == [3], "without online_gate the visibility gate should not apply"
    assert a.gnn(pose, P, lms, obs, online_gate=True) == [None], "with online_gate it should"


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.2, 1.5])
def test_gate_min_visibility_is_checked(bad):
    with pytest.raises(ValueError, match="gate_min_visibility"):
        AssociationParams(gate_min_visibility=bad)
