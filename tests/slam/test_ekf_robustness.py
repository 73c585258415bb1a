"""EKF robustness to false alarms: rangeless sightings in range-bearing streams; the landmark covariance
handed to the associator."""

import math

import numpy as np

from slam import AssociationParams, Observation, SlamParams, make_backend
from slam.association import predict_observation
from slam._types import compose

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

    p = SlamParams.ranged(AssociationParams(mode="auto"))
    clean, _, _ = _drive(p, frames(False), 40)
    dirty, _, ids = _drive(p, frames(True), 40)
    assert all(fr[1] is None for fr in ids[10:]), ids[10:]
    assert dirty.dropped_rangeless == 30, (dirty.dropped_rangeless, 30)
    dx = float(np.max(np.abs(dirty.kf.x - clean.kf.x))) if dirty.kf.n == clean.kf.n else math.inf
    assert dx < 1e-12, f"state moved by the rangeless sightings: {dx} (dims {dirty.kf.n}, {clean.kf.n})"
    assert clean.kf.n == 3 + 2 * len(TREES), clean.kf.n


