"""Tree colour model (2.2.1, MDL Eq. 2.6) and colour distance map (2.2.2, Eq. 2.7-2.8)."""

import json
from pathlib import Path

import numpy as np
import pytest

from landmarks import CDMParams, ColorModel, DiffusionParams, color_distance_map, fit_color_model
from landmarks._color import mahalanobis_min
from landmarks._color_fit import ColorTrainParams, mdl_score
from trunkslam.cli import main as cli_main

CHERRY = Path(__file__).resolve().parents[3] / "shared" / "data" / "cherry"


def _mixture(rng, n_per, means, sds):
    return np.concatenate([rng.normal(m, s, size=(n_per, 3)) for m, s in zip(means, sds)])


@pytest.mark.parametrize("k_true", [1, 3])
def test_mdl_recovers_the_number_of_components(k_true):
    rng = np.random.default_rng(k_true)
    means = [(60, 50, 40), (150, 120, 90), (90, 160, 200)][:k_true]
    x = np.clip(_mixture(rng, 1500, means, [6, 8, 7][:k_true]), 0, 255)
    model, scores = fit_color_model(pixels=x, params=ColorTrainParams(max_components=5), return_scores=True)
    print("MDL scores", scores)
    assert model.n_components == k_true, f"MDL chose {model.n_components}, expected {k_true}: {scores}"
    assert min(scores, key=scores.get) == k_true


def test_mdl_score_is_eq_2_6():
    # kappa_M = (k - 1) + k d + k d (d + 1) / 2 = 2 + 9 + 18 = 29 for k = 3, d = 3
    assert mdl_score(-100.0, 3, 1000) == pytest.approx(29 / 2 * np.log(1000) + 100.0)


def _hand_model():
    c1 = np.array([[100.0, 30.0, 10.0], [30.0, 80.0, 5.0], [10.0, 5.0, 50.0]])
    c2 = np.diag([400.0, 225.0, 100.0])
    return ColorModel(np.array([0.6, 0.4]), np.array([[80.0, 60.0, 40.0], [160.0, 140.0, 120.0]]),
                      np.stack([c1, c2]))


def test_distance_is_mahalanobis_to_nearest_component():
    m = _hand_model()
    colours = np.array([[80, 60, 40], [90, 70, 35], [160, 140, 120], [120, 100, 80], [0, 255, 0]], float)
    expected = []
    for c in colours:
        d = [float((c - mu) @ np.linalg.solve(cov, c - mu)) for mu, cov in zip(m.means, m.covariances)]
        expected.append(min(d))  # Eq. 2.7 with Eq. 2.8
    expected = np.array(expected)
    np.testing.assert_allclose(mahalanobis_min(colours, m, squared=True), expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(mahalanobis_min(colours, m), np.sqrt(expected), rtol=1e-4, atol=1e-4)
    # the map itself, with morphology and diffusion switched off: min(d, clip) / clip
    img = np.repeat(colours[None], 20, axis=0)  # 20 x 5 ... make it big enough
    img = np.repeat(img, 4, axis=1) / 255.0  # (20, 20, 3) float in [0, 1]
    p = CDMParams(morph_size=0, diffusion=DiffusionParams(iterations=0), clip=6.0)
    cdm = color_distance_map(img, m, p)
    want = np.minimum(np.sqrt(expected), 6.0) / 6.0
    np.testing.assert_allclose(cdm[0, ::4], want, rtol=1e-4, atol=1e-5)
    assert cdm.dtype == np.float32 and cdm.min() >= 0 and cdm.max() <= 1


def test_cdm_morphology_removes_isolated_pixels_and_stays_in_unit_range():
    m = _hand_model()
    img = np.tile(np.array([0, 255, 0], np.uint8), (30, 30, 1))  # far from the model: CDM = 1
    img[10:20, 10:20] = (80, 60, 40)  # tree-coloured patch: CDM = 0
    img[3, 3] = (80, 60, 40)  # isolated tree-coloured pixel: removed by the closing
    cdm = color_distance_map(img, m)
    assert cdm[3, 3] > 0.9 and cdm[15, 15] < 0.05 and cdm[25, 25] > 0.95, (
        f"isolated pixel {cdm[3, 3]:.3f} (expected > 0.9), patch {cdm[15, 15]:.3f} (< 0.05), "
        f"background {cdm[25, 25]:.3f} (> 0.95)")
    assert 0.0 <= cdm.min() and cdm.max() <= 1.0
    mm = color_distance_map(img, m, CDMParams(normalization="minmax"))
    assert mm.min() == pytest.approx(0.0, abs=1e-6) and mm.max() == pytest.approx(1.0, abs=1e-6)


def test_fit_from_images_and_masks_and_median_filter():
    rng = np.random.default_rng(0)
    img = np.zeros((40, 40, 3), np.uint8)
    img[:] = (30, 140, 40)
    img[:, 15:25] = (120, 90, 60)
    noisy = np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    noisy[5, 18] = (255, 255, 255)  # salt pixel inside the trunk: the 5x5 median removes it
    mask_bool = np.zeros((40, 40), bool)
    mask_bool[:, 15:25] = True
    mask_rgb = np.zeros((40, 40, 3), np.uint8)
    mask_rgb[mask_bool] = (128, 0, 0)
    for mask in (mask_bool, mask_rgb):
        model = fit_color_model([noisy], [mask], n_components=1)
        np.testing.assert_allclose(model.means[0], (120, 90, 60), atol=3.0)
        assert model.provenance["training_pixels"] == 400
        # the median removes the salt pixel and smooths the noise (sd 4): without it the salt pixel alone
        # spreads the trunk's component to a standard deviation of 8-11 per channel (about 2 with it)
        sd = np.sqrt(np.diag(model.covariances[0]))
        assert sd.max() < 3.0, f"trunk component sd {sd}, expected < 3 after the 5x5 median (noise sd 4)"


def test_save_load_roundtrip_and_default(tmp_path):
    m = _hand_model()
    p = m.save(tmp_path / "m.json")
    back = ColorModel.load(p)
    np.testing.assert_allclose(back.weights, m.weights)
    np.testing.assert_allclose(back.means, m.means)
    np.testing.assert_allclose(back.covariances, m.covariances)
    assert json.loads(p.read_text())["format"] == "trunkslam-color-model/1"
    d = ColorModel.default()
    assert d.n_components >= 1 and "AgriVision-Cherry" in d.provenance["description"]
    assert np.all((d.means > 0) & (d.means < 255))


def test_scene_models_by_name_and_the_default_elsewhere():
    default = ColorModel.default()
    lc = ColorModel.for_scene("lowcontrast")
    assert lc is not default and "lowcontrast seed 1" in lc.provenance["description"], lc.provenance
    runs = lc.provenance["sources"]["sim_runs"]
    assert "lowcontrast seed 1" in runs, runs
    for held_out in ("lowcontrast seed 2", "lowcontrast seed 3"):  # held-out seeds stay out
        assert held_out not in runs, (held_out, runs)
    assert ColorModel.for_scene({"name": "lowcontrast", "seed": 2}) is lc  # run.json's scene dict
    for other in ("park", "forest", {"name": "urban"}, None, "../data/default_color_model", {"seed": 1}):
        assert ColorModel.for_scene(other) is default, other


def test_bad_models_and_training_inputs(tmp_path):
    with pytest.raises(ValueError, match="positive definite"):
        ColorModel(np.array([1.0]), np.zeros((1, 3)), -np.eye(3)[None])
    with pytest.raises(ValueError, match="sum to 1"):
        ColorModel(np.array([0.5]), np.zeros((1, 3)), np.eye(3)[None])
    with pytest.raises(ValueError, match=r"means must have shape \(1, 3\)"):
        ColorModel(np.array([1.0]), np.zeros((1, 4)), np.eye(3)[None])
    with pytest.raises(ValueError, match=r"pixels must have shape \(N, 3\)"):
        fit_color_model(pixels=np.zeros((100, 2)))
    with pytest.raises(ValueError, match="0-255"):
        fit_color_model(pixels=np.full((100, 3), 300.0))
    with pytest.raises(ValueError, match="2 images but 1 masks"):
        fit_color_model([np.zeros((20, 20, 3), np.uint8)] * 2, [np.ones((20, 20), bool)])
    with pytest.raises(ValueError, match="only 0 training pixels"):
        fit_color_model([np.zeros((20, 20, 3), np.uint8)], [np.zeros((20, 20), bool)])
    (tmp_path / "x.json").write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="not a colour model"):
        ColorModel.load(tmp_path / "x.json")
    with pytest.raises(ValueError, match="does not exist"):
        ColorModel.load(tmp_path / "missing.json")


def test_train_color_cli(tmp_path, capsys):
    import cv2

    (tmp_path / "images").mkdir()
    (tmp_path / "masks").mkdir()
    rng = np.random.default_rng(1)
    for k in range(3):
        img = np.zeros((32, 32, 3), np.uint8)
        img[:] = (40, 120, 50)
        img[:, 10:20] = (130, 100, 70)
        img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(tmp_path / "images" / f"{k}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        mask = np.zeros((32, 32, 3), np.uint8)
        mask[:, 10:20] = (128, 0, 0)  # RGB trunk colour, written as BGR
        cv2.imwrite(str(tmp_path / "masks" / f"{k}.png"), cv2.cvtColor(mask, cv2.COLOR_RGB2BGR))
    out = tmp_path / "model.json"
    rc = cli_main(["train-color", str(tmp_path / "images"), "--masks", str(tmp_path / "masks"),
                   "-o", str(out), "--max-components", "3"])
    assert rc == 0 and out.is_file()
    m = ColorModel.load(out)
    assert abs(m.means[0][0] - 130) < 5 and m.provenance["images"] == 3
    rc = cli_main(["train-color", str(tmp_path / "images"), "--masks", str(tmp_path / "nope"), "-o", str(out)])
    assert rc == 2 and "is not a folder" in capsys.readouterr().err


@pytest.mark.skipif(not CHERRY.is_dir(), reason="../shared/data/cherry not available")
def test_default_model_separates_trunk_from_background_on_held_out_photos():
    import cv2

    fracs = []
    for k in (1, 51, 151, 251):  # odd K: not used to fit the shipped model
        img = cv2.cvtColor(cv2.imread(str(CHERRY / "images" / f"{k}.jpg")), cv2.COLOR_BGR2RGB)
        mask = cv2.cvtColor(cv2.imread(str(CHERRY / "masks" / f"{k}.png")), cv2.COLOR_BGR2RGB)
        trunk = (mask[..., 0] == 128) & (mask[..., 1] == 0) & (mask[..., 2] == 0)
        cdm = color_distance_map(img)
        fracs.append((cdm[trunk].mean(), cdm[~trunk].mean()))
    print("trunk / background mean CDM", fracs)
    assert all(t < b for t, b in fracs)


def test_log_density_is_the_mixture_density_and_the_likelihood_ratio_picks_the_nearer_model():
    from landmarks._color import background_wins, log_density

    tree = ColorModel(np.array([0.3, 0.7]), np.array([[80.0, 60.0, 40.0], [120.0, 100.0, 90.0]]),
                      np.array([np.diag([100.0, 80.0, 60.0]), np.diag([400.0, 400.0, 400.0])]), {})
    sky = ColorModel(np.array([1.0]), np.array([[130.0, 170.0, 226.0]]), np.array([np.eye(3) * 50.0]), {})
    c = np.array([[80.0, 60.0, 40.0], [130.0, 170.0, 226.0], [125.0, 140.0, 160.0]])
    want = np.log(sum(
        w * np.exp(-0.5 * np.einsum("ni,ij,nj->n", c - m, np.linalg.inv(S), c - m))
        / np.sqrt((2 * np.pi) ** 3 * np.linalg.det(S))
        for w, m, S in zip(tree.weights, tree.means, tree.covariances)))
    got = log_density(c, tree)
    assert np.allclose(got, want, atol=1e-3), f"log density {got}, expected {want}"
    img = np.zeros((8, 8, 3), np.float32)
    img[:, :4] = np.array([80, 60, 40]) / 255.0  # bark
    img[:, 4:] = np.array([130, 170, 226]) / 255.0  # clear sky
    win = background_wins(img, tree, sky, scale=1)
    assert not win[:, :2].any() and win[:, 6:].all(), f"background wins:\n{win.astype(int)}"
    with pytest.raises(TypeError, match="ColorModel"):
        log_density(c, "tree")
