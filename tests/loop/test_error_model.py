"""The detector-error model: its fit on synthetic errors, the measured oracle's draws, the model file."""

import json
from dataclasses import replace

import numpy as np
import pytest

from sim import PinholeCamera
from trunkslam._error_model import (BaseErrorModel, DetectorErrorModel, FalseAlarmModel, MergeModel, MissModel,
                                    Mixture, SplitModel, draw_mixture, fit_error_model, fit_mixture,
                                    load_error_model, save_error_model)
from trunkslam._error_stats import ErrorRecords, ErrorStatsParams, error_statistics
from trunkslam._oracle import OracleParams
from trunkslam._oracle_measured import MeasuredOracle, markov_next

CAM = PinholeCamera.from_fovy(640, 480, 50.0, height_m=1.0, pitch_rad=0.087)
EDGES = (0.0, 10.0, 30.0)
CORE = Mixture((0.75, 0.15, 0.10), ((0.5, 1.0), (0.0, -25.0), (0.0, 8.0)), ((1.0, 0.8), (5.0, 12.0), (3.0, 4.0)))


def _model(**kw) -> DetectorErrorModel:
    base = BaseErrorModel(EDGES, (0.9, 0.9), (CORE, CORE), stay_wide=0.8, rho=(0.6, 0.5))
    other = BaseErrorModel(EDGES, (0.5, 0.4), (CORE, CORE), stay_wide=0.5, rho=(0.0, 0.0))
    parts = dict(salient=base, other=other,
                 misses=MissModel(EDGES, (0.5, 0.75, 1.0), ((0.1, 0.1), (0.2, 0.2)), stay_missed=0.6),
                 false_alarms=FalseAlarmModel(0.5, 0.6, 1.5, (2, 2), (0.0, 0.0, 0.5, 0.5)),
                 splits=SplitModel(0.05, (0.2, -3.0), (0.3, 1.0)), merges=MergeModel(0.3, 10.0),
                 image_size=(640, 480), source="test")
    parts.update(kw)
    return DetectorErrorModel(**parts)


def _labels(trunks):
    return {"frame": 0, "trunks": [dict(t) for t in trunks]}


def _trunk(tid, u, r, *, salient=True, width=12.0, v=300.0, vis=1.0):
    return {"tree_id": tid, "base_uv": [u, v], "range": r, "width_px": width, "salient": salient,
            "visible_fraction": vis, "base_visible": True}


def test_the_mixture_fit_recovers_a_known_core_and_wide_component():
    rng = np.random.default_rng(3)
    x = draw_mixture(CORE, 8000, rng)
    m = fit_mixture(x)
    assert np.allclose(m.weights, CORE.weights, atol=0.03), (m.weights, CORE.weights)
    assert np.allclose(m.means, CORE.means, atol=1.5), (m.means, CORE.means)
    assert np.allclose(m.sigmas, CORE.sigmas, rtol=0.15), (m.sigmas, CORE.sigmas)


def test_the_fit_of_a_plain_gaussian_keeps_the_wide_component_at_least_as_wide():
    x = np.random.default_rng(0).normal(0.0, 2.0, (3000, 2))
    m = fit_mixture(x)
    assert np.all(np.asarray(m.sigmas[1:]) >= np.asarray(m.sigmas[0])), m.sigmas
    q = np.percentile(np.abs(draw_mixture(m, 20000, np.random.default_rng(1))), 99)
    assert q == pytest.approx(np.percentile(np.abs(x), 99), rel=0.1), (q, np.percentile(np.abs(x), 99))


def test_markov_next_keeps_the_marginal():
    pi, s = 0.2, 0.7
    q = markov_next(False, pi, s)
    assert pi * s + (1 - pi) * q == pytest.approx(pi), (pi * s + (1 - pi) * q, pi)
    assert markov_next(None, pi, s) == pi and markov_next(True, pi, s) == s
    assert markov_next(False, 0.9, 0.1) == 1.0          # clipped


def _draw_records(model, n_frames=3000, seed=5) -> ErrorRecords:
    """Records of a measured oracle on a fixed scene of three trees (ids known, so errors are known)."""
    oracle = MeasuredOracle(model, CAM, np.random.default_rng(seed))
    trunks = [_trunk(1, 100.0, 6.0), _trunk(2, 300.0, 20.0, vis=0.6), _trunk(3, 500.0, 15.0, salient=False)]
    keys = ("run", "frame", "tree_id", "salient", "range_m", "width_px", "visible_fraction", "detected", "du", "dv")
    s = {k: [] for k in keys}
    fa_counts = []
    for k in range(n_frames):
        dets = oracle.frame(_labels(trunks), (0.0, 0.0, 0.0))
        found = {d.tree_id: d.base for d in dets if d.tree_id is not None}
        fa_counts.append(sum(d.tree_id is None for d in dets))
        for t in trunks:
            b = found.get(t["tree_id"])
            du, dv = (np.nan, np.nan) if b is None else (b[0] - t["base_uv"][0], b[1] - t["base_uv"][1])
            for key, v in zip(keys, (0, k, t["tree_id"], t["salient"], t["range"], t["width_px"],
                                     t["visible_fraction"], b is not None, du, dv)):
                s[key].append(v)
    rec = ErrorRecords(sightings={k: np.asarray(v, dtype=bool if k in ("salient", "detected") else float)
                                  for k, v in s.items()},
                       splits={k: np.zeros(0) for k in ("run", "frame", "tree_id", "range_m", "width_px", "du", "dv")},
                       false_alarms={k: np.zeros(0, dtype=bool if k.startswith(("recurs", "has")) else float)
                                     for k in ("run", "frame", "u", "v", "x", "y", "recurs_world", "recurs_image",
                                               "has_next", "jitter_du", "jitter_dv")},
                       frames=n_frames, image_size=(640, 480))
    rec.fa_counts = np.array(fa_counts)
    return rec


def test_the_measured_oracle_reproduces_the_model_and_the_fit_recovers_it():
    model = _model(splits=SplitModel(0.0, (0.0, 0.0), (0.3, 0.3)), merges=MergeModel(0.0, 10.0),
                   false_alarms=FalseAlarmModel(0.0, 0.0, 1.0, (1, 1), (1.0,)))
    rec = _draw_records(model)
    fit = fit_error_model(rec, ErrorStatsParams(range_bins_m=EDGES, visibility_bins=(0.5, 0.75, 1.0)))
    s = rec.sightings
    near, far = s["tree_id"] == 1, s["tree_id"] == 2
    assert 1 - s["detected"][near].mean() == pytest.approx(0.1, abs=0.02), (1 - s["detected"][near].mean(), 0.1)
    assert 1 - s["detected"][far].mean() == pytest.approx(0.2, abs=0.025), (1 - s["detected"][far].mean(), 0.2)
    assert fit.misses.rate[0][1] == pytest.approx(0.1, abs=0.02), (fit.misses.rate, "0.1 near, 0.2 far")
    assert fit.misses.rate[1][0] == pytest.approx(0.2, abs=0.025), (fit.misses.rate, "0.1 near, 0.2 far")
    assert fit.misses.stay_missed == pytest.approx(0.6, abs=0.06), (fit.misses.stay_missed, 0.6)
    m = fit.salient.mixtures[0]
    assert np.allclose(m.weights, CORE.weights, atol=0.04), (m.weights, CORE.weights)
    assert np.allclose(m.sigmas, CORE.sigmas, rtol=0.2), (m.sigmas, CORE.sigmas)
    assert fit.salient.stay_wide == pytest.approx(0.8, abs=0.07), (fit.salient.stay_wide, 0.8)
    assert np.allclose(fit.salient.rho, (0.6, 0.5), atol=0.08), (fit.salient.rho, (0.6, 0.5))
    assert fit.other.detect_prob[1] == pytest.approx(0.4, abs=0.03), (fit.other.detect_prob, 0.4)
    err = np.hypot(s["du"], s["dv"])[near & s["detected"]]
    want = np.percentile(np.hypot(*draw_mixture(CORE, 20000, np.random.default_rng(0)).T), [50, 90, 99])
    got = np.percentile(err, [50, 90, 99])
    assert np.allclose(got, want, rtol=0.15), (got, want)
    stats = error_statistics(rec, ErrorStatsParams(range_bins_m=EDGES))
    row = stats["base_error"]["salient"]["by_range"][0]
    assert row["abs_e"]["q90"] == pytest.approx(want[1], rel=0.15), (row["abs_e"], want)


def test_false_alarms_recur_splits_and_merges_at_the_model_rates():
    narrow = replace(CORE, weights=(1.0, 0.0, 0.0))
    model = _model(salient=BaseErrorModel(EDGES, (1.0, 1.0), (narrow, narrow), stay_wide=0.5, rho=(0.0, 0.0)),
                   misses=MissModel(EDGES, (0.5, 1.0), ((0.0,), (0.0,)), stay_missed=0.0))
    model = replace(model, false_alarms=replace(model.false_alarms, grid_prob=(0.0, 0.0, 0.0, 1.0)))
    oracle = MeasuredOracle(model, CAM, np.random.default_rng(2))
    pair = [_trunk(1, 150.0, 12.0), _trunk(2, 168.0, 12.0)]           # gap 18 - 12 = 6 px: a close pair
    lone = [_trunk(3, 60.0, 6.0)]
    n, fa, merged, splits, in_cell, recur, prev = 4000, [], 0, 0, 0, 0, []
    for _ in range(n):
        dets = oracle.frame(_labels(pair + lone), (0.0, 0.0, 0.0))       # the robot stands still
        ids = [d.tree_id for d in dets]
        merged += ids.count(1) + ids.count(2) == 1
        spurious = [d.base for d in dets if d.tree_id is None]
        splits += sum(abs(b[0] - 60.0) < 20 for b in spurious)         # about 36 px above the lone trunk's base
        ghosts = [b for b in spurious if b[0] > 250]                   # the grid: bottom right only
        fa.append(len(ghosts))
        in_cell += sum(b[0] >= 310 and b[1] >= 230 for b in ghosts)  # then a jitter of 1.5 px
        recur += sum(any(np.hypot(b[0] - q[0], b[1] - q[1]) < 6 for q in prev) for b in ghosts)
        prev = ghosts
    assert merged / n == pytest.approx(0.3, abs=0.03), (merged / n, 0.3)
    assert np.mean(fa) == pytest.approx(0.5, rel=0.15), (np.mean(fa), 0.5)
    assert in_cell == sum(fa), (in_cell, sum(fa), "grid: the bottom right cell only")
    assert recur / sum(fa) == pytest.approx(0.6, abs=0.06), (recur / sum(fa), 0.6)
    assert splits / n == pytest.approx(0.05, abs=0.01), (splits / n, 0.05)


def test_the_model_file_round_trips(tmp_path):
    m = _model()
    p = save_error_model(m, tmp_path / "m.json")
    back = load_error_model(p)
    assert back == m, (back, m)
    assert OracleParams.measured(p) == OracleParams(model=m)
    assert json.loads(p.read_text())["format"] == "trunkslam-detector-errors/1"


def test_bad_model_files_are_refused_with_the_file_and_field(tmp_path):
    good = json.loads(save_error_model(_model(), tmp_path / "m.json").read_text())
    cases = [({**good, "format": "other/1"}, "expected format"),
             ({k: v for k, v in good.items() if k != "misses"}, "section 'misses'"),
             ({**good, "splits": {**good["splits"], "per_detection": 1.5}}, "SplitModel.per_detection"),
             ({**good, "false_alarms": {**good["false_alarms"], "extra": 1}}, "unknown keys \\['extra'\\]"),
             ({**good, "salient": {**good["salient"], "mixtures": good["salient"]["mixtures"][:1]}}, "one per range"),
             ({**good, "image_size": [640]}, "image_size"),
             ({**good, "other": {**good["other"], "mixtures": [{**good["other"]["mixtures"][0], "weights": [0.5, 0.2, 0.2]}]
                                 * 2}}, "Mixture.weights")]
    for i, (d, msg) in enumerate(cases):
        p = tmp_path / f"bad{i}.json"
        p.write_text(json.dumps(d))
        with pytest.raises(ValueError, match=msg) as e:
            load_error_model(p)
        assert str(p) in str(e.value), (str(e.value), str(p))
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        load_error_model(tmp_path / "junk.json")
    with pytest.raises(ValueError, match="no such detector-error model"):
        load_error_model(tmp_path / "missing.json")


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="leave them 0"):
        OracleParams(pixel_sigma_px=2.0, model=_model())
    with pytest.raises(TypeError, match="DetectorErrorModel"):
        OracleParams(model="m.json")
    with pytest.raises(ValueError, match="measured on 640x480"):
        MeasuredOracle(_model(), PinholeCamera.from_fovy(320, 240, 50.0), np.random.default_rng(0))
    with pytest.raises(ValueError, match="summing to 1"):
        replace(CORE, weights=(0.5, 0.2, 0.2))
    with pytest.raises(ValueError, match=">= 2 components"):
        Mixture((1.0,), ((0.0, 0.0),), ((1.0, 1.0),))
    with pytest.raises(ValueError, match="summing to 1"):
        FalseAlarmModel(0.5, 0.5, 1.0, (1, 2), (0.2, 0.2))
    with pytest.raises(ValueError, match="range_bins_m"):
        ErrorStatsParams(range_bins_m=(5.0, 1.0))


class _TinyRun:
    """Two frames of two drawn bars (trees 0 and 1), seen from a robot standing at the origin."""

    camera = PinholeCamera.from_fovy(160, 120, 50.0, height_m=1.0, pitch_rad=0.087)
    n_frames = 2
    poses = np.zeros((2, 3))

    def mask(self, i):
        m = np.zeros((120, 160), np.uint16)
        m[20:91, 40:48] = 1
        m[20:91, 50:58] = 2
        return m

    def labels(self, i):
        return {"frame": i, "trunks": [_trunk(0, 43.5, 8.0, width=8.0, v=90.0), _trunk(1, 53.5, 8.5, width=8.0, v=90.0)]}


def _det(base, top, lu, ru):
    from landmarks import Trunk

    return Trunk(base=base, top=top, left=[[lu, top[1]], [lu, base[1]]], right=[[ru, top[1]], [ru, base[1]]],
                 width=float(ru - lu), score=1.0)


def test_measurement_of_a_tiny_run_finds_the_errors_the_split_the_merge_and_the_recurring_false_alarm():
    from trunkslam._error_stats import measure_detection_errors

    frame0 = [_det((44.0, 92.0), (44.0, 25.0), 40, 47), _det((44.0, 60.0), (44.0, 22.0), 40, 47),
              _det((53.5, 90.0), (53.5, 25.0), 50, 57), _det((120.0, 100.0), (120.0, 70.0), 117, 123)]
    frame1 = [_det((48.5, 90.0), (48.5, 25.0), 40, 57), _det((121.0, 100.0), (121.0, 70.0), 118, 124)]
    rec = measure_detection_errors(_TinyRun(), [frame0, frame1])
    s = rec.sightings
    assert list(s["detected"]) == [True, True, True, False] or list(s["detected"]) == [True, True, False, True], \
        s["detected"]
    assert (s["du"][0], s["dv"][0]) == (0.5, 2.0), (s["du"][0], s["dv"][0], "expected (0.5, 2.0)")
    assert len(rec.splits["du"]) == 1 and rec.splits["dv"][0] == pytest.approx(-30.0), rec.splits
    assert (rec.close_pairs, rec.merges) == (2, 1), (rec.close_pairs, rec.merges, "expected (2, 1)")
    assert rec.merge_offsets == [(0.0, 0.0)], (rec.merge_offsets, "the merged base sits at the midpoint")
    fa = rec.false_alarms
    assert list(fa["frame"]) == [0, 1] and list(fa["has_next"]) == [True, False], fa
    assert bool(fa["recurs_world"][0]) and bool(fa["recurs_image"][0]), fa
    assert fa["jitter_du"][0] == pytest.approx(1.0, abs=1e-6), fa["jitter_du"]
    stats = error_statistics(rec, ErrorStatsParams(range_bins_m=(0.0, 10.0)))
    assert stats["false_alarms"]["per_frame"] == 1.0 and stats["splits"]["count"] == 1, stats["false_alarms"]
    with pytest.raises(ValueError, match="one list of trunks per frame"):
        measure_detection_errors(_TinyRun(), [frame0])


def test_trunkslam_run_takes_a_model_file_and_refuses_it_without_the_oracle(small_run, tmp_path, capsys):
    from trunkslam.cli import main

    model = save_error_model(_model(image_size=(160, 120)), tmp_path / "m.json")
    out = tmp_path / "out"
    assert main(["run", "--run", str(small_run.path), "--detector", "oracle", "--oracle-model", str(model),
                 "--backend", "gtsam", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    score = summary["detector_score"]
    assert summary["detector"] == "oracle" and score["F"] > 0 and 0 < score["C"] <= score["N"], score
    assert main(["run", "--run", str(small_run.path), "--detector", "edgeflow", "--oracle-model", str(model),
                 "--out", str(tmp_path / "o2")]) == 2
    assert "needs --detector oracle" in capsys.readouterr().err
    assert main(["run", "--run", str(small_run.path), "--detector", "oracle", "--oracle-model",
                 str(tmp_path / "none.json"), "--out", str(tmp_path / "o3")]) == 2
    assert "no such detector-error model" in capsys.readouterr().err
