"""Learned verification of chosen trunks by their regional attributes (landmarks._verify, not in the
thesis), on drawn bars: the features measure what they name, the model file round-trips and is
checked, and a model that weighs greenness keeps a bark bar and drops a leaf-green one."""

from __future__ import annotations

import json

import numpy as np
import pytest

from landmarks._detector import DetectorParams
from landmarks._symmetry import SymmetricPair
from landmarks._verify import FEATURES, VerifierModel, VerifyParams, trunk_features, verify_trunks

H, W = 200, 160
BARK = np.array([0.45, 0.33, 0.22])
LEAF = np.array([0.25, 0.55, 0.15])
SOIL = np.array([0.60, 0.52, 0.42])


def _vline(u, v0, v1):
    v = np.arange(v0, v1 + 1, dtype=float)
    return np.column_stack([np.full_like(v, u), v])


def _pair(u0, u1, v0, v1):
    return SymmetricPair(_vline(u0 - 0.5, v0, v1), _vline(u1 + 0.5, v0, v1), 0, 1, 2.0, float(u1 - u0 + 1),
                         ((u0 + u1) / 2, float(v1)), ((u0 + u1) / 2, float(v0)))


def _scene():
    """A bark bar (columns 30..49) and a leaf-green bar (100..119), rows 20..150, on soil."""
    rng = np.random.default_rng(3)
    rgb = np.broadcast_to(SOIL, (H, W, 3)).copy()
    rgb[20:151, 30:50] = BARK
    rgb[20:151, 100:120] = LEAF
    rgb = np.clip(rgb + rng.normal(0, 0.02, (H, W))[..., None], 0, 1).astype(np.float32)
    inten = (rgb @ np.array([0.299, 0.587, 0.114])).astype(np.float32)
    cdm = np.full((H, W), 0.8, np.float32)
    cdm[20:151, 30:50] = 0.1
    edges = np.zeros((H, W), bool)
    return rgb, cdm, inten, edges, [_pair(30, 49, 20, 150), _pair(100, 119, 20, 150)]


def test_features_measure_size_place_colour_and_the_ground_below():
    rgb, cdm, inten, edges, pairs = _scene()
    X = trunk_features(pairs, rgb, cdm, inten, edges)
    f = dict(zip(FEATURES, X[0]))
    for name, got, want in (("width", f["width"], 21 / W), ("length", f["length"], 130 / H),
                            ("base_v", f["base_v"], 150 / H), ("cdm_in", f["cdm_in"], 0.1),
                            ("cdm_out_minus_in", f["cdm_out_minus_in"], 0.7),
                            ("cdm_below_minus_in", f["cdm_below_minus_in"], 0.7)):
        assert abs(got - want) < 0.02, f"{name}: got {got:.3f}, expected {want:.3f}"
    green = dict(zip(FEATURES, X[1]))
    assert green["exg_in"] > f["exg_in"] + 0.3, f"excess green: leaf {green['exg_in']:.3f}, bark {f['exg_in']:.3f}"


def _green_model(threshold_feature="exg_in"):
    coef = np.zeros(len(FEATURES))
    coef[FEATURES.index(threshold_feature)] = -5.0
    return VerifierModel(np.zeros(len(FEATURES)), np.ones(len(FEATURES)), coef, 0.5, "drawn test")


def test_a_model_weighing_greenness_keeps_the_bark_bar_and_drops_the_leaf(tmp_path):
    rgb, cdm, inten, edges, pairs = _scene()
    path = tmp_path / "m.json"
    _green_model().save(path)
    kept, prob = verify_trunks(pairs, rgb, cdm, inten, edges, VerifyParams(model=str(path), threshold=0.5))
    assert len(kept) == 1 and kept[0] is pairs[0], f"kept {len(kept)} bars (probabilities {prob}), expected the bark bar"
    assert prob[1] < 0.5 <= prob[0], f"probabilities {prob}: expected bark >= 0.5 > leaf"


def test_model_file_round_trips_and_a_wrong_feature_list_is_refused(tmp_path):
    m = _green_model()
    path = tmp_path / "m.json"
    m.save(path)
    back = VerifierModel.load(str(path))
    x = np.linspace(0, 1, len(FEATURES))[None]
    assert np.allclose(back.probability(x), m.probability(x)), "probability changed through the file"
    d = json.loads(path.read_text())
    d["features"] = d["features"][:-1]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="retrain"):
        VerifierModel.load(str(bad))
    with pytest.raises(ValueError, match="neither a file"):
        VerifierModel.load(str(tmp_path / "missing.json"))
    with pytest.raises(ValueError, match="probability"):
        VerifyParams(threshold=1.5)


def test_shipped_model_loads_and_the_thesis_preset_does_not_verify():
    m = VerifierModel.load(VerifyParams().model)
    assert m.coef.shape == (len(FEATURES),) and "train_verifier" in m.provenance, m.provenance
    assert DetectorParams().verify.enabled and not DetectorParams.thesis().verify.enabled


def _maps(rgb):
    inten = (rgb @ np.array([0.299, 0.587, 0.114])).astype(np.float32)
    return inten, np.zeros(rgb.shape[:2], bool)


def test_vertical_texture_fraction_separates_a_furrowed_bar_from_a_speckled_blob():
    """Bark furrows run along the trunk: the gradient energy inside a striped bar lies across the rows;
    inside a clod of random speckle it is split between both directions."""
    rng = np.random.default_rng(5)
    rgb = np.broadcast_to(SOIL, (H, W, 3)).copy()
    cols = np.arange(30, 50)
    rgb[10:161, 30:50] = BARK + 0.08 * np.sin(cols * 2.0)[None, :, None]  # vertical furrows
    rgb[50:161, 100:120] = BARK + rng.normal(0, 0.08, (111, 20, 1))  # speckle
    rgb = np.clip(rgb, 0, 1).astype(np.float32)
    inten, edges = _maps(rgb)
    cdm = np.full((H, W), 0.5, np.float32)
    X = trunk_features([_pair(30, 49, 20, 150), _pair(100, 119, 60, 150)], rgb, cdm, inten, edges)
    bar, blob = (dict(zip(FEATURES, x)) for x in X)
    assert bar["vfrac_in"] > 0.9, f"furrowed bar: vertical fraction {bar['vfrac_in']:.3f}, expected > 0.9"
    assert 0.3 < blob["vfrac_in"] < 0.7, f"speckled blob: vertical fraction {blob['vfrac_in']:.3f}, expected near 0.5"
    assert bar["grad_in"] > 0 and blob["grad_in"] > 0, (bar["grad_in"], blob["grad_in"])


def test_the_region_above_tells_a_trunk_going_on_from_a_clod_that_ends():
    """The pair of the left bar covers the bar's lower half (the trunk goes on above its top); the
    right pair covers a whole clod, with soil above it."""
    rgb = np.broadcast_to(SOIL, (H, W, 3)).copy()
    rgb[10:151, 30:50] = BARK
    rgb[110:151, 100:120] = BARK
    rgb = rgb.astype(np.float32)
    inten, edges = _maps(rgb)
    cdm = np.full((H, W), 0.8, np.float32)
    cdm[10:151, 30:50] = 0.1
    cdm[110:151, 100:120] = 0.1
    X = trunk_features([_pair(30, 49, 90, 150), _pair(100, 119, 110, 150)], rgb, cdm, inten, edges)
    trunk, clod = (dict(zip(FEATURES, x)) for x in X)
    for name in ("cdm_above_minus_in", "int_above_minus_in"):
        assert abs(trunk[name]) < 0.02, f"{name} of the trunk going on: {trunk[name]:.3f}, expected 0"
    assert clod["cdm_above_minus_in"] > 0.6, f"clod: cdm above - in {clod['cdm_above_minus_in']:.3f}, expected 0.7"
    want = float((SOIL - BARK) @ np.array([0.299, 0.587, 0.114]))
    assert abs(clod["int_above_minus_in"] - want) < 0.02, f"clod: {clod['int_above_minus_in']:.3f}, expected {want:.3f}"


def test_context_flags_a_narrow_pair_beside_a_wide_trunk_and_one_stacked_on_a_trunk():
    rgb = np.broadcast_to(SOIL, (H, W, 3)).astype(np.float32)
    inten, edges = _maps(rgb)
    cdm = np.full((H, W), 0.5, np.float32)
    wide, narrow, above, far = _pair(40, 79, 60, 190), _pair(84, 91, 70, 170), _pair(50, 65, 10, 55), _pair(140, 150, 60, 190)
    X = trunk_features([wide, narrow, above, far], rgb, cdm, inten, edges)
    f = [dict(zip(FEATURES, x)) for x in X]
    got = [(q["beside_wider"], q["lower_near"], q["stacked_on"]) for q in f]
    assert got == [(0, 0, 0), (1, 1, 0), (0, 0, 1), (0, 0, 0)], f"(beside_wider, lower_near, stacked_on): {got}"
    assert f[0]["width_rel"] == 1.0 and abs(f[1]["width_rel"] - 8 / 40) < 1e-9, (f[0]["width_rel"], f[1]["width_rel"])
    assert f[3]["near_dist"] < 10.0 and f[2]["near_dist"] == 10.0, (f[3]["near_dist"], f[2]["near_dist"])


def test_a_model_of_the_previous_attribute_list_is_refused_with_the_way_out(tmp_path):
    d = _green_model().to_dict()
    n_old = 21
    d.update(features=d["features"][:n_old], mean=d["mean"][:n_old], scale=d["scale"][:n_old], coef=d["coef"][:n_old])
    path = tmp_path / "old.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="retrain with benchmarks/train_verifier.py"):
        VerifierModel.load(str(path))


def test_training_counts_a_coarse_trunk_that_would_replace_a_correct_one_as_a_false_alarm():
    """benchmarks/train_verifier.py labels each level alone; a coarse trunk the rule ignores but that
    clashes with a correct finer trunk is a false alarm, one that clashes with nothing stays out."""
    import importlib.util
    from pathlib import Path
    from types import SimpleNamespace

    from landmarks._detector import Trunk
    from landmarks._evaluate import FrameResult

    spec = importlib.util.spec_from_file_location(
        "train_verifier", Path(__file__).resolve().parents[2] / "benchmarks" / "train_verifier.py")
    tv = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tv)
    rgb, cdm, inten, edges, _ = _scene()
    stages = SimpleNamespace(image=rgb, cdm=cdm, intensity=inten)

    def level(pairs):
        return SimpleNamespace(chosen=pairs, trunks=[Trunk.from_pair(p) for p in pairs], stages=stages, edges=edges)

    fine = level([_pair(30, 49, 20, 150)])
    coarse = level([_pair(25, 54, 10, 150), _pair(100, 119, 20, 150)])

    def scorer(trunks):  # the fine bar is correct, every other trunk ignored
        ok = [i for i, t in enumerate(trunks) if abs(t.base[0] - 39.5) < 1 and t.width < 25]
        return FrameResult(correct=ok)

    X, y = tv._level_labels([fine, coarse], scorer, 0.25)
    assert X.shape == (2, len(FEATURES)) and y.tolist() == [1.0, 0.0], f"labels {y.tolist()}, expected [1, 0]"
    assert abs(X[1, FEATURES.index("width")] - 30 / W) < 1e-9, "the second sample must be the clashing coarse trunk"
