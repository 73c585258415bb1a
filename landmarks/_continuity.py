"""Edge grouping based on continuity (thesis section 2.7.2, Eq. 2.25/2.26, tables 2.1-2.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks._bands import ACCEPT, REJECT, UNKNOWN, band_stats_batch, label_map, polarities
from landmarks._linking import contour_length, end_directions, interpolate_gap

__all__ = [
    "ContinuityParams",
    "continuity_strength",
    "group_continuity",
    "TABLE_2_2",
    "TABLE_2_3",
]

# Table 2.2 (continuity consistency): rows S2 polarity (neg, indet, pos), columns S1 polarity.
TABLE_2_2 = np.array(
    [
        [ACCEPT, UNKNOWN, REJECT],
        [UNKNOWN, UNKNOWN, UNKNOWN],
        [REJECT, UNKNOWN, ACCEPT],
    ]
)
# Table 2.3 (confirmation of continuities): rows intensity decision, columns colour decision,
# both ordered (accept, unknown, reject). Implemented literally, including reject/reject -> accept.
TABLE_2_3 = np.array(
    [
        [ACCEPT, ACCEPT, ACCEPT],
        [ACCEPT, REJECT, REJECT],
        [ACCEPT, REJECT, ACCEPT],
    ]
)


@dataclass(frozen=True)
class ContinuityParams:
    """Parameters of continuity grouping (thesis section 2.7.2, table 2.1).

    Attributes
    ----------
    l_th : float
        Maximum gap length l (pixels), table 2.1.
    theta_th : float
        Maximum |theta_sd| and |theta_ds| (radians), table 2.1.
    cl_th : float
        Maximum |theta_cl| (radians), table 2.1.
    c_th : float
        Initial continuity-strength threshold (dimensionless), table 2.1; halved at every
        iteration down to ``c_min``.
    c_min : float
        Smallest strength threshold (0.1 in the thesis).
    small_gap : float
        Below this gap (pixels) the angle terms are dropped (Eq. 2.26) and the angle constraints
        are not applied (5 px in the thesis).
    mu_th : float
        Threshold on band mean differences, in grey levels of the colour distance map scaled to
        0..255 (10 in the thesis; the map here is in [0, 1] and is scaled by 255).
    band_offset, band_width : int
        Band parameters o and w of section 2.6.2 (pixels).
    band_span : int
        Only the ``band_span`` contour pixels nearest the join form bands R1-R4 (pixels). Choice:
        the thesis does not say how much of each contour forms the bands; colour drifts along
        a trunk, so the part next to the join is the relevant one.
    verify : bool
        Apply the regional verification (band statistics and tables 2.2/2.3). False for the
        Asmar baseline, which uses geometry only.
    max_iterations : int
        Safety bound on the number of iterations.
    """

    l_th: float = 40.0  # pixels
    theta_th: float = np.pi / 4  # radians
    cl_th: float = np.pi / 6  # radians
    c_th: float = 1.5  # dimensionless
    c_min: float = 0.1  # dimensionless
    small_gap: float = 5.0  # pixels
    mu_th: float = 10.0  # grey levels (0..255 scale)
    band_offset: int = 1  # pixels
    band_width: int = 3  # pixels
    band_span: int = 30  # pixels
    verify: bool = True
    max_iterations: int = 50

    def __post_init__(self) -> None:
        for name in ("l_th", "theta_th", "cl_th", "c_th", "c_min", "small_gap", "mu_th"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise ValueError(f"ContinuityParams.{name}: expected a positive number, got {val!r}")
        if self.c_min > self.c_th:
            raise ValueError(
                f"ContinuityParams.c_min ({self.c_min}) must not exceed c_th ({self.c_th})"
            )


# ---------------------------------------------------------------------------------------------
# Geometry of a join (Eq. 2.25 / 2.26)
# ---------------------------------------------------------------------------------------------


def _signed_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Directed angle from a to b (radians, in (-pi, pi]); a, b (..., 2)."""
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    return np.arctan2(cross, dot)


def continuity_strength(theta_sd, theta_ds, l, L_s, L_d, small_gap: float = 5.0):
    """Continuity strength C of a join (Eq. 2.25, Eq. 2.26 for gaps below ``small_gap``).

    Parameters
    ----------
    theta_sd, theta_ds : float or ndarray
        Directed angles (radians).
    l : float or ndarray
        Gap length (pixels); clamped to at least 1 px so that touching contours give a finite C.
    L_s, L_d : float or ndarray
        End-point distances of source and destination contours (pixels).
    small_gap : float
        Gap below which the angle terms are cancelled (Eq. 2.26).

    Returns
    -------
    float or ndarray
        C (dimensionless).

    References
    ----------
    Ali (2010), section 2.7.2, Eq. 2.25 and 2.26.
    """
    theta_sd = np.asarray(theta_sd, dtype=np.float64)
    theta_ds = np.asarray(theta_ds, dtype=np.float64)
    theta_cl = theta_sd + theta_ds  # theta_cl = theta_sd + theta_ds
    lc = np.maximum(np.asarray(l, dtype=np.float64), 1.0)
    m = np.minimum(L_s, L_d)
    c_full = np.exp(-(theta_sd**2 + theta_ds**2 + theta_cl**2)) * m / lc  # Eq. 2.25
    c_small = np.exp(-(theta_cl**2)) * m / lc  # Eq. 2.26
    return np.where(np.asarray(l) < small_gap, c_small, c_full)


def _candidates(contours: list[np.ndarray], p: ContinuityParams, c_th: float, geometry: tuple):
    """All (source, destination, C) joins passing the geometric tests of table 2.1, from
    ``geometry``, the result of :func:`_candidate_geometry` for these contours (an iteration that
    joined nothing leaves the contours as they were; only C_th changes)."""
    ii, jj, C, angles_ok = geometry
    ok = (C > c_th) & angles_ok  # Table 2.1 (C above the threshold; see group_continuity)
    return [(int(i), int(j), float(c)) for i, j, c in zip(ii[ok].tolist(), jj[ok].tolist(), C[ok].tolist())]


def _candidate_geometry(contours: list[np.ndarray], p: ContinuityParams, keys: list[int], feats: dict):
    """Joins of :func:`_candidates` before the strength threshold: (ii, jj, C, angles_ok) of every
    ordered pair passing the gap tests, row-major; angles_ok holds the angle tests of table 2.1.

    ``keys`` holds a number per contour that is never given to another contour; ``feats`` maps
    these numbers to (top direction, bottom direction, end-point length), owned by the caller and
    completed here for the contours not in it yet (their end fits in one batch)."""
    n = len(contours)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, bool))
    if n < 2:
        return empty
    tops = np.array([c[0] for c in contours])
    bots = np.array([c[-1] for c in contours])
    miss = [k for k in range(n) if keys[k] not in feats]
    if miss:
        dt = end_directions([contours[k] for k in miss], "top")
        db = end_directions([contours[k] for k in miss], "bottom")
        for r, k in enumerate(miss):
            feats[keys[k]] = (dt[r], db[r], contour_length(contours[k]))
    feats = [feats[key] for key in keys]
    dtop = np.array([f[0] for f in feats])
    dbot = np.array([f[1] for f in feats])
    lens = np.array([f[2] for f in feats])
    gap = tops[None, :, :] - bots[:, None, :]  # [i, j] = top of j - bottom of i
    l = np.hypot(gap[..., 0], gap[..., 1])
    # the cheap tests of table 2.1 first (gap length; the destination must start below the source's
    # end in top-to-bottom order, allowing the small overlap of pixels in the same row), then the
    # angles and C of the remaining pairs only, in the same (row-major) order
    pre = (l < p.l_th) & (tops[None, :, 1] >= bots[:, None, 1] - 1)
    np.fill_diagonal(pre, False)
    ii, jj = np.nonzero(pre)
    if ii.size == 0:
        return empty
    gap, l = gap[ii, jj], l[ii, jj]
    db, dt = dbot[ii], dtop[jj]
    with np.errstate(invalid="ignore", divide="ignore"):
        vsd = np.where(l[:, None] > 0, gap / l[:, None], db)
    theta_sd = _signed_angle(db, vsd)
    theta_ds = _signed_angle(vsd, dt)
    theta_cl = theta_sd + theta_ds
    C = continuity_strength(theta_sd, theta_ds, l, lens[ii], lens[jj], p.small_gap)
    small = l < p.small_gap
    angles_ok = small | ((np.abs(theta_sd) < p.theta_th) & (np.abs(theta_ds) < p.theta_th) & (np.abs(theta_cl) < p.cl_th))
    return ii, jj, C, angles_ok


def _decision(p1: int, p2: int, table: np.ndarray) -> int:
    return int(table[p2 + 1, p1 + 1])


def _verify_joins(
    cur: list[np.ndarray],
    pairs: list[tuple[int, int]],
    cdm: np.ndarray,
    pol_i: list[int],
    pol_c: list[int],
    labelmap: np.ndarray,
    p: ContinuityParams,
) -> dict:
    """Regional verification of many joins of one iteration (one collision map) at once (2.7.2).

    Parameters
    ----------
    cur : list of ndarray (N, 2)
        The contours of the iteration.
    pairs : list of (int, int)
        Joins (source, destination), indices in ``cur``.
    cdm : ndarray (H, W)
        Colour distance map in [0, 1].
    pol_i, pol_c : list of int
        Polarity of every contour of ``cur`` in the intensity and colour edge masks (2.6.1).
    labelmap : ndarray (H, W) bool
        Collision map of ``cur``.
    p : ContinuityParams

    Returns
    -------
    dict
        (i, j) -> bool, True where the join is accepted.

    Notes
    -----
    1. Polarity decisions of table 2.2 (intensity and colour masks) combined by table 2.3; a join
       not accepted there is rejected without band statistics.
    2. For the remaining joins, the bands R1-R4 (the ``band_span`` pixels of each contour next to
       the join, left and right) of every distinct contour end and R5, R6 of every join's
       interpolated gap are measured in one :func:`landmarks._bands.band_stats_batch` call (means
       and standard deviations of the map scaled to 0..255).
    3. Condition 1: |mu_R1 - mu_R3| and |mu_R2 - mu_R4| below ``mu_th``; condition 2: the same for
       R1 and R3 against R5 and for R2 and R4 against R6; condition 3: sigma_R5 at most
       max(sigma_R1, sigma_R3) and sigma_R6 at most max(sigma_R2, sigma_R4). An empty band (no
       pixels) does not vote.
    """
    out: dict = {}
    todo = []
    for i, j in pairs:
        d_int = _decision(pol_i[i], pol_i[j], TABLE_2_2)
        d_col = _decision(pol_c[i], pol_c[j], TABLE_2_2)
        if int(TABLE_2_3[d_int, d_col]) != ACCEPT:
            out[(i, j)] = False
        else:
            todo.append((i, j))
    if not todo:
        return out
    span = p.band_span
    ends: dict = {}  # (contour index, end) -> row in the batch of its left band (right = +1)
    items: list = []
    sides: list = []
    for i, j in todo:
        for key, part in (((i, "bottom"), None), ((j, "top"), None)):
            if key not in ends:
                c = cur[key[0]]
                part = c[-span:] if key[1] == "bottom" else c[:span]
                ends[key] = len(items)
                items += [part, part]
                sides += [-1, 1]
    joins: dict = {}
    gaps = _interpolate_gaps(np.array([cur[i][-1] for i, _ in todo]), np.array([cur[j][0] for _, j in todo]))
    for (i, j), g in zip(todo, gaps):
        joins[(i, j)] = len(items)
        items += [g, g]
        sides += [-1, 1]
    mu_all, sd_all, _ = band_stats_batch(items, sides, labelmap, cdm, p.band_offset, p.band_width)

    for i, j in todo:
        a, b, r = ends[(i, "bottom")], ends[(j, "top")], joins[(i, j)]
        idx = {1: a, 2: a + 1, 3: b, 4: b + 1, 5: r, 6: r + 1}  # R1, R2 (source), R3, R4, R5, R6
        mu = {k: float(mu_all[v]) for k, v in idx.items()}
        sd = {k: float(sd_all[v]) for k, v in idx.items()}

        def close(x, y):  # |mu_x - mu_y| < mu_th; an empty band (no pixels) does not vote
            return (not np.isfinite(mu[x])) or (not np.isfinite(mu[y])) or abs(mu[x] - mu[y]) < p.mu_th

        def lower(x, y, z):  # sigma_x < max(sigma_y, sigma_z); ties (uniform bands) pass
            if not np.isfinite(sd[x]):
                return True
            ref = np.nanmax([sd[y], sd[z], -np.inf])
            return sd[x] <= ref or not np.isfinite(ref)

        out[(i, j)] = bool(
            close(1, 3) and close(2, 4)  # condition 1
            and close(1, 5) and close(3, 5) and close(2, 6) and close(4, 6)  # condition 2
            and lower(5, 1, 3) and lower(6, 2, 4)  # condition 3
        )
    return out


def _interpolate_gaps(P: np.ndarray, Q: np.ndarray) -> list[np.ndarray]:
    """:func:`landmarks._linking.interpolate_gap` of many point pairs (P[k], Q[k]) at once (the
    same element-wise operations: n = ceil(max |q - p|), round(p + (t / n) (q - p)), t = 1 .. n - 1)."""
    if P.shape[0] == 0:
        return []
    n = np.ceil(np.max(np.abs(Q - P), axis=1)).astype(np.int64)
    m = np.where(n > 1, n - 1, 0)  # pixels strictly between
    g = np.repeat(np.arange(P.shape[0]), m)
    t = (np.arange(int(m.sum())) - np.repeat(np.cumsum(m) - m, m) + 1) / n[g]  # t / n, t = 1 .. n - 1
    pts = np.round(P[g] + t[:, None] * (Q[g] - P[g]))
    return np.split(pts, np.cumsum(m)[:-1])


def _merge(contours: list[np.ndarray], groups: list[list[int]], joins: dict[int, int],
           labelmap: np.ndarray | None = None) -> list[np.ndarray]:
    """One contour per equivalence set (members top to bottom, gaps interpolated). ``labelmap``,
    the collision map of ``contours``, is updated in place to that of the result: a merged
    contour's pixels are its members' and its gaps' (:func:`landmarks._bands.label_map` of the result, without
    redrawing every contour)."""
    out = []
    H, W = labelmap.shape if labelmap is not None else (0, 0)
    for g in groups:
        if len(g) == 1:
            out.append(contours[g[0]])
            continue
        members = sorted(g, key=lambda k: contours[k][0, 1])
        parts = []
        for a, b in zip(members[:-1], members[1:]):
            parts.append(contours[a])
            gap = interpolate_gap(contours[a][-1], contours[b][0])
            parts.append(gap)
            if labelmap is not None and gap.shape[0]:
                gi = np.round(gap).astype(np.int64)
                ok = (gi[:, 0] >= 0) & (gi[:, 0] < W) & (gi[:, 1] >= 0) & (gi[:, 1] < H)
                labelmap[gi[ok, 1], gi[ok, 0]] = True
        parts.append(contours[members[-1]])
        merged = np.concatenate(parts, axis=0)
        order = np.lexsort((merged[:, 0], merged[:, 1]))
        out.append(merged[order])
    return out


def group_continuity(
    contours: list[np.ndarray],
    cdm: np.ndarray | None = None,
    mask_intensity: np.ndarray | None = None,
    mask_cdm: np.ndarray | None = None,
    params: ContinuityParams | None = None,
) -> list[np.ndarray]:
    """Join contours lying on a common quasi-vertical line (thesis section 2.7.2).

    Parameters
    ----------
    contours : list of ndarray (N, 2)
        Contours ordered top to bottom (from :func:`landmarks._linking.link_edges`).
    cdm : ndarray (H, W) float in [0, 1], optional
        Colour distance map, for the band statistics. Required when ``params.verify``.
    mask_intensity, mask_cdm : ndarray (H, W) int8, optional
        Edge classification masks (+1/-1/0) of intensity and colour distance (section 2.6.1).
    params : ContinuityParams, optional

    Returns
    -------
    list of ndarray (N, 2)
        The grouped contours; each joined set is one contour with its gaps filled by straight
        interpolation.

    Notes
    -----
    1. For every ordered pair the join from the bottom of the source to the top of the
       destination (j1/j2 of figure 2.21; the top-top and bottom-bottom joins are the co-circular
       ones and are not considered) gets l, theta_sd, theta_ds, theta_cl and C (Eq. 2.25; Eq. 2.26
       when l < 5 px, without angle constraints). Joins pass when l < l_th, |theta_sd|,
       |theta_ds| < theta_th, |theta_cl| < cl_th (table 2.1) and C > C_th. Choice: the thesis
       prints "C < C_th", but it also says the strongest joins are taken first and the threshold
       is lowered afterwards, which only makes sense for C above the threshold.
    2. Each passing join is verified (unless ``verify`` is False): strong/weak from the means and
       standard deviations of the colour distance map in bands R1-R6 (conditions 1-3 of 2.7.2,
       mu_th), then the polarity decisions of table 2.2 for the intensity and colour edge masks
       combined by table 2.3.
    3. Accepted joins are taken greedily in decreasing C, each end point used once; the
       equivalence sets (union-find) are merged into one contour each.
    4. Iterate; the strength threshold is halved at every iteration down to 0.1, and the process
       stops at the first iteration at the minimum threshold that joins nothing.

    References
    ----------
    Ali (2010), section 2.7.2, Eq. 2.25, 2.26, tables 2.1-2.3, figures 2.21-2.26.
    """
    p = params or ContinuityParams()
    if not isinstance(contours, list):
        raise TypeError(f"contours: expected a list of (N, 2) arrays, got {type(contours).__name__}")
    if p.verify and cdm is None:
        raise ValueError("cdm: the colour distance map is required when params.verify is True")
    cur = [np.asarray(c, dtype=np.float64) for c in contours]
    c_th = p.c_th
    # every contour has a number, a merged contour a new one: the end fits, polarities and
    # verification results of unchanged contours are kept across iterations (the collision map
    # changes only by the few gap pixels of merged joins)
    keys = list(range(len(cur)))
    next_key = len(cur)
    feats: dict = {}  # number -> (top direction, bottom direction, end-point length)
    pols: dict = {}  # number -> (intensity polarity, colour polarity)
    decided: dict = {}  # (number, number) -> verification of the join
    geometry = None  # _candidate_geometry of cur (kept while an iteration joins nothing)
    labelmap = None  # the collision map of cur (gap pixels added after every merge)
    for _ in range(p.max_iterations):
        if geometry is None:
            geometry = _candidate_geometry(cur, p, keys, feats)
        cands = _candidates(cur, p, c_th, geometry)
        if p.verify and cands and labelmap is None:
            labelmap = label_map(cur, cdm.shape)
        cands.sort(key=lambda t: -t[2])
        if p.verify:
            # every candidate join without a cached decision is verified in one batch (pure
            # function of the pair and this iteration's collision map; only the decisions the
            # greedy pass below consults are cached, as with one call per join)
            need = [(i, j) for i, j, _C in cands if (keys[i], keys[j]) not in decided]
            miss = sorted({k for ij in need for k in ij if keys[k] not in pols})
            if miss:
                new_i = polarities([cur[k] for k in miss], mask_intensity)
                new_c = polarities([cur[k] for k in miss], mask_cdm)
                for k, a, b in zip(miss, new_i, new_c):
                    pols[keys[k]] = (a, b)
            pol_i = [pols[key][0] if key in pols else 0 for key in keys]
            pol_c = [pols[key][1] if key in pols else 0 for key in keys]
            fresh = _verify_joins(cur, need, cdm, pol_i, pol_c, labelmap, p)
        used_bot, used_top = set(), set()
        joins: dict[int, int] = {}
        for i, j, _C in cands:
            if i in used_bot or j in used_top:
                continue
            if p.verify:
                key = (keys[i], keys[j])
                if key in decided:
                    ok = decided[key]
                else:
                    ok = fresh[(i, j)]
                    decided[key] = ok
                if not ok:
                    continue
            # avoid cycles: j must not already lead (through joins) to i
            k = j
            cyc = False
            while k in joins:
                k = joins[k]
                if k == i:
                    cyc = True
                    break
            if cyc:
                continue
            joins[i] = j
            used_bot.add(i)
            used_top.add(j)
        if not joins:
            if c_th <= p.c_min:
                break
            c_th = max(c_th / 2.0, p.c_min)
            continue
        # equivalence sets: follow chains from heads
        heads = [k for k in range(len(cur)) if k not in used_top]
        groups = []
        for h in heads:
            g = [h]
            while g[-1] in joins:
                g.append(joins[g[-1]])
            groups.append(g)
        cur = _merge(cur, groups, joins, labelmap)  # marks the gap pixels in the collision map
        keys = [keys[g[0]] if len(g) == 1 else next_key + t for t, g in enumerate(groups)]
        next_key += len(groups)
        geometry = None
        c_th = max(c_th / 2.0, p.c_min)
    return cur
