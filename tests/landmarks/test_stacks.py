"""Trunks from stacked pairs of short side pieces (landmarks._stacks, not in the thesis): a bar whose sides
are drawn in broken, staggered pieces is found as one trunk; pieces scattered over tree-coloured ground
are not; the step adds nothing where the trunk choice already has a trunk."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from landmarks._detector import DetectorParams, run_detector
from landmarks._stacks import StackParams, add_stacked, piece_votes, stack_votes, stacked_pairs
from landmarks._symmetry import SymmetricPair

H, W = 200, 160
SYMMETRY_LONGER = 30.0  # SymmetryParams().min_longer, pixels


def _side(u: float, v0: int, v1: int) -> np.ndarray:
    rows = np.arange(v0, v1 + 1, dtype=np.float64)
    return np.column_stack([np.full(rows.size, float(u)), rows])


def _maps(regions):
    """Colour distance map (0 inside the regions, 1 elsewhere) and the edge masks of a dark region on
    light ground: -1 on each region's left edge column, +1 on its right one (the map and the intensity
    both fall into the region from the left and rise out of it to the right)."""
    cdm = np.ones((H, W), np.float32)
    mask = np.zeros((H, W), np.int8)
    for u0, u1, v0, v1 in regions:
        cdm[v0:v1 + 1, u0:u1 + 1] = 0.0
        mask[v0:v1 + 1, u0] = -1
        mask[v0:v1 + 1, u1] = 1
    return cdm, mask


def _broken_bar():
    """A bar 24 px wide over rows 30..170 whose sides are pieces of 14 rows with gaps of 6, each pair of
    pieces shifted sideways by 0 / 3 / 6 / 3 px (a gnarled trunk): no side reaches 30 px."""
    regions, pieces = [], []
    for k, v0 in enumerate(range(30, 170, 20)):
        v1 = v0 + 13
        u0 = 60 + (0, 3, 6, 3)[k % 4]
        regions.append((u0, u0 + 24, v0, v1))
        pieces += [_side(u0, v0, v1), _side(u0 + 24, v0, v1)]
    return regions, pieces


def test_a_bar_whose_sides_are_broken_pieces_is_found_as_one_trunk():
    regions, pieces = _broken_bar()
    cdm, mask = _maps(regions)
    assert max(p[-1, 1] - p[0, 1] for p in pieces) < SYMMETRY_LONGER, "the drawn pieces must be shorter than 30 px"
    votes = piece_votes(pieces, cdm, mask, mask)
    assert votes["i"].size == 7, f"{votes['i'].size} votes: expected one per drawn pair of pieces"
    out = stacked_pairs(pieces, pieces, cdm, mask, mask)
    assert len(out) == 1, f"{len(out)} stacked trunks: expected 1"
    t = out[0]
    assert abs(t.width - 24.0) <= 2.0, f"width {t.width:.1f} px, expected 24 +- 2"
    assert abs(t.base[1] - 163.0) <= 1.0 and abs(t.top[1] - 30.0) <= 1.0, \
        f"rows {t.top[1]}..{t.base[1]}, expected 30..163"
    assert 60.0 <= t.base[0] <= 90.0, f"base u {t.base[0]:.1f}: expected on the bar (60..90)"
    assert t.left_id <= -2 and t.right_id <= -2, (t.left_id, t.right_id)


def test_one_or_two_piece_pairs_are_no_trunk():
    regions, pieces = _broken_bar()
    cdm, mask = _maps(regions[:2])
    out = stacked_pairs(pieces[:4], pieces[:4], cdm, mask, mask)
    assert out == [], f"{len(out)} stacked trunks from two piece pairs (34 rows of 24 px): expected none"


def test_pieces_scattered_over_tree_coloured_ground_give_no_trunk():
    rng = np.random.default_rng(3)
    cdm = np.zeros((H, W), np.float32)  # every pixel tree-coloured: only the geometry can refuse
    mask = np.zeros((H, W), np.int8)
    pieces = []
    for _ in range(60):
        u, v0, n = int(rng.integers(5, W - 5)), int(rng.integers(0, H - 16)), int(rng.integers(6, 15))
        sign = int(rng.choice([-1, 1]))
        mask[v0:v0 + n + 1, u] = sign
        pieces.append(_side(u, v0, v0 + n))
    votes = piece_votes(pieces, cdm, mask, mask)
    assert votes["i"].size >= 20, f"{votes['i'].size} votes: the scattered pieces should make many chance pairs"
    out = stacked_pairs(pieces, pieces, cdm, mask, mask)
    assert out == [], f"{len(out)} stacked trunks from scattered pieces: expected none"


def test_pieces_around_non_tree_colours_or_without_colour_edges_vote_for_nothing():
    regions, pieces = _broken_bar()
    cdm, mask = _maps(regions)
    assert piece_votes(pieces, np.ones_like(cdm), mask, mask)["i"].size == 0, "background between the pieces"
    # tables 2.5-2.7: a side whose colour polarity is indeterminate rejects the pair
    assert piece_votes(pieces, cdm, mask, np.zeros_like(mask))["i"].size == 0, "no colour edge at the sides"


def test_votes_stack_only_when_their_sides_line_up():
    base = {"i": np.array([0, 2, 4]), "j": np.array([1, 3, 5]), "r0": np.array([0, 20, 40]),
            "r1": np.array([14, 34, 54]), "v": np.array([7.0, 27.0, 47.0]), "c": np.array([50.0, 51.0, 50.0]),
            "w": np.array([20.0, 21.0, 20.0]), "s": np.zeros(3)}
    p = StackParams(min_votes=3)
    assert [g.tolist() for g in stack_votes(base, p)] == [[0, 1, 2]]
    shifted = dict(base, c=np.array([50.0, 60.0, 50.0]))  # the middle pair 10 px aside
    assert stack_votes(shifted, p) == [], "a pair whose sides lie 10 px off must not join"
    wider = dict(base, w=np.array([20.0, 32.0, 20.0]))
    assert stack_votes(wider, p) == [], "a pair 60 % wider must not join"
    far = dict(base, r0=np.array([0, 40, 80]), r1=np.array([14, 54, 94]), v=np.array([7.0, 47.0, 87.0]))
    assert stack_votes(far, p) == [], "gaps of 25 rows between 14-row pairs must not be bridged"


def test_a_stacked_trunk_is_added_only_where_no_chosen_trunk_is():
    regions, pieces = _broken_bar()
    cdm, mask = _maps(regions)
    stacked = stacked_pairs(pieces, pieces, cdm, mask, mask)
    chosen = [SymmetricPair(_side(62, 30, 170), _side(88, 30, 170), 0, 1, 10.0, 26.0, (75.0, 170.0), (75.0, 30.0))]
    assert add_stacked(chosen, stacked) == chosen, "the stack lies on a chosen trunk: nothing to add"
    far = [SymmetricPair(_side(120, 30, 170), _side(140, 30, 170), 0, 1, 10.0, 20.0, (130.0, 170.0), (130.0, 30.0))]
    out = add_stacked(far, stacked)
    assert len(out) == 2 and out[0] is stacked[0], f"{len(out)} trunks: expected the stack beside the chosen one"


def test_the_detector_keeps_one_trunk_on_a_whole_bar():
    img = np.empty((H, W, 3), np.float32)
    img[:] = (0.62, 0.55, 0.45)
    img += np.random.default_rng(0).normal(0, 0.02, (H, W, 1)).astype(np.float32)
    img[30:171, 60:85] = (0.40, 0.30, 0.22)
    img = np.clip(img, 0, 1)
    p = DetectorParams()
    on = run_detector(img, params=p).trunks
    off = run_detector(img, params=replace(p, stacks=StackParams(enabled=False))).trunks
    assert len(on) == len(off) == 1, f"{len(on)} trunks with the stacks, {len(off)} without: expected 1 and 1"
    assert on[0].base == off[0].base, (on[0].base, off[0].base)


def test_bad_stack_parameters_are_refused():
    with pytest.raises(ValueError, match="min_cover"):
        StackParams(min_cover=1.5)
    with pytest.raises(ValueError, match="min_votes"):
        StackParams(min_votes=0)
    with pytest.raises(ValueError, match="side_tol"):
        StackParams(side_tol=-1.0)
    with pytest.raises(ValueError, match="cdm"):
        stacked_pairs([], [], None, None, None)


def test_the_thesis_preset_and_the_loop_have_no_stacked_trunks():
    from trunkslam._loop_params import LoopParams, loop_detector_params

    assert DetectorParams.thesis().stacks.enabled is False
    assert loop_detector_params().stacks.enabled is False
    assert LoopParams.dense_stand().detector_params.stacks.enabled is False
