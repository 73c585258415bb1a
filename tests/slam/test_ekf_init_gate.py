"""The chi-square test of the EKF's landmark initialisation from cloned poses (ekf_init_gate_probability)."""

import copy

import numpy as np
import pytest
from scipy.stats import chi2

from slam import AssociationParams, EkfParams, Observation, SlamParams, make_backend, predict_observation
from slam.ekf import EkfSlam, SlamEKF


def _filter_with_clones(seed=0, sb=0.01, outlier_rad=0.0):
    """A pose driven 12 steps with a clone at each of the first 11, the bearings of one tree from all 12
    poses (noise sb) and, with ``outlier_rad``, the 6th bearing off by that much."""
    rng = np.random.default_rng(seed)
    kf = SlamEKF(np.zeros(3), np.diag([1e-4, 1e-4, 1e-5]))
    kf.add_landmark(3, np.array([4.0, -3.0]), 0.04 * np.eye(2))            # something else in the state
    tree = np.array([8.0, 3.0])
    for k in range(12):
        kf.predict_odometry([0.3, 0.0, 0.01], np.diag([0.006 ** 2, 0.006 ** 2, 0.005 ** 2]))
        if k < 11:
            kf.add_clone(k)
    sightings = []
    for i, c in enumerate(list(kf.clones.values()) + [0]):
        z, _, _ = predict_observation(kf.x[c:c + 3, 0], tree)
        sightings.append((c, Observation(float(z[0]) + rng.normal(0, sb) + (outlier_rad if i == 5 else 0.0), sb)))
    return kf, sightings


def test_consistent_sightings_pass_the_gate_with_the_same_update():
    """Consistent sightings: the gated initialisation inserts the landmark and is the ungated one exactly."""
    kf, sightings = _filter_with_clones()
    gate = chi2.ppf(0.99, len(sightings) - 2)
    ref = copy.deepcopy(kf)
    nis_ref = ref.add_landmark_from_sightings(5, sightings)
    nis = kf.add_landmark_from_sightings(5, sightings, nis_gate=gate)
    print("NIS", nis, "gate", gate)
    assert nis is not None and nis <= gate, (nis, gate)
    assert nis == pytest.approx(nis_ref, rel=1e-9), (nis, nis_ref)
    assert 5 in kf.index
    np.testing.assert_allclose(kf.x, ref.x, atol=1e-12)
    np.testing.assert_allclose(kf.P, ref.P, atol=1e-12)


def test_inconsistent_sightings_fail_the_gate_and_leave_the_state():
    """One bearing 30 sigma off: the NIS exceeds the 99 % quantile, nothing is appended and x, P, N stay;
    without the gate the same sightings are used and move the pose."""
    kf, sightings = _filter_with_clones(outlier_rad=0.3)
    gate = chi2.ppf(0.99, len(sightings) - 2)
    x0, P0, N0 = kf.x.copy(), kf.P.copy(), kf.N.copy()
    ungated = copy.deepcopy(kf)
    nis = kf.add_landmark_from_sightings(5, sightings, nis_gate=gate)
    print("NIS", nis, "gate", gate)
    assert nis is not None and nis > gate, (nis, gate)
    assert 5 not in kf.index and kf.n == len(x0)
    np.testing.assert_array_equal(kf.x, x0)
    np.testing.assert_array_equal(kf.P, P0)
    np.testing.assert_array_equal(kf.N, N0)
    nis_u = ungated.add_landmark_from_sightings(5, sightings)
    moved = float(np.max(np.abs(ungated.x[:3, 0] - x0[:3, 0])))
    print("ungated NIS", nis_u, "pose moved by", moved)
    assert 5 in ungated.index and nis_u == pytest.approx(nis, rel=1e-9) and moved > 1e-3, (nis_u, moved)


def test_known_association_keeps_the_refused_sightings(monkeypatch, nees_world, told_the_truth, stream):
    """Known association: the first initialisation of one landmark is made to fail the test (its NIS
    reported as infinite, the state untouched, as the real test does); the landmark is not inserted then,
    and its next promotion uses the refused sightings too: each sighting handed over for it is counted
    once and none is lost, and the refused frame's pose was cloned for it."""
    w = nees_world(2)
    calls = {}
    original = SlamEKF.add_landmark_from_sightings

    def first_fails(self, landmark_id, sightings, iterations=5, nis_gate=None):
        calls.setdefault(landmark_id, []).append(len(sightings))
        if len(calls) == 1 and len(calls[landmark_id]) == 1:
            return float("inf")                                     # above any gate: refused
        return original(self, landmark_id, sightings, iterations, nis_gate=nis_gate)

    monkeypatch.setattr(SlamEKF, "add_landmark_from_sightings", first_fails)
    b = stream(EkfSlam(told_the_truth(w, init_gate_probability=0.99)), w)   # the Euclidean EKF
    first = next(iter(calls))
    sent = sum(1 for fr in w.frames for o in fr if o.landmark_id == first)
    print("refused", b.refused_inits, "sightings per initialisation of", first, calls[first], "sent", sent,
          "counted", b.n_obs.get(first))
    assert b.refused_inits == 1, b.refused_inits
    assert first in b.kf.index and len(calls[first]) >= 2, calls[first]
    assert calls[first][1] > calls[first][0], calls[first]             # the refused sightings came back
    serials = [s for _, _, s in b._sightings[first]]
    assert len(serials) == len(set(serials)) == b.n_obs[first] == sent, (len(serials), b.n_obs[first], sent)


def test_init_gate_settings():
    with pytest.raises(ValueError, match="EkfParams.init_gate_probability"):
        EkfParams(init_gate_probability=1.5)
    with pytest.raises(ValueError, match="EkfParams.init_gate_probability"):
        EkfParams(init_gate_probability=0.0)
    make_backend("ekf", SlamParams(ekf=EkfParams(init_gate_probability=0.99)))
    assert make_backend("ekf", SlamParams(ekf=EkfParams(init_gate_probability=1.0)))._init_gate is None   # 1: no test
    known = SlamParams(association=AssociationParams(mode="known"))
    assert EkfSlam(known)._init_gate == 0.99                                     # the default
    assert make_backend("ekf", SlamParams(ekf=EkfParams(init_gate_probability=0.95)))._init_gate == 0.95
