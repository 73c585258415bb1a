"""Consistency of a symmetric pair with the image (thesis section 2.7.5.2): the colour check, the
edge-mask tables 2.5-2.7 and the interior test, over one pair or many."""

from __future__ import annotations

import numpy as np

from landmarks._bands import ACCEPT, REJECT, UNKNOWN, polarities
from landmarks._pair_measures import ExtendedTable, _extended_u

__all__ = ["TABLE_2_5", "TABLE_2_6", "TABLE_2_7", "trunk_region", "tree_row_counts", "verify_pair"]


# Table 2.5 (colour symmetry consistency), indexed [S1 (left) polarity + 1, S2 (right) polarity + 1]
# with polarities -1 / 0 / +1. Mask convention: +1 where the colour distance map increases to the
# right. A tree-coloured trunk is dark in the map, so its left side is -1 and its right side +1:
# the text of 2.7.5.2 says exactly this pair is accepted and "positive on the left side" is
# rejected. (The printed table, read with rows = S2, accepts the mirrored pair and contradicts
# the text and its own example depends on the DooG sign; the text's reading is implemented.)
TABLE_2_5 = np.array(
    [
        [REJECT, UNKNOWN, ACCEPT],  # S1 negative
        [REJECT, UNKNOWN, UNKNOWN],  # S1 indeterminate
        [REJECT, REJECT, REJECT],  # S1 positive
    ]
)
# Table 2.6 (intensity symmetry consistency): opposite polarities accept, same reject (symmetric).
TABLE_2_6 = np.array(
    [
        [REJECT, UNKNOWN, ACCEPT],
        [UNKNOWN, UNKNOWN, UNKNOWN],
        [ACCEPT, UNKNOWN, REJECT],
    ]
)
# Table 2.7 (confirmation of symmetries): rows intensity decision, columns colour decision,
# ordered (accept, unknown, reject).
TABLE_2_7 = np.array(
    [
        [ACCEPT, REJECT, ACCEPT],
        [ACCEPT, REJECT, REJECT],
        [ACCEPT, REJECT, ACCEPT],
    ]
)


def trunk_region(left: np.ndarray, right: np.ndarray, shape: tuple[int, int]):
    """Pixels of the potential trunk region between two (extended) contours (2.7.5.2).

    Returns
    -------
    rows : ndarray (R,) int, ul, ur : ndarray (R,) float
        For each row of the union of the two contours' rows, the extended left and right u.
    """
    v0 = int(np.floor(min(left[0, 1], right[0, 1])))
    v1 = int(np.ceil(max(left[-1, 1], right[-1, 1])))
    rows = np.arange(max(v0, 0), min(v1, shape[0] - 1) + 1)
    return rows, _extended_u(left, rows.astype(float)), _extended_u(right, rows.astype(float))


def tree_row_counts(cdm: np.ndarray, thr: float) -> np.ndarray:
    """Row-wise cumulative counts of the tree-coloured pixels, for the colour check of 2.7.5.2.

    Parameters
    ----------
    cdm : ndarray (H, W)
        Colour distance map in [0, 1].
    thr : float
        Colour distance below which a pixel is tree-coloured.

    Returns
    -------
    ndarray (H, W + 1) int32
        Number of pixels with cdm < thr in each row left of each column. The symmetry grouping
        of one image asks for many regions of the same map: computed once per map by the caller.
    """
    import cv2

    # OpenCV's integral image (exact int32 counts) differenced over rows: the row-wise
    # cumulative counts, 4x faster than numpy's cumsum of the boolean map
    s = cv2.integral((cdm < thr).view(np.uint8))  # (H + 1, W + 1): S[v, u] = count over rows < v, cols < u
    return s[1:] - s[:-1]


def _color_fraction(left, right, counts: np.ndarray) -> float:
    """Fraction of the region's pixels (2.7.5.2) that are tree-coloured (``counts``: the map's
    :func:`tree_row_counts`).

    The region holds, in each row, the integer columns u with ul <= u <= ur (clipped to the image);
    counted with row-wise cumulative sums instead of a dense row x column box."""
    rows, ul, ur = trunk_region(left, right, (counts.shape[0], counts.shape[1] - 1))
    return _color_fraction_rows(rows, ul, ur, counts)


def _color_fraction_rows(rows: np.ndarray, ul: np.ndarray, ur: np.ndarray, counts: np.ndarray) -> float:
    """:func:`_color_fraction` of the region given by its rows and extended left / right u."""
    if rows.size == 0:
        return 0.0
    W = counts.shape[1] - 1
    c0 = int(np.clip(np.floor(ul.min()), 0, W - 1))
    c1 = int(np.clip(np.ceil(ur.max()), 0, W - 1))
    a = np.maximum(np.ceil(ul), c0).astype(np.int64)
    b = np.minimum(np.floor(ur), c1).astype(np.int64)
    ok = b >= a
    n = int((b - a + 1)[ok].sum())
    if n == 0:
        return 0.0
    cs = counts
    r = rows[ok]
    return float((cs[r, b[ok] + 1] - cs[r, a[ok]]).sum()) / n


def verify_pair(
    s1: np.ndarray,
    s2: np.ndarray,
    cdm: np.ndarray | None,
    mask_intensity: np.ndarray | None,
    mask_cdm: np.ndarray | None,
    p: "SymmetryParams",
    pols: tuple[int, int, int, int] | None = None,
    fraction=None,
    counts: np.ndarray | None = None,
) -> bool:
    """Consistency with image structure (section 2.7.5.2): colour check, then tables 2.5-2.7.

    Parameters
    ----------
    s1, s2 : ndarray (N, 2)
        Left and right contour (u, v), top to bottom.
    cdm : ndarray (H, W) or None
        Colour distance map in [0, 1] (required with ``p.use_color``).
    mask_intensity, mask_cdm : ndarray (H, W) int8 or None
        Edge classification masks (2.6.1).
    p : SymmetryParams
    pols : (int, int, int, int), optional
        (S1 intensity, S2 intensity, S1 colour, S2 colour) polarities, if already known.
    fraction : callable, optional
        A function of no argument returning the region's tree-coloured fraction, called only
        when the mask decision accepts (default: that of the two contours' region).
    counts : ndarray (H, W + 1), optional
        :func:`tree_row_counts` of ``cdm`` at ``p.color_threshold``, if already known.

    Returns
    -------
    bool
        True when the pair is consistent.
    """
    if p.use_masks:
        if pols is None:
            (pi1, pi2), (pc1, pc2) = polarities([s1, s2], mask_intensity), polarities([s1, s2], mask_cdm)
        else:
            pi1, pi2, pc1, pc2 = pols
        d_int = int(TABLE_2_6[pi1 + 1, pi2 + 1])
        d_col = int(TABLE_2_5[pc1 + 1, pc2 + 1]) if p.use_color else UNKNOWN
        if p.use_color and int(TABLE_2_7[d_int, d_col]) != ACCEPT:
            return False  # cheap mask decision first
    if p.use_color:
        if cdm is None:
            raise ValueError("cdm: the colour distance map is required when use_color is True")
        if fraction is not None:
            frac = fraction()
        else:
            frac = _color_fraction(s1, s2, tree_row_counts(cdm, p.color_threshold) if counts is None else counts)
        if frac < p.color_fraction:
            return False
    if not p.use_masks:
        return True
    if not p.use_color:
        return d_int != REJECT
    return int(TABLE_2_7[d_int, d_col]) == ACCEPT


_CHUNK = 16384  # pixels per batch of _interior_rejects


def _interior_rejects(contours, ii, jj, r0, r1, mu, tops, bots, table: "ExtendedTable",
                      p: "SymmetryParams") -> np.ndarray:
    """For pairs (ii, jj) with region rows r0..r1: True where another contour lies inside the
    region over more than ``p.max_interior`` of its rows (``SymmetryParams.max_interior``).

    Notes
    -----
    A contour k is enclosed by the pair (i, j) when mu_i + margin < mu_k < mu_j - margin (mean u) and
    its rows meet (r0, r1); each of its pixels with rounded row v in r0..r1 and
    u_i(v) + margin < u < u_j(v) - margin (extended sides) is inside; the pair is rejected when, for
    some enclosed contour, the number of distinct rows with a pixel inside exceeds
    max_interior (r1 - r0 + 1). All pairs, enclosed contours and their pixels at once.
    """
    n = len(contours)
    m = p.interior_margin
    counts = np.array([c.shape[0] for c in contours], np.int64)
    owner = np.repeat(np.arange(n), counts)
    all_c = np.concatenate(contours)
    all_u = all_c[:, 0]
    all_v = np.round(all_c[:, 1]).astype(np.int64)
    first = np.cumsum(counts) - counts  # each contour's first pixel
    # a contour can only reject the pair if its rows within r0..r1 are more than the limit
    kv0 = np.minimum.reduceat(all_v, first)  # lowest and highest rounded row of each contour
    kv1 = np.maximum.reduceat(all_v, first)
    v_min = int(all_v.min())
    n_rows = int(all_v.max()) - v_min + 1
    # every pixel keyed by (owner, row) and sorted: the pixels of contour k in rows r0..r1 are one slice
    key = owner * n_rows + (all_v - v_min)
    order = np.argsort(key, kind="stable")
    key, all_u, all_v = key[order], all_u[order], all_v[order]
    r0 = np.asarray(r0, np.int64)
    r1 = np.asarray(r1, np.int64)
    inner = ((mu[None, :] > mu[ii, None] + m) & (mu[None, :] < mu[jj, None] - m)
             & (tops[None, :, 1] < r1[:, None]) & (bots[None, :, 1] > r0[:, None]))
    limit = p.max_interior * (r1 - r0 + 1)
    span = np.minimum(kv1[None, :], r1[:, None]) - np.maximum(kv0[None, :], r0[:, None]) + 1
    inner &= span > limit[:, None]
    pq, pk = np.nonzero(inner)  # (pair, enclosed contour), pair-major
    out = np.zeros(ii.size, bool)
    if pq.size == 0:
        return out
    lo = np.clip(r0[pq] - v_min, 0, n_rows)
    hi = np.clip(r1[pq] - v_min, -1, n_rows - 1)
    start = np.searchsorted(key, pk * n_rows + lo, side="left")
    stop = np.searchsorted(key, pk * n_rows + hi, side="right")
    lens = np.where(hi >= lo, np.maximum(stop - start, 0), 0)
    rows_in = np.zeros(pq.size, np.int64)
    R = table.u.shape[1]
    u_lo = (table.u + m).ravel()  # u_i(v) + margin and u_j(v) - margin, flat: one-index look-ups
    u_hi = (table.u - m).ravel()
    # entries in chunks of about _CHUNK pixels (small temporaries stay in the cache)
    ends = np.cumsum(lens)
    e0 = 0
    while e0 < pq.size:
        e1 = max(int(np.searchsorted(ends, ends[e0] - lens[e0] + _CHUNK, side="right")), e0 + 1)
        ln = lens[e0:e1]
        tot = int(ln.sum())
        if tot:
            g = np.repeat(np.arange(e0, e1), ln)  # entry of every selected pixel
            pix = np.arange(tot) + np.repeat(start[e0:e1] - (np.cumsum(ln) - ln), ln)
            v = all_v[pix]
            q = pq[g]
            u = all_u[pix]
            vi = v - table.v_lo
            inside = (u > u_lo[ii[q] * R + vi]) & (u < u_hi[jj[q] * R + vi])
            # distinct rows, per entry, with a pixel inside the pair's region (the selected pixels
            # are ordered by entry, then row: a new row is a change of either)
            g, v = g[inside], v[inside]
            if g.size:
                new_row = np.ones(g.size, bool)
                new_row[1:] = (g[1:] != g[:-1]) | (v[1:] != v[:-1])
                rows_in += np.bincount(g[new_row], minlength=pq.size)
        e0 = e1
    most = np.zeros(ii.size, np.int64)
    np.maximum.at(most, pq, rows_in)
    return most > limit


def _color_fractions(ii, jj, r0, r1, table: "ExtendedTable", counts: np.ndarray) -> np.ndarray:
    """:func:`_color_fraction_rows` of many pairs at once: the region of pair (ii, jj) has rows
    r0..r1 clipped to the image and, in each row, the integer columns between the extended sides
    (``counts``: the map's :func:`tree_row_counts`)."""
    H, W = counts.shape[0], counts.shape[1] - 1
    lo = np.maximum(np.asarray(r0, np.int64), 0)
    hi = np.minimum(np.asarray(r1, np.int64), H - 1)
    nr = np.maximum(hi - lo + 1, 0)
    out = np.zeros(ii.size)
    has = nr > 0
    if not has.any():
        return out
    ii, jj, lo, nr = ii[has], jj[has], lo[has], nr[has]
    P = ii.size
    g = np.repeat(np.arange(P), nr)
    rows = np.arange(int(nr.sum())) - np.repeat(np.cumsum(nr) - nr, nr) + np.repeat(lo, nr)
    ul = table.u[ii[g], rows - table.v_lo]
    ur = table.u[jj[g], rows - table.v_lo]
    starts = np.cumsum(nr) - nr
    c0 = np.clip(np.floor(np.minimum.reduceat(ul, starts)), 0, W - 1).astype(np.int64)
    c1 = np.clip(np.ceil(np.maximum.reduceat(ur, starts)), 0, W - 1).astype(np.int64)
    a = np.maximum(np.ceil(ul), c0[g]).astype(np.int64)
    b = np.minimum(np.floor(ur), c1[g]).astype(np.int64)
    okr = b >= a
    npx = np.bincount(g[okr], weights=(b - a + 1)[okr], minlength=P)
    cs = counts
    r = rows[okr]
    cnt = np.bincount(g[okr], weights=(cs[r, b[okr] + 1] - cs[r, a[okr]]), minlength=P)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(npx > 0, cnt / np.where(npx > 0, npx, 1), 0.0)
    out[has] = f
    return out


def _extra_models(spec: tuple, color_model=None) -> list:
    """The ColorModels of ``SymmetryParams.extra_models`` (packaged scene names or ColorModel
    instances), without the detector's own model."""
    from landmarks._color import ColorModel, _scene_model

    out = []
    for m in spec:
        if isinstance(m, str):
            mm = _scene_model(m)
            if mm is None:
                raise ValueError(f"SymmetryParams.extra_models: no packaged colour model "
                                 f"'scene_color_{m}.json' in landmarks/data")
            m = mm
        if not isinstance(m, ColorModel):
            raise TypeError(f"SymmetryParams.extra_models: expected scene names or ColorModels, got "
                            f"{type(m).__name__}")
        if m is not color_model:
            out.append(m)
    return out


def _extra_fractions(ii, jj, r0, r1, table: "ExtendedTable", cdm: np.ndarray, rgb: np.ndarray, models: list,
                     p: "SymmetryParams", frac: np.ndarray) -> np.ndarray:
    """The colour check's fraction of pairs (ii, jj) (regions as :func:`_color_fractions`; ``frac``
    their fractions with ``cdm`` alone) when a pixel at or above ``p.color_threshold`` in ``cdm`` also
    counts as tree-coloured if its Mahalanobis distance (Eq. 2.7-2.8) to the nearest component of
    ``models`` is below ``p.extra_sigma``: frac + (such pixels) / (region pixels), computed on the
    bounding box of these regions only (no morphology or diffusion)."""
    import cv2

    from landmarks._color import mahalanobis_min

    H, W = cdm.shape
    lo = np.maximum(np.asarray(r0, np.int64), 0)
    hi = np.minimum(np.asarray(r1, np.int64), H - 1)
    nr = np.maximum(hi - lo + 1, 0)
    P = ii.size
    g = np.repeat(np.arange(P), nr)
    rows = np.arange(int(nr.sum())) - np.repeat(np.cumsum(nr) - nr, nr) + np.repeat(lo, nr)
    a = np.clip(np.ceil(table.u[ii[g], rows - table.v_lo]), 0, W).astype(np.int64)  # columns a .. b - 1
    b = np.clip(np.floor(table.u[jj[g], rows - table.v_lo]) + 1, 0, W).astype(np.int64)
    ok = b > a
    if not ok.any():
        return frac
    g, rr, a, b = g[ok], rows[ok], a[ok], b[ok]
    v_lo, v_hi, c_lo, c_hi = int(rr.min()), int(rr.max()) + 1, int(a.min()), int(b.max())
    Wb = c_hi - c_lo
    n = (v_hi - v_lo) * (Wb + 1)
    k0 = (rr - v_lo) * (Wb + 1) - c_lo
    # pixels of any region: a row-wise difference array over the bounding box
    diff = np.bincount(k0 + a, minlength=n) - np.bincount(k0 + b, minlength=n)
    need = np.cumsum(diff.reshape(v_hi - v_lo, Wb + 1)[:, :Wb], axis=1) > 0
    vv, uu = np.nonzero(need & (cdm[v_lo:v_hi, c_lo:c_hi] >= p.color_threshold))  # not tree-coloured yet
    if vv.size == 0:
        return frac
    c = rgb[vv + v_lo, uu + c_lo] * np.float32(255.0)
    d = mahalanobis_min(c, models[0])
    for m in models[1:]:
        d = np.minimum(d, mahalanobis_min(c, m))  # Eq. 2.7: the nearest component of any extra model
    hit = np.zeros((v_hi - v_lo, Wb), np.uint8)
    hit[vv, uu] = d < p.extra_sigma
    cs = cv2.integral(hit)  # (rows + 1, Wb + 1)
    cs = cs[1:] - cs[:-1]  # per row, hits left of each column
    extra = np.bincount(g, weights=cs[rr - v_lo, b - c_lo] - cs[rr - v_lo, a - c_lo], minlength=P)
    npx = np.bincount(g, weights=b - a, minlength=P)
    with np.errstate(invalid="ignore", divide="ignore"):
        return frac + np.where(npx > 0, extra / np.where(npx > 0, npx, 1), 0.0)
