"""Consistency of the bearing-only EKF: its landmark initialisation and its pose NEES on small 2-D worlds."""

import copy
import math

import numpy as np
import pytest
from scipy.stats import chi2

from slam import EkfParams, Observation, SlamParams, make_backend, pose_nees, predict_observation
from slam.ekf import EkfSlam, SlamEKF
from slam.datasets import run_world


@pytest.mark.parametrize("inverse_depth", [True, False])
def test_bearing_only_ekf_pose_nees_within_chi_square_bounds(nees_world, told_the_truth, stream, inverse_depth):
    """Known association, bearings only, the filter told the simulator's noise: the mean over 6 seeds of
    each run's time-averaged pose NEES lies inside the 95 % bounds of chi2(3 n) / n, for the inverse-depth
    EKF (``make_backend``) and for the Euclidean EKF with its clone initialisation (:class:`EkfSlam`). The
    relative-covariance initialisation of the landmarks (clone window 0, no inflation) gave 5.98 here,
    outside [1.37, 5.25]."""
    seeds = range(6)
    nees = []
    for seed in seeds:
        w = nees_world(seed)
        p = told_the_truth(w)
        b = run_world(w, "ekf", "known", params=p) if inverse_depth else stream(EkfSlam(p), w)
        est = b.estimate()
        assert len(est.landmarks) >= 8, (seed, len(est.landmarks))
        nees.append(float(np.mean(pose_nees(est.poses, est.pose_covariances, w.poses))))
    n = len(nees)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n
    print("time-averaged pose NEES per seed", np.round(nees, 2), "mean", np.mean(nees), "bounds", lo, hi)
    assert lo <= np.mean(nees) <= hi, (np.mean(nees), (lo, hi), nees)


def test_clone_initialisation_equals_the_joint_linear_update():
    """With one iteration the null-space initialisation from cloned poses is the joint EKF update of state and
    landmark (landmark prior infinitely wide) by all its sightings, linearised at the same point."""
    rng = np.random.default_rng(0)
    kf = SlamEKF(np.zeros(3), np.diag([1e-4, 1e-4, 1e-5]))
    kf.add_landmark(3, np.array([4.0, -3.0]), 0.04 * np.eye(2))            # something else in the state
    tree, sb = np.array([8.0, 3.0]), 0.01
    for k in range(12):
        kf.predict_odometry([0.3, 0.0, 0.01], np.diag([0.006 ** 2, 0.006 ** 2, 0.005 ** 2]))
        if k < 11:
            kf.add_clone(k)
    sightings = []
    for c in list(kf.clones.values()) + [0]:
        z, _, _ = predict_observation(kf.x[c:c + 3, 0], tree)
        sightings.append((c, Observation(float(z[0]) + rng.normal(0, sb), sb)))
    ref = copy.deepcopy(kf)
    nis = kf.add_landmark_from_sightings(5, sightings, iterations=1)
    assert nis is not None and 0 < nis < chi2.ppf(0.999, len(sightings) - 2), nis
    # the joint update: landmark appended at the same l0 with a 1e4 m^2 prior, all bearings at once
    from slam import triangulate
    from slam.association import Ray
    xy0, _, _ = triangulate([Ray(0, ref.x[c:c + 3, 0].copy(), o, -1) for c, o in sightings])
    n = ref.n
    ref._append(xy0, np.zeros((2, n)), 1e4 * np.eye(2))
    x0 = ref.x[:, 0].copy()
    H = np.zeros((len(sightings), n + 2))
    y = np.zeros(len(sightings))
    for i, (c, o) in enumerate(sightings):
        zhat, H_x, H_l = predict_observation(x0[c:c + 3], xy0)
        H[i, c:c + 3], H[i, n:] = H_x[0], H_l[0]
        y[i] = math.atan2(math.sin(o.bearing - zhat[0]), math.cos(o.bearing - zhat[0]))
    S = H @ ref.P @ H.T + sb ** 2 * np.eye(len(y))
    K = ref.P @ H.T @ np.linalg.inv(S)
    x_ref, P_ref = x0 + K @ y, ref.P - K @ S @ K.T
    cl = kf.index[5]
    order = list(range(n)) + [cl, cl + 1]
    dx = np.max(np.abs(kf.x[order, 0] - x_ref))
    dP = np.max(np.abs(kf.P[np.ix_(order, order)] - P_ref))
    print("max |x - x_joint|", dx, "max |P - P_joint|", dP, "P_ll", kf.P[cl:cl + 2, cl:cl + 2])
    assert dx < 1e-5 and dP < 1e-4 * np.max(np.abs(P_ref[n:, n:])), (dx, dP)


def test_clones_are_marginalised_after_the_window(nees_world, told_the_truth):
    """Pose clones of pending sightings leave the state once older than the window; estimate() never shows
    them, and the window 0 keeps none."""
    w = nees_world(1)
    for window in (0, 10):
        # the Euclidean EKF's clones (the inverse-depth EKF keeps none)
        b = EkfSlam(told_the_truth(w, clone_window_steps=window))
        most = 0
        for k in range(len(w.poses)):
            if k:
                b.predict(w.odometry[k - 1])
            b.update(w.observations(k, True))
            steps = sorted(b.kf.clones)
            n_lm = len(b.kf.index)
            assert len(b.estimate(pose_covariances=False).landmarks) == n_lm
            assert b.kf.n == 3 + 2 * n_lm + 3 * len(steps), (k, b.kf.n, n_lm, len(steps))
            assert all(k - window <= st <= k for st in steps), (k, steps)
            most = max(most, len(steps))
        print("window", window, "most clones at once", most)
        assert (most == 0) if window == 0 else (0 < most <= window + 1), (window, most)


def test_bad_ekf_settings_raise():
    with pytest.raises(ValueError, match="EkfParams.clone_window_steps"):
        EkfParams(clone_window_steps=-1)
    with pytest.raises(ValueError, match="EkfParams.max_relative_sigma_fraction"):
        EkfParams(max_relative_sigma_fraction=0.0)
    with pytest.raises(ValueError, match="EkfParams.init_iterations"):
        EkfParams(init_iterations=0)
    with pytest.raises(TypeError, match="SlamParams.ekf: expected EkfParams"):
        SlamParams(ekf={"clone_window_steps": 0})
    make_backend("ekf", SlamParams(ekf=EkfParams(clone_window_steps=0, max_relative_sigma_fraction=math.inf)))
