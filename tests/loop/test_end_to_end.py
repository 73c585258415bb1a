"""End to end: render a small scene, detect trunks in every frame, run both back ends."""

import pytest

# measured 2026-12-13: odometry 0.70 m; gtsam 0.19 m, map 0.37 m; EKF 0.24 m, map 0.64 m; 18 of 20 trees mapped
GTSAM_ATE_FRACTION, EKF_ATE_FRACTION, MAP_RMSE_M, MIN_TREES_MAPPED = 0.5, 0.6, 1.0, 14

from trunkslam._closed_loop import LoopParams, closed_loop


@pytest.fixture(scope="module")
def e2e_run(tmp_path_factory, noisy_park_spec):
    from sim import read_run, simulate

    spec = tmp_path_factory.mktemp("e2e") / "e2e.toml"
    # the test park with a worse gyro: odometry alone drifts by about 0.7 m over the 43 m loop
    spec.write_text(noisy_park_spec.read_text().replace("theta_sigma_per_sqrt_m = 0.03",
                                                        "theta_sigma_per_sqrt_m = 0.06"))
    d = tmp_path_factory.mktemp("e2e_run") / "run"
    simulate(spec, d, frames=120, size=(320, 240), progress=False)
    return read_run(d)


@pytest.mark.slow
def test_detector_and_both_back_ends_beat_odometry(e2e_run, tmp_path):
    res = closed_loop(e2e_run, LoopParams(detector="edgeflow"), tmp_path, progress=False)
    odo = res.backends["gtsam"].metrics["odometry_ate_rmse_m"]
    g, e = res.backends["gtsam"].metrics, res.backends["ekf"].metrics
    summary = (f"odometry ATE {odo:.3f} m; gtsam ATE {g['ate_rmse_m']:.3f} m, map {g['map_rmse_m']:.3f} m, "
               f"spurious {g['spurious_landmarks']}, trees mapped {g['trees_mapped']} of {g['trees_seen']}; ekf ATE {e['ate_rmse_m']:.3f} m, map {e['map_rmse_m']:.3f} m; "
               f"detector {res.detector_score}")
    assert odo > 0.5, summary
    assert g["ate_rmse_m"] < GTSAM_ATE_FRACTION * odo, summary
    assert e["ate_rmse_m"] < EKF_ATE_FRACTION * odo, summary
    assert g["map_rmse_m"] < MAP_RMSE_M and e["map_rmse_m"] < MAP_RMSE_M, summary
    assert g["trees_mapped"] >= MIN_TREES_MAPPED, summary
    assert (tmp_path / "gtsam" / "trajectory.tum").exists() and (tmp_path / "ekf" / "metrics.json").exists()
