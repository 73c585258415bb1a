"""Regional attributes (thesis section 2.6): edge classification masks, contour polarity, the suitable
band of a contour with its collision rule, and statistics of a band."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ._validate import check_map

__all__ = [
    "EdgeMaskParams",
    "horizontal_doog",
    "edge_classification_mask",
    "contour_polarity",
    "suitable_band",
    "BandStats",
    "band_statistics",
]


@dataclass(frozen=True)
class EdgeMaskParams:
    """Horizontal DooG edge classification masks (section 2.6.1; scale and threshold not given).

    Attributes
    ----------
    sigma : float
        Gaussian scale of the DooG (px). Default 2.0: smoother than the edge-flow DooG so the polarity
        along a contour is stable over bark texture.
    offset : float
        Distance d between the two Gaussians (px), centred on the pixel. Default 4.0 (2 sigma).
    indeterminate : float
        |response| <= this is labelled indeterminate, 0 (map units; both maps are in [0, 1]).
        Default 0.02, 2 % of the range ("close to zero").
    """

    sigma: float = 2.0
    offset: float = 4.0
    indeterminate: float = 0.02

    def __post_init__(self):
        if not self.sigma > 0 or not self.offset > 0 or self.indeterminate < 0:
            raise ValueError(
                f"need sigma > 0, offset > 0, indeterminate >= 0; got {self.sigma}, {self.offset}, {self.indeterminate}."
            )


def horizontal_doog(image_map: np.ndarray, sigma: float = 2.0, offset: float = 4.0) -> np.ndarray:
    """Response of the horizontal DooG filter: I_sigma(u + d/2, v) - I_sigma(u - d/2, v).

    Parameters
    ----------
    image_map : numpy.ndarray
        ``(H, W)`` map.
    sigma, offset : float
        Gaussian scale and offset d (px).

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32, positive where the map increases to the right (+u).

    Notes
    -----
    Sign convention: the one of section 2.7.5.2, which consumes the masks: on the colour distance map
    (trunk dark) the left side of a trunk responds negatively, the right side positively. The literal
    DooG of Eq. 2.19, G(x') - G(x' + d), has the opposite sign under convolution; we follow the stated
    semantics. Implemented as the difference of two horizontally shifted copies of the Gaussian-blurred
    map (bilinear shift by d/2), which is the map convolved with the offset-Gaussian pair.
    """
    m = check_map(image_map, "image_map")
    sm = cv2.GaussianBlur(m, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    half = offset / 2.0
    h, w = sm.shape
    right = cv2.warpAffine(sm, np.float32([[1, 0, -half], [0, 1, 0]]), (w, h), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)  # I_sigma(u + d/2)
    left = cv2.warpAffine(sm, np.float32([[1, 0, half], [0, 1, 0]]), (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)  # I_sigma(u - d/2)
    return (right - left).astype(np.float32)


def edge_classification_mask(image_map: np.ndarray, params: EdgeMaskParams = EdgeMaskParams(),
                             return_response: bool = False):
    """Label each pixel positive (+1), negative (-1) or indeterminate (0) by the horizontal DooG.

    Parameters
    ----------
    image_map : numpy.ndarray
        ``(H, W)`` intensity image or colour distance map (normalised to [0, 1]).
    params : EdgeMaskParams
    return_response : bool
        Also return the continuous DooG response (Figure 2.17).

    Returns
    -------
    numpy.ndarray or (numpy.ndarray, numpy.ndarray)
        ``(H, W)`` int8 labels (Figure 2.18), and optionally the float32 response.

    References
    ----------
    Thesis section 2.6.1, Figures 2.16-2.18.
    """
    if not isinstance(params, EdgeMaskParams):
        raise TypeError(f"params must be an EdgeMaskParams; got {type(params).__name__}.")
    r = horizontal_doog(image_map, params.sigma, params.offset)
    lab = np.zeros(r.shape, np.int8)
    lab[r > params.indeterminate] = 1
    lab[r < -params.indeterminate] = -1
    return (lab, r) if return_response else lab


def _check_contour(contour_uv, name="contour_uv") -> np.ndarray:
    c = np.asarray(contour_uv)
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"{name} must be an (N, 2) array of [u, v] pixel coordinates; got shape {c.shape}.")
    if c.shape[0] == 0:
        raise ValueError(f"{name} is empty; a contour needs at least one pixel.")
    if not np.issubdtype(c.dtype, np.integer):
        if not np.isfinite(c).all() or not np.all(c == np.round(c)):
            raise ValueError(f"{name} must hold integer pixel coordinates; got dtype {c.dtype} with fractions.")
    return c.astype(np.int64)


def contour_polarity(contour_uv, mask: np.ndarray) -> int:
    """Polarity of a contour by majority of its pixels' labels (section 2.6.1).

    Parameters
    ----------
    contour_uv : array_like
        ``(N, 2)`` integer pixel coordinates [u, v] (u column, v row).
    mask : numpy.ndarray
        ``(H, W)`` labels from :func:`edge_classification_mask`.

    Returns
    -------
    int
        +1 if more positive than negative pixels, -1 if more negative than positive, else 0.
        Pixels outside the mask are ignored.
    """
    c = _check_contour(contour_uv)
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be (H, W) labels; got shape {m.shape}.")
    h, w = m.shape
    ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
    lab = m[c[ok, 1], c[ok, 0]]
    npos, nneg = int((lab > 0).sum()), int((lab < 0).sum())
    return 1 if npos > nneg else (-1 if nneg > npos else 0)


def suitable_band(contour_uv, side, shape, o: int = 1, w: int = 3, occupied: np.ndarray | None = None) -> np.ndarray:
    """Pixels of the suitable band on one side of a contour, with the collision rule (section 2.6.2).

    Parameters
    ----------
    contour_uv : array_like
        ``(N, 2)`` integer [u, v] pixels of the contour.
    side : {"left", "right", -1, +1}
        Side of the band: left = decreasing u (-1), right = increasing u (+1).
    shape : (int, int)
        ``(H, W)`` of the image; band pixels outside it are dropped.
    o : int
        Offset (px): the band starts after ``o`` pixels from the contour. Thesis: 1.
    w : int
        Width (px) of the band. Thesis: 3.
    occupied : numpy.ndarray, optional
        ``(H, W)`` bool map of the pixels of *other* contours (the contour's own pixels are ignored if
        included). In each row, band pixels at and beyond the first occupied pixel met walking away
        from the contour are dropped.

    Returns
    -------
    numpy.ndarray
        ``(M, 2)`` int64 unique [u, v] band pixels (sorted by v then u); may be empty.

    Notes
    -----
    For a contour pixel (u, v) the band holds (u + s k, v), k = o + 1 .. o + w, s = -1 (left) or +1
    (right): o pixels are skipped next to the contour (the blurred transition) and w are kept. The
    thesis scans "along each column" from every contour pixel for a collision with another contour and
    deletes the region pixels after it (Figure 2.19-b); for a quasi-vertical contour the band extends
    across it, horizontally, so the scan runs along the row. Contour pixels of the same contour inside
    the band (a slanted contour) are removed from the band but are not collisions.
    """
    c = _check_contour(contour_uv)
    if side in ("left", -1):
        s = -1
    elif side in ("right", 1):
        s = 1
    else:
        raise ValueError(f"side must be 'left', 'right', -1 or +1; got {side!r}.")
    if len(shape) < 2 or int(shape[0]) < 1 or int(shape[1]) < 1:
        raise ValueError(f"shape must be (H, W) with H, W >= 1; got {shape!r}.")
    h, wd = int(shape[0]), int(shape[1])
    if int(o) < 0 or int(w) < 1:
        raise ValueError(f"need o >= 0 and w >= 1; got o={o}, w={w}.")
    if occupied is not None:
        occupied = np.asarray(occupied, dtype=bool)
        if occupied.shape != (h, wd):
            raise ValueError(f"occupied must have shape {(h, wd)}; got {occupied.shape}.")
    return _band_pixels(c, s, h, wd, int(o), int(w), occupied)


def _band_pixels(c: np.ndarray, s: int, h: int, wd: int, o: int, w: int, occupied: np.ndarray | None) -> np.ndarray:
    """:func:`suitable_band` without the input checks (c: (N, 2) int64, s: -1 or +1, occupied:
    (h, wd) bool or None); the grouping steps call it hundreds of times per frame."""
    own = np.zeros((h, wd), bool)
    inb = (c[:, 0] >= 0) & (c[:, 0] < wd) & (c[:, 1] >= 0) & (c[:, 1] < h)
    own[c[inb, 1], c[inb, 0]] = True
    kmax = int(o) + int(w)
    # all steps k = 1 .. o + w at once: (N, kmax) candidate pixels walking away from the contour
    k = np.arange(1, kmax + 1)
    U = c[:, 0, None] + s * k[None, :]
    V = np.broadcast_to(c[:, 1, None], U.shape)
    rows_ok = (c[:, 1] >= 0) & (c[:, 1] < h)
    inside = rows_ok[:, None] & (U >= 0) & (U < wd)
    Uc, Vc = np.clip(U, 0, wd - 1), np.clip(V, 0, h - 1)
    own_k = own[Vc, Uc]
    step_ok = inside  # leaving the image ends the walk
    if occupied is not None:
        # collision with another contour (own pixels are not collisions): this pixel and those
        # after it are deleted
        step_ok = inside & ~(occupied[Vc, Uc] & ~own_k)
    alive = np.logical_and.accumulate(step_ok, axis=1)
    keep = alive & (k[None, :] > o) & ~own_k
    if not keep.any():
        return np.zeros((0, 2), np.int64)
    # unique pixels sorted by v then u: mark them in the (h, wd) window and read it back row-major
    own[:] = False
    own[V[keep], U[keep]] = True
    vs, us = np.nonzero(own)
    return np.stack([us, vs], axis=1).astype(np.int64)


@dataclass(frozen=True)
class BandStats:
    """Statistics of a map inside a band (sections 2.6.2, 2.7.2, 2.7.4).

    Attributes
    ----------
    n : int
        Number of band pixels used.
    mean, std, median, min, max : float
        Of the map values in the band (NaN when ``n == 0``); ``std`` is the population standard
        deviation (ddof = 0).
    """

    n: int
    mean: float
    std: float
    median: float
    min: float
    max: float

    @property
    def empty(self) -> bool:
        """True when the band has no pixel."""
        return self.n == 0


def band_statistics(band_uv, image_map: np.ndarray) -> BandStats:
    """Mean, standard deviation and range of ``image_map`` over the band pixels.

    Parameters
    ----------
    band_uv : array_like
        ``(M, 2)`` integer [u, v] pixels (from :func:`suitable_band`); may be empty. Pixels outside
        the map are ignored.
    image_map : numpy.ndarray
        ``(H, W)`` map, e.g. the colour distance map (sections 2.7.2 and 2.7.4 use it).

    Returns
    -------
    BandStats
    """
    m = check_map(image_map, "image_map")
    b = np.asarray(band_uv)
    if b.size == 0:
        nan = float("nan")
        return BandStats(0, nan, nan, nan, nan, nan)
    b = _check_contour(b, "band_uv")
    h, w = m.shape
    ok = (b[:, 0] >= 0) & (b[:, 0] < w) & (b[:, 1] >= 0) & (b[:, 1] < h)
    vals = m[b[ok, 1], b[ok, 0]].astype(np.float64)
    if vals.size == 0:
        nan = float("nan")
        return BandStats(0, nan, nan, nan, nan, nan)
    return BandStats(int(vals.size), float(vals.mean()), float(vals.std()), float(np.median(vals)),
                     float(vals.min()), float(vals.max()))
