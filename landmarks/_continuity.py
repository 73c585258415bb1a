"""Edge grouping based on continuity (thesis section 2.7.2, Eq. 2.25/2.26, tables 2.1-2.3).

Also holds thin adapters (``_band``, ``_band_stats``, ``_polarity``) from the float contours of
the grouping steps to part 1's regional attributes (bands of 2.6.2, polarity of 2.6.1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks._linking import contour_length, end_direction, end_directions, interpolate_gap
from landmarks._regional import _band_pixels

__all__ = [
    "ContinuityParams",
    "continuity_strength",
    "join_geometry",
    "group_continuity",
    "TABLE_2_2",
    "TABLE_2_3",
    "ACCEPT",
    "UNKNOWN",
    "REJECT",
]

ACCEPT, UNKNOWN, REJECT = 0, 1, 2

# Table 2.2 (continuity consistency): rows S2 polarity (neg, indet, pos), columns S1 polarity.
TABLE_2_2 = np.array(
    [
        [ACCEPT, UNKNOWN, REJECT],
        [UNKNOWN, UNKNOWN, UNKNOWN],
        [REJECT, UNKNOWN, ACCEPT],
    ]
)
# Table 2.3 (confirmation of continuities): rows intensity decision, columns colour decision,
# both ordered (accept, unknown, reject). Implemented literally, including reject/reject -> accept.
TABLE_2_3 = np.array(
    [
        [ACCEPT, ACCEPT, ACCEPT],
        [ACCEPT, REJECT, REJECT],
        [ACCEPT, REJECT, ACCEPT],
    ]
)


@dataclass(frozen=True)
class ContinuityParams:
    """Parameters of continuity grouping (thesis section 2.7.2, table 2.1).

    Attributes
    ----------
    l_th : float
        Maximum gap length l (pixels), table 2.1.
    theta_th : float
        Maximum |theta_sd| and |theta_ds| (radians), table 2.1.
    cl_th : float
        Maximum |theta_cl| (radians), table 2.1.
    c_th : float
        Initial continuity-strength threshold (dimensionless), table 2.1; halved at every
        iteration down to ``c_min``.
    c_min : float
        Smallest strength threshold (0.1 in the thesis).
    small_gap : float
        Below this gap (pixels) the angle terms are dropped (Eq. 2.26) and the angle constraints
        are not applied (5 px in the thesis).
    mu_th : float
        Threshold on band mean differences, in grey levels of the colour distance map scaled to
        0..255 (10 in the thesis; the map here is in [0, 1] and is scaled by 255).
    band_offset, band_width : int
        Band parameters o and w of section 2.6.2 (pixels).
    band_span : int
        Only the ``band_span`` contour pixels nearest the join form bands R1-R4 (pixels). Choice:
        the thesis does not say how much of each contour forms the bands; colour drifts along
        a trunk, so the part next to the join is the relevant one.
    verify : bool
        Apply the regional verification (band statistics and tables 2.2/2.3). False for the
        Asmar baseline, which uses geometry only.
    max_iterations : int
        Safety bound on the number of iterations.
    """

    l_th: float = 40.0  # pixels
    theta_th: float = np.pi / 4  # radians
    cl_th: float = np.pi / 6  # radians
    c_th: float = 1.5  # dimensionless
    c_min: float = 0.1  # dimensionless
    small_gap: float = 5.0  # pixels
    mu_th: float = 10.0  # grey levels (0..255 scale)
    band_offset: int = 1  # pixels
    band_width: int = 3  # pixels
    band_span: int = 30  # pixels
    verify: bool = True
    max_iterations: int = 50

    def __post_init__(self) -> None:
        for name in ("l_th", "theta_th", "cl_th", "c_th", "c_min", "small_gap", "mu_th"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise ValueError(f"ContinuityParams.{name}: expected a positive number, got {val!r}")
        if self.c_min > self.c_th:
            raise ValueError(
                f"ContinuityParams.c_min ({self.c_min}) must not exceed c_th ({self.c_th})"
            )


# ---------------------------------------------------------------------------------------------
# Regional attributes from part 1 (landmarks._regional): thin adapters for float contours.
# ---------------------------------------------------------------------------------------------


def _band(contour: np.ndarray, side: str, occupied: np.ndarray | None, shape: tuple[int, int],
          o: int = 1, w: int = 3) -> np.ndarray:
    """Suitable band (section 2.6.2) of a contour with the collision rule (part 1's
    :func:`landmarks._regional.suitable_band`); ``occupied`` marks pixels of all contours."""
    c = np.round(contour).astype(np.int64)
    H, W = int(shape[0]), int(shape[1])
    # work in a window around the contour (part 1's function allocates image-sized arrays)
    m = int(o) + int(w) + 1
    u0, u1 = max(int(c[:, 0].min()) - m, 0), min(int(c[:, 0].max()) + m + 1, W)
    v0, v1 = max(int(c[:, 1].min()), 0), min(int(c[:, 1].max()) + 1, H)
    if u1 <= u0 or v1 <= v0:
        return np.zeros((0, 2), np.int64)
    occ = None if occupied is None else occupied[v0:v1, u0:u1]
    s = -1 if side in ("left", -1) else 1
    b = _band_pixels(c - np.array([u0, v0]), s, v1 - v0, u1 - u0, int(o), int(w), occ)
    return b + np.array([u0, v0])


def _band_stats(band: np.ndarray, image_map: np.ndarray, scale: float = 255.0) -> tuple[float, float, int]:
    """Mean and standard deviation of ``image_map`` over band pixels, times ``scale`` (0..255)."""
    if band.shape[0] == 0:
        return np.nan, np.nan, 0
    # same definition as part 1's band_statistics (population std), without its per-call
    # validation of the whole map: this runs hundreds of times per frame
    vals = image_map[band[:, 1], band[:, 0]].astype(np.float64)
    return float(vals.mean()) * scale, float(vals.std()) * scale, int(vals.size)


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


def _band_stats_batch(contours: list[np.ndarray], sides, occupied: np.ndarray | None, image_map: np.ndarray,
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
    The same bands as :func:`_band` (part 1's ``suitable_band``) contour by contour: each contour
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


_POLARITIES: dict = {}


def _polarity(contour: np.ndarray, mask: np.ndarray | None) -> int:
    """Edge polarity (section 2.6.1, part 1's :func:`landmarks._regional.contour_polarity`);
    0 (indeterminate) when no mask is given."""
    if mask is None:
        return 0
    # cached by array identity (contours are never modified in place; the masks are per image):
    # continuity, proximity and symmetry ask again for the same contours
    key = (id(contour), id(mask))
    hit = _POLARITIES.get(key)
    if hit is not None and hit[0] is contour and hit[1] is mask:
        return hit[2]
    # part 1's contour_polarity without its input checks (the contour is finite and rounded here)
    c = np.round(contour).astype(np.int64)
    h, w = mask.shape
    ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
    lab = mask[c[ok, 1], c[ok, 0]]
    npos, nneg = int(np.count_nonzero(lab > 0)), int(np.count_nonzero(lab < 0))
    r = 1 if npos > nneg else (-1 if nneg > npos else 0)  # majority of the pixels' labels (2.6.1)
    if len(_POLARITIES) > 8192:
        _POLARITIES.clear()
    _POLARITIES[key] = (contour, mask, r)
    return r


def _polarities(contours: list[np.ndarray], mask: np.ndarray | None) -> list[int]:
    """:func:`_polarity` of many contours; the ones not cached yet are computed in one pass (the
    pixels of all of them at once, per-contour counts of positive and negative labels)."""
    if mask is None:
        return [0] * len(contours)
    out: list = [None] * len(contours)
    todo = []
    for k, c in enumerate(contours):
        hit = _POLARITIES.get((id(c), id(mask)))
        if hit is not None and hit[0] is c and hit[1] is mask:
            out[k] = hit[2]
        else:
            todo.append(k)
    if todo:
        lens = [contours[k].shape[0] for k in todo]
        c = np.round(np.concatenate([contours[k] for k in todo])).astype(np.int64)
        b = np.repeat(np.arange(len(todo)), lens)
        h, w = mask.shape
        ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
        lab = mask[c[ok, 1], c[ok, 0]]
        npos = np.bincount(b[ok][lab > 0], minlength=len(todo))
        nneg = np.bincount(b[ok][lab < 0], minlength=len(todo))
        r = np.where(npos > nneg, 1, np.where(nneg > npos, -1, 0)).tolist()  # majority (2.6.1)
        if len(_POLARITIES) + len(todo) > 8192:
            _POLARITIES.clear()
        for t, k in enumerate(todo):
            _POLARITIES[(id(contours[k]), id(mask))] = (contours[k], mask, r[t])
            out[k] = r[t]
    return out


def _label_map(contours: list[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """Boolean image marking the pixels of all contours (the collision map of 2.6.2)."""
    lm = np.zeros(shape, dtype=bool)
    if not contours:
        return lm
    H, W = shape
    ci = np.round(np.concatenate(contours, axis=0)).astype(np.int64)  # all contours at once
    ok = (ci[:, 0] >= 0) & (ci[:, 0] < W) & (ci[:, 1] >= 0) & (ci[:, 1] < H)
    lm[ci[ok, 1], ci[ok, 0]] = True
    return lm


# ---------------------------------------------------------------------------------------------
# Geometry of a join (Eq. 2.25 / 2.26)
# ---------------------------------------------------------------------------------------------


def _signed_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Directed angle from a to b (radians, in (-pi, pi]); a, b (..., 2)."""
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    return np.arctan2(cross, dot)


def continuity_strength(theta_sd, theta_ds, l, L_s, L_d, small_gap: float = 5.0):
    """Continuity strength C of a join (Eq. 2.25, Eq. 2.26 for gaps below ``small_gap``).

    Parameters
    ----------
    theta_sd, theta_ds : float or ndarray
        Directed angles (radians).
    l : float or ndarray
        Gap length (pixels); clamped to at least 1 px so that touching contours give a finite C.
    L_s, L_d : float or ndarray
        End-point distances of source and destination contours (pixels).
    small_gap : float
        Gap below which the angle terms are cancelled (Eq. 2.26).

    Returns
    -------
    float or ndarray
        C (dimensionless).

    References
    ----------
    Ali (2010), section 2.7.2, Eq. 2.25 and 2.26.
    """
    theta_sd = np.asarray(theta_sd, dtype=np.float64)
    theta_ds = np.asarray(theta_ds, dtype=np.float64)
    theta_cl = theta_sd + theta_ds  # theta_cl = theta_sd + theta_ds
    lc = np.maximum(np.asarray(l, dtype=np.float64), 1.0)
    m = np.minimum(L_s, L_d)
    c_full = np.exp(-(theta_sd**2 + theta_ds**2 + theta_cl**2)) * m / lc  # Eq. 2.25
    c_small = np.exp(-(theta_cl**2)) * m / lc  # Eq. 2.26
    return np.where(np.asarray(l) < small_gap, c_small, c_full)


def join_geometry(src: np.ndarray, dst: np.ndarray, small_gap: float = 5.0) -> dict:
    """Geometric quantities of the join from the bottom end of ``src`` to the top of ``dst``.

    Returns
    -------
    dict
        ``l`` (px), ``theta_sd``, ``theta_ds``, ``theta_cl`` (rad), ``C`` (Eq. 2.25/2.26).

    Notes
    -----
    Contours are ordered top to bottom, so the source's "ending" is its bottom end point p_12 and
    the destination's "beginning" its top end point p_21. Choice: theta_ds is measured from the
    connection line oriented source -> destination (v_sd) to v_d. With the thesis's literal
    v_ds (destination -> source) two collinear contours would give theta_ds = pi; with v_sd they
    give theta_sd + theta_ds = 0, which is the co-linearity of figure 2.22-a, and co-circular
    pairs give theta_sd = theta_ds (figure 2.22-b).
    """
    p12 = src[-1]
    p21 = dst[0]
    vs = end_direction(src, "bottom")
    vd = end_direction(dst, "top")
    gap = p21 - p12
    l = float(np.hypot(*gap))
    vsd = gap / l if l > 0 else vs
    theta_sd = float(_signed_angle(vs, vsd))
    theta_ds = float(_signed_angle(vsd, vd))
    C = float(
        continuity_strength(theta_sd, theta_ds, l, contour_length(src), contour_length(dst), small_gap)
    )
    return {"l": l, "theta_sd": theta_sd, "theta_ds": theta_ds, "theta_cl": theta_sd + theta_ds, "C": C}


def _features(c: np.ndarray, cache: dict | None):
    """(top direction, bottom direction, end-point length) of a contour, cached by identity."""
    if cache is not None:
        hit = cache.get(id(c))
        if hit is not None and hit[0] is c:
            return hit[1]
    f = (end_direction(c, "top"), end_direction(c, "bottom"), contour_length(c))
    if cache is not None:
        cache[id(c)] = (c, f)
    return f


def _candidates(contours: list[np.ndarray], p: ContinuityParams, c_th: float, cache: dict | None = None,
                geometry: tuple | None = None):
    """All (source, destination, C) joins passing the geometric tests of table 2.1 (vectorised).

    ``geometry``: the result of :func:`_candidate_geometry` for these contours, if already known
    (an iteration that joined nothing leaves the contours as they were; only C_th changes)."""
    ii, jj, C, angles_ok = _candidate_geometry(contours, p, cache) if geometry is None else geometry
    ok = (C > c_th) & angles_ok  # Table 2.1 (C above the threshold; see group_continuity)
    return [(int(i), int(j), float(c)) for i, j, c in zip(ii[ok].tolist(), jj[ok].tolist(), C[ok].tolist())]


def _candidate_geometry(contours: list[np.ndarray], p: ContinuityParams, cache: dict | None = None):
    """Joins of :func:`_candidates` before the strength threshold: (ii, jj, C, angles_ok) of every
    ordered pair passing the gap tests, row-major; angles_ok holds the angle tests of table 2.1."""
    n = len(contours)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, bool))
    if n < 2:
        return empty
    tops = np.array([c[0] for c in contours])
    bots = np.array([c[-1] for c in contours])
    if cache is not None:  # the end fits of contours not seen yet, batched (the same values)
        miss = []
        for c in contours:
            hit = cache.get(id(c))
            if not (hit is not None and hit[0] is c):
                miss.append(c)
        if miss:
            dt, db = end_directions(miss, "top"), end_directions(miss, "bottom")
            for r, c in enumerate(miss):
                cache[id(c)] = (c, (dt[r], db[r], contour_length(c)))
    feats = [_features(c, cache) for c in contours]
    dtop = np.array([f[0] for f in feats])
    dbot = np.array([f[1] for f in feats])
    lens = np.array([f[2] for f in feats])
    gap = tops[None, :, :] - bots[:, None, :]  # [i, j] = top of j - bottom of i
    l = np.hypot(gap[..., 0], gap[..., 1])
    # the cheap tests of table 2.1 first (gap length; the destination must start below the source's
    # end in top-to-bottom order, allowing the small overlap of pixels in the same row), then the
    # angles and C of the remaining pairs only, in the same (row-major) order
    pre = (l < p.l_th) & (tops[None, :, 1] >= bots[:, None, 1] - 1)
    np.fill_diagonal(pre, False)
    ii, jj = np.nonzero(pre)
    if ii.size == 0:
        return empty
    gap, l = gap[ii, jj], l[ii, jj]
    db, dt = dbot[ii], dtop[jj]
    with np.errstate(invalid="ignore", divide="ignore"):
        vsd = np.where(l[:, None] > 0, gap / l[:, None], db)
    theta_sd = _signed_angle(db, vsd)
    theta_ds = _signed_angle(vsd, dt)
    theta_cl = theta_sd + theta_ds
    C = continuity_strength(theta_sd, theta_ds, l, lens[ii], lens[jj], p.small_gap)
    small = l < p.small_gap
    angles_ok = small | ((np.abs(theta_sd) < p.theta_th) & (np.abs(theta_ds) < p.theta_th) & (np.abs(theta_cl) < p.cl_th))
    return ii, jj, C, angles_ok


def _decision(p1: int, p2: int, table: np.ndarray) -> int:
    return int(table[p2 + 1, p1 + 1])


def _verify(
    src: np.ndarray,
    dst: np.ndarray,
    i: int,
    j: int,
    cdm: np.ndarray,
    mask_i: np.ndarray | None,
    mask_c: np.ndarray | None,
    labelmap: np.ndarray,
    p: ContinuityParams,
    bands: dict | None = None,
) -> bool:
    """Regional verification of a join: strong/weak from bands R1-R6, then tables 2.2 and 2.3.

    ``bands`` caches the end bands R1-R4 of each contour for one collision map (a contour's
    bottom end takes part in several candidate joins of an iteration)."""
    # the cheap polarity decision first (tables 2.2 and 2.3), then the band statistics
    d_int = _decision(_polarity(src, mask_i), _polarity(dst, mask_i), TABLE_2_2)
    d_col = _decision(_polarity(src, mask_c), _polarity(dst, mask_c), TABLE_2_2)
    if int(TABLE_2_3[d_int, d_col]) != ACCEPT:
        return False
    shape = cdm.shape
    o, w = p.band_offset, p.band_width
    s_part = src[-p.band_span :]
    d_part = dst[: p.band_span]
    mu: dict[int, float] = {}
    sd: dict[int, float] = {}

    def put(k, band):
        mu[k], sd[k], _ = _band_stats(band, cdm)

    def close(a, b):  # |mu_a - mu_b| < mu_th; an empty band (no pixels) does not vote
        return (not np.isfinite(mu[a])) or (not np.isfinite(mu[b])) or abs(mu[a] - mu[b]) < p.mu_th

    def lower(a, b, c):  # sigma_a < max(sigma_b, sigma_c); ties (uniform bands) pass
        if not np.isfinite(sd[a]):
            return True
        ref = np.nanmax([sd[b], sd[c], -np.inf])
        return sd[a] <= ref or not np.isfinite(ref)

    for k, (full, end, c) in enumerate(((src, "bottom", s_part), (dst, "top", d_part))):
        for side, r in (("left", 2 * k + 1), ("right", 2 * k + 2)):  # R1, R3 / R2, R4
            key = (id(full), end, side)
            hit = None if bands is None else bands.get(key)
            if hit is not None and hit[0] is full:
                mu[r], sd[r] = hit[1], hit[2]
                continue
            put(r, _band(c, side, labelmap, shape, o, w))
            if bands is not None:
                bands[key] = (full, mu[r], sd[r])
    if not (close(1, 3) and close(2, 4)):  # condition 1
        return False
    join = interpolate_gap(src[-1], dst[0])
    if join.shape[0]:
        put(5, _band(join, "left", labelmap, shape, o, w))  # R5
        put(6, _band(join, "right", labelmap, shape, o, w))  # R6
    else:
        mu[5] = mu[6] = sd[5] = sd[6] = np.nan
    return bool(
        close(1, 5) and close(3, 5) and close(2, 6) and close(4, 6)  # condition 2
        and lower(5, 1, 3) and lower(6, 2, 4)  # condition 3 (sigma_R5 vs R1/R3, sigma_R6 vs R2/R4)
    )


def _verify_batch(
    cur: list[np.ndarray],
    pairs: list[tuple[int, int]],
    cdm: np.ndarray,
    mask_i: np.ndarray | None,
    mask_c: np.ndarray | None,
    labelmap: np.ndarray,
    p: ContinuityParams,
) -> dict:
    """:func:`_verify` for many joins of one iteration (one collision map) at once.

    Returns
    -------
    dict
        (i, j) -> bool, the same decisions as ``_verify(cur[i], cur[j], ...)``.

    Notes
    -----
    1. Polarity decisions of table 2.2 (intensity and colour masks) combined by table 2.3; a join
       not accepted there is rejected without band statistics.
    2. For the remaining joins, the bands R1-R4 (the ``band_span`` pixels of each contour next to
       the join, left and right) of every distinct contour end and R5, R6 of every join's
       interpolated gap are measured in one :func:`_band_stats_batch` call.
    3. Conditions 1-3 of 2.7.2 as in :func:`_verify`.
    """
    out: dict = {}
    todo = []
    ks = sorted({k for ij in pairs for k in ij})
    _polarities([cur[k] for k in ks], mask_i)  # fills the cache for the lookups below
    _polarities([cur[k] for k in ks], mask_c)
    for i, j in pairs:
        d_int = _decision(_polarity(cur[i], mask_i), _polarity(cur[j], mask_i), TABLE_2_2)
        d_col = _decision(_polarity(cur[i], mask_c), _polarity(cur[j], mask_c), TABLE_2_2)
        if int(TABLE_2_3[d_int, d_col]) != ACCEPT:
            out[(i, j)] = False
        else:
            todo.append((i, j))
    if not todo:
        return out
    span = p.band_span
    ends: dict = {}  # (contour index, end) -> row in the batch of its left band (right = +1)
    items: list = []
    sides: list = []
    for i, j in todo:
        for key, part in (((i, "bottom"), None), ((j, "top"), None)):
            if key not in ends:
                c = cur[key[0]]
                part = c[-span:] if key[1] == "bottom" else c[:span]
                ends[key] = len(items)
                items += [part, part]
                sides += [-1, 1]
    joins: dict = {}
    gaps = _interpolate_gaps(np.array([cur[i][-1] for i, _ in todo]), np.array([cur[j][0] for _, j in todo]))
    for (i, j), g in zip(todo, gaps):
        joins[(i, j)] = len(items)
        items += [g, g]
        sides += [-1, 1]
    mu_all, sd_all, _ = _band_stats_batch(items, sides, labelmap, cdm, p.band_offset, p.band_width)

    for i, j in todo:
        a, b, r = ends[(i, "bottom")], ends[(j, "top")], joins[(i, j)]
        idx = {1: a, 2: a + 1, 3: b, 4: b + 1, 5: r, 6: r + 1}  # R1, R2 (source), R3, R4, R5, R6
        mu = {k: float(mu_all[v]) for k, v in idx.items()}
        sd = {k: float(sd_all[v]) for k, v in idx.items()}

        def close(x, y):  # |mu_x - mu_y| < mu_th; an empty band (no pixels) does not vote
            return (not np.isfinite(mu[x])) or (not np.isfinite(mu[y])) or abs(mu[x] - mu[y]) < p.mu_th

        def lower(x, y, z):  # sigma_x < max(sigma_y, sigma_z); ties (uniform bands) pass
            if not np.isfinite(sd[x]):
                return True
            ref = np.nanmax([sd[y], sd[z], -np.inf])
            return sd[x] <= ref or not np.isfinite(ref)

        out[(i, j)] = bool(
            close(1, 3) and close(2, 4)  # condition 1
            and close(1, 5) and close(3, 5) and close(2, 6) and close(4, 6)  # condition 2
            and lower(5, 1, 3) and lower(6, 2, 4)  # condition 3
        )
    return out


def _interpolate_gaps(P: np.ndarray, Q: np.ndarray) -> list[np.ndarray]:
    """:func:`landmarks._linking.interpolate_gap` of many point pairs (P[k], Q[k]) at once (the
    same element-wise operations: n = ceil(max |q - p|), round(p + (t / n) (q - p)), t = 1 .. n - 1)."""
    if P.shape[0] == 0:
        return []
    n = np.ceil(np.max(np.abs(Q - P), axis=1)).astype(np.int64)
    m = np.where(n > 1, n - 1, 0)  # pixels strictly between
    g = np.repeat(np.arange(P.shape[0]), m)
    t = (np.arange(int(m.sum())) - np.repeat(np.cumsum(m) - m, m) + 1) / n[g]  # t / n, t = 1 .. n - 1
    pts = np.round(P[g] + t[:, None] * (Q[g] - P[g]))
    return np.split(pts, np.cumsum(m)[:-1])


def _merge(contours: list[np.ndarray], groups: list[list[int]], joins: dict[int, int],
           labelmap: np.ndarray | None = None) -> list[np.ndarray]:
    """One contour per equivalence set (members top to bottom, gaps interpolated). ``labelmap``,
    the collision map of ``contours``, is updated in place to that of the result: a merged
    contour's pixels are its members' and its gaps' (:func:`_label_map` of the result, without
    redrawing every contour)."""
    out = []
    H, W = labelmap.shape if labelmap is not None else (0, 0)
    for g in groups:
        if len(g) == 1:
            out.append(contours[g[0]])
            continue
        members = sorted(g, key=lambda k: contours[k][0, 1])
        parts = []
        for a, b in zip(members[:-1], members[1:]):
            parts.append(contours[a])
            gap = interpolate_gap(contours[a][-1], contours[b][0])
            parts.append(gap)
            if labelmap is not None and gap.shape[0]:
                gi = np.round(gap).astype(np.int64)
                ok = (gi[:, 0] >= 0) & (gi[:, 0] < W) & (gi[:, 1] >= 0) & (gi[:, 1] < H)
                labelmap[gi[ok, 1], gi[ok, 0]] = True
        parts.append(contours[members[-1]])
        merged = np.concatenate(parts, axis=0)
        order = np.lexsort((merged[:, 0], merged[:, 1]))
        out.append(merged[order])
    return out


def group_continuity(
    contours: list[np.ndarray],
    cdm: np.ndarray | None = None,
    mask_intensity: np.ndarray | None = None,
    mask_cdm: np.ndarray | None = None,
    params: ContinuityParams | None = None,
) -> list[np.ndarray]:
    """Join contours lying on a common quasi-vertical line (thesis section 2.7.2).

    Parameters
    ----------
    contours : list of ndarray (N, 2)
        Contours ordered top to bottom (from :func:`landmarks._linking.link_edges`).
    cdm : ndarray (H, W) float in [0, 1], optional
        Colour distance map, for the band statistics. Required when ``params.verify``.
    mask_intensity, mask_cdm : ndarray (H, W) int8, optional
        Edge classification masks (+1/-1/0) of intensity and colour distance (section 2.6.1).
    params : ContinuityParams, optional

    Returns
    -------
    list of ndarray (N, 2)
        The grouped contours; each joined set is one contour with its gaps filled by straight
        interpolation.

    Notes
    -----
    1. For every ordered pair the join from the bottom of the source to the top of the
       destination (j1/j2 of figure 2.21; the top-top and bottom-bottom joins are the co-circular
       ones and are not considered) gets l, theta_sd, theta_ds, theta_cl and C (Eq. 2.25; Eq. 2.26
       when l < 5 px, without angle constraints). Joins pass when l < l_th, |theta_sd|,
       |theta_ds| < theta_th, |theta_cl| < cl_th (table 2.1) and C > C_th. Choice: the thesis
       prints "C < C_th", but it also says the strongest joins are taken first and the threshold
       is lowered afterwards, which only makes sense for C above the threshold.
    2. Each passing join is verified (unless ``verify`` is False): strong/weak from the means and
       standard deviations of the colour distance map in bands R1-R6 (conditions 1-3 of 2.7.2,
       mu_th), then the polarity decisions of table 2.2 for the intensity and colour edge masks
       combined by table 2.3.
    3. Accepted joins are taken greedily in decreasing C, each end point used once; the
       equivalence sets (union-find) are merged into one contour each.
    4. Iterate; the strength threshold is halved at every iteration down to 0.1, and the process
       stops at the first iteration at the minimum threshold that joins nothing.

    References
    ----------
    Ali (2010), section 2.7.2, Eq. 2.25, 2.26, tables 2.1-2.3, figures 2.21-2.26.
    """
    p = params or ContinuityParams()
    if not isinstance(contours, list):
        raise TypeError(f"contours: expected a list of (N, 2) arrays, got {type(contours).__name__}")
    if p.verify and cdm is None:
        raise ValueError("cdm: the colour distance map is required when params.verify is True")
    cur = [np.asarray(c, dtype=np.float64) for c in contours]
    c_th = p.c_th
    cache: dict = {}
    # verification results are kept for unchanged contour pairs across iterations (the
    # collision map changes only by the few gap pixels of merged joins)
    vcache: dict = {}
    geometry = None  # _candidate_geometry of cur (kept while an iteration joins nothing)
    labelmap = None  # the collision map of cur (gap pixels added after every merge)
    for _ in range(p.max_iterations):
        if geometry is None:
            geometry = _candidate_geometry(cur, p, cache)
        cands = _candidates(cur, p, c_th, cache, geometry)
        if p.verify and cands and labelmap is None:
            labelmap = _label_map(cur, cdm.shape)
        cands.sort(key=lambda t: -t[2])
        if p.verify:
            # every candidate join without a cached decision is verified in one batch (pure
            # function of the pair and this iteration's collision map; only the decisions the
            # greedy pass below consults are cached, as with one call per join)
            need = []
            for i, j, _C in cands:
                hit = vcache.get((id(cur[i]), id(cur[j])))
                if not (hit is not None and hit[0] is cur[i] and hit[1] is cur[j]):
                    need.append((i, j))
            fresh = _verify_batch(cur, need, cdm, mask_intensity, mask_cdm, labelmap, p)
        used_bot, used_top = set(), set()
        joins: dict[int, int] = {}
        for i, j, _C in cands:
            if i in used_bot or j in used_top:
                continue
            if p.verify:
                key = (id(cur[i]), id(cur[j]))
                hit = vcache.get(key)
                if hit is not None and hit[0] is cur[i] and hit[1] is cur[j]:
                    ok = hit[2]
                else:
                    ok = fresh[(i, j)]
                    vcache[key] = (cur[i], cur[j], ok)
                if not ok:
                    continue
            # avoid cycles: j must not already lead (through joins) to i
            k = j
            cyc = False
            while k in joins:
                k = joins[k]
                if k == i:
                    cyc = True
                    break
            if cyc:
                continue
            joins[i] = j
            used_bot.add(i)
            used_top.add(j)
        if not joins:
            if c_th <= p.c_min:
                break
            c_th = max(c_th / 2.0, p.c_min)
            continue
        # equivalence sets: follow chains from heads
        heads = [k for k in range(len(cur)) if k not in used_top]
        groups = []
        for h in heads:
            g = [h]
            while g[-1] in joins:
                g.append(joins[g[-1]])
            groups.append(g)
        cur = _merge(cur, groups, joins, labelmap)  # marks the gap pixels in the collision map
        geometry = None
        c_th = max(c_th / 2.0, p.c_min)
    return cur
