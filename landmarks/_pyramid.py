"""A coarser level of the detector for wide trunks: its trunks replace the finer level's overlapping ones.

NOT IN THE THESIS (``PyramidParams(levels=())`` is the thesis). The grouping's pixel constants (the
15 px proximity, the 30 px symmetry length, the band widths, the 5-width base cap) are set for trunks a
few tens of pixels wide at 640 px. A trunk near the camera, 50-150 px wide, has gnarled, broken sides
that do not group side to side, while its bark texture gives narrow pairs inside it or along one side.
At half the resolution its sides are smoother and shorter gaps separate their pieces, so it is found
whole. Since a coarse level at half the width costs a quarter of the pixels of the fine one, the levels
run only while they and the fine one together stay within a pixel budget (by default that of one 640 x 480 frame, the thesis's working
size): frames of that size keep the single level and its time.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PyramidParams", "coarse_widths", "merge_levels"]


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
    """

    levels: tuple = (0.5, 0.25)
    max_pixels: int = 640 * 480  # pixels
    widen: float = 0.25  # of the coarse trunk's width

    def __post_init__(self) -> None:
        if not isinstance(self.levels, tuple) or not all(0.0 < float(x) < 1.0 for x in self.levels):
            raise ValueError(f"PyramidParams.levels: expected a tuple of fractions in (0, 1), got {self.levels!r}")
        if not isinstance(self.max_pixels, int) or self.max_pixels < 0:
            raise ValueError(f"PyramidParams.max_pixels: expected an integer >= 0 (pixels), got {self.max_pixels!r}")
        if not (0.0 <= float(self.widen)):
            raise ValueError(f"PyramidParams.widen: expected a fraction >= 0, got {self.widen!r}")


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


def merge_levels(fine: list, coarse: list, widen: float = 0.25) -> list:
    """Join the trunks of a fine and a coarse level (both in the input's pixels).

    Parameters
    ----------
    fine, coarse : list of Trunk
    widen : float
        Fraction of a coarse trunk's width by which its sides are widened for the clash test.

    Returns
    -------
    list of Trunk
        Sorted left to right by base u.

    Notes
    -----
    For each coarse trunk t (sides u_t -/+ w_t / 2 at its base): the trunks kept so far whose base u
    lies within the sides widened by ``widen`` w_t and whose rows [top, base] overlap t's are
    replaced by t; without such a clash t is added.
    """
    out = list(fine)
    for t in coarse:
        lo = t.base[0] - (0.5 + widen) * t.width
        hi = t.base[0] + (0.5 + widen) * t.width
        clash = [q for q in out if lo <= q.base[0] <= hi and q.top[1] <= t.base[1] and q.base[1] >= t.top[1]]
        out = [q for q in out if not any(q is c for c in clash)] + [t]
    out.sort(key=lambda q: q.base[0])
    return out
