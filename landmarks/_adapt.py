"""A tree colour model adapted to an image from its own confident trunks (not in the thesis).

Section 2.2.1 fits the tree GMM to bark samples of the environment the detector works in. Without such
samples, the detector's own confident trunks of a first pass give them: the pixels between the sides of
every chosen trunk whose verification probability is high are fitted by one Gaussian, which is added to
the packaged model as one more component; the colour stages and the grouping then run again with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ._color import ColorModel
from ._verify import _pixels, _sides_at

__all__ = ["AdaptParams", "adapt_color_model"]


@dataclass(frozen=True)
class AdaptParams:
    """Parameters of the colour model adapted to an image (not in the thesis).

    Attributes
    ----------
    enabled : bool
        Run the detector twice: the second pass uses the tree colour model with one component fitted
        to the interior of the first pass's confident trunks (False: one pass, the packaged model).
    min_probability : float
        Verification probability at or above which a first-pass trunk gives its pixels
        (dimensionless, in [0, 1]).
    min_pixels : int
        Fewer bark pixels than this leave the model as it is (count).
    std_floor : float
        Lower bound of the new component's standard deviation along each axis (0-255 grey levels).
    inflate : float
        Factor on the new component's covariance (dimensionless, >= 1): the confident trunks are a
        sample of the image's bark, not all of it.
    share : float
        Mixing weight given to the new component (the packaged weights are scaled by 1 - share).
    """

    enabled: bool = False
    min_probability: float = 0.6  # probability
    min_pixels: int = 200  # pixels
    std_floor: float = 6.0  # grey levels (0-255)
    inflate: float = 1.0  # dimensionless
    share: float = 0.3  # mixing weight
    mode: str = "add"
    ground: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= float(self.min_probability) <= 1.0:
            raise ValueError(f"AdaptParams.min_probability: expected a probability in [0, 1], got "
                             f"{self.min_probability!r}")
        if not (isinstance(self.min_pixels, (int, np.integer)) and self.min_pixels >= 10):
            raise ValueError(f"AdaptParams.min_pixels: expected an integer >= 10, got {self.min_pixels!r}")
        if not (np.isfinite(self.std_floor) and self.std_floor > 0):
            raise ValueError(f"AdaptParams.std_floor: expected a finite number > 0 (grey levels), got "
                             f"{self.std_floor!r}")
        if not (np.isfinite(self.inflate) and self.inflate >= 1):
            raise ValueError(f"AdaptParams.inflate: expected a finite number >= 1, got {self.inflate!r}")
        if not 0.0 < float(self.share) < 1.0:
            raise ValueError(f"AdaptParams.share: expected a weight strictly between 0 and 1, got {self.share!r}")


def _gauss(x: np.ndarray, params) -> tuple:
    mu = x.mean(axis=0)
    cov = np.cov(x, rowvar=False) * params.inflate
    ev, vec = np.linalg.eigh(0.5 * (cov + cov.T))
    return mu, (vec * np.maximum(ev, params.std_floor ** 2)) @ vec.T


def ground_pixels(pairs, image: np.ndarray) -> np.ndarray:
    """RGB (0-255) beside and below each pair: bands of one width beside its lower half, two pixels
    out from its sides, and the rows under its base (one width tall, three widths wide), 5x5 median."""
    H, W = image.shape[:2]
    u8 = cv2.medianBlur(np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8), 5)
    R, L, Hh = [], [], []
    for p in pairs:
        w = max(float(p.width), 3.0)
        top, base = float(p.top[1]), float(p.base[1])
        rows = np.arange(max(int(0.5 * (top + base)), 0), min(int(base), H - 1) + 1)
        if rows.size:
            ul, ur = _sides_at(p, rows.astype(float))
            R += [rows, rows]
            L += [ul - 2 - w, ur + 3]
            Hh += [ul - 2, ur + 3 + w]
        brows = np.arange(int(base) + 2, min(int(base) + 2 + int(max(w, 6)), H))
        if brows.size:
            c = float(p.base[0])
            R.append(brows)
            L.append(np.full(brows.size, c - 1.5 * w))
            Hh.append(np.full(brows.size, c + 1.5 * w))
    if not R:
        return np.zeros((0, 3))
    rows = np.concatenate(R)
    rr, cc, _ = _pixels(rows, np.concatenate(L), np.concatenate(Hh), np.zeros(len(rows), int), W)
    return u8[rr, cc].astype(np.float64)


def bark_pixels(pairs, image: np.ndarray) -> np.ndarray:
    """RGB (0-255) of the pixels strictly between the sides of each pair, 5x5 median filtered.

    Parameters
    ----------
    pairs : list of SymmetricPair
        Trunks at the resolution of ``image``.
    image : ndarray (H, W, 3) float32
        RGB in [0, 1].

    Returns
    -------
    ndarray (N, 3) float64
    """
    H, W = image.shape[:2]
    u8 = cv2.medianBlur(np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8), 5)  # as in 2.2.1
    rows_all, lo_all, hi_all = [], [], []
    for p in pairs:
        rows = np.arange(max(int(np.ceil(p.top[1])), 0), min(int(np.floor(p.base[1])), H - 1) + 1)
        if rows.size == 0:
            continue
        ul, ur = _sides_at(p, rows.astype(float))
        rows_all.append(rows)
        lo_all.append(ul + 1)
        hi_all.append(ur)
    if not rows_all:
        return np.zeros((0, 3))
    rows = np.concatenate(rows_all)
    rr, cc, _ = _pixels(rows, np.concatenate(lo_all), np.concatenate(hi_all), np.zeros(len(rows), int), W)
    return u8[rr, cc].astype(np.float64)


def adapt_color_model(pairs, probability, image: np.ndarray, model: ColorModel,
                      params: AdaptParams = AdaptParams()) -> ColorModel:
    """The tree colour model with one component fitted to an image's confident trunks.

    Parameters
    ----------
    pairs : list of SymmetricPair
        The first pass's chosen trunks, at the resolution of ``image``.
    probability : ndarray (n,)
        Their verification probabilities (``landmarks._verify.verify_trunks``).
    image : ndarray (H, W, 3) float32
        RGB in [0, 1].
    model : ColorModel
        The model the first pass used.
    params : AdaptParams

    Returns
    -------
    ColorModel
        ``model`` itself when too few bark pixels were found, else ``model`` with one more component.

    Notes
    -----
    1. The trunks with probability >= ``params.min_probability``; their interior pixels, 5x5 median
       filtered (:func:`bark_pixels`).
    2. Mean and covariance of those pixels; the covariance times ``params.inflate``, its eigenvalues
       raised to at least ``params.std_floor`` squared.
    3. Appended to ``model`` with weight ``params.share`` (the colour distance map of Eq. 2.7 takes the
       nearest component, so the packaged components keep rating what they rated before).
    """
    prob = np.asarray(probability, dtype=np.float64).reshape(-1)
    if prob.size != len(pairs):
        raise ValueError(f"probability: expected one value per pair ({len(pairs)}), got {prob.size}")
    conf = [q for q, pr in zip(pairs, prob) if pr >= params.min_probability]
    x = bark_pixels(conf, image)
    if x.shape[0] < params.min_pixels:
        return model, None
    mu, cov = _gauss(x, params)
    prov = {"adapted": f"one component from {x.shape[0]} pixels of {len(conf)} confident trunks"}
    if params.mode == "keep":
        tree = model
    elif params.mode == "replace":
        tree = ColorModel(np.ones(1), mu[None], cov[None], prov)
    else:
        w = np.append(np.asarray(model.weights) * (1.0 - params.share), params.share)
        tree = ColorModel(w / w.sum(), np.vstack([model.means, mu]), np.concatenate([model.covariances, cov[None]]),
                          prov)
    bg = None
    if params.ground:
        g = ground_pixels(conf, image)
        if g.shape[0] >= params.min_pixels:
            gm, gc = _gauss(g, params)
            bg = ColorModel(np.ones(1), gm[None], gc[None], {"adapted": "ground beside and below"})
    return tree, bg
