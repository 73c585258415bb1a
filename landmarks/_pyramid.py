"""A coarser level of the detector for wide trunks: its trunks replace the finer level's overlapping ones
(when the learned verification rates them, only those rated at least as high, within a margin).

NOT IN THE THESIS (``PyramidParams(levels=())`` is the thesis). The grouping's pixel constants (the
15 px proximity, the 30 px symmetry length, the band widths, the 5-width base cap) are set for trunks a
few tens of pixels wide at 640 px. A trunk near the camera, 50-150 px wide, has gnarled, broken sides
that do not group side to side, while its bark texture gives narrow pairs inside it or along one side.
At half the resolution its sides are smoother and shorter gaps separate their pieces, so it is found
whole. Since a coarse level at half the width costs a quarter of the pixels of the fine one, the levels
run only while they and the fine one together stay within a pixel budget (by default that of one 640 x 480 frame, the thesis's working
size): frames of that size keep the single level and its time. When the learned verification rates the
trunks of each level, of a coarse trunk and the finer ones it clashes with the better rated are kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PyramidParams", "clashes", "coarse_widths", "merge_levels"]


@dataclass(frozen=True)
class PyramidParams:
    """Parameters of the coarse levels of the detector (not in the thesis).

    Attributes
    ----------
    levels : tuple of float
        Width of each coarse level as a fraction of the working image's width (0.5: half; by
        default half and a quarter). ``()`` is a single level (the thesis).
    max_pixels : int
        A level runs only if the working image and every level up to it fit in this many pixels
        (640 x 480 by default: a frame of the thesis's size keeps one level).
    widen : float
        A trunk of a finer level clashes with a coarse trunk when its base lies within the coarse
        trunk's sides widened by this fraction of its width on each side, and their rows overlap.
    margin : float
        When the learned verification rates the trunks (``landmarks._verify``), a coarse trunk
        replaces the finer trunks it clashes with only if its probability is at least the highest of
        theirs plus this margin (probability, in [-1, 1]); otherwise the coarse trunk is dropped.
        -1 is the unconditional replacement, as without the verification.
    """

    levels: tuple = (0.5, 0.25)
    max_pixels: int = 640 * 480  # pixels
    widen: float = 0.25  # of the coarse trunk's width
    margin: float = -0.1  # probability

    def __post_init__(self) -> None:
        if not isinstance(self.levels, tuple) or not all(0.0 < float(x) < 1.0 for x in self.levels):
            raise ValueError(f"PyramidParams.levels: expected a tuple of fractions in (0, 1), got {self.levels!r}")
        if not isinstance(self.max_pixels, int) or self.max_pixels < 0:
            raise ValueError(f"PyramidParams.max_pixels: expected an integer >= 0 (pixels), got {self.max_pixels!r}")
        if not (0.0 <= float(self.widen)):
            raise ValueError(f"PyramidParams.widen: expected a fraction >= 0, got {self.widen!r}")
        if not (-1.0 <= float(self.margin) <= 1.0):
            raise ValueError(f"PyramidParams.margin: expected a probability difference in [-1, 1], got "
                             f"{self.margin!r} (-1: a coarse trunk always replaces)")


def coarse_widths(work_shape, params: PyramidParams) -> list[int]:
    """The widths (pixels) of the coarse levels to run for a working image of ``(H, W)``.

    Notes
    -----
    Level k has width round(f_k W) and height in proportion; the levels are taken in order while the
    summed pixels of the working image and the levels so far stay within ``max_pixels``; a level
    narrower than 16 px is skipped.
    """
    H, W = int(work_shape[0]), int(work_shape[1])
    total = H * W
    out = []
    for f in params.levels:
        w = int(round(float(f) * W))
        total += w * int(round(float(f) * H))
        if total > params.max_pixels:
            break
        if w >= 16:
            out.append(w)
    return out


def merge_levels(fine: list, coarse: list, widen: float = 0.25, fine_probability=None,
                 coarse_probability=None, margin: float = PyramidParams.margin):
    """Join the trunks of a fine and a coarse level (both in the input's pixels).

    Parameters
    ----------
    fine, coarse : list of Trunk
    widen : float
        Fraction of a coarse trunk's width by which its sides are widened for the clash test.
    fine_probability, coarse_probability : array_like (len(fine),), (len(coarse),), optional
        The learned verification's probability of each trunk (``landmarks._verify``); both or
        neither. Without them a coarse trunk always replaces the trunks it clashes with.
    margin : float
        A coarse trunk replaces its clashing trunks only if its probability is at least the highest of
        theirs plus ``margin`` (probability difference, in [-1, 1]; used with the probabilities).

    Returns
    -------
    (list of Trunk, ndarray or None)
        The trunks sorted left to right by base u, and their probabilities in that order (None
        without the input probabilities).

    Notes
    -----
    For each coarse trunk t in turn (sides u_t -/+ w_t / 2 at its base), its clashes are the trunks
    kept so far whose base u lies within the sides widened by ``widen`` w_t and whose rows
    [top, base] overlap t's (:func:`clashes`).

    1. Without a clash, t is added.
    2. Without probabilities, t replaces its clashes.
    3. With probabilities p, t replaces its clashes when p_t >= max p_clash + ``margin``; otherwise
       the clashes stay and t is dropped (the better rated of the levels is kept).
    """
    if (fine_probability is None) != (coarse_probability is None):
        raise ValueError("merge_levels: expected both fine_probability and coarse_probability or neither, "
                         "got only one; pass the verification's probabilities of both levels")
    if not (-1.0 <= float(margin) <= 1.0):
        raise ValueError(f"merge_levels: margin expected a probability difference in [-1, 1], got {margin!r}")
    rated = fine_probability is not None
    if rated:
        pf = np.asarray(fine_probability, float).reshape(-1)
        pc = np.asarray(coarse_probability, float).reshape(-1)
        if len(pf) != len(fine) or len(pc) != len(coarse):
            raise ValueError(f"merge_levels: expected one probability per trunk, got {len(pf)} for {len(fine)} fine "
                             f"and {len(pc)} for {len(coarse)} coarse trunks")
    else:
        pf, pc = np.zeros(len(fine)), np.zeros(len(coarse))
    out = list(zip(fine, pf.tolist()))
    for t, p in zip(coarse, pc.tolist()):
        hit = {id(q) for q in clashes([q for q, _ in out], t, widen)}
        if rated and hit and p < max(pr for q, pr in out if id(q) in hit) + float(margin):
            continue  # the finer trunks are rated better: they stay
        out = [(q, pr) for q, pr in out if id(q) not in hit] + [(t, p)]
    out.sort(key=lambda qp: qp[0].base[0])
    return [q for q, _ in out], (np.array([pr for _, pr in out]) if rated else None)


def clashes(trunks: list, t, widen: float = 0.25) -> list:
    """The trunks a coarse trunk ``t`` replaces: base u within t's sides widened by ``widen`` t.width on
    each side, rows [top, base] overlapping t's (the rule of :func:`merge_levels`)."""
    lo = t.base[0] - (0.5 + widen) * t.width
    hi = t.base[0] + (0.5 + widen) * t.width
    return [q for q in trunks if lo <= q.base[0] <= hi and q.top[1] <= t.base[1] and q.base[1] >= t.top[1]]
