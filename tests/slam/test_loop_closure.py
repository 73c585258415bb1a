"""Loop closure by map-to-map registration (slam._loop_closure) and its use by the associator and gtsam."""

import math

import numpy as np
import pytest

from slam import AssociationParams, Observation, SlamParams, make_backend
from slam.association import CandidateParams, predict_observation
from slam._loop_closure import LoopClosureParams, fit_se2, register_landmarks


def _rot(theta):
    return np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])


def _covs(n, sigma):
    return np.tile(sigma ** 2 * np.eye(2), (n, 1, 1))


def test_fit_se2_recovers_an_exact_transform():
    rng = np.random.default_rng(0)
    a = rng.uniform(-10, 10, (5, 2))
    b = a @ _rot(0.7).T + np.array([3.0, -2.0])
    theta, t = fit_se2(a, b)
    assert abs(theta - 0.7) < 1e-12 and np.allclose(t, [3.0, -2.0], atol=1e-12), \
        f"theta {theta}, t {t}; expected 0.7, [3, -2]"


def test_a_rotated_shifted_noisy_copy_with_outliers_is_found():
    """Six of 25 old trees seen again through a drifted frame (0.3 rad, 4 m), 0.1 m noise, plus two recent
    landmarks that are new trees: the six pairs and the transform are found, the new trees left out."""
    rng = np.random.default_rng(3)
    B = rng.uniform(-20, 20, (25, 2))
    theta, t = 0.3, np.array([4.0, -3.0])
    idx = np.array([2, 5, 9, 13, 17, 21])
    A = (B[idx] - t) @ _rot(theta)                               # A = R^T (B - t): B = R A + t
    A = A + rng.normal(0, 0.1, A.shape)
    A = np.vstack([A, [[30.0, 30.0], [-31.0, 28.0]]])           # two new trees, far from every old one
    r = register_landmarks(A, _covs(len(A), 0.1), B, _covs(len(B), 0.1), search_radius_m=15.0)
    print(r)
    assert r.accepted, r.reason
    got = {int(i): int(j) for i, j in r.pairs}
    assert got == {i: int(j) for i, j in enumerate(idx)}, f"pairs {got}, expected {dict(enumerate(idx.tolist()))}"
    assert abs(r.theta - theta) < 0.03 and np.linalg.norm(r.t - t) < 0.3, \
        f"theta {r.theta}, t {r.t}; expected {theta} +- 0.03, {t} +- 0.3 m"
    # pairs that are not allowed (seen at the same time) are not made: forbid one true pair, the best
    # hypothesis is the five others (5 against an alternative of 4 is below the margin of 2: refused)
    allowed = np.ones((len(A), len(B)), dtype=bool)
    allowed[0, idx[0]] = False
    r2 = register_landmarks(A, _covs(len(A), 0.1), B, _covs(len(B), 0.1), search_radius_m=15.0, allowed=allowed)
    got2 = {int(i): int(j) for i, j in r2.pairs}
    assert got2 == {i: int(idx[i]) for i in range(1, 6)}, (r2.reason, got2)


def test_a_random_unrelated_set_is_refused():
    """Recent landmarks that are all new trees: no registration is accepted (10 random draws)."""
    accepted = []
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        B = rng.uniform(-20, 20, (25, 2))
        A = rng.uniform(-20, 20, (6, 2))
        r = register_landmarks(A, _covs(6, 0.1), B, _covs(25, 0.1), search_radius_m=10.0)
        if r.accepted:
            accepted.append((seed, r.pairs.tolist(), r.n_second))
    assert not accepted, f"accepted registrations of unrelated sets: {accepted}"


def test_an_ambiguous_regular_grid_is_refused():
    """A 3 x 3 patch of a 5 m tree grid matches the old 8 x 8 grid at several shifts equally well."""
    g = np.array([[x, y] for x in range(0, 40, 5) for y in range(0, 40, 5)], dtype=float)
    a = np.array([[x, y] for x in range(10, 25, 5) for y in range(10, 25, 5)], dtype=float) + 0.7
    r = register_landmarks(a, _covs(len(a), 0.05), g, _covs(len(g), 0.05), search_radius_m=8.0)
    assert not r.accepted and "ambiguous" in r.reason, r
    assert r.n_second >= len(r.pairs) - 1, r
    # the same patch on an irregular (jittered) grid is found
    rng = np.random.default_rng(1)
    gj = g + rng.uniform(-1.5, 1.5, g.shape)
    inside = [k for k, p in enumerate(g) if 10 <= p[0] <= 20 and 10 <= p[1] <= 20]
    aj = gj[inside] + 0.7 + rng.normal(0, 0.05, (len(inside), 2))
    r2 = register_landmarks(aj, _covs(len(aj), 0.05), gj, _covs(len(gj), 0.05), search_radius_m=8.0)
    assert r2.accepted, r2.reason
    assert {int(j) for _, j in r2.pairs} == set(inside), r2.pairs


def test_bad_input_raises():
    A, B = np.zeros((3, 2)), np.ones((4, 2))
    with pytest.raises(ValueError, match=r"xy_a: expected positions of shape \(n, 2\)"):
        register_landmarks(np.zeros((3, 3)), _covs(3, 0.1), B, _covs(4, 0.1))
    with pytest.raises(ValueError, match=r"xy_b covariances: expected shape \(4, 2, 2\)"):
        register_landmarks(A, _covs(3, 0.1), B, _covs(3, 0.1))
    with pytest.raises(ValueError, match="xy_a: expected finite positions and covariances"):
        register_landmarks(np.array([[0, 0], [1, np.nan], [2, 2]]), _covs(3, 0.1), B, _covs(4, 0.1))
    with pytest.raises(ValueError, match="search_radius_m: expected a finite value > 0"):
        register_landmarks(A, _covs(3, 0.1), B, _covs(4, 0.1), search_radius_m=-1.0)
    with pytest.raises(ValueError, match=r"allowed: expected a boolean array of shape \(3, 4\)"):
        register_landmarks(A, _covs(3, 0.1), B, _covs(4, 0.1), allowed=np.ones((4, 3), dtype=bool))
    with pytest.raises(TypeError, match="params: expected LoopClosureParams"):
        register_landmarks(A, _covs(3, 0.1), B, _covs(4, 0.1), params={"min_pairs": 3})
    with pytest.raises(ValueError, match="LoopClosureParams.min_pairs: expected an integer >= 2"):
        LoopClosureParams(min_pairs=1)
    with pytest.raises(TypeError, match="AssociationParams.loop_closure: expected None or LoopClosureParams"):
        AssociationParams(loop_closure={"min_pairs": 3})


def test_the_ekf_refuses_loop_closure():
    p = SlamParams(association=AssociationParams(loop_closure=LoopClosureParams()))
    with pytest.raises(ValueError, match="loop_closure: the EKF back end cannot apply the merges"):
        make_backend("ekf", p)


def _drifting_loop(seed=0, heading_bias=0.001):
    """Trees around a 10 m circle driven twice, range-bearing sightings (0.01 rad, 0.05 m) within 9 m, and
    odometry whose heading is biased by ``heading_bias`` rad a step beyond what the back end is told: at
    the revisit the pose is metres off while its covariance says centimetres, so the trees seen again fall
    outside their gates."""
    rng = np.random.default_rng(seed)
    n = 160
    ang = np.linspace(0, 2 * np.pi, n + 1)[:-1]
    trees = []
    while len(trees) < 24:
        p = rng.uniform(-15, 15, 2)
        if 6.0 < np.hypot(*p) < 14.0 and all(np.hypot(*(p - q)) > 2.5 for q in trees):
            trees.append(p)
    trees = np.array(trees)
    truth = [np.array([10 * math.cos(a), 10 * math.sin(a), a + math.pi / 2]) for a in np.concatenate([ang, ang])]
    odo = []
    for k in range(1, len(truth)):
        p, q = truth[k - 1], truth[k]
        c, s = math.cos(p[2]), math.sin(p[2])
        d = q[:2] - p[:2]
        u = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], math.atan2(math.sin(q[2] - p[2]), math.cos(q[2] - p[2]))])
        odo.append(u + np.array([rng.normal(0, 0.003), rng.normal(0, 0.003), heading_bias + rng.normal(0, 1e-4)]))
    frames = []
    for pose in truth:
        obs = []
        for j, xy in enumerate(trees):
            z, _, _ = predict_observation(pose, xy, with_range=True)
            if z[1] <= 9.0:
                obs.append((j, Observation(float(z[0]) + rng.normal(0, 0.01), 0.01, float(z[1]) + rng.normal(0, 0.05), 0.05)))
        frames.append(obs)
    return np.array(truth), odo, frames


def _run(truth, odo, frames, loop_closure):
    ap = AssociationParams(mode="auto", max_range_m=10.0, candidates=CandidateParams(min_views_range=2),
                           loop_closure=loop_closure)
    b = make_backend("gtsam", SlamParams.ranged(ap, initial_pose=tuple(truth[0])))
    true_of = {}
    for k, frame in enumerate(frames):
        if k:
            b.predict(odo[k - 1], np.diag([1e-5, 1e-5, 1e-7]))
        ids = b.update([o for _, o in frame])
        for (j, _), lid in zip(frame, ids):
            if lid is not None:
                true_of.setdefault(lid, []).append(j)
    b.finalize()
    b.true_of = {lid: max(set(v), key=v.count) for lid, v in true_of.items()}   # majority tree per id returned
    return b


def test_gtsam_merges_the_revisited_trees_and_closes_the_loop():
    """Without the registration the revisited trees become new landmarks (splits) and the second lap
    drifts; with it the recent landmarks are merged into the old ones (each merge joins sightings of one
    true tree), merged ids leave the outputs, the map is smaller and the trajectory error falls."""
    truth, odo, frames = _drifting_loop()
    lc = LoopClosureParams(search_radius_m=10.0, window_steps=60, old_steps=60, every_steps=5)
    runs = {name: _run(truth, odo, frames, p) for name, p in (("off", None), ("on", lc))}
    tree_of = {}
    serial = 0
    for frame in frames:
        for j, _ in frame:
            tree_of[serial] = j
            serial += 1
    out = {}
    for name, b in runs.items():
        est = b.estimate()
        err = float(np.sqrt(np.mean(np.sum((est.poses[:, :2] - truth[:, :2]) ** 2, axis=1))))
        trees_per_lm = {}
        for s, lid in b.assignments.items():
            trees_per_lm.setdefault(lid, []).append(tree_of[s])
        major = {lid: max(set(v), key=v.count) for lid, v in trees_per_lm.items()}
        lms_per_tree = {}
        for lid, j in major.items():
            lms_per_tree.setdefault(j, set()).add(lid)
        out[name] = dict(ate=err, landmarks=len(est.landmarks), split=sum(len(v) > 1 for v in lms_per_tree.values()),
                         merged=dict(b.merged), ids=set(b.assignments.values()), est_ids=set(est.landmarks))
    print({k: {kk: vv for kk, vv in v.items() if kk not in ("ids", "est_ids")} for k, v in out.items()})
    off, on = out["off"], out["on"]
    assert off["split"] >= 5, f"expected the revisit to split trees without loop closure, got {off['split']}"
    assert on["merged"], "expected merges with loop closure"
    t = runs["on"].true_of
    wrong = {new: old for new, old in on["merged"].items() if t.get(new) != t.get(old)}
    assert not wrong, f"merges of different trees: {wrong} (trees {[(t.get(a), t.get(b)) for a, b in wrong.items()]})"
    # the heading bias keeps rotating what is built after the closure, so duplicates are still made (and
    # partly merged again): the map is smaller, not free of splits
    assert on["landmarks"] <= off["landmarks"] - 5, f"landmarks with loop closure {on['landmarks']}, off {off['landmarks']}"
    assert not (set(on["merged"]) & on["ids"]), "a merged id still holds sightings in assignments"
    assert not (set(on["merged"]) & on["est_ids"]), "a merged id is still in the estimate's landmarks"
    assert on["ate"] < 0.5 * off["ate"], f"ATE with loop closure {on['ate']:.3f} m, off {off['ate']:.3f} m"
