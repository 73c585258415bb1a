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


def _lab(rgb):
    import cv2

    return cv2.cvtColor(np.asarray(rgb, np.float32).reshape(1, 1, 3), cv2.COLOR_RGB2LAB).reshape(3)


def test_foot_contrast_is_the_colour_distance_to_the_ground_beside_the_foot():
    rgb, cdm, inten, edges, pairs = _scene()
    # a pair drawn over bare soil (columns 65..74): its interior is the ground's colour
    X = trunk_features(pairs + [_pair(65, 74, 20, 150)], rgb, cdm, inten, edges)
    col = FEATURES.index("lab_side_foot")
    want = float(np.linalg.norm(_lab(BARK) - _lab(SOIL)))
    assert abs(X[0, col] - want) < 2.0, f"bark bar on soil: got {X[0, col]:.2f}, expected {want:.2f} (L*a*b*)"
    assert X[2, col] < 2.0, f"soil between the sides: got {X[2, col]:.2f}, expected about 0"
    # the same bark bar standing on soil of its own colour below row 120 has no contrast at its foot
    rgb2 = rgb.copy()
    rgb2[120:, :] = BARK
    X2 = trunk_features(pairs[:1], rgb2, cdm, inten, edges)
    assert X2[0, col] < 0.3 * want, f"bark on bark-brown soil: got {X2[0, col]:.2f}, expected under {0.3 * want:.2f}"
    # bark-brown soil only straight below the base does not count: the ground beside the foot does
    rgb3 = rgb.copy()
    rgb3[151:, 30:50] = BARK
    X3 = trunk_features(pairs[:1], rgb3, cdm, inten, edges)
    assert abs(X3[0, col] - want) < 2.0, f"bark-brown below the base only: got {X3[0, col]:.2f}, expected {want:.2f}"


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
