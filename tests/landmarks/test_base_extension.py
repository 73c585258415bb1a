"""Base refinement on drawn bars (landmarks._base, not in the thesis): the extension to the foot, its stops and its parameters."""

from __future__ import annotations

import numpy as np
import pytest

from landmarks._symmetry import SymmetricPair


def vline(u, v0, v1):
    v = np.arange(v0, v1 + 1, dtype=float)
    return np.column_stack([np.full_like(v, u), v])


# ------------------------------------------------------------------ base refinement (not in the thesis)


def _bar_maps(foot=150, occluder=None):
    """Colour distance and intensity maps of a dark bar at u 40..70 from v 10 to ``foot`` on a
    light background; ``occluder`` = (v0, v1) rows where a bush of another colour covers the bar."""
    H, W = 200, 120
    cdm = np.full((H, W), 0.9, np.float32)
    inten = np.full((H, W), 0.7, np.float32)
    cdm[10 : foot + 1, 40:71] = 0.1
    inten[10 : foot + 1, 40:71] = 0.3
    if occluder is not None:
        cdm[occluder[0] : occluder[1], 30:81] = 0.8
        inten[occluder[0] : occluder[1], 30:81] = 0.5
    return cdm, inten


def test_base_refinement_follows_the_trunk_down_to_its_foot_and_stops_at_an_occluder():
    from landmarks._base import BaseParams, extend_bases

    # the side contours stop 25 rows above the foot (v = 150), as where the foot has no edge
    L, R = vline(39.5, 10, 125), vline(70.5, 10, 125)
    t = SymmetricPair(L, R, 0, 1, 1.0, 31.0, (55.0, 125.0), (55.0, 10.0))
    cdm, inten = _bar_maps()
    (e,) = extend_bases([t], cdm, inten, BaseParams(rule="mean"))
    assert abs(e.base[1] - 150) <= 1 and abs(e.base[0] - 55) <= 1, f"base {e.base}, expected (55, 150) within 1 px"
    assert e.left[-1, 1] == e.base[1] and e.right[-1, 1] == e.base[1], (
        f"sides end at {e.left[-1, 1]}, {e.right[-1, 1]}, expected the base row {e.base[1]}")
    # a bush covering rows 130-160: the base stops at its top (no trunk colour below)
    cdm, inten = _bar_maps(occluder=(130, 161))
    (e,) = extend_bases([t], cdm, inten, BaseParams(rule="mean"))
    assert abs(e.base[1] - 129) <= 1, f"base row {e.base[1]}, expected 129 (top of the occluder) within 1 px"
    # extend=False is the thesis's base: unchanged
    (e,) = extend_bases([t], cdm, inten, BaseParams(extend=False))
    assert e is t, "extend=False must return the trunk unchanged"


def test_base_params_are_checked():
    from landmarks._base import BaseParams

    with pytest.raises(ValueError, match="BaseParams.mu_th"):
        BaseParams(mu_th=0.0)
    with pytest.raises(ValueError, match="BaseParams.stop_run"):
        BaseParams(stop_run=0)
    with pytest.raises(ValueError, match="BaseParams.color_fraction"):
        BaseParams(color_fraction=1.5)
    with pytest.raises(ValueError, match="BaseParams.retract"):
        BaseParams(retract=float("nan"))
    with pytest.raises(ValueError, match="BaseParams.min_contrast"):
        BaseParams(min_contrast=-0.1)


def test_detector_params_check_the_base_and_background_fields():
    from landmarks._detector import DetectorParams

    with pytest.raises(TypeError, match="DetectorParams.base: expected a BaseParams, got NoneType"):
        DetectorParams(base=None)
    with pytest.raises(TypeError, match="DetectorParams.background_model: expected None or a ColorModel"):
        DetectorParams(background_model="sky.json")
    with pytest.raises(ValueError, match="DetectorParams.background_margin"):
        DetectorParams(background_margin=float("nan"))


def test_base_refinement_stops_where_the_trunk_no_longer_stands_out_from_its_surroundings():
    from landmarks._base import BaseParams, extend_bases

    L, R = vline(39.5, 10, 125), vline(70.5, 10, 125)
    t = SymmetricPair(L, R, 0, 1, 1.0, 31.0, (55.0, 125.0), (55.0, 10.0))
    cdm, inten = _bar_maps(foot=150)
    cdm[151:, :] = 0.1  # below the foot: litter of the trunk's own appearance, as wide as the image
    inten[151:, :] = 0.3
    cdm[141:151, :] = 0.1  # the foot's last 10 rows have no contrast either
    inten[141:151, :] = 0.3
    (e,) = extend_bases([t], cdm, inten, BaseParams(rule="mean"))
    assert abs(e.base[1] - 140) <= 1, f"base row {e.base[1]}, expected 140 (last row that stands out) within 1 px"
    (e,) = extend_bases([t], cdm, inten, BaseParams(rule="mean", min_contrast=0.0))
    assert e.base[1] > 160, f"without the contrast test the base should run into the litter, got row {e.base[1]}"


def test_base_retraction_moves_a_base_that_ran_past_the_foot_back_up_only_when_asked():
    from landmarks._base import BaseParams, extend_bases

    # the sides run on 8 rows past the foot (v = 150) into dark ground of another colour
    L, R = vline(39.5, 10, 158), vline(70.5, 10, 158)
    t = SymmetricPair(L, R, 0, 1, 1.0, 31.0, (55.0, 158.0), (55.0, 10.0))
    cdm, inten = _bar_maps(foot=150)
    cdm[151:, :] = 0.6
    inten[151:, :] = 0.2
    (e,) = extend_bases([t], cdm, inten, BaseParams(rule="mean"))
    assert e.base[1] == 158.0, f"retract = 0 (default) must keep the base at row 158, got {e.base[1]}"
    (e,) = extend_bases([t], cdm, inten, BaseParams(rule="mean", retract=0.5))
    assert abs(e.base[1] - 150) <= 1, f"base row {e.base[1]}, expected 150 (the foot) within 1 px"
    assert e.left[-1, 1] <= 151 and e.right[-1, 1] <= 151, f"sides end at {e.left[-1, 1]}, {e.right[-1, 1]}"
