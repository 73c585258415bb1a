"""Gabor-based edge pruning (thesis section 2.7.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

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
    """Mean of ``energy`` over the pixels of each contour (vectorised per contour)."""
    if energy.ndim != 2:
        raise ValueError(f"energy: expected a 2-D (H, W) map, got shape {energy.shape}")
    H, W = energy.shape
    out = np.zeros(len(contours))
    for k, c in enumerate(contours):
        ci = np.round(c).astype(np.int64)
        u = np.clip(ci[:, 0], 0, W - 1)
        v = np.clip(ci[:, 1], 0, H - 1)
        out[k] = float(energy[v, u].mean()) if ci.shape[0] else 0.0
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
    offs = o + np.arange(w)
    out = []
    for c in contours:
        ci = np.round(c).astype(np.int64)
        u = ci[:, 0]
        v = np.clip(ci[:, 1], 0, H - 1)
        lc = np.clip(u[:, None] - offs[None, :], 0, W - 1)
        rc = np.clip(u[:, None] + offs[None, :], 0, W - 1)
        edge = np.zeros(ci.shape[0], bool)
        for m in maps:
            diff = np.abs(m[v[:, None], rc].mean(axis=1) - m[v[:, None], lc].mean(axis=1))
            edge |= diff >= threshold
        # isolated noisy rows do not count: an end starts at a run of >= ``run`` edge rows
        edge = ndimage.binary_opening(edge, structure=np.ones(run, bool))
        idx = np.flatnonzero(edge)
        if idx.size == 0:
            continue
        t = c[idx[0] : idx[-1] + 1]
        if t.shape[0] >= min_length:
            out.append(t)
    return out
