"""First-estimates Jacobian ("fej"), observability-constrained ("oc") and right-invariant ("invariant") EKF:
the global heading stays unobservable (Huang, Mourikis and Roumeliotis 2008, 2010; Barrau and Bonnabel 2015)."""

import math

import numpy as np
import pytest

from slam import AssociationParams, Observation, OdometryNoise, SlamParams, World2DParams, make_backend, simulate_world
from slam._ekf import SlamEKF


def _world(seed):
    """A 30 x 30 m forest of 20 trees, a 60 m loop in 200 steps, a 60 degree camera, 10 % misses."""
    return simulate_world(seed, World2DParams(n_trees=20, size_m=30.0, loop_length_m=60.0, n_steps=200,
                                              fov_deg=60.0, max_range_m=15.0, p_miss=0.1, spurious_fraction=0.0,
                                              min_separation_m=3.0))


def _params(w, linearisation, sigma_theta):
    return SlamParams(association=AssociationParams(mode="known", max_range_m=w.params.max_range_m),
                      initial_pose=tuple(w.poses[0]), prior_sigmas=(1e-3, 1e-3, sigma_theta),
                      odometry=OdometryNoise(min_sigma_xy_m=1e-6, min_sigma_theta_rad=1e-7), ekf_linearisation=linearisation,
                      ekf_inverse_depth=False)     # the Euclidean EKF's linearisations (not the inverse-depth default)


@pytest.mark.parametrize("seed", [0, 1])
def test_consistent_variants_gain_no_information_about_the_global_heading(seed):
    """Bearings and odometry say nothing about the heading of the whole map: a filter that starts with a
    0.2 rad prior on its heading cannot know its heading better than that (var(theta) >= 1 / (n^T P^-1 n)
    >= sigma_0^2, n the rotation of the whole state about the first position, whose information cannot
    grow). The standard EKF's heading variance drops below the prior (spurious information); with
    "fej", "oc" and "invariant" it never does, and the information along the filter's unobservable
    direction stays that of the prior (exactly for "fej" and "oc", whose N is fixed by the first
    estimates; to first order for "invariant", whose N follows the estimate)."""
    w = _world(seed)
    s0 = 0.2
    q0 = w.poses[0][:2]
    lowest, most_info = {}, {}
    for mode in ("standard", "fej", "oc", "invariant"):
        b = make_backend("ekf", _params(w, mode, s0))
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
    for mode in ("fej", "oc", "invariant"):
        assert lowest[mode] >= 1.0 - 1e-6, (mode, lowest[mode])
    for mode, tol in (("fej", 1e-6), ("oc", 1e-6), ("invariant", 0.01)):
        assert most_info[mode] <= 1.0 + tol, (mode, most_info[mode])


def _small_filter(linearisation):
    kf = SlamEKF(np.array([1.0, 2.0, 0.3]), np.diag([1e-4, 1e-4, 1e-4]), linearisation)
    kf.add_landmark(7, np.array([6.0, 4.0]), 0.25 * np.eye(2))
    for k in range(3):
        kf.predict_odometry([0.5, 0.0, 0.02], np.diag([1e-4, 1e-4, 1e-5]))
        kf.add_clone(k)
    return kf


@pytest.mark.parametrize("linearisation", ["fej", "oc", "invariant"])
def test_jacobians_respect_the_unobservable_subspace(linearisation):
    """H N = 0 for every sighting used and N_{k+1} = F_k N_k for every prediction, also after updates have
    moved the estimate away from the linearisation points ("invariant": N follows the estimate); the
    standard Jacobians break both against the first-estimate subspace that the standard filter carries."""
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


def test_landmark_from_sightings_keeps_the_subspace():
    """The clone initialisation ("oc" and "fej") adds no information along N: its state update satisfies
    H2 N = 0, and the new landmark's rows of N make the next sighting's H N vanish."""
    rng = np.random.default_rng(1)
    for mode in ("fej", "oc"):
        kf = _small_filter(mode)
        tree = np.array([7.0, 6.0])
        sightings = []
        for c in list(kf.clones.values()) + [0]:
            pose = kf.x[c:c + 3, 0]
            b = math.atan2(tree[1] - pose[1], tree[0] - pose[0]) - pose[2]
            sightings.append((c, Observation(b + rng.normal(0, 0.01), 0.01)))
        N = kf.N.copy()
        n = N[:, 2]
        info0 = float(n @ np.linalg.pinv(kf.P, hermitian=True) @ n)
        assert kf.add_landmark_from_sightings(9, sightings) is not None
        c = kf.index[9]
        N_new = kf.N
        info1 = float(N_new[:, 2] @ np.linalg.pinv(kf.P, hermitian=True) @ N_new[:, 2])
        H = kf.observation_jacobian(np.array([0, 1, 2, c, c + 1]), False)
        hn = float(np.max(np.abs(H @ N_new[[0, 1, 2, c, c + 1]])))
        print(mode, "information along N before / after", info0, info1, "|H N| of the next sighting", hn)
        assert np.allclose(N_new[:N.shape[0]], N), mode
        assert abs(info1 - info0) <= 1e-6 * info0, (mode, info0, info1)
        assert hn < 1e-9, (mode, hn)


def test_bad_linearisation_raises():
    with pytest.raises(ValueError, match="ekf_linearisation"):
        SlamParams(ekf_linearisation="first")
    with pytest.raises(ValueError, match="linearisation"):
        SlamEKF(np.zeros(3), np.eye(3), "first")


def test_iterated_update_reaches_the_map_estimate():
    """The iterated update of one range-bearing sighting (``SlamEKF.iterate``) converges to the maximum a
    posteriori estimate of the columns it involves (minimum of the prior + measurement cost, found here by
    scipy); the plain update, linearised at a landmark 1 m off, does not."""
    from scipy.optimize import minimize

    from slam import predict_observation

    def make():
        kf = SlamEKF(np.zeros(3), np.diag([0.01, 0.01, 0.01]))
        kf.add_landmark(1, np.array([3.0, 0.5]), np.eye(2))
        return kf

    tree = np.array([3.6, 1.3])
    zt, _, _ = predict_observation(np.zeros(3), tree, True)
    z = zt + np.array([0.002, -0.01])
    R = np.diag([0.01 ** 2, 0.05 ** 2])
    cols = np.array([0, 1, 2, 3, 4])
    kf0 = make()
    x0, P0 = kf0.x[cols, 0].copy(), kf0.P[np.ix_(cols, cols)].copy()
    Pi, Ri = np.linalg.inv(P0), np.linalg.inv(R)

    def cost(xc):
        r = z - predict_observation(xc[:3], xc[3:], True)[0]
        r[0] = math.atan2(math.sin(r[0]), math.cos(r[0]))
        d = xc - x0
        return float(d @ Pi @ d + r @ Ri @ r)

    x_map = minimize(cost, x0, method="BFGS", options={"gtol": 1e-10}).x
    out = {}
    for it in (1, 20):
        kf = make()
        H = kf.observation_jacobian(cols, True)
        y, _ = kf.innovation(z, R, H, cols)
        if it > 1:
            y, H = kf.iterate(z, y, R, H, cols, it)
        kf.update_residual(y, R, H, cols)
        out[it] = float(np.max(np.abs(kf.x[cols, 0] - x_map)))
    print("max |x - x_MAP|: plain update", out[1], "iterated", out[20])
    assert out[20] < 1e-4, out
    assert out[1] > 1e-2, out


def test_fixed_lag_smoothing_uses_later_sightings():
    """``ekf_smoother_lag_steps``: every frame's pose stays in the state as a clone for L steps, so later
    sightings correct it (range-bearing sightings of the small world, known association). The smoothed poses are never more uncertain than the filtered ones (P_filtered - P_smoothed positive semi-definite), the trajectory is closer to
    the truth, a pose is frozen once it leaves the window, and the state holds at most L + 1 clones."""
    from slam import ate_rmse

    w = _world(2)
    rng = np.random.default_rng(5)
    frames = []                                  # the world's sightings with ranges (sigma 0.2 m)
    for k in range(len(w.poses)):
        frames.append([Observation(o.bearing, o.sigma_bearing,
                                   float(np.hypot(*(w.trees[o.landmark_id] - w.poses[k][:2])) + rng.normal(0, 0.2)),
                                   0.2, landmark_id=o.landmark_id) for o in w.observations(k, True)])
    L = 80                                       # longer than the clone window of known association (60)
    runs = {}
    for lag in (0, L):
        p = _params(w, "standard", 1e-4)
        b = make_backend("ekf", SlamParams(**{**p.__dict__, "ekf_smoother_lag_steps": lag, "use_range": True}))
        frozen = None
        for k in range(len(w.poses)):
            if k:
                b.predict(w.odometry[k - 1])
            b.update(frames[k])
            assert len(b.kf.clones) <= (L + 1 if lag else 61), (k, len(b.kf.clones))
            if lag and k == 150:
                frozen = b.estimate().poses[:150 - L].copy()
        est = b.estimate()
        runs[lag] = est
        if lag:
            assert np.array_equal(est.poses[:150 - L], frozen), "a pose changed after it left the window"
    filt, smooth = runs[0], runs[L]
    worst = min(float(np.min(np.linalg.eigvalsh(a - c))) for a, c in zip(filt.pose_covariances,
                                                                           smooth.pose_covariances))
    a0, a1 = ate_rmse(filt.poses, w.poses), ate_rmse(smooth.poses, w.poses)
    print("ATE filtered", a0, "smoothed", a1, "smallest eigenvalue of P_filtered - P_smoothed", worst)
    assert worst > -1e-10, worst
    assert a1 < 0.9 * a0, (a0, a1)
