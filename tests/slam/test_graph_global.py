"""The factor graph: the end-of-run global re-association (EndOfRunParams.reassociate_rounds)."""

from dataclasses import replace

import numpy as np
import pytest
import gtsam
from gtsam.symbol_shorthand import L, X

from slam import AssociationParams, EndOfRunParams, SlamParams, ate_rmse, dead_reckoning
from slam.graph._covariance import banded_covariance, dense_covariance
from slam.datasets import run_world




def _params(w, **end_of_run):
    """Auto association on world ``w``, bearing-only; no re-association round, no window and no batch stage
    unless ``end_of_run`` (EndOfRunParams settings) sets them."""
    p = SlamParams.bearing_only(AssociationParams(mode="auto", max_range_m=w.params.max_range_m),
                                initial_pose=tuple(w.poses[0]))
    kw = {"reassociate_rounds": 0, "reassociate_window_steps": None, "batch_landmark_rounds": 0,
          "merge_min_pairs": 0, **end_of_run}
    return replace(p, end_of_run=replace(p.end_of_run, **kw))


def test_dense_covariance_matches_gtsam_marginals(false_alarm_world):
    """The dense inverse of the information matrix equals gtsam.Marginals' blocks (poses in the body-frame
    tangent, landmarks, a pose-landmark cross block) to 1e-8 relative."""
    w = false_alarm_world(2, spurious_fraction=0.0, p_miss=0.0)
    b = run_world(w, "gtsam", "auto", params=_params(w))
    cov, at = dense_covariance(b._batch_graph, b._batch)
    marg = gtsam.Marginals(b._batch_graph, b._batch)
    lid = sorted(b._landmarks)[0]
    for key in (X(0), X(80), X(160), L(lid)):
        want = marg.marginalCovariance(key)
        got = cov[at[key], at[key]]
        assert np.allclose(got, want, rtol=1e-8, atol=1e-12), f"{gtsam.DefaultKeyFormatter(key)}: {got} vs {want}"
    jm = marg.jointMarginalCovariance(gtsam.KeyVector([X(80), L(lid)]))
    got = cov[at[X(80)], at[L(lid)]]
    assert np.allclose(got, jm.at(X(80), L(lid)), rtol=1e-8, atol=1e-12), (got, jm.at(X(80), L(lid)))


def test_banded_covariance_matches_the_dense_inverse(false_alarm_world):
    """The Schur complement on the banded pose block with the selected inversion gives the
    dense inverse's blocks (every 7th pose, poses with landmarks, all landmark pairs) to 1e-8 relative; two
    different poses are refused."""
    w = false_alarm_world(2, spurious_fraction=0.0, p_miss=0.0)
    b = run_world(w, "gtsam", "auto", params=_params(w))
    cov, at = dense_covariance(b._batch_graph, b._batch)
    blk = banded_covariance(b._batch_graph, b._batch)
    assert blk is not None, "the odometry chain's pose block was not taken as banded"
    lids = sorted(b._landmarks)
    assert len(lids) >= 5, lids
    pairs = [(X(k), X(k)) for k in range(0, b.step + 1, 7)]
    pairs += [(X(k), L(j)) for k in range(0, b.step + 1, 20) for j in lids] + [(L(j), X(33)) for j in lids]
    pairs += [(L(i), L(j)) for i in lids for j in lids]
    for a, c in pairs:
        want = cov[at[a], at[c]]
        scale = max(np.abs(cov[at[a], at[a]]).max(), np.abs(cov[at[c], at[c]]).max())
        got = blk(a, c)
        assert got.shape == want.shape and np.abs(got - want).max() <= 1e-8 * scale, \
            f"{gtsam.DefaultKeyFormatter(a)}, {gtsam.DefaultKeyFormatter(c)}: {got} vs {want}"
    with pytest.raises(ValueError, match="two different poses"):
        blk(X(3), X(4))


def test_banded_covariance_declines_a_pose_loop():
    """A pose-pose factor far off the chain (X(0) - X(30)) makes the pose block's half-bandwidth 92 > 8:
    None (the caller falls back to the dense inverse or gtsam.Marginals)."""
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    n = gtsam.noiseModel.Diagonal.Sigmas([0.1, 0.1, 0.01])
    g.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(), n))
    for k in range(31):
        v.insert(X(k), gtsam.Pose2(float(k), 0.0, 0.0))
        if k:
            g.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), gtsam.Pose2(1.0, 0.0, 0.0), n))
    assert banded_covariance(g, v) is not None
    g.add(gtsam.BetweenFactorPose2(X(0), X(30), gtsam.Pose2(30.0, 0.0, 0.0), n))
    assert banded_covariance(g, v) is None


def test_global_reassociation_keeps_the_books_and_uses_more_true_sightings(false_alarm_world):
    """With 30 % false alarms: after 2 rounds every listed sighting has exactly one bearing factor on
    (X(k), L(j)) in the batch graph and no other observation factor is left, each kept landmark has at least
    prune_min_observations sightings, the map holds more true detections (of its landmark's majority tree)
    than the online association left, and the run ends below dead reckoning."""
    w = false_alarm_world(3)
    truth = [o.landmark_id for f in w.frames for o in f]
    plain = run_world(w, "gtsam", "auto", params=_params(w))
    b = run_world(w, "gtsam", "auto", params=_params(w, reassociate_rounds=2))
    assert b.global_changes and b.global_changes[0] > 0, b.global_changes
    factors = {}
    g = b._batch_graph
    for i in range(g.size()):
        f = g.at(i)
        if isinstance(f, gtsam.BearingFactor2D):
            factors.setdefault(tuple(f.keys()), 0)
            factors[tuple(f.keys())] += 1
    listed = {}
    for lid, s in b._sightings.items():
        assert lid in b._landmarks, lid
        assert len(s) >= b.params.prune.min_observations, (lid, len(s))
        for k, _, serial in s:
            assert b.assignments[serial] == lid, (serial, b.assignments.get(serial), lid)
            listed[(X(k), L(lid))] = listed.get((X(k), L(lid)), 0) + 1
    assert factors == listed, f"{len(factors)} factor pairs against {len(listed)} listed sightings"
    assert len(b.assignments) == sum(listed.values())

    def true_used(bk):
        by = {}
        for s, lid in bk.assignments.items():
            by.setdefault(lid, []).append(truth[s])
        n = 0
        for ids in by.values():
            t = max(set(ids), key=lambda t: (ids.count(t), t is not None))
            n += sum(1 for i in ids if i == t and i is not None)
        return n
    n_plain, n_global = true_used(plain), true_used(b)
    print("true sightings used: online", n_plain, "global", n_global, "changes", b.global_changes)
    assert n_global > n_plain, (n_global, n_plain)
    ate = ate_rmse(b.estimate().poses, w.poses)
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    assert ate < odo, f"ATE {ate:.3f} m, expected below dead reckoning {odo:.3f} m"


def test_global_reassociation_window_restricts_candidates(false_alarm_world):
    """reassociate_window_steps=0: a detection may only join a landmark already seen in its own frame, so
    no sighting moves to a landmark that had none in that frame."""
    w = false_alarm_world(3)
    b = run_world(w, "gtsam", "auto", params=_params(w, reassociate_rounds=1, reassociate_window_steps=0))
    assert b.global_changes and b.global_changes[0] > 0, \
        f"the round changed nothing ({b.global_changes}): the test does not exercise the window"
    plain = run_world(w, "gtsam", "auto", params=_params(w))
    before = {(k, lid) for lid, s in plain._sightings.items() for k, _, _ in s}
    after = {(k, lid) for lid, s in b._sightings.items() for k, _, _ in s}
    assert after <= before, sorted(after - before)[:5]


@pytest.mark.parametrize("kw", [dict(reassociate_rounds=-1), dict(reassociate_gate_probability=1.0),
                                dict(reassociate_gate_probability=0.0), dict(reassociate_window_steps=-2)])
def test_bad_reassociation_params_raise(kw):
    with pytest.raises(ValueError, match=f"EndOfRunParams.{next(iter(kw))}: expected"):
        EndOfRunParams(**kw)


def test_marginals_fallback_gives_the_same_pairings(monkeypatch, false_alarm_world):
    """The three sources of the blocks give the same pairings and the same final trajectory (to 1e-6 m):
    the banded covariance (default), the dense inverse (POSE_BAND_MAX < 0) and, above DENSE_MAX_UNKNOWNS,
    gtsam.Marginals per frame."""
    import slam.graph._covariance as covariance_module
    w = false_alarm_world(3)
    banded = run_world(w, "gtsam", "auto", params=_params(w, reassociate_rounds=1))
    monkeypatch.setattr(covariance_module, "POSE_BAND_MAX", -1)
    dense = run_world(w, "gtsam", "auto", params=_params(w, reassociate_rounds=1))
    monkeypatch.setattr(covariance_module, "DENSE_MAX_UNKNOWNS", 0)
    sparse = run_world(w, "gtsam", "auto", params=_params(w, reassociate_rounds=1))
    assert dense.global_changes and dense.global_changes[0] > 0, dense.global_changes
    for name, b in (("banded", banded), ("Marginals", sparse)):
        assert b.assignments == dense.assignments, \
            f"{name}: {len(set(b.assignments.items()) ^ set(dense.assignments.items()))} pairings differ"
        d = np.abs(b.estimate().poses - dense.estimate().poses).max()
        assert d < 1e-6, f"{name}: poses differ by {d:.2e}"


def test_default_runs_the_rounds_and_zero_rounds_leaves_the_window_unused(false_alarm_world):
    """The default is 3 rounds in a 10-step window, and the default run re-associates (global_changes
    recorded); ``reassociate_rounds=0`` leaves the window unused: the same pairings and trajectory (to 0 m)
    as rounds 0 without a window, no round run."""
    end = SlamParams().end_of_run
    assert (end.reassociate_rounds, end.reassociate_window_steps) == (3, 10), end
    w = false_alarm_world(3)
    ap = AssociationParams(mode="auto", max_range_m=w.params.max_range_m)
    default = run_world(w, "gtsam", "auto", params=SlamParams.bearing_only(ap, initial_pose=tuple(w.poses[0])))
    assert getattr(default, "global_changes", None), "the default ran no re-association round"
    off = run_world(w, "gtsam", "auto", params=_params(w, reassociate_window_steps=10))
    old = run_world(w, "gtsam", "auto", params=_params(w))
    assert not getattr(off, "global_changes", None), off.global_changes
    assert off.assignments == old.assignments, \
        f"{len(set(off.assignments.items()) ^ set(old.assignments.items()))} pairings differ"
    d = float(np.abs(off.estimate().poses - old.estimate().poses).max())
    assert d == 0.0, f"poses differ by {d:.2e} m"
