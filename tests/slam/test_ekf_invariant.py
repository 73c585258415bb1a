"""The right-invariant EKF ("invariant"): the global heading stays unobservable (Huang, Mourikis and
Roumeliotis 2008, 2010; Barrau and Bonnabel 2015)."""

import math

import numpy as np
import pytest

from slam import AssociationParams, EkfParams, OdometryNoise, SlamParams, StreamParams, World2DParams, simulate_world
from slam.ekf import EkfSlam, SlamEKF


def _world(seed):
    """A 30 x 30 m forest of 20 trees, a 60 m loop in 200 steps, a 60 degree camera, 10 % misses."""
    return simulate_world(seed, World2DParams(n_trees=20, size_m=30.0, loop_length_m=60.0, n_steps=200,
                                              fov_deg=60.0, max_range_m=15.0, p_miss=0.1, spurious_fraction=0.0,
                                              min_separation_m=3.0))


def _params(w, linearisation, sigma_theta):
    return SlamParams(stream=StreamParams(initial_pose=tuple(w.poses[0]), prior_sigmas=(1e-3, 1e-3, sigma_theta)),
                      association=AssociationParams(mode="known", max_range_m=w.params.max_range_m),
                      odometry=OdometryNoise(min_sigma_xy_m=1e-6, min_sigma_theta_rad=1e-7),
                      ekf=EkfParams(linearisation=linearisation))


@pytest.mark.parametrize("seed", [0, 1])
def test_consistent_variants_gain_no_information_about_the_global_heading(seed):
    """Bearings and odometry say nothing about the heading of the whole map: a filter that starts with a
    0.2 rad prior on its heading cannot know its heading better than that (var(theta) >= 1 / (n^T P^-1 n)
    >= sigma_0^2, n the rotation of the whole state about the first position, whose information cannot
    grow). The standard EKF's heading variance drops below the prior (spurious information); with
    "invariant" it never does, and the information along the filter's unobservable direction stays that
    of the prior (to first order: its N follows the estimate). The Euclidean EKF (:class:`EkfSlam`) with
    known association."""
    w = _world(seed)
    s0 = 0.2
    q0 = w.poses[0][:2]
    lowest, most_info = {}, {}
    for mode in ("standard", "invariant"):
        b = EkfSlam(_params(w, mode, s0))
        low, info = math.inf, 0.0
        for k in range(len(w.poses)):
            if k:
                b.predict(w.odometry[k - 1])
            b.update(w.observations(k, True))
            low = min(low, b.kf.P[2, 2] / s0 ** 2)
            if k % 10 and k != len(w.poses) - 1:
                continue
            N = b.kf.N
            n = N[:, 2] + q0[1] * N[:, 0] - q0[0] * N[:, 1]          # rotation about the first position
            info = max(info, float(n @ np.linalg.pinv(b.kf.P, hermitian=True) @ n) * s0 ** 2)
        assert len(b.kf.index) >= 8, (mode, len(b.kf.index))
        lowest[mode], most_info[mode] = low, info
    print("seed", seed, "lowest var(theta) / sigma_0^2", lowest, "largest n^T P^-1 n * sigma_0^2", most_info)
    assert lowest["standard"] < 0.97, lowest
    assert lowest["invariant"] >= 1.0 - 1e-6, lowest
    assert most_info["invariant"] <= 1.0 + 0.01, most_info


def _small_filter(linearisation):
    kf = SlamEKF(np.array([1.0, 2.0, 0.3]), np.diag([1e-4, 1e-4, 1e-4]), linearisation)
    kf.add_landmark(7, np.array([6.0, 4.0]), 0.25 * np.eye(2))
    for k in range(3):
        kf.predict_odometry([0.5, 0.0, 0.02], np.diag([1e-4, 1e-4, 1e-5]))
        kf.add_clone(k)
    return kf


def test_jacobians_respect_the_unobservable_subspace():
    """"invariant": H N = 0 for every sighting used and N_{k+1} = F_k N_k for every prediction, also after
    updates have moved the estimate (N follows the estimate); the standard Jacobians break both against
    the subspace that the standard filter carries."""
    linearisation = "invariant"
    rng = np.random.default_rng(3)
    worst = {}
    for mode in ("standard", linearisation):
        kf = _small_filter(mode)
        c = kf.index[7]
        cols = np.array([0, 1, 2, c, c + 1])
        hn, fn = 0.0, 0.0
        for k in range(6):
            for _ in range(2):                                   # two sequential updates in one frame
                H = kf.observation_jacobian(cols, True)
                hn = max(hn, float(np.max(np.abs(H @ kf.N[cols]))))
                z = np.array([0.4 + rng.normal(0, 0.05), 5.0 + rng.normal(0, 0.3)])
                y, _ = kf.innovation(z, np.diag([0.01 ** 2, 0.1 ** 2]), H, cols)
                kf.update_residual(y, np.diag([0.01 ** 2, 0.1 ** 2]), H, cols)
            N_before = kf.N[:3].copy()
            kf.predict_odometry([0.5, 0.1, 0.05], np.diag([1e-4, 1e-4, 1e-5]))
            fn = max(fn, float(np.max(np.abs(kf.F @ N_before - kf.N[:3]))))
        worst[mode] = (hn, fn)
    print("max |H N|, max |F N - N'|", worst)
    assert worst[linearisation][0] < 1e-9 and worst[linearisation][1] < 1e-9, worst
    assert worst["standard"][0] > 1e-4 or worst["standard"][1] > 1e-4, worst


def test_bad_linearisation_raises():
    with pytest.raises(ValueError, match="EkfParams.linearisation"):
        EkfParams(linearisation="first")
    with pytest.raises(ValueError, match="linearisation"):
        SlamEKF(np.zeros(3), np.eye(3), "first")
