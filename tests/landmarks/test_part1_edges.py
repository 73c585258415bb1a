"""Part 1 edge detectors on synthetic textured bars of equal intensity, different colour (sections
2.3-2.5), plus unit tests of the edge-flow pieces and the Gabor-based edges."""

import cv2
import numpy as np
import pytest

from landmarks import StageParams, compute_stages, fit_color_model
from landmarks._edgeflow import EdgeFlowParams, flow_boundaries, flow_field, propagate_flow, propagate_rows
from landmarks._thinning import thin
from landmarks._gabor_edges import gabor_vertical_edges

LUMA = np.array([0.299, 0.587, 0.114])
H, W = 160, 200
BARS = [(40, 62), (112, 142)]  # [u0, u1) columns of the bars
SIDES = [u - 0.5 for a, b in BARS for u in (a, b)]  # boundary positions between pixels


def _bar_scene(seed=0):
    """Greenish textured background and brownish textured bars with the same luma everywhere."""
    rng = np.random.default_rng(seed)
    bg = np.array([80.0, 140.0, 60.0])
    bar = np.array([150.0, 0.0, 70.0])
    bar[1] = (LUMA @ bg - LUMA[0] * bar[0] - LUMA[2] * bar[2]) / LUMA[1]  # equal intensity
    assert abs(LUMA @ bar - LUMA @ bg) < 1e-9
    tex = cv2.GaussianBlur(rng.standard_normal((H, W)).astype(np.float32), (0, 0), 3.0)
    tex = 1.0 + 0.25 * tex / tex.std()  # multiplicative texture, same statistics in bars and background
    img = np.empty((H, W, 3))
    inside = np.zeros((H, W), bool)
    for a, b in BARS:
        inside[:, a:b] = True
    img[:] = bg
    img[inside] = bar
    img *= tex[..., None]
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return img, inside, tex


def _side_fraction(edges, side_u, tol=2.0, margin=12):
    rows = range(margin, H - margin)
    cols = np.arange(W)
    near = np.abs(cols - side_u) <= tol
    return float(np.mean([edges[v, near].any() for v in rows]))


@pytest.fixture(scope="module")
def bar_stages():
    img, inside, tex = _bar_scene()
    model = fit_color_model(pixels=img[inside].astype(float), n_components=1)
    return img, tex, compute_stages(img, model)


def test_intensity_is_equal_but_colour_differs(bar_stages):
    img, tex, st = bar_stages
    g = img.astype(float) @ LUMA
    a, b = BARS[0]
    base = g / tex  # the untextured intensity: the same in bars and background (up to rounding)
    assert np.ptp(base[tex > 0.5]) < 4.0, f"intensity differs by {np.ptp(base[tex > 0.5]):.2f} grey levels"
    # colour distance map: bars tree-coloured (dark), background far (bright)
    assert st.cdm[:, a + 5:b - 5].mean() < 0.3 < st.cdm[:, 5:a - 8].mean(), (
        st.cdm[:, a + 5:b - 5].mean(), st.cdm[:, 5:a - 8].mean())


@pytest.mark.parametrize("which", ["edgeflow_edges", "gabor_edges"])
def test_detectors_find_bar_sides_where_canny_does_not(bar_stages, which):
    img, _, st = bar_stages
    edges = getattr(st, which)
    canny = cv2.Canny(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), 20, 60) > 0
    assert canny.sum() > 0.02 * H * W, f"Canny must see the texture (found {canny.sum()} edge pixels)"
    controls = [20.0, 87.0, 176.0]  # columns away from any side: what chance alone gives
    ctrl_det = np.mean([_side_fraction(edges, c) for c in controls])
    ctrl_canny = np.mean([_side_fraction(canny, c) for c in controls])
    print(f"{which} control columns: detector {ctrl_det:.2f}, Canny {ctrl_canny:.2f}")
    assert ctrl_det <= 0.5, f"{which} is dense everywhere ({ctrl_det:.2f} at control columns)"
    for s in SIDES:
        f = _side_fraction(edges, s)
        fc = _side_fraction(canny, s)
        print(f"{which} side u={s}: detector {f:.2f}, intensity-only Canny {fc:.2f}")
        assert fc - ctrl_canny <= 0.25, "Canny should follow the sides no better than chance"
        assert f >= 0.9, f"{which} follows the side at u={s} over {f:.2f} of the rows; expected >= 0.9"
        assert fc <= 0.6, f"Canny unexpectedly follows the side at u={s} ({fc:.2f})"
        assert f - fc >= 0.4


def test_edgeflow_two_dimensional_propagation_agrees_on_bars():
    img, inside, _ = _bar_scene(1)
    model = fit_color_model(pixels=img[inside].astype(float), n_components=1)
    p2d = StageParams(edgeflow=EdgeFlowParams(propagation="2d"))
    st = compute_stages(img, model, p2d)
    assert st.flow_iterations < p2d.edgeflow.max_iterations, "2-D propagation did not converge"
    for s in SIDES:
        f = _side_fraction(st.edgeflow_edges, s)
        assert f >= 0.8, f"2-D edge flow follows the side at u={s} over {f:.2f} of the rows"


def test_rows_propagation_equals_iterated_rule_for_horizontal_flows():
    rng = np.random.default_rng(3)
    fx = rng.standard_normal((7, 40)).astype(np.float32)
    fx[rng.random(fx.shape) < 0.2] = 0.0
    f = fx.astype(np.complex64)
    it, n = propagate_flow(f, max_iterations=500)
    assert n < 500
    closed = propagate_rows(f)
    np.testing.assert_allclose(closed.real, it.real, atol=1e-5)
    np.testing.assert_allclose(closed.real.sum(axis=1), fx.sum(axis=1), rtol=1e-5)  # energy conserved


def test_flows_meet_at_a_step():
    # flows point right on the left of column 10 and left on its right: boundary at 9 or 10
    f = np.zeros((5, 20), np.complex64)
    f[:, 3:10] = 1.0
    f[:, 10:17] = -1.0
    fs = propagate_rows(f)
    assert fs.real[:, 9].min() == pytest.approx(7.0) and fs.real[:, 10].max() == pytest.approx(-7.0)
    b = flow_boundaries(fs)
    assert set(np.nonzero(b)[1]) <= {9, 10} and b.sum(axis=1).tolist() == [1] * 5  # one per row


def test_flow_field_picks_the_half_circle_of_largest_probability():
    k, h, w = 4, 1, 1
    p = np.full((2 * k, h, w), 0.5, np.float32)
    p[0], p[k] = 0.9, 0.1  # boundary to the right (theta = 0)
    e = np.zeros((k, h, w), np.float32)
    e[0] = 2.0  # vertical-edge energy only
    f = flow_field(p, e)
    assert f[0, 0].real == pytest.approx(2.0) and abs(f[0, 0].imag) < 1e-6
    p[0], p[k] = 0.1, 0.9  # boundary to the left
    assert flow_field(p, e)[0, 0].real == pytest.approx(-2.0)


def test_thin_reduces_a_thick_bar_to_one_pixel_width():
    m = np.zeros((30, 20), bool)
    m[3:27, 8:13] = True
    t = thin(m)
    widths = t[6:24].sum(axis=1)
    assert t.any() and widths.max() <= 2, widths
    line = np.zeros((30, 20), bool)
    line[3:27, 10] = True
    assert (thin(line) == line).all(), "a one-pixel line must survive thinning unchanged"


def test_gabor_vertical_edges_are_strict_row_maxima():
    g = np.zeros((3, 9), np.float32)
    g[:, :] = [0, 1, 3, 1, 0, 2, 2, 0, 5]
    e = gabor_vertical_edges(g)
    assert e[0].tolist() == [False, False, True, False, False, False, False, False, False]
    with pytest.raises(ValueError, match="single-channel"):
        gabor_vertical_edges(np.zeros((3, 4, 2)))


def test_flow_field_equals_brute_force_eq_2_23_2_24():
    rng = np.random.default_rng(1)
    k, h, w = 4, 6, 7
    p = rng.random((k, h, w)).astype(np.float32)
    p = np.concatenate([p, 1 - p])  # P(theta + pi) = 1 - P(theta)
    e = rng.random((k, h, w)).astype(np.float32)
    f = flow_field(p, e)
    for v in range(h):
        for u in range(w):
            sums = [sum(p[(i + j) % (2 * k), v, u] for j in range(k)) for i in range(2 * k)]  # Eq. 2.23
            i = int(np.argmax(sums))
            ref = sum(e[(i + j) % k, v, u] * np.exp(1j * np.pi * (i + j) / k) for j in range(k))  # Eq. 2.24
            assert abs(f[v, u] - ref) < 1e-5, (v, u, f[v, u], ref)


def test_edge_flow_in_row_blocks_equals_the_whole_image(bar_stages):
    from landmarks._edgeflow import edge_flow_join, edge_flow_part

    _, _, st = bar_stages
    P, E, p = st.edge_probability, st.gabor_fused, EdgeFlowParams()
    # the whole image, step by step (Eq. 2.23-2.24, propagation along rows, boundaries, thinning)
    f0 = flow_field(P, E)
    fs = propagate_rows(f0)
    edges = thin(flow_boundaries(fs, p.max_gap, p.min_strength, p.min_strength_ratio))
    assert edges.any()
    for cuts in ([0, H], [0, 64, H], [0, 37, 101, H]):
        parts = [edge_flow_part(P, E, p, (a, b)) for a, b in zip(cuts[:-1], cuts[1:])]
        out = edge_flow_join(parts, p)
        assert np.array_equal(out["flow"], f0) and np.array_equal(out["flow_stable"], fs), cuts
        assert np.array_equal(out["edges"], edges), (cuts, int((out["edges"] != edges).sum()))
    assert np.array_equal(st.edgeflow_edges, edges)  # compute_stages splits the rows over two threads
    with pytest.raises(ValueError, match="propagation='rows'"):
        edge_flow_part(P, E, EdgeFlowParams(propagation="2d"), (0, H))


def test_thinning_on_the_pixel_list_equals_the_image_passes():
    from landmarks._thinning import _LUT1, _LUT2

    lut1, lut2 = _LUT1.astype(np.uint8), _LUT2.astype(np.uint8)
    # correlation kernel giving the neighbour code: P2 (N) bit 0, P3 (NE) bit 1, ... P9 (NW) bit 7
    kernel = np.float32([[128, 1, 2], [64, 0, 4], [32, 16, 8]])

    def reference(mask):  # Zhang-Suen on the whole image: neighbour codes by one correlation per pass
        m = mask.astype(np.uint8)
        for _ in range(50):
            changed = False
            for lut in (lut1, lut2):
                code = cv2.filter2D(m, cv2.CV_8U, kernel, borderType=cv2.BORDER_CONSTANT)
                rem = cv2.LUT(code, lut) & m
                if rem.any():
                    m &= 1 - rem
                    changed = True
            if not changed:
                break
        return m.astype(bool)

    rng = np.random.default_rng(4)
    masks = [rng.random((40, 50)) < d for d in (0.05, 0.3, 0.6)] + [np.ones((12, 9), bool), np.zeros((5, 5), bool)]
    for m in masks:
        got, want = thin(m), reference(m)
        assert np.array_equal(got, want), (int(m.sum()), int((got != want).sum()))
