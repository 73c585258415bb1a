"""Coarse levels of the detector (landmarks._pyramid, not in the thesis): the pixel budget, the merge of
levels, and a wide drawn trunk with bark texture found whole, as one trunk."""

from __future__ import annotations

import numpy as np
import pytest

from landmarks._detector import DetectorParams, Trunk, run_detector
from landmarks._pyramid import PyramidParams, coarse_widths, merge_levels


def _trunk(u, w, v0, v1):
    side = lambda x: np.column_stack([np.full(v1 - v0 + 1, x, float), np.arange(v0, v1 + 1, dtype=float)])  # noqa: E731
    return Trunk((u, v1), (u, v0), side(u - w / 2), side(u + w / 2), w, 1.0)


def test_the_coarse_level_runs_only_within_the_pixel_budget():
    p = PyramidParams()
    assert coarse_widths((480, 640), p) == [], "a 640 x 480 frame must keep one level"
    assert coarse_widths((416, 416), p) == [208, 104], coarse_widths((416, 416), p)
    assert coarse_widths((416, 416), PyramidParams(levels=(0.5,))) == [208]
    assert coarse_widths((416, 416), PyramidParams(levels=())) == []
    with pytest.raises(ValueError, match="levels"):
        PyramidParams(levels=(1.5,))


def test_a_coarse_trunk_replaces_the_fine_pieces_it_covers_and_keeps_the_others():
    fine = [_trunk(100, 12, 50, 120), _trunk(135, 10, 60, 150), _trunk(300, 20, 40, 200)]
    coarse = [_trunk(120, 60, 40, 200)]
    out = merge_levels(fine, coarse)
    bases = [t.base[0] for t in out]
    assert bases == [120, 300], f"bases {bases}: expected the coarse trunk at 120 and the far one at 300"


def _wide_bar_image(seed=1, jag=1.5):
    """416 x 416: a 110 px wide bark bar (rows 60..380) with gnarled sides (a random walk of +-10 px)
    and four dark vertical furrows inside (strong parallel edges of one polarity), on soil."""
    rng = np.random.default_rng(seed)
    H = W = 416
    img = np.empty((H, W, 3))
    img[:] = (0.62, 0.55, 0.45)
    img[:200] = (0.35, 0.55, 0.25)  # foliage above the ground line
    img += rng.normal(0, 0.03, (H, W))[..., None]
    walks = [np.cumsum(rng.normal(0, jag, 321)) for _ in range(2)]
    off_l, off_r = (np.clip(w - w.mean(), -10, 10) for w in walks)
    for k, v in enumerate(range(60, 381)):
        a, b = int(150 + off_l[k]), int(260 + off_r[k])
        row = np.array([0.40, 0.30, 0.22]) + rng.normal(0, 0.02, (b - a, 1))
        for x in (22, 47, 70, 91):
            if x + 3 < b - a:
                row[x:x + 3] *= 0.5
        img[v, a:b] = row
    return np.clip(img, 0, 1).astype(np.float32)


def _on_bar(trunks):
    return [t for t in trunks if 150 - 20 <= t.base[0] <= 260 + 20]


def test_a_wide_gnarled_bar_with_inner_furrows_is_one_trunk_as_wide_as_the_bar():
    img = _wide_bar_image()
    single = _on_bar(run_detector(img, params=DetectorParams(pyramid=PyramidParams(levels=()))).trunks)
    assert single == [], f"precondition: one level should not pair the gnarled sides, got {[t.base for t in single]}"
    wide = _on_bar(run_detector(img, params=DetectorParams()).trunks)
    assert len(wide) == 1, f"{len(wide)} trunks on the bar (bases {[t.base for t in wide]}, widths " \
                           f"{[round(t.width) for t in wide]}), expected one"
    assert abs(wide[0].width - 110) < 25, f"width {wide[0].width:.0f} px, expected about 110"
    assert abs(wide[0].base[1] - 380) < 20, f"base row {wide[0].base[1]:.0f}, expected about 380 (the foot)"
