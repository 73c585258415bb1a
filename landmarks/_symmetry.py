"""Edge grouping based on symmetry (thesis section 2.7.5, tables 2.5-2.7, Eq. 2.27).

The pair geometry is in :mod:`landmarks._pair_measures`, the consistency checks of 2.7.5.2 in
:mod:`landmarks._symmetry_checks`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from landmarks._bands import ACCEPT, polarities
from landmarks._pair_measures import ExtendedTable, _extended_u, contour_features, pair_measures
from landmarks._symmetry_checks import (TABLE_2_5, TABLE_2_6, TABLE_2_7, _color_fractions, _extra_fractions,
                                        _extra_models, _interior_rejects, tree_row_counts, verify_pair)

__all__ = ["SymmetryParams", "SymmetricPair", "group_symmetry", "border_contours"]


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
        Fraction of region pixels that must be tree-coloured (dimensionless). Thesis: 0.8.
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
        Not in the thesis (1.0 = off, the thesis's rule). A pair is rejected when another contour
        lies inside its region (at least ``interior_margin`` px from both sides) over more than this
        fraction of the region's rows: the region then holds a second boundary, typically the
        region between the outer sides of two neighbouring trunks, whose long sides give it a larger
        d_or L_s term in Eq. 2.27 than a thin trunk whose one side is broken, so that the thin
        trunk's own pair would not be selected.
    interior_margin : float
        Pixels from each side within which a contour does not count as interior.
    border_sides : bool
        Not in the thesis (False = the thesis). A trunk cut by the image border has one side
        contour only; the border column stands in for the other side: every contour at least
        ``border_margin`` px from a border (an end of the frame's width) whose colour-mask polarity
        is that of the side facing the border (+1 for a right side, -1 for a left side, table 2.5)
        is also paired with a straight vertical contour on that border column over the contour's
        rows (:func:`border_contours`). The pair goes through the same constraints 1-7, the
        interior test, the colour check of 2.7.5.2 and the selection as any pair; in tables
        2.5-2.7 the border contour takes the accepting polarity (the decision rests on the real
        side alone). Needs the colour distance map (unused by the Asmar baseline). The trunk
        choice prefers a trunk of two real sides to a border trunk (``ChoiceParams``).
    border_margin : float
        A contour whose mean u lies closer than this to a border gets no border partner (pixels).
    extra_models : tuple
        Not in the thesis (``()`` is the thesis's check). Tree colour models whose colours the
        colour check of 2.7.5.2 also accepts: names of packaged scene models
        (``landmarks/data/scene_color_<name>.json``) or ``ColorModel`` instances; the detector's
        own colour model is skipped. For a pair whose region fails the check with the colour
        distance map and whose edge masks accept it (tables 2.5-2.7), a region pixel at or above
        ``color_threshold`` in the map also counts as tree-coloured when its Mahalanobis distance
        (Eq. 2.7-2.8) to the nearest component of these models is below ``extra_sigma``, computed
        on those regions' pixels only (without the map's morphology and diffusion). The colour
        distance map itself, and with it the edges, continuity, the masks and the base
        refinement, is unchanged. The default adds the pine bark of the lowcontrast scene, which
        the forest scene also draws and which the shipped grey-brown bark model places near the
        threshold.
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
        Selection and equivalence sets per side role (False is the thesis's per-contour reading
        of 2.7.5.3). The thesis keeps "the maximum symmetry strength value ... for each edge
        contour" and does not consider a contour that bounds two trunks: the contour between two
        touching trunks is the right side of one and the left side of the other, so the weaker
        trunk is never within 1/10 of that contour's maximum, and the equivalence sets (pairs with
        a common contour) join the two trunks, of which one is kept. With ``side_roles`` each
        contour has a maximum as a left side and one as a right side, a pair must be within 1/10
        of its left contour's left maximum and its right contour's right maximum
        (``select_both``), and the sets join pairs through a common contour in the same role; the
        mutually maximal pair represents each set as before. Used with ``ChoiceParams.side_roles``
        (heuristic 3 of 2.7.5.4 would reject the weaker trunk again). The ``"asmar"`` baseline
        keeps the thesis's selection (``run_detector``): without its colour check the background
        between two trunks would pass as well.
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
    pols = polarities(contours, mask_cdm)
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
    2. For the survivors the full attributes (:func:`landmarks._pair_measures.pair_measures`, array
       operations over the pairs), the symbolic rules (covered/overlapped, L-junction) and the
       seven constraints.
    2b. Not in the thesis (``max_interior``): pairs whose region holds another contour over more
       than that fraction of its rows are rejected.
    3. Regional verification (:func:`landmarks._symmetry_checks.verify_pair`): at least
       ``color_fraction`` of the region pixels below ``color_threshold`` in the colour distance
       map, then tables 2.5-2.7. The Asmar baseline skips this. Not in the thesis
       (``extra_models``): a region failing the check whose masks accept it is counted again with
       the extra models' colours also tree-coloured.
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
    if ii.size == 0:
        return []
    table = ExtendedTable(contours)
    ok, mb = pair_measures(contours, ii, jj, contour_features(contours, p.end_fit), table, p)
    cand = np.flatnonzero(ok)
    if p.max_interior < 1.0 and cand.size:
        cand = cand[~_interior_rejects(contours, ii[cand], jj[cand], mb["r0"][cand], mb["r1"][cand], mu, tops,
                                       bots, table, p)]
    frac = None
    if p.use_color and cdm is not None and cand.size:
        frac = _color_fractions(ii[cand], jj[cand], mb["r0"][cand], mb["r1"][cand], table,
                                tree_row_counts(cdm, p.color_threshold))
    # polarity of every contour of a candidate pair in the intensity and colour masks (0 elsewhere)
    pol_i, pol_c = [0] * n, [0] * n
    if p.use_masks and cand.size:
        ks = np.unique(np.concatenate([ii[cand], jj[cand]])).tolist()
        for pol, mask in ((pol_i, mask_intensity), (pol_c, mask_cdm)):
            for k, r in zip(ks, polarities([contours[k] for k in ks], mask)):
                pol[k] = r
        for b, k in border_owner.items():  # the border side takes the polarity tables 2.5 / 2.6 accept
            left_border = contours[b][0, 0] < contours[k][0, 0]
            pol_c[b] = -1 if left_border else 1
            pol_i[b] = pol_c[b] if mask_intensity is mask_cdm else -pol_i[k]
    if frac is not None and rgb is not None and p.extra_models and p.use_masks:
        extra = _extra_models(p.extra_models, color_model)
        if extra:
            retry = []
            for t, q in enumerate(cand.tolist()):
                if frac[t] >= p.color_fraction:
                    continue
                i, j = int(ii[q]), int(jj[q])
                d_int = int(TABLE_2_6[pol_i[i] + 1, pol_i[j] + 1])
                d_col = int(TABLE_2_5[pol_c[i] + 1, pol_c[j] + 1])
                if int(TABLE_2_7[d_int, d_col]) == ACCEPT:
                    retry.append(t)
            if retry:
                rt = np.asarray(retry)
                frac[rt] = _extra_fractions(ii[cand[rt]], jj[cand[rt]], mb["r0"][cand[rt]], mb["r1"][cand[rt]],
                                            table, cdm, rgb, extra, p, frac[rt])
    for t, q in enumerate(cand.tolist()):
        i, j = int(ii[q]), int(jj[q])
        if not verify_pair(contours[i], contours[j], cdm, mask_intensity, mask_cdm, p,
                           (pol_i[i], pol_i[j], pol_c[i], pol_c[j]),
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
