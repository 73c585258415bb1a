"""The base's sides widened to the edges of the region of the trunk's interior colour (landmarks._base_widen)."""

import numpy as np
import pytest

from landmarks._base import BaseParams
from landmarks._base_widen import widen_bases
from landmarks._symmetry import SymmetricPair


def _bar_image(lo=50, hi=110, H=120, W=160, seed=0):
    """Grass-green background with a uniform brown bar over columns lo..hi-1, light noise."""
    rng = np.random.default_rng(seed)
    img = np.zeros((H, W, 3)) + np.array([0.3, 0.6, 0.3])
    img[:, lo:hi] = [0.45, 0.3, 0.2]
    return np.clip(img + rng.normal(0.0, 0.02, img.shape), 0.0, 1.0)


def _pair(ul, ur, v0=20, v1=99):
    rows = np.arange(v0, v1 + 1, dtype=float)
    L = np.column_stack([np.full(rows.size, float(ul)), rows])
    R = np.column_stack([np.full(rows.size, float(ur)), rows])
    return SymmetricPair(left=L, right=R, left_id=0, right_id=1, strength=1.0, width=float(ur - ul),
                         base=((ul + ur) / 2, float(v1)), top=((ul + ur) / 2, float(v0)))


def test_narrow_pair_inside_a_wide_bar_gets_the_bar_centre():
    out = widen_bases([_pair(60, 70)], _bar_image(), BaseParams(widen=5.0))[0]
    assert abs(out.base[0] - 79.5) < 1.5, f"base u {out.base[0]}, expected the bar's centre 79.5"
    assert abs(out.width - 59.0) < 2.5, f"width {out.width}, expected the bar's width 59"
    assert out.base[1] == 99.0


def test_pair_on_the_bar_edges_keeps_its_base():
    t = _pair(50, 109)
    out = widen_bases([t], _bar_image(), BaseParams(widen=2.0))[0]
    assert abs(out.base[0] - t.base[0]) < 1.0, f"base u {out.base[0]}, expected {t.base[0]}"
    assert abs(out.width - t.width) < 2.0, f"width {out.width}, expected {t.width}"


def test_widen_is_checked():
    with pytest.raises(ValueError, match="widen"):
        BaseParams(widen=-1.0)
