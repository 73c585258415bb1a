"""Bands and polarities of the float contours of the grouping steps (thesis sections 2.6.1-2.6.2).

The batch forms, over many contours at once, of part 1's regional attributes
(:func:`landmarks._regional.suitable_band`, :func:`landmarks._regional.band_statistics`,
:func:`landmarks._regional.contour_polarity`), used by continuity (2.7.2), proximity (2.7.4) and
symmetry (2.7.5) grouping, and the decisions of their consistency tables.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ACCEPT", "UNKNOWN", "REJECT", "band_stats_batch", "polarities", "label_map"]

ACCEPT, UNKNOWN, REJECT = 0, 1, 2  # decisions of tables 2.2-2.7


def _sorted_unique(x: np.ndarray) -> np.ndarray:
    """np.unique of a 1-D integer array by sort and neighbour comparison (numpy's hash-based
    unique costs about 50 us per call on the small arrays of the grouping steps). The stable sort
    (timsort) is 2-6x faster than the default on the grouping's keys, which come in sorted runs."""
    x = np.sort(x, kind="stable")
    if x.size < 2:
        return x
    keep = np.empty(x.size, bool)
    keep[0] = True
    np.not_equal(x[1:], x[:-1], out=keep[1:])
    return x[keep]


def band_stats_batch(contours: list[np.ndarray], sides, occupied: np.ndarray | None, image_map: np.ndarray,
                     o: int = 1, w: int = 3, scale: float = 255.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Suitable bands (2.6.2, collision rule) of many contours and their statistics, in one pass.

    Parameters
    ----------
    contours : list of ndarray (N_b, 2)
        Contour pixels (u, v), rounded to integers here; N_b may be 0 (an empty band).
    sides : sequence of int
        -1 (left) or +1 (right) per contour.
    occupied : ndarray (H, W) bool or None
        Pixels of all contours (the collision map).
    image_map : ndarray (H, W)
        Map whose band statistics are wanted.
    o, w : int
        Band offset and width (pixels).
    scale : float
        Factor applied to mean and standard deviation (255: grey levels).

    Returns
    -------
    (ndarray, ndarray, ndarray)
        Mean, population standard deviation (both times ``scale``, NaN for an empty band) and
        pixel count per contour.

    Notes
    -----
    The same bands as part 1's ``suitable_band`` contour by contour: each contour
    pixel walks k = 1 .. o + w pixels to its side; a step leaving the image or hitting a pixel of
    another contour (``occupied`` but not the contour's own) ends the walk; steps k > o that are
    not the contour's own pixels form the band, each pixel counted once. Every contour's pixels
    get the key b H W + v W + u (b its index), so the walks, the own-pixel test (a sorted search)
    and the de-duplication (np.unique, ordered by b, v, u) run over all contours at once; the
    statistics are per-key-group sums (np.bincount): mu = sum x / n, sigma = sqrt(sum (x - mu)^2 / n).
    The grouping steps ask for hundreds of bands per frame; one call per contour cost 0.1 ms each.
    """
    H, W = image_map.shape
    B = len(contours)
    if B == 0:
        z = np.zeros(0)
        return z, z.copy(), np.zeros(0, np.int64)
    lens = np.array([c.shape[0] for c in contours], dtype=np.int64)
    c = np.round(np.concatenate([np.asarray(x, dtype=np.float64).reshape(-1, 2) for x in contours])).astype(np.int64)
    b = np.repeat(np.arange(B, dtype=np.int64), lens)
    s = np.repeat(np.asarray(sides, dtype=np.int64), lens)
    HW = np.int64(H) * np.int64(W)
    inb = (c[:, 0] >= 0) & (c[:, 0] < W) & (c[:, 1] >= 0) & (c[:, 1] < H)
    own_keys = _sorted_unique(b[inb] * HW + c[inb, 1] * W + c[inb, 0])
    k = np.arange(1, int(o) + int(w) + 1, dtype=np.int64)
    U = c[:, 0, None] + s[:, None] * k[None, :]
    rows_ok = (c[:, 1] >= 0) & (c[:, 1] < H)
    inside = rows_ok[:, None] & (U >= 0) & (U < W)
    Uc = np.minimum(np.maximum(U, 0), W - 1)  # np.clip, without its per-call overhead
    Vc = np.minimum(np.maximum(c[:, 1], 0), H - 1)[:, None]
    keys = b[:, None] * HW + Vc * W + Uc
    if own_keys.size and inb.all():
        # own pixels of step k: key K + s k of the same contour; the keys are unique and sorted, so
        # such a pixel lies within the k entries next to the pixel's own key K (one search per pixel
        # instead of one per step; where U leaves the row, `inside` is False and own_k unused)
        K = b * HW + c[:, 1] * W + c[:, 0]  # the pixel's own key
        pos = np.searchsorted(own_keys, K)  # K is present: every pixel is inside the image
        last = own_keys.size - 1
        near = [own_keys[np.minimum(np.maximum(pos + s * t, 0), last)] for t in range(1, int(o) + int(w) + 1)]
        own_k = np.zeros(keys.shape, bool)
        for q in range(k.size):  # step k[q]: among the entries 1 .. k[q] positions away
            for t in range(q + 1):
                own_k[:, q] |= near[t] == keys[:, q]
    elif own_keys.size:
        pos = np.minimum(np.searchsorted(own_keys, keys), own_keys.size - 1)
        own_k = own_keys[pos] == keys
    else:
        own_k = np.zeros(keys.shape, bool)
    step_ok = inside  # leaving the image ends the walk
    if occupied is not None:
        step_ok = inside & ~(occupied[Vc, Uc] & ~own_k)  # collision with another contour
    alive = np.logical_and.accumulate(step_ok, axis=1)
    keep = alive & (k[None, :] > o) & ~own_k
    kk = _sorted_unique(keys[keep])  # each band pixel once, ordered by (b, v, u)
    n = np.diff(np.searchsorted(kk, np.arange(B + 1, dtype=np.int64) * HW))  # pixels per band (kk sorted by b)
    bid = np.repeat(np.arange(B, dtype=np.int64), n)  # kk // HW
    vals = image_map.reshape(-1)[kk - bid * HW].astype(np.float64)  # at pixel kk % HW
    with np.errstate(invalid="ignore", divide="ignore"):
        mu = np.bincount(bid, weights=vals, minlength=B) / n  # mu = sum x / n
        dev = vals - mu[bid]
        sd = np.sqrt(np.bincount(bid, weights=dev * dev, minlength=B) / n)  # sigma = sqrt(sum (x - mu)^2 / n)
    return mu * scale, sd * scale, n



def polarities(contours: list[np.ndarray], mask: np.ndarray | None) -> list[int]:
    """Edge polarity of every contour (section 2.6.1, part 1's
    :func:`landmarks._regional.contour_polarity` without its input checks), in one pass.

    Parameters
    ----------
    contours : list of ndarray (N, 2)
        Float (u, v) contours, rounded to pixels here; pixels outside the mask are ignored.
    mask : ndarray (H, W) int8 or None
        Edge classification mask (+1 / -1 / 0).

    Returns
    -------
    list of int
        Per contour +1 when more of its pixels are labelled positive than negative, -1 for the
        reverse, else 0; all 0 when ``mask`` is None (indeterminate).
    """
    if mask is None:
        return [0] * len(contours)
    if not contours:
        return []
    lens = [c.shape[0] for c in contours]
    c = np.round(np.concatenate(contours)).astype(np.int64)
    b = np.repeat(np.arange(len(contours)), lens)
    h, w = mask.shape
    ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
    lab = mask[c[ok, 1], c[ok, 0]]
    npos = np.bincount(b[ok][lab > 0], minlength=len(contours))
    nneg = np.bincount(b[ok][lab < 0], minlength=len(contours))
    return np.where(npos > nneg, 1, np.where(nneg > npos, -1, 0)).tolist()  # majority (2.6.1)


def label_map(contours: list[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """Boolean image marking the pixels of all contours (the collision map of 2.6.2)."""
    lm = np.zeros(shape, dtype=bool)
    if not contours:
        return lm
    H, W = shape
    ci = np.round(np.concatenate(contours, axis=0)).astype(np.int64)  # all contours at once
    ok = (ci[:, 0] >= 0) & (ci[:, 0] < W) & (ci[:, 1] >= 0) & (ci[:, 1] < H)
    lm[ci[ok, 1], ci[ok, 0]] = True
    return lm

