"""compute_stages returns every intermediate map (sections 2.1-2.6); save_stage_panels writes PNGs."""

from pathlib import Path

import numpy as np
import pytest

from landmarks import EdgeFlowParams, EdgeMaskParams, StageParams, Stages, compute_stages, fit_color_model, save_stage_panels

CHERRY = Path(__file__).resolve().parents[3] / "shared" / "data" / "cherry"


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    img = np.zeros((90, 120, 3), np.uint8)
    img[:] = (60, 130, 200)  # sky-blue background
    img[:, 50:70] = (110, 85, 60)  # a brown trunk
    img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    model = fit_color_model(pixels=img[:, 52:68].reshape(-1, 3).astype(float), n_components=1)
    return img, model, compute_stages(img, model)


def test_all_maps_present_with_documented_shapes(scene):
    img, _, st = scene
    h, w = img.shape[:2]
    k = st.params.energy.gabor.n_orientations
    assert isinstance(st, Stages) and st.shape == (h, w)
    assert st.image.dtype == np.float32 and st.image.shape == (h, w, 3) and st.image.max() <= 1.0
    for name in ("intensity", "cdm", "vertical_energy", "edge_probability_intensity", "edge_probability_cdm",
                 "doog_intensity", "doog_cdm"):
        a = getattr(st, name)
        assert a.shape == (h, w) and a.dtype == np.float32, name
    for name in ("gabor_intensity", "gabor_cdm", "gabor_fused_raw", "gabor_fused"):
        a = getattr(st, name)
        assert a.shape == (k, h, w) and a.dtype == np.float32 and a.min() >= 0, name
    assert st.edge_probability.shape == (2 * k, h, w)
    np.testing.assert_allclose(st.edge_probability[:k] + st.edge_probability[k:], 1.0, atol=1e-5)
    assert st.edgeflow_edges.dtype == bool and st.gabor_edges.dtype == bool
    assert st.mask_intensity.dtype == np.int8 and st.mask_cdm.dtype == np.int8
    assert 0 <= st.intensity.min() and st.intensity.max() <= 1 and 0 <= st.cdm.min() and st.cdm.max() <= 1
    np.testing.assert_array_equal(st.vertical_energy, st.gabor_fused[0])
    assert np.all(st.gabor_fused <= st.gabor_fused_raw + 1e-7)
    for key in ("intensity", "cdm", "gabor", "edgeflow", "gabor_edges", "masks", "total"):
        assert st.timings[key] >= 0, key


def test_trunk_is_found_by_every_map(scene):
    _, _, st = scene
    assert st.cdm[:, 55:65].mean() < 0.2 < st.cdm[:, 10:40].mean()
    rows = slice(10, 80)
    for edges in (st.edgeflow_edges, st.gabor_edges):
        assert edges[rows, 47:52].any(axis=1).mean() > 0.9 and edges[rows, 68:73].any(axis=1).mean() > 0.9
    # colour mask: left side of the (dark in the CDM) trunk negative, right side positive (2.7.5.2)
    assert (st.mask_cdm[rows, 49] == -1).mean() > 0.9 and (st.mask_cdm[rows, 69] == 1).mean() > 0.9


def test_panels_are_written(scene, tmp_path):
    _, _, st = scene
    files = save_stage_panels(st, tmp_path / "stages")
    assert len(files) == 10 and all(f.is_file() and f.stat().st_size > 5000 for f in files)
    assert {f.name for f in files} >= {"fig2_4_color_transform.png", "fig2_14_edgeflow_edges.png",
                                       "fig2_18_labeled_masks.png", "fig2_9_odd_gabor_filters.png"}
    with pytest.raises(TypeError, match="Stages"):
        save_stage_panels({"cdm": 1}, tmp_path)


def test_params_and_model_are_checked():
    img = np.zeros((40, 40, 3), np.uint8)
    with pytest.raises(TypeError, match="StageParams"):
        compute_stages(img, params=EdgeFlowParams())
    with pytest.raises(TypeError, match="ColorModel"):
        compute_stages(img, color_model="default")
    with pytest.raises(TypeError, match="StageParams.edgeflow must be a EdgeFlowParams"):
        StageParams(edgeflow=EdgeMaskParams())
    with pytest.raises(ValueError, match="propagation"):
        EdgeFlowParams(propagation="3d")
    st = compute_stages(img)  # a flat black image: no edges, nothing breaks
    assert not st.edgeflow_edges.any() and not st.gabor_edges.any()


def test_only_the_requested_edge_map_is_computed_and_the_rest_is_unchanged(scene, tmp_path):
    img, model, full = scene
    gab = compute_stages(img, model, edges=("gabor",))
    flow = compute_stages(img, model, edges=("edgeflow",))
    for name in ("edge_probability", "edge_probability_intensity", "edge_probability_cdm", "flow", "flow_stable",
                 "edgeflow_edges"):
        assert getattr(gab, name) is None, name
    assert gab.flow_iterations == 0 and flow.gabor_edges is None
    assert np.array_equal(gab.gabor_edges, full.gabor_edges) and gab.gabor_edges.any()
    assert np.array_equal(flow.edgeflow_edges, full.edgeflow_edges) and flow.edgeflow_edges.any()
    for name in ("intensity", "cdm", "gabor_fused", "mask_intensity", "mask_cdm"):
        assert np.array_equal(getattr(gab, name), getattr(full, name)), name
        assert np.array_equal(getattr(flow, name), getattr(full, name)), name
    names = {f.name for f in save_stage_panels(gab, tmp_path)}
    assert "fig2_15_gabor_edges.png" in names and "fig2_14_edgeflow_edges.png" not in names, names
    with pytest.raises(ValueError, match="edges: expected a sequence of names"):
        compute_stages(img, model, edges="gabor")
    with pytest.raises(ValueError, match="edges: expected a sequence of names"):
        compute_stages(img, model, edges=("canny",))


@pytest.mark.skipif(not CHERRY.is_dir(), reason="../shared/data/cherry not available")
def test_cherry_photo_edges_follow_the_annotated_trunk():
    import cv2

    k = 101  # odd K: held out from the shipped colour model
    img = cv2.cvtColor(cv2.imread(str(CHERRY / "images" / f"{k}.jpg")), cv2.COLOR_BGR2RGB)
    mask = cv2.cvtColor(cv2.imread(str(CHERRY / "masks" / f"{k}.png")), cv2.COLOR_BGR2RGB)
    trunk = (mask[..., 0] == 128) & (mask[..., 1] == 0) & (mask[..., 2] == 0)
    st = compute_stages(img, params=StageParams())
    edges = st.edgeflow_edges | st.gabor_edges
    rows = np.nonzero(trunk.any(axis=1))[0]
    hit = []
    for v in rows:
        us = np.nonzero(trunk[v])[0]
        for u in (us[0] - 0.5, us[-1] + 0.5):
            lo, hi = int(np.floor(u - 3)), int(np.ceil(u + 3))
            hit.append(edges[v, max(lo, 0):hi + 1].any())
    frac = float(np.mean(hit))
    print(f"cherry {k}: trunk sides followed over {frac:.2f} of their rows")
    assert frac > 0.5


def _child_stage_count(_):
    st = compute_stages(np.full((40, 40, 3), 120, np.uint8))
    return int(st.gabor_fused.shape[0])


def test_compute_stages_works_in_a_forked_child_after_use_in_the_parent(scene):
    import multiprocessing as mp

    compute_stages(np.full((40, 40, 3), 90, np.uint8))  # the parent's worker thread now exists
    with mp.get_context("fork").Pool(1) as pool:
        assert pool.map_async(_child_stage_count, [0]).get(timeout=60) == [4]
