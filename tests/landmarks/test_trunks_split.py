"""Splitting a chosen trunk that spans two touching trunks (landmarks._trunks.split_trunks;
not in the thesis: SplitParams(enabled=False) is the thesis's trunk choice of 2.7.5.4)."""

from __future__ import annotations

import numpy as np
import pytest

from landmarks._regional import edge_classification_mask
from landmarks._symmetry import SymmetricPair
from landmarks._trunks import ChoiceParams, SplitParams, interior_line, split_trunks

H, W = 320, 200
V0, V1 = 20, 299  # rows of the bars
A, M, B = 60.0, 82.0, 106.0  # left side, boundary between the bars, right side (u of the boundaries)


def vline(u: float, v0: int = V0, v1: int = V1) -> np.ndarray:
    v = np.arange(v0, v1 + 1, dtype=np.float64)
    return np.column_stack([np.full(v.size, u), v])


def two_bars(right_cdm: float = 0.3):
    """Maps of two touching bars: cdm 0.1 (left) / ``right_cdm`` (right) on background 0.8, intensity
    0.5 / 0.3 on 0.8; the edge map has both outer sides in full and the boundary between the bars in
    runs of 40 rows with gaps of 20 (the broken contour the grouping does not keep)."""
    cdm = np.full((H, W), 0.8, np.float32)
    inten = np.full((H, W), 0.8, np.float32)
    cdm[V0:V1 + 1, int(A):int(M)] = 0.1
    cdm[V0:V1 + 1, int(M):int(B)] = right_cdm
    inten[V0:V1 + 1, int(A):int(M)] = 0.5
    inten[V0:V1 + 1, int(M):int(B)] = 0.3
    edges = np.zeros((H, W), np.uint8)
    edges[V0:V1 + 1, int(A)] = 1
    edges[V0:V1 + 1, int(B)] = 1
    for v in range(V0, V1 + 1, 60):
        edges[v:min(v + 40, V1 + 1), int(M)] = 1
    return cdm, inten, edges


def wide_pair() -> SymmetricPair:
    return SymmetricPair(vline(A), vline(B), 0, 1, 50.0, B - A, ((A + B) / 2, float(V1)), ((A + B) / 2, float(V0)))


def split(edges, cdm, inten, params=None):
    return split_trunks([wide_pair()], edges, cdm, params or SplitParams(), edge_classification_mask(inten),
                        edge_classification_mask(cdm))


def test_two_touching_bars_give_two_trunks():
    cdm, inten, edges = two_bars()
    line = interior_line(wide_pair(), edges)
    assert line is not None and abs(line[2] - 0.72) < 0.03, f"line fraction {line and line[2]}, expected 0.72"
    assert np.all(np.abs(line[1] - M) <= 1.0), f"line u {line[1].min():.1f}..{line[1].max():.1f}, expected {M}"
    out = split(edges, cdm, inten)
    assert len(out) == 2, f"expected two trunks, got {len(out)}: {[t.base for t in out]}"
    for t, (lo, hi) in zip(out, ((A, M), (M, B))):
        exp = ((lo + hi) / 2, float(V1))
        assert np.hypot(t.base[0] - exp[0], t.base[1] - exp[1]) <= 1.5, f"base {t.base}, expected {exp} within 1.5 px"
        assert abs(t.width - (hi - lo)) <= 1.5, f"width {t.width:.1f}, expected {hi - lo} within 1.5 px"
    assert out[0].left_id == 0 and out[0].right_id == -1 and out[1].left_id == -1 and out[1].right_id == 1


def test_no_split_is_the_thesis():
    cdm, inten, edges = two_bars()
    out = split(edges, cdm, inten, SplitParams(enabled=False))
    assert len(out) == 1 and out[0].width == B - A, f"enabled=False must keep the pair, got {len(out)} trunks"
    assert ChoiceParams().split == SplitParams(), "ChoiceParams carries the split parameters"


def test_a_boundary_on_too_few_rows_or_texture_does_not_split():
    cdm, inten, edges = two_bars()
    # the boundary on 0.25 of the rows: below min_fraction 0.3
    edges[:, int(M)] = 0
    for v in range(V0, V1 + 1, 80):
        edges[v:v + 20, int(M)] = 1
    assert len(split(edges, cdm, inten)) == 1
    # bark texture: edge pixels on every other row along the line (fraction 0.5) but runs of one row
    edges[:, int(M)] = 0
    edges[V0:V1 + 1:2, int(M)] = 1
    line = interior_line(wide_pair(), edges)
    assert line[2] >= 0.45 and line[3] < 0.1, f"fraction {line[2]:.2f}, longest run {line[3]:.3f}"
    assert len(split(edges, cdm, inten)) == 1, "short runs (texture) must not split"
    assert len(split(edges, cdm, inten, SplitParams(min_run=0.0))) == 2, "without min_run it would split"


def test_a_short_region_does_not_split():
    # the same two bars cut to 60 rows (0.19 of the 320 rows, below min_height 0.22): a piece of
    # bark with a crack, not two touching trunks; the boundary is on 40 of the 60 rows
    cdm, inten, edges = two_bars()
    v0, v1 = 200, 259
    short = SymmetricPair(vline(A, v0, v1), vline(B, v0, v1), 0, 1, 10.0, B - A, ((A + B) / 2, float(v1)),
                          ((A + B) / 2, float(v0)))
    line = interior_line(short, edges)
    assert line is not None and line[2] >= 0.6, f"line fraction {line and line[2]}, expected >= 0.6"
    mi, mc = edge_classification_mask(inten), edge_classification_mask(cdm)
    out = split_trunks([short], edges, cdm, SplitParams(), mi, mc)
    assert len(out) == 1, f"a region on {(v1 - v0 + 1) / H:.3f} of the rows was split into {len(out)}"
    out = split_trunks([short], edges, cdm, SplitParams(min_height=0.18), mi, mc)
    assert len(out) == 2, f"with min_height 0.18 it must split, got {len(out)} trunks"


def test_a_part_that_is_background_does_not_split():
    # the right "bar" has the background's colour distance: the right part fails the colour check
    cdm, inten, edges = two_bars(right_cdm=0.8)
    assert len(split(edges, cdm, inten)) == 1
    assert len(split(edges, cdm, inten, SplitParams(verify=False))) == 2


def test_narrow_trunks_and_border_trunks_are_kept():
    cdm, inten, edges = two_bars()
    narrow = SymmetricPair(vline(A), vline(A + 8), 0, 1, 1.0, 8.0, (A + 4, float(V1)), (A + 4, float(V0)))
    assert interior_line(narrow, edges) is None  # narrower than 2 min_width + 1
    border = SymmetricPair(vline(A), vline(B), 0, 1, 50.0, B - A, ((A + B) / 2, float(V1)),
                           ((A + B) / 2, float(V0)), border=1)
    out = split_trunks([border, narrow], edges, cdm, SplitParams(), edge_classification_mask(inten),
                       edge_classification_mask(cdm))
    assert len(out) == 2 and {t.width for t in out} == {8.0, B - A}


@pytest.mark.parametrize("kw", [dict(min_fraction=1.5), dict(min_run=-0.1), dict(min_height=1.2), dict(min_width=-1.0), dict(tol=float("nan"))])
def test_split_params_are_checked(kw):
    with pytest.raises(ValueError, match="SplitParams." + next(iter(kw))):
        SplitParams(**kw)


def test_bad_arguments_raise():
    cdm, inten, edges = two_bars()
    with pytest.raises(TypeError, match="ChoiceParams.split"):
        ChoiceParams(split=0.3)
    with pytest.raises(TypeError, match="SplitParams.methods"):
        SplitParams(methods=["edgeflow"])
    with pytest.raises(ValueError, match="SplitParams.max_shift"):
        SplitParams(max_shift=2.5)
    with pytest.raises(TypeError, match="params"):
        split_trunks([wide_pair()], edges, cdm, params=ChoiceParams())
    with pytest.raises(ValueError, match="cdm"):
        split_trunks([wide_pair()], edges, None)
    with pytest.raises(ValueError, match="edges"):
        interior_line(wide_pair(), edges[..., None])
