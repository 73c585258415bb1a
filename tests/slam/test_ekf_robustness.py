"""EKF robustness to false alarms: rangeless sightings in range-bearing streams, the per-update innovation
gate, landmark existence management (deletion of landmarks that are not re-observed)."""

import math

import numpy as np
import pytest

from slam import AssociationParams, Observation, SlamParams, make_backend
from slam.association import predict_observation
from slam._backend import compose

SB = math.radians(0.3)          # bearing sigma, rad
SR = 0.2                        # range sigma, m
STEP = [0.2, 0.0, 0.0]          # odometry per frame: 0.2 m straight ahead


def _rb(pose, xy, rng, landmark_id=None):
    """Noisy range-bearing observation of a point from a pose."""
    z, _, _ = predict_observation(pose, xy, with_range=True)
    return Observation(float(z[0]) + rng.normal(0, SB), SB, float(z[1]) + rng.normal(0, SR), SR, landmark_id)


def _drive(params, frames, n_steps, landmark_ids=None):
    """Drive straight along x; ``frames(k, pose)`` gives frame k's observations. Returns the back end, the
    true poses and each frame's returned ids."""
    b = make_backend("ekf", params, landmark_ids=landmark_ids)
    pose, poses, ids = np.zeros(3), [], []
    for k in range(n_steps):
        if k:
            b.predict(STEP)
            pose = compose(pose, STEP)
        poses.append(pose.copy())
        ids.append(b.update(frames(k, pose)))
    return b, np.array(poses), ids


TREES = np.array([[12.0, 3.0], [15.0, -4.0], [20.0, 2.0]])


def test_rangeless_sightings_are_dropped_in_a_range_bearing_stream():
    """With ranges on, a sighting without a range (a base at or above the horizon: canopy against the sky)
    changes nothing: same state as without it, id None, counted; a bearing-only stream still uses them."""
    def frames(with_ghost):
        def f(k, pose):
            rng = np.random.default_rng(k)
            obs = [_rb(pose, t, rng) for t in TREES]
            if with_ghost and k >= 10:
                z, _, _ = predict_observation(pose, TREES[0])
                obs.insert(1, Observation(float(z[0]) + math.radians(1.0), SB))   # 1 degree off tree 0
            return obs
        return f

    p = SlamParams(association=AssociationParams(mode="auto"), use_range=True)
    clean, _, _ = _drive(p, frames(False), 40)
    dirty, _, ids = _drive(p, frames(True), 40)
    assert all(fr[1] is None for fr in ids[10:]), ids[10:]
    assert dirty.dropped_rangeless == 30, (dirty.dropped_rangeless, 30)
    dx = float(np.max(np.abs(dirty.kf.x - clean.kf.x))) if dirty.kf.n == clean.kf.n else math.inf
    assert dx < 1e-12, f"state moved by the rangeless sightings: {dx} (dims {dirty.kf.n}, {clean.kf.n})"
    assert clean.kf.n == 3 + 2 * len(TREES), clean.kf.n

    kept = _drive(SlamParams(association=AssociationParams(mode="auto"), use_range=True,
                             ekf_drop_rangeless=False), frames(True), 40)[0]
    assert kept.dropped_rangeless == 0 and float(np.max(np.abs(kept.kf.x[:3] - clean.kf.x[:3]))) > 1e-6, \
        "with ekf_drop_rangeless=False the rangeless sightings should be used"


def test_update_gate_refuses_an_outlier_on_a_mature_landmark():
    """Known association has no associator gate: a 20 degree error on one sighting of a landmark seen 20
    times moves the filter unless the per-update innovation gate refuses it."""
    def f(k, pose):
        rng = np.random.default_rng(200 + k)
        obs = [_rb(pose, t, rng, landmark_id=j) for j, t in enumerate(TREES)]
        if k == 25:
            o = obs[0]
            obs[0] = Observation(o.bearing + math.radians(20.0), SB, o.range, SR, 0)
        return obs

    def run(gate):
        p = SlamParams(association=AssociationParams(mode="known"), use_range=True,
                       ekf_update_gate_probability=gate)
        return _drive(p, f, 40, landmark_ids=range(len(TREES)))

    gated, poses, ids = run(0.999)
    plain = run(None)[0]
    assert gated.rejected_updates == 1, (gated.rejected_updates, 1)
    assert ids[25][0] is None and ids[25][1] == 1, ids[25]
    err = {n: float(np.hypot(*(b.estimate().poses[25, :2] - poses[25, :2]))) for n, b in (("gated", gated),
                                                                                          ("plain", plain))}
    print("position error at the outlier's frame:", err)
    assert err["gated"] < 0.05 and err["plain"] > 3 * err["gated"], err
    with pytest.raises(ValueError, match="ekf_update_gate_probability"):
        SlamParams(ekf_update_gate_probability=1.0)


def test_landmark_that_is_not_reobserved_is_deleted():
    """A false alarm that repeats consistently for 12 frames enters the map; once gone while predicted in
    view, it is marginalised out after ``ekf_max_missed_frames`` frames; the trees stay and P stays SPD."""
    ghost = np.array([14.0, 1.0])

    def f(k, pose):
        rng = np.random.default_rng(300 + k)
        obs = [_rb(pose, t, rng) for t in TREES if predict_observation(pose, t, True)[0][1] > 2.0]
        if 5 <= k < 17:
            obs.append(_rb(pose, ghost, rng))
        return obs

    def run(n_missed):
        p = SlamParams(association=AssociationParams(mode="auto"), use_range=True,
                       ekf_max_missed_frames=n_missed, ekf_existence_max_sightings=30)
        return _drive(p, f, 45)[0]

    kept, pruned = run(None), run(5)
    def near(b, xy):
        return [lid for lid, c in b.kf.index.items() if np.hypot(*(b.kf.x[c:c + 2, 0] - xy)) < 1.0]

    assert len(near(kept, ghost)) == 1, "the repeated false alarm should have entered the map without deletion"
    assert near(pruned, ghost) == [] and len(pruned.deleted) == 1, (near(pruned, ghost), pruned.deleted)
    assert all(len(near(pruned, t)) == 1 for t in TREES), {lid: pruned.kf.x[c:c + 2, 0]
                                                           for lid, c in pruned.kf.index.items()}
    assert pruned.kf.n == 3 + 2 * len(TREES), pruned.kf.n
    lam = np.linalg.eigvalsh(pruned.kf.P)
    assert lam[0] > 0 and np.allclose(pruned.kf.P, pruned.kf.P.T), \
        (lam[0], float(np.max(np.abs(pruned.kf.P - pruned.kf.P.T))))
    with pytest.raises(ValueError, match="ekf_max_missed_frames"):
        SlamParams(ekf_max_missed_frames=0)


def test_range_bias_state_absorbs_a_per_tree_range_offset():
    """Each tree's ranges are off by its own constant (a base found above or below the foot: +1.5, -1.0,
    +0.8 m); with a range-bias state per landmark the map follows the bearings' parallax instead, and the
    biases of the trees passed to the side are recovered; P stays symmetric positive definite."""
    offsets = np.array([1.5, -1.0, 0.8])

    def f(k, pose):
        rng = np.random.default_rng(400 + k)
        obs = []
        for t, off in zip(TREES, offsets):
            o = _rb(pose, t, rng)
            if o.range > 2.0:
                obs.append(Observation(o.bearing, o.sigma_bearing, o.range + off, o.sigma_range))
        return obs

    def map_error(sigma_b):
        p = SlamParams(association=AssociationParams(mode="auto"), use_range=True, ekf_range_bias_sigma_m=sigma_b)
        b = _drive(p, f, 50)[0]
        xy = {lid: b.kf.x[c:c + 2, 0] for lid, c in b.kf.index.items()}
        err = {lid: float(np.min(np.hypot(*(TREES - v).T))) for lid, v in xy.items()}
        near = {lid: int(np.argmin(np.hypot(*(TREES - v).T))) for lid, v in xy.items()}
        bias = {near[lid]: float(b.kf.x[c, 0]) for lid, c in b.kf.bias.items()}
        lam = np.linalg.eigvalsh(b.kf.P)
        assert lam[0] > 0 and np.allclose(b.kf.P, b.kf.P.T), \
            (sigma_b, lam[0], float(np.max(np.abs(b.kf.P - b.kf.P.T))))
        return float(np.sqrt(np.mean(np.square(list(err.values()))))), bias, len(xy)

    e0, b0, n0 = map_error(None)
    e1, b1, n1 = map_error(1.0)
    print("map RMSE without / with the bias state:", e0, e1, "biases", b1)
    assert n0 == n1 == len(TREES) and b0 == {}, (n0, n1, b0)
    assert e1 < 0.6 * e0, (e1, e0)
    # trees 0 and 1 pass 3-4 m to the side (parallax); tree 2, nearly ahead, leaves its bias loose
    assert all(abs(b1[j] - offsets[j]) < 0.4 for j in (0, 1)), (b1, offsets)
    with pytest.raises(ValueError, match="ekf_range_bias_sigma_m"):
        SlamParams(ekf_range_bias_sigma_m=-1.0)


