"""Gabor-based edge pruning (thesis section 2.7.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PruningParams", "contour_mean_response", "prune_contours"]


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
