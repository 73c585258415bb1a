"""Edge grouping based on symmetry (thesis section 2.7.5, tables 2.5-2.7, Eq. 2.27)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from landmarks._continuity import ACCEPT, REJECT, UNKNOWN, _polarities, _polarity
from landmarks._linking import _ROW_KEY, end_direction, end_directions, row_table, row_tables

__all__ = [
    "SymmetryParams",
    "SymmetricPair",
    "TABLE_2_5",
    "TABLE_2_6",
    "TABLE_2_7",
    "symmetry_strength",
    "pair_measures",
    "contour_features",
    "trunk_region",
    "color_check_fraction",
    "group_symmetry",
    "border_contours",
]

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


@dataclass(frozen=True)
class SymmetryParams:
    """Parameters of symmetry grouping (thesis section 2.7.5.1-2.7.5.3).

    Attributes
    ----------
    max_opening : float
        Opening angle theta_oa below pi/8 (radians), constraint 1.
    min_axis_segment : float
        Symmetry axis segment Ss above 10 px, constraint 2.
    min_distance : float
        Distance between the contours above 6 px, constraint 3.
    min_longer : float
        Longer contour above 30 px, constraint 4.
    min_length_ratio : float
        Shorter contour at least 1/3 of the longer, constraint 5.
    min_projection : float
        At least 1/3 of each contour projects onto the axis segment, constraint 6. Choice: "either"
        is read as "each of the two".
    min_aspect : float
        Ratio of axis length to distance above 1, constraint 7.
    color_threshold : float
        Colour distance below which a region pixel is tree-coloured (0.4, map in [0, 1]).
    color_fraction : float
        Fraction of region pixels that must be tree-coloured. Thesis: 0.8. Default 0.7, tuned on
        seed-1 runs of the five built-in scenes (80 frames, every 4th, edgeflow, shipped colour model,
        linking gap 2): recall 0.708 / 0.717 / 0.723, false alarm 0.256 / 0.255 / 0.258 for 0.8 /
        0.7 / 0.6 (park recall 0.76 -> 0.83: trunks whose shaded upper part is not tree-coloured).
    selection : float
        Pairs within this fraction of a contour's best strength are selected (1/10).
    end_fit : int
        Pixels from each end for the end-contour orientations of delta_e (15 px).
    use_color : bool
        Colour check and colour edge mask (False for the Asmar baseline).
    use_masks : bool
        Edge-mask tables 2.5-2.7 (False for the Asmar baseline).
    select_both : bool
        A pair is selected when its strength is within ``selection`` of the best of both its
        contours (True) or of either (False). The thesis keeps "the maximum ... for each edge
        contour" without saying which.
    max_interior : float
        NOT IN THE THESIS (1.0 = off, the thesis's rule; default 0.4). A pair is rejected when another contour
        lies inside its region (at least ``interior_margin`` px from both sides) over more than this
        fraction of the region's rows: the region then holds a second boundary, typically the
        region between the outer sides of two neighbouring trunks, whose long sides give it a larger
        d_or L_s term in Eq. 2.27 than a thin trunk whose one side is broken, so that the thin
        trunk's own pair is not selected (within 1/10 of each contour's best). Measured on tuning
        runs (park, forest, lowcontrast, seeds 1, 4, 5, every 8th frame, N 394, edgeflow, colour model
        ``benchmarks/data/color_cherry_sim_seeds145.json``): recall
        0.721 / 0.744 / 0.739, false alarm 0.098 / 0.098 / 0.102, clean 0.704 / 0.693 / 0.694 for
        1.0 / 0.5 / 0.3 (forest seed 4: recall 0.654 -> 0.750). Default 0.4 since session 7 (0.5
        before): with ``border_sides``, ``ChoiceParams.min_overlap`` and the base refinement's mu_th
        16, tuning runs (every 6th of 120 frames, edgeflow) forest seeds 1, 4, 5, 6, 7 (N 844) recall /
        clean for 0.3 / 0.35 / 0.4 / 0.45 / 0.5 / 0.7: 0.895 / 81.3 %, 0.911 / 80.2 %, 0.906 / 81.0 %,
        0.904 / 80.5 %, 0.900 / 79.7 %, 0.868 / 76.9 % (false alarm 1.9-2.1 %); park seeds 1, 4 (N 138)
        0.978, 0.978, 0.971, 0.971, 0.957, 0.957; lowcontrast seeds 1, 4 (N 213) 0.948 throughout.
    interior_margin : float
        Pixels from each side within which a contour does not count as interior.
    border_sides : bool
        NOT IN THE THESIS (default True, session 7; False = the thesis). A trunk cut by the image
        border has one side
        contour only; the border column stands in for the other side: every contour at least
        ``border_margin`` px from a border (an end of the frame's width) whose colour-mask polarity
        is that of the side facing the border (+1 for a right side, -1 for a left side, table 2.5)
        is also paired with a straight vertical contour on that border column over the contour's
        rows (:func:`border_contours`). The pair goes through the same constraints 1-7, the
        interior test, the colour check of 2.7.5.2 and the selection as any pair; in tables
        2.5-2.7 the border contour takes the accepting polarity (the decision rests on the real
        side alone). Needs the colour distance map (unused by the Asmar baseline). The trunk
        choice prefers a trunk of two real sides to a border trunk (``ChoiceParams``). Tuning runs
        (every 6th of 120 frames, edgeflow), recall / false alarm / clean, False -> True: forest
        seeds 1, 4, 5 (N 503) 0.831 / 0.9 % / 80.9 % -> 0.869 / 1.4 % / 79.2 %, park seeds 1, 4
        (N 138) 0.928 / 0.8 % / 82.8 % -> 0.957 / 0.8 % / 83.3 %, lowcontrast seeds 1, 4 (N 213) 0.930
        / 0.5 % / 96.0 % -> 0.939 / 0.5 % / 96.0 %; forest seeds 6, 7 (N 341) 0.856 -> 0.900. PROTOCOL.md
        counts a trunk cut by the border as salient when its base is in view; such trunks were
        the largest bucket of ``benchmarks/diagnose_detector.py`` on the tuning runs (22 of 125
        misses). Details in docs/JOURNAL.md ("Detector pass (session 7)").
    border_margin : float
        A contour whose mean u lies closer than this to a border gets no border partner (pixels).
    extra_models : tuple
        NOT IN THE THESIS (default ``("lowcontrast",)``, session 9; ``()`` is the thesis's check). Tree
        colour models whose colours the colour check of 2.7.5.2 also accepts: names of packaged scene
        models (``landmarks/data/scene_color_<name>.json``) or ``ColorModel`` instances; the
        detector's own colour model is skipped. For a pair whose region fails the check with the
        colour distance map and whose edge masks accept it (tables 2.5-2.7), a region pixel at or
        above ``color_threshold`` in the map also counts as tree-coloured when its Mahalanobis
        distance (Eq. 2.7-2.8) to the nearest component of these models is below ``extra_sigma``,
        computed on those regions' pixels only (without the map's morphology and diffusion). The
        colour distance map itself, and with it the edges, continuity, the masks and the base
        refinement, is unchanged. The thesis fits its model (2.2.1) to the bark of the environment;
        the shipped model was fitted on grey-brown bark, and the forest scene also draws the pine bark
        of the lowcontrast scene (reddish brown, mean about 75 / 40 / 30 in RGB on the forest's
        tuning runs), whose region median in the map is 0.40-0.46 (the fog beside it 0.43): 18 of the
        forest tuning runs' misses failed the colour check (seeds 1, 4, 7; region fractions 0.03-0.70).
        Session 7 dropped a forest model made of the shipped and lowcontrast components (recall 0.906
        -> 0.919, clean 81.0 -> 79.1 %): it changed the whole map, so more litter was tree-coloured
        for the base refinement and the continuity tests; here only the colour check sees the extra
        colours. Forest tuning seeds 1, 4-7 (N 844, every 6th of 120 frames, edgeflow, with
        ``ChoiceParams.split``, the session-8 base refinement ``BaseParams(rule="mean")``): correct /
        false alarms / clean 781 / 23 / 629 -> 793 / 22 / 639 (extra_sigma 2.0: 791, 3.0: 795; the
        full extra map with morphology and diffusion: 795); seeds 10-12, park
        and lowcontrast seeds 1, 4 unchanged. With session 9's ``BaseParams()`` and no split: 766 / 15
        / 643 -> 778 / 14 / 655.
    extra_sigma : float
        Mahalanobis distance below which a pixel matches an ``extra_models`` component (standard
        deviations; 2.4 = the threshold 0.4 of the map, whose fixed normalisation divides by
        ``CDMParams.clip`` = 6).
    base_from_extended : bool
        Base and top are the midpoints of the end points of the *extended* contours of
        2.7.5.2 (the contours of the potential trunk region, the shorter one prolonged along its
        end-point line to the other's end rows), rather than of the raw contours. The thesis
        computes the base from "the pairs of edge contours that constitute this tree trunk
        region", which is that region's (extended) sides; with the raw contours one side that
        stops early (occlusion, fading contrast at the ground) lifts the base by half the
        difference.
    one_per_set : bool
        Each equivalence set is represented by one pair, its strongest mutually maximal pair
        (True, the thesis's wording), or by all its mutually maximal pairs (False).
    side_roles : bool
        Selection and equivalence sets per side role (default True, session 6; False is the
        thesis's per-contour reading of 2.7.5.3). The thesis keeps "the maximum symmetry strength
        value ... for each edge contour" and does not consider a contour that bounds two trunks: the
        contour between two touching trunks is the right side of one and the left side of the
        other, so the weaker trunk is never within 1/10 of that contour's maximum, and the
        equivalence sets (pairs with a common contour) join the two trunks, of which one is kept.
        With ``side_roles`` each contour has a maximum as a left side and one as a right side, a pair
        must be within 1/10 of its left contour's left maximum and its right contour's right maximum
        (``select_both``), and the sets join pairs through a common contour in the same role; the
        mutually maximal pair represents each set as before. Used with ``ChoiceParams.side_roles``
        (heuristic 3 of 2.7.5.4 would reject the weaker trunk again). Forest tuning runs (seeds 1, 4,
        5, every 6th of 120 frames, N 503, edgeflow), recall / false alarm / clean: 0.789 / 1.0 % /
        82.4 % (False) -> 0.831 / 0.9 % / 80.9 % (both True; this one alone 0.791 / 1.0 % / 81.9 %);
        park seeds 1, 4 (N 138) unchanged (0.928 / 0.8 % / 82.8 %), lowcontrast seeds 1, 4 (N 213)
        0.925 / 0.5 % / 95.9 % -> 0.930 / 0.5 % / 96.0 %. Found by following the forest misses
        that ``benchmarks/diagnose_detector.py`` put under "selection: a stronger partner": the thin
        trunk's side contour had its best pair as the other side of the neighbouring trunk. The
        ``"asmar"`` baseline keeps the thesis's selection (``run_detector``): without its colour
        check the background between two trunks passes as well (forest seed 2 false alarms 25.5 ->
        57.1 % with side roles).
    """

    max_opening: float = np.pi / 8  # radians
    min_axis_segment: float = 10.0  # pixels
    min_distance: float = 6.0  # pixels
    min_longer: float = 30.0  # pixels
    min_length_ratio: float = 1.0 / 3.0  # dimensionless
    min_projection: float = 1.0 / 3.0  # dimensionless
    min_aspect: float = 1.0  # dimensionless
    color_threshold: float = 0.4  # colour distance, [0, 1]
    color_fraction: float = 0.7  # dimensionless
    selection: float = 0.1  # dimensionless
    end_fit: int = 15  # pixels
    use_color: bool = True
    use_masks: bool = True
    select_both: bool = True
    one_per_set: bool = True
    side_roles: bool = True
    base_from_extended: bool = True
    max_interior: float = 0.4  # fraction of the region's rows
    interior_margin: float = 2.0  # pixels
    border_sides: bool = True
    border_margin: float = 2.0  # pixels
    extra_models: tuple = ("lowcontrast",)
    extra_sigma: float = 2.4  # standard deviations

    def __post_init__(self) -> None:
        for name in ("max_opening", "min_axis_segment", "min_distance", "min_longer", "min_aspect", "border_margin"):
            val = getattr(self, name)
            if not np.isfinite(val) or val < 0:
                raise ValueError(f"SymmetryParams.{name}: expected a non-negative number, got {val!r}")
        if not isinstance(self.extra_models, tuple):
            raise TypeError(f"SymmetryParams.extra_models: expected a tuple of scene names or ColorModels, got "
                            f"{type(self.extra_models).__name__}")
        if not (np.isfinite(self.extra_sigma) and self.extra_sigma >= 0):
            raise ValueError(f"SymmetryParams.extra_sigma: expected a non-negative number of standard deviations, "
                             f"got {self.extra_sigma!r}")
        for name in ("min_length_ratio", "min_projection", "color_threshold", "color_fraction", "selection"):
            val = getattr(self, name)
            if not (0.0 <= val <= 1.0):
                raise ValueError(f"SymmetryParams.{name}: expected a number in [0, 1], got {val!r}")


@dataclass(frozen=True)
class SymmetricPair:
    """A pair of contours grouped by symmetry: a potential trunk (section 2.7.5.3)."""

    left: np.ndarray = field(repr=False)
    right: np.ndarray = field(repr=False)
    left_id: int
    right_id: int
    strength: float
    width: float
    base: tuple[float, float]
    top: tuple[float, float]
    border: int = 0  # -1 / +1: the left / right side is the image border (SymmetryParams.border_sides)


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


def _max_skew(c: np.ndarray) -> float:
    """Maximum distance of the contour's points to the straight line joining its end points."""
    d = c[-1] - c[0]
    n = np.hypot(*d)
    if n == 0:
        return 0.0
    rel = c - c[0]
    return float(np.max(np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / n))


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
    """:func:`_max_skew` of every contour (the same element-wise distances, maxima by reduceat)."""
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


_TREE_ROWS: list = [None, None, None]  # [cdm, threshold, row-wise cumulative count of cdm < threshold]


def _tree_row_counts(cdm: np.ndarray, thr: float) -> np.ndarray:
    """(H, W + 1) int32: number of pixels with cdm < thr in each row left of each column (kept for
    the last map seen: the symmetry grouping of one image asks for many regions of the same map)."""
    if _TREE_ROWS[0] is not cdm or _TREE_ROWS[1] != thr:
        import cv2

        # OpenCV's integral image (exact int32 counts) differenced over rows: the row-wise
        # cumulative counts, 4x faster than numpy's cumsum of the boolean map
        s = cv2.integral((cdm < thr).view(np.uint8))  # (H + 1, W + 1): S[v, u] = count over rows < v, cols < u
        c = s[1:] - s[:-1]
        _TREE_ROWS[:] = [cdm, thr, c]
    return _TREE_ROWS[2]


def _color_fraction(left, right, cdm, thr) -> float:
    """Fraction of the region's pixels (2.7.5.2) with colour distance below ``thr``.

    The region holds, in each row, the integer columns u with ul <= u <= ur (clipped to the image);
    counted with row-wise cumulative sums instead of a dense row x column box."""
    rows, ul, ur = trunk_region(left, right, cdm.shape)
    return _color_fraction_rows(rows, ul, ur, cdm, thr)


def color_check_fraction(left, right, cdm: np.ndarray, params: "SymmetryParams | None" = None,
                         rgb: np.ndarray | None = None, color_model=None) -> float:
    """The tree-coloured fraction of a pair's region (2.7.5.2) with ``extra_models`` (session 9).

    Parameters
    ----------
    left, right : ndarray (n, 2)
        The two side contours (u, v), working resolution.
    cdm : ndarray (H, W)
        Colour distance map.
    params : SymmetryParams, optional
        ``color_threshold``, ``color_fraction``, ``extra_models`` and ``extra_sigma`` are used.
    rgb : ndarray (H, W, 3) float in [0, 1], optional
        The image; without it (or with ``extra_models=()``) the thesis's fraction is returned.
    color_model : ColorModel, optional
        The model ``cdm`` was computed with (skipped among ``extra_models``, as in
        :func:`group_symmetry`).

    Returns
    -------
    float
        f = n(cdm < t) / n over the region's n pixels (:func:`_color_fraction`); when f is below
        ``color_fraction`` and extra models apply, f + n(cdm >= t and d_M < extra_sigma) / n, d_M the
        Mahalanobis distance (Eq. 2.7-2.8) to the nearest extra component. As
        :func:`group_symmetry`'s recount (:func:`_extra_fractions`, which recounts only pairs whose
        edge masks accept: that test is the caller's), on the pixels of this one region; for
        diagnosis (``benchmarks/diagnose_detector.py``), not used by the detector.
    """
    from landmarks._color import mahalanobis_min

    p = params or SymmetryParams()
    if cdm.ndim != 2:
        raise ValueError(f"cdm: expected an (H, W) colour distance map, got shape {cdm.shape}")
    if rgb is not None and rgb.shape[:2] != cdm.shape:
        raise ValueError(f"rgb: expected the shape of cdm {cdm.shape} + (3,), got {rgb.shape}")
    rows, ul, ur = trunk_region(left, right, cdm.shape)
    frac = _color_fraction_rows(rows, ul, ur, cdm, p.color_threshold)
    if frac >= p.color_fraction or rgb is None or not p.extra_models or rows.size == 0:
        return frac
    models = _extra_models(p.extra_models, color_model)
    if not models:
        return frac
    W = cdm.shape[1]
    a = np.clip(np.ceil(ul), 0, W - 1).astype(np.int64)  # columns a .. b, as _color_fraction_rows
    b = np.clip(np.floor(ur), 0, W - 1).astype(np.int64)
    ok = b >= a
    rr, a, b = rows[ok], a[ok], b[ok]
    n = int((b - a + 1).sum())
    if n == 0:
        return frac
    vv = np.repeat(rr, b - a + 1)
    uu = np.arange(n) - np.repeat(np.cumsum(b - a + 1) - (b - a + 1), b - a + 1) + np.repeat(a, b - a + 1)
    sel = cdm[vv, uu] >= p.color_threshold  # not tree-coloured by the map
    if not sel.any():
        return frac
    c = np.asarray(rgb, np.float32)[vv[sel], uu[sel]] * np.float32(255.0)
    d = mahalanobis_min(c, models[0])
    for m in models[1:]:
        d = np.minimum(d, mahalanobis_min(c, m))  # Eq. 2.7: the nearest component of any extra model
    return frac + float(np.count_nonzero(d < p.extra_sigma)) / n


def _color_fraction_rows(rows: np.ndarray, ul: np.ndarray, ur: np.ndarray, cdm: np.ndarray, thr: float) -> float:
    """:func:`_color_fraction` of the region given by its rows and extended left / right u."""
    if rows.size == 0:
        return 0.0
    W = cdm.shape[1]
    c0 = int(np.clip(np.floor(ul.min()), 0, W - 1))
    c1 = int(np.clip(np.ceil(ur.max()), 0, W - 1))
    a = np.maximum(np.ceil(ul), c0).astype(np.int64)
    b = np.minimum(np.floor(ur), c1).astype(np.int64)
    ok = b >= a
    n = int((b - a + 1)[ok].sum())
    if n == 0:
        return 0.0
    cs = _tree_row_counts(cdm, thr)
    r = rows[ok]
    return float((cs[r, b[ok] + 1] - cs[r, a[ok]]).sum()) / n


class _ExtendedTable:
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


def contour_features(c: np.ndarray, end_fit: int = 15) -> dict:
    """Per-contour quantities used by :func:`pair_measures` (computed once per contour)."""
    return {
        "bottom": end_direction(c, "bottom", n=end_fit),
        "top": end_direction(c, "top", n=end_fit),
        "skew": _max_skew(c),
    }


def contour_features_batch(contours: list[np.ndarray], end_fit: int = 15) -> list[dict]:
    """:func:`contour_features` of every contour (the end fits batched, the same values)."""
    bottom = end_directions(contours, "bottom", n=end_fit)
    top = end_directions(contours, "top", n=end_fit)
    skew = _max_skews(contours).tolist()
    return [{"bottom": bottom[k], "top": top[k], "skew": skew[k]} for k in range(len(contours))]


def pair_measures(s1: np.ndarray, s2: np.ndarray, end_fit: int = 15, f1: dict | None = None,
                  f2: dict | None = None, reject_early: "SymmetryParams | None" = None) -> dict | None:
    """All geometric attributes of a contour pair and the quantities of Eq. 2.27.

    Parameters
    ----------
    s1, s2 : ndarray (N, 2)
        Left and right contours, ordered top to bottom.
    end_fit : int
        Pixels from each end for the end-contour directions (delta_e).

    Returns
    -------
    dict
        ``theta_oa``, ``Ss`` (axis segment, px), ``overlap_class`` ("covered" | "overlapped" |
        "separated"), ``junction`` ("X" | "T" | "L"), ``proj1``, ``proj2`` (fractions of each
        contour's projection inside Ss), ``l1``, ``l2``, and ``L_s``, ``d_d``, ``AR``,
        ``d_theta``, ``d_l``, ``d_e``, ``d_sk``, ``d_al``, ``d_or``, ``S`` (Eq. 2.27).

    Notes
    -----
    Section 2.7.5.1: each contour is the straight segment between its end points P1 (top),
    P2 (bottom) and P3, P4. The axis Ls is the angle bisector through the intersection Pc with
    direction v_i1 + v_i2 (both unit vectors oriented downwards, the inner bisector); for
    parallel lines it is the equidistant line. theta_oa is the angle between the lines; Ss is the
    overlap of the end points' projections on the axis. Section 2.7.5.3: L_s is the distance
    between the axis's intersections with the lines P1P3 and P2P4; delta_d is the mean
    horizontal distance of the extended contours over the union of their rows (absolute value);
    delta_or = min(l1'/l1, l2'/l2) with l' the part of each contour's projection inside Ss.
    With ``reject_early`` (a SymmetryParams), None is returned as soon as the symbolic rules or
    constraints 1, 2 or 6 fail, before the costlier quantities are computed.
    """
    P1, P2, P3, P4 = s1[0], s1[-1], s2[0], s2[-1]
    d1, d2 = P2 - P1, P4 - P3
    l1, l2 = float(np.hypot(*d1)), float(np.hypot(*d2))
    u1, u2 = _unit(d1), _unit(d2)
    theta_oa = float(_angle(u1, u2))  # angle between the two lines
    Pc, s, t, par = _line_intersect(P1, u1, P3, u2)
    a = _unit(u1 + u2)
    if par or theta_oa < 1e-6:
        origin = 0.5 * (0.5 * (P1 + P2) + 0.5 * (P3 + P4))
        junction = "L"
    else:
        origin = Pc
        in1 = 0.0 <= s / l1 <= 1.0 if l1 > 0 else False
        in2 = 0.0 <= t / l2 <= 1.0 if l2 > 0 else False
        junction = "X" if (in1 and in2) else ("T" if (in1 or in2) else "L")
    tp = np.array([np.dot(P - origin, a) for P in (P1, P2, P3, P4)])
    lo1, hi1 = sorted(tp[:2])
    lo2, hi2 = sorted(tp[2:])
    Ss = max(0.0, min(hi1, hi2) - max(lo1, lo2))
    if Ss <= 0:
        oc = "separated"
    elif (lo1 <= lo2 and hi2 <= hi1) or (lo2 <= lo1 and hi1 <= hi2):
        oc = "covered"
    else:
        oc = "overlapped"
    proj1 = Ss / (hi1 - lo1) if hi1 > lo1 else 0.0
    proj2 = Ss / (hi2 - lo2) if hi2 > lo2 else 0.0
    if reject_early is not None:  # symbolic rules and constraints 1, 2, 6 need nothing more
        q = reject_early
        if (oc == "separated" or junction != "L" or theta_oa >= q.max_opening or Ss <= q.min_axis_segment
                or min(proj1, proj2) < q.min_projection):
            return None
    # L_s: axis against the lines joining corresponding end points (P1-P3 top, P2-P4 bottom)
    pit, _, _, par_t = _line_intersect(origin, a, P1, _unit(P3 - P1))
    pib, _, _, par_b = _line_intersect(origin, a, P2, _unit(P4 - P2))
    L_s = float(np.hypot(*(pit - pib))) if not (par_t or par_b) else Ss  # L_s = norm(p_it - p_ib)
    rows = np.arange(np.floor(min(P1[1], P3[1])), np.ceil(max(P2[1], P4[1])) + 1)
    d_d = float(np.abs(np.mean(_extended_u(s2, rows) - _extended_u(s1, rows))))  # delta_d
    AR = L_s / d_d if d_d > 0 else 0.0  # AR = L_s / delta_d
    d_theta = theta_oa  # delta_theta = arccos(v_s1 . v_s2)
    d_l = abs(l1 - l2) / max(l1, l2) if max(l1, l2) > 0 else 0.0  # delta_l
    f1 = f1 if f1 is not None else contour_features(s1, end_fit)
    f2 = f2 if f2 is not None else contour_features(s2, end_fit)
    d_e = abs(float(_angle(f1["bottom"], f2["bottom"]))) + abs(float(_angle(f1["top"], f2["top"])))  # delta_e = |d_e1| + |d_e2|
    d_sk = abs(f1["skew"] - f2["skew"])  # delta_sk = |sk1 - sk2|
    d_al = min(abs(P1[1] - P3[1]), abs(P2[1] - P4[1]))  # delta_al = min(|y1-y3|, |y2-y4|)
    d_or = min(proj1, proj2)  # delta_or = min(l1'/l1, l2'/l2)
    S = symmetry_strength(AR, d_theta, d_l, d_e, d_sk, d_or, L_s, d_d, d_al)
    return {
        "theta_oa": theta_oa, "Ss": Ss, "overlap_class": oc, "junction": junction,
        "proj1": proj1, "proj2": proj2, "l1": l1, "l2": l2, "L_s": L_s, "d_d": d_d, "AR": AR,
        "d_theta": d_theta, "d_l": d_l, "d_e": d_e, "d_sk": d_sk, "d_al": float(d_al),
        "d_or": d_or, "S": float(S),
    }


def pair_measures_batch(contours: list[np.ndarray], ii: np.ndarray, jj: np.ndarray, feats: list[dict],
                        table: "_ExtendedTable", p: "SymmetryParams") -> tuple[np.ndarray, dict]:
    """:func:`pair_measures` for many pairs at once, with the symbolic rules and constraints 1-7.

    Parameters
    ----------
    contours : list of ndarray (N, 2)
    ii, jj : ndarray (M,) int
        Left and right contour of each pair.
    feats : list of dict
        :func:`contour_features` of every contour.
    table : _ExtendedTable
        Extended u of every contour at every row.
    p : SymmetryParams

    Returns
    -------
    ok : ndarray (M,) bool
        The pair passes the symbolic rules (covered / overlapped, L junction) and constraints 1-7.
    m : dict of ndarray (M,)
        The attributes of :func:`pair_measures` (``overlap_class`` and ``junction`` omitted), and S.

    Notes
    -----
    The same equations as :func:`pair_measures`, evaluated as array operations over the pairs
    (the per-pair version is kept for single pairs and the tests); delta_d is the mean of the
    extended contours' difference over the union of their rows, from row-wise cumulative sums.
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
         "d_or": d_or, "S": S, "r0": r0, "r1": r1}
    return ok, m


def _passes_geometry(m: dict, p: SymmetryParams) -> bool:
    """Symbolic rules and the seven geometric constraints of section 2.7.5.1."""
    longer, shorter = max(m["l1"], m["l2"]), min(m["l1"], m["l2"])
    return (
        m["overlap_class"] in ("covered", "overlapped")
        and m["junction"] == "L"
        and m["theta_oa"] < p.max_opening  # (1)
        and m["Ss"] > p.min_axis_segment  # (2)
        and m["d_d"] > p.min_distance  # (3)
        and longer > p.min_longer  # (4)
        and shorter >= p.min_length_ratio * longer  # (5)
        and min(m["proj1"], m["proj2"]) >= p.min_projection  # (6)
        and m["d_d"] > 0 and m["L_s"] / m["d_d"] > p.min_aspect  # (7)
    )


def verify_pair(
    s1: np.ndarray,
    s2: np.ndarray,
    cdm: np.ndarray | None,
    mask_intensity: np.ndarray | None,
    mask_cdm: np.ndarray | None,
    p: SymmetryParams,
    polarities: tuple[int, int, int, int] | None = None,
    fraction=None,
) -> bool:
    """Consistency with image structure (section 2.7.5.2): colour check, then tables 2.5-2.7.

    ``polarities`` = (S1 intensity, S2 intensity, S1 colour, S2 colour), if already known;
    ``fraction``: a function of no argument returning the region's tree-coloured fraction (default
    :func:`_color_fraction` of the two contours), called only when the mask decision accepts.
    """
    if p.use_masks:
        if polarities is None:
            polarities = (_polarity(s1, mask_intensity), _polarity(s2, mask_intensity),
                          _polarity(s1, mask_cdm), _polarity(s2, mask_cdm))
        pi1, pi2, pc1, pc2 = polarities
        d_int = int(TABLE_2_6[pi1 + 1, pi2 + 1])
        d_col = int(TABLE_2_5[pc1 + 1, pc2 + 1]) if p.use_color else UNKNOWN
        if p.use_color and int(TABLE_2_7[d_int, d_col]) != ACCEPT:
            return False  # cheap mask decision first
    if p.use_color:
        if cdm is None:
            raise ValueError("cdm: the colour distance map is required when use_color is True")
        frac = fraction() if fraction is not None else _color_fraction(s1, s2, cdm, p.color_threshold)
        if frac < p.color_fraction:
            return False
    if not p.use_masks:
        return True
    if not p.use_color:
        return d_int != REJECT
    return int(TABLE_2_7[d_int, d_col]) == ACCEPT


_CHUNK = 16384  # pixels per batch of _interior_rejects


def _interior_rejects(contours, ii, jj, r0, r1, mu, tops, bots, table: "_ExtendedTable",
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


def _color_fractions(ii, jj, r0, r1, table: "_ExtendedTable", cdm: np.ndarray, thr: float) -> np.ndarray:
    """:func:`_color_fraction_rows` of many pairs at once: the region of pair (ii, jj) has rows
    r0..r1 clipped to the image and, in each row, the integer columns between the extended sides."""
    H, W = cdm.shape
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
    cs = _tree_row_counts(cdm, thr)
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


def _extra_fractions(ii, jj, r0, r1, table: "_ExtendedTable", cdm: np.ndarray, rgb: np.ndarray, models: list,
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


def border_contours(contours: list[np.ndarray], width: int, mask_cdm: np.ndarray | None,
                    margin: float = 2.0) -> tuple[list[np.ndarray], list[int], list[int]]:
    """Straight contours on the image border as the missing sides of border-cut trunks.

    NOT IN THE THESIS (``SymmetryParams.border_sides``). For each contour c with mean u at least
    ``margin`` px from the left border (u = 0) whose colour-mask polarity is +1 (a right side:
    the map increases to the right, table 2.5), a contour u = 0 over the integer rows from c's top
    row to its bottom row; for each such contour with polarity -1 (a left side) at least
    ``margin`` px from the right border, one at u = width - 1. With ``mask_cdm`` None the polarity
    is not tested (both borders).

    Parameters
    ----------
    contours : list of ndarray (N, 2)
        (u, v) pixels, top to bottom.
    width : int
        Image width W (pixels).
    mask_cdm : ndarray (H, W) int8 or None
        Colour edge mask (+1 where the colour distance map increases to the right).
    margin : float
        Pixels.

    Returns
    -------
    virtual : list of ndarray (M, 2)
        The border contours.
    owner : list of int
        Index in ``contours`` of the real side each border contour is paired with.
    side : list of int
        -1 for a left-border contour (the virtual contour is the trunk's left side), +1 right.
    """
    if not isinstance(width, (int, np.integer)) or width < 2:
        raise ValueError(f"width: expected an image width >= 2 (pixels), got {width!r}")
    pols = _polarities(contours, mask_cdm) if mask_cdm is not None else [0] * len(contours)
    virtual, owner, side = [], [], []
    for k, c in enumerate(contours):
        mu = float(c[:, 0].mean())
        v0, v1 = int(np.ceil(c[0, 1])), int(np.floor(c[-1, 1]))
        if v1 <= v0:
            continue
        rows = np.arange(v0, v1 + 1, dtype=np.float64)
        for sgn, u_b, want in ((-1, 0.0, 1), (1, float(width - 1), -1)):
            if abs(mu - u_b) < margin or (mask_cdm is not None and pols[k] != want):
                continue
            virtual.append(np.column_stack([np.full(rows.size, u_b), rows]))
            owner.append(k)
            side.append(sgn)
    return virtual, owner, side


def group_symmetry(
    contours: list[np.ndarray],
    cdm: np.ndarray | None = None,
    mask_intensity: np.ndarray | None = None,
    mask_cdm: np.ndarray | None = None,
    params: SymmetryParams | None = None,
    rgb: np.ndarray | None = None,
    color_model=None,
) -> list[SymmetricPair]:
    """Pair left and right trunk sides by symmetry (thesis section 2.7.5).

    Parameters
    ----------
    contours : list of ndarray (N, 2)
        Contours after proximity grouping.
    cdm : ndarray (H, W), optional
        Colour distance map in [0, 1] (required when ``params.use_color``).
    mask_intensity, mask_cdm : ndarray (H, W) int8, optional
        Edge classification masks (+1 where the map increases to the right).
    params : SymmetryParams, optional
    rgb : ndarray (H, W, 3) float in [0, 1], optional
        The image, for the colour check's ``extra_models`` (not used without it).
    color_model : ColorModel, optional
        The model ``cdm`` was computed with (skipped among ``extra_models``).

    Returns
    -------
    list of SymmetricPair
        One pair per equivalence set, sorted by decreasing strength.

    Notes
    -----
    1. Cheap vectorised pre-filter over all pairs (left contour = smaller mean u): row ranges
       overlap, opening angle, lengths (constraints 1, 4, 5).
    2. For the survivors the full attributes (:func:`pair_measures_batch`, array operations over
       the pairs), the symbolic rules
       (covered/overlapped, L-junction) and the seven constraints.
    2b. Not in the thesis (``max_interior``): pairs whose region holds another contour over more
       than half of its rows are rejected.
    3. Regional verification (:func:`verify_pair`): at least 80 % of the region pixels below 0.4
       in the colour distance map, then tables 2.5-2.7. The Asmar baseline skips this.
       Not in the thesis (``extra_models``): a region failing the check whose masks accept it is
       counted again with the extra models' colours also tree-coloured (:func:`_extra_fractions`).
    4. Strength by Eq. 2.27; for every contour its best strength; a pair is selected when its
       strength is within 1/10 of the best of both its contours; contours without a selected
       pair are dropped. Equivalence sets of selected pairs (union-find); each set is
       represented by its mutually maximal pair (the strongest pair of the set whose contours
       are each other's best).
    5. Base = midpoint of the bottom end points, top = midpoint of the top end points, width =
       delta_d (2.7.5.3).

    References
    ----------
    Ali (2010), section 2.7.5, tables 2.5-2.7, Eq. 2.27, figures 2.32-2.36.
    """
    p = params or SymmetryParams()
    n = len(contours)
    n_real = n
    border_owner: dict[int, int] = {}  # border contour index -> its real side (border_sides)
    if p.border_sides and p.use_color and cdm is not None and n >= 1:
        virtual, owner, _ = border_contours(contours, int(cdm.shape[1]), mask_cdm if p.use_masks else None,
                                            p.border_margin)
        if virtual:
            contours = list(contours) + virtual
            border_owner = {n_real + t: k for t, k in enumerate(owner)}
            n = len(contours)
    if n < 2:
        return []
    tops = np.array([c[0] for c in contours])
    bots = np.array([c[-1] for c in contours])
    d = bots - tops
    lens = np.hypot(d[:, 0], d[:, 1])
    un = d / np.maximum(lens, 1e-12)[:, None]
    mu = np.array([c[:, 0].mean() for c in contours])
    # vectorised pre-filter over all ordered pairs (i left of j)
    left_of = mu[:, None] < mu[None, :]
    rows_overlap = (np.minimum(bots[:, None, 1], bots[None, :, 1]) - np.maximum(tops[:, None, 1], tops[None, :, 1])) > p.min_axis_segment * 0.5
    cosang = np.clip(un @ un.T, -1, 1)
    opening = np.arccos(cosang) < p.max_opening
    longer = np.maximum(lens[:, None], lens[None, :])
    shorter = np.minimum(lens[:, None], lens[None, :])
    size_ok = (longer > p.min_longer) & (shorter >= p.min_length_ratio * longer)
    # loose bounds of constraints 3, 6 and 7 with the mean horizontal distance du standing in for
    # delta_d and the row overlap for the axis segment (quasi-vertical contours)
    du = mu[None, :] - mu[:, None]
    ov = np.minimum(bots[:, None, 1], bots[None, :, 1]) - np.maximum(tops[:, None, 1], tops[None, :, 1])
    span = np.maximum(bots[:, None, 1], bots[None, :, 1]) - np.minimum(tops[:, None, 1], tops[None, :, 1])
    dv = np.maximum(d[:, 1], 1.0)
    proj_ok = (ov >= 0.8 * p.min_projection * dv[:, None]) & (ov >= 0.8 * p.min_projection * dv[None, :])
    dist_ok = (du > 0.5 * p.min_distance) & (du < 2.0 * span / max(p.min_aspect, 1e-9) + 10.0)
    allowed = left_of & rows_overlap & opening & size_ok & proj_ok & dist_ok
    if border_owner:  # a border contour pairs with its own real side only
        allowed[n_real:, :] = False
        allowed[:, n_real:] = False
        for b, k in border_owner.items():
            allowed[b, k] = left_of[b, k] & rows_overlap[b, k] & opening[b, k] & size_ok[b, k] & proj_ok[b, k] & dist_ok[b, k]
            allowed[k, b] = left_of[k, b] & rows_overlap[k, b] & opening[k, b] & size_ok[k, b] & proj_ok[k, b] & dist_ok[k, b]
    ii, jj = np.nonzero(allowed)
    strengths: dict[tuple[int, int], tuple[float, dict]] = {}

    pols: dict[tuple[int, int], int] = {}

    def pol(k: int, mask) -> int:
        key = (k, id(mask))
        if key not in pols:
            pols[key] = _polarity(contours[k], mask)
        return pols[key]

    if ii.size == 0:
        return []
    table = _ExtendedTable(contours)
    ok, mb = pair_measures_batch(contours, ii, jj, contour_features_batch(contours, p.end_fit), table, p)
    H = cdm.shape[0] if cdm is not None else None
    cand = np.flatnonzero(ok)
    if p.max_interior < 1.0 and cand.size:
        cand = cand[~_interior_rejects(contours, ii[cand], jj[cand], mb["r0"][cand], mb["r1"][cand], mu, tops,
                                       bots, table, p)]
    frac = None
    if p.use_color and cdm is not None and cand.size:
        frac = _color_fractions(ii[cand], jj[cand], mb["r0"][cand], mb["r1"][cand], table, cdm,
                                p.color_threshold)
    if p.use_masks and cand.size:  # every polarity the loop asks for, batched (the same values)
        ks = np.unique(np.concatenate([ii[cand], jj[cand]])).tolist()
        for mask in (mask_intensity, mask_cdm):
            for k, r in zip(ks, _polarities([contours[k] for k in ks], mask)):
                pols[(k, id(mask))] = r
        for b, k in border_owner.items():  # the border side takes the polarity tables 2.5 / 2.6 accept
            left_border = contours[b][0, 0] < contours[k][0, 0]
            pols[(b, id(mask_cdm))] = -1 if left_border else 1
            if mask_intensity is not mask_cdm:
                pols[(b, id(mask_intensity))] = -pols.get((k, id(mask_intensity)), 0)
    if frac is not None and rgb is not None and p.extra_models and p.use_masks:
        extra = _extra_models(p.extra_models, color_model)
        if extra:
            retry = []
            for t, q in enumerate(cand.tolist()):
                if frac[t] >= p.color_fraction:
                    continue
                i, j = int(ii[q]), int(jj[q])
                d_int = int(TABLE_2_6[pol(i, mask_intensity) + 1, pol(j, mask_intensity) + 1])
                d_col = int(TABLE_2_5[pol(i, mask_cdm) + 1, pol(j, mask_cdm) + 1])
                if int(TABLE_2_7[d_int, d_col]) == ACCEPT:
                    retry.append(t)
            if retry:
                rt = np.asarray(retry)
                frac[rt] = _extra_fractions(ii[cand[rt]], jj[cand[rt]], mb["r0"][cand[rt]], mb["r1"][cand[rt]],
                                            table, cdm, rgb, extra, p, frac[rt])
    for t, q in enumerate(cand.tolist()):
        i, j = int(ii[q]), int(jj[q])
        if not verify_pair(contours[i], contours[j], cdm, mask_intensity, mask_cdm, p,
                           (pol(i, mask_intensity), pol(j, mask_intensity), pol(i, mask_cdm), pol(j, mask_cdm)),
                           fraction=(lambda t=t: float(frac[t])) if frac is not None else None):
            continue
        strengths[(i, j)] = (float(mb["S"][q]), {"d_d": float(mb["d_d"][q])})
    if not strengths:
        return []
    # the nodes of a pair (i, j): its two contours, or with side_roles its left contour's left role
    # (2 i) and its right contour's right role (2 j + 1)
    node = (lambda k: (2 * k[0], 2 * k[1] + 1)) if p.side_roles else (lambda k: k)
    n_nodes = 2 * n if p.side_roles else n
    best = np.full(n_nodes, -np.inf)
    for k, (S, _) in strengths.items():
        a, b = node(k)
        best[a] = max(best[a], S)
        best[b] = max(best[b], S)

    def within(S, b):
        return S >= b - abs(b) * p.selection

    if p.select_both:
        selected = {k: v for k, v in strengths.items() if within(v[0], best[node(k)[0]]) and within(v[0], best[node(k)[1]])}
    else:
        selected = {k: v for k, v in strengths.items() if within(v[0], best[node(k)[0]]) or within(v[0], best[node(k)[1]])}
    parent = list(range(n_nodes))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for k in selected:
        ri, rj = find(node(k)[0]), find(node(k)[1])
        if ri != rj:
            parent[rj] = ri
    sets: dict[int, list[tuple[int, int]]] = {}
    for k in selected:
        sets.setdefault(find(node(k)[0]), []).append(k)
    out = []
    emit = []  # (pair, strength, d_d) to output
    for pairs in sets.values():
        # best pair of each contour within the set, then mutual maxima
        bi: dict[int, tuple[float, tuple[int, int]]] = {}
        for k in pairs:
            S = selected[k][0]
            for c in node(k):
                if c not in bi or S > bi[c][0]:
                    bi[c] = (S, k)
        mutual = [k for k in pairs if bi[node(k)[0]][1] == k and bi[node(k)[1]][1] == k]
        if p.one_per_set or not mutual:
            reps = [max(mutual or pairs, key=lambda kk: selected[kk][0])]
        else:
            reps = mutual
        emit += [(k, selected[k][0], selected[k][1]["d_d"]) for k in reps]
    for k, S, d_d in emit:
        L, R = contours[k[0]], contours[k[1]]
        if p.base_from_extended:
            vb = float(max(L[-1, 1], R[-1, 1]))
            vt = float(min(L[0, 1], R[0, 1]))
            rows = np.array([vt, vb])
            ul, ur = _extended_u(L, rows), _extended_u(R, rows)
            base = (float((ul[1] + ur[1]) / 2), vb)
            top = (float((ul[0] + ur[0]) / 2), vt)
        else:
            base = (float((L[-1, 0] + R[-1, 0]) / 2), float((L[-1, 1] + R[-1, 1]) / 2))
            top = (float((L[0, 0] + R[0, 0]) / 2), float((L[0, 1] + R[0, 1]) / 2))
        border = -1 if k[0] in border_owner else (1 if k[1] in border_owner else 0)
        out.append(SymmetricPair(L, R, k[0], k[1], float(S), float(d_d), base, top, border))
    out.sort(key=lambda t: -t.strength)
    return out
