"""The online association on small 2-D worlds: factorisation choice, gate noise, ambiguity rejection, global
nearest neighbour, triangulation."""

import math
from dataclasses import replace

import numpy as np
import pytest

from slam import AssociationParams, GraphParams, Observation, SlamParams, make_backend, simulate_world, World2DParams
from slam.association import CandidateParams, GateParams, predict_observation
from slam._types import compose
from slam.datasets import run_world


def small_world(seed=0, **kw):
    base = dict(n_trees=14, size_m=24.0, loop_length_m=40.0, n_steps=160, fov_deg=90.0, max_range_m=15.0,
                p_miss=0.0, spurious_fraction=0.0, min_separation_m=3.0)
    base.update(kw)
    return simulate_world(seed, World2DParams(**base))


def test_qr_and_cholesky_factorisations_give_the_same_estimate():
    w = small_world(2)
    est = {}
    for f in ("CHOLESKY", "QR"):
        p = SlamParams.bearing_only(AssociationParams(mode="known", max_range_m=15.0), initial_pose=tuple(w.poses[0]))
        p = replace(p, graph=replace(p.graph, factorization=f))
        b = run_world(w, "gtsam", "known", params=p)
        used = str(b.isam.params().getFactorization())
        assert used == f, f"iSAM2 factorization {used}, expected the requested {f}"
        est[f] = b.estimate()
    dp = np.max(np.abs(est["QR"].poses - est["CHOLESKY"].poses))
    assert dp < 1e-6, f"QR and Cholesky poses differ by {dp}, expected < 1e-6"
    assert est["QR"].landmarks.keys() == est["CHOLESKY"].landmarks.keys()


def test_unknown_factorisation_is_rejected():
    with pytest.raises(ValueError, match="GraphParams.factorization: expected 'CHOLESKY' or 'QR'"):
        GraphParams(factorization="LU")


SB = math.radians(0.5)


def _b(pose, xy, sigma=SB, rng=None, landmark_id=None, with_range=False, sigma_range=0.3):
    """Bearing (and range) of a point from a pose, optionally noisy."""
    z, _, _ = predict_observation(pose, xy, with_range=with_range)
    b = float(z[0]) + (rng.normal(0, SB) if rng is not None else 0.0)
    if with_range:
        r = float(z[1]) + (rng.normal(0, 0.05) if rng is not None else 0.0)
        return Observation(b, sigma, r, sigma_range, landmark_id)
    return Observation(b, sigma, landmark_id=landmark_id)


def test_gate_sigma_keeps_a_neighbours_sighting_apart_and_new_landmarks_keep_the_stated_sigma():
    """A mapped tree at 10 m with a tight covariance and a range-bearing sighting of a tree 1.5 m beside it,
    stated bearing sigma 0.2 rad (40x the real noise, as Victoria Park's): with the stated sigma as gate noise
    the sighting is matched to the mapped tree (d2 about 0.6); with gates.sigma_bearing_rad = 0.01 rad it is
    not (d2 about 200) and starts a candidate track, which a second sighting promotes with the rays the
    caller gave (stated sigmas), not the association's."""
    from slam.association import Associator
    tree_a, tree_b = np.array([10.0, 0.0]), np.array([10.0, 1.5])
    mapped = {0: (tree_a, np.eye(2) * 1e-4, np.zeros((3, 2)))}
    P = np.eye(3) * 1e-10
    got = {}
    for gate in (None, 0.01):
        a = Associator(AssociationParams(mode="auto", candidates=CandidateParams(min_views_range=2),
                                         gates=GateParams(sigma_bearing_rad=gate, sigma_range_m=0.1 if gate else None)))
        a._next_landmark_id = 1
        res = [a.associate(k, pose, P, mapped, [_b(pose, tree_b, sigma=0.2, with_range=True, sigma_range=0.6)])
               for k, pose in enumerate((np.zeros(3), np.array([0.5, 0.0, 0.0])))]
        got[gate] = res
    assert [r.matches for r in got[None]] == [[(0, 0)], [(0, 0)]], [r.matches for r in got[None]]
    tight = got[0.01]
    assert tight[0].matches == [] and tight[0].pending == [0], (tight[0].matches, tight[0].pending)
    new = tight[1].new_landmarks
    assert len(new) == 1 and np.hypot(*(new[0].xy - tree_b)) < 0.05, [(n.landmark_id, n.xy) for n in new]
    sig = [(r.observation.sigma_bearing, r.observation.sigma_range) for r in new[0].rays]
    assert sig == [(0.2, 0.6), (0.2, 0.6)], f"promoted rays' sigmas {sig}, expected the stated (0.2, 0.6)"


def _mapped(xy, P=np.eye(2) * 0.5):
    return (np.asarray(xy, dtype=float), P, np.zeros((3, 2)))


def test_observation_inside_two_gates_is_set_aside_with_reject_ambiguous():
    """Two mapped landmarks 1 degree apart in bearing with loose covariances: a bearing between them gates
    both; with reject_ambiguous it is neither matched nor kept for a candidate track."""
    lms = {0: _mapped([10.0, 0.0]), 1: _mapped([10.0, 10.0 * math.tan(math.radians(1.0))])}
    o = Observation(math.radians(0.5), SB)
    for amb, expect in ((False, 1), (True, 0)):
        from slam.association import Associator
        A_ = Associator(AssociationParams(mode="auto", gates=GateParams(reject_ambiguous=amb)))
        res = A_.associate(0, np.zeros(3), np.eye(3) * 1e-6, lms, [o])
        got = len(res.matches) + len(res.pending)
        assert len(res.matches) == expect, f"gates.reject_ambiguous={amb}: matches {res.matches}, expected {expect}"
        if amb:
            assert got == 0 and A_.ambiguous_observations == 1, (res, A_.ambiguous_observations)


def test_outlier_rounds_remove_the_inconsistent_sightings_of_kept_landmarks():
    """gtsam, own association on a small world with 30 % false alarms: after the batch step some kept
    landmarks have sightings more than 3 sigma off (wrong associations Huber only down-weights); with
    outlier_rounds = 2 fewer remain, and the removed ones are no longer assigned. Without the end-of-run
    re-association (``reassociate_rounds=0``): its rounds re-pair the sightings
    after the outlier rounds (1 inconsistent sighting left with and without them), which is not under test."""
    from slam._types import sighting_residuals
    w = small_world(3, spurious_fraction=0.3, p_miss=0.1, odometry_translation_fraction=0.03,
                    odometry_rotation_deg_per_m=2.0)
    bad = {}
    for rounds in (0, 2):
        p = SlamParams.bearing_only(AssociationParams(mode="auto", max_range_m=15.0), initial_pose=tuple(w.poses[0]))
        p = replace(p, end_of_run=replace(p.end_of_run, outlier_rounds=rounds, reassociate_rounds=0))
        b = run_world(w, "gtsam", "auto", params=p)
        est = b.estimate()
        n = 0
        for lid, s in b._sightings.items():
            res = sighting_residuals(est.poses, est.landmarks[lid][0], [(k, o) for k, o, _ in s])
            n += int(np.sum(res > p.prune.outlier_sigma))
        bad[rounds] = (n, b.outlier_sightings_removed, len(b.assignments))
    print(bad)
    assert bad[0][0] > 0, f"expected some inconsistent sightings without the rounds, got {bad[0]}"
    assert bad[2][1] > 0 and bad[2][0] < bad[0][0], f"rounds=2: {bad[2]}, without: {bad[0]}"


def test_known_mode_gate_sigma_lets_a_triangulated_tree_in_with_the_stated_factor_noise():
    """Known association, bearings only, stated sigma 0.1 rad (real noise 0.5 degree): 20 sightings over
    about 11 degrees of parallax do not triangulate a tree to 1.5 m with the stated sigma, so it stays out;
    with gates.sigma_bearing_rad = 0.01 it enters, and its factors keep the stated 0.1 rad."""
    tree = np.array([10.0, 4.0])
    got = {}
    for gate in (None, 0.01):
        rng = np.random.default_rng(1)
        ap = AssociationParams(mode="known", gates=GateParams(sigma_bearing_rad=gate))
        b = make_backend("gtsam", SlamParams(association=ap), landmark_ids=[0])
        pose = np.zeros(3)
        for k in range(20):
            if k:
                b.predict([0.2, 0.0, 0.0])
                pose = compose(pose, [0.2, 0.0, 0.0])
            b.update([_b(pose, tree, sigma=0.1, rng=rng, landmark_id=0)])
        b.finalize()
        got[gate] = b
    assert 0 not in got[None].estimate().landmarks, "stated sigma: the tree should not be triangulated yet"
    est = got[0.01].estimate()
    assert 0 in est.landmarks, "gate sigma 0.01 rad: expected the tree in the map"
    err = float(np.hypot(*(est.landmarks[0][0] - tree)))
    assert err < 1.0, f"landmark error {err} m, expected < 1 m"
    sig = {o.sigma_bearing for _, o, _ in got[0.01]._sightings[0]}
    assert sig == {0.1}, f"factor sigmas {sig}, expected the stated {{0.1}}"


def test_vectorised_bearing_triangulation_equals_the_general_one():
    """triangulate's bearing-only fast path (no drift model) gives the point, covariance and chi-square of
    the general Gauss-Newton path (forced by an empty drift model, which adds nothing)."""
    from slam.association import DriftModel, Ray, triangulate
    rng = np.random.default_rng(0)
    for _ in range(50):
        n = int(rng.integers(3, 12))
        poses = np.column_stack([np.cumsum(rng.uniform(0, 0.5, n)), rng.normal(0, 0.3, n), rng.normal(0, 0.2, n)])
        tree = np.array([rng.uniform(3, 15), rng.uniform(-5, 5)])
        rays = [Ray(i, poses[i], _b(poses[i], tree, sigma=0.01, rng=rng), i) for i in range(n)]
        fast = triangulate(rays, heading_sigma_per_m=0.003)
        slow = triangulate(rays, heading_sigma_per_m=0.003, drift=DriftModel())
        assert (fast[0] is None) == (slow[0] is None), (fast, slow)
        if fast[0] is None:
            continue
        np.testing.assert_allclose(fast[0], slow[0], atol=1e-9)
        np.testing.assert_allclose(fast[1], slow[1], rtol=1e-6, atol=1e-12)
        assert abs(fast[2] - slow[2]) <= 1e-6 * max(1.0, slow[2]), (fast[2], slow[2])


def test_gnn_gives_each_observation_the_nearest_landmark_inside_its_gate_one_to_one():
    """Two trees 10 degrees apart: a bearing on each gets its own; a second bearing 0.3 sigma from tree 0
    competes with the first (0.1 sigma off) and loses; a bearing 20 degrees off is inside no gate."""
    from slam.association import Associator
    a = Associator(AssociationParams(mode="auto"))
    pose = np.zeros(3)
    P = np.eye(2) * 0.01
    lms = {4: (np.array([10.0, 0.0]), P, np.zeros((3, 2))),
           7: (np.array([10.0, 10.0 * math.tan(math.radians(10.0))]), P, np.zeros((3, 2)))}
    at = [[10.0, 0.0], lms[7][0], [10.0, 0.0], [10.0, 0.0]]
    obs = [Observation(_b(pose, xy).bearing + off, SB)
           for xy, off in zip(at, (0.1 * SB, 0.0, 0.3 * SB, math.radians(20.0)))]
    got = a.gnn(pose, np.eye(3) * 1e-8, lms, obs)
    assert got == [4, 7, None, None], f"gnn: got {got}, expected [4, 7, None, None]"
    assert a.gnn(pose, np.eye(3) * 1e-8, {}, obs) == [None] * 4, "gnn without landmarks: expected no pairing"


def test_a_range_too_long_for_its_width_is_paired_through_the_width():
    """A mapped tree at 10 m whose sightings give it a diameter of 0.5 m (angular width 0.05 rad at 10 m).
    With ``width_ratio`` 1.5: a sighting on its bearing at 16 m under the same width (implied diameter
    0.8 m, a base found up the trunk) is paired with it at the width's range 10 m; one at 16 m under
    0.03 rad (a 0.48 m trunk at 16 m: a tree behind) starts a candidate track; without ``width_ratio`` both do.
    The landmark has its diameter only from its third sighting with a width (``width_min_sightings``)."""
    from slam.association import Associator

    lms = {0: (np.array([10.0, 0.0]), np.eye(2) * 0.01, np.zeros((3, 2)))}
    right = Observation(0.0, SB, 10.0, 1.0, angular_width=0.05)
    lifted, behind = Observation(0.0, SB, 16.0, 1.6, angular_width=0.05), Observation(0.0, SB, 16.0, 1.6,
                                                                                         angular_width=0.03)
    for ratio in (None, 1.5):
        a = Associator(AssociationParams(gates=GateParams(width_ratio=ratio)))
        for k in range(3):
            assert a.diameters() == {}, f"diameters after {k} sightings: {a.diameters()}, expected none before 3"
            res = a.associate(k, np.zeros(3), np.eye(3) * 1e-6, lms, [right])
            assert res.matches == [(0, 0)] and not res.width_ranges, res
        res = a.associate(3, np.zeros(3), np.eye(3) * 1e-6, lms, [lifted, behind])
        if ratio is None:
            assert (res.matches, res.pending) == ([], [0, 1]), (res.matches, res.pending)
            continue
        assert a.diameters() == {0: pytest.approx(0.5)}, a.diameters()
        assert (res.matches, res.pending) == ([(0, 0)], [1]), (res.matches, res.pending)
        o = res.observation(0, [lifted, behind])
        assert o.range == pytest.approx(10.0) and o.sigma_range == pytest.approx(3.0), o
        assert res.observation(1, [lifted, behind]) is behind


def test_bad_width_gate_settings_raise():
    with pytest.raises(ValueError, match="GateParams.width_ratio: expected None or a factor > 1, got 1.0"):
        GateParams(width_ratio=1.0)
    with pytest.raises(ValueError, match="GateParams.width_range_sigma_fraction: expected a positive fraction"):
        GateParams(width_range_sigma_fraction=0.0)
    with pytest.raises(ValueError, match="GateParams.width_min_sightings: expected an integer >= 1, got 0"):
        GateParams(width_min_sightings=0)
