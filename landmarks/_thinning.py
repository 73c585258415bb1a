"""Zhang-Suen thinning of binary edge maps to one-pixel-wide curves, on the list of their pixels."""

from __future__ import annotations

import threading

import numpy as np

__all__ = ["thin", "pixel_list", "neighbour_table", "thin_pixels"]


def _zs_luts() -> tuple[np.ndarray, np.ndarray]:
    # neighbour bits: P2 N, P3 NE, P4 E, P5 SE, P6 S, P7 SW, P8 W, P9 NW -> bits 0..7
    lut1 = np.zeros(256, bool)
    lut2 = np.zeros(256, bool)
    for code in range(256):
        p = [(code >> i) & 1 for i in range(8)]
        b = sum(p)
        a = sum(1 for i in range(8) if p[i] == 0 and p[(i + 1) % 8] == 1)
        p2, p3, p4, p5, p6, p7, p8, p9 = p
        base = 2 <= b <= 6 and a == 1
        lut1[code] = base and p2 * p4 * p6 == 0 and p4 * p6 * p8 == 0
        lut2[code] = base and p2 * p4 * p8 == 0 and p2 * p6 * p8 == 0
    return lut1, lut2


_LUT1, _LUT2 = _zs_luts()


def thin(mask: np.ndarray, max_iterations: int = 50) -> np.ndarray:
    """Zhang-Suen thinning of a binary map to one-pixel-wide curves (vectorised with lookup tables).

    Parameters
    ----------
    mask : numpy.ndarray
        ``(H, W)`` bool.
    max_iterations : int
        Cap on the number of (two-sub-iteration) passes.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool skeleton.

    Notes
    -----
    Each sub-iteration removes, at once, the pixels whose neighbour code (P2 = N bit 0, ..., P9 = NW
    bit 7) its lookup table marks; passes repeat until one changes nothing. Evaluated on the list of
    the map's pixels with a table of each pixel's eight neighbours (:func:`thin_pixels`), not on the
    whole image: the maps are a few percent full.
    """
    m = np.asarray(mask, dtype=bool)
    out = np.zeros(m.shape, bool)
    v, u = pixel_list(m)
    if v.size == 0:
        return out
    alive = thin_pixels(neighbour_table(v, u, *m.shape), max_iterations)
    out[v[alive], u[alive]] = True
    return out


# neighbour k of a pixel at (v + _DV[k], u + _DU[k]) is bit k of the Zhang-Suen code
# (P2 N, P3 NE, P4 E, P5 SE, P6 S, P7 SW, P8 W, P9 NW)
_DV = np.array([-1, -1, 0, 1, 1, 1, 0, -1])
_DU = np.array([0, 1, 1, 1, 0, -1, -1, -1])
_BUFFERS = threading.local()  # per thread: an index image of each size, all -1 between calls


def pixel_list(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the True pixels of a 2-D bool map, in raster order (as np.nonzero)."""
    v, u = np.divmod(np.flatnonzero(mask.ravel()), mask.shape[1])
    return v, u


def neighbour_table(v: np.ndarray, u: np.ndarray, H: int, W: int) -> np.ndarray:
    """(8, N) int64: for each pixel (v, u) of a list the index of its neighbour k in the list, -1 if
    that neighbour is not in the list (or outside the H x W image)."""
    bufs = getattr(_BUFFERS, "idx", None)
    if bufs is None:
        bufs = _BUFFERS.idx = {}
    idx = bufs.get((H, W))
    if idx is None:
        if len(bufs) >= 8:
            bufs.clear()
        idx = bufs[(H, W)] = np.full((H + 2, W + 2), -1, np.int32)  # one pixel of padding: no bounds checks
    idx[v + 1, u + 1] = np.arange(v.size, dtype=np.int32)
    try:
        return idx[v[None, :] + 1 + _DV[:, None], u[None, :] + 1 + _DU[:, None]].astype(np.int64)
    finally:
        idx[v + 1, u + 1] = -1  # back to all -1 for the next call


def thin_pixels(nbr: np.ndarray, max_iterations: int = 50) -> np.ndarray:
    """Zhang-Suen thinning of a pixel set given its :func:`neighbour_table`: True for the pixels
    that remain (the passes of :func:`thin`; a pixel's code is the sum of 2^k over its remaining
    neighbours k)."""
    has = nbr >= 0
    nid = np.maximum(nbr, 0)
    weight = (1 << np.arange(8))[:, None]
    alive = np.ones(nbr.shape[1], bool)
    for _ in range(max_iterations):
        changed = False
        for lut in (_LUT1, _LUT2):
            code = ((alive[nid] & has) * weight).sum(axis=0)
            rem = lut[code] & alive
            if rem.any():
                alive &= ~rem
                changed = True
        if not changed:
            break
    return alive
