import numpy as np
import pytest

from slam.datasets import graph_error, load_victoria, reference_solution, run_victoria


def test_victoria_park_file_parses_to_the_published_counts():
    d = load_victoria()
    got = (len(d.file_pose_ids), len(d.landmark_ids), d.n_observations)
    assert got == (6969, 151, 3640), f"poses, landmarks, observations {got}, expected (6969, 151, 3640)"
    assert d.odometry.shape == (6968, 3) and d.odometry_cov.shape == (6968, 3, 3), \
        (d.odometry.shape, d.odometry_cov.shape)
    # gtsam's load2D conversion of the file's 0.4 m^2: sigma_bearing sqrt(0.04) rad, sigma_range sqrt(0.4) m
    j, b, r, sb, sr = d.observations[4][0]
    assert j == 5 and abs(r - np.hypot(11.5387, -3.2007)) < 1e-9 and abs(sb - 0.2) < 1e-12, \
        f"observation (landmark {j}, range {r}, sigma {sb}), expected (5, {np.hypot(11.5387, -3.2007)}, 0.2)"


def test_missing_victoria_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_victoria(tmp_path / "nope.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text("ODOMETRY 0 1 0.1 0 0 1 0 0 1 0 1\nFOO 1 2\n")
    with pytest.raises(ValueError, match="unknown record 'FOO'"):
        load_victoria(bad)


@pytest.mark.slow
def test_gtsam_known_association_reaches_the_reference(tmp_path):
    d = load_victoria()
    ref_poses, ref_lms, ref_err, _ = reference_solution(d, cache_dir=None)
    r = run_victoria(d, "gtsam", "known")
    est = r["estimate"]
    err = graph_error(d, est.poses, {j: xy for j, (xy, _) in est.landmarks.items()})
    print("graph error", err, "reference", ref_err)
    assert err <= 1.01 * ref_err, f"graph error {err}, expected <= 1.01 x the reference's {ref_err}"
    assert len(est.landmarks) == 151, f"{len(est.landmarks)} landmarks, expected 151"


def test_qr_factorisation_solves_the_long_chain_that_cholesky_cannot():
    """The update that made bearing-only Victoria Park fail: the first 3941 poses of dead reckoning
    (odometry factors only) and one landmark closing a loop from poses 3869 and 3940 with the file's
    0.2 rad bearings, linearised at dead reckoning. The system is positive definite (a prior on X(0),
    a chain, a weak prior on the landmark), but iSAM2's Cholesky meets a non-positive pivot; QR does not."""
    import gtsam
    from gtsam.symbol_shorthand import L, X
    d = load_victoria()
    n = 3941
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(0, 0, 0),
                                     gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-4]))))
    pose = gtsam.Pose2(0, 0, 0)
    values.insert(X(0), pose)
    for k in range(n - 1):
        u = gtsam.Pose2(*d.odometry[k])
        graph.add(gtsam.BetweenFactorPose2(X(k), X(k + 1), u, gtsam.noiseModel.Gaussian.Covariance(d.odometry_cov[k])))
        pose = pose.compose(u)
        values.insert(X(k + 1), pose)
    bearings = {k: b for k in (3869, 3940) for j, b, r, sb, sr in d.observations[k] if j == 3953}
    assert len(bearings) == 2, bearings
    values.insert(L(3953), gtsam.Point2(-8.3836, 84.7134))          # triangulated in the dead-reckoned frame
    graph.add(gtsam.PriorFactorPoint2(L(3953), gtsam.Point2(-8.3836, 84.7134),
                                      gtsam.noiseModel.Isotropic.Sigma(2, 1000.0)))
    for k, b in bearings.items():
        graph.add(gtsam.BearingFactor2D(X(k), L(3953), gtsam.Rot2(b), gtsam.noiseModel.Isotropic.Sigma(1, 0.2)))
    p = gtsam.ISAM2Params()
    p.setFactorization("CHOLESKY")
    with pytest.raises(RuntimeError, match="Indeterminate linear system"):
        gtsam.ISAM2(p).update(graph, values)
    p.setFactorization("QR")
    isam = gtsam.ISAM2(p)
    isam.update(graph, values)
    est = isam.calculateEstimate()
    assert np.all(np.isfinite(np.asarray(est.atPoint2(L(3953))))), est.atPoint2(L(3953))


def test_auto_gate_noise_is_the_residual_rms_at_the_reference():
    """The association noise SlamParams.victoria_park uses in auto mode is the RMS of the residuals at the
    reference solution, rounded up (at most 10 % above), not the file's stated sigmas."""
    from slam import SlamParams
    from slam.datasets import reference_residuals
    d = load_victoria()
    poses, lms, _, _ = reference_solution(d)
    rb, rr = reference_residuals(d, poses, lms)
    a = SlamParams.victoria_park("auto").association
    for name, got, rms in (("bearing", a.gates.sigma_bearing_rad, np.sqrt(np.mean(rb ** 2))),
                           ("range", a.gates.sigma_range_m, np.sqrt(np.mean(rr ** 2)))):
        assert rms <= got <= 1.1 * rms, f"{name}: gate sigma {got}, residual RMS {rms}"
    assert SlamParams.victoria_park("known").association.gates.sigma_bearing_rad is None
    assert (SlamParams.victoria_park("known", bearing_only=True).association.gates.sigma_bearing_rad
            == a.gates.sigma_bearing_rad)


def _synthetic_odometry(bias_rad_per_step, seed=0, K=1200):
    """A straight 0.5 m-a-step drive: true poses, and odometry with white noise of the stated covariance
    plus a constant heading bias per step (0 for white noise only)."""
    import gtsam
    rng = np.random.default_rng(seed)
    Q = np.diag([0.02 ** 2, 0.01 ** 2, 0.005 ** 2])
    true_u = np.tile([0.5, 0.0, 0.002], (K, 1))
    poses = [gtsam.Pose2()]
    for u in true_u:
        poses.append(poses[-1].compose(gtsam.Pose2(*u)))
    # measured u = true u (+) noise: the right perturbation the propagation assumes
    odo = np.array([_compose_xyt(u, rng.multivariate_normal(np.zeros(3), Q) + [0.0, 0.0, bias_rad_per_step])
                    for u in true_u])
    P = np.array([[p.x(), p.y(), p.theta()] for p in poses])
    return odo, np.tile(Q, (K, 1, 1)), P


def _compose_xyt(u, e):
    import gtsam
    v = gtsam.Pose2(*u).compose(gtsam.Pose2.Expmap(e))
    return [v.x(), v.y(), v.theta()]


def test_odometry_consistency_is_one_for_white_noise_and_grows_with_a_bias():
    from slam.datasets import odometry_consistency
    odo, Q, P = _synthetic_odometry(0.0)
    white = odometry_consistency(odo, Q, P, horizons=(5, 50))
    assert sorted(white) == [5, 50], f"horizons {sorted(white)}, expected [5, 50]"
    for N, (n, mean, med) in white.items():
        print("white", N, n, mean, med)
        assert 0.6 < mean < 1.6, f"white noise, N = {N}: mean {mean}, expected in (0.6, 1.6)"
    odo, Q, P = _synthetic_odometry(0.003)          # a bias of 0.6 sigma a step, the same sign every step
    biased = odometry_consistency(odo, Q, P, horizons=(5, 50))
    print("biased", biased)
    assert biased[50][1] > 3 * biased[5][1] and biased[50][1] > 5, \
        f"biased: mean {biased[50][1]} at N = 50, expected > 5 and > 3 x {biased[5][1]} at N = 5"
    with pytest.raises(ValueError, match="odometry_cov: expected shape"):
        odometry_consistency(odo, Q[:-1], P)
    with pytest.raises(ValueError, match="horizons: each N must be in 1..1200"):
        odometry_consistency(odo, Q, P, horizons=(1500,))


def test_default_odometry_scale_keeps_the_reference_graph_for_gtsam_known():
    from slam.datasets import victoria_odometry_cov_scale
    assert victoria_odometry_cov_scale("gtsam", "known") == 1.0
    assert victoria_odometry_cov_scale("ekf", "known") == 100.0
    assert victoria_odometry_cov_scale("gtsam", "auto") > 1.0
    with pytest.raises(ValueError, match="backend/association: expected one of"):
        victoria_odometry_cov_scale("fastslam", "auto")


@pytest.mark.slow
def test_auto_association_on_the_first_1200_poses_splits_no_tree_with_the_inflated_odometry():
    """The first 1200 poses (51 trees seen, the first revisits): with the default odometry scale of gtsam's
    own association no tree is split and only the three pairs of trees less than 1.0 m apart are merged
    (6 bad trees); with the file's own odometry covariances the gates miss the drift and trees split."""
    import dataclasses
    from slam.datasets import association_score
    d = load_victoria()
    n = 1200
    d = dataclasses.replace(d, file_pose_ids=d.file_pose_ids[:n], odometry=d.odometry[:n - 1],
                            odometry_cov=d.odometry_cov[:n - 1], observations=d.observations[:n])
    scores = {}
    for scale in (None, 1.0):
        r = run_victoria(d, "gtsam", "auto", odometry_cov_scale=scale)
        s = association_score(r["file_ids"], r["assignments"])
        s.pop("majority")
        scores[scale] = s
        print("odometry scale", r["odometry_cov_scale"], s)
    assert scores[None]["split_trees"] == 0 and scores[None]["bad_trees"] <= 6, scores[None]
    assert scores[None]["trees_mapped"] >= 40, scores[None]
    assert scores[1.0]["split_trees"] >= 10, scores[1.0]
