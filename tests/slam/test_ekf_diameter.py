"""A trunk's diameter as a third state of the EKF's landmarks: the log-width row, a new landmark's ln D, and its
convergence on a small world with widths."""

import math
from dataclasses import replace

import numpy as np
import pytest

from slam import AssociationParams, DiameterParams, EkfParams, SlamParams, World2DParams, make_backend, simulate_world
from slam.ekf import SlamEKF
from slam.ekf._diameter import triangulate_widths, width_measurement


def _replay(b, w, known: bool):
    """Feed the world's frames to back end ``b``: frame 0's sightings, then each odometry step and its frame."""
    b.update(w.observations(0, known))
    for k, u in enumerate(w.odometry):
        b.predict(u)
        b.update(w.observations(k + 1, known))


def test_width_row_jacobian_matches_finite_differences():
    pose, xy, ld = np.array([1.0, -2.0, 0.4]), np.array([7.0, 3.0]), math.log(0.5)
    h, H = width_measurement(pose, xy, ld)
    assert h == pytest.approx(ld - math.log(math.hypot(6.0, 5.0)), abs=1e-12)
    x0 = np.r_[pose, xy, ld]
    num = np.empty(6)
    for k in range(6):
        e = np.zeros(6)
        e[k] = 1e-6
        num[k] = (width_measurement((x0 + e)[:3], (x0 + e)[3:5], (x0 + e)[5])[0]
                  - width_measurement((x0 - e)[:3], (x0 - e)[3:5], (x0 - e)[5])[0]) / 2e-6
    assert np.allclose(H, num, atol=1e-8), f"analytic {H}, numerical {num}"


def test_one_bearing_and_width_put_the_landmark_at_D_over_alpha_with_the_prior_spread():
    """One bearing and one width: the depth is D0 / alpha and its relative sigma the prior's and the row's in
    quadrature, correlated with ln D."""
    D0, s0, R = 0.41, 0.36, 0.19 ** 2
    alpha = 0.041                                              # 10 m for D0
    s, P = triangulate_widths([[0.0, 0.0]], [0.0], [0.01], [math.log(alpha)], math.log(D0), s0 ** 2, R, [[25.0, 0.0]])
    assert s[0] == pytest.approx(D0 / alpha, rel=0.02), f"depth {s[0]}, expected {D0 / alpha}"
    assert s[2] == pytest.approx(math.log(D0), abs=0.02), f"ln D {s[2]}"
    rel = math.sqrt(P[0, 0]) / s[0]
    want = math.sqrt(s0 ** 2 + R)
    assert rel == pytest.approx(want, rel=0.05), f"depth sigma {rel:.3f} of the depth, expected {want:.3f}"
    corr = P[0, 2] / math.sqrt(P[0, 0] * P[2, 2])
    assert corr > 0.8, f"depth and ln D must be correlated (a thicker tree is farther), got {corr:.2f}"


def _short_rays(depth_true=15.0, depth_short=4.0):
    """Three viewpoints 0.3 m apart driving at a tree 15 m ahead and 1 m aside, whose bearings (each within one
    sigma of 0.5 degree of the truth) cross 4 m along the last ray, and widths of a 0.41 m tree at its true
    distances."""
    t = np.array([[0.0, 0.0], [0.3, 0.0], [0.6, 0.0]])
    tree = np.array([depth_true, 1.0])
    short = t[-1] + depth_short * (tree - t[-1]) / np.hypot(*(tree - t[-1]))
    phi = np.array([math.atan2(*(short - ti)[::-1]) for ti in t])
    true_phi = np.array([math.atan2(*(tree - ti)[::-1]) for ti in t])
    assert np.max(np.abs(phi - true_phi)) < math.radians(0.5)
    la = np.log(0.41 / np.hypot(*(tree - t).T))
    return t, phi, la, tree, short


def test_a_low_parallax_track_takes_its_depth_from_the_widths_not_the_bearings_short_crossing():
    t, phi, la, tree, short = _short_rays()
    sig = np.full(3, math.radians(0.5))
    along = t[-1] + 0.41 / math.exp(la[-1]) * np.array([math.cos(phi[-1]), math.sin(phi[-1])])
    for starts in ([short], [short, along]):
        s, P = triangulate_widths(t, phi, sig, la, math.log(0.41), 0.36 ** 2, 0.19 ** 2, starts)
        d = float(np.hypot(*(s[:2] - t[-1])))
        want = float(np.hypot(*(tree - t[-1])))
        assert abs(d - want) < 0.25 * want, f"depth {d:.2f} m from {len(starts)} start(s), truth {want:.2f} m"
        u = (s[:2] - t[-1]) / d
        sd = math.sqrt(u @ P[:2, :2] @ u)
        assert sd > 0.15 * d, f"depth sigma {sd:.2f} m at {d:.2f} m: the widths' spread, not the crossing's"


@pytest.mark.parametrize("kw, match", [
    (dict(bearings=[0.0]), "one row each"),
    (dict(sigmas=[0.01, 0.0, 0.01]), "sigmas > 0"),
    (dict(R=0.0), "variances > 0"),
    (dict(starts=[]), "at least one finite point"),
])
def test_triangulate_widths_checks_its_inputs(kw, match):
    t, phi, la, _, short = _short_rays()
    args = dict(viewpoints=t, bearings=phi, sigmas=[0.01] * 3, log_alpha=la, prior_log=math.log(0.41),
                prior_var=0.13, R=0.04, starts=[short])
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        triangulate_widths(**args)


def test_a_filter_landmark_with_ln_d_is_updated_and_removed_with_it():
    kf = SlamEKF([0.0, 0.0, 0.0], np.diag([1e-6, 1e-6, 1e-8]))
    kf.add_landmark(3, [10.0, 0.0, math.log(0.3)], np.diag([4.0, 0.01, 0.36 ** 2]))
    kf.add_landmark(4, [5.0, 5.0], np.eye(2))
    assert kf.diameter == {3: 5} and kf.n == 8
    before = kf.P[5, 5]
    kf.update_width(0, 3, 0.5 / 10.0, 0.05 ** 2)              # a tree of 0.5 m at 10 m
    assert kf.P[5, 5] < before and kf.x[5, 0] > math.log(0.3), f"ln D {kf.x[5, 0]}, var {kf.P[5, 5]} -> ?"
    kf.remove_landmark(3)
    assert kf.diameter == {} and kf.n == 5 and kf.index == {4: 3}


def _drive(seed, diameter, n_steps=120):
    """A straight drive past three trees of 0.3, 0.5 and 0.7 m at known association (Euclidean EKF)."""
    trees = np.array([[12.0, 4.0], [18.0, -5.0], [26.0, 3.0]])
    poses = np.column_stack([np.linspace(0.0, 24.0, n_steps), np.zeros(n_steps), np.zeros(n_steps)])
    wp = World2DParams(fov_deg=120.0, max_range_m=30.0, p_miss=0.0, spurious_fraction=0.0, trunk_radius_m=(0.15, 0.35))
    w = simulate_world(seed, wp, trees=trees, poses=poses)
    ap = AssociationParams(mode="known", max_range_m=30.0)
    p = SlamParams.bearing_only(ap, initial_pose=tuple(w.poses[0]))
    p = replace(p, ekf=replace(p.ekf, update_noise="association", diameter=diameter))   # the Euclidean EKF
    b = make_backend("ekf", p, landmark_ids=range(3))
    _replay(b, w, known=True)
    return w, b


def test_the_diameter_converges_to_the_truth_on_a_small_world():
    w, b = _drive(2, DiameterParams())
    got = b.diameters()
    assert set(got) == {0, 1, 2}, f"landmarks with ln D: {sorted(got)}"
    for j, (D, s) in got.items():
        true = 2.0 * w.radii[j]
        assert abs(math.log(D / true)) < max(3.0 * s, 0.1), f"tree {j}: D {D:.3f} +- {s:.3f} (ln), truth {true:.3f}"
        assert s < 0.2, f"tree {j}: sigma ln D {s:.3f} after {b.n_obs[j]} sightings"


def test_streams_without_widths_are_left_as_they_were():
    trees = np.array([[12.0, 4.0], [18.0, -5.0]])
    poses = np.column_stack([np.linspace(0.0, 10.0, 40), np.zeros(40), np.zeros(40)])
    w = simulate_world(1, World2DParams(fov_deg=120.0, max_range_m=30.0, p_miss=0.0, spurious_fraction=0.0),
                       trees=trees, poses=poses)
    out = []
    for d in (None, DiameterParams()):
        p = SlamParams.bearing_only(AssociationParams(mode="auto", max_range_m=30.0))
        b = make_backend("ekf", replace(p, ekf=replace(p.ekf, diameter=d)))
        _replay(b, w, known=False)
        assert b.diameters() == {}
        out.append(b.estimate().poses)
    assert np.array_equal(out[0], out[1]), "without widths the diameter state must change nothing"


@pytest.mark.parametrize("kw, match", [({"prior_m": 0.0}, "prior_m"), ({"prior_sigma_log": -1.0}, "prior_sigma_log"),
                                       ({"sigma_log": 0.0}, "sigma_log"), ({"correlation": 1.0}, "correlation"),
                                       ({"correlation": True}, "correlation")])
def test_diameter_params_are_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        DiameterParams(**kw)


def test_ekf_params_refuse_a_diameter_of_the_wrong_type():
    with pytest.raises(TypeError, match="EkfParams.diameter"):
        EkfParams(diameter=0.41)


def test_an_inverse_depth_landmark_from_one_width_starts_at_D_over_alpha_with_its_covariance():
    from slam import Observation
    from slam.ekf import InverseDepthEKF

    kf = InverseDepthEKF([0.0, 0.0, 0.0], np.diag([1e-6, 1e-6, 1e-8]), "invariant")
    mu, vd, rw = math.log(0.41), 0.36 ** 2, 0.19 ** 2
    c = kf.add_inverse(7, 0, Observation(0.0, 0.01, angular_width=0.041), 0.1, 0.05, diameter=(mu, vd, rw))
    assert kf.diameter == {7: c + 4}
    rho = kf.x[c + 3, 0]
    assert 1.0 / rho == pytest.approx(10.0, rel=1e-9), f"depth {1 / rho}, expected D0 / alpha = 10 m"
    rel = math.sqrt(kf.P[c + 3, c + 3]) / rho
    assert rel == pytest.approx(math.sqrt(vd + rw), rel=1e-9), f"sigma_rho / rho {rel}"
    assert kf.P[c + 3, c + 4] == pytest.approx(-rho * vd), "rho = alpha / D: a thicker tree is farther"


def test_inverse_depth_width_row_jacobian_matches_finite_differences():
    from slam import Observation
    from slam.ekf import InverseDepthEKF

    kf = InverseDepthEKF([0.0, 0.0, 0.0], np.diag([1e-6, 1e-6, 1e-8]))
    c = kf.add_inverse(1, 0, Observation(0.3, 0.01, angular_width=0.05), 0.1, 0.05, diameter=(math.log(0.4), 0.1, 0.04))
    kf.x[0:3, 0] = [2.0, -1.0, 0.2]                            # the robot moved: parallax
    cols = np.r_[0, 1, 2, np.arange(c, c + 5)]

    def h(x):
        t, a, phi, rho, ld = x[:2], x[3:5], x[5], x[6], x[7]
        p = a + np.array([math.cos(phi), math.sin(phi)]) / rho
        return ld - math.log(math.hypot(*(p - t)))

    x0 = kf.x[cols, 0].copy()
    got, H = kf.inverse_width_jacobian(0, 1)
    assert got == pytest.approx(h(x0), abs=1e-12)
    num = np.array([(h(x0 + e) - h(x0 - e)) / 2e-7 for e in np.eye(8) * 1e-7])
    assert np.allclose(H[0], num, atol=1e-6), f"analytic {H[0]}, numerical {num}"


def _head_on(diameter, widths=True):
    """Own association, driving head-on at a tree 12 m ahead: its bearings have no parallax."""
    trees = np.array([[12.0, 0.0], [6.0, 30.0]])
    poses = np.column_stack([np.linspace(0.0, 2.0, 11), np.zeros(11), np.zeros(11)])
    wp = World2DParams(fov_deg=60.0, max_range_m=20.0, p_miss=0.0, spurious_fraction=0.0,
                       trunk_radius_m=(0.205, 0.205) if widths else None)
    w = simulate_world(3, wp, trees=trees, poses=poses)
    p = SlamParams.bearing_only(AssociationParams(mode="auto", max_range_m=20.0))
    b = make_backend("ekf", replace(p, ekf=replace(p.ekf, diameter=diameter)))
    _replay(b, w, known=False)
    return w, b


def test_a_tree_seen_head_on_enters_the_map_from_its_widths_only():
    _, plain = _head_on(None)
    assert plain.estimate().landmarks == {}, "without the diameter no parallax means no landmark"
    _, nowidth = _head_on(DiameterParams(), widths=False)
    assert nowidth.estimate().landmarks == {}, "sightings without widths must wait for parallax as before"
    w, b = _head_on(DiameterParams())
    lms = b.estimate().landmarks
    assert len(lms) == 1, f"landmarks {lms}"
    (xy, P), = lms.values()
    d_true = 12.0 - w.poses[-1][0]
    d = float(np.hypot(*(xy - w.poses[-1][:2])))
    assert abs(d - d_true) < 0.5 * d_true, f"depth {d:.2f} m, truth {d_true:.2f} m"
    assert abs(xy[1]) < 0.3, f"off the ray: {xy}"
    sigma_depth = math.sqrt(P[0, 0])
    assert 0.15 * d < sigma_depth < 0.6 * d, f"depth sigma {sigma_depth:.2f} m at {d:.2f} m: the prior's spread"


def test_a_track_whose_bearings_cross_short_enters_the_filter_at_its_widths_depth():
    """Own association, three sightings 0.3 m apart whose bearings cross 4 m ahead of a tree 15 m away: the
    landmark enters near 15 m (the widths' depth), not at the crossing."""
    from slam import Observation
    from slam.association import Ray, triangulate

    t, phi, la, tree, _ = _short_rays()
    sb = math.radians(0.5)
    obs = [Observation(float(b), sb, angular_width=float(math.exp(a))) for b, a in zip(phi, la)]
    xy, _, _ = triangulate([Ray(k, np.r_[t[k], 0.0], Observation(o.bearing, sb), k) for k, o in enumerate(obs)])
    assert np.hypot(*(xy - t[-1])) < 6.0, f"the bearings alone must cross short, got {xy}"
    b = make_backend("ekf", SlamParams.bearing_only(AssociationParams(mode="auto", max_range_m=20.0)))
    b.update([obs[0]])
    for o in obs[1:]:
        b.predict([0.3, 0.0, 0.0], np.diag([1e-6, 1e-6, 1e-8]))
        b.update([o])
    lms = b.estimate().landmarks
    assert len(lms) == 1, f"landmarks {lms}"
    (l, _), = lms.values()
    d, want = float(np.hypot(*(l - t[-1]))), float(np.hypot(*(tree - t[-1])))
    assert abs(d - want) < 0.25 * want, f"depth {d:.2f} m, truth {want:.2f} m"
