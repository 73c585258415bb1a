"""The batch forms of the grouping stages (thesis 2.7) equal their per-item definitions."""

from __future__ import annotations

import numpy as np
import pytest

from landmarks._continuity import ContinuityParams
from landmarks._linking import LinkingParams, end_direction, link_edges
from landmarks._proximity import proximity_distance
from landmarks._symmetry import SymmetricPair


def vline(u, v0, v1):
    v = np.arange(v0, v1 + 1, dtype=float)
    return np.column_stack([np.full_like(v, u), v])


def seg(p, q, step=1.0):
    p, q = np.asarray(p, float), np.asarray(q, float)
    n = int(np.ceil(np.hypot(*(q - p)) / step))
    t = np.linspace(0, 1, n + 1)[:, None]
    return p + t * (q - p)


# ------------------------------------------------------------------ batch forms (speed, same results)


def _random_contours(rng, n, H, W, jitter=0.7):
    cs = []
    for _ in range(n):
        m = int(rng.integers(1, 40))
        v = rng.uniform(-5, H - 5) + np.arange(m)
        u = rng.uniform(-5, W + 5) + np.cumsum(rng.normal(0, jitter, m))
        cs.append(np.column_stack([u, v]))
    return cs


def _band_reference(c, side, occupied, shape, cdm):
    """Mean and std (x 255) and size of a contour's band by part 1's suitable_band and band_statistics."""
    from landmarks._regional import band_statistics, suitable_band

    b = suitable_band(np.round(c).astype(np.int64), side, shape, 1, 3, occupied)
    st = band_statistics(b, cdm)
    return st.mean * 255.0, st.std * 255.0, st.n


def test_batch_band_statistics_equal_part_1s_bands():
    from landmarks._bands import band_stats_batch, label_map

    rng = np.random.default_rng(3)
    H, W = 60, 50
    cdm = rng.random((H, W)).astype(np.float32)
    cdm[:, :10] = 1.0  # a uniform (saturated) strip: zero deviation must stay exactly zero
    cs = _random_contours(rng, 150, H, W) + [np.zeros((0, 2))]
    sides = rng.choice([-1, 1], len(cs))
    occ = label_map([c for c in cs if len(c)], (H, W))
    for occupied in (None, occ):
        mu, sd, n = band_stats_batch(cs, sides, occupied, cdm, 1, 3)
        for k, c in enumerate(cs):
            if len(c) == 0:
                assert n[k] == 0 and np.isnan(mu[k]), f"empty contour: n {n[k]}, mu {mu[k]}, expected 0, nan"
                continue
            m1, s1, n1 = _band_reference(c, int(sides[k]), occupied, (H, W), cdm)
            assert n[k] == n1, f"contour {k}: {n[k]} band pixels, expected {n1}"
            if n1:
                assert mu[k] == m1, f"contour {k}: mean {mu[k]!r}, expected {m1!r}"
                assert abs(sd[k] - s1) < 1e-9, f"contour {k}: std {sd[k]!r}, expected {s1!r}"
                if s1 == 0.0:
                    assert sd[k] == 0.0, f"contour {k}: uniform band gave std {sd[k]!r}, expected 0"


def _verify_reference(src, dst, cdm, mask, occ, p):
    """The regional verification of a join (2.7.2) by part 1's functions, one join at a time."""
    from landmarks._bands import ACCEPT
    from landmarks._continuity import TABLE_2_2, TABLE_2_3
    from landmarks._linking import interpolate_gap
    from landmarks._regional import contour_polarity

    def pol(c):
        return contour_polarity(np.round(c).astype(np.int64), mask)

    d = int(TABLE_2_2[pol(dst) + 1, pol(src) + 1])  # the same mask for intensity and colour
    if int(TABLE_2_3[d, d]) != ACCEPT:
        return False
    mu, sd = {}, {}
    parts = {1: (src[-p.band_span:], -1), 2: (src[-p.band_span:], 1), 3: (dst[:p.band_span], -1),
             4: (dst[:p.band_span], 1)}
    gap = interpolate_gap(src[-1], dst[0])
    if gap.shape[0]:
        parts.update({5: (gap, -1), 6: (gap, 1)})
    else:
        mu[5] = mu[6] = sd[5] = sd[6] = np.nan
    for k, (c, side) in parts.items():
        mu[k], sd[k], _ = _band_reference(c, side, occ, cdm.shape, cdm)

    def close(x, y):
        return (not np.isfinite(mu[x])) or (not np.isfinite(mu[y])) or abs(mu[x] - mu[y]) < p.mu_th

    def lower(x, y, z):
        if not np.isfinite(sd[x]):
            return True
        ref = np.nanmax([sd[y], sd[z], -np.inf])
        return sd[x] <= ref or not np.isfinite(ref)

    return bool(close(1, 3) and close(2, 4) and close(1, 5) and close(3, 5) and close(2, 6) and close(4, 6)
                and lower(5, 1, 3) and lower(6, 2, 4))


def _weak_reference(c, cdm, occ, q):
    """Tests 1-3 of 2.7.4 for one contour by part 1's bands."""
    from landmarks._linking import sample_rows

    H, W = cdm.shape
    mu_l, sd_l, nl = _band_reference(c, -1, occ, cdm.shape, cdm)
    mu_r, sd_r, nr = _band_reference(c, 1, occ, cdm.shape, cdm)
    if nl == 0 or nr == 0:
        return False
    v = np.round(c[:, 1]).astype(np.int64)
    rows = np.unique(v[(v >= 0) & (v < H)])
    uc = np.round(sample_rows(c, rows)).astype(np.int64)
    half = q.band_offset + q.band_width - 1
    cols = np.clip(uc[:, None] + np.arange(-half, half + 1)[None, :], 0, W - 1)
    sd_w = float((cdm[rows[:, None], cols].astype(np.float64) * 255.0).std(axis=1).mean())
    return bool((abs(mu_l - mu_r) < q.mu_th and max(sd_l, sd_r) < q.sigma_th) or (sd_w < sd_l and sd_w < sd_r)
                or sd_w < q.sigma_thr)


def test_batch_verification_and_weak_tests_equal_the_per_item_definitions():
    from landmarks._bands import label_map, polarities
    from landmarks._continuity import _verify_joins
    from landmarks._proximity import ProximityParams, weak_contours

    rng = np.random.default_rng(5)
    H, W = 80, 70
    cdm = (rng.random((H, W)) * 0.05).astype(np.float32)
    cdm[:, 35:] += 0.4  # a colour boundary: joins across it fail, contours on it are strong
    mask = np.where(rng.random((H, W)) < 0.5, 1, -1).astype(np.int8)
    mask[:, 30:40] = 1
    cs = _random_contours(rng, 60, H, W, jitter=0.2)
    occ = label_map(cs, (H, W))
    p = ContinuityParams()
    pairs = [(i, j) for i in range(len(cs)) for j in range(len(cs)) if i != j][:1500]
    pol = polarities(cs, mask)
    got = _verify_joins(cs, pairs, cdm, pol, pol, occ, p)
    want = {(i, j): _verify_reference(cs[i], cs[j], cdm, mask, occ, p) for i, j in pairs}
    diff = [k for k in pairs if got[k] != want[k]]
    assert not diff, f"{len(diff)} of {len(pairs)} joins differ, e.g. {diff[:3]}"
    assert 0 < sum(want.values()) < len(pairs), f"{sum(want.values())} accepted: the test needs both outcomes"
    q = ProximityParams()
    w_batch = weak_contours(cs, cdm, occ, q)
    w_one = np.array([_weak_reference(c, cdm, occ, q) for c in cs])
    assert np.array_equal(w_batch, w_one), f"weak {np.flatnonzero(w_batch)}, expected {np.flatnonzero(w_one)}"
    assert 0 < w_one.sum() < len(cs), f"{w_one.sum()} weak of {len(cs)}: the test needs both outcomes"


def _pixel_contours(rng, n, H, W):
    """Contours on integer rows (as the grouping steps make them), ordered top to bottom."""
    cs = []
    for _ in range(n):
        m = int(rng.integers(1, 40))
        v = np.minimum(float(rng.integers(0, H - 5)) + np.arange(m), H - 1)
        u = np.round(rng.uniform(0, W) + np.cumsum(rng.normal(0, 0.7, m)))
        dup = rng.random(m) < 0.15  # a second pixel in some rows
        c = np.column_stack([np.concatenate([u, u[dup] + 1]), np.concatenate([v, v[dup]])])
        cs.append(c[np.lexsort((c[:, 0], c[:, 1]))])
    return cs


def test_batch_forms_equal_the_per_item_versions():
    from landmarks._bands import label_map
    from landmarks._continuity import _interpolate_gaps
    from landmarks._linking import _component_labels, end_directions, interpolate_gap, row_table, row_tables
    from landmarks._pair_measures import _extended_u, _extended_u_batch, _max_skews
    from landmarks._proximity import ProximityParams, _proximity_distances, weak_contours
    from landmarks._pruning import contour_mean_response
    from landmarks._trunks import _pair_tests, _regions_overlap, _SpanTable, encloses

    rng = np.random.default_rng(11)
    H, W = 90, 80
    cs = _pixel_contours(rng, 40, H, W)
    # row tables: the same rows and mean u as row_table, None for rows that are not integers
    keys, ur = row_tables(cs)
    for k, c in enumerate(cs):
        vr, u1 = row_table(c)
        sel = (keys >= k * 4096) & (keys < (k + 1) * 4096)
        assert np.array_equal(keys[sel] - k * 4096, vr) and np.array_equal(ur[sel], u1), f"contour {k}: row table differs"
    assert row_tables([np.array([[1.0, 2.5], [1.0, 3.5]])]) is None, "a half-integer row must give None"
    # proximity distances, including a contour not ordered top to bottom (the per-pair fallback)
    cs2 = cs + [cs[0][::-1].copy()]
    ii, jj = np.nonzero(np.triu(np.ones((len(cs2), len(cs2)), bool), 1))
    got = _proximity_distances(cs2, ii, jj, row_tables(cs2))
    want = np.array([proximity_distance(cs2[i], cs2[j]) for i, j in zip(ii, jj)])
    assert np.array_equal(got, want), f"{np.sum(got != want)} of {want.size} proximity distances differ"
    # weak contours on integer rows (the batched rows) against the per-contour test
    cdm = (rng.random((H, W)) * 0.05).astype(np.float32)
    cdm[:, 40:] += 0.4
    occ = label_map(cs, (H, W))
    q = ProximityParams()
    w = weak_contours(cs, cdm, occ, q)
    assert np.array_equal(w, [_weak_reference(c, cdm, occ, q) for c in cs]), "weak / strong differs"
    assert 0 < w.sum() < len(cs), f"{w.sum()} weak of {len(cs)}: the test needs both outcomes"
    # extended sides and skews
    rows = np.arange(0, H, dtype=np.float64)
    ub = _extended_u_batch(cs, rows)
    for k, c in enumerate(cs):
        assert np.array_equal(ub[k], _extended_u(c, rows)), f"contour {k}: extended u differs"
    def skew(c):  # largest distance of the points to the line joining the end points
        d = c[-1] - c[0]
        n = np.hypot(*d)
        rel = c - c[0]
        return 0.0 if n == 0 else float(np.max(np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / n))

    assert np.array_equal(_max_skews(cs), [skew(c) for c in cs]), "skews differ"
    # end fits: the same window rule, directions within rounding of the per-contour fit
    for end in ("top", "bottom"):
        for n in (None, 15):
            d = end_directions(cs, end, n=n)
            e = np.array([end_direction(c, end, n=n) for c in cs])
            assert np.max(np.abs(d - e)) < 1e-12, f"{end}, n={n}: end directions differ by {np.max(np.abs(d - e))}"
    # gap interpolation
    P = rng.uniform(0, 50, (30, 2))
    Q = P + rng.uniform(-12, 12, (30, 2))
    for g, p_, q_ in zip(_interpolate_gaps(P, Q), P, Q):
        assert np.array_equal(g, interpolate_gap(p_, q_)), f"gap {p_} -> {q_} differs"
    # mean Gabor response along each contour
    E = rng.random((H, W)).astype(np.float32)
    want = [float(E[np.clip(np.round(c[:, 1]).astype(int), 0, H - 1), np.clip(np.round(c[:, 0]).astype(int), 0, W - 1)].mean())
            for c in cs]
    assert np.array_equal(contour_mean_response(cs, E), want), "mean responses differ"
    # 8-connected components: OpenCV's labels renumbered as the sparse graph's
    from landmarks._thinning import neighbour_table, pixel_list

    mask = rng.random((H, W)) < 0.3
    v, u = pixel_list(mask)
    nbr = neighbour_table(v, u, H, W)
    sel = rng.random(v.size) < 0.7
    lab_cv, n_cv = _component_labels(nbr, sel, v, u, (H, W))
    lab_sp, n_sp = _component_labels(nbr, sel)
    assert n_cv == n_sp and np.array_equal(lab_cv, lab_sp), f"components: {n_cv} vs {n_sp} labels, or numbering differs"
    # trunk choice's pair tests against encloses / _regions_overlap
    def pair(u0, u1, v0, v1, k):
        L, R = vline(u0, v0, v1), seg((u1, v0), (u1 + 3, v1))  # a slanted right side
        return SymmetricPair(L, R, 2 * k, 2 * k + 1, 1.0, float(u1 - u0), ((u0 + u1) / 2, v1), ((u0 + u1) / 2, v0))

    pairs = [pair(10, 50, 0, 100, 0), pair(20, 30, 10, 90, 1), pair(40, 60, 50, 120, 2), pair(70, 80, 0, 40, 3),
             pair(12, 49, 0, 101, 4), pair(25, 45, 95, 130, 5)]
    lo = np.floor(min(min(t.left[0, 1], t.right[0, 1]) for t in pairs))
    hi = np.ceil(max(max(t.left[-1, 1], t.right[-1, 1]) for t in pairs))
    memo: dict = {}
    _pair_tests(pairs, _SpanTable(lo, hi), 2.0, memo)
    for i, a in enumerate(pairs):
        for j, b in enumerate(pairs):
            if i != j:
                enc = encloses(a, b, 2.0)
                got = memo[(i, j)]
                assert got[0] == enc and (enc or got[1] == _regions_overlap(a, b)), f"pair {i, j}: tests differ"
    assert any(memo[k][0] for k in memo) and not all(memo[k][0] for k in memo), "the test needs both outcomes"


def _reference_linking(e: np.ndarray, min_length: int) -> list:
    """Section 2.7.1 written plainly on the whole image (scipy.ndimage): junctions (>= 3 neighbours)
    removed, branches labelled, at each junction blob (in label order) the two longest touching
    branches joined through it, contours as pixel lists in row order, short ones dropped."""
    from scipy import ndimage

    eight = np.ones((3, 3), bool)
    nb = ndimage.convolve(e.astype(np.uint8), eight.astype(np.uint8), mode="constant") - 1
    junction = e & (nb >= 3)
    lab, n = ndimage.label(e & ~junction, structure=eight)
    if n == 0:
        return []
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    parent = list(range(n + 1))

    def find(a):
        while parent[a] != a:
            a = parent[a]
        return a

    jlab, nj = ndimage.label(junction, structure=eight)
    final = lab.copy()
    for k in range(1, nj + 1):
        blob = jlab == k
        touching = np.unique(lab[ndimage.binary_dilation(blob, structure=eight)])
        touching = touching[touching > 0]
        if touching.size == 0:
            continue
        order = touching[np.argsort(-sizes[touching], kind="stable")]
        root = find(int(order[0]))
        if order.size >= 2 and find(int(order[1])) != root:
            parent[find(int(order[1]))] = root
        final[blob] = root
    final = np.array([find(i) for i in range(n + 1)])[final]
    final[~e] = 0
    out = []
    for k in np.unique(final[final > 0]):
        vv, uu = np.nonzero(final == k)
        if vv.size >= min_length:
            out.append(np.column_stack([uu, vv]).astype(float))
    return out


@pytest.mark.parametrize("density", [0.04, 0.12, 0.3])
def test_linking_equals_the_plain_whole_image_algorithm_on_random_maps(density):
    from landmarks._thinning import thin

    rng = np.random.default_rng(int(density * 100))
    e = rng.random((70, 90)) < density
    e[:, 20] = True  # a long vertical chain crossing the clutter
    for params, ref_map in ((LinkingParams(bridge_gap=0), e), (LinkingParams(), None)):
        if ref_map is None:  # the default closes 2-row gaps and thins first
            import cv2

            k = np.ones((2 * params.bridge_gap + 1, params.bridge_width), np.uint8)
            closed = cv2.morphologyEx(e.astype(np.uint8), cv2.MORPH_CLOSE, k, borderType=cv2.BORDER_CONSTANT,
                                      borderValue=0).astype(bool)
            ref_map = thin(closed | e)
        got, want = link_edges(e, params), _reference_linking(ref_map, params.min_length)
        assert len(got) == len(want), (params, len(got), len(want))
        for g, w in zip(got, want):
            assert np.array_equal(g, w), (params, g[:3], w[:3])
