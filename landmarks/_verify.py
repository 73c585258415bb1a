"""Verification of chosen trunks by their regional attributes, weighed by a learned linear model.

NOT IN THE THESIS as a learned step (on by default; ``VerifyParams(enabled=False)`` is the thesis).
Section 2.7.5.2 verifies a potential trunk by the regional attributes of the region between its sides
(its colour against a fixed threshold and fraction). On real photographs a single threshold on one
attribute separates little: leaves, stones and shadows in the ground pass it as often as trunks do.
This step measures a few regional attributes of each chosen trunk (its size and place in the image,
its colour distance, intensity, greenness and texture inside against the bands beside it and the
region below its base, its colour against the ground beside its foot, the straightness and evenness of
its sides) and weighs them with a logistic
model fitted on annotated detections (``benchmarks/train_verifier.py``); a trunk whose probability
of being a trunk lies below a threshold is dropped.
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
    "lab_side_foot",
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
    threshold: float = 0.2  # probability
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
       beyond each side; below = the base's interior over max(6, width / 2) rows under the base.
    3. Means over them of the colour distance map, the intensity, the excess green 2g - r - b of the
       chromaticities, the saturation (max - min of RGB), the fraction of interior edge pixels
       (texture), the interior's intensity spread; the coefficient of variation of the row widths and
       the spread of the axis about its straight fit, over the width. A missing region (outside the
       image) gives 0 for the differences that need it. The pixels of every region of every pair are
       gathered once and averaged per region (``np.bincount``).
    4. The CIELAB distance between the interior's mean colour and the ground's beside the foot
       (:func:`_foot_contrast`): soil of the bark's own brown, where the colour model rates both alike,
       gives a small one.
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
        for g, (r, lo, hi) in enumerate(((rows, ul + 1, ur), (rows, ul - 2 - band, ul - 2), (rows, ur + 3, ur + 3 + band),
                                         (brows, bl + 1, br))):
            seg_rows.append(r)
            seg_lo.append(lo)
            seg_hi.append(hi)
            seg_g.append(np.full(len(r), 3 * k + min(g, 1) + (g == 3)))  # 0 in, 1 outside (both bands), 2 below
        geom.append((top_v, base_v, w, rows, ul, ur))
    rr, cc, gg = _pixels(np.concatenate(seg_rows), np.concatenate(seg_lo), np.concatenate(seg_hi),
                         np.concatenate(seg_g), W)
    flat = rr * W + cc  # 1-D takes are cheaper than 2-D fancy indexing
    c = np.take(np.asarray(image, np.float32).reshape(-1, 3), flat, axis=0)
    tot = c.sum(axis=1, dtype=np.float64) + 1e-3
    it = np.take(intensity.ravel(), flat).astype(np.float64)
    vals = (np.take(cdm.ravel(), flat), it, (2.0 * c[:, 1] - c[:, 0] - c[:, 2]) / tot,
            c.max(axis=1) - c.min(axis=1), np.take(edges.ravel(), flat))
    G = 3 * n
    cnt = np.bincount(gg, minlength=G).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.stack([np.bincount(gg, v, minlength=G) / cnt for v in vals], axis=1).reshape(n, 3, 5)
        var = np.bincount(gg, it * it, minlength=G).reshape(n, 3)[:, 0] / cnt.reshape(n, 3)[:, 0] - means[:, 0, 1] ** 2
    int_std = np.sqrt(np.maximum(np.nan_to_num(var, nan=0.0), 0.0))
    for k, (p, (top_v, base_v, w, rows, ul, ur)) in enumerate(zip(pairs, geom)):
        length = max(base_v - top_v, 1.0)
        a_in, a_out, a_below = means[k]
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
             a_in[1], a_in[1] - a_out[1], a_below[1] - a_in[1], int_std[k] if cnt[3 * k] else 0.0,
             a_in[2], a_out[2], a_in[3], a_out[3],
             a_in[4], float(np.std(widths) / max(np.mean(widths), 1.0)), axis_dev]
        out[k, :len(f)] = np.nan_to_num(np.asarray(f, float), nan=0.0)
    out[:, -1] = _foot_contrast(pairs, image, geom)
    return out


def _lab_mean(image, rows, lo, hi):
    """Mean CIELAB colour of the pixels [lo, hi) of the given rows (clipped to the image); None if empty."""
    import cv2

    H, W = image.shape[:2]
    keep = (rows >= 0) & (rows < H)
    rr, cc, _ = _pixels(rows[keep], lo[keep], hi[keep], np.zeros(int(keep.sum()), int), W)
    if len(rr) == 0:
        return None
    px = np.ascontiguousarray(np.asarray(image, np.float32)[rr, cc].reshape(-1, 1, 3))
    return cv2.cvtColor(px, cv2.COLOR_RGB2LAB).reshape(-1, 3).mean(axis=0)


def _foot_contrast(pairs, image, geom) -> np.ndarray:
    """Colour distance (CIELAB, L* a* b* units) between each trunk's interior and the ground beside its foot.

    The interior is that of :func:`trunk_features` (its rows between top and base, between the sides); the
    ground beside the foot is the two strips one width wide, two pixels beyond each side, from one width
    above the base to ``max(6, width)`` rows below it (the sides below the base prolonged straight down).
    The distance is between the mean colours, the two strips' means averaged; 0 when a region lies outside
    the image. Soil of the bark's own brown gives a small distance, a trunk standing on it a larger one
    where light, moisture or grass set the ground apart.
    """
    out = np.zeros(len(pairs))
    for k, (p, (top_v, base_v, w, rows, ul, ur)) in enumerate(zip(pairs, geom)):
        inner = _lab_mean(image, rows, ul + 1, ur)
        if inner is None:
            continue
        nb = int(max(6, round(w)))
        sr = np.arange(int(round(base_v - w)), int(round(base_v)) + 2 + nb)
        sl, srr = _sides_at(p, np.clip(sr, top_v, base_v).astype(float))
        side = [m for m in (_lab_mean(image, sr, sl - 2 - w, sl - 2), _lab_mean(image, sr, srr + 3, srr + 3 + w))
                if m is not None]
        if side:
            out[k] = float(np.linalg.norm(np.mean(side, axis=0) - inner))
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
