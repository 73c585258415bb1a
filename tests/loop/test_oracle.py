import numpy as np
import pytest

from trunkslam._oracle import OracleParams, oracle_detections


def labels():
    return {"frame": 0, "trunks": [
        {"tree_id": 3, "base_uv": [100.0, 300.0], "salient": True, "base_visible": True},
        {"tree_id": 7, "base_uv": [400.0, 280.0], "salient": False, "base_visible": True},
        {"tree_id": 9, "base_uv": [500.0, 290.0], "salient": True, "base_visible": True},
    ]}


def test_noise_free_oracle_returns_salient_bases_exactly():
    d = oracle_detections(labels(), (640, 480), rng=np.random.default_rng(0))
    assert [x.tree_id for x in d] == [3, 9]
    assert [x.base for x in d] == [(100.0, 300.0), (500.0, 290.0)], [x.base for x in d]


def test_all_visible_when_not_salient_only():
    d = oracle_detections(labels(), (640, 480), OracleParams(salient_only=False), rng=np.random.default_rng(0))
    assert [x.tree_id for x in d] == [3, 7, 9]


def test_noise_dropout_and_false_alarm_statistics():
    rng = np.random.default_rng(1)
    p = OracleParams(pixel_sigma_px=2.0, dropout=0.25, false_alarms_per_frame=0.5)
    errs, kept, spurious = [], 0, 0
    n = 4000
    for _ in range(n):
        for x in oracle_detections(labels(), (640, 480), p, rng=rng):
            if x.tree_id is None:
                spurious += 1
                assert 240 <= x.base[1] <= 479 and 0 <= x.base[0] <= 639, x.base
            else:
                kept += 1
                if x.tree_id == 3:
                    errs.append(np.subtract(x.base, (100.0, 300.0)))
    sd = np.std(np.array(errs), axis=0)
    assert np.allclose(sd, 2.0, atol=0.1), f"pixel sd {sd}, expected 2.0"
    assert kept / (2 * n) == pytest.approx(0.75, abs=0.02), kept / (2 * n)
    assert spurious / n == pytest.approx(0.5, abs=0.04), spurious / n


def test_bad_params_are_refused():
    with pytest.raises(ValueError, match="dropout"):
        OracleParams(dropout=1.0)
    with pytest.raises(ValueError, match="trunks"):
        oracle_detections({}, (640, 480), rng=np.random.default_rng(0))
