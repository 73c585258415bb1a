"""Gabor-based edge pruning (thesis section 2.7.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PruningParams", "contour_mean_response", "prune_contours", "trim_contour_ends"]


@dataclass(frozen=True)
class PruningParams:
    """Parameters of Gabor-based pruning (thesis section 2.7.3).

    Attributes
    ----------
    ratio : float
        The threshold is ``ratio`` times the largest mean vertical Gabor energy over the contours
        (dimensionless). The thesis calls it a user-defined ratio without a value; 0.25 was chosen
        on the synthetic bars and simulator seeds (bark-texture edges inside trunks respond at
        well under a quarter of the trunk sides).
    """

    ratio: float = 0.25  # dimensionless

    def __post_init__(self) -> None:
        if not (0.0 <= self.ratio < 1.0):
            raise ValueError(f"PruningParams.ratio: expected a number in [0, 1), got {self.ratio!r}")


def contour_mean_response(contours: list[np.ndarray], energy: np.ndarray) -> np.ndarray:
    """Mean of ``energy`` over the pixels of each contour (the pixels of all contours looked up at
    once; each mean over its contiguous slice, as ``energy[v, u].mean()`` per contour)."""
    if energy.ndim != 2:
        raise ValueError(f"energy: expected a 2-D (H, W) map, got shape {energy.shape}")
    H, W = energy.shape
    out = np.zeros(len(contours))
    if not contours:
        return out
    m = [c.shape[0] for c in contours]
    ci = np.round(np.concatenate(contours)).astype(np.int64)
    vals = energy[np.minimum(np.maximum(ci[:, 1], 0), H - 1), np.minimum(np.maximum(ci[:, 0], 0), W - 1)]
    s = 0
    for k, n in enumerate(m):
        out[k] = float(vals[s : s + n].mean()) if n else 0.0
        s += n
    return out


def prune_contours(
    contours: list[np.ndarray], vertical_energy: np.ndarray, params: PruningParams | None = None
) -> list[np.ndarray]:
    """Drop contours whose mean vertical Gabor energy is weak (thesis section 2.7.3).

    Parameters
    ----------
    contours : list of ndarray (N, 2)
    vertical_energy : ndarray (H, W)
        Odd-Gabor edge energy at the vertical orientation (part 1, ``Stages.vertical_energy``).
    params : PruningParams, optional

    Returns
    -------
    list of ndarray (N, 2)
        Contours whose mean energy is at least ``ratio * max_k mean_k``.

    Notes
    -----
    1. Mean energy per contour.
    2. Threshold = ratio x the maximum mean (automatic, as in 2.7.3).
    3. Keep contours at or above the threshold.

    References
    ----------
    Ali (2010), section 2.7.3, figure 2.27.
    """
    p = params or PruningParams()
    if not contours:
        return []
    means = contour_mean_response(contours, np.asarray(vertical_energy))
    th = p.ratio * float(means.max())
    return [c for c, m in zip(contours, means) if m >= th]


def trim_contour_ends(
    contours: list[np.ndarray],
    maps: list[np.ndarray],
    threshold: float = 0.1,
    o: int = 1,
    w: int = 3,
    min_length: int = 2,
    run: int = 3,
    min_piece: int = 0,
    relative: float = 0.0,
) -> list[np.ndarray]:
    """Cut contour ends at rows where no map differs across the contour.

    Parameters
    ----------
    contours : list of ndarray (N, 2)
    maps : list of ndarray (H, W)
        Maps in [0, 1] compared across the contour (colour distance map and intensity).
    threshold : float
        A row is an edge row when, in some map, the means of the ``w`` pixels starting ``o``
        pixels left and right of the contour differ by at least this (map units, 0.1 = 25.5 grey
        levels: above the pixel noise of a saturated colour distance map, measured on the
        synthetic bars, far below a trunk side's contrast).
    o, w : int
        Band offset and width (section 2.6.2).
    min_length : int
        Contours left with fewer pixels are dropped.
    run : int
        An end starts at the first run of at least ``run`` consecutive edge pixels (noise).
    min_piece : int
        An end piece of edge rows shorter than this (pixels) that is separated from the rest of the
        contour by at least ``run`` non-edge rows is removed too (0: off, the first rule alone). With
        a colour model that does not saturate the background's colour distance, texture of the ground
        below a trunk can give a 3-5-row run of differences above ``threshold`` a few rows past the
        trunk's end, which the first rule keeps: on the drawn bars of the unit test the colour model
        fitted on simulator seeds 1, 4, 5 left such a run 10-13 rows below a bar (base 13 px low);
        with 8 the bases are within 1 px again.
    relative : float
        A row is an edge row only if its difference is also at least this fraction of the median
        difference of the same map along the whole contour (0: off, the absolute threshold alone).
        The colour distance map is smoothed (opening, closing, Perona-Malik), so a trunk leaks 2-3
        rows past its end; where the background is saturated in the map the leak is invisible, but
        with a model under which the ground lies near the 6-sigma clip the leak differs by 0.06-0.08
        across the contour (drawn bars, colour model of simulator seeds 1, 4, 5: base 3 px low).

    Returns
    -------
    list of ndarray (N, 2)

    Notes
    -----
    NOT IN THE THESIS (an addition, switched by ``DetectorParams.trim_ends``). The Gabor energy of
    section 2.5 has a vertical support of tens of pixels, so its row-wise maxima continue past
    the bottom of a trunk and the base of section 2.7.5.3 moves down by that much (the thesis
    reports the Gabor method's shifted bases, 3.2). From each end, pixels are removed while the
    two sides of the contour do not differ in any map; a regional attribute in the sense of 2.6.
    """
    if not maps:
        return list(contours)
    H, W = maps[0].shape
    if not contours:
        return []
    # the difference of the w-pixel means starting o pixels right and left of each contour pixel
    # (columns clipped to the image, i.e. edge replication), for all contours' pixels at once:
    # mean of columns u + o .. u + o + w - 1 minus mean of u - o - w + 1 .. u - o, each the sum of the
    # w float32 values in float64 times 1 / w, rounded to float32 (what cv2.blur computes)
    lens = np.array([c.shape[0] for c in contours], np.int64)
    ci_all = np.round(np.concatenate(contours, axis=0)).astype(np.int64)
    u_all = np.minimum(np.maximum(ci_all[:, 0], 0), W - 1)  # np.clip, without its per-call overhead
    v_all = np.minimum(np.maximum(ci_all[:, 1], 0), H - 1)
    inv_w = 1.0 / w
    diffs = []
    for m in maps:
        m32 = np.asarray(m, dtype=np.float32)
        right = np.zeros(u_all.size)
        left = np.zeros(u_all.size)
        for t in range(w):
            right += m32[v_all, np.minimum(np.maximum(u_all + o + t, 0), W - 1)]
            left += m32[v_all, np.minimum(np.maximum(u_all - o - w + 1 + t, 0), W - 1)]
        diffs.append(np.abs((right * inv_w).astype(np.float32) - (left * inv_w).astype(np.float32)))
    starts = np.concatenate([[0], np.cumsum(lens)[:-1]])
    first = np.zeros(u_all.size, bool)
    first[starts] = True  # a contour's first pixel
    owner = np.repeat(np.arange(lens.size), lens)
    edge = np.zeros(u_all.size, bool)
    for D in diffs:
        if relative > 0:
            med = _segment_medians(D, owner, starts, lens)  # np.median of each contour's differences
            thr = np.maximum(np.float32(threshold), (relative * med.astype(np.float64)).astype(np.float32))
            edge |= D >= thr[owner]
        else:
            edge |= D >= np.float32(threshold)
    # isolated noisy rows do not count: an end starts at a run of >= ``run`` edge rows (a binary
    # opening of each contour's row sequence with ``run`` ones, outside the contour False)
    edge = _open_runs(edge, first, run)
    # per contour: its first and last edge pixel, and whether its edge pixels form several pieces
    # (only those need the piece rule below, one contour at a time)
    pos = np.arange(u_all.size) - starts[owner]  # index within the contour
    n_edge = np.add.reduceat(edge.astype(np.int64), starts)
    lo = np.minimum.reduceat(np.where(edge, pos, np.iinfo(np.int64).max), starts)
    hi = np.maximum.reduceat(np.where(edge, pos, -1), starts)
    pieces = n_edge < hi - lo + 1  # a gap between the first and the last edge pixel
    out = []
    for n_c, c in enumerate(contours):
        if n_edge[n_c] == 0:
            continue
        if not (min_piece > 0 and pieces[n_c]):  # one piece: from its first to its last pixel
            t = c[lo[n_c]: hi[n_c] + 1]
            if t.shape[0] >= min_length:
                out.append(t)
            continue
        idx = np.flatnonzero(edge[starts[n_c]: starts[n_c] + lens[n_c]])
        if min_piece > 0:
            # pieces of consecutive edge rows; drop short, isolated pieces from either end
            cut = np.flatnonzero(np.diff(idx) > 1)
            if cut.size:
                st = np.concatenate([[0], cut + 1])
                en = np.concatenate([cut, [idx.size - 1]])
                a, b = 0, st.size - 1
                while a < b and idx[en[a]] - idx[st[a]] + 1 < min_piece and idx[st[a + 1]] - idx[en[a]] - 1 >= run:
                    a += 1
                while b > a and idx[en[b]] - idx[st[b]] + 1 < min_piece and idx[st[b]] - idx[en[b - 1]] - 1 >= run:
                    b -= 1
                idx = idx[st[a]: en[b] + 1]
        t = c[idx[0]: idx[-1] + 1]
        if t.shape[0] >= min_length:
            out.append(t)
    return out


def _segment_medians(x: np.ndarray, owner: np.ndarray, starts: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """``np.median`` of each segment of the float32 array ``x`` (segments given by owner / starts /
    lens, all non-empty): the middle value, or for an even length the float32 mean of the two
    middle values ((a + b) / 2 in float32, as ``np.median`` of float32 computes it)."""
    srt = x[np.lexsort((x, owner))]  # sorted within each segment
    half = lens // 2
    hi = srt[starts + half]
    lo = srt[starts + np.maximum(half - 1, 0)]
    even = (lens % 2) == 0
    return np.where(even, (lo + hi) / np.float32(2), hi).astype(np.float32)


def _open_runs(e: np.ndarray, first: np.ndarray, run: int) -> np.ndarray:
    """Binary opening, per segment, of the concatenated 1-D segments of ``e`` (``first`` marks each
    segment's first element) with a structure of ``run`` ones, as ``scipy.ndimage.binary_opening``
    of each segment with border 0: an element is kept when it lies in a run of at least ``run``
    consecutive True elements of its segment (the opening is the union of the structure's
    translates that fit in the set)."""
    if run <= 1:
        return e.copy()
    n = e.size
    brk = np.ones(n + 1, bool)  # starts of runs of equal values within a segment, and the end
    brk[1:n] = (e[1:] != e[:-1]) | first[1:]
    bounds = np.flatnonzero(brk)
    run_len = np.repeat(np.diff(bounds), np.diff(bounds))  # length of the run each element is in
    return e & (run_len >= run)
