from trunkslam.cli import main


def test_victoria_command_reports_a_missing_file(tmp_path, capsys):
    status = main(["victoria", "--backend", "gtsam", "--data", str(tmp_path / "nope.txt"),
                   "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert status == 2, status
    assert "does not exist" in err and "victoria_park.txt" in err, err
    assert not (tmp_path / "out").exists()
