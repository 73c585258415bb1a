"""Base refinement: a trunk's sides prolonged downwards while the region still looks like the trunk.

NOT IN THE THESIS as a separate step (on by default; ``BaseParams(extend=False)`` is the thesis).
Section 2.7.5.4 puts the base at the bottom end points of the two side contours; section 2.7.5.2
verifies a trunk by
the regional attributes of the region between its sides. Where the side contours stop above the
foot (the foot meets foggy litter with far less contrast than the trunk has against the fog above)
this step applies the same kind of regional verification row by row below the base: the sides are
prolonged along their fitted end lines as long as each row passes a test. Rule ``"mean"``: the
region between them keeps the trunk's colour distance and intensity (band means within a threshold
of the trunk's own lower part) and stays tree-coloured (the colour check of 2.7.5.2 on the row).
Rule ``"surround"`` (default): the region between them still
differs in colour from the image beside the trunk at the same row, on both sides (bark does not
look like its surroundings; below the foot, litter lies between the prolonged sides and beside
them alike). Neither test is in the thesis; the thesis's band statistics (2.6.2, 2.7.2) compare a
contour's two sides, which is what the second rule does row by row with the whole interior.
Optionally (``foot_search``), before prolonging, the base first moves up to where the region between
the sides leaves the bark's colour: side contours that run on past the foot down the edges of the
trunk's own cast shadow (a camera facing the sun) end on the shadow, whose interior is ground-coloured.
Optionally (``ground_cut``), after prolonging, the base moves up to where the region between the sides
stops looking like the bark above it and looks like the ground beside it instead: a side that runs on
down the edge of a neighbouring trunk, or an extension that crossed into litter of the bark's brightness,
ends on ground.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from landmarks._linking import end_directions, row_table

__all__ = ["BaseParams", "extend_bases"]

RULES = ("surround", "mean", "both")


@dataclass(frozen=True)
class BaseParams:
    """Parameters of the base refinement (not in the thesis; ``extend=False`` is the thesis).

    Attributes
    ----------
    extend : bool
        Prolong the sides below the base while the region looks like the trunk (False is the
        thesis's base).
    ref_rows : int
        Rows of the trunk region just above the base whose interior gives the reference means
        (pixels).
    mu_th : float
        Largest difference of a row's interior mean from the reference mean, in grey levels of the
        map scaled to 0..255, for both the colour distance map and the intensity (rule ``"mean"``).
    color_threshold, color_fraction : float
        The colour check of 2.7.5.2 applied to one row: at least ``color_fraction`` of the row's
        interior pixels below ``color_threshold`` in the colour distance map (rule ``"mean"``).
    max_rows : float
        At most this many rows are added, as a multiple of the trunk's width (and at most
        ``max_rows_px``).
    max_rows_px : int
        Absolute bound on the added rows (pixels).
    stop_run : int
        The extension ends at the first run of this many failing rows; the base goes to the last
        passing row before it (rows).
    margin : int
        Interior = columns strictly inside the sides, ``margin`` pixels away from each (pixels).
    end_fit : int
        Pixels from the bottom end used for each side's TLS end direction (pixels).
    retract : float
        Before prolonging, the base may also move up, by at most this multiple of the trunk's width
        (0: never): scanning down from that height, the bottom goes to the last row before the
        first ``stop_run`` rows whose interior fails the mean and colour tests (contours that run on
        past the foot into dark ground of another colour).
    min_contrast : float
        A row passes only if, in the colour distance map or the intensity, the interior mean differs
        from the mean of the ``band_width`` pixels just outside one of the sides (``band_offset`` px
        away) by at least this (map units; 0: off): the trunk must still stand out from what is
        beside it, so that the extension does not run on into litter of the trunk's own appearance
        (rule ``"mean"``).
    band_offset, band_width : int
        o and w of section 2.6.2 for those outside bands (pixels).
    rule : {"surround", "mean", "both"}
        Which test a row below the base must pass. ``"mean"``: the mean tests against the reference
        rows (``mu_th``), the one-row colour check (``color_threshold``, ``color_fraction``) and the
        side contrast (``min_contrast``). ``"surround"`` (default): the row's interior must differ
        in colour from the image strips beside the trunk on *both* sides at the same row, by at
        least ``surround_th``: bark does not look like its surroundings, while below the foot the
        interior is litter that looks like the litter beside it (see the Notes of
        :func:`extend_bases`). ``"both"``: both tests.
    surround_th : float
        Smallest RGB distance (RGB in [0, 1]) between the row's interior mean colour and the mean
        colour of the more similar of the two side strips (rule ``"surround"``).
    surround_width : float
        Width of each side strip as a fraction of the trunk's width (at least
        ``surround_min_px``).
    surround_min_px : int
        Smallest strip width (pixels).
    surround_offset : int
        Gap between a side and its strip (pixels): the left strip is columns
        [floor(u_l) - o - s + 1, floor(u_l) - o], the right one [ceil(u_r) + o, ceil(u_r) + o + s - 1].
    foot_search : float
        Before prolonging, look for the foot in the sides' lowest rows: at most this multiple of the
        trunk's width (and at most ``foot_search_px``) above the base (widths; 0: off). Scanning down
        these rows, the base moves to the last row before the first ``foot_run`` rows whose interior
        leaves the bark's colour: fewer than ``color_fraction`` of its pixels below
        ``color_threshold`` in the colour distance map, and its mean colour distance above the
        reference rows' by more than ``foot_rise``. Where it moves, the sides are not prolonged.
    foot_search_px : int
        Absolute bound on the rows searched for the foot (pixels).
    foot_rise : float
        Smallest rise of a row's interior mean colour distance over the reference rows' for the row
        to leave the bark's colour (grey levels of the 0..255 scale).
    foot_run : int
        Consecutive rows that must leave the bark's colour to mark the foot (rows).
    ground_cut : float
        After prolonging, look for ground between the sides' lowest rows: in the rows the
        extension added and at most this multiple of the trunk's width (and at most
        ``ground_cut_px``) above them (widths; 0: off). Scanning
        down these rows, the base moves to the last row before the first ``ground_cut_run`` rows
        whose interior's mean RGB lies more than ``ground_cut_rgb`` from that of the ``ref_rows``
        rows above them (the bark) and less than ``ground_cut_strip`` from the mean RGB of one of
        the strips beside the sides (``surround_width``, ``surround_min_px``, ``surround_offset``):
        what lies between the sides there is what lies beside them.
    ground_cut_px : int
        Absolute bound on the rows searched for ground (pixels).
    ground_cut_rgb : float
        Smallest RGB distance (RGB in [0, 1]) of a row's interior mean colour from the bark's for
        the row to be ground.
    ground_cut_strip : float
        Largest RGB distance (RGB in [0, 1]) of a row's interior mean colour from the nearer side
        strip's for the row to be ground.
    ground_cut_run : int
        Consecutive ground rows that mark the foot (rows).
    surround_mu : float
        With rule ``"surround"``, a row also fails if its interior mean differs from the reference
        rows' mean by ``surround_mu`` or more in the colour distance map or the intensity (grey
        levels of the 0..255 scale; 0: off): a guard against gross changes only, such as the
        trunk's own shadow on the grass below the foot, which differs from the lit grass beside it.
    """

    extend: bool = True
    ref_rows: int = 20  # pixels
    mu_th: float = 16.0  # grey levels (0..255 scale)
    color_threshold: float = 0.4  # map units
    color_fraction: float = 0.7  # fraction of the row's interior
    max_rows: float = 5.0  # widths
    max_rows_px: int = 120  # pixels
    stop_run: int = 3  # rows
    margin: int = 1  # pixels
    end_fit: int = 15  # pixels
    retract: float = 0.0  # widths
    min_contrast: float = 0.02  # map units
    band_offset: int = 1  # pixels
    band_width: int = 3  # pixels
    rule: str = "surround"  # "surround" | "mean" | "both"
    surround_th: float = 0.06  # RGB distance, RGB in [0, 1]
    surround_width: float = 0.5  # fraction of the trunk's width
    surround_min_px: int = 3  # pixels
    surround_offset: int = 1  # pixels
    surround_mu: float = 45.0  # grey levels (0..255 scale)
    foot_search: float = 0.0  # widths (0: off)
    foot_search_px: int = 20  # pixels
    foot_rise: float = 48.0  # grey levels (0..255 scale)
    foot_run: int = 2  # rows
    ground_cut: float = 0.0  # widths (0: off)
    ground_cut_px: int = 60  # pixels
    ground_cut_rgb: float = 0.09  # RGB distance, RGB in [0, 1]
    ground_cut_strip: float = 0.10  # RGB distance, RGB in [0, 1]
    ground_cut_run: int = 3  # rows

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"BaseParams.rule: expected one of {', '.join(RULES)}, got {self.rule!r}")
        if not (np.isfinite(self.surround_th) and self.surround_th >= 0):
            raise ValueError(f"BaseParams.surround_th: expected a number >= 0 (RGB distance), got {self.surround_th!r}")
        if not (np.isfinite(self.surround_mu) and self.surround_mu >= 0):
            raise ValueError(f"BaseParams.surround_mu: expected a number >= 0 (grey levels; 0 = off), got {self.surround_mu!r}")
        if not (np.isfinite(self.surround_width) and self.surround_width > 0):
            raise ValueError(f"BaseParams.surround_width: expected a positive fraction of the width, got {self.surround_width!r}")
        if not (np.isfinite(self.foot_search) and self.foot_search >= 0):
            raise ValueError(f"BaseParams.foot_search: expected a number >= 0 (widths; 0 = off), got {self.foot_search!r}")
        if not (np.isfinite(self.ground_cut) and self.ground_cut >= 0):
            raise ValueError(f"BaseParams.ground_cut: expected a number >= 0 (widths; 0 = off), got {self.ground_cut!r}")
        for name in ("ground_cut_rgb", "ground_cut_strip"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val >= 0):
                raise ValueError(f"BaseParams.{name}: expected a number >= 0 (RGB distance), got {val!r}")
        if not (np.isfinite(self.foot_rise) and self.foot_rise >= 0):
            raise ValueError(f"BaseParams.foot_rise: expected a number >= 0 (grey levels), got {self.foot_rise!r}")
        for name in ("ref_rows", "stop_run", "max_rows_px", "end_fit", "band_width", "surround_min_px",
                     "foot_search_px", "foot_run", "ground_cut_px", "ground_cut_run"):
            val = getattr(self, name)
            if not isinstance(val, (int, np.integer)) or isinstance(val, bool) or val < 1:
                raise ValueError(f"BaseParams.{name}: expected an integer >= 1, got {val!r}")
        for name in ("margin", "band_offset", "surround_offset"):
            val = getattr(self, name)
            if not isinstance(val, (int, np.integer)) or isinstance(val, bool) or val < 0:
                raise ValueError(f"BaseParams.{name}: expected an integer >= 0, got {val!r}")
        if not (np.isfinite(self.retract) and self.retract >= 0):
            raise ValueError(f"BaseParams.retract: expected a number >= 0 (widths; 0 = off), got {self.retract!r}")
        if not (np.isfinite(self.min_contrast) and self.min_contrast >= 0):
            raise ValueError(f"BaseParams.min_contrast: expected a number >= 0, got {self.min_contrast!r}")
        for name in ("mu_th", "max_rows"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise ValueError(f"BaseParams.{name}: expected a positive number, got {val!r}")
        for name in ("color_threshold", "color_fraction"):
            val = getattr(self, name)
            if not (0.0 <= val <= 1.0):
                raise ValueError(f"BaseParams.{name}: expected a number in [0, 1], got {val!r}")


def _row_interiors(rows: np.ndarray, ul: np.ndarray, ur: np.ndarray, margin: int, W: int):
    """Integer column ranges [a, b] strictly inside the sides in each row (clipped to the image)."""
    a = np.maximum(np.floor(ul).astype(np.int64) + 1 + margin, 0)
    b = np.minimum(np.ceil(ur).astype(np.int64) - 1 - margin, W - 1)
    return a, b


class _Block:
    """Row-wise cumulative sums of the colour distance map, the intensity, the tree-colour
    indicator (colour distance below the threshold) and, if given, the three RGB channels over one
    trunk's rows and the columns of all its ranges, so that every row mean the refinement asks for
    is two look-ups (one cumulative sum per trunk instead of one per map and range: the per-call
    overhead was most of the cost)."""

    def __init__(self, cdm, intensity, threshold: float, r0: int, r1: int, c0: int, c1: int, rgb=None):
        self.r0, self.c0, self.nc = r0, c0, c1 - c0 + 1
        c = cdm[r0 : r1 + 1, c0 : c1 + 1]
        maps = [c, intensity[r0 : r1 + 1, c0 : c1 + 1], c < threshold]
        if rgb is not None:
            maps += [rgb[r0 : r1 + 1, c0 : c1 + 1, k] for k in range(3)]
        src = np.stack(maps)
        self.cs = np.zeros((len(maps), r1 - r0 + 1, self.nc + 1))
        np.cumsum(src, axis=2, dtype=np.float64, out=self.cs[:, :, 1:])

    def means(self, r: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(maps, len(r)): means of the maps over columns a..b of block rows r (NaN if empty)."""
        n = b - a + 1
        s = (self.cs[:, r, np.minimum(np.maximum(b - self.c0 + 1, 0), self.nc)]
             - self.cs[:, r, np.minimum(np.maximum(a - self.c0, 0), self.nc)])  # S(b + 1) - S(a)
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)  # mean = (S(b + 1) - S(a)) / n


def _bottom(t) -> int:
    """The trunk's lowest row: the lower of its sides' last points."""
    return int(np.floor(max(t.left[-1, 1], t.right[-1, 1])))


def _lowest_rows(t, n_up: int, p: BaseParams, W: int):
    """The ``ref_rows`` reference rows and the ``n_up`` rows searched above trunk ``t``'s bottom row: the
    sides' row tables, the rows, the sides' columns and the interiors' column ranges in each."""
    tables = (row_table(t.left), row_table(t.right))
    rows = np.arange(_bottom(t) - n_up - p.ref_rows + 1, _bottom(t) + 1)  # reference rows, then the rows searched
    ul, ur = np.interp(rows, *tables[0]), np.interp(rows, *tables[1])
    a, b = _row_interiors(rows, ul, ur, p.margin, W)
    return tables, rows, ul, ur, a, b


def _foot_cut(t, cdm: np.ndarray, intensity: np.ndarray, p: BaseParams):
    """The trunk cut at the foot found in its sides' lowest rows (see ``BaseParams.foot_search``), or None."""
    W = cdm.shape[1]
    vb = _bottom(t)
    top_v = int(np.ceil(max(t.left[0, 1], t.right[0, 1])))
    width = max(t.width, 1.0)
    n_up = min(int(np.floor(p.foot_search * width)), p.foot_search_px, vb - top_v - p.ref_rows)
    if n_up < p.foot_run:
        return None
    tables, rows, _, _, a, b = _lowest_rows(t, n_up, p, W)
    ok = b >= a
    if not ok[: p.ref_rows].any():
        return None
    blk = _Block(cdm, intensity, p.color_threshold, int(rows[0]), int(rows[-1]), int(a[ok].min()), int(b[ok].max()))
    m = blk.means(np.arange(rows.size), a, b)
    w_ref = np.maximum(b[: p.ref_rows] - a[: p.ref_rows] + 1, 0)
    mu_c = float(np.nansum(m[0, : p.ref_rows] * w_ref) / w_ref.sum())  # reference colour distance
    rc, tree = m[0, p.ref_rows :], m[2, p.ref_rows :]
    leaves = (tree < p.color_fraction) & ((rc - mu_c) * 255.0 > p.foot_rise)  # NaN (empty row): False
    start = _first_run(leaves, p.foot_run)
    if start is None:
        return None
    return _cut_at(t, int(rows[p.ref_rows + start]) - 1, tables)  # the last row before the run


def _cut_at(t, v_new: int, tables):
    """The trunk with its sides cut below row v_new and its base at their midpoint there (None if a side
    keeps fewer than 2 points)."""
    L2, R2 = t.left[t.left[:, 1] <= v_new + 0.5], t.right[t.right[:, 1] <= v_new + 0.5]
    if L2.shape[0] < 2 or R2.shape[0] < 2:
        return None
    base = (float((np.interp(v_new, *tables[0]) + np.interp(v_new, *tables[1])) / 2), float(v_new))
    return replace(t, left=L2, right=R2, base=base)


def _first_run(flags: np.ndarray, n: int) -> int | None:
    """Index of the first of ``n`` consecutive True flags, or None."""
    run = np.convolve(flags.astype(np.int64), np.ones(n, np.int64), "valid")
    start = np.flatnonzero(run >= n)
    return int(start[0]) if start.size else None


def _ground_cut(t, v_sides: int, cdm: np.ndarray, intensity: np.ndarray, rgb: np.ndarray, p: BaseParams):
    """The trunk cut where ground begins between its sides' lowest rows (see ``BaseParams.ground_cut``), or
    None. ``v_sides``: the bottom row of the sides before they were prolonged."""
    W = cdm.shape[1]
    vb = _bottom(t)
    top_v = int(np.ceil(max(t.left[0, 1], t.right[0, 1])))
    width = max(t.width, 1.0)
    n_up = min(int(min(p.ground_cut * width, p.ground_cut_px)) + max(vb - v_sides, 0), vb - top_v - p.ref_rows)
    if n_up < p.ground_cut_run:
        return None
    tables, rows, ul, ur, a, b = _lowest_rows(t, n_up, p, W)
    w_ref = np.maximum(b[: p.ref_rows] - a[: p.ref_rows] + 1, 0)
    if w_ref.sum() == 0:
        return None
    s_px = max(p.surround_min_px, int(round(p.surround_width * width)))
    fl, cr = np.floor(ul).astype(np.int64), np.ceil(ur).astype(np.int64)
    sla, slb = np.maximum(fl - p.surround_offset - s_px + 1, 0), np.minimum(fl - p.surround_offset, W - 1)
    sra, srb = np.maximum(cr + p.surround_offset, 0), np.minimum(cr + p.surround_offset + s_px - 1, W - 1)
    lo, hi = np.concatenate([a, sla, sra]), np.concatenate([b, slb, srb])
    ok = hi >= lo
    blk = _Block(cdm, intensity, p.color_threshold, int(rows[0]), int(rows[-1]), int(lo[ok].min()), int(hi[ok].max()),
                 rgb)
    r = np.arange(rows.size)
    m = blk.means(r, a, b)[3:]  # (3, rows): the interior's mean RGB
    ref = np.nansum(m[:, : p.ref_rows] * w_ref, axis=1) / w_ref.sum()  # the bark's
    m = m[:, p.ref_rows :]
    d_bark = np.sqrt(((m - ref[:, None]) ** 2).sum(axis=0))
    d_side = np.fmin(*(np.sqrt(((m - blk.means(r, s0, s1)[3:, p.ref_rows :]) ** 2).sum(axis=0))
                       for s0, s1 in ((sla, slb), (sra, srb))))  # NaN where the strip is empty: left out
    start = _first_run((d_bark > p.ground_cut_rgb) & (d_side < p.ground_cut_strip), p.ground_cut_run)  # NaN: False
    return None if start is None else _cut_at(t, int(rows[p.ref_rows + start]) - 1, tables)


def extend_bases(pairs: list, cdm: np.ndarray, intensity: np.ndarray, params: BaseParams | None = None,
                 image: np.ndarray | None = None) -> list:
    """Prolong each trunk's sides below its base while the region still looks like the trunk.

    Parameters
    ----------
    pairs : list of SymmetricPair
        Chosen trunks (section 2.7.5.4), working resolution.
    cdm : ndarray (H, W) float in [0, 1]
        Colour distance map.
    intensity : ndarray (H, W) float in [0, 1]
        Smoothed intensity of part 1.
    params : BaseParams, optional
    image : ndarray (H, W, 3) float in [0, 1], optional
        The RGB image at the working resolution; needed by the rules ``"surround"`` (the
        default) and ``"both"``.

    Returns
    -------
    list of SymmetricPair
        The same trunks; where the region continues, the sides hold the added rows (one pixel
        per row on the fitted line) and the base is the midpoint of the new bottom end points.

    Notes
    -----
    For each trunk, with v_b the lower of the two sides' bottom rows:

    1. Each side's line below its bottom end: the TLS end direction (2.7.2) of its lowest
       ``end_fit`` pixels, u(v) = u_end + (v - v_end) du/dv; a side ending above v_b is first
       prolonged to it the same way.
    2. Reference: the interior (columns strictly between the sides, ``margin`` px in) of the
       ``ref_rows`` rows above v_b; mu_c, mu_I = mean colour distance and intensity there.
    3. Rule ``"mean"``: row v = v_b + 1, v_b + 2, ... passes if its interior means
       differ from mu_c and mu_I by less than mu_th (grey levels), at least ``color_fraction`` of
       its pixels lie below ``color_threshold`` in the colour distance map (2.7.5.2's colour check,
       one row) and the interior differs from a ``band_width`` band outside one side by at least
       ``min_contrast``.
       Rule ``"surround"``: with m(v) the interior's mean RGB in row v and s_l(v),
       s_r(v) the mean RGB of strips of s = max(surround_min_px, surround_width x width) columns
       beside the sides (``surround_offset`` px out) in the same row,
       D(v) = min(||m - s_l||, ||m - s_r||)  (an empty strip, beyond the image border, is left out),
       and row v passes if D(v) >= surround_th. Bark differs from the litter seen beside it at the
       same row; below the foot the "interior" is litter lying beside litter. The test needs
       no reference rows, so it neither stops where the bark's own appearance changes (a gap of
       the mean test) nor runs on into litter of the trunk's colour (which passes the mean test).
       A row also fails if its interior means differ from mu_c or mu_I by ``surround_mu`` or more
       (grey levels; a guard against gross changes). Rule ``"both"``: a row must pass both rules.
    4. The extension stops at the first ``stop_run`` consecutive failing rows, at the image's
       bottom, or after min(max_rows x width, max_rows_px) rows; the new bottom row is the last
       passing row (no change if none passes).

    With ``foot_search`` > 0, a step 0 comes first: over n = min(foot_search x width,
    foot_search_px) rows ending at v_b, with mu_c from the ``ref_rows`` rows above them, a row leaves
    the bark's colour if fewer than ``color_fraction`` of its interior pixels lie below
    ``color_threshold`` and its interior mean colour distance exceeds mu_c by more than ``foot_rise``
    (grey levels). At the first ``foot_run`` such rows in a row, the sides are cut to the row above
    them, the base is the midpoint of the sides there, and steps 1-4 are skipped for that trunk. This
    catches sides that follow the edges of the trunk's own cast shadow down past the foot: the shadow
    is ground seen darker, not bark.

    5. With ``ground_cut`` > 0, last: over the rows the extension added and the n = min(ground_cut x
       width, ground_cut_px) rows above them (the sides' own lowest rows), with c_ref the mean RGB of
       the interior of the ``ref_rows`` rows above them, a row is ground if ||m(v) - c_ref|| >
       ``ground_cut_rgb`` (it is not the bark above) and
       min(||m(v) - s_l(v)||, ||m(v) - s_r(v)||) < ``ground_cut_strip`` (it is what lies beside the
       trunk; m, s_l, s_r as in step 3's surround rule). At the first ``ground_cut_run`` ground rows in a
       row, the sides are cut to the row above them and the base is the midpoint of the sides there.
       This catches a side that runs on past the foot down the edge of a nearer trunk beside it, or an
       extension that crossed the foot into litter as bright as the bark: between the sides lies ground,
       of another colour than the bark and of the colour beside it. A row unlike the bark and unlike
       what is beside it (a tuft at the foot, a patch of moss) is not ground.
    """
    p = params or BaseParams()
    if not isinstance(p, BaseParams):
        raise TypeError(f"params: expected a BaseParams, got {type(p).__name__}")
    if not p.extend or not pairs:
        return list(pairs)
    cdm = np.asarray(cdm)
    intensity = np.asarray(intensity)
    if cdm.ndim != 2 or intensity.shape != cdm.shape:
        raise ValueError(f"cdm, intensity: expected two (H, W) maps of one shape, got {cdm.shape} and {intensity.shape}")
    surround = p.rule != "mean"
    rgb = None
    if surround or p.ground_cut > 0:
        if image is None and surround:
            raise ValueError(f"image: BaseParams.rule {p.rule!r} needs the RGB image (or use rule='mean')")
        if image is None:
            raise ValueError("image: BaseParams.ground_cut > 0 needs the RGB image (or use ground_cut=0)")
        rgb = np.asarray(image)
        if rgb.shape != cdm.shape + (3,):
            raise ValueError(f"image: expected an (H, W, 3) RGB image of the maps' size {cdm.shape}, got {rgb.shape}")
    H, W = cdm.shape
    K = len(pairs)
    ends = end_directions([t.left for t in pairs] + [t.right for t in pairs], "bottom", n=p.end_fit)  # step 1
    out = []
    for i, t in enumerate(pairs):
        if p.foot_search > 0:  # step 0
            cut = _foot_cut(t, cdm, intensity, p)
            if cut is not None:
                out.append(cut)
                continue
        L, R = t.left, t.right
        d_l, d_r = ends[i], ends[K + i]
        lines = [None if d_l[1] <= 1e-6 else (L[-1], d_l[0] / d_l[1]),  # the side's line, if downward
                 None if d_r[1] <= 1e-6 else (R[-1], d_r[0] / d_r[1])]
        vb = int(np.floor(max(L[-1, 1], R[-1, 1])))
        n_max = int(min(p.max_rows * max(t.width, 1.0), p.max_rows_px, H - 1 - vb))
        if lines[0] is None or lines[1] is None or n_max < 1:
            out.append(t)
            continue

        def u_at(k, rows):
            (u0, v0), s = lines[k]
            return u0 + (rows - v0) * s

        tables = (row_table(L), row_table(R))  # mean u per distinct row of each side

        def u_side(c, k, rows):  # the side (mean u per row) where it exists, its line below
            return np.where(rows > c[-1, 1], u_at(k, rows), np.interp(rows, *tables[k]))  # = sample_rows(c, rows)

        n_up = int(np.floor(p.retract * max(t.width, 1.0)))
        top_v = int(np.ceil(max(L[0, 1], R[0, 1])))
        n_up = max(min(n_up, vb - top_v - p.ref_rows), 0)
        v_ref = vb - n_up  # the reference rows lie above the rows that may be removed
        r0 = max(v_ref - p.ref_rows + 1, 0)
        n_ref = v_ref - r0 + 1
        all_rows = np.arange(r0, vb + 1 + n_max)  # reference rows, then the rows tested below them
        rf = all_rows.astype(float)
        ul_all, ur_all = u_side(L, 0, rf), u_side(R, 1, rf)
        a_all, b_all = _row_interiors(all_rows, ul_all, ur_all, p.margin, W)
        rows = all_rows[n_ref:]
        ul, ur = ul_all[n_ref:], ur_all[n_ref:]
        o, w = p.band_offset, p.band_width
        # bands just outside each side: columns [ul - o - w + 1, ul - o] and [ur + o, ur + o + w - 1]
        fl, cr = np.floor(ul).astype(np.int64), np.ceil(ur).astype(np.int64)
        la = np.minimum(np.maximum(fl - o - w + 1, 0), W - 1)  # np.clip(..., 0, W - 1)
        lb = np.minimum(np.maximum(fl - o, 0), W - 1)
        ra = np.minimum(np.maximum(cr + o, 0), W - 1)
        rb = np.minimum(np.maximum(cr + o + w - 1, 0), W - 1)
        ranges_lo, ranges_hi = [a_all, la, ra], [b_all, lb, rb]
        if surround:  # strips of s px beside each side, empty beyond the image border
            s_px = max(p.surround_min_px, int(round(p.surround_width * max(t.width, 1.0))))
            so = p.surround_offset
            sla, slb = np.maximum(fl - so - s_px + 1, 0), np.minimum(fl - so, W - 1)
            sra, srb = np.maximum(cr + so, 0), np.minimum(cr + so + s_px - 1, W - 1)
            ranges_lo += [sla, sra]
            ranges_hi += [slb, srb]
        lo = np.concatenate(ranges_lo)
        hi = np.concatenate(ranges_hi)
        ok = hi >= lo  # non-empty column ranges: the block spans all of them
        c0, c1 = (int(lo[ok].min()), int(hi[ok].max())) if ok.any() else (0, 0)
        blk = _Block(cdm, intensity, p.color_threshold, r0, int(all_rows[-1]), c0, c1, rgb)
        m_all = blk.means(np.arange(all_rows.size), a_all, b_all)  # interior means of every row
        mc, mi = m_all[0, :n_ref], m_all[1, :n_ref]
        w_ref = np.maximum(b_all[:n_ref] - a_all[:n_ref] + 1, 0)
        if w_ref.sum() == 0:
            out.append(t)
            continue
        mu_c = float(np.nansum(mc * w_ref) / w_ref.sum())  # step 2: pixel-weighted mean over the reference rows
        mu_i = float(np.nansum(mi * w_ref) / w_ref.sum())
        rc, ri, tree = m_all[0, n_ref:], m_all[1, n_ref:], m_all[2, n_ref:]  # tree: fraction below the threshold
        r_ext = np.arange(n_ref, all_rows.size)
        good = np.isfinite(rc)
        if p.rule != "surround":  # the mean rule
            good &= (np.abs(rc - mu_c) * 255.0 < p.mu_th) & (np.abs(ri - mu_i) * 255.0 < p.mu_th) & (tree >= p.color_fraction)
            if p.min_contrast > 0:
                out_l, out_r = blk.means(r_ext, la, lb), blk.means(r_ext, ra, rb)
                diffs = np.abs(np.stack((rc - out_l[0], rc - out_r[0], ri - out_l[1], ri - out_r[1])))
                contrast = np.fmax.reduce(diffs, axis=0, initial=0.0)  # NaN (empty band) ignored
                good &= contrast >= p.min_contrast
        if surround:  # D(v) = min(||m - s_l||, ||m - s_r||) >= surround_th (RGB)
            m_rgb = m_all[3:, n_ref:]
            s_l, s_r = blk.means(r_ext, sla, slb)[3:], blk.means(r_ext, sra, srb)[3:]
            d_l = np.sqrt(((m_rgb - s_l) ** 2).sum(axis=0))  # NaN where the strip is empty
            d_r = np.sqrt(((m_rgb - s_r) ** 2).sum(axis=0))
            dist = np.fmin(d_l, d_r)  # an empty strip is left out; both empty: NaN, fails
            good &= dist >= p.surround_th
            if p.rule == "surround" and p.surround_mu > 0:
                good &= (np.abs(rc - mu_c) * 255.0 < p.surround_mu) & (np.abs(ri - mu_i) * 255.0 < p.surround_mu)
        # first run of stop_run failing rows ends the extension
        bad = ~good
        run = np.convolve(bad.astype(np.int64), np.ones(p.stop_run, np.int64), "valid")
        stop = np.flatnonzero(run >= p.stop_run)
        end = stop[0] if stop.size else rows.size  # rows[:end] may hold isolated failures
        last = np.flatnonzero(good[:end])
        v_last = int(rows[last[-1]]) if last.size else v_ref
        if n_up == 0 and last.size == 0:
            out.append(t)
            continue
        if v_last == vb:
            out.append(t)
            continue
        new = rows[rows <= v_last].astype(np.float64)

        def prolong(c, k):
            c = c[c[:, 1] <= v_last + 0.5]  # rows removed by the retraction
            extra = new[new > c[-1, 1]] if c.shape[0] else new
            return np.concatenate([c, np.column_stack([np.round(u_at(k, extra)), extra])], axis=0) if extra.size else c

        L2, R2 = prolong(L, 0), prolong(R, 1)
        if L2.shape[0] < 2 or R2.shape[0] < 2:
            out.append(t)
            continue
        vnew = float(v_last)
        ub = np.array([vnew])
        base = (float((u_side(L, 0, ub)[0] + u_side(R, 1, ub)[0]) / 2), vnew)  # midpoint of the sides at the new bottom
        out.append(replace(t, left=L2, right=R2, base=base))
    if p.ground_cut > 0:  # step 5
        out = [_ground_cut(t, min(_bottom(t0), _bottom(t)), cdm, intensity, rgb, p) or t for t0, t in zip(pairs, out)]
    return out
