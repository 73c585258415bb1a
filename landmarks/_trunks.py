"""Choosing the correct tree trunks among the symmetric pairs (thesis section 2.7.5.4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks._pair_measures import _extended_u
from landmarks._symmetry import SymmetricPair

__all__ = ["ChoiceParams", "choose_trunks", "encloses", "SplitParams", "split_trunks", "interior_line"]


@dataclass(frozen=True)
class SplitParams:
    """Splitting a chosen trunk that spans two touching trunks (:func:`split_trunks`).

    Not in the thesis (``enabled=False`` is the thesis). Two touching trunks whose common
    boundary the grouping did not keep as one long contour (broken into short pieces, pruned) are
    paired by their outer sides in 2.7.5, and 2.7.5.4 keeps that pair: one detection about twice a
    trunk's width whose axis lies on one of the two, so that the other is missed.

    Attributes
    ----------
    enabled : bool
        Apply :func:`split_trunks` after the trunk choice (False: no split, the thesis).
    min_fraction : float
        The best interior line (:func:`interior_line`) splits the trunk when edge pixels lie within
        ``tol`` of it on at least this fraction of the region's rows (dimensionless).
    min_width : float
        Each part at least this wide: the line at least this far from both sides on 90 % of the
        rows (pixels).
    tol : float
        Largest horizontal distance of an edge pixel from the line (pixels).
    verify : bool
        Each part must pass the regional verification of 2.7.5.2 as a pair of its own (the colour
        check and tables 2.5-2.7, :func:`landmarks._symmetry_checks.verify_pair`, the line as a
        contour); otherwise the trunk is kept whole. Removes a split where one part is background
        between a trunk and its neighbour.
    max_shift : int
        Largest drift of the line relative to the sides from the top of the region to its bottom
        (pixels; :func:`interior_line`).
    methods : tuple of str
        Detector methods whose trunks are split (``run_detector``; never ``"asmar"``, the thesis's
        comparison method). Default edgeflow only: the Gabor edge map holds longer texture runs
        inside trunks.
    min_run : float
        The longest run of consecutive rows with an edge pixel on the line must be at least this
        fraction of the rows (dimensionless; 0: no test). Bark texture gives short runs
        scattered over the rows, a boundary between two trunks longer pieces.
    min_height : float
        The region must span at least this fraction of the image's rows (dimensionless; 0: no
        test). The touching trunks the split is for are near trunks, each a long region; on real
        bark a short region (a branch, a piece of a trunk between branches) has interior lines
        too (cracks, a branch's shadow, bark plates), and splitting it gives two false alarms for
        one.
    """

    enabled: bool = True
    min_fraction: float = 0.3  # dimensionless
    min_width: float = 4.0  # pixels
    tol: float = 1.0  # pixels
    verify: bool = True
    min_run: float = 0.1  # dimensionless
    max_shift: int = 4  # pixels
    methods: tuple = ("edgeflow",)
    min_height: float = 0.22  # fraction of the image rows

    def __post_init__(self) -> None:
        if not isinstance(self.methods, tuple) or not all(isinstance(m, str) for m in self.methods):
            raise TypeError(f"SplitParams.methods: expected a tuple of method names, got {self.methods!r}")
        if not isinstance(self.max_shift, (int, np.integer)) or isinstance(self.max_shift, bool) or self.max_shift < 0:
            raise ValueError(f"SplitParams.max_shift: expected a non-negative integer (pixels), got {self.max_shift!r}")
        for name in ("min_fraction", "min_run", "min_height"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"SplitParams.{name}: expected a fraction in [0, 1], got {v!r}")
        for name in ("min_width", "tol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"SplitParams.{name}: expected a non-negative number of pixels, got {v!r}")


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
        thesis gives "some ratio". A near trunk spans the whole image height, so a larger ratio
        removes the distant trees the ground truth counts.
    side_roles : bool
        Heuristic 3 ("shares a complete side") only for a side shared in the same role (both
        trunks' left side, or both right sides); False: any common contour (the thesis's
        wording). The contour between two touching trunks is the right side of one and the left
        side of the other; ``SymmetryParams.side_roles`` keeps both pairs, and the thesis's
        heuristic 3 is about near-duplicates of one trunk (edge errors, bark texture), not about
        neighbours.
    split : SplitParams
        Splitting a trunk that spans two touching trunks, after the heuristics (not in the thesis;
        applied by ``run_detector`` with the edge map, :func:`split_trunks`).
    min_overlap : float
        Heuristic 2 (two trunks "share a region": merged, or the smaller rejected) applies only when
        the regions intersect horizontally on more than this fraction of their common rows (0 is
        the thesis: any shared pixel row). Two neighbouring trunks in the view whose slanted or
        tapering sides cross over a few rows are two trunks, not one trunk and a near-duplicate.
    apply_base_rule : bool
        Apply the base rule. Default False, a deviation from the thesis: in a perspective view a
        tree twice as far as the nearest has its base higher in the image and is about half as
        tall, so the rule removes every tree beyond twice the nearest one's distance, while the
        ground truth of docs/formats.md counts such trees as salient.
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
    split: SplitParams = SplitParams()

    def __post_init__(self) -> None:
        if not (0.0 <= self.min_overlap <= 1.0):
            raise ValueError(f"ChoiceParams.min_overlap: expected a fraction in [0, 1], got {self.min_overlap!r}")
        if not isinstance(self.split, SplitParams):
            raise TypeError(f"ChoiceParams.split: expected a SplitParams, got {type(self.split).__name__}; "
                            "SplitParams(enabled=False) is the thesis")


def _length(t: SymmetricPair) -> float:
    return float(np.hypot(t.base[0] - t.top[0], t.base[1] - t.top[1]))


def _rows(t: SymmetricPair) -> tuple[float, float]:
    return min(t.left[0, 1], t.right[0, 1]), max(t.left[-1, 1], t.right[-1, 1])


class _SpanTable:
    """Extended u (:func:`_extended_u`) of the trunks' sides at every integer row of [v_lo, v_hi],
    for one :func:`choose_trunks` call, which owns it: each trunk's sides are evaluated once, on
    the first request, and kept with the trunk (the pair tests ask for the same trunks' spans
    over and over)."""

    def __init__(self, v_lo: int, v_hi: int):
        self.v_lo, self.v_hi = int(v_lo), int(v_hi)
        self.rows = np.arange(self.v_lo, self.v_hi + 1, dtype=np.float64)
        self.known: list = []  # (trunk, left u, right u) at self.rows

    def span(self, t: SymmetricPair, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = rows.astype(np.int64)
        if r.size == 0 or r[0] < self.v_lo or r[-1] > self.v_hi or not np.array_equal(r, rows):
            return _span(t, rows)
        for q, ul, ur in self.known:
            if q is t:
                break
        else:  # elementwise: equal to _extended_u(c, rows)
            ul, ur = _extended_u(t.left, self.rows), _extended_u(t.right, self.rows)
            self.known.append((t, ul, ur))
        return ul[r - self.v_lo], ur[r - self.v_lo]


def _pair_tests(trunks: list, table: _SpanTable, tol: float, memo: dict) -> None:
    """:func:`encloses` and :func:`_regions_overlap` of every ordered pair of ``trunks`` at once,
    stored in ``memo`` as :func:`choose_trunks` keeps them: (i, j) -> (a encloses b, None if it
    does else the overlap fraction), for a = trunks[i], b = trunks[j]. The same element-wise comparisons on the same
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
                memo[(i, j)] = (enc_l[i][j], None if enc_l[i][j] else frac_l[i][j])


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
    keys = list(range(len(cur)))  # a number per trunk, a new one for a merged trunk
    next_key = len(cur)
    area = lambda t: _length(t) * t.width  # noqa: E731
    memo: dict = {}  # (number, number) -> the pair's geometric tests
    table = None
    if len(cur) > 1:  # merged trunks never reach beyond the rows of their pieces
        table = _SpanTable(np.floor(min(_rows(t)[0] for t in cur)), np.ceil(max(_rows(t)[1] for t in cur)))
        _pair_tests(cur, table, p.tol, memo)  # the tests of every pair of the given trunks, batched
    changed = True
    while changed and len(cur) > 1:
        changed = False
        # the larger first; with border trunks (SymmetryParams.border_sides, one side the image
        # border) every trunk of two real sides before them, so that it wins every conflict
        order = sorted(range(len(cur)), key=lambda k: (cur[k].border != 0, -area(cur[k])))
        cur, keys = [cur[k] for k in order], [keys[k] for k in order]
        for a_i in range(len(cur)):
            for b_i in range(a_i + 1, len(cur)):
                a, b = cur[a_i], cur[b_i]  # area(a) >= area(b), or b a border trunk and a not
                new = None
                key = (keys[a_i], keys[b_i])
                hit = memo.get(key)
                if hit is None:
                    # the pair's geometric tests do not change when other trunks are removed or
                    # merged: computed once per pair (the loop restarts after every change)
                    enc = encloses(a, b, p.tol, table)
                    hit = (enc, None if enc else _regions_overlap(a, b, table))
                    memo[key] = hit
                if hit[0]:  # heuristic 1
                    new = [a]
                elif ((a.left_id == b.left_id or a.right_id == b.right_id) if p.side_roles
                      else {a.left_id, a.right_id} & {b.left_id, b.right_id}):  # heuristic 3
                    new = [a]
                elif hit[1] > p.min_overlap:  # heuristic 2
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
                    rest = [k for k in range(len(cur)) if k not in (a_i, b_i)]
                    new_keys = [keys[a_i] if t is a else next_key for t in new]
                    next_key += 1
                    cur = [cur[k] for k in rest] + new
                    keys = [keys[k] for k in rest] + new_keys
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


def interior_line(t: SymmetricPair, edges: np.ndarray, params: SplitParams | None = None,
                  counts: np.ndarray | None = None, bound: float | None = None):
    """The interior line of a trunk's region that most rows of an edge map follow.

    Parameters
    ----------
    t : SymmetricPair
        A trunk (working resolution).
    edges : ndarray (H, W)
        Edge map (nonzero = edge pixel), the one the trunk's contours were linked from.
    params : SplitParams, optional
    counts : ndarray (H, W + 1) int, optional
        Row-wise cumulative edge pixel counts of ``edges`` (computed when not given).
    bound : float, optional
        Return None at once when fewer than this fraction of the rows hold an edge pixel between
        the two ``min_width`` margins (no line can then reach it).

    Returns
    -------
    (rows, u, fraction, longest) or None
        The integer rows of the region (clipped to the image), the line's u at each, the fraction
        of the rows with an edge pixel within ``tol`` of it and the longest run of such consecutive
        rows as a fraction of the rows; None when the region is narrower than 2 ``min_width`` + 1 or
        has fewer than two rows.

    Notes
    -----
    With ul(v), ur(v) the extended sides of the region (2.7.5.2) and w(v) = ur(v) - ul(v), the
    candidate lines run at a relative position that changes linearly from top to bottom:

        s(v) = t0 + (t1 - t0) (v - v0) / (v1 - v0),    u(v) = ul(v) + s(v) w(v),

    with t0 on the grid k / mean(w), k = 1 .. floor(mean(w)) - 1 (one pixel apart) and t1 - t0 =
    j / mean(w), |j| <= ``max_shift``: the line may drift by up to that many pixels across the
    region relative to its sides from top to bottom. A row counts when an edge pixel lies in
    [u(v) - tol, u(v) + tol] and the line is at least ``min_width`` from both sides there; lines
    keeping that distance on fewer than 90 % of the rows are not considered. The best line has the
    most counted rows (ties: the first on the grid).
    """
    p = params or SplitParams()
    if edges.ndim != 2:
        raise ValueError(f"edges: expected an (H, W) edge map, got shape {edges.shape}")
    H, W = edges.shape
    v0, v1 = _rows(t)
    rows = np.arange(max(int(np.ceil(v0)), 0), min(int(np.floor(v1)), H - 1) + 1)
    if rows.size < 2:
        return None
    rf = rows.astype(np.float64)
    ul, ur = _extended_u(t.left, rf), _extended_u(t.right, rf)
    w = ur - ul
    wm = float(np.mean(w))
    if wm < 2 * p.min_width + 1:
        return None
    cs = _edge_row_counts(edges) if counts is None else counts  # (H, W + 1) edge pixels left of each column
    if bound is not None:
        # no line can be followed on more rows than have an edge pixel between the two margins
        a = np.clip(np.ceil(ul + p.min_width - p.tol), 0, W).astype(np.int64)
        b = np.clip(np.floor(ur - p.min_width + p.tol) + 1, 0, W).astype(np.int64)
        if np.count_nonzero(cs[rows, np.maximum(b, a)] - cs[rows, a] > 0) < bound * rows.size:
            return None
    grid = np.arange(1, int(np.floor(wm))) / wm  # relative positions one pixel apart
    shift = np.arange(-p.max_shift, p.max_shift + 1) / wm  # t1 - t0
    s = (rows - rows[0]) / max(rows[-1] - rows[0], 1)
    rel = grid[:, None, None] + shift[None, :, None] * s[None, None, :]  # s(v), (G, S, R)
    u = ul[None, None, :] + rel * w[None, None, :]  # u(v) = ul(v) + s(v) w(v)
    ok_w = (u - ul >= p.min_width) & (ur - u >= p.min_width)
    a = np.clip(np.ceil(u - p.tol).astype(np.int64), 0, W)
    b = np.clip(np.floor(u + p.tol).astype(np.int64) + 1, 0, W)
    hit = (cs[rows, b] - cs[rows, a] > 0) & ok_w  # an edge pixel within tol of u(v)
    frac = np.where(ok_w.mean(axis=2) >= 0.9, hit.sum(axis=2) / rows.size, -1.0)
    k = np.unravel_index(int(np.argmax(frac)), frac.shape)
    if frac[k] < 0:
        return None
    h = np.r_[False, hit[k], False].astype(np.int8)
    ed = np.flatnonzero(np.diff(h))  # starts and ends of the runs of counted rows
    longest = float((ed[1::2] - ed[::2]).max()) / rows.size if ed.size else 0.0
    return rows, u[k], float(frac[k]), longest


def _edge_row_counts(edges: np.ndarray) -> np.ndarray:
    """(H, W + 1) int32: edge pixels in each row left of each column (OpenCV's integral image of the
    edge indicator differenced over rows, exact integers)."""
    import cv2

    s = cv2.integral((edges != 0).view(np.uint8) if edges.dtype == bool else (edges != 0).astype(np.uint8))
    return s[1:] - s[:-1]


def split_trunks(trunks: list[SymmetricPair], edges: np.ndarray, cdm: np.ndarray | None = None,
                 params: SplitParams | None = None, mask_intensity: np.ndarray | None = None,
                 mask_cdm: np.ndarray | None = None, symmetry=None) -> list[SymmetricPair]:
    """Split each trunk whose region holds a long interior edge line into two trunks.

    NOT IN THE THESIS (``SplitParams``; ``enabled=False`` is the thesis). Applied after the trunk
    choice of 2.7.5.4 and before the base refinement.

    Parameters
    ----------
    trunks : list of SymmetricPair
        Chosen trunks (working resolution).
    edges : ndarray (H, W)
        The edge map the contours were linked from.
    cdm : ndarray (H, W), optional
        Colour distance map (needed with ``params.verify``).
    params : SplitParams, optional
    mask_intensity, mask_cdm : ndarray (H, W) int8, optional
        Edge classification masks for tables 2.5-2.7 (``params.verify``).
    symmetry : SymmetryParams, optional
        Thresholds of the verification (default ``SymmetryParams()``).

    Returns
    -------
    list of SymmetricPair
        Sorted left to right by base u. A trunk with an interior line (:func:`interior_line`) on at
        least ``min_fraction`` of its rows, whose longest run of rows is at least ``min_run``, and
        whose two parts each pass :func:`landmarks._symmetry_checks.verify_pair` (``verify``) is replaced
        by the pairs (left side, line) and (line, right side); the others are returned unchanged.
        Border trunks (one side the image border) and regions spanning fewer than ``min_height`` H
        rows (H the edge map's height) are not split.

    Notes
    -----
    The line becomes a contour with one point per row; each part's width is the mean horizontal
    distance of its sides over the rows (delta_d of 2.7.5.3), its base and top the midpoints of its
    extended sides at the parent's bottom and top rows (2.7.5.3), its score the parent's strength
    (Eq. 2.27 is not recomputed), its contour ids the parent's outer side and -1 for the line.
    """
    from landmarks._symmetry import SymmetryParams
    from landmarks._symmetry_checks import tree_row_counts, verify_pair

    p = params or SplitParams()
    if not isinstance(p, SplitParams):
        raise TypeError(f"params: expected a SplitParams, got {type(p).__name__}")
    if not p.enabled or not trunks:
        return list(trunks)
    if p.verify and cdm is None:
        raise ValueError("cdm: the colour distance map is required when SplitParams.verify is True")
    sym = symmetry or SymmetryParams()
    counts = _edge_row_counts(edges)
    tree_counts = None  # tree_row_counts of cdm, once a part is verified
    out = []
    for t in trunks:
        v0, v1 = _rows(t)
        # the region's rows (clipped to the image) against min_height H: a short region is not split
        n_rows = min(int(np.floor(v1)), edges.shape[0] - 1) - max(int(np.ceil(v0)), 0) + 1
        short = n_rows < p.min_height * edges.shape[0]
        res = None if (t.border or short) else interior_line(t, edges, p, counts, p.min_fraction)
        if res is None or res[2] < p.min_fraction or res[3] < p.min_run:
            out.append(t)
            continue
        rows, um = res[0], res[1]
        rf = rows.astype(np.float64)
        mid = np.column_stack([um, rf])
        parts = [(t.left, mid), (mid, t.right)]
        if p.verify and tree_counts is None and sym.use_color:
            tree_counts = tree_row_counts(cdm, sym.color_threshold)
        if p.verify and not all(verify_pair(L, R, cdm, mask_intensity, mask_cdm, sym, counts=tree_counts)
                                for L, R in parts):
            out.append(t)
            continue
        ends = np.array([rf[0], rf[-1]])
        for k, (L, R) in enumerate(parts):
            ul, ur = _extended_u(L, ends), _extended_u(R, ends)
            dd = float(np.mean(_extended_u(R, rf) - _extended_u(L, rf)))  # delta_d
            out.append(SymmetricPair(L, R, t.left_id if k == 0 else -1, -1 if k == 0 else t.right_id,
                                     t.strength, dd, (float((ul[1] + ur[1]) / 2), float(rf[-1])),
                                     (float((ul[0] + ur[0]) / 2), float(rf[0])), 0))
    out.sort(key=lambda q: q.base[0])
    return out
