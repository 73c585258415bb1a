"""Choosing the correct tree trunks among the symmetric pairs (thesis section 2.7.5.4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks._symmetry import SymmetricPair, _extended_u

__all__ = ["ChoiceParams", "choose_trunks", "encloses"]


@dataclass(frozen=True)
class ChoiceParams:
    """Parameters of the trunk choice heuristics (thesis section 2.7.5.4).

    Attributes
    ----------
    tol : float
        Tolerance of the enclosure and overlap tests (pixels).
    merge_width_ratio : float
        Two trunks are "the same object" when their widths differ by less than this fraction
        of the larger width (dimensionless). The thesis says "minimal" without a number.
    merge_angle : float
        ... and their axes differ by less than this angle (radians).
    merge_align : float
        ... and the overlapped/facing end points are aligned within this fraction of the width
        horizontally (dimensionless).
    merge_gap : float
        Largest vertical gap (pixels) between non-overlapping pieces that may still be merged
        (heuristic 4). The thesis sets no limit ("big gap"); infinite by default, the geometric
        similarity decides.
    base_rule_ratio : float
        A trunk whose base lies above the longest trunk's base and which is shorter than this
        fraction of the longest is rejected (0.5 in the thesis).
    min_length_ratio : float
        Trunks shorter than this fraction of the longest are rejected (dimensionless). The
        thesis gives "some ratio"; 0.1 was tuned on the seed-1 simulator runs (4 scenes, every
        4th of 40 frames, edgeflow, colour model trained on those runs): recall 0.585 with 0.25,
        0.636 with 0.15, 0.682 with 0.1, false alarm 0.22 for all three. A near trunk spans the
        whole image height, so a larger ratio removes the distant trees the ground truth counts.
    side_roles : bool
        Heuristic 3 ("shares a complete side") only for a side shared in the same role (both
        trunks' left side, or both right sides); default True (session 6), False: any common contour
        (the thesis's wording). The contour between two touching trunks is the right side of one and
        the left side of the other; ``SymmetryParams.side_roles`` keeps both pairs, and the thesis's
        heuristic 3 is about near-duplicates of one trunk (edge errors, bark texture), not about
        neighbours. Measurements in ``SymmetryParams``.
    min_overlap : float
        Heuristic 2 (two trunks "share a region": merged, or the smaller rejected) applies only when
        the regions intersect horizontally on more than this fraction of their common rows (default
        0.5, session 7; 0 is the thesis: any shared pixel row). Two neighbouring trunks in the view
        whose slanted or tapering sides cross over a few rows are two trunks, not one trunk and a
        near-duplicate; with 0 the smaller was rejected (forest tuning misses that
        ``benchmarks/diagnose_detector.py`` put under "choice": overlap fractions 0.03-0.34).
        Tuning runs (every 6th of 120 frames, edgeflow, with ``SymmetryParams.border_sides``),
        recall / false alarm / clean for 0 / 0.25 / 0.5 / 0.75 / 0.95: forest seeds 1, 4, 5 (N 503)
        0.869 / 1.4 % / 79.2 %, 0.879 / 1.3 % / 79.4 %, 0.885 / 1.3 % / 79.3 %, 0.885 / 1.5 % / 79.3 %,
        0.889 / 1.5 % / 79.2 %; lowcontrast seeds 1, 4 (N 213) 0.939, 0.944, 0.948, 0.948, 0.948 (false
        alarm 0.5 % throughout); park seeds 1, 4 unchanged (0.957 / 0.8 %); forest seeds 6, 7 (N 341)
        0.900 -> 0.924 at 0.5.
    apply_base_rule : bool
        Apply the base rule. Default False, a deviation from the thesis: in a perspective view a
        tree twice as far as the nearest has its base higher in the image and is about half as
        tall, so the rule removes every tree beyond twice the nearest one's distance, while the
        ground truth of PROTOCOL.md counts such trees as salient (measured on park, seed 1, 20
        frames, edgeflow: recall 0.564 with the rule, 0.667 without, no false alarm either way).
    """

    tol: float = 2.0  # pixels
    merge_width_ratio: float = 0.3  # dimensionless
    merge_angle: float = 0.1  # radians
    merge_align: float = 0.5  # dimensionless (fraction of the width)
    merge_gap: float = float("inf")  # pixels
    base_rule_ratio: float = 0.5  # dimensionless
    min_length_ratio: float = 0.1  # dimensionless
    apply_base_rule: bool = False
    side_roles: bool = True
    min_overlap: float = 0.5  # fraction of the common rows

    def __post_init__(self) -> None:
        if not (0.0 <= self.min_overlap <= 1.0):
            raise ValueError(f"ChoiceParams.min_overlap: expected a fraction in [0, 1], got {self.min_overlap!r}")


def _length(t: SymmetricPair) -> float:
    return float(np.hypot(t.base[0] - t.top[0], t.base[1] - t.top[1]))


def _rows(t: SymmetricPair) -> tuple[float, float]:
    return min(t.left[0, 1], t.right[0, 1]), max(t.left[-1, 1], t.right[-1, 1])


class _SpanTable:
    """Extended u (:func:`_extended_u`) of side contours at every integer row of [v_lo, v_hi],
    computed once per contour (by identity) for one :func:`choose_trunks` call: the pair tests
    ask for the same contours' spans over and over."""

    def __init__(self, v_lo: int, v_hi: int):
        self.v_lo, self.v_hi = int(v_lo), int(v_hi)
        self.rows = np.arange(self.v_lo, self.v_hi + 1, dtype=np.float64)
        self.u: dict = {}

    def span(self, t: SymmetricPair, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = rows.astype(np.int64)
        if r.size == 0 or r[0] < self.v_lo or r[-1] > self.v_hi or not np.array_equal(r, rows):
            return _span(t, rows)
        out = []
        for c in (t.left, t.right):
            hit = self.u.get(id(c))
            if hit is None or hit[0] is not c:
                hit = (c, _extended_u(c, self.rows))  # elementwise: equal to _extended_u(c, rows)
                self.u[id(c)] = hit
            out.append(hit[1][r - self.v_lo])
        return out[0], out[1]


def _pair_tests(trunks: list, table: _SpanTable, tol: float, memo: dict) -> None:
    """:func:`encloses` and :func:`_regions_overlap` of every ordered pair of ``trunks`` at once,
    stored in ``memo`` as :func:`choose_trunks` keeps them: (id(a), id(b)) -> (a, b, a encloses b,
    None if it does else the overlap fraction). The same element-wise comparisons on the same
    extended sides (``table``), over a (trunk, trunk, row) array instead of one call per pair."""
    T = len(trunks)
    R = table.rows.size
    side = np.empty((2, T, R))
    for k, t in enumerate(trunks):
        side[0, k], side[1, k] = table.span(t, table.rows)  # the extended u at every table row
    UL, UR = side
    r0 = np.array([_rows(t)[0] for t in trunks])
    r1 = np.array([_rows(t)[1] for t in trunks])
    rv = table.rows  # integer rows as floats
    # encloses(big=a, small=b): rows of b inside a's (within tol), then b's sides within a's at b's rows
    own = (rv[None, :] >= np.ceil(r0)[:, None]) & (rv[None, :] <= np.floor(r1)[:, None])  # (T, R): rows of t
    fits = (UL[None, :, :] >= UL[:, None, :] - tol) & (UR[None, :, :] <= UR[:, None, :] + tol)  # [a, b, r]
    enc = ~np.any(own[None, :, :] & ~fits, axis=2) & own.any(axis=1)[None, :]
    enc &= ~((r0[None, :] < r0[:, None] - tol) | (r1[None, :] > r1[:, None] + tol))
    # overlap(a, b): over the common rows, the fraction where the regions intersect horizontally
    lo = np.maximum(r0[:, None], r0[None, :])
    hi = np.minimum(r1[:, None], r1[None, :])
    common = (rv[None, None, :] >= np.ceil(lo)[:, :, None]) & (rv[None, None, :] <= np.floor(hi)[:, :, None])
    inter = (np.minimum(UR[:, None, :], UR[None, :, :]) - np.maximum(UL[:, None, :], UL[None, :, :])) > 0
    n = common.sum(axis=2)
    hits = (common & inter).sum(axis=2)
    frac = np.where((hi >= lo) & (n > 0), hits / np.maximum(n, 1), 0.0)  # inter.mean() over the common rows
    enc_l, frac_l = enc.tolist(), frac.tolist()
    for i, a in enumerate(trunks):
        for j, b in enumerate(trunks):
            if i != j:
                memo[(id(a), id(b))] = (a, b, enc_l[i][j], None if enc_l[i][j] else frac_l[i][j])


def _span(t: SymmetricPair, rows: np.ndarray, table: _SpanTable | None = None) -> tuple[np.ndarray, np.ndarray]:
    if table is not None:
        return table.span(t, rows)
    return _extended_u(t.left, rows), _extended_u(t.right, rows)


def encloses(big: SymmetricPair, small: SymmetricPair, tol: float = 2.0, table: _SpanTable | None = None) -> bool:
    """True if the region of ``small`` lies inside the region of ``big`` (heuristic 1)."""
    b0, b1 = _rows(big)
    s0, s1 = _rows(small)
    if s0 < b0 - tol or s1 > b1 + tol:
        return False
    rows = np.arange(np.ceil(s0), np.floor(s1) + 1)
    if rows.size == 0:
        return False
    bl, br = _span(big, rows, table)
    sl, sr = _span(small, rows, table)
    return bool(np.all(sl >= bl - tol) and np.all(sr <= br + tol))


def _regions_overlap(a: SymmetricPair, b: SymmetricPair, table: _SpanTable | None = None) -> float:
    """Fraction of the smaller region's rows where the two regions intersect horizontally."""
    a0, a1 = _rows(a)
    b0, b1 = _rows(b)
    lo, hi = max(a0, b0), min(a1, b1)
    if hi < lo:
        return 0.0
    rows = np.arange(np.ceil(lo), np.floor(hi) + 1)
    if rows.size == 0:
        return 0.0
    al, ar = _span(a, rows, table)
    bl, br = _span(b, rows, table)
    inter = (np.minimum(ar, br) - np.maximum(al, bl)) > 0
    return float(inter.mean())


def _stacked_on(a: SymmetricPair, b: SymmetricPair, table: _SpanTable | None = None) -> float:
    """Fraction of b's rows where a's region, its sides prolonged along their end-point lines
    (:func:`_extended_u`), intersects b's region horizontally: b lies above or below a on a's
    continuation. Used for border trunks (``SymmetryParams.border_sides``; not in the thesis)."""
    b0, b1 = _rows(b)
    rows = np.arange(np.ceil(b0), np.floor(b1) + 1)
    if rows.size == 0:
        return 0.0
    al, ar = _span(a, rows, table)
    bl, br = _span(b, rows, table)
    return float(((np.minimum(ar, br) - np.maximum(al, bl)) > 0).mean())


def _axis_angle(t: SymmetricPair) -> float:
    return float(np.arctan2(t.base[0] - t.top[0], t.base[1] - t.top[1]))


def _same_object(a: SymmetricPair, b: SymmetricPair, p: ChoiceParams) -> bool:
    """'Difference in geometrical measurements minimal': width, angle, horizontal alignment."""
    w = max(a.width, b.width)
    if abs(a.width - b.width) > p.merge_width_ratio * w:
        return False
    if abs(_axis_angle(a) - _axis_angle(b)) > p.merge_angle:
        return False
    # horizontal alignment of the facing ends: the upper trunk's base against the lower's top
    up, lo = (a, b) if a.top[1] <= b.top[1] else (b, a)
    return abs(up.base[0] - lo.top[0]) <= p.merge_align * w or abs(up.top[0] - lo.top[0]) <= p.merge_align * w


def _merge(a: SymmetricPair, b: SymmetricPair) -> SymmetricPair:
    """One trunk from two pieces of the same object: upper piece's top, lower piece's base."""
    up, lo = (a, b) if a.top[1] <= b.top[1] else (b, a)

    def side(c1, c2):
        c = np.concatenate([c1, c2[c2[:, 1] > c1[-1, 1]]], axis=0)
        return c[np.lexsort((c[:, 0], c[:, 1]))]

    left = side(up.left, lo.left)
    right = side(up.right, lo.right)
    base = lo.base if lo.base[1] >= up.base[1] else up.base
    return SymmetricPair(
        left, right, up.left_id, up.right_id, max(a.strength, b.strength),
        float((a.width + b.width) / 2), base, up.top, a.border,
    )


def choose_trunks(pairs: list[SymmetricPair], params: ChoiceParams | None = None) -> list[SymmetricPair]:
    """Apply the trunk-choice heuristics of section 2.7.5.4.

    Parameters
    ----------
    pairs : list of SymmetricPair
    params : ChoiceParams, optional

    Returns
    -------
    list of SymmetricPair
        The accepted trunks, sorted left to right by base u.

    Notes
    -----
    0. Not in the thesis: border trunks (``SymmetricPair.border``, one side the image border,
       ``SymmetryParams.border_sides``) come after every trunk of two real sides in the order
       below, so they lose every conflict; a border trunk is never merged with a trunk of the
       other kind, and one lying on the continuation of another trunk (:func:`_stacked_on`,
       more than half of its rows) is dropped next to real sides or merged with a piece on the
       same border.
    1. A trunk completely enclosed by a larger one is rejected.
    2. Two trunks whose regions overlap (share a region without one enclosing the other, on more
       than ``min_overlap`` of their common rows) are merged when their geometry (width, axis
       angle, alignment) differs little; otherwise the smaller is rejected.
    3. Two trunks sharing a side contour: the smaller is rejected.
    4. Trunks that do not overlap but are vertically stacked pieces of one object (gap up to
       ``merge_gap``) with similar geometry are merged.
    5. Base rule: a trunk whose base is above the longest trunk's base and whose length is
       less than half of the longest is rejected.
    6. Trunks shorter than ``min_length_ratio`` of the longest are rejected.
    "Larger"/"smaller" compare region areas (length x width).

    References
    ----------
    Ali (2010), section 2.7.5.4.
    """
    p = params or ChoiceParams()
    cur = list(pairs)
    area = lambda t: _length(t) * t.width  # noqa: E731
    memo: dict = {}
    table = None
    if len(cur) > 1:  # merged trunks never reach beyond the rows of their pieces
        table = _SpanTable(np.floor(min(_rows(t)[0] for t in cur)), np.ceil(max(_rows(t)[1] for t in cur)))
        _pair_tests(cur, table, p.tol, memo)  # the tests of every pair of the given trunks, batched
    changed = True
    while changed and len(cur) > 1:
        changed = False
        # the larger first; with border trunks (SymmetryParams.border_sides, one side the image
        # border) every trunk of two real sides before them, so that it wins every conflict
        cur.sort(key=lambda t: (t.border != 0, -area(t)))
        for a_i in range(len(cur)):
            for b_i in range(a_i + 1, len(cur)):
                a, b = cur[a_i], cur[b_i]  # area(a) >= area(b), or b a border trunk and a not
                new = None
                key = (id(a), id(b))
                hit = memo.get(key)
                if hit is None or hit[0] is not a or hit[1] is not b:
                    # the pair's geometric tests do not change when other trunks are removed or
                    # merged: computed once per pair (the loop restarts after every change)
                    enc = encloses(a, b, p.tol, table)
                    hit = (a, b, enc, None if enc else _regions_overlap(a, b, table))
                    memo[key] = hit
                if hit[2]:  # heuristic 1
                    new = [a]
                elif ((a.left_id == b.left_id or a.right_id == b.right_id) if p.side_roles
                      else {a.left_id, a.right_id} & {b.left_id, b.right_id}):  # heuristic 3
                    new = [a]
                elif hit[3] > p.min_overlap:  # heuristic 2
                    new = [_merge(a, b)] if a.border == b.border and _same_object(a, b, p) else [a]
                else:
                    a0, a1 = _rows(a)
                    b0, b1 = _rows(b)
                    gap = max(b0 - a1, a0 - b1)
                    if 0 <= gap <= p.merge_gap and a.border == b.border and _same_object(a, b, p):  # heuristic 4
                        new = [_merge(a, b)]
                    elif b.border != 0 and a.border in (0, b.border) and _stacked_on(a, b, table) > 0.5:
                        # a border trunk above / below a trunk on its continuation: a piece of it,
                        # dropped next to two real sides, joined to a piece on the same border
                        new = [a] if a.border == 0 else [_merge(a, b)]
                if new is not None:
                    cur = [t for k, t in enumerate(cur) if k not in (a_i, b_i)] + new
                    changed = True
                    break
            if changed:
                break
    if not cur:
        return []
    lengths = np.array([_length(t) for t in cur])
    k = int(np.argmax(lengths))
    Lmax, vbase = lengths[k], cur[k].base[1]
    out = []
    for t, L in zip(cur, lengths):
        if p.apply_base_rule and t.base[1] < vbase - p.tol and L < p.base_rule_ratio * Lmax:  # heuristic 5
            continue
        if L < p.min_length_ratio * Lmax:  # heuristic 6
            continue
        out.append(t)
    out.sort(key=lambda t: t.base[0])
    return out
