"""The dense-stand preset's back-end settings on a small 2-D world: ranged sightings of trees a few metres
apart, with false alarms."""

import math
from dataclasses import replace

import numpy as np
import pytest

from slam import Observation, SlamParams, make_backend
from slam.association import predict_observation
from slam._types import compose
from trunkslam._loop_params import LoopParams, dense_stand_slam, loop_detector_params

SB = math.radians(0.3)          # bearing sigma, rad


def _drive(params, seed, false_alarms):
    """gtsam driving 24 m along x past six trees 3-4 m apart; 10 % of the sightings missed, ranges with 2 %
    noise (sigma 10 %), ``false_alarms`` per frame (Poisson) at random bearings and 2-15 m. Returns the
    distance of every landmark to its nearest tree and the true trees."""
    rng = np.random.default_rng(seed)
    trees = np.array([[8.0, 2.0], [11.0, -2.5], [15.0, 3.0], [18.0, -1.5], [22.0, 2.5], [26.0, -3.0]])
    u = np.array([0.2, 0.0, 0.0])
    a = params.association
    be = make_backend("gtsam", replace(params, association=replace(a, max_range_m=15.0)))
    pose = np.zeros(3)
    for k in range(121):
        if k:
            pose = compose(pose, u)
            be.predict(u + rng.normal(0, [0.004, 0.004, 0.002]), np.diag([0.004, 0.004, 0.002]) ** 2)
        obs = []
        for t in trees:
            z, _, _ = predict_observation(pose, t, with_range=True)
            b, r = float(z[0]), float(z[1])
            if abs(b) < math.radians(40) and 1.0 < r < 15.0 and rng.random() > 0.1:
                r_obs = r * (1.0 + rng.normal(0, 0.02))
                obs.append(Observation(b + rng.normal(0, SB), SB, r_obs, 0.1 * r_obs))
        for _ in range(rng.poisson(false_alarms)):
            r = rng.uniform(2.0, 15.0)
            obs.append(Observation(rng.uniform(-0.7, 0.7), SB, r, 0.1 * r))
        be.update(obs)
    be.finalize()
    est = be.estimate()
    return np.array([float(np.min(np.hypot(*(trees - np.asarray(xy)).T))) for xy, _ in est.landmarks.values()])


def test_dense_stand_runs_the_graph_without_the_range_bias_or_the_width_gate_and_keeps_the_cut():
    p = LoopParams.dense_stand(detector="edgeflow")
    assert p.slam.graph.range_bias_sigma_m is None, p.slam.graph.range_bias_sigma_m
    assert LoopParams().slam.graph.range_bias_sigma_m == 0.5, LoopParams().slam.graph.range_bias_sigma_m
    gates = p.slam.association.gates
    assert gates.width_ratio is None, f"dense stand's width gate: {gates.width_ratio}, expected None"
    park = LoopParams().slam.association.gates.width_ratio
    assert park == 1.5, f"the park's width gate: {park}, expected 1.5"
    assert p.max_detection_range_m == 20.0 and p.slam.ekf == SlamParams.closed_loop().ekf, p
    own = SlamParams.closed_loop(bearing_only=True)
    assert LoopParams.dense_stand(slam=own).slam is own, "an explicit slam= must win over the preset's"


def test_dense_stand_detector_cuts_bases_at_the_ground_and_the_default_loop_does_not():
    dense, park = LoopParams.dense_stand().detector_params.base, LoopParams().detector_params.base
    assert (dense.ground_cut, dense.foot_search) == (3.0, 0.0), (dense.ground_cut, dense.foot_search)
    assert (park.ground_cut, park.foot_search) == (0.0, 1.0), (park.ground_cut, park.foot_search)
    with pytest.raises(ValueError, match="ground_cut"):
        loop_detector_params(ground_cut=-1.0)


def test_false_alarms_stay_out_of_the_dense_stand_map():
    """0.5 false alarms per frame: with the dense stand's settings none becomes a landmark and each of the
    six trees is one landmark within 0.3 m, on three seeds."""
    for seed in range(3):
        near = _drive(dense_stand_slam(), seed, 0.5)
        assert len(near) == 6 and float(np.max(near)) < 0.3, \
            f"seed {seed}: landmark distances to the nearest tree {np.round(near, 2)}, expected 6 within 0.3 m"
