"""The shape of the image gradients in and around a chosen trunk: a histogram of oriented gradients.

NOT IN THE THESIS (an attribute group of the learned verification, ``landmarks._verify``). A trunk's
window (three widths across its axis, from above its top to below its base) shows two long sides of
opposite polarity, little gradient across the interior and a foot where the sides end on the ground;
clods, stones, shadows, leaves and bark furrows inside a wider trunk give other arrangements. The
window is cut into cells fixed to the trunk's geometry (across: outside left, left side, centre, right
side, outside right; along: above the top, three bands of the trunk, below the base) and each cell
holds a histogram of the gradient orientation weighted by the gradient magnitude, as in Dalal and
Triggs (2005), normalised over the window (L2, clipped at 0.2, L2 again), plus the log of the mean
gradient magnitude of the window.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["SHAPE_FEATURES", "shape_features"]

_X_EDGES = np.array([-1.5, -0.75, -0.25, 0.25, 0.75, 1.5])  # trunk widths from the axis
_ROWS = ("above", "upper", "middle", "lower", "below")
_COLS = ("out_l", "side_l", "centre", "side_r", "out_r")
_BINS = 4  # unsigned orientations of 45 degrees
_BODY = 3  # bands between the top and the base
SHAPE_FEATURES = tuple(f"hog_{r}_{c}_{b * 45}" for r in _ROWS for c in _COLS for b in range(_BINS)) + ("hog_log_energy",)


def _axis_fit(pair, rows: np.ndarray):
    """Slope (px per row) and value at the mean row of the straight fit of the pair's axis."""
    mids = []
    for c in (pair.left, pair.right):
        c = np.asarray(c, float)
        o = np.argsort(c[:, 1], kind="stable")
        mids.append(np.interp(rows, c[o, 1], c[o, 0]))
    axis = 0.5 * (mids[0] + mids[1])
    x = rows - rows.mean()
    slope = float(x @ (axis - axis.mean()) / max(float(x @ x), 1e-9))
    return slope, float(axis.mean())


def shape_features(pairs, intensity: np.ndarray, *, pad: tuple = (1.0, 0.2)) -> np.ndarray:
    """Histogram of oriented gradients of each chosen trunk's window (one row per pair).

    Parameters
    ----------
    pairs : list of SymmetricPair
        Chosen trunks at the working resolution.
    intensity : ndarray (H, W) float
        Intensity image in [0, 1] (part 1).
    pad : (float, float)
        Height of the bands above the top and below the base: the larger of ``pad[0]`` trunk widths and
        ``pad[1]`` of the trunk's length.

    Returns
    -------
    ndarray (n, len(SHAPE_FEATURES)) float64

    Notes
    -----
    1. Sobel gradients of the intensity (3 x 3); each pixel's orientation, unsigned in 4 bins of 45
       degrees (0: the gradient along the rows, i.e. a vertical edge), and magnitude; per bin, the
       magnitudes summed along each row (prefix sums), once per image.
    2. Per pair: the axis is the straight fit of the sides' midpoints between top and base; the window
       runs from the band above the top to the band below the base and 1.5 widths each side of the axis
       on every row (it follows the axis's slant), clipped to the image.
    3. Cells: across, by the distance from the axis in widths (edges -1.5, -0.75, -0.25, 0.25, 0.75,
       1.5); along, above the top, one of three equal bands of the trunk, or below the base. A cell's
       histogram is the sum over its rows of the prefix-sum differences at its column edges, so every
       pixel counts once whatever the trunk's size.
    4. The 100 bins are normalised as one block (L2, clipped at 0.2, L2 again); the last attribute is the
       log of the window's mean magnitude.

    References
    ----------
    N. Dalal and B. Triggs, Histograms of oriented gradients for human detection, CVPR 2005.
    """
    intensity = np.asarray(intensity, np.float32)
    if intensity.ndim != 2:
        raise ValueError(f"intensity: expected an (H, W) image, got shape {intensity.shape}")
    n = len(pairs)
    ncx, ncy = len(_COLS), len(_ROWS)
    nf = ncx * ncy * _BINS
    out = np.zeros((n, nf + 1))
    if n == 0:
        return out
    H, W = intensity.shape
    gx = cv2.Sobel(intensity, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(intensity, cv2.CV_32F, 0, 1, ksize=3)
    mag, ang = cv2.cartToPolar(gx, gy, angleInDegrees=True)
    b = (ang * (_BINS / 180.0)).astype(np.int32) % _BINS  # unsigned: 180 degrees apart share a bin
    prefix = np.zeros((_BINS, H, W + 1), np.float32)  # bin-major: the row sums run over contiguous memory
    for k in range(_BINS):
        np.multiply(mag, b == k, out=prefix[k, :, 1:])
    np.cumsum(prefix, axis=2, out=prefix)
    rows_all, edges_all, group_all = [], [], []
    for k, p in enumerate(pairs):
        top, base = float(p.top[1]), float(p.base[1])
        w = max(float(p.width), 1.0)
        length = max(base - top, 1.0)
        fit_rows = np.linspace(top, base, 24)
        slope, mid = _axis_fit(p, fit_rows)
        band = max(pad[0] * w, pad[1] * length)
        v = np.arange(max(0, int(np.ceil(top - band))), min(H - 1, int(np.floor(base + band))) + 1)
        if len(v) == 0:
            continue
        cy = np.where(v < top, 0, np.where(v > base, ncy - 1,
                                           1 + np.minimum(((v - top) / length * _BODY).astype(int), _BODY - 1)))
        axis = mid + slope * (v - fit_rows.mean())
        rows_all.append(v)
        edges_all.append(np.clip(np.round(axis[:, None] + _X_EDGES[None, :] * w), 0, W).astype(np.intp))
        group_all.append(k * ncy + cy)
    if not rows_all:
        return out
    v = np.concatenate(rows_all)
    e = np.concatenate(edges_all)
    g = np.concatenate(group_all)
    s = prefix[:, v[:, None], e]  # (bins, rows, 6 edges)
    cells = (s[:, :, 1:] - s[:, :, :-1]).astype(np.float64).transpose(1, 2, 0).reshape(len(v), ncx * _BINS)
    h = np.stack([np.bincount(g, cells[:, j], minlength=n * ncy) for j in range(ncx * _BINS)], axis=1)
    h = h.reshape(n, nf)
    cnt = np.bincount(g, (e[:, -1] - e[:, 0]).astype(np.float64), minlength=n * ncy).reshape(n, ncy).sum(axis=1)
    hn = h / (np.linalg.norm(h, axis=1, keepdims=True) + 1e-6)
    hn = np.minimum(hn, 0.2)
    out[:, :nf] = hn / (np.linalg.norm(hn, axis=1, keepdims=True) + 1e-6)
    out[:, nf] = np.log(h.sum(axis=1) / np.maximum(cnt, 1.0) + 1e-4)
    return out
