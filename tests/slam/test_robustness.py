"""Robustness of the automatic association: drift model, false alarms, close trees, pruning."""

import math

import numpy as np
import pytest

from slam import AssociationParams, Observation, SlamParams, make_backend
from slam.association import DriftModel, predict_observation
from slam._types import compose

SB = math.radians(0.3)          # bearing sigma, rad
SR = 0.2                        # range sigma, m


def _rb(pose, xy, landmark_id=None, rng=None):
    """Range-bearing observation of a point from a pose (optionally noisy)."""
    z, _, _ = predict_observation(pose, xy, with_range=True)
    b, r = float(z[0]), float(z[1])
    if rng is not None:
        b += rng.normal(0, SB)
        r += rng.normal(0, SR)
    return Observation(b, SB, r, SR, landmark_id)


def test_drift_model_matches_monte_carlo():
    """DriftModel's correlated bearing covariance equals the sample covariance of bearings from drifted
    dead-reckoned poses aligned at the anchor (30 steps, 3000 draws)."""
    rng = np.random.default_rng(0)
    n, u = 30, np.array([0.3, 0.0, 0.02])
    Q = np.diag([0.006 ** 2, 0.006 ** 2, 0.005 ** 2])
    true = [np.zeros(3)]
    for _ in range(n):
        true.append(compose(true[-1], u))
    true = np.array(true)
    L = np.array([8.0, 5.0])
    steps, k = [0, 10, 20, 30], 30
    errs = []
    for _ in range(3000):
        dr = [np.zeros(3)]
        for _ in range(n):
            dr.append(compose(dr[-1], u + rng.multivariate_normal(np.zeros(3), Q)))
        dr = np.array(dr)
        a = true[k, 2] - dr[k, 2]
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        e = []
        for i in steps:
            p = np.r_[true[k, :2] + R @ (dr[i, :2] - dr[k, :2]), dr[i, 2] + a]
            d = predict_observation(true[i], L)[0][0] - predict_observation(p, L)[0][0]
            e.append(math.atan2(math.sin(d), math.cos(d)))
        errs.append(e)
    C_mc = np.cov(np.array(errs).T)
    dm = DriftModel()
    for j in range(1, n + 1):
        dm.add(true[j], Q)
    H = np.array([predict_observation(true[i], L)[2][0] for i in steps])
    C = dm.covariance(steps, H, L, k)
    print("model\n", C, "\nMonte Carlo\n", C_mc)
    np.testing.assert_allclose(C, C_mc, atol=0.1 * C_mc[0, 0])
    assert C[3, 3] == 0.0 and C[0, 0] > C[1, 1] > C[2, 2] > 0


@pytest.mark.parametrize("name", ["ekf", "gtsam"])
def test_false_alarm_repeated_once_never_becomes_a_landmark(name):
    """A false alarm at the same place in two consecutive frames (a consistent pair) stays out of the map,
    while a real tree seen all along enters it."""
    rng = np.random.default_rng(3)
    tree, ghost = np.array([12.0, 3.0]), np.array([9.0, -2.0])
    b = make_backend(name, SlamParams.ranged(AssociationParams(mode="auto")))
    pose = np.zeros(3)
    for k in range(60):
        if k:
            b.predict([0.2, 0.0, 0.0])
            pose = compose(pose, [0.2, 0.0, 0.0])
        obs = [_rb(pose, tree, rng=rng)]
        if k in (20, 21):
            obs.append(_rb(pose, ghost, rng=rng))
        b.update(obs)
    b.finalize()
    est = b.estimate()
    xy = np.array([v[0] for v in est.landmarks.values()])
    print(name, "landmarks", xy)
    assert len(xy) == 1, xy
    err = float(np.hypot(*(xy[0] - tree)))
    assert err < 0.3, f"landmark {xy[0]} is {err:.3f} m from the tree {tree}, expected < 0.3 m"


@pytest.mark.parametrize("name", ["ekf", "gtsam"])
def test_two_trees_at_nearly_the_same_bearing_are_not_merged(name):
    """Two trees 2 degrees apart in bearing and 4 m apart in range, driven past with ranges: two
    landmarks, each with only its own sightings."""
    rng = np.random.default_rng(4)
    trees = np.array([[10.0, 0.35], [14.0, 0.49]])      # bearings from the origin: 2.0 and 2.0 degrees
    b = make_backend(name, SlamParams.ranged(AssociationParams(mode="auto")))
    pose = np.zeros(3)
    truth = {}
    for k in range(40):
        if k:
            b.predict([0.15, 0.0, 0.0])
            pose = compose(pose, [0.15, 0.0, 0.0])
        obs = [_rb(pose, t, rng=rng) for t in trees]
        order = rng.permutation(2)
        ids = b.update([obs[i] for i in order])
        for i, lid in zip(order, ids):
            if lid is not None:
                truth.setdefault(lid, set()).add(int(i))
    b.finalize()
    est = b.estimate()
    xy = np.array([v[0] for v in est.landmarks.values()])
    print(name, "landmarks", xy, "trees per landmark", truth)
    assert len(xy) == 2, xy
    assert len(truth) == 2 and all(len(v) == 1 for v in truth.values()), \
        f"trees per returned landmark id {truth}, expected two ids of one tree each"
    err = max(min(np.hypot(*(xy - t).T)) for t in trees)
    assert err < 0.3, f"largest tree-to-landmark distance {err:.3f} m, expected < 0.3 m: {xy}"


@pytest.mark.parametrize("name", ["ekf", "gtsam"])
def test_current_pose_is_the_latest_pose_of_the_estimate(name):
    rng = np.random.default_rng(5)
    b = make_backend(name, SlamParams.ranged(AssociationParams(mode="auto")))
    pose = np.zeros(3)
    for k in range(30):
        if k:
            b.predict([0.2, 0.0, 0.02])
            pose = compose(pose, [0.2, 0.0, 0.02])
        b.update([_rb(pose, np.array([8.0, 2.0]), rng=rng)])
        np.testing.assert_allclose(b.current_pose(), b.estimate().poses[-1], atol=1e-9)
