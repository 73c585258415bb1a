"""Trunk sides widened at the base to the edges of the region of the trunk's interior colour.

NOT IN THE THESIS (``BaseParams.widen``, 0 = off). Section 2.7.5.4 puts the base at the midpoint of the
two side contours' bottom ends. Where the chosen pair is two edges inside the trunk (bark furrows) or the
edge of its lit side, that midpoint is off the trunk's axis. This step looks at the trunk's lowest rows and
steps outward from each side while the columns there still have the colour of the region between the
sides rather than the colour of what lies beyond them, and puts the base at the middle of the widened sides.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from landmarks._linking import row_table

__all__ = ["widen_bases"]

EDGE_PX = 3  # columns beyond a side that belong to its edge and are not tested (pixels)
STOP_RUN = 3  # consecutive failing columns that end the widening (pixels)


def _outward_steps(rgb: np.ndarray, rows: np.ndarray, u_side: np.ndarray, sign: int, inside: np.ndarray,
                   n_max: int, strip: int, gap: int, stop_run: int, tol: float) -> int:
    """Columns the side moves outward (see :func:`widen_bases`, step 2); ``sign`` -1 for the left side."""
    H, W = rgb.shape[:2]
    offs = np.arange(1, n_max + strip + gap + 1)  # column k px beyond the side, in each row
    cols = np.round(u_side[:, None] + sign * offs[None, :]).astype(np.int64)
    valid = (cols >= 0) & (cols < W)
    px = rgb[rows[:, None], np.clip(cols, 0, W - 1)]  # (rows, offs, 3)
    n = valid.sum(axis=0)
    col = np.where(n[:, None] > 0, (px * valid[..., None]).sum(axis=0) / np.maximum(n, 1)[:, None], np.nan)
    steps = 0
    fails = 0
    for k in range(gap, n_max + gap):  # col[k]: the column k + 1 px out
        c, beyond = col[k], col[k + 1 : k + 1 + strip]
        beyond = beyond[np.isfinite(beyond[:, 0])]
        if not np.isfinite(c[0]) or beyond.shape[0] == 0:
            break
        d_in = np.linalg.norm(c - inside)
        d_out = np.linalg.norm(c - beyond.mean(axis=0))
        if d_in < max(d_out, tol):
            steps, fails = k + 1, 0
        else:
            fails += 1
            if fails >= stop_run:
                break
    return steps


def widen_bases(pairs: list, image: np.ndarray, params) -> list:
    """Widen each trunk's sides at its base to the edges of the region of its interior colour.

    Parameters
    ----------
    pairs : list of SymmetricPair
        Chosen trunks, working resolution.
    image : ndarray (H, W, 3) float in [0, 1]
        The RGB image at the working resolution.
    params : BaseParams
        ``widen`` (largest growth of each side, widths), ``widen_rows`` (rows looked at, widths),
        ``widen_strip`` (width of the strip beyond a column, widths), ``widen_tol``, ``margin``.

    Returns
    -------
    list of SymmetricPair
        The same trunks with the base u at the middle of the widened sides at the base row and the width
        the widened width; the sides' contours are unchanged.

    Notes
    -----
    For each trunk of width w with bottom row v_b:

    1. Rows: the n = max(2, widen_rows x w) rows ending at v_b (not above the trunk's top); in each, the
       sides' columns u_l(v), u_r(v) (mean u of each side per row, interpolated). The interior colour c_in
       is the mean RGB of the pixels strictly between the sides (``margin`` px in) over those rows.
    2. For each side, column k (k = 1, 2, ... px beyond the side, following it row by row) has the mean
       RGB c_k over the rows; the strip beyond it, columns k + 1 .. k + s (s = max(3, widen_strip x w)),
       has the mean of its columns' means b_k. The side grows to k while ||c_k - c_in|| <
       max(||c_k - b_k||, widen_tol) (nearer the trunk's interior than what lies beyond, or of the
       interior's colour where the strip beyond is of that colour too), skipping the side's edge (k <=
       ``EDGE_PX``) and stopping at the first ``STOP_RUN`` failing columns, the image border or k = widen x w.
       A trunk moves only if both sides grow (a pair on the trunk's edge has one side on background).
    3. Base u = (u_l(v_b) - k_l + u_r(v_b) + k_r) / 2, width = u_r(v_b) - u_l(v_b) + k_l + k_r.
    """
    rgb = np.asarray(image, dtype=np.float64)
    H, W = rgb.shape[:2]
    out = []
    for t in pairs:
        w = max(float(t.width), 1.0)
        vb = int(np.floor(max(t.left[-1, 1], t.right[-1, 1])))
        top = int(np.ceil(max(t.left[0, 1], t.right[0, 1])))
        n = max(int(round(params.widen_rows * w)), 2)
        rows = np.arange(max(vb - n + 1, top, 0), min(vb, H - 1) + 1)
        if rows.size < 2:
            out.append(t)
            continue
        ul = np.interp(rows, *row_table(t.left))
        ur = np.interp(rows, *row_table(t.right))
        a = np.maximum(np.floor(ul).astype(np.int64) + 1 + params.margin, 0)
        b = np.minimum(np.ceil(ur).astype(np.int64) - 1 - params.margin, W - 1)
        pix = [rgb[v, a[i] : b[i] + 1] for i, v in enumerate(rows) if b[i] >= a[i]]
        if not pix:
            out.append(t)
            continue
        inside = np.concatenate(pix).mean(axis=0)
        n_max = max(int(np.floor(params.widen * w)), 0)
        strip = max(3, int(round(params.widen_strip * w)))
        kl = _outward_steps(rgb, rows, ul, -1, inside, n_max, strip, EDGE_PX, STOP_RUN, params.widen_tol)
        kr = _outward_steps(rgb, rows, ur, +1, inside, n_max, strip, EDGE_PX, STOP_RUN, params.widen_tol)
        if kl == 0 or kr == 0:
            out.append(t)
            continue
        left, right = ul[-1] - kl, ur[-1] + kr
        out.append(replace(t, base=(float((left + right) / 2), float(t.base[1])), width=float(right - left)))
    return out
