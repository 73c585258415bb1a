"""benchmarks/plot_montecarlo.py on tiny synthetic --json files of bench_montecarlo.py."""

import importlib.util
import json
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "plot_montecarlo", Path(__file__).resolve().parents[2] / "benchmarks" / "plot_montecarlo.py")
pm = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(pm)


def _write(path, rows):
    path.write_text(json.dumps({"rows": rows, "mean": {}, "median": {}}))
    return path


def test_files_join_by_seed_and_the_plot_is_written(tmp_path):
    a = _write(tmp_path / "a.json", [{"seed": s, "odometry": 2.0, "limit": 0.5, "gtsam_auto": 1.0 + s,
                                      "gtsam_auto_s": 3.0, "gtsam_auto_landmarks": 20} for s in range(4)])
    b = _write(tmp_path / "b.json", [{"seed": s, "odometry": 2.0, "limit": 0.5, "ekf_known": 0.5 + 0.1 * s,
                                      "ekf_known_s": 1.0, "nees_ekf_known": 3.1} for s in (3, 1, 0, 2)])
    rows, keys = pm.load_rows([a, b])
    assert keys == ["gtsam_auto", "ekf_known"], keys
    assert [r["seed"] for r in rows] == [0, 1, 2, 3], [r["seed"] for r in rows]
    assert [r["gtsam_auto"] for r in rows] == [1.0, 2.0, 3.0, 4.0]
    assert [r["ekf_known"] for r in rows] == [0.5 + 0.1 * s for s in range(4)], [r["ekf_known"] for r in rows]
    assert pm.main([str(a), str(b), "--out", str(tmp_path / "mc.png")]) == 0
    assert (tmp_path / "mc.png").read_bytes()[:4] == b"\x89PNG"


def test_bad_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match="rows"):
        pm.load_rows([_write(tmp_path / "x.json", [])])
    a = _write(tmp_path / "a.json", [{"seed": 0, "odometry": 1, "limit": 1, "ekf_auto": 2}])
    b = _write(tmp_path / "b.json", [{"seed": 1, "odometry": 1, "limit": 1, "gtsam_auto": 2}])
    with pytest.raises(ValueError, match="missing on some seeds"):
        pm.load_rows([a, b])
