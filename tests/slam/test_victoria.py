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
