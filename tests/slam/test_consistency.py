"""The consistency verdict: quiet on healthy runs, loud on diverged ones, with and without ground truth."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from slam import (AssociationParams, ConsistencyParams, SlamParams, World2DParams, consistency, pose_nees,
                  simulate_world)
from slam._consistency import CONSISTENCY_KEYS, residual_statistic
from slam._io import write_metrics_json
from slam._metrics import METRIC_KEYS
from slam.datasets import run_world


def _world(seed, heading_bias_rad_per_m=0.0):
    """20 trees in 30 x 30 m, a 60 m loop in 200 steps; optionally odometry with an unmodelled heading bias."""
    w = simulate_world(seed, World2DParams(n_trees=20, size_m=30.0, loop_length_m=60.0, n_steps=200,
                                           fov_deg=60.0, max_range_m=15.0, p_miss=0.1, spurious_fraction=0.0,
                                           min_separation_m=3.0))
    if heading_bias_rad_per_m:
        w.odometry = w.odometry.copy()
        w.odometry[:, 2] += heading_bias_rad_per_m * np.hypot(w.odometry[:, 0], w.odometry[:, 1])
    return w


def _verdict(name, w, odometry_scale=1.0, with_truth=True):
    """Known association, bearing-only; the odometry sigmas told ``odometry_scale`` times the simulator's."""
    p = SlamParams.bearing_only(AssociationParams(mode="known", max_range_m=w.params.max_range_m),
                                initial_pose=tuple(w.poses[0]))
    o = p.odometry
    p = replace(p, odometry=replace(o, translation_fraction=o.translation_fraction * odometry_scale,
                                    rotation_rad_per_m=o.rotation_rad_per_m * odometry_scale))
    b = run_world(w, name, "known", params=p)
    est = b.estimate(pose_covariances=True)
    nees = float(np.mean(pose_nees(est.poses, est.pose_covariances, w.poses))) if with_truth else math.nan
    c = consistency(b, nees)
    print(name, c)
    return c


@pytest.mark.parametrize("seed", [3, 4])
@pytest.mark.parametrize("name", ["ekf", "gtsam"])
def test_a_healthy_run_is_consistent(name, seed):
    """The simulator's own noise told to the back end: residuals near 1 per degree of freedom, NEES near 3."""
    c = _verdict(name, _world(seed))
    assert c["consistency"] == "consistent", f"{name}: {c['consistency_reasons']}, expected consistent"
    assert 0.5 < c["residual_chi2_per_dof"] < 1.5, \
        f"{name}: residuals {c['residual_chi2_per_dof']:.2f} per dof, expected about 1 (0.5 .. 1.5)"
    assert c["residual_dof"] > 300, f"{name}: {c['residual_dof']} degrees of freedom, expected > 300"


@pytest.mark.parametrize("name", ["ekf", "gtsam"])
def test_an_unmodelled_heading_bias_is_inconsistent_without_ground_truth(name):
    """Odometry turning 0.05 rad per metre more than it reports (3 degrees per metre): the back end's own
    residuals say so, with no ground truth given."""
    c = _verdict(name, _world(3, heading_bias_rad_per_m=0.05), with_truth=False)
    assert c["consistency"] == "inconsistent", f"{name}: {c}, expected inconsistent"
    assert c["residual_chi2_per_dof"] > c["residual_chi2_upper"], c
    assert math.isnan(c["nees_pose_upper"]) and len(c["consistency_reasons"]) == 1, c


@pytest.mark.parametrize("name", ["ekf", "gtsam"])
def test_odometry_noise_told_100_times_too_small_is_inconsistent(name):
    """The odometry sigmas told 100x too small: the pose NEES is far above its bound, and so are the back end's
    own residuals (no truth needed)."""
    c = _verdict(name, _world(3), odometry_scale=0.01)
    assert c["consistency"] == "inconsistent", f"{name}: {c}, expected inconsistent"
    assert len(c["consistency_reasons"]) == 2 and "NEES" in c["consistency_reasons"][1], c["consistency_reasons"]


def test_residual_statistic_counts_the_rows_of_the_updates():
    """EKF: the rows of the statistic are the bearings used in its updates, no more than those handed over."""
    w = _world(3)
    b = run_world(w, "ekf", "known")
    total, dof, what = residual_statistic(b)
    handed = sum(len(w.observations(k, True, keep_spurious=False)) for k in range(len(w.poses)))
    assert 0.8 * handed <= dof <= handed, f"{dof} rows, expected between 80 % and 100 % of {handed} bearings"
    assert total > 0 and "innovations" in what
    with pytest.raises(TypeError, match="expected a slam back end"):
        residual_statistic(object())


def test_metrics_json_carries_the_verdict(tmp_path):
    """The verdict's keys go to metrics.json next to the metrics, which keep their names."""
    m = dict.fromkeys(METRIC_KEYS, 1.0)
    m.update({"consistency": "inconsistent", "residual_chi2_per_dof": 9.5, "residual_dof": 400,
              "residual_chi2_upper": 3.5, "nees_pose_upper": float("nan"),
              "consistency_reasons": ["graph residuals at the optimum: 9.50 per degree of freedom"]})
    d = json.loads(write_metrics_json(tmp_path / "metrics.json", m).read_text())
    assert list(d)[:len(METRIC_KEYS)] == list(METRIC_KEYS)
    assert {k: d[k] for k in CONSISTENCY_KEYS} == {
        "consistency": "inconsistent", "residual_chi2_per_dof": 9.5, "residual_dof": 400,
        "residual_chi2_upper": 3.5, "nees_pose_upper": None,
        "consistency_reasons": ["graph residuals at the optimum: 9.50 per degree of freedom"]}, d


def test_consistency_params_are_checked():
    with pytest.raises(ValueError, match="probability"):
        ConsistencyParams(probability=1.5)
    with pytest.raises(ValueError, match="residual_tolerance"):
        ConsistencyParams(residual_tolerance=0.5)
    assert ConsistencyParams().residual_tolerance == 1.0
    with pytest.raises(TypeError, match="ConsistencyParams"):
        consistency(None, params={"probability": 0.99})
