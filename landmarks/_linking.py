"""Edge linking (thesis section 2.7.1) and the contour geometry shared by the grouping steps.

A *contour* throughout the grouping modules is a float64 array of shape (N, 2) of pixel
coordinates (u, v) (OpenCV convention: u to the right, v down), ordered from its top end point
(smallest v) to its bottom end point (largest v).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "LinkingParams",
    "link_edges",
    "end_direction",
    "end_directions",
    "tls_direction",
    "contour_length",
    "interpolate_gap",
    "sample_rows",
    "row_table",
    "row_tables",
]


@dataclass(frozen=True)
class LinkingParams:
    """Parameters of edge linking (thesis section 2.7.1).

    Attributes
    ----------
    min_length : int
        Contours with fewer pixels than this are discarded (pixels). The thesis says "shorter than a
        certain threshold" without a number; 6 px keeps the pieces of a trunk side broken by leaves,
        shadow or bark, which continuity grouping (2.7.2) joins again.
    bridge_gap : int
        Vertical gaps of up to this many rows in an edge are bridged before linking (pixels; 0 = off,
        the thesis's literal linking): a morphological closing of the edge map with a
        (2 bridge_gap + 1) x bridge_width rectangle, thinned again (Zhang-Suen). The thesis links
        8-connected pixels only; the Modified Edge Flow breaks a low-contrast trunk side into dashes
        of a few pixels, which linking then drops as short contours before continuity grouping can
        join them.
    bridge_width : int
        Width of the closing rectangle (pixels, odd): 3 also bridges dashes offset by one column.
    """

    min_length: int = 6  # pixels
    bridge_gap: int = 2  # pixels
    bridge_width: int = 1  # pixels

    def __post_init__(self) -> None:
        if not isinstance(self.min_length, (int, np.integer)) or self.min_length < 2:
            raise ValueError(
                f"LinkingParams.min_length: expected an integer >= 2 (pixels), got {self.min_length!r}"
            )
        for name in ("bridge_gap", "bridge_width"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < (0 if name == "bridge_gap" else 1):
                raise ValueError(f"LinkingParams.{name}: expected an integer >= "
                                 f"{0 if name == 'bridge_gap' else 1} (pixels), got {v!r}")


def _check_edge_map(edges: np.ndarray, name: str = "edges") -> np.ndarray:
    if not isinstance(edges, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array (H, W) of bool, got {type(edges).__name__}")
    if edges.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D (H, W) edge map, got shape {edges.shape}")
    return edges.astype(bool, copy=False)


def link_edges(edges: np.ndarray, params: LinkingParams | None = None) -> list[np.ndarray]:
    """Link edge pixels into contours (thesis section 2.7.1).

    Parameters
    ----------
    edges : ndarray of bool, shape (H, W)
        Thin edge map (e.g. Modified Edge Flow or Gabor quasi-vertical edges).
    params : LinkingParams, optional
        Minimum contour length.

    Returns
    -------
    list of ndarray, each (N, 2) float64
        Contours as (u, v) pixel coordinates ordered top to bottom.

    Notes
    -----
    0. If ``params.bridge_gap`` > 0, gaps of up to that many rows are closed and the map thinned
       (Zhang-Suen, as ``landmarks._thinning.thin``).
    1. Eight-connected neighbours are counted for every edge pixel; a junction is a pixel with
       three or more neighbours. (The thesis writes "two or more",
       but a pixel in the middle of a chain has two; three is the count at which a chain forks.)
    2. Junction pixels are removed and the remaining pixels are labelled in 8-connectivity:
       every label is a simple branch.
    3. At each junction (an 8-connected blob of junction pixels) the two longest incident
       branches are joined through the junction and the others are cut off there ("tracks all
       possible edges at junctions and chooses the longest of them while pruning others").
       The cut-off branches stay as separate contours and are removed by step 4 if short.
    4. Contours with fewer than ``min_length`` pixels are discarded.
    5. Pixels of a contour are ordered by row, then column. Choice: the edge maps hold
       quasi-vertical edges (row-wise maxima), so row order is the chain order; it avoids a
       per-pixel Python walk and keeps linking vectorised.

    Everything runs on the list of edge pixels (a few percent of the image) with a table of each
    pixel's eight neighbours: the thinning passes, the neighbour counts, the 8-connected labels
    (``scipy.sparse.csgraph``, numbered in raster order of each component's first pixel, as
    ``scipy.ndimage.label`` numbers them, which fixes the order of the contours) and the
    junction-branch contacts of all junctions at once.

    References
    ----------
    Ali (2010), section 2.7.1, figure 2.20.
    """
    p = params or LinkingParams()
    e = _check_edge_map(edges)
    if not e.any():
        return []
    from landmarks._thinning import neighbour_table, pixel_list, thin_pixels

    H, W = e.shape
    if p.bridge_gap > 0:  # addition to 2.7.1: close short vertical gaps, then thin back to 1 px
        import cv2

        k = np.ones((2 * p.bridge_gap + 1, p.bridge_width), np.uint8)
        closed = cv2.morphologyEx(e.astype(np.uint8), cv2.MORPH_CLOSE, k, borderType=cv2.BORDER_CONSTANT,
                                  borderValue=0).astype(bool)
        ev, eu = pixel_list(closed | e)
        alive = thin_pixels(neighbour_table(ev, eu, H, W))  # = landmarks._thinning.thin of the map
        ev, eu = ev[alive], eu[alive]
    else:
        ev, eu = pixel_list(e)  # every edge pixel, in raster order
    nbr = neighbour_table(ev, eu, H, W)  # (8, N) index of each pixel's neighbour, -1 where there is none
    has = nbr >= 0
    is_j = has.sum(axis=0) >= 3  # junction pixels: three or more eight-neighbours
    lab, n = _component_labels(nbr, ~is_j, ev, eu, (H, W))  # simple branches, 1..n in raster order (0 at junctions)
    if n == 0:
        return []
    sizes = np.bincount(lab, minlength=n + 1)
    parent = np.arange(n + 1)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    final = lab
    if is_j.any():
        jlab, nj = _component_labels(nbr, is_j, ev, eu, (H, W))  # junction blobs 1..nj in raster order
        jpix = np.flatnonzero(is_j)
        jk = jlab[jpix]
        # (junction blob, branch label) pairs of 8-adjacent pixels, for all blobs at once: the branch
        # labels touching each blob (the blob dilated by one pixel, 3x3)
        nj_idx = nbr[:, jpix]  # (8, J)
        bl = np.where(nj_idx >= 0, lab[np.maximum(nj_idx, 0)], 0)
        t = bl > 0
        pk = np.broadcast_to(jk, bl.shape)[t].astype(np.int64)
        pb = bl[t].astype(np.int64)
        key = np.unique(pk * (n + 1) + pb)  # each (blob, label) once, ordered by blob then label
        pk, pb = key // (n + 1), key % (n + 1)
        # per blob: labels by decreasing size, ties by increasing label (a stable sort of the sorted
        # labels); the two longest incident branches are kept and joined, in blob order
        order = np.lexsort((pb, -sizes[pb], pk))
        pk, pb = pk[order], pb[order]
        first = np.ones(pk.size, bool)
        first[1:] = pk[1:] != pk[:-1]
        start = np.flatnonzero(first)
        second = np.minimum(start + 1, max(pk.size - 1, 0))
        has2 = (start + 1 < pk.size) & (pk[second] == pk[start])
        blob_root = np.zeros(nj + 1, np.int64)
        for k, a, two, b in zip(pk[start].tolist(), pb[start].tolist(), has2.tolist(), pb[second].tolist()):
            root = find(a)
            if two:
                r2 = find(b)
                if r2 != root:
                    parent[r2] = root
            blob_root[k] = root  # junction pixels join the kept chain
        final = lab.copy()
        final[jpix] = blob_root[jk]
    # resolve labels through the union-find (every label to its root)
    roots = parent
    while True:
        nxt = roots[roots]
        if np.array_equal(nxt, roots):
            break
        roots = nxt
    labs = roots[final]
    sel = np.bincount(labs, minlength=n + 1)[labs] >= p.min_length
    sel &= labs > 0
    labs, vv, uu = labs[sel], ev[sel], eu[sel]
    order = np.argsort(labs, kind="stable")  # by label, row-major within a label
    labs = labs[order]
    pts = np.column_stack([uu[order], vv[order]]).astype(np.float64)
    if pts.shape[0] == 0:
        return []
    return np.split(pts, np.flatnonzero(np.diff(labs)) + 1)


def _component_labels(nbr: np.ndarray, sel: np.ndarray, v: np.ndarray | None = None, u: np.ndarray | None = None,
                      shape: tuple[int, int] | None = None) -> tuple[np.ndarray, int]:
    """8-connected components of the selected pixels (``sel``, a mask over the pixel list of the
    neighbour table ``nbr``): labels 1..n numbered in the raster order of each component's first
    pixel (the numbering of ``scipy.ndimage.label``), 0 for pixels not selected; and n.

    With the pixel list (``v``, ``u``, in raster order) and the image ``shape``, the components are
    OpenCV's 8-connected labels of the selected pixels drawn into an image, renumbered by first
    pixel: the same partition and numbering as the graph of ``nbr`` (its eight neighbours are the
    8-connectivity), in a fifth of the time of scipy's sparse graph."""
    if v is not None:
        import cv2

        out = np.zeros(sel.size, np.int64)
        if not sel.any():
            return out, 0
        img = np.zeros(shape, np.uint8)
        vs, us = v[sel], u[sel]
        img[vs, us] = 1
        n, lab_img = cv2.connectedComponents(img, connectivity=8, ltype=cv2.CV_32S)
        raw = lab_img[vs, us]
        first = np.full(n, raw.size, np.int64)
        np.minimum.at(first, raw, np.arange(raw.size))  # first pixel (raster order) of each label
        first[0] = -1  # background
        renum = np.empty(n, np.int64)
        renum[np.argsort(first, kind="stable")] = np.arange(n)  # 1.. in the order of first pixels
        out[sel] = renum[raw]
        return out, n - 1
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    N = sel.size
    pos = np.cumsum(sel) - 1  # index of a selected pixel among the selected ones
    m = int(sel.sum())
    out = np.zeros(N, np.int64)
    if m == 0:
        return out, 0
    src, dst = [], []
    for k in (2, 3, 4, 5):  # E, SE, S, SW: every adjacency once
        j = nbr[k]
        ok = sel & (j >= 0)
        ok[ok] = sel[j[ok]]
        src.append(pos[ok])
        dst.append(pos[j[ok]])
    src, dst = np.concatenate(src), np.concatenate(dst)
    g = coo_matrix((np.ones(src.size, np.int8), (src, dst)), shape=(m, m)).tocsr()
    n, lab = connected_components(g, directed=False)  # labels by the smallest node of each component
    out[sel] = lab + 1
    return out, int(n)


def tls_direction(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Total-least-squares line through points.

    Returns
    -------
    centre : ndarray (2,)
    direction : ndarray (2,)
        Unit vector oriented downwards (v increasing; for a horizontal line, u increasing).
    rms : float
        Root mean square orthogonal residual (pixels).
    """
    pts = np.asarray(points, dtype=np.float64)
    c = pts.mean(axis=0)
    if pts.shape[0] < 2:
        return c, np.array([0.0, 1.0]), 0.0
    d = pts - c
    cov = d.T @ d
    w, vec = np.linalg.eigh(cov)
    t = vec[:, 1]
    if t[1] < 0 or (t[1] == 0 and t[0] < 0):
        t = -t
    rms = float(np.sqrt(max(w[0], 0.0) / pts.shape[0]))
    return c, t, rms


def end_direction(
    contour: np.ndarray, end: str, n: int | None = None, tol: float = 1.0, min_points: int = 5
) -> np.ndarray:
    """Termination direction of a contour at one end (thesis section 2.7.2, theta_sd).

    Parameters
    ----------
    contour : ndarray (N, 2)
        Contour ordered top to bottom.
    end : {"top", "bottom"}
        Which end.
    n : int, optional
        Number of pixels from the end used for the fit; default half the contour (2.7.2).
    tol : float
        Iteration stops when the TLS rms residual is below this (pixels).
    min_points : int
        The window is not shrunk below this many pixels.

    Returns
    -------
    ndarray (2,)
        Unit tangent oriented along the contour's own direction (from beginning to end, i.e.
        downwards), as v_12 in the thesis.

    Notes
    -----
    "Iteratively applying total least squares to half of all pixels from its ending ... the
    iteration stops when the total least square error is smaller than the specified threshold":
    the window starts at ``n`` pixels and is halved while the rms residual is above ``tol``.
    """
    m = contour.shape[0]
    k = max(min(m, n if n is not None else max(m // 2, 2)), 2)
    while True:
        pts = contour[:k] if end == "top" else contour[m - k :]
        _, t, rms = tls_direction(pts)
        if rms <= tol or k // 2 < min_points:
            break
        k //= 2
    v12 = contour[-1] - contour[0]
    if np.dot(t, v12) < 0:
        t = -t
    return t


def end_directions(contours: list[np.ndarray], end: str, n: int | None = None, tol: float = 1.0,
                   min_points: int = 5) -> np.ndarray:
    """:func:`end_direction` of many contours, (K, 2): the same window rule (start at ``n`` or half
    the contour, halve while the TLS rms residual is above ``tol``), every round of window halvings
    for all contours at once.

    Notes
    -----
    The window's centre and scatter matrix are per-window sums over the concatenated points
    (``np.add.reduceat``) and the eigen-decompositions one batched ``numpy.linalg.eigh`` call per
    round. The scatter matrix sums in another order than :func:`tls_direction`'s ``d.T @ d``, so a
    direction can differ from :func:`end_direction`'s in the last bit (at most 2.2e-16 over 25,232
    fits on 40 forest frames, every window the same); one call per window cost most of the
    grouping's end fits.
    """
    K = len(contours)
    out = np.empty((K, 2))
    if K == 0:
        return out
    m = np.array([c.shape[0] for c in contours], np.int64)
    k = np.maximum(np.minimum(m, n if n is not None else np.maximum(m // 2, 2)), 2)
    allp = np.concatenate(contours).astype(np.float64, copy=False)
    first = np.cumsum(m) - m  # each contour's first point in allp
    single = m < 2  # tls_direction of a single point: (0, 1), rms 0
    out[single] = (0.0, 1.0)
    todo = np.flatnonzero(~single)
    while todo.size:
        kk = k[todo]  # window sizes, 2 <= kk <= m
        ws = first[todo] if end == "top" else first[todo] + m[todo] - kk  # window starts
        off = np.cumsum(kk) - kk
        g = np.repeat(np.arange(todo.size), kk)
        P = allp[np.arange(int(kk.sum())) + np.repeat(ws - off, kk)]  # the windows' points, one after another
        d = P - (np.add.reduceat(P, off, axis=0) / kk[:, None])[g]  # pts - mean, per window
        cxx = np.add.reduceat(d[:, 0] * d[:, 0], off)
        cxy = np.add.reduceat(d[:, 0] * d[:, 1], off)
        cyy = np.add.reduceat(d[:, 1] * d[:, 1], off)
        w, vec = np.linalg.eigh(np.stack([np.stack([cxx, cxy], 1), np.stack([cxy, cyy], 1)], 1))  # d^T d
        t = vec[:, :, 1].copy()  # principal direction, oriented downwards as tls_direction
        flip = (t[:, 1] < 0) | ((t[:, 1] == 0) & (t[:, 0] < 0))
        t[flip] = -t[flip]
        rms = np.sqrt(np.maximum(w[:, 0], 0.0) / kk)
        out[todo] = t
        todo = todo[~((rms <= tol) | (kk // 2 < min_points))]
        k[todo] //= 2
    v12 = allp[first + m - 1] - allp[first]  # contour[-1] - contour[0]
    neg = out[:, 0] * v12[:, 0] + out[:, 1] * v12[:, 1] < 0
    out[neg] = -out[neg]
    return out


def contour_length(contour: np.ndarray) -> float:
    """Distance between the end points (the thesis's L_s, L_d, l1, l2), pixels."""
    return float(np.hypot(*(contour[-1] - contour[0])))


def interpolate_gap(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Pixels strictly between points p and q on the straight segment (one per pixel step)."""
    n = int(np.ceil(np.max(np.abs(q - p))))
    if n <= 1:
        return np.empty((0, 2))
    t = np.arange(1, n)[:, None] / n
    return np.round(p + t * (q - p))


def row_table(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of a contour (sorted) and the mean u of its pixels in each."""
    vr, inv = np.unique(c[:, 1], return_inverse=True)
    ur = np.bincount(inv, weights=c[:, 0]) / np.bincount(inv)
    return vr, ur


_ROW_KEY = 4096  # rows per contour in the keys of row_tables (more than any working image's height)


def row_tables(contours: list[np.ndarray]):
    """:func:`landmarks._linking.row_table` of many contours in one pass, or None if a contour has a
    row that is not an integer in [0, _ROW_KEY) (then the callers work contour by contour).

    Returns
    -------
    (keys, ur) : ndarray (G,) int64, ndarray (G,)
        Sorted keys k _ROW_KEY + v of every distinct row v of every contour k, and the mean u of
        the contour's pixels in that row (the same per-row sums, in the same pixel order, as
        ``row_table``: np.bincount adds each group's weights in input order).
    """
    counts = np.array([c.shape[0] for c in contours], np.int64)
    allc = np.concatenate(contours)
    v = allc[:, 1]
    if v.size == 0 or not (np.all(v == np.round(v)) and v.min() >= 0 and v.max() < _ROW_KEY):
        return None
    key = np.repeat(np.arange(len(contours), dtype=np.int64), counts) * _ROW_KEY + v.astype(np.int64)
    keys, inv = np.unique(key, return_inverse=True)
    return keys, np.bincount(inv, weights=allc[:, 0]) / np.bincount(inv)


def sample_rows(contour: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Column u of the contour at the given rows (linear interpolation, constant extrapolation)."""
    vr, ur = row_table(contour)  # mean u per distinct row: increasing abscissae for np.interp
    return np.interp(rows, vr, ur)
