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
