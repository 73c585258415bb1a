import numpy as np
import pytest

from slam._victoria import graph_error, load_victoria, reference_solution, run_victoria


def test_victoria_park_file_parses_to_the_published_counts():
    d = load_victoria()
    assert len(d.file_pose_ids) == 6969 and len(d.landmark_ids) == 151 and d.n_observations == 3640
    assert d.odometry.shape == (6968, 3) and d.odometry_cov.shape == (6968, 3, 3)
    # gtsam's load2D conversion of the file's 0.4 m^2: sigma_bearing sqrt(0.04) rad, sigma_range sqrt(0.4) m
    j, b, r, sb, sr = d.observations[4][0]
    assert j == 5 and abs(r - np.hypot(11.5387, -3.2007)) < 1e-9 and abs(sb - 0.2) < 1e-12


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
    assert err <= 1.01 * ref_err, (err, ref_err)
    assert len(est.landmarks) == 151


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
    """The association noise victoria_params uses in auto mode is the RMS of the residuals at the
    reference solution, rounded up (at most 10 % above), not the file's stated sigmas."""
    from slam._victoria import reference_residuals, victoria_params
    d = load_victoria()
    poses, lms, _, _ = reference_solution(d)
    rb, rr = reference_residuals(d, poses, lms)
    a = victoria_params("auto").association
    for name, got, rms in (("bearing", a.gate_sigma_bearing_rad, np.sqrt(np.mean(rb ** 2))),
                           ("range", a.gate_sigma_range_m, np.sqrt(np.mean(rr ** 2)))):
        assert rms <= got <= 1.1 * rms, f"{name}: gate sigma {got}, residual RMS {rms}"
    assert victoria_params("known").association.gate_sigma_bearing_rad is None
    assert victoria_params("known", bearing_only=True).association.gate_sigma_bearing_rad == a.gate_sigma_bearing_rad
