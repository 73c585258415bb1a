import json

import numpy as np
import pytest

from trunkslam.cli import main


def test_victoria_command_reports_a_missing_file(tmp_path, capsys):
    status = main(["victoria", "--backend", "gtsam", "--data", str(tmp_path / "nope.txt"),
                   "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert status == 2, status
    assert "does not exist" in err and "victoria_park.txt" in err, err
    assert not (tmp_path / "out").exists()


def test_victoria_command_refuses_loop_closure_outside_gtsam_auto(tmp_path, capsys):
    # refused before the (missing) data file is even read: the message names the flag and the fix
    status = main(["victoria", "--backend", "ekf", "--association", "auto", "--loop-closure",
                   "--data", str(tmp_path / "nope.txt"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert status == 2, status
    assert "--loop-closure" in err and "--backend gtsam --association auto" in err, err
    assert "does not exist" not in err, err


def _no_reference(*a, **k):
    raise AssertionError("the output folder must be checked before the reference is computed")


def test_victoria_command_refuses_a_file_as_output_before_the_work(tmp_path, capsys, monkeypatch):
    import slam.datasets as _victoria

    monkeypatch.setattr(_victoria, "reference_solution", _no_reference)
    blocker = tmp_path / "out"
    blocker.write_text("a file")
    status = main(["victoria", "--backend", "ekf", "--out", str(blocker)])
    err = capsys.readouterr().err.strip()
    assert status == 2, status
    assert err == (f"trunkslam victoria: error: --out: {blocker} is a file, not a folder; give the path of a "
                   f"folder (it is created if missing)"), err


def test_victoria_command_refuses_a_simulator_run_directory(tmp_path, capsys, monkeypatch):
    import slam.datasets as _victoria

    monkeypatch.setattr(_victoria, "reference_solution", _no_reference)
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}")
    status = main(["victoria", "--backend", "gtsam", "--out", str(run)])
    err = capsys.readouterr().err
    assert status == 2, status
    assert f"--out: {run} is a simulator run directory (it holds run.json)" in err, err
    assert [p.name for p in run.iterdir()] == ["run.json"]


@pytest.fixture(scope="module")
def victoria_start(tmp_path_factory):
    """The first 400 poses of Victoria Park (gtsam's file), with their landmark records."""
    from slam.datasets._victoria import _find_file

    lines, steps = [], 0
    for line in _find_file(None).read_text().splitlines(keepends=True):
        if line.startswith("ODOMETRY"):
            if steps == 400:
                break
            steps += 1
        lines.append(line)
    p = tmp_path_factory.mktemp("victoria") / "victoria_start.txt"
    p.write_text("".join(lines))
    return p


def test_victoria_command_writes_the_reference_and_says_what_its_numbers_are(victoria_start, tmp_path, capsys):
    from slam._io import read_trajectory_tum
    from slam._metrics import ate_rmse

    out = tmp_path / "out"
    status = main(["victoria", "--backend", "ekf", "--data", str(victoria_start), "--cache", str(tmp_path / "cache"),
                   "--out", str(out)])
    text = capsys.readouterr().out
    assert status == 0, text
    m = json.loads((out / "metrics.json").read_text())
    report = json.loads((out / "victoria.json").read_text())
    # the ATE again from the two TUM files alone, first pose anchored (slam._metrics)
    t_est, est = read_trajectory_tum(out / "trajectory.tum")
    t_ref, ref = read_trajectory_tum(out / "ground_truth.tum")
    assert np.array_equal(t_est, t_ref) and len(ref) == 401, (len(t_est), len(t_ref))
    for key, aligned in (("ate_rmse_m", False), ("ate_rmse_aligned_m", True)):
        again = ate_rmse(est, ref, aligned=aligned)
        assert abs(again - m[key]) < 1e-5, (key, again, m[key])
    ratio = report["graph_error"] / report["reference_graph_error"]
    assert (f"{ratio:.4f} times the reference's {report['reference_graph_error']:.1f} (the iSAM2 + batch LM "
            f"optimum of the same graph)") in text, text
    assert "the file's own covariances, not the x100 the back end was given" in text, text
    near = m["landmarks"] - m["spurious_landmarks"]
    assert m["spurious_landmarks"] > 0, m                  # the EKF places some trees more than 2 m off
    assert (f"map: {near} landmarks within 2 m of a reference tree after the first-pose anchoring; "
            f"{m['spurious_landmarks']} farther (spurious_landmarks in metrics.json: with known ids these are "
            f"trees of the file placed more than 2 m from every reference tree, not extra landmarks)") in text, text
