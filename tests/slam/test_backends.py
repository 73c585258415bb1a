"""Both back ends on small 2-D worlds (slam.datasets), no images."""

import math
from dataclasses import replace

import numpy as np
import pytest

from slam import (AssociationParams, Observation, SlamParams, ate_rmse, dead_reckoning, make_backend,
                  World2DParams, simulate_world)
from slam.datasets import run_world


def small_world(seed=0, **kw):
    """A 24 x 24 m forest, a 40 m loop in 160 steps, no misses or spurious detections unless asked."""
    base = dict(n_trees=14, size_m=24.0, loop_length_m=40.0, n_steps=160, fov_deg=90.0, max_range_m=15.0,
                p_miss=0.0, spurious_fraction=0.0, min_separation_m=3.0)
    base.update(kw)
    return simulate_world(seed, World2DParams(**base))


def _params(world, mode="known"):
    return SlamParams.bearing_only(AssociationParams(mode=mode, max_range_m=world.params.max_range_m),
                                   initial_pose=tuple(world.poses[0]))


@pytest.mark.parametrize("name", ["ekf", "gtsam"])
@pytest.mark.parametrize("mode", ["known", "auto"])
def test_back_ends_converge_on_a_small_world(name, mode):
    w = small_world(1, odometry_translation_fraction=0.03, odometry_rotation_deg_per_m=2.0,
                    spurious_fraction=0.1 if mode == "auto" else 0.0, p_miss=0.1)
    # EKF auto: the standard EKF (the right-invariant one of the bearing-only preset is tested on seeds 1-4 in
    # tests/slam/test_presets.py: median error 0.92 m here, seed 1)
    p = _params(w, mode)
    pinned = replace(p, ekf=replace(p.ekf, linearisation="standard")) if (name, mode) == ("ekf", "auto") else None
    b = run_world(w, name, mode, params=pinned)
    est = b.estimate()
    ate = ate_rmse(est.poses, w.poses)
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    lm_err = [np.min(np.hypot(*(w.trees - xy).T)) for xy, _ in est.landmarks.values()]
    print(name, mode, "ATE", ate, "odometry ATE", odo, "landmarks", len(lm_err), "max error", max(lm_err))
    # the EKF's trajectory is filtered (each pose from the past only), gtsam's smoothed
    f = 0.75 if name == "ekf" else 0.5
    assert ate < f * odo, f"ATE {ate:.3f} m, expected < {f} x odometry's {odo:.3f} m"
    assert len(lm_err) >= 6, f"{len(lm_err)} landmarks, expected >= 6"
    assert np.median(lm_err) < 0.75, f"median landmark error {np.median(lm_err):.3f} m, expected < 0.75 m: {lm_err}"


def test_isam2_and_batch_agree():
    w = small_world(2)
    p = _params(w)
    p = replace(p, end_of_run=replace(p.end_of_run, final_batch=False),
                graph=replace(p.graph, relinearize_threshold=1e-4))
    b = run_world(w, "gtsam", "known", params=p, finalize=False)
    b.refine(10)
    inc = b.estimate()
    b.params = replace(p, end_of_run=replace(p.end_of_run, final_batch=True))
    b.finalize()
    bat = b.estimate()
    dp = np.max(np.abs(inc.poses - bat.poses))
    dl = max(np.max(np.abs(inc.landmarks[k][0] - bat.landmarks[k][0])) for k in bat.landmarks)
    print("max pose difference", dp, "max landmark difference", dl)
    assert dp < 1e-3 and dl < 1e-3, f"iSAM2 and batch differ by {dp} (poses), {dl} (landmarks), expected < 1e-3"


@pytest.mark.parametrize("name,mode", [("gtsam", "known"), ("gtsam", "auto"), ("ekf", "auto")])
def test_one_outlier_bearing_does_not_move_the_map(name, mode):
    """A 25 degree (50 sigma) error on one sighting of a mapped tree: Huber (known) or the gate (auto)."""
    w = small_world(3)
    known = mode == "known"

    def stream(k_out=None):
        b = make_backend(name, _params(w, mode))
        matched = []
        for k in range(len(w.poses)):
            if k:
                b.predict(w.odometry[k - 1])
            obs = w.observations(k, known)
            if k == k_out:
                o = obs[0]
                obs[0] = Observation(o.bearing + math.radians(25), o.sigma_bearing, landmark_id=o.landmark_id)
            ids = b.update(obs)
            if obs and ids[0] is not None:
                matched.append(k)
        b.finalize()
        return b.estimate(), matched

    clean, matched = stream()
    k_out = next(k for k in matched if k >= 100)          # its first observation is of a mapped tree
    dirty, _ = stream(k_out)
    # auto-association ids depend on the order landmarks were created: compare nearest neighbours
    a = np.array([xy for xy, _ in clean.landmarks.values()])
    d = np.array([xy for xy, _ in dirty.landmarks.values()])
    assert len(a) == len(d), (len(a), len(d))
    shift = max(np.min(np.hypot(*(d - p).T)) for p in a)
    print(name, mode, "outlier at frame", k_out, "largest landmark shift:", shift)
    assert shift < 0.05, f"largest landmark shift {shift:.4f} m, expected < 0.05 m"


@pytest.mark.parametrize("name", ["ekf", "gtsam"])
@pytest.mark.parametrize("mode", ["known", "auto"])
def test_landmark_seen_from_one_viewpoint_is_never_inserted(name, mode):
    # the robot stands still and then drives straight at the tree: no parallax at all
    tree = np.array([10.0, 0.0])
    b = make_backend(name, SlamParams(association=AssociationParams(mode=mode)))
    sb = math.radians(0.5)
    for k in range(60):
        if k:
            b.predict([0.0, 0.0, 0.0] if k < 30 else [0.1, 0.0, 0.0])
        b.update([Observation(0.0, sb, landmark_id=7 if mode == "known" else None)])
    b.finalize()
    est = b.estimate()
    assert est.landmarks == {}, est.landmarks
    assert est.poses.shape == (60, 3)


def test_ekf_covariance_stays_symmetric_positive_definite_over_10000_steps():
    trees = np.array([[5.0, 5.0], [-5.0, 5.0], [0.0, -6.0], [7.0, -2.0]])
    n = 10000
    a = np.linspace(0, 2 * math.pi * 80, n + 1)          # 80 laps of a 4 m circle
    poses = np.column_stack([4 * np.cos(a), 4 * np.sin(a), a + math.pi / 2])
    w = simulate_world(5, World2DParams(fov_deg=120.0, max_range_m=15.0, p_miss=0.1, spurious_fraction=0.0,
                                        bearing_sigma_deg=1.0), trees=trees, poses=poses)
    b = make_backend("ekf", _params(w))
    worst_asym, worst_eig, worst_full = 0.0, np.inf, np.inf
    for k in range(n + 1):
        if k:
            b.predict(w.odometry[k - 1])
        b.update(w.observations(k, True))
        if k % 500 == 0 or k == n:
            P = b.kf.P
            worst_asym = max(worst_asym, np.max(np.abs(P - P.T)))
            # the filter's covariance: pose and landmarks. Pose clones (kept while a landmark is pending) are
            # exact copies of the pose when made, so the full P is only positive semi-definite by design.
            keep = [0, 1, 2] + [c + i for c in b.kf.index.values() for i in (0, 1)]
            worst_eig = min(worst_eig, np.min(np.linalg.eigvalsh(P[np.ix_(keep, keep)])))
            ev = np.linalg.eigvalsh(P)
            worst_full = min(worst_full, ev[0] / ev[-1])
    print("landmarks", len(b.kf.index), "max |P - P^T|", worst_asym, "min eigenvalue (pose, landmarks)",
          worst_eig, "min relative eigenvalue of the full P", worst_full)
    assert len(b.kf.index) == 4
    assert worst_asym == 0.0 and worst_eig > 0, (worst_asym, worst_eig)
    assert worst_full > -1e-12, f"min relative eigenvalue of the full P {worst_full}, expected > -1e-12"


@pytest.mark.parametrize("name", ["ekf", "gtsam"])
def test_bad_input_raises_clear_errors(name):
    b = make_backend(name, SlamParams(association=AssociationParams(mode="known")), landmark_ids=[1, 2, 3])
    with pytest.raises(ValueError, match="odometry: expected finite"):
        b.predict([np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="odometry: expected finite"):
        b.predict([0.1, np.inf, 0.0])
    with pytest.raises(ValueError, match=r"odometry: expected \(dx, dy, dtheta\), 3 numbers"):
        b.predict([0.1, 0.0])
    with pytest.raises(ValueError, match="odometry covariance: expected a positive definite matrix"):
        b.predict([0.1, 0.0, 0.0], covariance=-np.eye(3))
    with pytest.raises(ValueError, match="unknown landmark id 9"):
        b.update([Observation(0.1, 0.01, landmark_id=9)])
    with pytest.raises(ValueError, match="needs a landmark id"):
        b.update([Observation(0.1, 0.01)])
    with pytest.raises(TypeError, match=r"observations\[0\]: expected slam.Observation, got tuple"):
        b.update([(0.1, 0.01)])
    with pytest.raises(ValueError, match="backend name: expected one of .*got 'ukf'"):
        make_backend("ukf")
    with pytest.raises(TypeError, match="params: expected slam.SlamParams, got dict"):
        make_backend(name, params={"use_range": True})
