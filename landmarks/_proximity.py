"""Edge grouping based on proximity (thesis section 2.7.4, tables 2.2 and 2.4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks._bands import ACCEPT, REJECT, band_stats_batch, label_map, polarities
from landmarks._continuity import TABLE_2_2
from landmarks._linking import _ROW_KEY, contour_length, end_direction, row_tables, sample_rows

__all__ = ["ProximityParams", "TABLE_2_4", "TABLE_2_4_TEXT", "proximity_distance", "weak_contours",
           "group_proximity"]

# Table 2.4 (confirmation of proximities): rows intensity decision, columns colour decision,
# both ordered (accept, unknown, reject).
TABLE_2_4 = np.array(
    [
        [ACCEPT, REJECT, ACCEPT],
        [REJECT, REJECT, REJECT],
        [ACCEPT, REJECT, ACCEPT],
    ]
)
# Table 2.4 as its text reads: "accepted according to intensity and rejected according to color ...
# we decide to reject this pair", which contradicts the printed table's (accept, reject) cell; a
# pair whose polarities differ in both masks (reject, reject: the two sides of a trunk, opposite
# polarities in both masks) is rejected as well, so only (accept, accept) accepts.
TABLE_2_4_TEXT = np.array(
    [
        [ACCEPT, REJECT, REJECT],
        [REJECT, REJECT, REJECT],
        [REJECT, REJECT, REJECT],
    ]
)


@dataclass(frozen=True)
class ProximityParams:
    """Parameters of proximity grouping (thesis section 2.7.4).

    Attributes
    ----------
    d_th : float
        Maximum of the smallest of the eight end-point / projection distances (pixels), 15 px.
    parallel_th : float
        Maximum orientation difference of the end-point lines for a parallelism relation
        (radians). The thesis gives no value; pi/12 (15 degrees) is chosen: quasi-vertical bark
        edges inside one trunk side are close to parallel.
    mu_th : float
        Mean-difference threshold of weak-contour test 1 (grey levels, 0..255 scale). The thesis
        names mu_th without a value here; the continuity value (10) is reused.
    sigma_th : float
        sigma_th of weak-contour test 1 (grey levels), 5.
    sigma_thr : float
        sigma_thr of weak-contour test 3 (grey levels), 3.
    band_offset, band_width : int
        o and w of section 2.6.2 (pixels).
    end_fit : int
        Pixels from each end used for the TLS direction when gaps are interpolated (pixels).
    verify : bool
        Apply regional verification (always True for the thesis's method).
    table : {"text", "literal"}
        "literal": table 2.4 as printed, which accepts a pair whose polarities differ in both masks
        (reject, reject) and so merges the left and right sides of a trunk narrower than 15 px into
        one contour when one of them is weak; "text" (default): the reading of the text's own
        example (``TABLE_2_4_TEXT``, only (accept, accept) accepts).
    """

    d_th: float = 15.0  # pixels
    parallel_th: float = np.pi / 12  # radians
    mu_th: float = 10.0  # grey levels
    sigma_th: float = 5.0  # grey levels
    sigma_thr: float = 3.0  # grey levels
    band_offset: int = 1  # pixels
    band_width: int = 3  # pixels
    end_fit: int = 15  # pixels
    verify: bool = True
    table: str = "text"

    def __post_init__(self) -> None:
        if self.table not in ("text", "literal"):
            raise ValueError(f"ProximityParams.table: expected 'text' or 'literal', got {self.table!r}")
        for name in ("d_th", "parallel_th", "mu_th", "sigma_th", "sigma_thr"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise ValueError(f"ProximityParams.{name}: expected a positive number, got {val!r}")


def proximity_distance(s1: np.ndarray, s2: np.ndarray) -> float:
    """Smallest of the eight distances between two contours (figure 2.29).

    Notes
    -----
    d1-d4: Euclidean distances between the four end-point pairs. d5-d8: each end point of one
    contour is projected onto the other; the "corresponding edge point" on the target is taken in
    the same row (the contours are quasi-vertical). If the row lies outside the target's rows the
    distance is infinite, as in the thesis.
    """
    ends1 = np.array([s1[0], s1[-1]])
    ends2 = np.array([s2[0], s2[-1]])
    d = np.hypot(*(ends1[:, None, :] - ends2[None, :, :]).reshape(-1, 2).T)
    best = float(d.min())
    for src, tgt in ((ends1, s2), (ends2, s1)):
        v0, v1 = tgt[0, 1], tgt[-1, 1]
        for pt in src:
            if v0 <= pt[1] <= v1:
                best = min(best, abs(float(sample_rows(tgt, np.array([pt[1]]))[0]) - pt[0]))
    return best


def _proximity_distances(contours: list[np.ndarray], ii: np.ndarray, jj: np.ndarray, tables) -> np.ndarray:
    """:func:`proximity_distance` of the pairs (ii[m], jj[m]) at once (the same operations: the
    end-point distances by np.hypot, the same-row points by np.interp on the row tables, which
    for integer rows gives what the per-contour table gives; ``tables`` from :func:`landmarks._linking.row_tables`)."""
    keys, ur = tables
    xp = keys.astype(np.float64)
    tops = np.array([c[0] for c in contours])
    bots = np.array([c[-1] for c in contours])
    first = np.searchsorted(keys, np.arange(len(contours)) * _ROW_KEY)  # each contour's first row entry
    lastk = keys[np.searchsorted(keys, (np.arange(len(contours)) + 1) * _ROW_KEY) - 1]
    ends_i, ends_j = (tops[ii], bots[ii]), (tops[jj], bots[jj])
    best = np.full(ii.size, np.inf)
    for a in ends_i:
        for b in ends_j:
            best = np.minimum(best, np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]))  # d1-d4
    slow = np.zeros(ii.size, bool)
    for src, t in ((ends_i, jj), (ends_j, ii)):  # d5-d8: an end point against the other contour's row
        for pt in src:
            ok = (tops[t, 1] <= pt[:, 1]) & (pt[:, 1] <= bots[t, 1])
            x = t * _ROW_KEY + pt[:, 1]
            inside = (x >= keys[first[t]]) & (x <= lastk[t])  # within that contour's own table
            slow |= ok & ~inside  # contour not ordered top to bottom: per pair below
            q = ok & inside
            if q.any():
                best[q] = np.minimum(best[q], np.abs(np.interp(x[q], xp, ur) - pt[q, 0]))
    for m in np.flatnonzero(slow):
        best[m] = proximity_distance(contours[ii[m]], contours[jj[m]])
    return best


def weak_contours(
    contours: list[np.ndarray], cdm: np.ndarray, labelmap: np.ndarray | None, p: ProximityParams,
    tables=None,
) -> np.ndarray:
    """Weak/strong classification of contours (section 2.7.4, tests 1-3).

    Parameters
    ----------
    contours : list of ndarray (N, 2)
    cdm : ndarray (H, W) float in [0, 1]
        Colour distance map.
    labelmap : ndarray (H, W) bool or None
        Collision map of the bands (pixels of all contours).
    p : ProximityParams
    tables : tuple, optional
        :func:`landmarks._linking.row_tables` of ``contours``, if already known.

    Returns
    -------
    ndarray of bool
        True where the contour is weak.

    Notes
    -----
    1. R_l and R_r, the suitable bands on each side (2.6.2), of every contour in one
       :func:`landmarks._bands.band_stats_batch` call.
    2. sigma_Rw: for every distinct row of every contour, the standard deviation of the strip of
       2 (o + w) - 1 pixels centred on the contour's column in that row; mean over the contour's
       rows. Choice: the thesis does not define R_w, "across" the contour, beyond figure 2.30;
       within-row spread is what distinguishes a contour between two similar regions (small)
       from one between two different regions (large).
    3. Weak if test 1 (|mu_l - mu_r| < mu_th and max(sigma_l, sigma_r) < sigma_th), test 2
       (sigma_Rw below both sigma_l and sigma_r) or test 3 (sigma_Rw < sigma_thr), and both bands
       have pixels.
    """
    n = len(contours)
    if n == 0:
        return np.zeros(0, bool)
    H, W = cdm.shape
    o, w = p.band_offset, p.band_width
    mu, sd, cnt = band_stats_batch([c for c in contours for _ in (0, 1)], [-1, 1] * n, labelmap, cdm, o, w)
    mu_l, mu_r, sd_l, sd_r = mu[0::2], mu[1::2], sd[0::2], sd[1::2]
    half = o + w - 1
    tables = row_tables(contours) if tables is None else tables
    if tables is not None:  # integer rows: the rows are the table's, sample_rows there is its mean u
        keys, ur = tables
        own, rows = np.divmod(keys, _ROW_KEY)
        sel = rows < H
        own, rows, uc = own[sel], rows[sel], np.round(ur[sel]).astype(np.int64)
    else:
        rows_all, uc_all, owner = [], [], []
        for k, c in enumerate(contours):
            v = np.round(c[:, 1]).astype(np.int64)
            rows = np.unique(v[(v >= 0) & (v < H)])
            rows_all.append(rows)
            uc_all.append(np.round(sample_rows(c, rows)).astype(np.int64))
            owner.append(np.full(rows.size, k, np.int64))
        rows = np.concatenate(rows_all)
        uc = np.concatenate(uc_all)
        own = np.concatenate(owner)
    cols = np.clip(uc[:, None] + np.arange(-half, half + 1)[None, :], 0, W - 1)
    strip = cdm[rows[:, None], cols].astype(np.float64) * 255.0
    nrow = np.bincount(own, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        sd_w = np.bincount(own, weights=strip.std(axis=1), minlength=n) / nrow  # mean over rows
    t1 = (np.abs(mu_l - mu_r) < p.mu_th) & (np.maximum(sd_l, sd_r) < p.sigma_th)  # test 1
    t2 = (sd_w < sd_l) & (sd_w < sd_r)  # test 2
    t3 = sd_w < p.sigma_thr  # test 3
    return (cnt[0::2] > 0) & (cnt[1::2] > 0) & (t1 | t2 | t3)


def _extend(longest: np.ndarray, v_top: float, v_bot: float, n_fit: int) -> np.ndarray:
    """Extend a contour to rows v_top..v_bot along its end directions (gap interpolation)."""
    parts = []
    if v_top < longest[0, 1] - 0.5:
        d = end_direction(longest, "top", n=n_fit)
        rows = np.arange(np.ceil(v_top), longest[0, 1])
        if abs(d[1]) > 1e-6 and rows.size:
            t = (rows - longest[0, 1]) / d[1]
            parts.append(np.column_stack([np.round(longest[0, 0] + t * d[0]), rows]))
    parts.append(longest)
    if v_bot > longest[-1, 1] + 0.5:
        d = end_direction(longest, "bottom", n=n_fit)
        rows = np.arange(longest[-1, 1] + 1, np.floor(v_bot) + 1)
        if abs(d[1]) > 1e-6 and rows.size:
            t = (rows - longest[-1, 1]) / d[1]
            parts.append(np.column_stack([np.round(longest[-1, 0] + t * d[0]), rows]))
    return np.concatenate(parts, axis=0)


def group_proximity(
    contours: list[np.ndarray],
    cdm: np.ndarray,
    mask_intensity: np.ndarray | None = None,
    mask_cdm: np.ndarray | None = None,
    params: ProximityParams | None = None,
) -> list[np.ndarray]:
    """Group close, parallel contours into one (thesis section 2.7.4).

    Parameters
    ----------
    contours : list of ndarray (N, 2)
    cdm : ndarray (H, W) float in [0, 1]
        Colour distance map.
    mask_intensity, mask_cdm : ndarray (H, W) int8, optional
        Edge classification masks.
    params : ProximityParams, optional

    Returns
    -------
    list of ndarray (N, 2)

    Notes
    -----
    1. Proximity: the smallest of the eight distances (figure 2.29) below ``d_th`` (15 px).
    2. Parallelism: orientation difference of the end-point lines below ``parallel_th`` and the
       row ranges overlap.
    3. Regional verification: at least one contour weak (tests 1-3, sigma_th = 5,
       sigma_thr = 3); polarity decisions of table 2.2 for both masks combined by table 2.4.
    4. Equivalence sets (union-find) are represented by their longest contour, extended along its
       end directions to the rows covered by the set (gap interpolation).

    References
    ----------
    Ali (2010), section 2.7.4, tables 2.2 and 2.4, figures 2.28-2.31.
    """
    p = params or ProximityParams()
    n = len(contours)
    if n < 2:
        return list(contours)
    cdm = np.asarray(cdm)
    tops = np.array([c[0] for c in contours])
    bots = np.array([c[-1] for c in contours])
    vec = bots - tops
    ang = np.arctan2(vec[:, 0], np.maximum(vec[:, 1], 1e-9))  # angle from the vertical
    vt, vb = tops[:, 1], bots[:, 1]
    overlap = (np.minimum(vb[:, None], vb[None, :]) - np.maximum(vt[:, None], vt[None, :])) >= 0
    parallel = np.abs(ang[:, None] - ang[None, :]) < p.parallel_th
    # cheap bound: column ranges within d_th
    umin = np.array([c[:, 0].min() for c in contours])
    umax = np.array([c[:, 0].max() for c in contours])
    near = (umin[None, :] - umax[:, None] < p.d_th) & (umin[:, None] - umax[None, :] < p.d_th)
    cand = np.triu(overlap & parallel & near, k=1)
    ii, jj = np.nonzero(cand)
    if ii.size == 0:
        return list(contours)
    labelmap = label_map(contours, cdm.shape) if p.verify else None
    table = TABLE_2_4_TEXT if p.table == "text" else TABLE_2_4
    pol_i = polarities(contours, mask_intensity)
    pol_c = polarities(contours, mask_cdm)
    # proximity (figure 2.29) of every candidate pair first; then the weak / strong tests of all
    # contours taking part in a close pair, in one batch (a pure function of the contour)
    tables = row_tables(contours)
    if tables is not None:  # all pairs at once
        dist = _proximity_distances(contours, ii, jj, tables)
        close = [(i, j) for i, j, d in zip(ii.tolist(), jj.tolist(), dist.tolist()) if d < p.d_th]
    else:
        close = [(i, j) for i, j in zip(ii.tolist(), jj.tolist())
                 if proximity_distance(contours[i], contours[j]) < p.d_th]
    weak_of: dict[int, bool] = {}
    if p.verify and close:
        ks = sorted({k for ij in close for k in ij})
        weak_of = dict(zip(ks, weak_contours([contours[k] for k in ks], cdm, labelmap, p).tolist()))

    def weak(k: int) -> bool:
        return weak_of[k]

    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in close:
        if p.verify:
            if not (weak(i) or weak(j)):
                continue
            # S1 = left, S2 = right of the pair
            a, b = (i, j) if contours[i][:, 0].mean() <= contours[j][:, 0].mean() else (j, i)
            d_int = int(TABLE_2_2[pol_i[b] + 1, pol_i[a] + 1])
            d_col = int(TABLE_2_2[pol_c[b] + 1, pol_c[a] + 1])
            if int(table[d_int, d_col]) != ACCEPT:
                continue
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[rj] = ri
    groups: dict[int, list[int]] = {}
    for k in range(n):
        groups.setdefault(find(k), []).append(k)
    out = []
    for g in groups.values():
        if len(g) == 1:
            out.append(contours[g[0]])
            continue
        longest = max(g, key=lambda k: (contours[k].shape[0], contour_length(contours[k])))
        v_top = min(contours[k][0, 1] for k in g)
        v_bot = max(contours[k][-1, 1] for k in g)
        out.append(_extend(contours[longest], v_top, v_bot, p.end_fit))
    return out
