"""Trunks from stacks of short side pieces paired across the trunk (symmetry between pieces).

NOT IN THE THESIS as a step; it applies the symmetry of section 2.7.5 to the pieces that continuity
grouping (2.7.2) leaves apart. On a trunk under leaves, in shadow against shadowed soil or with
gnarled sides, the edge pixels lie along both sides but in pieces of 10-25 rows: no side reaches the
30 px that symmetry grouping asks of the longer contour (constraint 4), and the Gabor pruning of
2.7.3 drops most of the pieces as weak. Here a piece is joined to the pieces above and below it on
its side only when a partner piece on the other side supports each of them: every left / right pair
of pieces (contours after continuity grouping) that overlap in rows, face each other with the
polarities of a trunk's sides (tables 2.5-2.7) and hold tree colours between them votes for an axis
and a width at its rows; piece pairs stacked over the rows whose votes agree form a trunk, whose
joined sides then pass the same constraints 1-7, interior test and colour check as any pair. The
stacked trunks come after the trunk choice and only where no chosen trunk is; the base refinement
and the learned verification then treat them as any chosen trunk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks._bands import ACCEPT, polarities
from landmarks._pair_measures import ExtendedTable, _extended_u, contour_features, pair_measures
from landmarks._symmetry import SymmetricPair, SymmetryParams
from landmarks._symmetry_checks import (TABLE_2_5, TABLE_2_6, TABLE_2_7, _color_fractions, _interior_rejects,
                                        tree_row_counts, verify_pair)

__all__ = ["StackParams", "piece_votes", "stack_votes", "stacked_pairs", "add_stacked"]


@dataclass(frozen=True)
class StackParams:
    """Parameters of the trunks made of stacked piece pairs (not in the thesis).

    Attributes
    ----------
    enabled : bool
        Look for stacked trunks (``run_detector``, after the trunk choice; False: the thesis's
        grouping alone).
    min_rows : float
        A piece spans at least this many rows (pixels).
    max_lean : float
        A piece's end-point line is within this angle of the vertical (radians).
    min_overlap : float
        The two pieces of a pair share at least this fraction of the shorter one's rows
        (dimensionless) ...
    min_overlap_rows : float
        ... and at least this many rows (pixels) ...
    min_vote_rows : float
        ... and at least this fraction of the pair's width (dimensionless).
    max_width : float
        A pair is at most this fraction of the image width wide (dimensionless); the width is at
        least ``SymmetryParams.min_distance``.
    max_gap : float
        Two votes stack when the gap between their rows is at most this fraction of the shorter
        one's rows (more rows of evidence than of gap) ...
    side_tol : float
        ... each side of the lower one lies within this fraction of the larger width ...
    side_tol_px : float
        ... plus this many pixels of the upper one's side prolonged along the pieces' mean
        slope ...
    width_tol : float
        ... and their widths differ by at most this fraction of the larger (dimensionless).
    min_votes : int
        A stack holds at least this many piece pairs.
    min_cover : float
        Each side's pieces cover at least this fraction of the stack's rows (dimensionless), and
        at least ``SymmetryParams.min_longer`` rows.
    min_aspect : float
        A stack's rows are at least this many times its width (dimensionless): it holds more
        than one or two votes' worth of evidence.
    """

    enabled: bool = True
    min_rows: float = 5.0  # pixels
    max_lean: float = np.pi / 6  # radians
    min_overlap: float = 0.5  # dimensionless
    min_overlap_rows: float = 4.0  # pixels
    max_width: float = 0.25  # fraction of the image width
    max_gap: float = 1.0  # dimensionless (of the shorter vote's rows)
    side_tol: float = 0.25  # widths
    side_tol_px: float = 3.0  # pixels
    min_vote_rows: float = 0.25  # widths
    width_tol: float = 0.25  # dimensionless
    min_votes: int = 2
    min_cover: float = 0.5  # dimensionless
    min_aspect: float = 3.0  # dimensionless

    def __post_init__(self) -> None:
        for name in ("min_rows", "max_lean", "min_aspect", "min_overlap_rows", "max_gap", "side_tol", "side_tol_px",
                     "width_tol", "min_vote_rows"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"StackParams.{name}: expected a finite number >= 0, got {v!r}")
        for name in ("min_overlap", "max_width", "min_cover"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"StackParams.{name}: expected a fraction in [0, 1], got {v!r}")
        if not isinstance(self.min_votes, (int, np.integer)) or isinstance(self.min_votes, bool) or self.min_votes < 1:
            raise ValueError(f"StackParams.min_votes: expected an integer >= 1, got {self.min_votes!r}")


def _line_fits(contours: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares u = a + b v of every contour (a at v = 0; b = 0 for a single row)."""
    m = np.array([c.shape[0] for c in contours], np.int64)
    allc = np.concatenate(contours)
    g = np.repeat(np.arange(len(contours)), m)
    n = m.astype(np.float64)
    su, sv = np.bincount(g, allc[:, 0]), np.bincount(g, allc[:, 1])
    mu, mv = su / n, sv / n
    dv = allc[:, 1] - mv[g]
    svv = np.bincount(g, dv * dv)
    suv = np.bincount(g, dv * (allc[:, 0] - mu[g]))
    b = np.where(svv > 1e-9, suv / np.where(svv > 1e-9, svv, 1.0), 0.0)
    return mu - b * mv, b


class _LineTable:
    """u of lines u = a + b v at every integer row of [v_lo, v_hi], as ``ExtendedTable.u`` holds a
    contour's extended u (what :func:`landmarks._symmetry_checks._color_fractions` reads)."""

    def __init__(self, a: np.ndarray, b: np.ndarray, v_lo: int, v_hi: int):
        self.v_lo = int(v_lo)
        self.u = a[:, None] + b[:, None] * np.arange(self.v_lo, int(v_hi) + 1, dtype=np.float64)[None, :]


def piece_votes(contours: list[np.ndarray], cdm: np.ndarray, mask_intensity: np.ndarray | None,
                mask_cdm: np.ndarray | None, params: StackParams | None = None,
                symmetry: SymmetryParams | None = None) -> dict:
    """Every pair of pieces that faces each other like a trunk's two sides, with its vote.

    Parameters
    ----------
    contours : list of ndarray (N, 2)
        The contours symmetry grouping takes ((u, v) pixels, top to bottom).
    cdm : ndarray (H, W)
        Colour distance map in [0, 1].
    mask_intensity, mask_cdm : ndarray (H, W) int8 or None
        Edge classification masks (section 2.6.1).
    params : StackParams, optional
    symmetry : SymmetryParams, optional
        Its colour threshold and fraction, width floor (``min_distance``) and opening angle.

    Returns
    -------
    dict of ndarray (M,)
        ``i``, ``j`` (left and right contour), ``r0``, ``r1`` (their common rows), ``v`` (the
        middle row), ``c`` (the axis u there), ``w`` (the width there, pixels) and ``s`` (the
        pieces' mean slope du / dv).

    Notes
    -----
    1. Pieces: contours spanning at least ``min_rows`` rows within ``max_lean`` of the vertical;
       a least-squares line u = a + b v each.
    2. Pairs (i left of j) sharing at least ``min_overlap`` of the shorter piece's rows and
       ``min_overlap_rows``, whose lines open by less than ``max_opening`` and lie between
       ``min_distance`` and ``max_width`` of the image width apart at the middle common row.
    3. Tables 2.5-2.7 on the pieces' polarities accept the pair, and at least
       ``color_fraction`` of the region between them over the common rows is tree-coloured
       (the colour check of 2.7.5.2).
    """
    p = params or StackParams()
    sp = symmetry or SymmetryParams()
    empty = {k: np.zeros(0, np.int64 if k in ("i", "j", "r0", "r1") else np.float64)
             for k in ("i", "j", "r0", "r1", "v", "c", "w", "s")}
    if not contours:
        return empty
    tops = np.array([c[0] for c in contours])
    bots = np.array([c[-1] for c in contours])
    d = bots - tops
    rows = d[:, 1]
    lean = np.arctan2(np.abs(d[:, 0]), np.maximum(rows, 1e-9))
    piece = np.flatnonzero((rows >= p.min_rows) & (lean <= p.max_lean))
    if piece.size < 2:
        return empty
    a, b = _line_fits([contours[k] for k in piece])
    t0, t1 = tops[piece, 1], bots[piece, 1]
    lo = np.maximum(t0[:, None], t0[None, :])
    hi = np.minimum(t1[:, None], t1[None, :])
    ov = hi - lo
    need = np.maximum(p.min_overlap * np.minimum(rows[piece][:, None], rows[piece][None, :]), p.min_overlap_rows)
    vm = 0.5 * (lo + hi)
    ui = a[:, None] + b[:, None] * vm  # [left, right] u of the left piece at the middle row
    uj = a[None, :] + b[None, :] * vm
    w = uj - ui
    W = cdm.shape[1]
    ok = (ov >= need) & (ov >= p.min_vote_rows * w) & (w >= max(sp.min_distance, 1.0)) & (w <= p.max_width * W)
    ok &= np.abs(np.arctan(b)[:, None] - np.arctan(b)[None, :]) < sp.max_opening
    pi, pj = np.nonzero(ok)
    if pi.size == 0:
        return empty
    pol_i = np.array(polarities([contours[k] for k in piece], mask_intensity))
    pol_c = np.array(polarities([contours[k] for k in piece], mask_cdm))
    acc = TABLE_2_7[TABLE_2_6[pol_i[pi] + 1, pol_i[pj] + 1], TABLE_2_5[pol_c[pi] + 1, pol_c[pj] + 1]] == ACCEPT
    pi, pj = pi[acc], pj[acc]
    if pi.size == 0:
        return empty
    r0 = np.ceil(lo[pi, pj]).astype(np.int64)
    r1 = np.floor(hi[pi, pj]).astype(np.int64)
    # the region between the two lines over the common rows (the colour check of 2.7.5.2)
    table = _LineTable(a, b, int(r0.min()), int(r1.max()))
    frac = _color_fractions(pi, pj, r0, r1, table, tree_row_counts(cdm, sp.color_threshold))
    keep = frac >= sp.color_fraction
    pi, pj, r0, r1 = pi[keep], pj[keep], r0[keep], r1[keep]
    v = vm[pi, pj]
    return {"i": piece[pi], "j": piece[pj], "r0": r0, "r1": r1, "v": v,
            "c": 0.5 * (ui[pi, pj] + uj[pi, pj]), "w": w[pi, pj], "s": 0.5 * (b[pi] + b[pj])}


def stack_votes(votes: dict, params: StackParams | None = None) -> list[np.ndarray]:
    """Groups of votes stacked over the rows with one axis and one width.

    Parameters
    ----------
    votes : dict
        :func:`piece_votes`.
    params : StackParams, optional

    Returns
    -------
    list of ndarray of int
        Indices into the votes, one array per stack of at least ``min_votes``.

    Notes
    -----
    Two votes a and b agree when the gap between their common rows is at most ``max_gap`` of the
    shorter one's rows, each side of b (the axis -/+ half the width) lies within ``side_tol`` of the
    larger width plus ``side_tol_px`` of a's side prolonged to b's middle row along their mean
    slope, and their widths differ by at most
    ``width_tol`` of the larger. A stack is a connected set of agreeing votes.
    """
    p = params or StackParams()
    n = votes["v"].size
    if n < p.min_votes:
        return []
    v, c, w, s, r0, r1 = (votes[k] for k in ("v", "c", "w", "s", "r0", "r1"))
    wm = np.maximum(w[:, None], w[None, :])
    h = (r1 - r0).astype(np.float64)
    gap = np.maximum(r0[None, :] - r1[:, None], r0[:, None] - r1[None, :])
    dv = v[None, :] - v[:, None]
    slope = 0.5 * (s[:, None] + s[None, :])
    tol = p.side_tol * wm + p.side_tol_px
    left, right = c - 0.5 * w, c + 0.5 * w
    agree = ((gap <= p.max_gap * np.minimum(h[:, None], h[None, :]))
             & (np.abs(left[None, :] - left[:, None] - slope * dv) <= tol)
             & (np.abs(right[None, :] - right[:, None] - slope * dv) <= tol)
             & (np.abs(w[:, None] - w[None, :]) <= p.width_tol * wm))
    np.fill_diagonal(agree, False)
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    k, lab = connected_components(csr_matrix(agree), directed=False)
    sizes = np.bincount(lab, minlength=k)
    return [np.flatnonzero(lab == g) for g in np.flatnonzero(sizes >= p.min_votes)]


def _side(contours: list[np.ndarray], ids: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """One side of a stack: its pieces, those in the most votes (then the longest) first, each kept
    unless it shares more than half of its rows with a piece kept before; joined in row order."""
    k, n = np.unique(ids, return_counts=True)
    order = sorted(zip(k.tolist(), n.tolist()), key=lambda q: (-q[1], -contours[q[0]].shape[0]))
    kept: list[int] = []
    for q, _ in order:
        t0, t1 = contours[q][0, 1], contours[q][-1, 1]
        shared = sum(max(0.0, min(t1, contours[r][-1, 1]) - max(t0, contours[r][0, 1])) for r in kept)
        if shared <= 0.5 * (t1 - t0):
            kept.append(q)
    c = np.concatenate([contours[q] for q in kept])
    return c[np.lexsort((c[:, 0], c[:, 1]))], kept


def _rows_covered(contours: list[np.ndarray], ids: list[int]) -> float:
    iv = sorted((contours[k][0, 1], contours[k][-1, 1]) for k in ids)
    tot, cur0, cur1 = 0.0, iv[0][0], iv[0][1]
    for a, b in iv[1:]:
        if a > cur1:
            tot += cur1 - cur0
            cur0, cur1 = a, b
        else:
            cur1 = max(cur1, b)
    return tot + cur1 - cur0


def stacked_pairs(pieces: list[np.ndarray], contours: list[np.ndarray], cdm: np.ndarray,
                  mask_intensity: np.ndarray | None, mask_cdm: np.ndarray | None, params: StackParams | None = None,
                  symmetry: SymmetryParams | None = None) -> list[SymmetricPair]:
    """Potential trunks made of stacked piece pairs (see the module's docstring).

    Parameters
    ----------
    pieces : list of ndarray (N, 2)
        The contours the pieces are taken from ((u, v) pixels, top to bottom).
    contours : list of ndarray (N, 2)
        The contours symmetry grouping takes, for the interior test.
    cdm : ndarray (H, W)
        Colour distance map in [0, 1].
    mask_intensity, mask_cdm : ndarray (H, W) int8 or None
        Edge classification masks.
    params : StackParams, optional
    symmetry : SymmetryParams, optional
        The checks every stacked pair passes, as symmetry grouping's pairs.

    Returns
    -------
    list of SymmetricPair
        Sorted by decreasing strength; side ids are negative (-2, -3, ...: no contour of the
        input), so that the trunk choice does not see two stacks as sharing a side.

    Notes
    -----
    1. Votes of the piece pairs (:func:`piece_votes`) and their stacks (:func:`stack_votes`).
    2. Each side of a stack: its pieces without row overlaps (those in the most votes kept), joined
       in row order; each side's pieces cover at least ``min_cover`` of the stack's rows and
       ``SymmetryParams.min_longer`` rows, and the stack is at least ``min_aspect`` widths tall.
    3. The joined sides pass the symbolic rules and constraints 1-7 (2.7.5.1), the interior test
       (``SymmetryParams.max_interior``, against the input's other contours) and the regional
       verification of 2.7.5.2 (colour check, tables 2.5-2.7); strength by Eq. 2.27; base and top
       from the extended sides (``base_from_extended``).

    References
    ----------
    Ali (2010), sections 2.7.2 and 2.7.5 (the constraints, checks and strength reused here).
    """
    p = params or StackParams()
    sp = symmetry or SymmetryParams()
    if cdm is None or not isinstance(cdm, np.ndarray) or cdm.ndim != 2:
        raise ValueError(f"cdm: expected the (H, W) colour distance map, got "
                         f"{getattr(cdm, 'shape', type(cdm).__name__)}")
    votes = piece_votes(pieces, cdm, mask_intensity, mask_cdm, p, sp)
    stacks = stack_votes(votes, p)
    cand = []
    for g in stacks:
        L, lk = _side(pieces, votes["i"][g])
        R, rk = _side(pieces, votes["j"][g])
        span = max(L[-1, 1], R[-1, 1]) - min(L[0, 1], R[0, 1])
        need = max(p.min_cover * span, sp.min_longer)
        if span < p.min_aspect * float(np.median(votes["w"][g])):
            continue
        if _rows_covered(pieces, lk) < need or _rows_covered(pieces, rk) < need:
            continue
        if L[:, 0].mean() >= R[:, 0].mean():
            continue
        cand.append((L, R))
    if not cand:
        return []
    # every candidate's joined sides at once: constraints 1-7, then the interior test against the
    # symmetry's input (its contours on a stack's sides lie within the margin of them)
    two = [c for LR in cand for c in LR]
    ii, jj = np.arange(0, len(two), 2), np.arange(1, len(two), 2)
    table = ExtendedTable(two)
    ok, mb = pair_measures(two, ii, jj, contour_features(two, sp.end_fit), table, sp)
    keep = np.flatnonzero(ok)
    if keep.size and sp.max_interior < 1.0 and contours:
        cs = two + list(contours)
        mu = np.array([c[:, 0].mean() for c in cs])
        tops = np.array([c[0] for c in cs])
        bots = np.array([c[-1] for c in cs])
        inside = _interior_rejects(cs, ii[keep], jj[keep], mb["r0"][keep], mb["r1"][keep], mu, tops, bots, table, sp)
        keep = keep[~inside]
    out = []
    counts = tree_row_counts(cdm, sp.color_threshold)
    for k in keep.tolist():
        L, R = cand[k]
        if not verify_pair(L, R, cdm, mask_intensity, mask_cdm, sp, counts=counts):
            continue
        vb = float(max(L[-1, 1], R[-1, 1]))
        vt = float(min(L[0, 1], R[0, 1]))
        ul, ur = _extended_u(L, np.array([vt, vb])), _extended_u(R, np.array([vt, vb]))
        out.append(SymmetricPair(L, R, -2 - 2 * k, -3 - 2 * k, float(mb["S"][k]), float(mb["d_d"][k]),
                                 (float((ul[1] + ur[1]) / 2), vb), (float((ul[0] + ur[0]) / 2), vt)))
    out.sort(key=lambda t: -t.strength)
    return out


def add_stacked(chosen: list[SymmetricPair], stacked: list[SymmetricPair], choice=None) -> list[SymmetricPair]:
    """The chosen trunks and the stacked trunks that clash with none of them.

    Parameters
    ----------
    chosen : list of SymmetricPair
        The trunk choice's trunks (2.7.5.4).
    stacked : list of SymmetricPair
        :func:`stacked_pairs`.
    choice : ChoiceParams, optional
        The stacked trunks go through the trunk choice among themselves first; its ``tol`` and
        ``min_overlap`` decide a clash (one region encloses the other, or they intersect on more
        than ``min_overlap`` of their common rows).

    Returns
    -------
    list of SymmetricPair
        Sorted left to right by base u.
    """
    from landmarks._trunks import ChoiceParams, _regions_overlap, choose_trunks, encloses

    cp = choice or ChoiceParams()
    if not stacked:
        return list(chosen)
    extra = choose_trunks(stacked, cp)
    out = list(chosen)
    for t in extra:
        if any(encloses(q, t, cp.tol) or encloses(t, q, cp.tol) or _regions_overlap(q, t) > cp.min_overlap
               for q in chosen):
            continue
        out.append(t)
    out.sort(key=lambda t: t.base[0])
    return out
