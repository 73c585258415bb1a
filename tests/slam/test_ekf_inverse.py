"""Inverse-depth landmarks in the EKF (slam._ekf_inverse; Civera, Davison and Montiel 2008, 2-D form)."""

import math

import numpy as np
import pytest

from slam import AssociationParams, Observation, SlamParams, ate_rmse, dead_reckoning, pose_nees
from slam._ekf_inverse import InverseDepthEKF, InverseDepthEkfSlam, InverseDepthParams


def _filter_with_landmark(rho=0.12, linearisation="standard"):
    kf = InverseDepthEKF(np.array([1.0, -2.0, 0.3]), np.diag([0.01, 0.02, 0.003]), linearisation)
    kf.add_inverse(7, 0, Observation(0.2, 0.01), rho, 0.05)
    kf.predict_odometry([1.5, 0.2, 0.1], np.diag([1e-3, 1e-3, 1e-4]))
    return kf


def test_initialisation_from_one_bearing():
    """a = t, phi = theta + z, rho = rho_0; P_y* = G P_r*, the bearing and rho variances added."""
    kf = InverseDepthEKF(np.array([1.0, -2.0, 0.3]), np.diag([0.01, 0.02, 0.003]))
    P_r = kf.P.copy()
    c = kf.add_inverse(7, 0, Observation(0.2, 0.01), 0.1, 0.05)
    np.testing.assert_allclose(kf.x[c:c + 4, 0], [1.0, -2.0, 0.5, 0.1], atol=1e-12)
    expect = np.zeros((4, 4))
    expect[:3, :3] = P_r
    expect += np.diag([0.0, 0.0, 0.01 ** 2, 0.05 ** 2])
    np.testing.assert_allclose(kf.P[c:c + 4, c:c + 4], expect, atol=1e-15)
    np.testing.assert_allclose(kf.P[c:c + 3, :3], P_r, atol=1e-15)
    zhat, _ = kf.inverse_jacobian(0, 7)
    assert abs(zhat - 0.2) < 1e-12, zhat                       # the initialising ray itself


def test_inverse_depth_jacobian_matches_finite_differences():
    kf = _filter_with_landmark()
    c = kf.inverse[7]
    cols = np.r_[0, 1, 2, np.arange(c, c + 4)]
    _, H = kf.inverse_jacobian(0, 7)
    num = np.zeros(7)
    for j, col in enumerate(cols):
        for sgn in (1, -1):
            k2 = _filter_with_landmark()
            k2.x[col, 0] += sgn * 1e-6
            num[j] += sgn * k2.inverse_jacobian(0, 7)[0] / 2e-6
    print("H", H[0], "numerical", num)
    np.testing.assert_allclose(H[0], num, atol=1e-6)


def test_jacobian_annihilates_the_unobservable_directions():
    """H N = 0: a global translation or rotation of pose and landmark leaves the bearing unchanged."""
    kf = _filter_with_landmark()
    c = kf.inverse[7]
    cols = np.r_[0, 1, 2, np.arange(c, c + 4)]
    _, H = kf.inverse_jacobian(0, 7)
    HN = H @ kf.N[cols]
    print("H N", HN)
    np.testing.assert_allclose(HN, 0.0, atol=1e-12)


def test_conversion_keeps_the_point_and_its_first_order_covariance():
    kf = _filter_with_landmark()
    for _ in range(3):                                          # some depth information
        kf.update_inverse(0, 7, Observation(0.1, 0.01))
        kf.predict_odometry([1.0, 0.0, 0.05], np.diag([1e-3, 1e-3, 1e-4]))
    p, J, cols = kf.inverse_point(7)
    P_pp = J @ kf.P[np.ix_(cols, cols)] @ J.T
    P_rp = kf.P[:3, cols] @ J.T
    n = kf.n
    kf.convert(7)
    assert 7 not in kf.inverse and 7 in kf.index and kf.n == n - 2, (kf.n, n)
    c = kf.index[7]
    np.testing.assert_allclose(kf.x[c:c + 2, 0], p, atol=1e-12)
    np.testing.assert_allclose(kf.P[c:c + 2, c:c + 2], P_pp, atol=1e-12)
    np.testing.assert_allclose(kf.P[:3, c:c + 2], P_rp, atol=1e-12)
    lam = np.linalg.eigvalsh(kf.P)
    assert lam[0] > -1e-12, f"smallest eigenvalue of P {lam[0]:.3e}, expected > -1e-12"


@pytest.mark.parametrize("linearisation", ["standard", "invariant"])
def test_known_association_converges_and_stays_consistent(nees_world, told_the_truth, linearisation):
    """Known association on the NEES world of tests/slam (bearing sigma 0.5 degree, the filter told the truth):
    the inverse-depth EKF ends below dead reckoning on each seed and its mean pose NEES over 4 seeds is
    below 2 x 3 (a consistent filter has 3); P stays symmetric positive semi-definite (landmarks anchored at
    the same pose have the same anchor, so P is singular by construction, Civera et al. 2008)."""
    ates, odos, nees = [], [], []
    for seed in range(4):
        w = nees_world(seed)
        b = InverseDepthEkfSlam(told_the_truth(w, ekf_linearisation=linearisation))
        b.update(w.observations(0, True))
        for k, u in enumerate(w.odometry):
            b.predict(u)
            b.update(w.observations(k + 1, True))
            if k % 50 == 0:
                P = b.kf.P
                lam = np.linalg.eigvalsh(P)
                assert np.array_equal(P, P.T) and lam[0] > -1e-12 * lam[-1], (seed, k, lam[0], lam[-1])
        est = b.estimate()
        ates.append(ate_rmse(est.poses, w.poses))
        odos.append(ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses))
        nees.append(float(np.mean(pose_nees(est.poses, est.pose_covariances, w.poses))))
        assert len(est.landmarks) >= 8, len(est.landmarks)
    print("ATE", np.round(ates, 3), "odometry", np.round(odos, 3), "NEES", np.round(nees, 2))
    assert all(a < o for a, o in zip(ates, odos)), (ates, odos)
    assert np.mean(nees) < 6.0, nees


def test_a_landmark_seen_from_one_viewpoint_is_not_reported():
    """Undelayed initialisation puts it in the filter, but its depth is unknown: not in estimate()."""
    p = SlamParams(association=AssociationParams(mode="known", max_range_m=20.0))
    b = InverseDepthEkfSlam(p)
    b.update([Observation(0.1, 0.01, landmark_id=3)])
    assert 3 in b.kf.inverse
    assert 3 not in b.estimate().landmarks
    for k in range(30):                                        # walk sideways past it: parallax
        b.predict((0.0, -0.3, 0.0))
        y = -0.3 * (k + 1)
        b.update([Observation(math.atan2(1.0 - y, 10.0), 0.01, landmark_id=3)])
    xy = b.estimate().landmarks[3][0]
    print("landmark", xy)
    assert np.hypot(*(xy - np.array([10.0, 1.0]))) < 0.3, xy


def test_auto_association_small_world_below_dead_reckoning(nees_world, told_the_truth):
    """Own association (with 20 % false alarms) on the NEES world, seed 0: the run ends below dead reckoning."""
    from dataclasses import replace
    w = nees_world(0)
    from slam import World2DParams, simulate_world
    w = simulate_world(0, replace(w.params, spurious_fraction=0.2))
    p = told_the_truth(w, ekf_linearisation="invariant")
    p = replace(p, association=replace(p.association, mode="auto"))
    b = InverseDepthEkfSlam(p, inverse=InverseDepthParams(min_parallax_deg=0.0))
    b.update(w.observations(0, False, keep_spurious=True))
    for k, u in enumerate(w.odometry):
        b.predict(u)
        b.update(w.observations(k + 1, False, keep_spurious=True))
    b.finalize()
    ate = ate_rmse(b.estimate().poses, w.poses)
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    print("ATE", ate, "odometry", odo, "landmarks", len(b.estimate().landmarks))
    assert ate < odo, (ate, odo)


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="use_range"):
        InverseDepthEkfSlam(SlamParams(use_range=True))
    with pytest.raises(ValueError, match="linearisation"):
        InverseDepthEKF(np.zeros(3), np.eye(3), "fej")
    with pytest.raises(ValueError, match="sigma_inverse_depth"):
        InverseDepthParams(sigma_inverse_depth=0.0)
    with pytest.raises(ValueError, match="initial_inverse_depth"):
        InverseDepthParams(initial_inverse_depth=-0.1)
    with pytest.raises(ValueError, match="min_views"):
        InverseDepthParams(min_views=1)
    with pytest.raises(TypeError, match="inverse"):
        InverseDepthEkfSlam(SlamParams(), inverse={"min_views": 3})
    with pytest.raises(ValueError, match="landmark_id"):
        InverseDepthEkfSlam(SlamParams(association=AssociationParams(mode="known"))).update([Observation(0.1, 0.01)])


def test_make_backend_returns_the_inverse_depth_filter_when_set():
    """SlamParams.ekf_inverse_depth routes make_backend("ekf", ...) to InverseDepthEkfSlam with those settings;
    None keeps the Euclidean EKF; ranges and a wrong type raise, naming the field."""
    from slam import make_backend
    from slam._ekf import EkfSlam
    inv = InverseDepthParams(min_views=5, min_parallax_deg=0.5)
    p = SlamParams(association=AssociationParams(mode="known", max_range_m=20.0), ekf_inverse_depth=inv)
    b = make_backend("ekf", p)
    assert isinstance(b, InverseDepthEkfSlam), type(b)
    assert b.inv is inv
    b.update([Observation(0.1, 0.01, landmark_id=3)])          # undelayed: in the filter from one bearing
    assert 3 in b.kf.inverse, b.kf.inverse
    a = make_backend("ekf", SlamParams(association=AssociationParams(mode="auto"), ekf_inverse_depth=inv))
    c = a.params.association.candidates
    assert (c.min_views, c.min_parallax_deg) == (5, 0.5), (c.min_views, c.min_parallax_deg)
    plain = make_backend("ekf", SlamParams())
    assert isinstance(plain, EkfSlam) and not isinstance(plain, InverseDepthEkfSlam), type(plain)
    with pytest.raises(ValueError, match="ekf_inverse_depth"):
        make_backend("ekf", SlamParams(use_range=True, ekf_inverse_depth=inv))
    with pytest.raises(TypeError, match="ekf_inverse_depth"):
        SlamParams(ekf_inverse_depth={"min_views": 3})
