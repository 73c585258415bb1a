"""Grouping rules of thesis section 2.7 on hand-built contours and synthetic maps."""

from __future__ import annotations

import numpy as np
import pytest

from landmarks._continuity import ContinuityParams, _candidate_geometry, group_continuity
from landmarks._linking import LinkingParams, end_direction, link_edges
from landmarks._proximity import group_proximity, proximity_distance
from landmarks._pruning import PruningParams, prune_contours
from landmarks._pair_measures import ExtendedTable, contour_features, pair_measures
from landmarks._symmetry import SymmetricPair, SymmetryParams, group_symmetry
from landmarks._trunks import ChoiceParams, choose_trunks


def vline(u, v0, v1):
    v = np.arange(v0, v1 + 1, dtype=float)
    return np.column_stack([np.full_like(v, u), v])


def join(a, b, p=None):
    """(C, angle tests passed) of the join from the bottom of a to the top of b (table 2.1)."""
    ii, jj, C, angles_ok = _candidate_geometry([a, b], p or ContinuityParams(), [0, 1], {})
    k = [q for q in range(ii.size) if (ii[q], jj[q]) == (0, 1)]
    assert len(k) == 1, f"the join 0 -> 1 should pass the gap tests, candidates {list(zip(ii, jj))}"
    return float(C[k[0]]), bool(angles_ok[k[0]])


def measures(s1, s2, p=None):
    """pair_measures of the single pair (s1 left, s2 right): (passes, dict of floats)."""
    cs = [s1, s2]
    ok, m = pair_measures(cs, np.array([0]), np.array([1]), contour_features(cs), ExtendedTable(cs),
                          p or SymmetryParams())
    return bool(ok[0]), {k: v[0].item() for k, v in m.items()}


def seg(p, q, step=1.0):
    p, q = np.asarray(p, float), np.asarray(q, float)
    n = int(np.ceil(np.hypot(*(q - p)) / step))
    t = np.linspace(0, 1, n + 1)[:, None]
    return p + t * (q - p)


# ------------------------------------------------------------------ linking (2.7.1)


def test_linking_keeps_longest_branches_at_a_junction_and_drops_short_contours():
    e = np.zeros((120, 60), bool)
    e[10:110, 30] = True  # long vertical edge
    for k in range(1, 8):  # short spur from the middle, 7 px
        e[60 - k, 30 + k] = True
    e[5:10, 5] = True  # 5 px fragment: shorter than min_length
    cs = link_edges(e, LinkingParams(min_length=10))
    assert len(cs) == 1, f"expected one contour, got {len(cs)}"
    c = cs[0]
    assert c.shape[0] >= 99, f"main chain has {c.shape[0]} px, expected >= 99"
    assert np.all(np.diff(c[:, 1]) >= 0), "contour not ordered top to bottom"
    # the spur is pruned; only the junction pixel where it met the chain may remain
    assert np.count_nonzero(c[:, 0] != 30) <= 1, f"the spur was not pruned: {c[c[:, 0] != 30]}"


def test_linking_bridges_short_vertical_gaps_only_when_asked():
    e = np.zeros((120, 60), bool)
    for v0 in range(10, 110, 8):  # a dashed side: 6 px dashes, 2 px gaps
        e[v0 : v0 + 6, 30] = True
    e[10:110:12, 10] = True  # isolated dots 12 px apart stay dots
    assert link_edges(e, LinkingParams(min_length=10, bridge_gap=0)) == [], "dashes are shorter than 10 px"
    cs = link_edges(e, LinkingParams(min_length=10, bridge_gap=2))
    assert len(cs) == 1, f"expected the dashes joined into one contour, got {len(cs)}"
    assert cs[0].shape[0] >= 95 and np.all(cs[0][:, 0] == 30), (cs[0].shape, np.unique(cs[0][:, 0]))
    with pytest.raises(ValueError, match="bridge_gap"):
        LinkingParams(bridge_gap=-1)


def test_linking_keeps_the_pieces_of_a_broken_side_by_default():
    e = np.zeros((120, 60), bool)
    for v0 in range(10, 110, 12):  # a side broken by leaves: 7 px pieces, 5 px gaps (wider than the bridge)
        e[v0 : v0 + 7, 30] = True
    e[20, 10] = e[21, 11] = e[22, 12] = True  # a 3 px fleck
    cs = link_edges(e)
    assert len(cs) == 9, f"expected the 9 pieces of the side kept at the default length, got {len(cs)}"
    assert all(np.all(c[:, 0] == 30) for c in cs), "a fleck shorter than the default length was kept"
    assert link_edges(e, LinkingParams(min_length=10)) == [], "pieces of 7 px are shorter than 10 px"


def test_linking_rejects_bad_input():
    with pytest.raises(ValueError, match="2-D"):
        link_edges(np.zeros((3, 3, 3), bool))
    with pytest.raises(ValueError, match="min_length"):
        LinkingParams(min_length=0)


# ------------------------------------------------------------------ continuity (2.7.2)


def test_collinear_segments_with_10px_gap_are_joined():
    a = vline(40, 10, 60)
    b = vline(40, 71, 120)  # gap of 11 rows -> l = 11 px (10 missing pixels)
    C, angles_ok = join(a, b)
    # Eq. 2.25 by hand: l = 11, all angles 0: exp(0) * min(50, 49) / 11
    assert abs(C - 49 / 11) < 1e-9 and angles_ok, (C, 49 / 11, angles_ok)
    out = group_continuity([a, b], params=ContinuityParams(verify=False))
    assert len(out) == 1, f"expected the two segments joined, got {len(out)} contours"
    assert out[0][0, 1] == 10 and out[0][-1, 1] == 120
    assert out[0].shape[0] == 111, "gap pixels were not interpolated"


def test_cocircular_segments_are_not_joined():
    # two chords tangent to a circle: each turns by 22 deg, the connection line is half way
    alpha = np.deg2rad(22)
    a = seg((50, 10), (50, 60))
    d2 = np.array([np.sin(2 * alpha), np.cos(2 * alpha)])  # direction turned by 2 alpha
    start = a[-1] + 10 * np.array([np.sin(alpha), np.cos(alpha)])
    b = seg(start, start + 50 * d2)
    # co-circular: theta_sd and theta_ds have the same sign, theta_cl = 2 alpha > cl_th = pi/6 (but
    # each of them below theta_th = pi/4)
    assert not join(a, b)[1], "the co-circular join must fail the angle tests of table 2.1"
    assert join(a, b, ContinuityParams(cl_th=2 * alpha + 0.05))[1], "theta_cl should be 2 alpha"
    assert not join(a, b, ContinuityParams(cl_th=2 * alpha - 0.05))[1], "theta_cl should be 2 alpha"
    out = group_continuity([a, b], params=ContinuityParams(verify=False))
    assert len(out) == 2, "co-circular contours must not be joined"
    # a laterally offset but parallel pair (theta_sd = -theta_ds) is co-linear and joins
    c = vline(56, 71, 120)
    assert join(a, c, ContinuityParams(cl_th=1e-6))[1], "an offset parallel join has theta_cl = 0"
    assert len(group_continuity([a, c], params=ContinuityParams(verify=False))) == 1


def test_continuity_verification_rejects_a_join_across_different_colours():
    H, W = 140, 100
    cdm = np.full((H, W), 0.8, np.float32)
    cdm[:65, :40] = 0.1  # upper segment: dark (tree) on its left
    cdm[65:, 40:] = 0.1  # lower segment: dark on its right
    a, b = vline(40, 10, 60), vline(40, 71, 120)
    mi = np.zeros((H, W), np.int8)
    out = group_continuity([a, b], cdm=cdm, mask_intensity=mi, mask_cdm=mi)
    assert len(out) == 2, "a join between contours with swapped side colours must be rejected"
    cdm2 = np.full((H, W), 0.8, np.float32)
    cdm2[:, :40] = 0.1
    mp = np.zeros((H, W), np.int8)
    mp[:, 40] = 1  # both contours positive in both masks -> table 2.2 accept
    out2 = group_continuity([a, b], cdm=cdm2, mask_intensity=mp, mask_cdm=mp)
    assert len(out2) == 1, "consistent sides and polarities: the join must be accepted"


def test_end_direction_of_a_slanted_line():
    c = seg((10, 0), (30, 100))
    d = end_direction(c, "bottom")
    exp = np.array([20, 100]) / np.hypot(20, 100)
    assert np.allclose(d, exp, atol=1e-3), (d, exp)


# ------------------------------------------------------------------ pruning (2.7.3)


def test_gabor_pruning_drops_weak_contours():
    E = np.zeros((100, 100))
    E[:, 10] = 1.0
    E[:, 50] = 0.1
    cs = [vline(10, 0, 99), vline(50, 0, 99)]
    out = prune_contours(cs, E, PruningParams(ratio=0.25))
    assert len(out) == 1 and out[0][0, 0] == 10
    with pytest.raises(ValueError, match="ratio"):
        PruningParams(ratio=1.5)


# ------------------------------------------------------------------ proximity (2.7.4)


def test_proximity_distances_and_grouping_of_bark_edges():
    a = vline(40, 10, 110)
    b = vline(46, 30, 90)  # bark texture edge 6 px inside, parallel
    assert abs(proximity_distance(a, b) - 6) < 1e-9
    far = vline(80, 30, 90)
    assert proximity_distance(a, far) == 40
    cdm = np.full((130, 120), 0.8, np.float32)
    cdm[:, 41:] = 0.1  # a strong edge at u = 40 (tree on the right); b lies inside the tree
    m = np.zeros(cdm.shape, np.int8)
    m[:, 40] = 1
    m[:, 46] = 1
    out = group_proximity([a, b, far], cdm, m, m)
    assert len(out) == 2, f"expected b merged into a, got {len(out)} contours"
    us = sorted(float(c[:, 0].mean()) for c in out)
    assert us[0] == 40 and us[1] == 80


# ------------------------------------------------------------------ symmetry (2.7.5)


def test_eq_2_27_on_a_hand_computed_pair():
    s1 = vline(10, 0, 100)
    s2 = vline(30, 10, 100)
    ok, m = measures(s1, s2)
    # by hand: L_s from v = 5 (top joining line at u = 20) to v = 100 -> 95; delta_d = 20;
    # AR = 4.75; delta_l = 10/100; delta_or = min(90/100, 90/90) = 0.9; all angles 0; delta_al = 0
    # S = 2*4.75 - 20*0.1 + 0.9*95 - 20 = 73.0
    assert abs(m["L_s"] - 95) < 1e-6, m["L_s"]
    assert abs(m["d_d"] - 20) < 1e-6, m["d_d"]
    assert abs(m["d_or"] - 0.9) < 1e-6, m["d_or"]
    assert abs(m["S"] - 73.0) < 1e-6, (m["S"], 73.0)
    assert ok and not m["separated"] and m["junction_L"], m


def _trunk_maps(H=160, W=120, u0=40, u1=70, tree=0.1, bg=0.8):
    cdm = np.full((H, W), bg, np.float32)
    cdm[:, u0 + 1 : u1] = tree
    mc = np.zeros((H, W), np.int8)
    mc[:, u0] = -1  # map falls to the right at the left side
    mc[:, u1] = 1
    return cdm, mc


def test_symmetry_pairs_a_tree_coloured_region_and_rejects_a_failed_colour_check():
    s1, s2 = vline(40, 20, 140), vline(70, 25, 140)
    cdm, mc = _trunk_maps()
    pairs = group_symmetry([s1, s2], cdm, mc, mc)
    assert len(pairs) == 1, f"expected one symmetric pair, got {len(pairs)}"
    t = pairs[0]
    assert t.base == (55.0, 140.0), t.base
    assert abs(t.width - 30) < 1e-6
    # same geometry on a region that is only 70 % tree-coloured: rejected by the thesis's 80 % check
    cdm2 = cdm.copy()
    cdm2[20:56, :] = 0.8  # top 30 % of the rows not tree-coloured
    assert group_symmetry([s1, s2], cdm2, mc, mc, SymmetryParams(color_fraction=0.8)) == []
    assert len(group_symmetry([s1, s2], cdm2, mc, mc, SymmetryParams(color_fraction=0.65))) == 1
    # ... and 60 % by the default fraction (0.7)
    cdm3 = cdm.copy()
    cdm3[20:68, :] = 0.8  # top 40 % of the rows not tree-coloured
    assert group_symmetry([s1, s2], cdm3, mc, mc) == []
    # wrong colour polarity (left side positive) with an indeterminate intensity mask:
    # table 2.5 rejects, table 2.7 (unknown, reject) -> reject
    zero = np.zeros_like(mc)
    assert group_symmetry([s1, s2], cdm, zero, -mc) == []
    # ... while the right colour polarity with an indeterminate intensity mask is accepted
    assert len(group_symmetry([s1, s2], cdm, zero, mc)) == 1
    # without colour (Asmar), the geometric pair is kept
    asm = SymmetryParams(use_color=False, use_masks=False)
    assert len(group_symmetry([s1, s2], None, None, None, asm)) == 1


def test_symmetry_geometric_constraints():
    cdm, mc = _trunk_maps()
    # too close (width 5 px < 6 px)
    assert group_symmetry([vline(40, 20, 140), vline(45, 20, 140)], None, None, None,
                          SymmetryParams(use_color=False, use_masks=False)) == []
    # separated along the axis
    assert group_symmetry([vline(40, 0, 50), vline(70, 90, 150)], None, None, None,
                          SymmetryParams(use_color=False, use_masks=False)) == []
    # opening angle above pi/8
    a = seg((40, 20), (40, 140))
    b = seg((70, 20), (70 + 120 * np.tan(0.5), 140))
    assert measures(a, b)[1]["theta_oa"] > np.pi / 8
    assert group_symmetry([a, b], None, None, None, SymmetryParams(use_color=False, use_masks=False)) == []


# ------------------------------------------------------------------ trunk choice (2.7.5.4)


def _pair(u0, u1, v0, v1, ids, S=10.0):
    L, R = vline(u0, v0, v1), vline(u1, v0, v1)
    return SymmetricPair(L, R, ids[0], ids[1], S, float(u1 - u0), ((u0 + u1) / 2, v1), ((u0 + u1) / 2, v0))


def test_enclosed_trunk_is_dropped():
    big = _pair(20, 60, 10, 150, (0, 1))
    inner = _pair(30, 45, 40, 120, (2, 3))
    other = _pair(90, 110, 20, 150, (4, 5))
    out = choose_trunks([inner, big, other], ChoiceParams())
    assert len(out) == 2, [t.base for t in out]
    assert out[0].left_id == 0 and out[1].left_id == 4


def test_short_and_high_trunks_are_dropped_by_base_and_length_rules():
    big = _pair(20, 60, 10, 200, (0, 1))
    high_short = _pair(100, 110, 10, 80, (2, 3))  # base above, length 70 < 95
    tiny = _pair(150, 160, 170, 200, (4, 5))  # length 30 < 0.25 * 190
    out = choose_trunks([big, high_short, tiny], ChoiceParams(apply_base_rule=True, min_length_ratio=0.25))
    assert [t.left_id for t in out] == [0]
    # the base rule is off by default (see ChoiceParams): only the length ratio applies
    out = choose_trunks([big, high_short, tiny], ChoiceParams(min_length_ratio=0.25))
    assert [t.left_id for t in out] == [0, 2]
    # default ratio 0.1: 30 px > 19 px, the tiny trunk stays
    assert [t.left_id for t in choose_trunks([big, high_short, tiny])] == [0, 2, 4]


def test_base_is_taken_from_the_extended_contours_when_one_side_stops_early():
    s1, s2 = vline(40, 20, 140), vline(70, 20, 100)  # right side lost below v = 100
    cdm, mc = _trunk_maps()
    (t,) = group_symmetry([s1, s2], cdm, mc, mc)
    assert t.base == (55.0, 140.0), t.base
    (r,) = group_symmetry([s1, s2], cdm, mc, mc, SymmetryParams(base_from_extended=False))
    assert r.base == (55.0, 120.0), r.base  # the raw midpoint, 20 px too high


# ------------------------------------------------------------------ batch geometry, contour-end trimming


def test_pair_measures_of_a_pair_do_not_depend_on_the_other_pairs_and_ok_is_constraints_1_to_7():
    rng = np.random.default_rng(3)
    cs = []
    for _ in range(12):  # quasi-vertical, slightly curved contours of various lengths and slants
        u0, v0 = rng.uniform(50, 550), rng.integers(10, 200)
        n = int(rng.integers(25, 250))
        v = np.arange(v0, v0 + n, dtype=float)
        u = np.round(u0 + rng.uniform(-0.25, 0.25) * (v - v0) + 3 * np.sin((v - v0) / 40.0))
        cs.append(np.column_stack([u, v]))
    ii, jj = np.nonzero(np.triu(np.ones((12, 12), bool), 1))
    p = SymmetryParams()
    ok, mb = pair_measures(cs, ii, jj, contour_features(cs), ExtendedTable(cs), p)
    for q, (i, j) in enumerate(zip(ii, jj)):
        passes, m = measures(cs[i], cs[j])
        for k in ("theta_oa", "Ss", "proj1", "proj2", "L_s", "d_d", "AR", "d_e", "d_sk", "d_al", "S"):
            assert mb[k][q] == pytest.approx(m[k], rel=1e-9, abs=1e-9), f"pair {i, j} {k}: all pairs {mb[k][q]} vs alone {m[k]}"
        want = (not m["separated"] and m["junction_L"] and m["theta_oa"] < p.max_opening
                and m["Ss"] > p.min_axis_segment and m["d_d"] > p.min_distance
                and max(m["l1"], m["l2"]) > p.min_longer and min(m["l1"], m["l2"]) >= p.min_length_ratio * max(m["l1"], m["l2"])
                and min(m["proj1"], m["proj2"]) >= p.min_projection and m["AR"] > p.min_aspect)
        assert bool(ok[q]) == passes == want, f"pair {i, j}: ok {ok[q]}, alone {passes}, constraints 1-7 {want}"
    assert ok.any() and not ok.all(), f"the random pairs should include passing and failing ones: {ok.sum()} of {ok.size}"


def _trim_map(noise_rows=(), leak=0.0):
    """A dark bar (value 0.3) on a background of 0.95 ending at row 119; optional noisy rows below."""
    m = np.full((200, 100), 0.95)
    m[20:120, 40:60] = 0.3
    for r in noise_rows:
        m[r, 40:50] = 0.85  # a patch of darker ground right of the contour at u = 39 only
    if leak:
        m[120:123, 40:60] = 0.95 - leak  # smoothing leak just below the bar
    return m


def test_trimming_removes_an_isolated_noisy_run_past_the_end():
    from landmarks._pruning import trim_contour_ends

    c = vline(39, 20, 160)  # the left side of the bar, run on 40 rows past its end
    m = _trim_map(noise_rows=range(130, 134))
    plain = trim_contour_ends([c], [m], threshold=0.04)[0]
    assert plain[-1, 1] == 133, f"without min_piece the noisy rows 130-133 are kept: end {plain[-1, 1]}, expected 133"
    t = trim_contour_ends([c], [m], threshold=0.04, min_piece=8)[0]
    assert t[0, 1] == 20 and t[-1, 1] == 119, f"trimmed to rows {t[0, 1]}..{t[-1, 1]}, expected 20..119"


def test_trimming_relative_threshold_removes_a_smoothing_leak():
    from landmarks._pruning import trim_contour_ends

    c = vline(39, 20, 160)
    m = _trim_map(leak=0.08)
    plain = trim_contour_ends([c], [m], threshold=0.04)[0]
    assert plain[-1, 1] == 122, f"absolute threshold alone keeps the 3 leak rows: end {plain[-1, 1]}, expected 122"
    t = trim_contour_ends([c], [m], threshold=0.04, relative=0.15)[0]
    assert t[-1, 1] == 119, f"with relative = 0.15 of the median contrast (0.65): end {t[-1, 1]}, expected 119"


def test_a_pair_enclosing_another_boundary_is_rejected_so_a_thin_trunk_with_a_broken_side_survives():
    # trunk A: left side full height, right side broken (upper half only); trunk B 20 px to the right
    cs = [vline(100, 0, 200), vline(110, 0, 100), vline(130, 0, 200), vline(140, 0, 200)]
    geo = dict(use_color=False, use_masks=False, side_roles=False)  # the thesis's per-contour selection
    literal = {(q.left_id, q.right_id) for q in group_symmetry(cs, params=SymmetryParams(max_interior=1.0, **geo))}
    assert (0, 1) not in literal and (2, 3) in literal, (
        f"thesis rule: A's left side prefers the long pair spanning both trunks, so A is lost; got {literal}")
    pairs = {(q.left_id, q.right_id) for q in group_symmetry(cs, params=SymmetryParams(**geo))}
    assert pairs == {(0, 1), (2, 3)}, f"with max_interior 0.5 expected A (0, 1) and B (2, 3), got {pairs}"


def test_two_touching_trunks_sharing_a_side_contour_are_both_kept_with_side_roles():
    # trunk A between u = 100 (rows 0-150) and 112, trunk B between 112 and 126 (rows 0-200): the
    # contour at 112 is A's right side and B's left side; B's pair is the stronger (Eq. 2.27)
    cs = [vline(100, 0, 150), vline(112, 0, 200), vline(126, 0, 200)]
    geo = dict(use_color=False, use_masks=False)

    def trunks(side_roles):
        pairs = group_symmetry(cs, params=SymmetryParams(side_roles=side_roles, **geo))
        chosen = choose_trunks(pairs, ChoiceParams(side_roles=side_roles))
        return {(q.left_id, q.right_id) for q in pairs}, {(q.left_id, q.right_id) for q in chosen}

    pairs, chosen = trunks(False)
    assert pairs == {(1, 2)} and chosen == {(1, 2)}, (
        f"thesis: one maximum per contour, so A (0, 1) is not within 1/10 of contour 1's best; got pairs "
        f"{pairs}, trunks {chosen}")
    pairs, chosen = trunks(True)
    assert pairs == {(0, 1), (1, 2)} and chosen == {(0, 1), (1, 2)}, (
        f"side roles: contour 1's best as a right side is A, as a left side B; expected both trunks, got pairs "
        f"{pairs}, trunks {chosen}")
    pairs = group_symmetry(cs, params=SymmetryParams(side_roles=True, **geo))
    only_sym = {(q.left_id, q.right_id) for q in choose_trunks(pairs, ChoiceParams(side_roles=False))}
    assert len(only_sym) == 1, f"heuristic 3 on any common contour rejects the smaller again, got {only_sym}"


def test_proximity_does_not_merge_the_two_sides_of_a_narrow_trunk():
    from landmarks._proximity import ProximityParams

    left, right = vline(40, 10, 110), vline(50, 10, 110)  # the sides of a 10 px wide trunk
    cdm = np.full((130, 120), 0.8, np.float32)
    cdm[:, 41:] = 0.1  # tree-coloured right of the left side: the right side (a faint intensity edge
    # against a tree-coloured background) is weak in the colour distance map (test 1)
    m = np.zeros(cdm.shape, np.int8)
    m[:, 40] = -1  # the map decreases to the right at the left side ...
    m[:, 50] = 1  # ... and increases at the right side: opposite polarities in both masks
    literal = group_proximity([left, right], cdm, m, m, ProximityParams(table="literal"))
    assert len(literal) == 1, f"printed table 2.4 accepts (reject, reject): expected the sides merged, got {len(literal)}"
    text = group_proximity([left, right], cdm, m, m)
    assert len(text) == 2, f"text reading of table 2.4: expected both sides kept, got {len(text)} contour(s)"


# ------------------------------------------------------------------ border trunks, overlap


def test_a_trunk_cut_by_the_image_border_is_paired_with_the_border_column():
    # a tree-coloured trunk over columns 0..24 whose left side is outside the image: its only
    # contour is the right side at u = 25 (colour polarity +1: the map increases to the right)
    H, W = 160, 120
    cdm = np.full((H, W), 0.8, np.float32)
    cdm[:, :25] = 0.1
    mc = np.zeros((H, W), np.int8)
    mc[:, 25] = 1
    right = vline(25, 20, 140)
    pairs = group_symmetry([right], cdm, mc, mc)
    assert len(pairs) == 1, f"expected one border pair, got {len(pairs)}"
    t = pairs[0]
    assert t.border == -1 and np.all(t.left[:, 0] == 0), (t.border, t.left[:3])
    assert abs(t.base[0] - 12.5) < 1e-9 and t.base[1] == 140.0, (t.base, (12.5, 140.0))
    assert abs(t.width - 25) < 1e-6, (t.width, 25)
    # the thesis has no border side: nothing without it
    assert group_symmetry([right], cdm, mc, mc, SymmetryParams(border_sides=False)) == []
    # a region between the contour and the border that is not tree-coloured: no trunk
    cdm_bg = np.full((H, W), 0.8, np.float32)
    assert group_symmetry([right], cdm_bg, mc, mc) == []
    # the wrong colour polarity for a right side (a left side of a trunk further right): no border pair
    assert group_symmetry([right], cdm, mc, -mc) == []
    # mirrored at the right border: the contour is the left side, polarity -1
    cdm_r, mc_r = cdm[:, ::-1].copy(), np.zeros((H, W), np.int8)
    mc_r[:, W - 1 - 25] = -1
    (tr,) = group_symmetry([vline(W - 1 - 25, 20, 140)], cdm_r, mc_r, mc_r)
    assert tr.border == 1 and np.all(tr.right[:, 0] == W - 1), (tr.border, tr.right[:3])


def test_a_trunk_of_two_real_sides_wins_over_a_border_trunk_and_border_pieces_on_its_line_go():
    real = _pair(10, 30, 100, 200, (0, 1))
    wide_border = SymmetricPair(vline(0, 20, 200), vline(30, 20, 200), 10, 1, 50.0, 30.0, (15.0, 200.0),
                                (15.0, 20.0), -1)  # larger, shares the region of the real trunk
    out = choose_trunks([wide_border, real])
    assert [t.left_id for t in out] == [0], [(t.left_id, t.border) for t in out]
    # a border piece above the real trunk on its continuation (rows 20..90) is dropped, not kept as a
    # second trunk
    piece = SymmetricPair(vline(0, 20, 90), vline(30, 20, 90), 11, 12, 50.0, 30.0, (15.0, 90.0), (15.0, 20.0), -1)
    out = choose_trunks([piece, real])
    assert [t.left_id for t in out] == [0], [(t.left_id, t.border) for t in out]
    # with the thesis's pairs only (border 0 everywhere) the larger region would win
    same = SymmetricPair(vline(0, 20, 200), vline(30, 20, 200), 10, 1, 50.0, 30.0, (15.0, 200.0), (15.0, 20.0))
    assert [t.left_id for t in choose_trunks([same, real])] == [10]


def test_two_trunks_crossing_over_a_few_rows_are_both_kept_unless_min_overlap_is_zero():
    a = _pair(20, 50, 10, 200, (0, 1))
    # b's left side slants into a's region (right side u = 50) over its top 25 of 151 common rows
    bl = seg((48, 50), (60, 200))
    b = SymmetricPair(bl, seg((70, 50), (72, 200)), 2, 3, 5.0, 17.0, (66.0, 200.0), (59.0, 50.0))
    out = choose_trunks([a, b])
    assert sorted(t.left_id for t in out) == [0, 2], [t.left_id for t in out]
    # the thesis's heuristic 2 (any shared row): the smaller is rejected
    out0 = choose_trunks([a, b], ChoiceParams(min_overlap=0.0))
    assert [t.left_id for t in out0] == [0], [t.left_id for t in out0]
    with pytest.raises(ValueError, match="min_overlap"):
        ChoiceParams(min_overlap=1.5)
