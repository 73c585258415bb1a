"""Geometry of a pair of contours for symmetry grouping (thesis sections 2.7.5.1 and 2.7.5.3, Eq. 2.27)."""

from __future__ import annotations

import numpy as np

from landmarks._linking import _ROW_KEY, end_directions, row_table, row_tables

__all__ = ["symmetry_strength", "contour_features", "pair_measures", "ExtendedTable"]


def symmetry_strength(AR, d_theta, d_l, d_e, d_sk, d_or, L_s, d_d, d_al):
    """Symmetry strength S of a pair (Eq. 2.27).

    S = 2 AR - 40 d_theta - 20 d_l - 5 d_e - 3 d_sk + d_or L_s - d_d - d_al
    (angles in radians, lengths in pixels).
    """
    return 2 * AR - 40 * d_theta - 20 * d_l - 5 * d_e - 3 * d_sk + d_or * L_s - d_d - d_al  # Eq. 2.27


def _unit(v):
    n = np.hypot(v[..., 0], v[..., 1])
    return v / np.maximum(n, 1e-12)[..., None]


def _angle(a, b):
    d = np.clip(a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1], -1.0, 1.0)
    return np.arccos(d)


def _line_intersect(p, d, q, e):
    """Intersection of lines p + s d and q + t e; returns (point, s, t, parallel)."""
    cross = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    par = np.abs(cross) < 1e-9
    cs = np.where(par, 1.0, cross)
    w = q - p
    s = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / cs
    t = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / cs
    return p + s[..., None] * d, s, t, par


def _extended_u(c: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """u of contour c at rows; outside its rows extended along its end-point line (2.7.5.2)."""
    vr, ur = row_table(c)
    out = np.interp(rows, vr, ur)
    d = c[-1] - c[0]
    slope = d[0] / d[1] if abs(d[1]) > 1e-9 else 0.0
    above = rows < vr[0]
    below = rows > vr[-1]
    out[above] = ur[0] + (rows[above] - vr[0]) * slope
    out[below] = ur[-1] + (rows[below] - vr[-1]) * slope
    return out


def _extended_u_batch(contours: list[np.ndarray], rows: np.ndarray) -> np.ndarray:
    """(n, R): :func:`_extended_u` of every contour at the same rows, in one pass when the contours'
    rows are integers (:func:`landmarks._linking.row_tables`; np.interp at integer rows on the
    concatenated tables, keys k _ROW_KEY + v, does what it does on each contour's own table), else
    contour by contour."""
    tables = row_tables(contours) if rows.size and rows[0] >= 0 and rows[-1] < _ROW_KEY else None
    if tables is None:
        return np.stack([_extended_u(c, rows) for c in contours])
    keys, ur = tables
    n = len(contours)
    k = np.arange(n, dtype=np.int64)
    lo = np.searchsorted(keys, k * _ROW_KEY)  # each contour's first and last table entry
    hi = np.searchsorted(keys, (k + 1) * _ROW_KEY) - 1
    v0, v1 = (keys[lo] - k * _ROW_KEY).astype(np.float64), (keys[hi] - k * _ROW_KEY).astype(np.float64)
    q = (k * _ROW_KEY).astype(np.float64)[:, None] + np.clip(rows[None, :], v0[:, None], v1[:, None])
    out = np.interp(q.ravel(), keys.astype(np.float64), ur).reshape(n, rows.size)
    d = np.array([c[-1] - c[0] for c in contours])
    steep = np.abs(d[:, 1]) > 1e-9
    slope = np.where(steep, d[:, 0] / np.where(steep, d[:, 1], 1.0), 0.0)[:, None]
    # outside its rows: extended along the end-point line, as _extended_u
    out = np.where(rows[None, :] < v0[:, None], ur[lo][:, None] + (rows[None, :] - v0[:, None]) * slope, out)
    return np.where(rows[None, :] > v1[:, None], ur[hi][:, None] + (rows[None, :] - v1[:, None]) * slope, out)


def _max_skews(contours: list[np.ndarray]) -> np.ndarray:
    """Skew of every contour: the largest distance of its points to the straight line joining its
    end points (pixels; 0 for a contour whose end points coincide), maxima by reduceat."""
    m = np.array([c.shape[0] for c in contours], np.int64)
    allc = np.concatenate(contours)
    first = np.cumsum(m) - m
    c0, d = allc[first], allc[first + m - 1] - allc[first]
    nrm = np.hypot(d[:, 0], d[:, 1])
    g = np.repeat(np.arange(len(contours)), m)
    rel = allc - c0[g]
    with np.errstate(invalid="ignore", divide="ignore"):
        dist = np.abs(rel[:, 0] * d[g, 1] - rel[:, 1] * d[g, 0]) / nrm[g]
    return np.where(nrm == 0, 0.0, np.maximum.reduceat(dist, first))


class ExtendedTable:
    """u of every contour, extended along its end-point line (2.7.5.2), at every integer row of
    [v_lo, v_hi], with row-wise cumulative sums: the batch form of :func:`_extended_u`."""

    def __init__(self, contours: list[np.ndarray]):
        self.v_lo = int(np.floor(min(float(c[0, 1]) for c in contours)))
        self.v_hi = int(np.ceil(max(float(c[-1, 1]) for c in contours)))
        rows = np.arange(self.v_lo, self.v_hi + 1, dtype=np.float64)
        self.u = _extended_u_batch(contours, rows)  # (n, R)
        self.cs = np.zeros((len(contours), rows.size + 1))
        np.cumsum(self.u, axis=1, out=self.cs[:, 1:])

    def at(self, k: int, rows: np.ndarray) -> np.ndarray:
        return self.u[k, rows - self.v_lo]

    def mean_difference(self, i: np.ndarray, j: np.ndarray, r0: np.ndarray, r1: np.ndarray) -> np.ndarray:
        """mean over rows r0..r1 (inclusive) of u_j - u_i, per pair."""
        a, b = r0 - self.v_lo, r1 - self.v_lo + 1
        sj = self.cs[j, b] - self.cs[j, a]
        si = self.cs[i, b] - self.cs[i, a]
        return (sj - si) / (b - a)


def contour_features(contours: list[np.ndarray], end_fit: int = 15) -> list[dict]:
    """Per-contour quantities of :func:`pair_measures`: the unit directions of the ``end_fit``
    pixels at each end (``"top"``, ``"bottom"``, for delta_e) and the skew (``"skew"``, pixels)."""
    bottom = end_directions(contours, "bottom", n=end_fit)
    top = end_directions(contours, "top", n=end_fit)
    skew = _max_skews(contours).tolist()
    return [{"bottom": bottom[k], "top": top[k], "skew": skew[k]} for k in range(len(contours))]


def pair_measures(contours: list[np.ndarray], ii: np.ndarray, jj: np.ndarray, feats: list[dict],
                  table: "ExtendedTable", p: "SymmetryParams") -> tuple[np.ndarray, dict]:
    """All geometric attributes of many contour pairs, the quantities of Eq. 2.27, the symbolic
    rules and constraints 1-7 (section 2.7.5.1).

    Parameters
    ----------
    contours : list of ndarray (N, 2)
    ii, jj : ndarray (M,) int
        Left and right contour of each pair.
    feats : list of dict
        :func:`contour_features` of every contour.
    table : ExtendedTable
        Extended u of every contour at every row.
    p : SymmetryParams

    Returns
    -------
    ok : ndarray (M,) bool
        The pair passes the symbolic rules (covered / overlapped, L junction) and constraints 1-7.
    m : dict of ndarray (M,)
        ``theta_oa`` (rad), ``Ss`` (axis segment, px), ``separated`` (the projections do not
        overlap), ``junction_L``, ``proj1``, ``proj2`` (fractions of each contour's projection
        inside Ss), ``l1``, ``l2`` (px), and ``L_s``, ``d_d``, ``AR``, ``d_theta``, ``d_l``,
        ``d_e``, ``d_sk``, ``d_al``, ``d_or``, ``S`` (Eq. 2.27); ``r0``, ``r1``, the first and last
        row of the region (int).

    Notes
    -----
    Section 2.7.5.1: each contour is the straight segment between its end points P1 (top),
    P2 (bottom) and P3, P4. The axis Ls is the angle bisector through the intersection Pc with
    direction v_i1 + v_i2 (both unit vectors oriented downwards, the inner bisector); for
    parallel lines it is the equidistant line. theta_oa is the angle between the lines; Ss is the
    overlap of the end points' projections on the axis. Section 2.7.5.3: L_s is the distance
    between the axis's intersections with the lines P1P3 and P2P4; delta_d is the mean
    horizontal distance of the extended contours over the union of their rows (absolute value,
    from row-wise cumulative sums); delta_or = min(l1'/l1, l2'/l2) with l' the part of each
    contour's projection inside Ss.
    """
    tops = np.array([c[0] for c in contours])
    bots = np.array([c[-1] for c in contours])
    P1, P2, P3, P4 = tops[ii], bots[ii], tops[jj], bots[jj]
    d1, d2 = P2 - P1, P4 - P3
    l1, l2 = np.hypot(d1[:, 0], d1[:, 1]), np.hypot(d2[:, 0], d2[:, 1])
    u1, u2 = _unit(d1), _unit(d2)
    theta_oa = _angle(u1, u2)  # angle between the two lines
    Pc, s, t, par = _line_intersect(P1, u1, P3, u2)
    a = _unit(u1 + u2)  # inner angle bisector
    lpar = par | (theta_oa < 1e-6)
    mid = 0.5 * (0.5 * (P1 + P2) + 0.5 * (P3 + P4))
    origin = np.where(lpar[:, None], mid, Pc)
    with np.errstate(divide="ignore", invalid="ignore"):
        f1 = np.where(l1 > 0, s / np.where(l1 > 0, l1, 1.0), np.nan)
        f2 = np.where(l2 > 0, t / np.where(l2 > 0, l2, 1.0), np.nan)
    in1 = (f1 >= 0.0) & (f1 <= 1.0)
    in2 = (f2 >= 0.0) & (f2 <= 1.0)
    junction_L = lpar | ~(in1 | in2)
    tp = [np.einsum("ij,ij->i", P - origin, a) for P in (P1, P2, P3, P4)]
    lo1, hi1 = np.minimum(tp[0], tp[1]), np.maximum(tp[0], tp[1])
    lo2, hi2 = np.minimum(tp[2], tp[3]), np.maximum(tp[2], tp[3])
    Ss = np.maximum(0.0, np.minimum(hi1, hi2) - np.maximum(lo1, lo2))
    separated = Ss <= 0
    proj1 = np.where(hi1 > lo1, Ss / np.where(hi1 > lo1, hi1 - lo1, 1.0), 0.0)
    proj2 = np.where(hi2 > lo2, Ss / np.where(hi2 > lo2, hi2 - lo2, 1.0), 0.0)
    # L_s: axis against the lines joining corresponding end points (P1-P3 top, P2-P4 bottom)
    pit, _, _, par_t = _line_intersect(origin, a, P1, _unit(P3 - P1))
    pib, _, _, par_b = _line_intersect(origin, a, P2, _unit(P4 - P2))
    L_s = np.where(par_t | par_b, Ss, np.hypot(*(pit - pib).T))  # L_s = norm(p_it - p_ib)
    r0 = np.floor(np.minimum(P1[:, 1], P3[:, 1])).astype(np.int64)
    r1 = np.ceil(np.maximum(P2[:, 1], P4[:, 1])).astype(np.int64)
    d_d = np.abs(table.mean_difference(ii, jj, r0, r1))  # delta_d
    AR = np.where(d_d > 0, L_s / np.where(d_d > 0, d_d, 1.0), 0.0)  # AR = L_s / delta_d
    d_l = np.where(np.maximum(l1, l2) > 0, np.abs(l1 - l2) / np.maximum(np.maximum(l1, l2), 1e-300), 0.0)
    fb = np.array([f["bottom"] for f in feats])
    ft = np.array([f["top"] for f in feats])
    sk = np.array([f["skew"] for f in feats])
    d_e = np.abs(_angle(fb[ii], fb[jj])) + np.abs(_angle(ft[ii], ft[jj]))  # delta_e = |d_e1| + |d_e2|
    d_sk = np.abs(sk[ii] - sk[jj])  # delta_sk = |sk1 - sk2|
    d_al = np.minimum(np.abs(P1[:, 1] - P3[:, 1]), np.abs(P2[:, 1] - P4[:, 1]))  # delta_al
    d_or = np.minimum(proj1, proj2)  # delta_or = min(l1'/l1, l2'/l2)
    S = symmetry_strength(AR, theta_oa, d_l, d_e, d_sk, d_or, L_s, d_d, d_al)
    longer, shorter = np.maximum(l1, l2), np.minimum(l1, l2)
    ok = (
        ~separated  # covered or overlapped
        & junction_L
        & (theta_oa < p.max_opening)  # (1)
        & (Ss > p.min_axis_segment)  # (2)
        & (d_d > p.min_distance)  # (3)
        & (longer > p.min_longer)  # (4)
        & (shorter >= p.min_length_ratio * longer)  # (5)
        & (np.minimum(proj1, proj2) >= p.min_projection)  # (6)
        & (d_d > 0) & (AR > p.min_aspect)  # (7)
    )
    m = {"theta_oa": theta_oa, "Ss": Ss, "proj1": proj1, "proj2": proj2, "l1": l1, "l2": l2, "L_s": L_s,
         "d_d": d_d, "AR": AR, "d_theta": theta_oa, "d_l": d_l, "d_e": d_e, "d_sk": d_sk, "d_al": d_al,
         "d_or": d_or, "S": S, "r0": r0, "r1": r1, "separated": separated, "junction_L": junction_L}
    return ok, m
