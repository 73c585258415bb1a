"""The gradient shape of a chosen trunk's window (landmarks._verify_shape, an attribute group of the
learned verification, not in the thesis), on drawn bars: the sides' edges fill the side cells' vertical
orientation, the window follows a slanted trunk, and the descriptor does not change with the bar's size."""

from __future__ import annotations

import numpy as np
import pytest

from landmarks._symmetry import SymmetricPair
from landmarks._verify_shape import SHAPE_FEATURES, shape_features


def _pair(left, right, v0, v1):
    v = np.arange(v0, v1 + 1, dtype=float)
    lc = np.column_stack([np.interp(v, [v0, v1], left), v])
    rc = np.column_stack([np.interp(v, [v0, v1], right), v])
    width = float(np.mean(right) - np.mean(left))
    base = (0.5 * (left[1] + right[1]), float(v1))
    top = (0.5 * (left[0] + right[0]), float(v0))
    return SymmetricPair(lc, rc, 0, 1, 2.0, width, base, top)


def _bar(H, W, left, right, v0, v1):
    """A dark bar between the (possibly slanted) columns left -> right, rows v0..v1, on a light ground."""
    img = np.full((H, W), 0.7, np.float32)
    vv, uu = np.mgrid[0:H, 0:W].astype(float)
    t = (vv - v0) / (v1 - v0)
    ul = left[0] + t * (left[1] - left[0])
    ur = right[0] + t * (right[1] - right[0])
    img[(vv >= v0) & (vv <= v1) & (uu >= ul) & (uu <= ur)] = 0.2
    return img


def _cells(x):
    """(rows, columns, bins) view of one descriptor's histogram part."""
    return np.asarray(x[:-1]).reshape(5, 5, 4)


def test_the_sides_of_a_bar_fill_the_side_cells_vertical_bin_and_its_foot_the_horizontal_bin():
    img = _bar(240, 160, (60, 60), (89, 89), 40, 180)
    x = shape_features([_pair((60, 60), (89, 89), 40, 180)], img)[0]
    assert x.shape == (len(SHAPE_FEATURES),), f"got {x.shape}, expected ({len(SHAPE_FEATURES)},)"
    c = _cells(x)
    for col in (1, 3):  # the side cells of the three bands along the trunk
        got = c[1:4, col, 0]
        assert np.all(got > 0.15), f"side column {col}: vertical bin {got}, expected > 0.15 in every band"
        other = c[2, col, 1:].sum()  # the middle band, away from the corners
        assert other < 0.02 * got[1], f"side column {col}, middle band: other bins {c[2, col, 1:]}, vertical {got[1]:.3f}"
    for col in (0, 4):  # outside: flat
        assert c[:, col].sum() < 1e-6, f"column {col} should hold no gradient, got {c[:, col].sum():.3g}"
    assert c[2, 2].sum() < 1e-6, f"the interior's middle band should hold no gradient, got {c[2, 2]}"
    foot = c[3:, 2, 2].sum()  # the bar's bottom edge: horizontal, in the centre column at the base
    assert foot > 0.1 and c[3:, 2, [0, 1, 3]].sum() < 0.02, f"foot: horizontal bin {foot:.3f}, others {c[3:, 2]}"


def test_the_window_follows_a_slanted_trunk():
    img = _bar(240, 200, (60, 100), (89, 129), 40, 180)
    slanted = _cells(shape_features([_pair((60, 100), (89, 129), 40, 180)], img)[0])
    side = slanted[2, [1, 3]].sum()  # the middle band, away from the top and the foot
    assert side > 0.95 * slanted[2].sum(), f"side cells hold {side:.3f} of {slanted[2].sum():.3f} of the band's gradient"
    upright = _cells(shape_features([_pair((80, 80), (109, 109), 40, 180)], img)[0])
    # an upright window on the slanted bar puts the upper band's edges outside and in the centre instead
    assert upright[1, [0, 2]].sum() > 2 * upright[1, [1, 3]].sum(), f"upright window, upper band: {upright[1]}"


def test_the_descriptor_does_not_change_with_the_bar_size():
    small = shape_features([_pair((60, 60), (89, 89), 40, 180)], _bar(240, 160, (60, 60), (89, 89), 40, 180))[0]
    large = shape_features([_pair((120, 120), (179, 179), 80, 360)], _bar(480, 320, (120, 120), (179, 179), 80, 360))[0]
    err = np.abs(small[:-1] - large[:-1]).max()
    assert err < 0.05, f"largest difference of the histograms between sizes {err:.3f}, expected < 0.05"


def test_no_pairs_and_bad_input():
    assert shape_features([], np.zeros((10, 10), np.float32)).shape == (0, len(SHAPE_FEATURES))
    with pytest.raises(ValueError, match="intensity"):
        shape_features([_pair((2, 2), (5, 5), 1, 8)], np.zeros((10, 10, 3), np.float32))
