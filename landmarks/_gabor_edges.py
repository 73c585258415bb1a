"""Gabor-based vertical edges (thesis section 2.5): row-wise local maxima of the vertical edge energy."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import check_map

__all__ = ["GaborEdgeParams", "gabor_vertical_edges"]


@dataclass(frozen=True)
class GaborEdgeParams:
    """Parameters of the Gabor-based edge detector (section 2.5).

    Attributes
    ----------
    min_energy : float
        A local maximum is an edge only if its energy exceeds this (energy units). Default 0.0: the
        hysteresis of section 2.3.2 has already set weak energies to 0, so this only drops zeros.
    """

    min_energy: float = 0.0

    def __post_init__(self):
        if self.min_energy < 0:
            raise ValueError(f"min_energy must be >= 0; got {self.min_energy!r}.")


def gabor_vertical_edges(vertical_energy: np.ndarray, params: GaborEdgeParams = GaborEdgeParams()) -> np.ndarray:
    """Vertical edges as row-wise local maxima of the vertical Gabor energy (section 2.5).

    Parameters
    ----------
    vertical_energy : numpy.ndarray
        ``(H, W)`` fused edge energy at the vertical orientation (theta = 0, the filter whose carrier
        runs along u), after hysteresis (section 2.3.2); the thesis reuses it as the Gabor response.
    params : GaborEdgeParams

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool edge map; the first and last columns are never edges.

    Notes
    -----
    (u_k, v) is an edge if G(u_{k-1}, v) < G(u_k, v) and G(u_k, v) > G(u_{k+1}, v) (strict, as in
    the thesis) and G(u_k, v) > ``min_energy``.

    References
    ----------
    Thesis section 2.5 and Figure 2.15.
    """
    g = check_map(vertical_energy, "vertical_energy")
    out = np.zeros(g.shape, bool)
    c = g[:, 1:-1]
    out[:, 1:-1] = (g[:, :-2] < c) & (c > g[:, 2:]) & (c > params.min_energy)
    return out
