"""Base refinement (landmarks._base, not in the thesis): the "surround" rule against the "mean" rule,
on drawn images (thesis 2.7.5.4 puts the base at the contours' bottom ends)."""

from __future__ import annotations

import numpy as np
import pytest

from landmarks._base import BaseParams, extend_bases
from landmarks._symmetry import SymmetricPair

H, W = 220, 140
U0, U1 = 50, 80  # the bar's columns (inclusive)
BARK = np.array([0.45, 0.33, 0.22])  # brown bark
FOG = np.array([0.62, 0.66, 0.70])  # grey-blue background


def _vline(u, v0, v1):
    v = np.arange(v0, v1 + 1, dtype=float)
    return np.column_stack([np.full_like(v, u), v])


def _pair(v_end, border=0):
    """The bar's sides (just outside columns U0 and U1) from row 10 down to ``v_end``."""
    L, R = _vline(U0 - 0.5, 10, v_end), _vline(U1 + 0.5, 10, v_end)
    return SymmetricPair(L, R, 0, 1, 1.0, float(U1 - U0 + 1), ((U0 + U1) / 2, float(v_end)), ((U0 + U1) / 2, 10.0),
                         border=border)


def _maps(rgb, tree_mask):
    """Colour distance (low on tree-coloured pixels) and intensity maps of a drawn image."""
    cdm = np.where(tree_mask, 0.1, 0.9).astype(np.float32)
    inten = (rgb @ np.array([0.299, 0.587, 0.114])).astype(np.float32)
    return cdm, inten


def _textured(shape, colour, rng, sd=0.05):
    """A colour with grey texture noise (per-pixel intensity jitter, fixed seed)."""
    return np.clip(colour + rng.normal(0.0, sd, shape[:2])[..., None], 0.0, 1.0)


def _bar_on_litter(foot=150):
    """A textured bark bar (rows 10..foot) on fog, standing on litter of the bark's own colour and
    texture that fills every row below the foot (the forest case where the mean rule runs on)."""
    rng = np.random.default_rng(7)
    rgb = np.broadcast_to(FOG, (H, W, 3)).copy()
    rgb[10 : foot + 1, U0 : U1 + 1] = _textured((foot - 9, U1 - U0 + 1), BARK, rng)
    rgb[foot + 1 :] = _textured((H - foot - 1, W), BARK, rng)  # litter, same colour and texture
    tree = np.zeros((H, W), bool)
    tree[10 : foot + 1, U0 : U1 + 1] = True
    tree[foot + 1 :] = True  # the litter is tree-coloured too
    return rgb.astype(np.float32), tree


def test_surround_rule_stops_at_the_foot_where_litter_of_the_trunks_own_colour_begins():
    rgb, tree = _bar_on_litter(foot=150)
    cdm, inten = _maps(rgb, tree)
    t = _pair(125)  # the side contours stop 25 rows above the foot
    (e,) = extend_bases([t], cdm, inten, BaseParams(), image=rgb)
    assert abs(e.base[1] - 150) <= 2, f"surround rule: base row {e.base[1]}, expected 150 (the foot) within 2 px"
    assert abs(e.base[0] - 65) <= 1, f"base u {e.base[0]}, expected 65 within 1 px"
    # the mean rule: the litter has the bark's means and the texture beats min_contrast
    (m,) = extend_bases([t], cdm, inten, BaseParams(rule="mean", max_rows=3.0, max_rows_px=60), image=rgb)
    assert m.base[1] > 160, f"mean rule: expected the base to run on into the litter (row > 160), got {m.base[1]}"


def test_surround_rule_walks_past_a_change_of_the_bark_where_the_sides_stop_early():
    # the bark's lower 30 rows are mossy (darker, greener): the mean rule stops there, the bar
    # still differs from the fog beside it down to the foot, where bare ground of another colour begins
    rng = np.random.default_rng(3)
    foot = 150
    rgb = np.broadcast_to(FOG, (H, W, 3)).copy()
    rgb[10 : foot + 1, U0 : U1 + 1] = _textured((foot - 9, U1 - U0 + 1), BARK, rng, sd=0.02)
    rgb[121 : foot + 1, U0 : U1 + 1] = _textured((foot - 120, U1 - U0 + 1), np.array([0.25, 0.30, 0.15]), rng, sd=0.02)
    rgb[foot + 1 :] = _textured((H - foot - 1, W), np.array([0.55, 0.50, 0.40]), rng, sd=0.02)
    rgb = rgb.astype(np.float32)
    tree = np.zeros((H, W), bool)
    tree[10 : foot + 1, U0 : U1 + 1] = True
    cdm, inten = _maps(rgb, tree)
    t = _pair(100)
    (e,) = extend_bases([t], cdm, inten, BaseParams(), image=rgb)
    assert abs(e.base[1] - 150) <= 2, f"surround rule: base row {e.base[1]}, expected 150 (the foot) within 2 px"
    (m,) = extend_bases([t], cdm, inten, BaseParams(rule="mean"), image=rgb)
    assert abs(m.base[1] - 120) <= 2, f"mean rule: base row {m.base[1]}, expected 120 (where the bark changes) within 2 px"


def test_surround_guard_stops_at_a_shadow_that_differs_from_the_grass_beside_it():
    # park: the trunk's dark shadow lies below the foot; the lit grass beside it differs from it,
    # so the colour test alone walks into the shadow
    rng = np.random.default_rng(5)
    foot = 150
    grass, shadow = np.array([0.35, 0.55, 0.25]), np.array([0.10, 0.18, 0.08])
    rgb = np.broadcast_to(FOG, (H, W, 3)).copy()
    rgb[foot + 1 :] = _textured((H - foot - 1, W), grass, rng, sd=0.02)
    rgb[foot + 1 : foot + 30, U0 - 2 : U1 + 3] = _textured((29, U1 - U0 + 5), shadow, rng, sd=0.02)
    rgb[10 : foot + 1, U0 : U1 + 1] = _textured((foot - 9, U1 - U0 + 1), BARK, rng, sd=0.02)
    rgb = rgb.astype(np.float32)
    tree = np.zeros((H, W), bool)
    tree[10 : foot + 1, U0 : U1 + 1] = True
    tree[foot + 1 : foot + 30, U0 - 2 : U1 + 3] = True  # the shadow is dark enough to pass the colour check
    cdm, inten = _maps(rgb, tree)
    t = _pair(150)
    (e,) = extend_bases([t], cdm, inten, BaseParams(), image=rgb)
    assert e.base[1] == 150, f"with the guard (surround_mu 45): base row {e.base[1]}, expected 150 (unchanged)"
    (g,) = extend_bases([t], cdm, inten, BaseParams(surround_mu=0.0), image=rgb)
    assert g.base[1] >= 170, f"without the guard the base should walk into the shadow (row >= 170), got {g.base[1]}"


def test_surround_rule_uses_the_one_strip_of_a_trunk_cut_by_the_image_border():
    rgb, tree = _bar_on_litter(foot=150)
    rgb, tree = rgb[:, U0:].copy(), tree[:, U0:].copy()  # the bar's left side is the image's column 0
    cdm, inten = _maps(rgb, tree)
    w = U1 - U0 + 1
    L, R = _vline(0.0, 10, 125), _vline(w - 0.5, 10, 125)
    t = SymmetricPair(L, R, 0, 1, 1.0, float(w), (w / 2, 125.0), (w / 2, 10.0), border=-1)
    (e,) = extend_bases([t], cdm, inten, BaseParams(), image=rgb)
    assert abs(e.base[1] - 150) <= 2, f"border trunk: base row {e.base[1]}, expected 150 within 2 px"


def test_surround_rule_needs_the_image_and_its_params_are_checked():
    rgb, tree = _bar_on_litter()
    cdm, inten = _maps(rgb, tree)
    t = _pair(125)
    with pytest.raises(ValueError, match="image: BaseParams.rule 'surround' needs the RGB image"):
        extend_bases([t], cdm, inten, BaseParams())
    with pytest.raises(ValueError, match=r"image: expected an \(H, W, 3\) RGB image"):
        extend_bases([t], cdm, inten, BaseParams(), image=rgb[:, :, 0])
    (m,) = extend_bases([t], cdm, inten, BaseParams(rule="mean"))  # the mean rule needs no image
    assert m.base[1] > 125, f"mean rule without an image: expected an extension, got row {m.base[1]}"
    with pytest.raises(TypeError, match="params: expected a BaseParams"):
        extend_bases([t], cdm, inten, {"rule": "mean"})
    for kw, name in ((dict(rule="median"), "rule"), (dict(surround_th=-0.1), "surround_th"),
                     (dict(surround_width=0.0), "surround_width"), (dict(surround_mu=float("nan")), "surround_mu"),
                     (dict(surround_min_px=0), "surround_min_px"), (dict(surround_offset=-1), "surround_offset")):
        with pytest.raises(ValueError, match=f"BaseParams.{name}"):
            BaseParams(**kw)


def _bar_with_cast_shadow(foot=150, shadow_rows=8):
    """A textured bark bar on lit grass whose own hard shadow lies below its foot, as wide as the bar
    (a camera facing the sun): the shadow is ground, darker than the grass beside it, not bark-coloured."""
    rng = np.random.default_rng(11)
    grass, shadow = np.array([0.30, 0.42, 0.18]), np.array([0.12, 0.17, 0.08])
    rgb = np.broadcast_to(FOG, (H, W, 3)).copy()
    rgb[foot + 1 :] = _textured((H - foot - 1, W), grass, rng, sd=0.02)
    rgb[foot + 1 : foot + 1 + shadow_rows, U0 : U1 + 1] = _textured((shadow_rows, U1 - U0 + 1), shadow, rng, sd=0.02)
    rgb[10 : foot + 1, U0 : U1 + 1] = _textured((foot - 9, U1 - U0 + 1), BARK, rng, sd=0.02)
    tree = np.zeros((H, W), bool)
    tree[10 : foot + 1, U0 : U1 + 1] = True
    return rgb.astype(np.float32), tree


LOOP_BASE = BaseParams(rule="mean", max_rows=3.0, max_rows_px=60)  # the closed loop's rule, without the foot search


def test_foot_search_puts_the_base_at_the_foot_where_the_sides_ran_down_the_trunks_shadow():
    rgb, tree = _bar_with_cast_shadow(foot=150, shadow_rows=8)
    cdm, inten = _maps(rgb, tree)
    t = _pair(157)  # the sides follow the shadow's edges 7 rows past the foot
    (e,) = extend_bases([t], cdm, inten, BaseParams(**{**LOOP_BASE.__dict__, "foot_search": 1.0}), image=rgb)
    assert abs(e.base[1] - 150) <= 1, f"foot search: base row {e.base[1]}, expected 150 (the foot) within 1 px"
    assert abs(e.base[0] - 65) <= 1, f"base u {e.base[0]}, expected 65 within 1 px"
    assert e.left[-1, 1] <= 151 and e.right[-1, 1] <= 151, (
        f"the sides should be cut at the foot, got bottom rows {e.left[-1, 1]}, {e.right[-1, 1]}")
    (m,) = extend_bases([t], cdm, inten, LOOP_BASE, image=rgb)
    assert m.base[1] >= 157, f"without the foot search the base should stay on the shadow (row >= 157), got {m.base[1]}"


def test_foot_search_leaves_bark_alone_and_its_params_are_checked():
    # no shadow: the sides stop 4 rows above the foot on bark; the search finds nothing and the
    # extension runs to the foot as it does without it
    rgb, tree = _bar_with_cast_shadow(foot=150, shadow_rows=0)
    cdm, inten = _maps(rgb, tree)
    t = _pair(146)
    (e,) = extend_bases([t], cdm, inten, BaseParams(**{**LOOP_BASE.__dict__, "foot_search": 1.0}), image=rgb)
    (m,) = extend_bases([t], cdm, inten, LOOP_BASE, image=rgb)
    assert abs(e.base[1] - 150) <= 1, f"foot search on bark: base row {e.base[1]}, expected 150 within 1 px"
    assert e.base[1] == m.base[1], f"foot search changed a base on bark: {e.base[1]} against {m.base[1]}"
    for kw, name in ((dict(foot_search=-1.0), "foot_search"), (dict(foot_rise=float("nan")), "foot_rise"),
                     (dict(foot_search_px=0), "foot_search_px"), (dict(foot_run=0), "foot_run")):
        with pytest.raises(ValueError, match=f"BaseParams.{name}"):
            BaseParams(**kw)


LITTER = np.array([0.55, 0.36, 0.16])  # orange leaf litter, about as bright as grey bark
GREY_BARK = np.array([0.40, 0.40, 0.40])


def _bar_beside_a_nearer_trunk(foot=150, near_foot=175, tree_litter=True):
    """Grey bark (columns U0..U1, rows 10..foot) on litter, with a nearer brown trunk touching its right side
    whose foot lies lower (rows 10..near_foot): the right side contour runs on down the nearer trunk's edge.
    With ``tree_litter`` the litter is tree-coloured in the colour distance map, as bark is."""
    rng = np.random.default_rng(5)
    rgb = np.broadcast_to(FOG, (H, W, 3)).copy()
    rgb[foot + 1 :] = _textured((H - foot - 1, W), LITTER, rng, sd=0.02)
    rgb[10 : near_foot + 1, U1 + 1 : U1 + 31] = _textured((near_foot - 9, 30), BARK, rng, sd=0.02)
    rgb[10 : foot + 1, U0 : U1 + 1] = _textured((foot - 9, U1 - U0 + 1), GREY_BARK, rng, sd=0.02)
    tree = np.zeros((H, W), bool)
    tree[10:, U0:] = True  # bark and litter alike tree-coloured: the colour distance tells nothing
    if not tree_litter:
        tree[foot + 1 :] = False
    return rgb.astype(np.float32), tree


LOOP_GROUND = BaseParams(**{**LOOP_BASE.__dict__, "ground_cut": 3.0})  # the dense stand's base stage


def test_ground_cut_puts_the_base_at_the_foot_where_a_side_ran_down_a_nearer_trunk():
    rgb, tree = _bar_beside_a_nearer_trunk(foot=150, near_foot=175)
    cdm, inten = _maps(rgb, tree)
    t = _pair(175)  # both sides reach row 175, the nearer trunk's foot, 25 rows past this one's
    (m,) = extend_bases([t], cdm, inten, LOOP_BASE, image=rgb)
    assert m.base[1] >= 175, f"without the ground cut the base should stay at row >= 175, got {m.base[1]}"
    (e,) = extend_bases([t], cdm, inten, LOOP_GROUND, image=rgb)
    assert abs(e.base[1] - 150) <= 1, f"ground cut: base row {e.base[1]}, expected 150 (the foot) within 1 px"
    assert abs(e.base[0] - 65) <= 1, f"base u {e.base[0]}, expected 65 within 1 px"
    assert e.left[-1, 1] <= 151 and e.right[-1, 1] <= 151, (
        f"the sides should be cut at the foot, got bottom rows {e.left[-1, 1]}, {e.right[-1, 1]}")


def test_ground_cut_leaves_a_foot_in_its_tuft_and_its_params_are_checked():
    # the foot's lowest 6 rows hidden in a green tuft wider than the trunk: unlike the bark, but unlike the
    # litter beside it too, so it is not ground and the base stays at the foot
    rgb, tree = _bar_beside_a_nearer_trunk(foot=150, near_foot=150, tree_litter=False)
    rng = np.random.default_rng(9)
    rgb[145:151, U0 - 4 : U1 + 5] = _textured((6, U1 - U0 + 9), np.array([0.25, 0.45, 0.15]), rng, sd=0.02)
    cdm, inten = _maps(rgb, tree)
    t = _pair(150)
    (e,) = extend_bases([t], cdm, inten, LOOP_GROUND, image=rgb)
    (m,) = extend_bases([t], cdm, inten, LOOP_BASE, image=rgb)
    assert e.base[1] == m.base[1] and abs(e.base[1] - 150) <= 1, (
        f"ground cut moved a base at its tufted foot: {e.base[1]} against {m.base[1]} without it, expected 150")
    with pytest.raises(ValueError, match="ground_cut"):
        extend_bases([t], cdm, inten, LOOP_GROUND)  # needs the image
    for kw, name in ((dict(ground_cut=-1.0), "ground_cut"), (dict(ground_cut_rgb=float("nan")), "ground_cut_rgb"),
                     (dict(ground_cut_strip=-0.1), "ground_cut_strip"), (dict(ground_cut_px=0), "ground_cut_px"),
                     (dict(ground_cut_run=0), "ground_cut_run")):
        with pytest.raises(ValueError, match=f"BaseParams.{name}"):
            BaseParams(**kw)
