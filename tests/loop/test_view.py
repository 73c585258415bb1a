"""The live view: refused at once without the Rerun SDK; with it, a short run writes a recording."""

import sys

import numpy as np
import pytest

from trunkslam._view import ellipse_points
from trunkslam.cli import main


def test_view_without_the_rerun_sdk_fails_at_once_with_the_install_command(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)          # import rerun now raises ImportError
    status = main(["run", "--scene", "park", "--frames", "5", "--view", "--out", str(tmp_path / "out")])
    assert status == 2
    err = capsys.readouterr().err
    assert "pip install 'trunkslam[view]'" in err and "--view" in err, err
    assert not (tmp_path / "out").exists()                  # nothing simulated, nothing written


def test_view_save_needs_an_rrd_file(tmp_path, capsys):
    assert main(["run", "--scene", "park", "--view-save", str(tmp_path / "rec.txt"), "--out", str(tmp_path / "o")]) == 2
    assert "--view-save: expected a new or old .rrd file" in capsys.readouterr().err


def test_ellipse_points_lie_at_two_sigma():
    cov = np.array([[4.0, 1.0], [1.0, 2.0]])
    pts = ellipse_points((3.0, -1.0), cov)
    d = pts - [3.0, -1.0]
    m = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)     # squared Mahalanobis distance
    np.testing.assert_allclose(m, 4.0, rtol=1e-9)
    assert np.allclose(pts[0], pts[-1]), (pts[0], pts[-1])


def test_a_short_run_saves_a_recording(small_run, tmp_path):
    pytest.importorskip("rerun")
    rrd = tmp_path / "rec.rrd"
    status = main(["run", "--run", str(small_run.path), "--backend", "ekf", "--view-save", str(rrd),
                   "--out", str(tmp_path / "out"), "--quiet"])
    assert status == 0
    assert rrd.is_file() and rrd.stat().st_size > 50_000, rrd.stat().st_size   # 40 frames of 160x120 RGB
