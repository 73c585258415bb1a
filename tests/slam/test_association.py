"""Association pass (issue 5): factorisation choice, gate noise, ambiguity rejection, on small 2-D worlds."""

import math
from dataclasses import replace

import numpy as np
import pytest

from slam import AssociationParams, GraphParams, Observation, SlamParams, make_backend, simulate_world, World2DParams
from slam._association import predict_observation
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


def test_gate_sigma_keeps_two_close_trees_apart_and_factors_keep_the_stated_sigma():
    """Range-bearing sightings whose stated bearing sigma (0.2 rad, as Victoria Park's) is 40x the real
    noise, one tree per frame (as in Victoria Park's file): two trees 1.5 m apart at 10 m range are merged
    with the stated sigma as gate noise and kept apart with gate_sigma_bearing_rad = 0.01 rad (and the
    landmark covariances scaled to it); the graph's factors keep the stated sigma."""
    trees = np.array([[10.0, 0.0], [10.0, 1.5]])
    counts = {}
    for gate in (None, 0.01):
        rng = np.random.default_rng(7)
        ap = AssociationParams(mode="auto", min_views_range=2, gate_sigma_bearing_rad=gate,
                               gate_sigma_range_m=0.1 if gate else None, gate_scale_landmark_cov=True)
        b = make_backend("gtsam", SlamParams.ranged(ap))
        pose = np.zeros(3)
        truth = {}
        for k in range(30):
            if k:
                b.predict([0.1, 0.0, 0.0])
                pose = compose(pose, [0.1, 0.0, 0.0])
            i = k % 2
            lid, = b.update([_b(pose, trees[i], sigma=0.2, rng=rng, with_range=True, sigma_range=0.6)])
            if lid is not None:
                truth.setdefault(lid, set()).add(i)
        b.finalize()
        counts[gate] = truth
        if gate is not None:
            sig = {o.sigma_bearing for s in b._sightings.values() for _, o, _ in s}
            assert sig == {0.2}, f"factor bearing sigmas {sig}, expected the stated {{0.2}}"
    print(counts)
    assert any(len(v) > 1 for v in counts[None].values()), f"stated sigma as gate: expected a merge, {counts[None]}"
    assert len(counts[0.01]) == 2 and all(len(v) == 1 for v in counts[0.01].values()), \
        f"gate sigma 0.01 rad: expected two pure landmarks, got {counts[0.01]}"


def _mapped(xy, P=np.eye(2) * 0.5):
    return (np.asarray(xy, dtype=float), P, np.zeros((3, 2)))


def test_observation_inside_two_gates_is_set_aside_with_reject_ambiguous():
    """Two mapped landmarks 1 degree apart in bearing with loose covariances: a bearing between them gates
    both; with reject_ambiguous it is neither matched nor kept for a candidate track."""
    lms = {0: _mapped([10.0, 0.0]), 1: _mapped([10.0, 10.0 * math.tan(math.radians(1.0))])}
    o = Observation(math.radians(0.5), SB)
    for amb, expect in ((False, 1), (True, 0)):
        from slam._association import Associator
        A_ = Associator(AssociationParams(mode="auto", reject_ambiguous=amb))
        res = A_.associate(0, np.zeros(3), np.eye(3) * 1e-6, lms, [o])
        got = len(res.matches) + len(res.pending)
        assert len(res.matches) == expect, f"reject_ambiguous={amb}: matches {res.matches}, expected {expect}"
        if amb:
            assert got == 0 and A_.ambiguous_observations == 1, (res, A_.ambiguous_observations)


def test_epipolar_constraint_refuses_a_bearing_off_the_image_of_the_first_ray():
    """A single sighting at 17 degrees to the left; after 0.3 m forward the bearing of any point on that ray
    grows. A bearing 2 degrees smaller is off the ray's image: refused with epipolar_candidates, taken
    by the symmetric window without; the true next bearing is taken by both."""
    from slam._association import Associator
    tree = np.array([8.0, 2.5])
    p0, p1 = np.zeros(3), np.array([0.3, 0.0, 0.0])
    true1 = _b(p1, tree)
    wrong1 = Observation(_b(p0, tree).bearing - math.radians(2.0), SB)
    for epi in (False, True):
        for o1, name in ((true1, "true"), (wrong1, "off the ray")):
            a = Associator(AssociationParams(mode="auto", epipolar_candidates=epi))
            a.associate(0, p0, np.zeros((3, 3)), {}, [_b(p0, tree)])
            a.associate(1, p1, np.zeros((3, 3)), {}, [o1])
            joined = a.n_candidates == 1
            expect = name == "true" or not epi
            assert joined == expect, f"epipolar={epi}, {name} bearing: joined {joined}, expected {expect}"


def test_outlier_rounds_remove_the_inconsistent_sightings_of_kept_landmarks():
    """gtsam, own association on a small world with 30 % false alarms: after the batch step some kept
    landmarks have sightings more than 3 sigma off (wrong associations Huber only down-weights); with
    outlier_rounds = 2 fewer remain, and the removed ones are no longer assigned. Without the end-of-run
    re-association (``reassociate_rounds=0``, the default until session 9): its rounds re-pair the sightings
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
    with gate_sigma_bearing_rad = 0.01 it enters, and its factors keep the stated 0.1 rad."""
    tree = np.array([10.0, 4.0])
    got = {}
    for gate in (None, 0.01):
        rng = np.random.default_rng(1)
        ap = AssociationParams(mode="known", gate_sigma_bearing_rad=gate)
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


def test_joint_compatibility_refuses_a_frame_shifted_onto_the_neighbouring_trees():
    """Four mapped trees at 10 m, bearings 0, 7, -7 and 23 degrees (A, B, C, E), the robot's heading
    0.1 rad uncertain and truly 0.06 rad off: the bearings of A, C and E are all 0.06 rad larger than
    predicted (A's 0.065 with noise). Single gates hold A's bearing in A's and in B's gate, and C's in C's
    and A's; nearest neighbour gives A's bearing to B (residual 0.055 < 0.065). The joint test sees that
    A -> B, C -> A, E -> E would need two different heading errors and picks A, C, E."""
    from slam._association import Associator
    lms = {k: (10.0 * np.array([math.cos(b), math.sin(b)]), 1e-4 * np.eye(2), np.zeros((3, 2)))
           for k, b in enumerate([0.0, 0.12, -0.12, 0.40])}
    P = np.diag([1e-4, 1e-4, 0.1 ** 2])
    obs = [Observation(0.065, 0.005), Observation(-0.06, 0.005), Observation(0.46, 0.005)]
    got = {}
    for jc in (False, True):
        a = Associator(AssociationParams(mode="auto", joint_compatibility=jc))
        got[jc] = sorted(a.associate(0, np.zeros(3), P, lms, obs).matches)
    assert got[False][0] == (0, 1), f"nearest neighbour: expected A's bearing given to B, got {got[False]}"
    assert got[True] == [(0, 0), (1, 2), (2, 3)], f"joint compatibility: got {got[True]}, expected A, C, E"


def test_joint_compatibility_uses_the_landmark_cross_covariance():
    """Two landmarks 3 m apart whose positions are uncertain (1 m) but almost perfectly correlated (they
    moved together, their separation is known): bearings that put one 0.8 m to the left and the other 0.8 m
    to the right of their estimates fit each gate alone and jointly when the landmarks are taken as
    independent, but not with their cross-covariance (the separation would have changed by 1.6 m)."""
    from slam._association import Associator
    C = np.eye(2)
    lms = {0: (np.array([10.0, 0.0]), C, np.zeros((3, 2))), 1: (np.array([10.0, 3.0]), C, np.zeros((3, 2)))}
    P = np.diag([1e-6, 1e-6, 1e-8])
    obs = [Observation(math.atan2(0.8, 10.0), 0.005), Observation(math.atan2(2.2, 10.0), 0.005)]
    n = {}
    for name, cross in (("independent", None), ("correlated", lambda a, b: 0.99 * C)):
        a = Associator(AssociationParams(mode="auto", joint_compatibility=True))
        n[name] = len(a.associate(0, np.zeros(3), P, lms, obs, landmark_cross=cross).matches)
    assert n["independent"] == 2, f"landmarks taken as independent: {n['independent']} pairings, expected 2"
    assert n["correlated"] == 1, f"with the cross-covariance: {n['correlated']} pairings, expected 1"


def test_vectorised_bearing_triangulation_equals_the_general_one():
    """triangulate's bearing-only fast path (no drift model) gives the point, covariance and chi-square of
    the general Gauss-Newton path (forced by an empty drift model, which adds nothing)."""
    from slam._association import DriftModel, Ray, triangulate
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


def test_a_lone_revisit_waits_for_a_second_old_landmark():
    """Two trees mapped at step 0 and not seen since (a loop): 100 steps later, with the pose 1 m
    uncertain, a single bearing in one old landmark's gate is set aside with revisit_min_pairings = 2
    (neither matched nor a candidate track that would duplicate the landmark), and matched without it;
    bearings of both old landmarks in one frame close the loop with it."""
    from slam._association import Associator
    trees = [np.array([10.0, 0.0]), np.array([8.0, 4.0])]
    P = np.diag([1.0, 1.0, 0.01])
    got = {}
    for rv in (1, 2):
        a = Associator(AssociationParams(mode="auto", joint_compatibility=True, revisit_min_pairings=rv))
        lms = {k: (t, 0.01 * np.eye(2), np.zeros((3, 2))) for k, t in enumerate(trees)}
        first = a.associate(0, np.zeros(3), np.zeros((3, 3)), lms, [_b(np.zeros(3), t) for t in trees])
        assert sorted(first.matches) == [(0, 0), (1, 1)], first.matches
        lone = a.associate(100, np.zeros(3), P, lms, [_b(np.zeros(3), trees[0])])
        both = a.associate(101, np.zeros(3), P, lms, [_b(np.zeros(3), t) for t in trees])
        got[rv] = (lone.matches, lone.pending, sorted(both.matches), a.deferred_revisits)
    assert got[1][0] == [(0, 0)], f"revisit_min_pairings=1: lone revisit {got[1]}, expected matched"
    assert got[2][0] == [] and got[2][1] == [] and got[2][3] == 1, \
        f"revisit_min_pairings=2: lone revisit {got[2]}, expected set aside"
    assert got[2][2] == [(0, 0), (1, 1)], f"two old landmarks in one frame: {got[2][2]}, expected both matched"


def test_landmark_cross_must_be_callable():
    from slam._association import Associator
    a = Associator(AssociationParams(mode="auto", joint_compatibility=True))
    with pytest.raises(TypeError, match="landmark_cross: expected None or a callable"):
        a.associate(0, np.zeros(3), np.zeros((3, 3)), {}, [], landmark_cross=np.eye(2))
    with pytest.raises(ValueError, match="revisit_min_pairings: expected an integer >= 1"):
        AssociationParams(revisit_min_pairings=0)
    with pytest.raises(ValueError, match="revisit_min_pairings: 2 needs joint_compatibility=True"):
        AssociationParams(revisit_min_pairings=2)


def test_gate_pose_sigma_scale_widens_the_gate_for_an_overconfident_pose():
    """A landmark 10 m ahead, the pose heading sigma 0.01 rad and the bearing 0.04 rad off (4 sigma: outside
    the 99 % gate); gate_pose_sigma_scale = 3 takes it (the pose as 3x less certain), the default does not."""
    from slam._association import Associator
    lms = {0: (np.array([10.0, 0.0]), 1e-6 * np.eye(2), np.zeros((3, 2)))}
    P = np.diag([1e-8, 1e-8, 0.01 ** 2])
    o = Observation(0.04, 1e-4)
    got = {}
    for k in (1.0, 3.0):
        a = Associator(AssociationParams(mode="auto", gate_pose_sigma_scale=k))
        got[k] = a.associate(0, np.zeros(3), P, lms, [o]).matches
    assert got[1.0] == [], f"default: {got[1.0]}, expected the bearing outside the gate"
    assert got[3.0] == [(0, 0)], f"scale 3: {got[3.0]}, expected it matched"
    with pytest.raises(ValueError, match="gate_pose_sigma_scale: expected > 0"):
        AssociationParams(gate_pose_sigma_scale=0.0)


def _drive(assoc, frames, step_m=0.3):
    """Feed frames (lists of world points or None = a false alarm at a given bearing) along the x axis."""
    from slam._association import Associator  # noqa: F401  (type of assoc)
    promoted = []
    for k, pts in enumerate(frames):
        pose = np.array([k * step_m, 0.0, 0.0])
        obs = [Observation(q, SB) if isinstance(q, float) else _b(pose, q) for q in pts]
        res = assoc.associate(k, pose, np.zeros((3, 3)), {}, obs)
        promoted += [(k, nl.landmark_id, len(nl.rays)) for nl in res.new_landmarks]
    return promoted


def test_track_score_confirms_a_tree_seen_six_times_and_not_three_sightings_that_stop():
    """A tree at 10 m seen in 6 frames is promoted with the track score (after more sightings than the 3 of
    min_views); three consistent sightings of a point that is then in view but never seen again (the
    pattern two false alarms and a tree leave) are promoted without the score and deleted with it."""
    from slam._association import Associator
    tree = np.array([10.0, 3.0])
    kw = dict(mode="auto", min_parallax_deg=0.5, max_init_sigma_m=5.0, fov_deg=90.0,
              false_alarm_density_per_rad=0.46, p_detection=0.9)
    got = _drive(Associator(AssociationParams(track_score=True, **kw)), [[tree]] * 6, step_m=1.0)
    assert len(got) == 1 and got[0][2] > 3, f"track score, 6 sightings: promoted {got}, expected one after > 3"
    stop = [[tree]] * 3 + [[]] * 5
    plain = _drive(Associator(AssociationParams(**kw)), stop, step_m=1.0)
    assert len(plain) == 1, f"without the score 3 sightings promote: {plain}"
    a = Associator(AssociationParams(track_score=True, **kw))
    scored = _drive(a, stop, step_m=1.0)
    assert scored == [] and a.n_candidates == 0 and a.rejected_candidates == 1, \
        f"with the score: promoted {scored}, {a.n_candidates} live tracks, {a.rejected_candidates} deleted"


def test_track_score_hit_increment_follows_the_innovation():
    """The increment of a hit is ln(P_D N(nu; 0, S) / beta_FA): 0 for the second bearing, and for the third
    larger at nu = 0 than 3 sigma off by 4.5 (= 9 / 2)."""
    from slam._association import Associator, Ray, _Candidate
    a = Associator(AssociationParams(mode="auto", track_score=True))
    tree = np.array([10.0, 3.0])
    p0, p1, p2 = np.zeros(3), np.array([1.0, 0, 0]), np.array([2.0, 0, 0])
    c = _Candidate(0, [Ray(0, p0, _b(p0, tree), 0)], 0)
    assert a._hit_llr(c, p1, _b(p1, tree)) == 0.0
    c.rays.append(Ray(1, p1, _b(p1, tree), 1))
    c.xy, c.cov, _ = a._tri(c.rays)
    a._step = 2
    on = a._hit_llr(c, p2, _b(p2, tree))
    zhat, _, H = predict_observation(p2, c.xy)
    S = (H @ (c.cov + 0.2 ** 2 * np.eye(2)) @ H.T).item() + SB ** 2
    off = a._hit_llr(c, p2, Observation(_b(p2, tree).bearing + 3 * math.sqrt(S), SB))
    assert abs(on - off - 4.5) < 1e-6, f"llr at 0 and 3 sigma: {on:.4f}, {off:.4f}; difference expected 4.5"
    expect = math.log(0.9) - 0.5 * math.log(2 * math.pi * S) - math.log(0.46)
    assert abs(on - expect) < 1e-6, f"llr at nu = 0: {on:.6f}, expected {expect:.6f}"


def test_track_score_parameters_are_checked():
    with pytest.raises(ValueError, match="p_detection: expected a probability"):
        AssociationParams(p_detection=1.0)
    with pytest.raises(ValueError, match="false_alarm_density_per_rad: expected > 0"):
        AssociationParams(false_alarm_density_per_rad=0.0)
    with pytest.raises(ValueError, match="score_alpha \\+ score_beta: expected < 1"):
        AssociationParams(score_alpha=0.5, score_beta=0.6)


# ---------------------------------------------------------------- tracklet-first association (session 6)
from slam import Associator, ate_rmse, dead_reckoning                             # noqa: E402

_STEP = np.array([0.3, 0.0, 0.0])                 # odometry of the hand-built streams: 0.3 m straight on
_Q = np.diag([1e-6, 1e-6, 1e-8])                  # its covariance (tight: relative poses known)


def _tracklet_associator(**kw):
    kw.setdefault("tracklet_min_bind", 3)         # the hand-built streams are short (default 5)
    a = Associator(AssociationParams(mode="auto", max_range_m=20.0, tracklets=True, **kw))
    a._next_landmark_id = 100                     # new landmarks apart from the hand-made ones
    return a


def _landmark(xy, sigma=0.05):
    return (np.asarray(xy, dtype=float), sigma ** 2 * np.eye(2), np.zeros((3, 2)))


def _drive_frames(assoc, frames, landmarks, P_pose, start=0):
    """Feed frames (lists of Observation) from poses 0.3 m apart on the x axis (poses and odometry exact);
    return the AssociationResult of each frame."""
    out = []
    for k, obs in enumerate(frames, start=start):
        pose = np.array([0.3 * k, 0.0, 0.0])
        if k:
            assoc.motion(pose, _Q)
        out.append(assoc.associate(k, pose, P_pose, landmarks, obs))
    return out


def test_tracklet_false_alarm_that_does_not_repeat_never_binds():
    """Tree A (mapped) seen in every frame but frame 6, where a false alarm lies 4 degrees off A's bearing:
    inside the single-frame gate of A (pose heading sigma 3 degrees), which the nearest neighbour takes; a
    tracklet of one sighting is never tested against the map, so the tracklet association never matches it."""
    rng = np.random.default_rng(4)
    A = np.array([10.0, 3.0])
    P_pose = np.diag([0.05 ** 2, 0.05 ** 2, math.radians(3.0) ** 2])
    frames = []
    for k in range(12):
        pose = np.array([0.3 * k, 0.0, 0.0])
        if k == 6:
            fa = float(predict_observation(pose, A)[0][0]) + math.radians(4.0)
            frames.append([Observation(fa, SB)])
        else:
            frames.append([_b(pose, A, rng=rng)])
    plain = _drive_frames(Associator(AssociationParams(mode="auto", max_range_m=20.0)), frames, {0: _landmark(A)}, P_pose)
    assert plain[6].matches == [(0, 0)], f"nearest neighbour: expected the false alarm matched to A, got {plain[6].matches}"
    got = _drive_frames(_tracklet_associator(), frames, {0: _landmark(A)}, P_pose)
    print([r.matches for r in got])
    assert got[6].matches == [] and got[6].pending == [0], \
        f"tracklets: frame 6 matches {got[6].matches}, pending {got[6].pending}; expected none, [0]"
    assert all(r.matches == [(0, 0)] for k, r in enumerate(got) if k >= 2 and k not in (6,)), \
        f"A's own sightings: expected matched to A from frame 2 on, got {[r.matches for r in got]}"
    assert not any(r.new_landmarks for r in got), "expected no new landmark"


def test_tracklet_of_five_bearings_binds_to_its_tree_not_to_the_neighbour():
    """Trees A (10 m) and B mapped, B 1.5 degrees from A in every frame; only A is seen. A single bearing of
    the stream falls inside B's gate, the joint test of the five refuses B and binds A, with the earlier
    four sightings returned for the smoother."""
    rng = np.random.default_rng(11)
    A = np.array([9.0, 4.0])
    P_pose = np.diag([0.02 ** 2, 0.02 ** 2, math.radians(0.2) ** 2])
    frames, B_in_gate = [], 0
    assoc = _tracklet_associator(tracklet_min_bind=5)
    for k in range(5):
        pose = np.array([0.3 * k, 0.0, 0.0])
        frames.append([_b(pose, A, rng=rng)])
    # B: A's bearing turned by 1.5 degrees about each viewpoint, at 12 m (a different depth)
    pose_mid = np.array([0.6, 0.0, 0.0])
    ang = math.atan2(A[1], A[0] - 0.6) + math.radians(1.5)
    B = pose_mid[:2] + 12.0 * np.array([math.cos(ang), math.sin(ang)])
    lms = {0: _landmark(A), 1: _landmark(B)}
    for k, obs in enumerate(frames):
        pose = np.array([0.3 * k, 0.0, 0.0])
        off = abs(float(predict_observation(pose, B)[0][0] - predict_observation(pose, A)[0][0]))
        assert 1.0 < math.degrees(off) < 2.0, f"frame {k}: B is {math.degrees(off):.2f} degrees from A"
        _, cost, _ = assoc._gate_pair(pose, P_pose, B, *lms[1][1:], obs[0])
        B_in_gate += cost is not None
    assert B_in_gate >= 1, "the test needs a bearing inside B's single-frame gate"
    got = _drive_frames(assoc, frames, lms, P_pose)
    print(B_in_gate, [r.matches for r in got], [(l, len(rs)) for r in got for l, rs in r.bound])
    assert all(r.matches == [] for r in got[:4]), f"expected no match before 5 bearings, {[r.matches for r in got]}"
    assert got[4].matches == [(0, 0)], f"frame 4: expected the tracklet bound to A (0), got {got[4].matches}"
    assert [(l, sorted(r.step for r in rs)) for l, rs in got[4].bound] == [(0, [0, 1, 2, 3])], got[4].bound


def test_bound_tracklet_that_jumps_to_a_neighbour_is_cut():
    """A tracklet bound to A; A then disappears and its neighbour B (2.5 degrees away, mapped) is seen instead:
    B's sightings never feed A, and B's own tracklet binds to B."""
    rng = np.random.default_rng(5)
    A, B = np.array([10.0, 3.0]), np.array([10.0, 3.45])
    P_pose = np.diag([0.02 ** 2, 0.02 ** 2, math.radians(0.2) ** 2])
    frames = []
    for k in range(14):
        pose = np.array([0.3 * k, 0.0, 0.0])
        frames.append([_b(pose, A if k < 6 else B, rng=rng)])
    off = abs(float(predict_observation(np.array([1.8, 0, 0]), B)[0][0] - predict_observation(np.array([1.8, 0, 0]), A)[0][0]))
    assert 2.0 < math.degrees(off) < 3.0, math.degrees(off)
    got = _drive_frames(_tracklet_associator(), frames, {0: _landmark(A), 1: _landmark(B)}, P_pose)
    print([r.matches for r in got])
    assert all(r.matches == [(0, 0)] for r in got[2:6]), f"A's tracklet: expected bound to A, {[r.matches for r in got[:6]]}"
    assert all((0, 0) not in r.matches for r in got[6:]), f"B's sightings fed A: {[r.matches for r in got[6:]]}"
    assert any(r.matches == [(0, 1)] for r in got[6:]), f"B's tracklet never bound to B: {[r.matches for r in got[6:]]}"


def test_revisited_tree_new_tracklet_binds_to_its_old_landmark():
    """A tree mapped long ago (not associated for 200 steps) and seen again with 0.5 m and 1.5 degrees of
    pose uncertainty: its new tracklet binds to the old landmark, no new landmark is made."""
    rng = np.random.default_rng(2)
    A, C = np.array([68.0, 2.5]), np.array([68.0, -4.0])      # ahead of the poses of steps 200-207
    P_pose = np.diag([0.5 ** 2, 0.5 ** 2, math.radians(1.5) ** 2])
    lm_cov = np.diag([0.1, 0.1]) ** 2
    lms = {7: (A, lm_cov, np.zeros((3, 2))), 9: (C, lm_cov, np.zeros((3, 2)))}
    assoc = _tracklet_associator()
    assoc._last_seen = {7: 0, 9: 0}
    frames = [[_b(np.array([0.3 * k, 0.0, 0.0]), A, rng=rng)] for k in range(200, 208)]
    for k in range(200):
        assoc.motion(np.array([0.3 * k, 0.0, 0.0]), _Q)
    got = _drive_frames(assoc, frames, lms, P_pose, start=200)
    print([r.matches for r in got])
    assert any(r.matches == [(0, 7)] for r in got), f"expected the revisit bound to landmark 7, {[r.matches for r in got]}"
    assert not any(r.new_landmarks for r in got), "expected no new landmark (a split)"
    assert all((0, 9) not in r.matches for r in got)


@pytest.mark.parametrize("name", ["gtsam", "ekf"])
def test_tracklets_on_a_small_world_with_false_alarms(name):
    """Both back ends with tracklet association on the small world of the back-end tests (10 % misses, 20 %
    false alarms, odometry noise 3 % and 2 degrees per metre): less than half of odometry's error (measured:
    gtsam 0.24 m, EKF 0.15 m, odometry 0.61 m; the per-frame association: 0.70 and 0.74 m), and gtsam has factors for the
    earlier sightings of bound tracklets, counted once."""
    w = small_world(1, p_miss=0.1, spurious_fraction=0.2, odometry_translation_fraction=0.03,
                    odometry_rotation_deg_per_m=2.0)
    ap = AssociationParams(mode="auto", max_range_m=w.params.max_range_m, tracklets=True)
    b = run_world(w, name, "auto", params=SlamParams.bearing_only(ap, initial_pose=tuple(w.poses[0])))
    est = b.estimate()
    ate = ate_rmse(est.poses, w.poses)
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    print(name, "ATE", ate, "odometry", odo, b.assoc.tracklet_stats, len(est.landmarks))
    assert ate < 0.5 * odo, (ate, odo)
    if name == "gtsam":
        assert b.assoc.tracklet_stats["bound_rays"] > 0, b.assoc.tracklet_stats
        n = sum(len(s) for s in b._sightings.values())
        assert n == sum(b.n_obs.values()) == len(b.assignments), (n, sum(b.n_obs.values()), len(b.assignments))


def test_tracklet_parameters_are_checked():
    with pytest.raises(ValueError, match="tracklet_window: expected an integer >= 2"):
        AssociationParams(tracklet_window=1)
    with pytest.raises(ValueError, match="tracklet_min_bind: expected an integer >= 1"):
        AssociationParams(tracklet_min_bind=0)
    with pytest.raises(ValueError, match="tracklet_bound_gate_probability: expected a probability"):
        AssociationParams(tracklet_bound_gate_probability=1.0)
    with pytest.raises(ValueError, match="tracklet_ambiguity_margin: expected a finite value >= 0"):
        AssociationParams(tracklet_ambiguity_margin=-1.0)


def test_tracklet_revisit_waits_for_a_second_old_landmark_with_joint_compatibility():
    """joint_compatibility + revisit_min_pairings=2 with tracklets: a lone revisited tree's tracklet waits
    (its sightings neither matched nor a new landmark); once a second old tree's tracklet is ready, the two
    bind together, with the first one's waiting sightings."""
    rng = np.random.default_rng(8)
    A, C = np.array([68.0, 2.5]), np.array([70.0, -3.0])
    P_pose = np.diag([0.3 ** 2, 0.3 ** 2, math.radians(1.0) ** 2])
    lm_cov = np.diag([0.1, 0.1]) ** 2
    lms = {7: (A, lm_cov, np.zeros((3, 2))), 9: (C, lm_cov, np.zeros((3, 2)))}
    assoc = _tracklet_associator(joint_compatibility=True, revisit_min_pairings=2)
    assoc._last_seen = {7: 0, 9: 0}
    for k in range(200):
        assoc.motion(np.array([0.3 * k, 0.0, 0.0]), _Q)
    frames = []
    for k in range(200, 210):
        pose = np.array([0.3 * k, 0.0, 0.0])
        frames.append([_b(pose, A, rng=rng)] + ([_b(pose, C, rng=rng)] if k >= 205 else []))
    got = _drive_frames(assoc, frames, lms, P_pose, start=200)
    print([r.matches for r in got], assoc.deferred_revisits)
    assert all(r.matches == [] for r in got[:7]), f"expected the lone revisit to wait, {[r.matches for r in got]}"
    assert assoc.deferred_revisits >= 1
    assert sorted(got[7].matches) == [(0, 7), (1, 9)], f"frame 207: expected both bound, got {got[7].matches}"
    assert [l for l, _ in got[7].bound] == [7, 9] or sorted(l for l, _ in got[7].bound) == [7, 9]
    assert sum(len(rs) for l, rs in got[7].bound if l == 7) == 7, "the first tracklet's 7 waiting sightings"
    assert not any(r.new_landmarks for r in got)


def test_gate_fov_margin_keeps_a_landmark_predicted_out_of_view_from_a_detection():
    """Tuning seed 0's failure (session 8): a landmark 1.4 m away at -101 degrees with sigma 1.1 m gates a
    detection at -18 degrees (the linearised S is wide when the sigma is of the order of the range). With
    gate_fov_margin_deg 5 and a 60-degree field of view it is not gated; one predicted at -30 degrees still is."""
    from slam._association import Associator
    b = math.radians(-101.0)
    far_out = {0: (1.4 * np.array([math.cos(b), math.sin(b)]), 1.1 ** 2 * np.eye(2), np.zeros((3, 2)))}
    o = Observation(math.radians(-18.0), math.radians(0.5))
    P = np.diag([1e-4, 1e-4, math.radians(1.3) ** 2])
    got = {}
    for m in (None, 5.0):
        a = Associator(AssociationParams(mode="auto", fov_deg=60.0, gate_fov_margin_deg=m))
        got[m] = a.associate(0, np.zeros(3), P, far_out, [o]).matches
    assert got[None] == [(0, 0)], f"no bearing test: {got[None]}, expected the wide gate to take it"
    assert got[5.0] == [], f"margin 5 degrees: {got[5.0]}, expected no match (predicted 71 degrees out of view)"
    b = math.radians(-30.0)
    edge = {0: (5.0 * np.array([math.cos(b), math.sin(b)]), 0.3 ** 2 * np.eye(2), np.zeros((3, 2)))}
    a = Associator(AssociationParams(mode="auto", fov_deg=60.0, gate_fov_margin_deg=5.0))
    o = Observation(math.radians(-29.0), math.radians(0.5))
    assert a.associate(0, np.zeros(3), P, edge, [o]).matches == [(0, 0)], "a landmark at the edge of view"
    with pytest.raises(ValueError, match="gate_fov_margin_deg"):
        AssociationParams(gate_fov_margin_deg=-1.0)


def test_gate_max_landmark_bearing_sigma_skips_a_landmark_loose_relative_to_its_range():
    """sigma 1.1 m at 1.4 m: bearing sigma ~ 1.1 / 1.4 rad = 45 degrees > 10, not gated (no bearing test);
    sigma 0.3 m at 5 m (3.4 degrees) still is."""
    from slam._association import Associator
    P = np.diag([1e-4, 1e-4, math.radians(1.3) ** 2])
    b = math.radians(-40.0)
    loose = {0: (1.4 * np.array([math.cos(b), math.sin(b)]), 1.1 ** 2 * np.eye(2), np.zeros((3, 2)))}
    o = Observation(math.radians(-18.0), math.radians(0.5))
    got = {}
    for s in (None, 10.0):
        a = Associator(AssociationParams(mode="auto", gate_max_landmark_bearing_sigma_deg=s))
        got[s] = a.associate(0, np.zeros(3), P, loose, [o]).matches
    assert got[None] == [(0, 0)], f"no cap: {got[None]}, expected the wide gate to take it"
    assert got[10.0] == [], f"cap 10 degrees: {got[10.0]}, expected no match"
    b = math.radians(-30.0)
    tight = {0: (5.0 * np.array([math.cos(b), math.sin(b)]), 0.3 ** 2 * np.eye(2), np.zeros((3, 2)))}
    a = Associator(AssociationParams(mode="auto", gate_max_landmark_bearing_sigma_deg=10.0))
    assert a.associate(0, np.zeros(3), P, tight, [Observation(math.radians(-29.0), math.radians(0.5))]).matches \
        == [(0, 0)], "a landmark 3.4 degrees loose"
    with pytest.raises(ValueError, match="gate_max_landmark_bearing_sigma_deg"):
        AssociationParams(gate_max_landmark_bearing_sigma_deg=0.0)
