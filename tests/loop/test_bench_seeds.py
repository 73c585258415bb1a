"""benchmarks/bench_seeds.py on synthetic per-seed results: the onset, the table, the summary, the arguments."""

import argparse
import csv
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location(
    "bench_seeds", Path(__file__).resolve().parents[2] / "benchmarks" / "bench_seeds.py")
bs = importlib.util.module_from_spec(_SPEC)
sys.modules["bench_seeds"] = bs            # its dataclass looks its module up there
_SPEC.loader.exec_module(bs)

T = np.arange(0, 20.0, 0.5)          # 40 samples, 0.5 s apart


def test_onset_is_the_start_of_the_first_stretch_that_lasts():
    lim = np.full_like(T, 0.1)
    err = np.full_like(T, 0.1)
    err[(T >= 2.0) & (T < 4.0)] = 1.0       # 2 s above: too short for a 5 s hold
    err[T >= 8.0] = 0.5                      # from 8 s to the end (12 s): lasts
    got = bs.error_onset(T, err, lim)
    assert got == pytest.approx(8.0), (got, 8.0)
    short = bs.error_onset(T, err, lim, bs.OnsetParams(hold_s=1.5))
    assert short == pytest.approx(2.0), (short, 2.0)


def test_onset_needs_both_the_factor_and_the_floor():
    lim = np.full_like(T, 0.05)
    err = np.full_like(T, 0.15)              # 3x the limit but under the 0.2 m floor
    assert bs.error_onset(T, err, lim) is None
    assert bs.error_onset(T, err, lim, bs.OnsetParams(floor_m=0.1)) == pytest.approx(0.0)
    lim2 = np.full_like(T, 0.4)
    err2 = np.full_like(T, 0.7)              # above the floor but under 2x the limit
    assert bs.error_onset(T, err2, lim2) is None
    tail = np.where(T >= 17.0, 5.0, 0.0)     # above only for the last 2.5 s
    assert bs.error_onset(T, tail, np.zeros_like(T)) is None


def test_onset_refuses_bad_input():
    with pytest.raises(ValueError, match="one shape"):
        bs.error_onset(T, T[:-1], T)
    with pytest.raises(ValueError, match="increase strictly"):
        bs.error_onset(T[::-1], T, T)
    with pytest.raises(ValueError, match="OnsetParams.factor"):
        bs.OnsetParams(factor=0.5)
    with pytest.raises(ValueError, match="OnsetParams.hold_s"):
        bs.OnsetParams(hold_s=float("nan"))


def _result(seed, scale, *, jump_at=None):
    """A synthetic raw result of run_seed: ATE = scale x a fixed ratio per run."""
    lim_err = np.full_like(T, 0.05)
    runs = {"limit": {"ate_m": 0.05 * scale, "map_rmse_m": 0.1, "spurious": 0, "landmarks": 20,
                      "trees_mapped": 20, "trees_seen": 20, "online_error_m": lim_err.tolist()}}
    for i, name in enumerate(("oracle_gtsam", "oracle_ekf", "edgeflow_gtsam", "edgeflow_ekf")):
        err = np.full_like(T, 0.06)
        if jump_at is not None and name == "edgeflow_gtsam":
            err[T >= jump_at] = 2.0
        runs[name] = {"ate_m": 0.05 * scale * (1 + i), "map_rmse_m": 0.2 + i / 10, "spurious": i % 2 + seed % 2,
                      "landmarks": 20 + i, "trees_mapped": 20, "trees_seen": 20, "online_error_m": err.tolist()}
    runs["oracle_known_gtsam"] = {**runs["oracle_gtsam"], "ate_m": 0.05 * scale * 1.2}
    assert set(runs) == {"limit", *bs.RUNS}, sorted(runs)
    return {"config": bs.seed_config("park", seed, 600), "runs": runs, "odometry_ate_m": 1.0,
            "detector": {"recall": 0.9, "false_alarm": 0.02}, "times_s": T.tolist()}


def test_rows_and_summary_keep_tuning_seeds_out():
    results = [_result(100, 1.0), _result(101, 2.0, jump_at=6.0), _result(102, 4.0), _result(3, 100.0)]
    results[1]["detector"]["recall"] = 0.7
    rows = [bs.seed_row(r, bs.seed_role(r["config"]["seed"], bs.TUNING_SEEDS["park"])) for r in results]
    assert [r["role"] for r in rows] == ["reporting"] * 3 + ["tuning"], [r["role"] for r in rows]
    r = rows[1]
    assert r["edgeflow_gtsam_ate_m"] == pytest.approx(0.3), r["edgeflow_gtsam_ate_m"]
    assert r["edgeflow_gtsam_over_limit"] == pytest.approx(3.0), r["edgeflow_gtsam_over_limit"]
    assert r["edgeflow_gtsam_over_odometry"] == pytest.approx(0.3), r["edgeflow_gtsam_over_odometry"]
    assert r["edgeflow_gtsam_onset_s"] == pytest.approx(6.0), r["edgeflow_gtsam_onset_s"]
    assert rows[0]["edgeflow_gtsam_onset_s"] is None
    s = bs.summarize(rows)
    assert s["seeds"] == [100, 101, 102] and s["n"] == 3, s["seeds"]
    ate = s["columns"]["oracle_gtsam_ate_m"]              # 0.05, 0.10, 0.20: the tuning seed's 5.0 is out
    assert ate["mean"] == pytest.approx(0.35 / 3), ate
    assert ate["median"] == pytest.approx(0.10), ate
    assert (ate["worst"], ate["worst_seed"]) == (pytest.approx(0.20), 102), ate
    rec = s["columns"]["recall"]                          # lower is worse
    assert (rec["worst"], rec["worst_seed"]) == (pytest.approx(0.7), 101), rec
    sp = s["columns"]["edgeflow_gtsam_spurious"]           # 0, 1, 0
    assert (sp["worst"], sp["worst_seed"]) == (1.0, 101), sp
    lm = s["columns"]["oracle_gtsam_landmarks"]            # 20 on every seed: the first seed
    assert (lm["worst"], lm["worst_seed"]) == (20.0, 100), lm
    on = s["columns"]["edgeflow_gtsam_onset_s"]
    assert on == {"seeds_with_onset": 1, "earliest": 6.0, "earliest_seed": 101}, on
    assert s["edgeflow_ekf_below_odometry"] == 3, s["edgeflow_ekf_below_odometry"]   # ratios 0.2, 0.4, 0.8
    assert s["oracle_gtsam_no_spurious"] == 2, s["oracle_gtsam_no_spurious"]          # seeds 100 and 102
    assert bs.seed_role(8, (1, 3, 4)) == "earlier"
    assert bs.summarize([rows[3]])["n"] == 0


def test_outputs_and_the_table_only_rerun(tmp_path):
    seeds = tmp_path / "seeds"
    seeds.mkdir()
    for seed, scale in ((100, 1.0), (101, 2.0), (4, 3.0)):
        (seeds / f"park_s{seed}_600f.json").write_text(json.dumps(_result(seed, scale)))
    stale = _result(102, 1.0)
    stale["config"]["oracle_px"] = 9.0                   # made with other settings: not reused
    (seeds / "park_s102_600f.json").write_text(json.dumps(stale))
    assert bs.main(["--scene", "park", "--seeds", "4,100:103", "--out", str(tmp_path), "--table-only"]) == 0
    with open(tmp_path / "park_seeds.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["seed"], r["role"]) for r in rows] == [("4", "tuning"), ("100", "reporting"), ("101", "reporting")]
    md = (tmp_path / "park_seeds.md").read_text()
    assert "Reporting seeds: 100, 101." in md and "Tuning seeds: 1, 2, 3, 4, 5, 6, 7, 8, 9;" in md, md[:400]
    summary = json.loads((tmp_path / "park_seeds.json").read_text())["summary"]
    assert summary["seeds"] == [100, 101], summary["seeds"]
    assert (tmp_path / "park_seeds.png").stat().st_size > 1000


def test_the_true_ids_column_and_results_made_before_it(tmp_path):
    seeds = tmp_path / "seeds"
    seeds.mkdir()
    older = _result(101, 2.0)
    del older["runs"]["oracle_known_gtsam"]              # a seed cached before the run was added
    (seeds / "park_s100_600f.json").write_text(json.dumps(_result(100, 1.0)))
    (seeds / "park_s101_600f.json").write_text(json.dumps(older))
    assert bs.main(["--scene", "park", "--seeds", "100:102", "--out", str(tmp_path), "--table-only"]) == 0
    md = (tmp_path / "park_seeds.md").read_text()
    assert "| 100 | reporting | 1.000 | 0.050 | 0.060 (1.20x) | 0.050 (1.00x) |" in md, md
    assert "| 101 | reporting | 1.000 | 0.100 | - | 0.100 (1.00x) |" in md, md
    summary = json.loads((tmp_path / "park_seeds.json").read_text())["summary"]
    known = summary["columns"]["oracle_known_gtsam_over_limit"]   # the one seed that has it
    assert known["mean"] == pytest.approx(1.2) and known["worst_seed"] == 100, known
    assert summary["oracle_known_gtsam_below_odometry"] == 1, summary["oracle_known_gtsam_below_odometry"]


def test_seed_lists_and_arguments_are_checked(tmp_path):
    assert bs.parse_seeds("100:103") == (100, 101, 102)
    assert bs.parse_seeds("1, 3,100:102") == (1, 3, 100, 101)
    for bad, match in (("a", "--seeds: expected seeds like"), ("5:3", "in '5:3'"), ("1,1", "distinct"),
                       ("-2", "distinct seeds >= 0")):
        with pytest.raises(ValueError, match=match):
            bs.parse_seeds(bad)
    ok = dict(scene="park", frames=None, jobs=1, dask=None, out=str(tmp_path), onset_factor=2.0, onset_floor=0.2,
              onset_hold=5.0)
    bs.check_args(argparse.Namespace(**ok))
    a_file = tmp_path / "f.txt"
    a_file.write_text("")
    for change, match in (({"scene": "urban"}, "--scene: expected one of"), ({"frames": 1}, "--frames"),
                          ({"jobs": 0}, "--jobs"), ({"dask": "localhost:8786"}, "--dask: expected"),
                          ({"out": str(a_file)}, "--out: expected a directory"),
                          ({"onset_floor": -1.0}, "OnsetParams.floor_m")):
        with pytest.raises(ValueError, match=match):
            bs.check_args(argparse.Namespace(**{**ok, **change}))
    with pytest.raises(SystemExit):
        bs.main(["--scene", "park", "--seeds", "x", "--out", str(tmp_path), "--table-only"])


def test_the_measured_oracle_column_and_its_side_by_side_table(tmp_path):
    from trunkslam._error_model import save_error_model

    seeds = tmp_path / "seeds"
    seeds.mkdir()
    model = tmp_path / "m.json"
    model.write_text(json.dumps({"format": "other/1"}))
    with pytest.raises(SystemExit):                      # a bad model file is refused before any run
        bs.main(["--scene", "park", "--seeds", "100", "--out", str(tmp_path), "--table-only",
                 "--oracle-model", str(model)])
    spec = importlib.util.spec_from_file_location("tem", Path(__file__).with_name("test_error_model.py"))
    tem = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tem)
    save_error_model(tem._model(), model)
    for seed, scale in ((100, 1.0), (101, 2.0)):
        (seeds / f"park_s{seed}_600f.json").write_text(json.dumps(_result(seed, scale)))
        base = _result(seed, scale)["runs"]["edgeflow_gtsam"]
        measured = {"measured_gtsam": {**base, "ate_m": 0.5 * seed / 100}, "measured_ekf": {**base, "spurious": 7}}
        path, digest = bs.measured_cache(tmp_path, "park", seed, 600, model)
        path.write_text(json.dumps({"config": {**bs.seed_config("park", seed, 600), "model_sha256_12": digest},
                                    "runs": measured}))
    assert bs.main(["--scene", "park", "--seeds", "100:102", "--out", str(tmp_path), "--table-only",
                    "--oracle-model", str(model)]) == 0
    summary = json.loads((tmp_path / "park_seeds.json").read_text())["summary"]
    ate = summary["columns"]["measured_gtsam_ate_m"]
    assert ate["mean"] == pytest.approx(0.5025) and ate["worst_seed"] == 101, ate
    md = (tmp_path / "park_measured.md").read_text()
    assert "| 101 | reporting | 0.300 | 0.505 |" in md and "| gtsam ate_m |" in md, md


def _circle(laps, n_per_lap=200, radius=5.0):
    """A circle driven anticlockwise from (radius, 0), heading along the path, ``laps`` times."""
    a = np.linspace(0.0, 2 * np.pi * laps, int(n_per_lap * laps), endpoint=False)
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), a + np.pi / 2])


def test_the_revisit_is_where_the_path_returns_to_its_start():
    P = _circle(1.5)                              # 31.4 m per lap, 0.157 m per frame
    k = bs.revisit_frame(P)
    # first frame within 2 m of frame 0 with 20 m of path behind: the chord 2 m = arc 2.01 m before the start
    expected = int(np.ceil(200 * (1 - 2 * np.arcsin(0.2) / (2 * np.pi))))
    assert k == expected, (k, expected)
    assert bs.revisit_frame(_circle(0.9)) is None           # never comes back
    line = np.column_stack([np.linspace(0, 50, 200), np.zeros(200), np.zeros(200)])
    assert bs.revisit_frame(line) is None
    still = np.zeros((50, 3))                                  # standing still: no path behind, no revisit
    assert bs.revisit_frame(still) is None
    x = np.linspace(0.0, 30.0, 151)                            # 30 m out along x, then the same way back
    there_and_back = np.vstack([np.column_stack([x, 0 * x, 0 * x]), np.column_stack([x[::-1], 0 * x, 0 * x + np.pi])])
    assert bs.revisit_frame(there_and_back) is None, "the way back faces the other way: no revisit"
    k = bs.revisit_frame(there_and_back, bs.RevisitParams(max_heading_deg=180.0))
    assert k == 196, (k, 196)     # x = 21 m on the way back: 2 m from x = 19 m on the way out, 11 + 9 m of path later


def test_the_errors_around_the_revisit_and_the_table_column():
    err = np.where(T < 10.0, 1.0, 0.2)                 # drops at 10 s
    before, after = bs.revisit_errors(T, err, 20)       # revisit at 10 s: [8, 10) and [12, 14)
    assert (before, after) == (pytest.approx(1.0), pytest.approx(0.2)), (before, after)
    assert bs.revisit_errors(T, err, 0) == (None, pytest.approx(1.0))
    assert bs.revisit_errors(T, err, None) == (None, None)
    with pytest.raises(ValueError, match="a frame in"):
        bs.revisit_errors(T, err, 40)
    with pytest.raises(ValueError, match="RevisitParams.radius_m"):
        bs.RevisitParams(radius_m=-1.0)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        bs.revisit_frame(np.zeros((5, 2)))
    res = _result(100, 1.0, jump_at=12.0)               # edgeflow gtsam 0.06 m before, 2.0 m after
    row = bs.seed_row(res, "reporting", revisit=20)
    assert row["revisit_s"] == pytest.approx(10.0), row["revisit_s"]
    assert row["edgeflow_gtsam_revisit_lowers"] is False and row["edgeflow_ekf_revisit_lowers"] is False, row
    res2 = _result(101, 1.0)
    res2["runs"]["edgeflow_ekf"]["online_error_m"] = err.tolist()
    rows = [row, bs.seed_row(res2, "reporting", revisit=20), bs.seed_row(_result(102, 1.0), "reporting")]
    s = bs.summarize(rows)
    assert s["columns"]["edgeflow_ekf_revisit_lowers"] == {"seeds_lowered": 1, "seeds_with_revisit": 2}, s["columns"]
    md = bs.markdown("park", rows, s, (1,), bs.OnsetParams())
    assert "edgeflow EKF: the revisit lowers the error on 1 of 3 seeds (2 with a revisit)." in md, md
    assert "| 10.0 | 0.06 -> 2.00 / 0.06 -> 0.06 |" in md and "| - | - / - |" in md, md
