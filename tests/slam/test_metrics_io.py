import json
import math

import numpy as np
import pytest

from slam import ate_rmse, dead_reckoning, evaluate_run, map_metrics, pose_nees, rpe_per_metre
from slam._io import (read_landmarks_csv, read_metrics_json, read_trajectory_tum, write_landmarks_csv,
                      write_metrics_json, write_slam_outputs)
from slam._metrics import METRIC_KEYS


def _circle(n=100):
    a = np.linspace(0, 2 * math.pi, n)
    return np.column_stack([10 * np.cos(a), 10 * np.sin(a), a + math.pi / 2])


def _transform(poses, x, y, th):
    c, s = math.cos(th), math.sin(th)
    xy = poses[:, :2] @ np.array([[c, -s], [s, c]]).T + [x, y]
    return np.column_stack([xy, poses[:, 2] + th])


def test_ate_anchored_and_aligned():
    true = _circle()
    moved = _transform(true, 3.0, -2.0, 0.4)          # the same trajectory in another frame
    got = ate_rmse(moved, true)                         # anchoring the first pose undoes it exactly
    assert got < 1e-9, f"anchored ATE of a moved copy {got}, expected < 1e-9"
    got = ate_rmse(moved, true, aligned=True)
    assert got < 1e-9, f"aligned ATE of a moved copy {got}, expected < 1e-9"
    bent = true.copy()
    bent[50:, 0] += 1.0                                 # half the trajectory 1 m off
    got = ate_rmse(bent, true)
    assert abs(got - math.sqrt(0.5)) < 1e-9, f"ATE {got}, expected sqrt(0.5) = {math.sqrt(0.5)}"
    aligned = ate_rmse(bent, true, aligned=True)        # alignment may spread the error
    assert aligned < got, f"aligned ATE {aligned}, expected < the anchored {got}"


def test_rpe_scales_with_a_systematic_drift():
    true = np.column_stack([np.linspace(0, 100, 201), np.zeros(201), np.zeros(201)])
    est = true.copy()
    est[:, 0] *= 1.02                                   # 2 % too long
    got = rpe_per_metre(est, true, delta_m=10.0)
    assert abs(got - 0.02) < 1e-9, f"RPE {got} per metre, expected 0.02"


def test_map_metrics_match_one_to_one_within_2_m():
    trees = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    lms = np.array([[0.5, 0.0], [0.0, 0.6], [10.0, 1.0], [50.0, 50.0]])
    m = map_metrics(lms, trees)
    assert m["trees_mapped"] == 2 and m["landmarks"] == 4 and m["spurious_landmarks"] == 1, m
    want = math.sqrt((0.25 + 1.0) / 2)
    assert abs(m["map_rmse_m"] - want) < 1e-9, f"map RMSE {m['map_rmse_m']}, expected {want}: {m}"


def test_pose_nees_is_chi_square():
    rng = np.random.default_rng(0)
    true = _circle(5000)
    P = np.diag([0.04, 0.09, 0.0004])
    est = true + rng.multivariate_normal(np.zeros(3), P, len(true))
    nees = pose_nees(est, np.repeat(P[None], len(true), axis=0), true)
    assert abs(nees.mean() - 3.0) < 0.15, f"mean NEES {nees.mean()}, expected 3 +- 0.15"


def test_outputs_round_trip(tmp_path):
    true = _circle(50)
    est = _transform(true, 0.0, 0.0, 0.0) + 0.01
    lms = {3: (np.array([1.0, 2.0]), np.array([[0.1, 0.01], [0.01, 0.2]])), 8: (np.array([30.0, 0.0]), np.eye(2))}
    odo = np.diff(true, axis=0)
    m = evaluate_run(est, true, odo, lms, np.array([[1.1, 2.0]]), trees_seen=1, runtime_s=2.0)
    match = m.pop("_match")
    assert match == {3: 0}
    out = write_slam_outputs(tmp_path / "out", np.arange(50) * 0.1, est, lms, {3: 4, 8: 1}, {3: 17}, m)
    t, p = read_trajectory_tum(out / "trajectory.tum")
    np.testing.assert_allclose(t, np.arange(50) * 0.1, err_msg="trajectory.tum: times")
    np.testing.assert_allclose(p[:, :2], est[:, :2], atol=1e-6, err_msg="trajectory.tum: positions")
    np.testing.assert_allclose(np.cos(p[:, 2] - est[:, 2]), 1.0, err_msg="trajectory.tum: headings")
    rows = read_landmarks_csv(out / "landmarks.csv")
    assert [(r["landmark_id"], r["tree_id"], r["n_obs"]) for r in rows] == [(3, 17, 4), (8, -1, 1)]
    d = json.loads((out / "metrics.json").read_text())
    assert list(d) == list(METRIC_KEYS)
    assert d["nees_pose_mean"] is None                    # no covariances given: undefined, not 0
    back = read_metrics_json(out / "metrics.json")
    assert back["landmarks"] == 2 and back["spurious_landmarks"] == 1 and back["trees_mapped"] == 1
    with pytest.raises(ValueError, match="missing keys"):
        write_metrics_json(tmp_path / "m.json", {"ate_rmse_m": 1.0})
