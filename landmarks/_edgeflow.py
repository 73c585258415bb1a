"""The Modified Edge Flow (thesis section 2.4.2, built on Ma and Manjunath's Edge Flow, section 2.4.1).

Edge probabilities from difference-of-offset-Gaussian (DooG) prediction errors of the colour distance
map and the intensity image, combined by a weighted sum (Eq. 2.18-2.22); the flow direction (Eq. 2.23)
and the flow vector (Eq. 2.24) from the fused Gabor edge energies; propagation until nothing changes
(section 2.4.1.3), vectorised over all pixels; vertical boundaries where horizontal flows meet from
opposite sides; thinned to a binary edge map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ._thinning import thin
from ._validate import check_map

__all__ = [
    "EdgeFlowParams",
    "direction_offsets",
    "flow_field",
    "propagate_flow",
    "propagate_rows",
    "flow_boundaries",
    "modified_edge_flow",
    "edge_flow_probabilities",
    "edge_flow_from_probabilities",
]


@dataclass(frozen=True)
class EdgeFlowParams:
    """Parameters of the Modified Edge Flow (sections 2.4.1-2.4.2; the thesis gives no numbers).

    Attributes
    ----------
    sigma : float
        Scale of the Gaussian smoothing I_sigma of Eq. 2.18-2.19 (px). Default 1.0.
    offset : float
        Prediction distance d of Eq. 2.18 (px). Ma and Manjunath take d proportional to sigma; we
        use d = 4 sigma = 4 px: far enough to look across a blurred edge, short enough not to look
        across a thin (>= 6 px) trunk to the background on its other side.
    weight_cdm : float
        Weight w(colour) of the colour distance map in the weighted sum of probabilities
        (Eq. 2.22, section 2.4.2 step 2.1); the intensity image gets 1 - weight_cdm. Default 0.5:
        the thesis gives no preference.
    propagation : str
        ``"rows"`` (default) or ``"2d"``. ``"2d"`` runs the propagation of section 2.4.1.3 literally on
        the full flow vectors, one vectorised iteration per step, until nothing changes (about 20
        iterations and 100-200 ms on a 640x480 frame here). ``"rows"`` applies the same rule to the
        horizontal component F_x only, the one the Modified Edge Flow uses (it detects vertical
        boundaries only, section 2.4.2 change 4): along a row a flow moves while its neighbour flows
        the same way, so every run of same-sign F_x collapses onto its end (the right end of a run
        flowing right, the left end of a run flowing left); that stable state is computed in closed
        form with run sums (a few ms), within the detector's time budget.
    max_iterations : int
        Safety cap on the ``"2d"`` propagation iterations (count); propagation stops earlier when
        nothing changes (section 2.4.1.3 step 5). Default 200.
    max_gap : int
        Opposite horizontal flows meet across at most this many zero-flow pixels (px). Default 1.
    min_strength : float
        A boundary is kept if |F_x| on its two sides (the energy that flowed into it) sums to at least
        ``max(min_strength, min_strength_ratio * q)``, q being the 99th percentile of that sum over all
        meetings of the image (energy units; the fused energy of two [0, 1] maps). Default 0.05.
    min_strength_ratio : float
        Relative part of that threshold (dimensionless). Default 0.15: on textured test scenes true
        sides collect ~5x the energy of the 90th percentile of texture meetings, so 0.15 of the top
        removes most texture boundaries and keeps the sides. Not in the thesis, whose grouping (2.7)
        copes with dense edges; set 0 to keep every meeting.
    """

    sigma: float = 1.0
    offset: float = 4.0
    weight_cdm: float = 0.5
    propagation: str = "rows"
    max_iterations: int = 200
    max_gap: int = 1
    min_strength: float = 0.05
    min_strength_ratio: float = 0.15

    def __post_init__(self):
        if not self.sigma > 0 or not self.offset >= 1:
            raise ValueError(f"need sigma > 0 and offset >= 1 px; got {self.sigma}, {self.offset}.")
        if not (0.0 <= self.weight_cdm <= 1.0):
            raise ValueError(f"weight_cdm must be in [0, 1]; got {self.weight_cdm}.")
        if self.propagation not in ("rows", "2d"):
            raise ValueError(f"propagation must be 'rows' or '2d'; got {self.propagation!r}.")
        if self.max_iterations < 0 or self.max_gap < 0 or self.min_strength < 0 or self.min_strength_ratio < 0:
            raise ValueError("max_iterations, max_gap and min_strength must be >= 0.")


def direction_offsets(n_orientations: int, offset: float) -> list[tuple[int, int]]:
    """Integer pixel offsets (du, dv) at distance ~``offset`` for the 2K directions theta_i = i pi / K.

    Directions are angles in image coordinates (u right, v down): theta = 0 points to +u.
    """
    out = []
    for i in range(2 * n_orientations):
        t = i * math.pi / n_orientations
        out.append((int(round(offset * math.cos(t))), int(round(offset * math.sin(t)))))
    return out


def flow_field(probabilities: np.ndarray, energies: np.ndarray, rows: tuple[int, int] | None = None) -> np.ndarray:
    """Edge flow vector F(s) from probabilities (Eq. 2.23) and energies (Eq. 2.24).

    Parameters
    ----------
    probabilities : numpy.ndarray
        ``(2K, H, W)`` P(s, theta_i), theta_i = i pi / K.
    energies : numpy.ndarray
        ``(K, H, W)`` non-negative edge energies E(s, theta_n), n < K; E(s, theta + pi) = E(s, theta).
    rows : (int, int), optional
        Compute only rows r0 .. r1 - 1 (the field is per pixel: the same values as those rows of
        the whole field).

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` (or ``(r1 - r0, W)``) complex64: real part = u component, imaginary part = v
        component (v down).

    Notes
    -----
    Theta(s) = argmax_i sum_{k=0}^{K-1} P(s, theta_{i+k}) (Eq. 2.23: the half circle
    [theta_i, theta_i + pi) with the largest probability), then
    F(s) = sum_{k=0}^{K-1} E(s, theta_{i+k}) exp(j theta_{i+k}) (Eq. 2.24).
    """
    k2 = probabilities.shape[0]
    k = k2 // 2
    if energies.shape[0] != k or probabilities.shape[1:] != energies.shape[1:]:
        raise ValueError(f"need probabilities (2K, H, W) and energies (K, H, W); got "
                         f"{probabilities.shape} and {energies.shape}.")
    p = np.ascontiguousarray(probabilities, dtype=np.float32)
    e = np.ascontiguousarray(energies, dtype=np.float32)
    if rows is not None:  # row blocks of each orientation's (contiguous) map: views, no copies
        r0, r1 = rows
        p = [p[n][r0:r1] for n in range(k2)]
        e = [e[n][r0:r1] for n in range(k)]
    # Eq. 2.23: S_i = sum_{k<K} P(theta_{i+k}); with P(theta + pi) = 1 - P(theta):
    # S_{i+1} = S_i - P_i + P_{i+K} = S_i + 1 - 2 P_i and S_{i+K} = K - S_i, so only S_0..S_{K-1}
    # are needed; the best start is i or i + K, whichever of S_i and K - S_i is larger.
    # Eq. 2.24 candidates for starts i < K: C_0 = sum_n E_n e^{j theta_n},
    # C_{i+1} = C_i - E_i e^{j theta_i} + E_i e^{j (theta_i + pi)} = C_i - 2 E_i e^{j theta_i};
    # a start i + K gives -C_i (E periodic in pi). Real and imaginary parts in float32, with
    # OpenCV's fused element-wise operations (one pass each) and masked copies for the running best.
    cos = np.cos(np.pi * np.arange(k) / k)
    sin = np.sin(np.pi * np.arange(k) / k)
    half = float(k) / 2.0
    s_cur = p[0].copy()
    for n in range(1, k):
        cv2.add(s_cur, p[n], dst=s_cur)
    cx = e[0] * np.float32(cos[0])
    cy = e[0] * np.float32(sin[0])
    for n in range(1, k):
        cv2.scaleAdd(e[n], float(cos[n]), cx, dst=cx)
        cv2.scaleAdd(e[n], float(sin[n]), cy, dst=cy)
    s_best = s_cur.copy()
    best_val = cv2.absdiff(s_cur, np.full_like(s_cur, half))  # |S_i - K/2| = max(S_i, K - S_i) - K/2
    fx, fy = cx.copy(), cy.copy()
    halfmap = np.full_like(s_cur, half)
    for i in range(1, k):
        s_cur += np.float32(1.0)
        cv2.scaleAdd(p[i - 1], -2.0, s_cur, dst=s_cur)
        cv2.scaleAdd(e[i - 1], -2.0 * float(cos[i - 1]), cx, dst=cx)
        cv2.scaleAdd(e[i - 1], -2.0 * float(sin[i - 1]), cy, dst=cy)
        val = cv2.absdiff(s_cur, halfmap)
        upd = cv2.compare(val, best_val, cv2.CMP_GT)  # strict: ties keep the lower start, like argmax
        cv2.max(best_val, val, dst=best_val)
        cv2.copyTo(s_cur, upd, s_best)
        cv2.copyTo(cx, upd, fx)
        cv2.copyTo(cy, upd, fy)
    flip = cv2.compare(s_best, halfmap, cv2.CMP_LT)  # the complementary start i + K wins: -C_i
    zero = np.zeros_like(fx)
    cv2.subtract(zero, fx, dst=fx, mask=flip)
    cv2.subtract(zero, fy, dst=fy, mask=flip)
    out = np.empty(fx.shape, np.complex64)
    out.real = fx
    out.imag = fy
    return out


_T8 = math.tan(math.pi / 8)


def propagate_flow(flow: np.ndarray, max_iterations: int = 200) -> tuple[np.ndarray, int]:
    """Propagate the edge flow until nothing changes (section 2.4.1.3), vectorised.

    Parameters
    ----------
    flow : numpy.ndarray
        ``(H, W)`` complex flow field (u + j v components).
    max_iterations : int
        Safety cap.

    Returns
    -------
    (numpy.ndarray, int)
        Stable ``(H, W)`` complex64 field and the number of iterations run (``max_iterations`` + 1
        would never be returned; equal to ``max_iterations`` means the cap was hit).

    Notes
    -----
    Per iteration, for all pixels s with F_n(s) != 0 at once:

    1. s' = the 8-neighbour in the direction of F_n(s) (angle quantised to 45 degrees).
    2. If F_n(s') . F_n(s) > 0 (the neighbour flows the same way, angle < 90 degrees) the flow moves:
       F_{n+1}(s') += F_n(s); else it stays: F_{n+1}(s) += F_n(s). Pixels outside the image count as
       non-agreeing neighbours.
    3. Stop when no flow moved.

    The accumulation is a ``numpy.bincount`` over destination indices.
    """
    h, w = flow.shape
    fx = np.ascontiguousarray(flow.real, dtype=np.float64).ravel()
    fy = np.ascontiguousarray(flow.imag, dtype=np.float64).ravel()
    n = h * w
    it = 0
    while it < max_iterations:
        src = np.flatnonzero((fx != 0) | (fy != 0))
        if src.size == 0:
            break
        x, y = fx[src], fy[src]
        ax, ay = np.abs(x), np.abs(y)
        du = np.where(ax > _T8 * ay, np.sign(x), 0).astype(np.int64)  # quantised direction
        dv = np.where(ay > _T8 * ax, np.sign(y), 0).astype(np.int64)
        vs, us = np.divmod(src, w)
        ut, vt = us + du, vs + dv
        inside = (ut >= 0) & (ut < w) & (vt >= 0) & (vt < h)
        tgt = np.where(inside, vt * w + ut, src)
        agree = inside & ((fx[tgt] * x + fy[tgt] * y) > 0)  # F_n(s') . F_n(s) > 0
        if not agree.any():
            break
        dest = np.where(agree, tgt, src)
        fx = np.bincount(dest, weights=x, minlength=n)
        fy = np.bincount(dest, weights=y, minlength=n)
        it += 1
    out = (fx + 1j * fy).astype(np.complex64).reshape(h, w)
    return out, it


def propagate_rows(flow: np.ndarray) -> np.ndarray:
    """Stable state of the propagation rule of section 2.4.1.3 applied to F_x along each row.

    Parameters
    ----------
    flow : numpy.ndarray
        ``(H, W)`` complex flow field; only its real (u) part is used.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` complex64 field whose real part is the stable F_x (imaginary part 0).

    Notes
    -----
    In one dimension F_n(s') . F_n(s) > 0 means "same sign". A flow moves to its neighbour while the
    neighbour flows the same way, so a maximal run of positive F_x ends up summed at its right end and
    a run of negative F_x at its left end; zeros never move. Computed in closed form: run labels from
    sign changes, run sums with ``numpy.add.reduceat``.
    """
    fx = np.ascontiguousarray(flow.real, dtype=np.float32)
    h, w = fx.shape
    sg = np.sign(fx).astype(np.int8)
    start = np.ones((h, w), bool)
    start[:, 1:] = sg[:, 1:] != sg[:, :-1]  # a run starts at each sign change and each row start
    starts = np.flatnonzero(start)
    flat = fx.ravel()
    sums = np.add.reduceat(flat.astype(np.float64), starts)  # sum of each run
    rs = sg.ravel()[starts]
    ends = np.empty_like(starts)
    ends[:-1] = starts[1:] - 1
    ends[-1] = flat.size - 1
    out = np.zeros(flat.size, np.float32)
    pos, neg = rs > 0, rs < 0
    out[ends[pos]] = sums[pos]  # positive runs collapse to their right end
    out[starts[neg]] = sums[neg]  # negative runs to their left end
    return out.reshape(h, w).astype(np.complex64)


def flow_boundaries(flow: np.ndarray, max_gap: int = 1, min_strength: float = 0.0,
                    min_strength_ratio: float = 0.0) -> np.ndarray:
    """Vertical boundaries where horizontal flows meet from opposite sides (sections 2.4.1.3, 2.4.2).

    Parameters
    ----------
    flow : numpy.ndarray
        ``(H, W)`` complex stable flow field.
    max_gap : int
        Zero-flow pixels allowed between the two opposite flows (px).
    min_strength, min_strength_ratio : float
        A meeting is kept if |F_x(left)| + |F_x(right)| >= max(min_strength, min_strength_ratio * q),
        q = 99th percentile of that sum over all meetings (see :class:`EdgeFlowParams`).

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool; each boundary is marked at the pixel of the two with the larger |F_x|.

    Notes
    -----
    The x component changes from positive (flowing right) to negative (flowing left) within a row:
    F_x(u) > 0 and F_x(u + g + 1) < 0 with F_x = 0 in between (g <= max_gap). Horizontal boundaries
    are not detected (section 2.4.2, change 4).
    """
    fx = np.ascontiguousarray(flow.real, dtype=np.float32)
    return _mark_boundaries(fx.shape, [boundary_candidates(fx, max_gap)], min_strength, min_strength_ratio)


def boundary_candidates(fx: np.ndarray, max_gap: int = 1, row_offset: int = 0):
    """The meetings of :func:`flow_boundaries` in a block of rows of F_x (each row on its own):
    rows (plus ``row_offset``), columns of the marked pixel and strengths |F_x(left)| + |F_x(right)|."""
    h, w = fx.shape
    pos = fx > 0
    zero_run = np.ones((h, w), bool)  # pixels between u and u + g + 1 all zero so far
    cand_v, cand_u, cand_s = [], [], []
    for g in range(max_gap + 1):
        span = g + 1
        if span >= w:
            break
        left = fx[:, :w - span]
        right = fx[:, span:]
        cond = pos[:, :w - span] & (right < 0) & zero_run[:, :w - span]
        vv, uu = np.nonzero(cond)
        lv, rv = left[vv, uu], right[vv, uu]
        cand_v.append(vv + row_offset)
        cand_u.append(np.where(-rv > lv, uu + span, uu))
        cand_s.append(lv - rv)  # |F_x(left)| + |F_x(right)|
        if g < max_gap:  # extend the zero run: pixel u + span must be zero for larger gaps
            zr = np.zeros((h, w), bool)
            zr[:, :w - span] = zero_run[:, :w - span] & (right == 0)
            zero_run = zr
    if not cand_v:
        return None
    return np.concatenate(cand_v), np.concatenate(cand_u), np.concatenate(cand_s)


def _mark_boundaries(shape, parts, min_strength: float, min_strength_ratio: float) -> np.ndarray:
    """The boundary map from the meetings of all row blocks (:func:`boundary_candidates`): the
    strength threshold uses the 99th percentile over all of them, so it does not depend on the blocks."""
    out = np.zeros(shape, bool)
    parts = [q for q in parts if q is not None]
    if not parts:
        return out
    vv, uu, st = (np.concatenate([q[i] for q in parts]) for i in range(3))
    if st.size == 0:
        return out
    thr = min_strength
    if min_strength_ratio > 0:
        thr = max(thr, min_strength_ratio * float(np.quantile(st, 0.99)))
    keep = st >= thr
    out[vv[keep], uu[keep]] = True
    return out


def modified_edge_flow(intensity: np.ndarray, cdm: np.ndarray, energies: np.ndarray,
                       params: EdgeFlowParams = EdgeFlowParams(), return_all: bool = False):
    """Quasi-vertical edges by the Modified Edge Flow (section 2.4.2).

    Parameters
    ----------
    intensity, cdm : numpy.ndarray
        ``(H, W)`` diffused, normalised intensity image and colour distance map.
    energies : numpy.ndarray
        ``(K, H, W)`` fused Gabor edge energies after hysteresis (section 2.3.2), orientation
        theta_n = n pi / K (n = 0 responds to vertical edges).
    params : EdgeFlowParams
    return_all : bool
        Also return the intermediate maps.

    Returns
    -------
    numpy.ndarray or dict
        ``(H, W)`` bool thinned edge map, or a dict with ``edges``, ``probability`` ((2K, H, W)
        combined P), ``probability_intensity``, ``probability_cdm`` (P(s, 0) of each map),
        ``flow`` (initial F), ``flow_stable`` and ``iterations``.

    Notes
    -----
    1. Inputs: intensity, CDM, edge energies at K orientations (section 2.4.2 step 1).
    2.1 P(s, theta) of each map from DooG prediction errors, weighted sum (Eq. 2.18-2.22).
    2.2 Flow direction Theta(s) (Eq. 2.23) and vector F(s) from the Gabor energies (Eq. 2.24,
        change 1 of section 2.4.2: Gabor representations instead of Gaussian-derivative energies).
    3. Propagate until stable (section 2.4.1.3; ``params.propagation`` chooses the literal 2-D
       iteration or the closed-form stable state of F_x along rows) and mark where F_x turns from
       + to - along a row, keeping meetings whose summed |F_x| reaches ``min_strength``.
    4. Thin (Zhang-Suen) to a binary edge map.

    References
    ----------
    Thesis sections 2.4.1-2.4.2, Eq. 2.15-2.24; W.Y. Ma and B.S. Manjunath, "EdgeFlow: a technique
    for boundary detection and image segmentation", IEEE TIP 9(8), 2000 (thesis refs. [54, 55]).
    """
    if not isinstance(params, EdgeFlowParams):
        raise TypeError(f"params must be an EdgeFlowParams; got {type(params).__name__}.")
    i = check_map(intensity, "intensity")
    c = check_map(cdm, "cdm", shape=i.shape)
    e = np.asarray(energies, dtype=np.float32)
    if e.ndim != 3 or e.shape[1:] != i.shape:
        raise ValueError(f"energies must have shape (K, {i.shape[0]}, {i.shape[1]}); got {e.shape}.")
    pr = edge_flow_probabilities(i, c, e.shape[0], params)
    out = edge_flow_from_probabilities(pr["probability"], e, params)
    if not return_all:
        return out["edges"]
    out.update(pr)
    return out


def edge_flow_probabilities(intensity: np.ndarray, cdm: np.ndarray, n_orientations: int = 4,
                            params: EdgeFlowParams = EdgeFlowParams()) -> dict:
    """Step 2.1 of the Modified Edge Flow: P(s, theta) of both maps and their weighted sum.

    Returns
    -------
    dict
        ``probability`` ((2K, H, W) combined, Eq. 2.22), ``probability_intensity`` and
        ``probability_cdm`` (P(s, 0) of each map, (H, W), for Figure 2.13).

    Notes
    -----
    The two maps' terms are computed by :func:`edge_flow_probability_terms` one after the other
    (the intensity term first, the colour term added to it), so that they can run at different
    times of a pipeline with the same result.
    """
    part = edge_flow_probability_terms(intensity, None, n_orientations, params)
    return edge_flow_probability_terms(cdm, part, n_orientations, params)


def edge_flow_probability_terms(image_map: np.ndarray, part: dict | None, n_orientations: int = 4,
                                params: EdgeFlowParams = EdgeFlowParams()) -> dict:
    """One map's term of Eq. 2.22 (Eq. 2.18-2.20 on the smoothed map).

    ``part`` None: ``image_map`` is the intensity, and the result holds w_I P_I(s, theta) for
    theta < pi (not yet a probability: call again with the colour distance map). ``part`` the
    result of that first call: ``image_map`` is the colour distance map, its term w_C P_C is added
    and P(theta + pi) = 1 - P(theta) completes the dict of :func:`edge_flow_probabilities`.
    """
    k = n_orientations
    offs = direction_offsets(k, params.offset)
    r = max(max(abs(du), abs(dv)) for du, dv in offs)
    eps = np.float32(1e-9)
    h, w = image_map.shape
    first = part is None
    wa = (1.0 - params.weight_cdm) if first else params.weight_cdm
    prob = np.empty((2 * k, h, w), np.float32) if first else part["probability"]
    mp = image_map
    sm = cv2.GaussianBlur(mp, (0, 0), params.sigma, borderType=cv2.BORDER_REPLICATE)  # I_sigma
    pad = cv2.copyMakeBorder(sm, r, r, r, r, cv2.BORDER_REPLICATE)
    p0 = None
    for i in range(k):
        (du1, dv1), (du2, dv2) = offs[i], offs[i + k]
        e1 = cv2.absdiff(pad[r + dv1:r + dv1 + h, r + du1:r + du1 + w], sm)  # Eq. 2.18, theta
        e2 = cv2.absdiff(pad[r + dv2:r + dv2 + h, r + du2:r + du2 + w], sm)  # theta + pi
        tot = cv2.add(e1, e2)
        tot += eps
        pa = cv2.divide(e1 + np.float32(0.5) * eps, tot)  # Eq. 2.20 (1/2 where both vanish)
        if i == 0:
            p0 = pa.copy()
        if first:
            prob[i] = pa
            prob[i] *= np.float32(wa)
        else:
            cv2.scaleAdd(pa, float(wa), prob[i], dst=prob[i])  # Eq. 2.22: P = sum_a w(a) P_a
    if first:
        return {"probability": prob, "probability_intensity": p0}
    prob[k:] = np.float32(1.0) - prob[:k]  # P(theta + pi) = 1 - P(theta) for each map and the sum
    return {"probability": prob, "probability_intensity": part["probability_intensity"], "probability_cdm": p0}


def edge_flow_from_probabilities(probability: np.ndarray, energies: np.ndarray,
                                 params: EdgeFlowParams = EdgeFlowParams()) -> dict:
    """Steps 2.2-4 of the Modified Edge Flow from combined probabilities and fused energies.

    Returns
    -------
    dict
        ``edges`` ((H, W) bool, thinned), ``flow`` (initial F, Eq. 2.24), ``flow_stable`` and
        ``iterations``.
    """
    if params.propagation == "2d":
        f0 = flow_field(probability, energies)  # Eq. 2.23-2.24
        fs, its = propagate_flow(f0, params.max_iterations)
        edges = thin(flow_boundaries(fs, params.max_gap, params.min_strength, params.min_strength_ratio))
        return {"edges": edges, "flow": f0, "flow_stable": fs, "iterations": its}
    return edge_flow_join([edge_flow_part(probability, energies, params, (0, probability.shape[1]))], params)


def edge_flow_part(probability: np.ndarray, energies: np.ndarray, params: EdgeFlowParams,
                   rows: tuple[int, int]) -> tuple:
    """Steps 2.2-3 of :func:`edge_flow_from_probabilities` (``propagation="rows"``) for the rows
    r0 .. r1 - 1: every step works row by row, so blocks of rows can be computed on different
    threads and put together by :func:`edge_flow_join` with the same result as the whole image."""
    if params.propagation != "rows":
        raise ValueError(f"edge_flow_part: needs propagation='rows', got {params.propagation!r}")
    f0 = flow_field(probability, energies, rows=rows)  # Eq. 2.23-2.24
    fs = propagate_rows(f0)
    cand = boundary_candidates(np.ascontiguousarray(fs.real, dtype=np.float32), params.max_gap, row_offset=rows[0])
    return rows, f0, fs, cand


def edge_flow_join(parts: list, params: EdgeFlowParams) -> dict:
    """The result of :func:`edge_flow_from_probabilities` from the :func:`edge_flow_part` of
    consecutive row blocks covering the image (in order): flows stacked, boundaries thresholded over
    all blocks, thinned."""
    f0 = np.concatenate([q[1] for q in parts]) if len(parts) > 1 else parts[0][1]
    fs = np.concatenate([q[2] for q in parts]) if len(parts) > 1 else parts[0][2]
    b = _mark_boundaries(f0.shape, [q[3] for q in parts], params.min_strength, params.min_strength_ratio)
    return {"edges": thin(b), "flow": f0, "flow_stable": fs, "iterations": 1}
