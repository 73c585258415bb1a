"""Robust kernel of the gtsam observation factors (SlamParams.robust_kernel, session 5)."""

import math

import numpy as np
import pytest

from slam import AssociationParams, Observation, SlamParams, make_backend
from slam.association import CandidateParams, predict_observation

SB = math.radians(0.5)


def _run(kernel, wrong_sigmas):
    """Two trees seen from 8 poses 0.5 m apart (exact odometry and bearings); at the last pose tree 0 gets a
    bearing ``wrong_sigmas`` sigma off (a wrong association). Returns tree 0's error after the batch step."""
    trees = np.array([[6.0, 3.0], [8.0, -2.0]])
    ap = AssociationParams(mode="known", candidates=CandidateParams(min_parallax_deg=2.0))
    b = make_backend("gtsam", SlamParams(association=ap, robust_kernel=kernel))
    for k in range(8):
        pose = np.array([0.5 * k, 0.0, 0.0])
        if k:
            b.predict((0.5, 0.0, 0.0))
        obs = []
        for j, t in enumerate(trees):
            z = float(predict_observation(pose, t)[0][0])
            if k == 7 and j == 0:
                z += wrong_sigmas * SB
            obs.append(Observation(z, SB, landmark_id=j))
        b.update(obs)
    b.finalize()
    return float(np.hypot(*(b.estimate().landmarks[0][0] - trees[0])))


def test_geman_mcclure_lets_a_far_wrong_bearing_pull_less_than_huber():
    err = {k: _run(k, 20.0) for k in ("huber", "geman_mcclure")}
    assert err["geman_mcclure"] < 0.3 * err["huber"], f"tree error with a 20 sigma wrong bearing: {err}"
    clean = _run("geman_mcclure", 0.0)
    assert clean < 1e-3, f"Geman-McClure without the wrong bearing: tree error {clean:.2e} m, expected < 1e-3"


def test_unknown_robust_kernel_is_rejected():
    with pytest.raises(ValueError, match="robust_kernel: expected 'huber' or 'geman_mcclure'"):
        SlamParams(robust_kernel="cauchy")
    with pytest.raises(ValueError, match="geman_mcclure_c: expected > 0"):
        SlamParams(geman_mcclure_c=0.0)
