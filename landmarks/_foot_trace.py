"""The trunk followed down past the end of its side contours, to where it meets the ground.

NOT IN THE THESIS (``BaseParams.trace`` 0, off, is the thesis). Section 2.7.5.4 puts the base at the
bottom end points of the side contours; 2.7.5.2 verifies a trunk by the regional attributes of the
region between its sides. Side contours often stop above the foot: grass, a shadow band or a hose
across the trunk break the edge chain, and linking (2.7.1) and continuity (2.7.2) do not bridge the
gap. Below such a break the trunk's sides are still there as edges of the same polarity as above,
and the region between them still has the bark's colour. This step follows both down the sides'
fitted end lines, row by row, and puts the base where they end: where the sides' edges fade into the
ground's texture, or the region between them takes the ground's colour.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from landmarks._linking import end_directions, row_table

__all__ = ["trace_feet"]


def _interior(ul: np.ndarray, ur: np.ndarray, margin: int, W: int):
    """Columns [a, b] strictly inside the sides, ``margin`` px in, in each row (clipped to the image)."""
    return (np.maximum(np.floor(ul).astype(np.int64) + 1 + margin, 0),
            np.minimum(np.ceil(ur).astype(np.int64) - 1 - margin, W - 1))


def _row_means(image: np.ndarray, rows: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Mean RGB over columns a..b of each row (NaN where empty) and the pixel counts."""
    W = image.shape[1]
    cs = np.zeros((rows.size, W + 1, 3))
    np.cumsum(image[rows], axis=1, out=cs[:, 1:])
    n = b - a + 1
    r = np.arange(rows.size)
    sm = cs[r, np.clip(b + 1, 0, W)] - cs[r, np.clip(a, 0, W)]
    return np.where((n > 0)[:, None], sm / np.maximum(n, 1)[:, None], np.nan), np.maximum(n, 0)


def trace_feet(trunks: list, image: np.ndarray, p) -> list:
    """Follow each trunk below its sides' bottom while its sides and bark continue (``BaseParams.trace``).

    Parameters
    ----------
    trunks : list of Trunk (or SymmetricPair)
        The detector's trunks, in the image's pixels.
    image : ndarray (H, W, 3) float in [0, 1]
        The RGB image.
    p : BaseParams

    Returns
    -------
    list
        The same trunks; where the trace ends below a trunk's bottom, its sides hold the added rows (one
        pixel per row on each side's fitted end line) and its base is their midpoint there.

    Notes
    -----
    For each trunk of width w, with v_b the lower of its sides' bottom rows:

    1. Each side's line below v_b: the TLS end direction (2.7.2) of its lowest ``end_fit`` pixels.
    2. Reference, over the ``ref_rows`` rows above v_b where both sides exist: each side's contrast
       c(v) = I(v, u + s) - I(v, u - s) across it (s = ``trace_step`` px, inside minus outside: for the
       left side the inside is to the right), its sign sigma and median magnitude c_ref; and the
       interior's mean RGB, m_ref.
    3. Row v = v_b + 1, ..., v_b + n, n = min(``trace`` x w, ``trace_px``): a side continues if the
       largest sigma x c over the columns within r = max(``trace_reach_px``, ``trace_reach`` x w) of its
       line is at least ``trace_edge`` x c_ref; the bark continues if the interior's mean RGB lies
       within ``trace_rgb`` of m_ref. The row is trunk if the bark continues and at least one side does.
    4. The new bottom is the row that maximises the running sum of +1 per trunk row and -1 per other row
       (the change from trunk to ground); a trunk whose sum stays <= 0 keeps its base.
    """
    H, W = image.shape[:2]
    K = len(trunks)
    if K == 0:
        return []
    ends = end_directions([t.left for t in trunks] + [t.right for t in trunks], "bottom", n=p.end_fit)
    out = []
    tops = np.array([t.top for t in trunks], np.float64).reshape(-1, 2)
    widths = np.array([t.width for t in trunks], np.float64)
    for i, t in enumerate(trunks):
        L, R = t.left, t.right
        d_l, d_r = ends[i], ends[K + i]
        width = max(float(t.width), 1.0)
        vb = int(np.floor(max(L[-1, 1], R[-1, 1])))
        n = int(min(p.trace * width, p.trace_px, H - 1 - vb))
        # a trunk standing on another detection (its top below this one's bottom, on its line) is not traced
        if d_l[1] > 1e-6 and d_r[1] > 1e-6:
            du = (d_l[0] / d_l[1] + d_r[0] / d_r[1]) / 2
            dv = tops[:, 1] - t.base[1]
            u_line = t.base[0] + dv * du
            under = (dv > -width) & (dv <= n) & (np.abs(tops[:, 0] - u_line) < np.maximum(widths, width))
            under[i] = False
            if under.any():
                n = min(n, max(int(np.floor(tops[under, 1].min())) - vb - 1, 0))
        v_top = int(np.ceil(max(L[0, 1], R[0, 1])))
        if d_l[1] <= 1e-6 or d_r[1] <= 1e-6 or n < p.stop_run or vb - v_top < 2:
            out.append(t)
            continue
        tl, tr = row_table(L), row_table(R)
        ref = np.arange(max(vb - p.ref_rows + 1, v_top), vb + 1)
        below = np.arange(vb + 1, vb + 1 + n)

        def side_u(k, rows):
            c, d, tab = ((L, d_l, tl), (R, d_r, tr))[k]
            line = c[-1, 0] + (rows - c[-1, 1]) * d[0] / d[1]
            return np.where(rows > c[-1, 1], line, np.interp(rows, *tab))

        ul_r, ur_r = side_u(0, ref.astype(float)), side_u(1, ref.astype(float))
        ul_b, ur_b = side_u(0, below.astype(float)), side_u(1, below.astype(float))
        m_ref, n_ref = _row_means(image, ref, *_interior(ul_r, ur_r, p.margin, W))
        if n_ref.sum() == 0:
            out.append(t)
            continue
        bark = np.nansum(m_ref * n_ref[:, None], axis=0) / n_ref.sum()
        m_b, _ = _row_means(image, below, *_interior(ul_b, ur_b, p.margin, W))
        s_px = max(p.surround_min_px, int(round(p.surround_width * width)))
        fl, cr = np.floor(ul_b).astype(np.int64), np.ceil(ur_b).astype(np.int64)
        so = p.surround_offset
        s_l, _ = _row_means(image, below, np.maximum(fl - so - s_px + 1, 0), np.minimum(fl - so, W - 1))
        s_r, _ = _row_means(image, below, np.maximum(cr + so, 0), np.minimum(cr + so + s_px - 1, W - 1))
        d_bark = np.sqrt(((m_b - bark) ** 2).sum(axis=1))
        d_side = np.fmin(np.sqrt(((m_b - s_l) ** 2).sum(axis=1)), np.sqrt(((m_b - s_r) ** 2).sum(axis=1)))
        good = d_bark < p.trace_ratio * d_side  # NaN (empty interior or strips): False
        score = np.cumsum(np.where(good, 1, -1))
        best = int(np.argmax(score))  # the first row of the largest cumulative score
        if score[best] <= 0:
            out.append(t)
            continue
        v_new = int(below[best])
        new = np.arange(vb + 1, v_new + 1).astype(np.float64)
        L2 = np.concatenate([L, np.column_stack([np.round(side_u(0, new)), new])])
        R2 = np.concatenate([R, np.column_stack([np.round(side_u(1, new)), new])])
        vv = np.array([float(v_new)])
        base = (float((side_u(0, vv)[0] + side_u(1, vv)[0]) / 2), float(v_new))
        out.append(replace(t, left=L2, right=R2, base=base))
    return out
