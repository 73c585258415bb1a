"""Verification of chosen trunks by their regional attributes, weighed by a learned linear model.

NOT IN THE THESIS as a learned step (on by default; ``VerifyParams(enabled=False)`` is the thesis).
Section 2.7.5.2 verifies a potential trunk by the regional attributes of the region between its sides
(its colour against a fixed threshold and fraction). On real photographs a single threshold on one
attribute separates little: leaves, stones and shadows in the ground pass it as often as trunks do.
This step measures a few regional attributes of each chosen trunk (its size and place in the image,
its colour distance, intensity, greenness and texture inside against the bands beside it and the
regions below its base and above its top, the orientation of its texture (bark furrows run along the
trunk), the straightness and evenness of its sides, and its place among the other chosen trunks of
the image: a narrow pair beside a wider trunk or one sitting on a trunk's top is often a second
detection of it) and weighs them with a logistic model fitted on annotated detections
(``benchmarks/train_verifier.py``); a trunk whose probability of being a trunk lies below a threshold
is dropped. The detector verifies each of its levels (``landmarks._pyramid``) before merging them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ["FEATURES", "VerifyParams", "VerifierModel", "trunk_features", "verify_trunks"]

FEATURES = (
    "width", "length", "base_v", "top_v", "log_aspect", "strength", "border",
    "cdm_in", "cdm_out_minus_in", "cdm_below_minus_in",
    "int_in", "int_in_minus_out", "int_below_minus_in", "int_std_in",
    "exg_in", "exg_out", "sat_in", "sat_out",
    "edges_in", "width_cv", "axis_dev",
    "vfrac_in", "vfrac_out", "vfrac_in_minus_out", "grad_in", "grad_in_minus_out",
    "cdm_above_minus_in", "int_above_minus_in", "vfrac_above", "exg_above",
    "beside_wider", "lower_near", "stacked_on", "strength_rel", "width_rel", "near_dist",
)
_DATA = Path(__file__).resolve().parent / "data"


@dataclass(frozen=True)
class VerifyParams:
    """Parameters of the learned verification of chosen trunks (not in the thesis).

    Attributes
    ----------
    enabled : bool
        Drop chosen trunks whose probability (the model's) lies below ``threshold`` (False: the
        thesis, every chosen trunk kept).
    model : str
        The model: a file name in ``landmarks/data`` or a path to a JSON file of the format
        ``trunkslam-verifier/1`` (docs/formats.md).
    threshold : float
        Probability below which a trunk is dropped (dimensionless, in [0, 1]).
    methods : tuple of str
        Methods the verification applies to (not the Asmar baseline).
    """

    enabled: bool = True
    model: str = "verifier_vine_sim.json"
    threshold: float = 0.25  # probability
    methods: tuple = ("edgeflow", "gabor")

    def __post_init__(self) -> None:
        if not (0.0 <= float(self.threshold) <= 1.0):
            raise ValueError(f"VerifyParams.threshold: expected a probability in [0, 1], got {self.threshold!r}")
        if not isinstance(self.model, str) or not self.model:
            raise TypeError(f"VerifyParams.model: expected a file name or path, got {self.model!r}")


@dataclass(frozen=True)
class VerifierModel:
    """A logistic model over :data:`FEATURES`: p = 1 / (1 + exp(-(b + w . (f - mean) / scale)))."""

    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    intercept: float
    provenance: str = ""

    def probability(self, feats: np.ndarray) -> np.ndarray:
        """Probability of being a trunk for each row of an (n, len(FEATURES)) array."""
        z = self.intercept + ((np.asarray(feats, float) - self.mean) / self.scale) @ self.coef
        return 1.0 / (1.0 + np.exp(-z))

    def to_dict(self) -> dict:
        return {"format": "trunkslam-verifier/1", "features": list(FEATURES), "mean": self.mean.tolist(),
                "scale": self.scale.tolist(), "coef": self.coef.tolist(), "intercept": float(self.intercept),
                "provenance": self.provenance}

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, name_or_path) -> "VerifierModel":
        """Read a model from ``landmarks/data/NAME`` or a path; ValueError naming what is wrong."""
        return _load(str(name_or_path))


@lru_cache(maxsize=8)
def _load(name: str) -> VerifierModel:
    path = Path(name)
    if not path.is_file():
        path = _DATA / name
    if not path.is_file():
        raise ValueError(f"VerifyParams.model: {name!r} is neither a file nor a model in {_DATA}")
    d = json.loads(path.read_text())
    if d.get("format") != "trunkslam-verifier/1":
        raise ValueError(f"{path}: expected format 'trunkslam-verifier/1', got {d.get('format')!r}")
    if list(d.get("features", [])) != list(FEATURES):
        raise ValueError(f"{path}: features {d.get('features')} differ from this version's {list(FEATURES)}; "
                         "retrain with benchmarks/train_verifier.py")
    arr = [np.asarray(d[k], dtype=np.float64) for k in ("mean", "scale", "coef")]
    if any(a.shape != (len(FEATURES),) for a in arr) or np.any(arr[1] <= 0):
        raise ValueError(f"{path}: mean, scale and coef must have {len(FEATURES)} entries, scale > 0")
    return VerifierModel(arr[0], arr[1], arr[2], float(d["intercept"]), str(d.get("provenance", "")))


def _sides_at(pair, rows: np.ndarray):
    """Left and right side columns of a pair at the given rows (interpolated along v)."""
    out = []
    for c in (pair.left, pair.right):
        c = np.asarray(c, float)
        o = np.argsort(c[:, 1], kind="stable")
        out.append(np.interp(rows, c[o, 1], c[o, 0]))
    return out


def _pixels(rows, lo, hi, group, W):
    """Row, column and group indices of the pixels [lo, hi) of each row, clipped to the image."""
    lo = np.clip(np.round(lo).astype(int), 0, W)
    hi = np.clip(np.round(hi).astype(int), 0, W)
    keep = hi > lo
    rows, lo, hi, group = rows[keep], lo[keep], hi[keep], group[keep]
    n = hi - lo
    start = np.repeat(lo - np.concatenate([[0], np.cumsum(n)[:-1]]), n)
    return np.repeat(rows, n), start + np.arange(int(n.sum())), np.repeat(group, n)


def _context(geo: np.ndarray) -> np.ndarray:
    """Place of each chosen trunk among the others of the same image (columns of :data:`FEATURES`'s last six).

    ``geo`` holds one row (top_v, base_v, width, length, base_u, strength) per trunk. Trunk j is
    beside i when their rows overlap over more than 0.3 of i's length; "beside_wider": such a j wider
    than i with axes less than half the summed widths plus the larger width apart; "lower_near": such
    a j within half the summed widths plus two larger widths whose base is more than 0.1 of i's length
    below i's; "stacked_on": i's base lies between two lengths of j above j's top and a quarter of j's
    length below it, axes less than the larger width apart, j's base below i's; the strength and width
    over the image's largest; "near_dist": the smallest axis distance to a trunk beside, over the larger
    width (at most 10).
    """
    top, base, w, length, u, s = geo.T
    n = len(geo)
    other = ~np.eye(n, dtype=bool)
    du = np.abs(u[:, None] - u[None, :])
    mw = np.maximum(w[:, None], w[None, :])
    half = 0.5 * (w[:, None] + w[None, :])
    beside = other & ((np.minimum(base[:, None], base[None, :]) - np.maximum(top[:, None], top[None, :]))
                      > 0.3 * length[:, None])
    wider = beside & (du < half + mw) & (w[None, :] > w[:, None])
    lower = beside & (du < half + 2.0 * mw) & (base[None, :] > base[:, None] + 0.1 * length[:, None])
    stacked = (other & (base[:, None] <= top[None, :] + 0.25 * length[None, :])
               & (base[:, None] >= top[None, :] - 2.0 * length[None, :]) & (du < mw) & (base[None, :] > base[:, None]))
    near = np.where(beside, du / mw, 10.0).min(axis=1, initial=10.0)
    return np.column_stack([wider.any(axis=1), lower.any(axis=1), stacked.any(axis=1), s / max(s.max(), 1e-9),
                            w / max(w.max(), 1e-9), np.minimum(near, 10.0)]).astype(np.float64)


def trunk_features(pairs, image: np.ndarray, cdm: np.ndarray, intensity: np.ndarray,
                   edges: np.ndarray) -> np.ndarray:
    """Regional attributes of chosen trunks (one row per pair, the columns of :data:`FEATURES`).

    Parameters
    ----------
    pairs : list of SymmetricPair
        Chosen trunks at the working resolution.
    image : ndarray (H, W, 3) float32
        RGB in [0, 1] at the working resolution.
    cdm, intensity : ndarray (H, W) float32
        Colour distance map and intensity (part 1), in [0, 1].
    edges : ndarray (H, W) bool
        The method's edge map.

    Returns
    -------
    ndarray (n, len(FEATURES)) float64

    Notes
    -----
    1. Size and place: width and length (top to base) over the image width and height, base and top
       rows over the height, log(length / width), the symmetry strength, whether a side is the border.
    2. Up to 48 rows spread between top and base; interior = columns strictly between the sides
       (one pixel in from each); outside = bands of half the width (at least 3 px) starting two pixels
       beyond each side; below = the base's interior over max(6, width / 2) rows under the base;
       above = the top's interior over max(6, min(length / 2, 3 widths)) rows over the top (where a
       trunk goes on into the crown and a clod or a stone ends).
    3. Means over them of the colour distance map, the intensity, the excess green 2g - r - b of the
       chromaticities, the saturation (max - min of RGB), the fraction of interior edge pixels
       (texture), the interior's intensity spread; the coefficient of variation of the row widths and
       the spread of the axis about its straight fit, over the width. A missing region (outside the
       image) gives 0 for the differences that need it. The pixels of every region of every pair are
       gathered once and averaged per region (``np.bincount``).
    4. Texture orientation: with central differences gx, gy of the grey level (0.299 R + 0.587 G +
       0.114 B) at each gathered pixel, the fraction of gradient energy across the rows,
       sum gx^2 / sum (gx^2 + gy^2) (bark furrows and a trunk's sides are vertical; grass, clods and
       leaves are not), inside, in the bands beside and above, and the mean gradient magnitude inside
       against beside.
    5. Context among the chosen trunks of the same image (:func:`_context`): a wider trunk beside,
       a trunk beside with a lower base, a trunk this one sits on, the strength and width relative to
       the image's largest, the distance to the nearest trunk beside.
    """
    H, W = cdm.shape
    n = len(pairs)
    out = np.zeros((n, len(FEATURES)))
    if n == 0:
        return out
    seg_rows, seg_lo, seg_hi, seg_g = [], [], [], []
    geom = []
    for k, p in enumerate(pairs):
        top_v, base_v = float(p.top[1]), float(p.base[1])
        w = max(float(p.width), 1.0)
        rows = np.unique(np.clip(np.round(np.linspace(top_v, base_v, 48)).astype(int), 0, H - 1))
        ul, ur = _sides_at(p, rows.astype(float))
        band = np.maximum(3.0, 0.5 * (ur - ul))
        nb = int(max(6, round(w / 2)))
        brows = np.arange(int(round(base_v)) + 2, int(round(base_v)) + 2 + nb)
        brows = brows[brows < H]
        bl, br = _sides_at(p, np.full(len(brows), base_v))
        na = int(max(6, round(min(0.5 * (base_v - top_v), 3.0 * w))))
        arows = np.arange(int(round(top_v)) - 1 - na, int(round(top_v)) - 1)
        arows = arows[arows >= 0]
        al, ar = _sides_at(p, np.full(len(arows), top_v))
        for g, (r, lo, hi) in enumerate(((rows, ul + 1, ur), (rows, ul - 2 - band, ul - 2), (rows, ur + 3, ur + 3 + band),
                                         (brows, bl + 1, br), (arows, al + 1, ar))):
            seg_rows.append(r)
            seg_lo.append(lo)
            seg_hi.append(hi)
            seg_g.append(np.full(len(r), 4 * k + (0, 1, 1, 2, 3)[g]))  # 0 in, 1 outside (both bands), 2 below, 3 above
        geom.append((top_v, base_v, w, rows, ul, ur))
    rr, cc, gg = _pixels(np.concatenate(seg_rows), np.concatenate(seg_lo), np.concatenate(seg_hi),
                         np.concatenate(seg_g), W)
    flat = rr * W + cc  # 1-D takes are cheaper than 2-D fancy indexing
    rgb = np.asarray(image, np.float32).reshape(-1, 3)
    c = np.take(rgb, flat, axis=0)
    tot = c.sum(axis=1, dtype=np.float64) + 1e-3
    it = np.take(intensity.ravel(), flat).astype(np.float64)
    lum = np.array([0.299, 0.587, 0.114], np.float32)
    right, left = (cc + 1 < W).astype(int), (cc > 0).astype(int)  # central differences, one-sided at the border
    down, up = (rr + 1 < H).astype(int), (rr > 0).astype(int)
    gx = (np.take(rgb, flat + right, axis=0) - np.take(rgb, flat - left, axis=0)) @ lum
    gy = (np.take(rgb, flat + W * down, axis=0) - np.take(rgb, flat - W * up, axis=0)) @ lum
    gx2 = (gx.astype(np.float64) / np.maximum(right + left, 1)) ** 2
    gy2 = (gy.astype(np.float64) / np.maximum(down + up, 1)) ** 2
    vals = (np.take(cdm.ravel(), flat), it, (2.0 * c[:, 1] - c[:, 0] - c[:, 2]) / tot,
            c.max(axis=1) - c.min(axis=1), np.take(edges.ravel(), flat), np.sqrt(gx2 + gy2))
    G = 4 * n
    cnt = np.bincount(gg, minlength=G).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.stack([np.bincount(gg, v, minlength=G) / cnt for v in vals], axis=1).reshape(n, 4, len(vals))
        var = np.bincount(gg, it * it, minlength=G).reshape(n, 4)[:, 0] / cnt.reshape(n, 4)[:, 0] - means[:, 0, 1] ** 2
        sx = np.bincount(gg, gx2, minlength=G)
        vfrac = (sx / (sx + np.bincount(gg, gy2, minlength=G) + 1e-12)).reshape(n, 4)
    has = cnt.reshape(n, 4) > 0
    int_std = np.sqrt(np.maximum(np.nan_to_num(var, nan=0.0), 0.0))
    ctx = _context(np.array([(g[0], g[1], g[2], max(g[1] - g[0], 1.0), float(p.base[0]), float(p.strength))
                             for p, g in zip(pairs, geom)]))
    for k, (p, (top_v, base_v, w, rows, ul, ur)) in enumerate(zip(pairs, geom)):
        length = max(base_v - top_v, 1.0)
        a_in, a_out, a_below, a_above = means[k]
        widths = ur - ul
        axis = 0.5 * (ul + ur)
        axis_dev = 0.0
        if len(rows) >= 3:
            x = rows - rows.mean()
            slope = float(x @ (axis - axis.mean()) / (x @ x))
            axis_dev = float(np.std(axis - axis.mean() - slope * x)) / w
        f = [w / W, length / H, base_v / H, top_v / H, np.log(length / w), float(p.strength),
             float(getattr(p, "border", 0) != 0),
             a_in[0], a_out[0] - a_in[0], a_below[0] - a_in[0],
             a_in[1], a_in[1] - a_out[1], a_below[1] - a_in[1], int_std[k] if has[k, 0] else 0.0,
             a_in[2], a_out[2], a_in[3], a_out[3],
             a_in[4], float(np.std(widths) / max(np.mean(widths), 1.0)), axis_dev,
             vfrac[k, 0], vfrac[k, 1], vfrac[k, 0] - vfrac[k, 1] if has[k, 1] else 0.0,
             a_in[5], a_in[5] - a_out[5] if has[k, 1] else 0.0,
             a_above[0] - a_in[0] if has[k, 3] else 0.0, a_above[1] - a_in[1] if has[k, 3] else 0.0,
             vfrac[k, 3] if has[k, 3] else 0.0, a_above[2] if has[k, 3] else 0.0]
        out[k] = np.nan_to_num(np.concatenate([np.asarray(f, float), ctx[k]]), nan=0.0)
    return out


def verify_trunks(pairs, image, cdm, intensity, edges, params: VerifyParams | None = None):
    """Keep the chosen trunks whose learned probability of being a trunk reaches the threshold.

    Parameters
    ----------
    pairs : list of SymmetricPair
    image, cdm, intensity, edges
        As in :func:`trunk_features`.
    params : VerifyParams, optional

    Returns
    -------
    (list of SymmetricPair, ndarray)
        The kept pairs (order kept) and the probability of every input pair.

    Notes
    -----
    1. Features of every pair (:func:`trunk_features`); 2. probability by the logistic model of
    ``params.model``; 3. pairs at or above ``params.threshold`` are kept.
    """
    p = params or VerifyParams()
    if not pairs:
        return [], np.zeros(0)
    model = VerifierModel.load(p.model)
    prob = model.probability(trunk_features(pairs, image, cdm, intensity, edges))
    return [q for q, pr in zip(pairs, prob) if pr >= p.threshold], prob
