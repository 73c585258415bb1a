"""Tree colour model (thesis section 2.2.1) and colour distance map (section 2.2.2, Eq. 2.7-2.8).

A Gaussian mixture in RGB (0-255 scale), saved as a small JSON file (fitted by
:func:`landmarks._color_fit.fit_color_model`). The colour distance map is the minimum Mahalanobis
distance of each pixel's colour to the components, cleaned by 3x3 opening and closing, diffused
(Perona-Malik) and normalised to [0, 1] (low = tree-coloured).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from ._diffusion import DiffusionParams, anisotropic_diffusion
from ._validate import check_image

__all__ = [
    "ColorModel",
    "CDMParams",
    "mahalanobis_min",
    "log_density",
    "background_wins",
    "color_distance_map",
    "MODEL_FORMAT",
]

MODEL_FORMAT = "trunkslam-color-model/1"
_DEFAULT_MODEL = "default_color_model.json"


@dataclass(frozen=True, eq=False)
class ColorModel:
    """A Gaussian mixture of tree colours in RGB on a 0-255 scale (thesis section 2.2.1).

    Attributes
    ----------
    weights : numpy.ndarray
        ``(K,)`` mixing weights alpha_j (sum to 1).
    means : numpy.ndarray
        ``(K, 3)`` component means mu_j, RGB 0-255.
    covariances : numpy.ndarray
        ``(K, 3, 3)`` symmetric positive definite covariances Sigma_j, (0-255 units)^2.
    provenance : dict
        Where the model came from (free-form, saved with the model).
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    provenance: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        w = np.asarray(self.weights, dtype=np.float64)
        m = np.asarray(self.means, dtype=np.float64)
        c = np.asarray(self.covariances, dtype=np.float64)
        if w.ndim != 1 or w.size < 1:
            raise ValueError(f"weights must have shape (K,) with K >= 1; got shape {w.shape}.")
        k = w.size
        if m.shape != (k, 3):
            raise ValueError(f"means must have shape ({k}, 3) (RGB per component); got {m.shape}.")
        if c.shape != (k, 3, 3):
            raise ValueError(f"covariances must have shape ({k}, 3, 3); got {c.shape}.")
        if not (np.isfinite(w).all() and np.isfinite(m).all() and np.isfinite(c).all()):
            raise ValueError("colour model contains NaN or infinite values.")
        if (w < 0).any() or abs(w.sum() - 1.0) > 1e-6:
            raise ValueError(f"weights must be >= 0 and sum to 1; got {w.tolist()} (sum {w.sum():.6g}).")
        if not np.allclose(c, np.transpose(c, (0, 2, 1)), atol=1e-6 * max(1.0, np.abs(c).max())):
            raise ValueError("covariances must be symmetric.")
        if (np.linalg.eigvalsh(c).min(axis=1) <= 0).any():
            raise ValueError("covariances must be positive definite.")
        if not isinstance(self.provenance, dict):
            raise TypeError(f"provenance must be a dict; got {type(self.provenance).__name__}.")
        for name, arr in (("weights", w), ("means", m), ("covariances", c)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_components(self) -> int:
        """Number of mixture components K."""
        return int(self.weights.size)

    def to_dict(self) -> dict:
        """JSON-serialisable dict (``format`` = :data:`MODEL_FORMAT`)."""
        return {
            "format": MODEL_FORMAT,
            "color_space": "RGB",
            "scale": "0-255",
            "n_components": self.n_components,
            "weights": self.weights.tolist(),
            "means": self.means.tolist(),
            "covariances": self.covariances.tolist(),
            "provenance": self.provenance,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "ColorModel":
        """Build a model from :meth:`to_dict` output; raises ValueError on other formats."""
        if not isinstance(d, dict) or d.get("format") != MODEL_FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise ValueError(f"not a colour model: expected format {MODEL_FORMAT!r}, got {got!r}.")
        return cls(np.array(d["weights"]), np.array(d["means"]), np.array(d["covariances"]),
                   dict(d.get("provenance", {})))

    def save(self, path) -> Path:
        """Write the model as JSON to ``path`` and return the path."""
        p = Path(path)
        p.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return p

    @classmethod
    def load(cls, path) -> "ColorModel":
        """Read a model written by :meth:`save`."""
        p = Path(path)
        if not p.is_file():
            raise ValueError(f"colour model file {str(p)!r} does not exist.")
        try:
            d = json.loads(p.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"colour model file {str(p)!r} is not valid JSON: {e}") from None
        return cls.from_dict(d)

    @classmethod
    def default(cls) -> "ColorModel":
        """The model shipped with the package (``landmarks/data/default_color_model.json``).

        Read once per process and shared (the model is immutable: frozen, read-only arrays).
        """
        return _default_model()

    @classmethod
    def for_scene(cls, scene) -> "ColorModel":
        """The tree colour model of a scene: the packaged model fitted on that environment's bark
        (``landmarks/data/scene_color_<name>.json``) if there is one, else :meth:`default`.

        Parameters
        ----------
        scene : str, dict, object with ``name``, or None
            A scene name, or a scene as in ``run.json`` (``sim.read_run(...).scene``, a dict with
            ``"name"``) or a ``scenes.SceneSpec``. None gives the default model.

        Notes
        -----
        The thesis fits its GMM (2.2.1) to bark samples of the environment it works in. Packaged:
        ``lowcontrast`` (reddish bark on moss of the same luminance, which the shipped model, fitted
        on grey-brown bark, rates as background). The choice is by the scene's name: a user spec
        that reuses a built-in name gets that scene's model; pass ``color_model=`` to choose
        another one.
        """
        if scene is None:
            return cls.default()
        name = scene if isinstance(scene, str) else (scene.get("name") if isinstance(scene, dict)
                                                     else getattr(scene, "name", None))
        if not isinstance(name, str) or not name.replace("_", "").replace("-", "").isalnum():
            return cls.default()
        return _scene_model(name) or cls.default()


@lru_cache(maxsize=16)
def _scene_model(name: str) -> "ColorModel | None":
    f = resources.files("landmarks").joinpath("data", f"scene_color_{name}.json")
    if not f.is_file():
        return None
    return ColorModel.from_dict(json.loads(f.read_text()))


@lru_cache(maxsize=1)
def _default_model() -> ColorModel:
    text = resources.files("landmarks").joinpath("data", _DEFAULT_MODEL).read_text()
    return ColorModel.from_dict(json.loads(text))


def mahalanobis_min(rgb255: np.ndarray, model: ColorModel, squared: bool = False) -> np.ndarray:
    """Minimum over components of the Mahalanobis distance of each colour (Eq. 2.7-2.8).

    Parameters
    ----------
    rgb255 : numpy.ndarray
        ``(..., 3)`` colours on the 0-255 scale.
    model : ColorModel
        The tree colour model.
    squared : bool
        Return (c - mu)^T Sigma^-1 (c - mu) as written in Eq. 2.8 (True) or its square root, the
        Mahalanobis distance in standard deviations (False, default; see :class:`CDMParams`).

    Returns
    -------
    numpy.ndarray
        ``(...)`` float32 distances.

    Notes
    -----
    With Sigma_j = L_j L_j^T (Cholesky), CD_j = |L_j^-1 (c - mu_j)|^2, and
    CDM = min_j CD_j (Eq. 2.7). Per component one affine colour transform and one weighted channel
    sum (``cv2.transform``), float32.
    """
    if not isinstance(model, ColorModel):
        raise TypeError(f"model must be a ColorModel; got {type(model).__name__}.")
    c = np.asarray(rgb255, dtype=np.float32)
    if c.shape[-1] != 3:
        raise ValueError(f"rgb255 must have a last axis of 3 (RGB); got shape {c.shape}.")
    flat = np.ascontiguousarray(c.reshape(-1, 1, 3))  # an (N, 1) 3-channel image for cv2.transform
    best = None
    ones = np.ones((1, 3), np.float32)
    for mu, cov in zip(model.means, model.covariances):
        linv = np.linalg.inv(np.linalg.cholesky(cov))  # Sigma^-1 = L^-T L^-1
        aff = np.hstack([linv, -(linv @ mu)[:, None]]).astype(np.float32)  # y = L^-1 c - L^-1 mu
        y = cv2.transform(flat, aff)  # L^-1 (c - mu), per pixel (SIMD, no BLAS call)
        d = cv2.transform(cv2.multiply(y, y), ones)  # Eq. 2.8: |L^-1 (c - mu)|^2
        best = d if best is None else cv2.min(best, d)  # Eq. 2.7: closest cluster
    best = best.reshape(-1)
    if not squared:
        best = cv2.sqrt(best).reshape(-1)
    return best.reshape(c.shape[:-1])


def log_density(rgb255: np.ndarray, model: ColorModel) -> np.ndarray:
    """Log of the mixture density p(c) = sum_j w_j N(c; mu_j, Sigma_j) of each colour.

    Parameters
    ----------
    rgb255 : numpy.ndarray
        ``(..., 3)`` colours on the 0-255 scale.
    model : ColorModel

    Returns
    -------
    numpy.ndarray
        ``(...)`` float32 log densities (RGB 0-255 units).

    Notes
    -----
    log p(c) = logsumexp_j [log w_j - sum_k log L_j,kk - 1.5 log(2 pi) - 0.5 |L_j^-1 (c - mu_j)|^2]
    with Sigma_j = L_j L_j^T; the squared distances by one affine transform per component as in
    :func:`mahalanobis_min`. Used to compare a tree model with a background model (a likelihood
    ratio, which the minimum Mahalanobis distance of Eq. 2.7 alone cannot express: a background
    colour close to one broad tree component is "tree-coloured" however much closer it is to the
    background).
    """
    if not isinstance(model, ColorModel):
        raise TypeError(f"model must be a ColorModel; got {type(model).__name__}.")
    c = np.asarray(rgb255, dtype=np.float32)
    if c.shape[-1] != 3:
        raise ValueError(f"rgb255 must have a last axis of 3 (RGB); got shape {c.shape}.")
    flat = np.ascontiguousarray(c.reshape(-1, 1, 3))
    ones = np.ones((1, 3), np.float32)
    terms = []
    for w, mu, cov in zip(model.weights, model.means, model.covariances):
        L = np.linalg.cholesky(cov)
        linv = np.linalg.inv(L)
        aff = np.hstack([linv, -(linv @ mu)[:, None]]).astype(np.float32)
        y = cv2.transform(flat, aff)
        d2 = cv2.transform(cv2.multiply(y, y), ones).reshape(-1)  # |L^-1 (c - mu)|^2
        k = np.log(max(float(w), 1e-300)) - float(np.log(np.diag(L)).sum()) - 1.5 * np.log(2 * np.pi)
        terms.append(np.float32(k) - np.float32(0.5) * d2)
    t = np.stack(terms)
    m = t.max(axis=0)
    out = m + np.log(np.exp(t - m).sum(axis=0))  # log sum_j exp(t_j), stable
    return out.astype(np.float32).reshape(c.shape[:-1])


def background_wins(rgb: np.ndarray, tree: ColorModel, background: ColorModel, margin: float = 0.0,
                    scale: int = 2) -> np.ndarray:
    """Pixels whose colour is more likely under the background model than under the tree model.

    Parameters
    ----------
    rgb : numpy.ndarray
        ``(H, W, 3)`` float RGB in [0, 1] (validated by the caller).
    tree, background : ColorModel
        Mixtures of tree and of background (sky, ground, foliage) colours.
    margin : float
        The background wins where log p_bg - log p_tree > margin (nats).
    scale : int
        The ratio is computed on the image shrunk by this factor (area average) and enlarged back
        (nearest), for speed; 1 = full resolution.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool.

    Notes
    -----
    1. 5x5 median of the image (as the training pixels, section 2.2.1), shrunk by ``scale``.
    2. r = log p_bg(c) - log p_tree(c) per pixel (:func:`log_density`); True where r > margin.
    """
    H, W = rgb.shape[:2]
    u8 = np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)
    u8 = cv2.medianBlur(u8, 5)
    small = u8 if scale <= 1 else cv2.resize(u8, (max(W // scale, 1), max(H // scale, 1)), interpolation=cv2.INTER_AREA)
    f = small.astype(np.float32)
    r = log_density(f, background) - log_density(f, tree)  # log likelihood ratio
    win = (r > margin).astype(np.uint8)
    if scale > 1:
        win = cv2.resize(win, (W, H), interpolation=cv2.INTER_NEAREST)
    return win.astype(bool)


@dataclass(frozen=True)
class CDMParams:
    """Parameters of the colour distance map (thesis section 2.2.2).

    Attributes
    ----------
    squared : bool
        Use Eq. 2.8 literally (squared distance) instead of the Mahalanobis distance itself. Default
        False: the text calls CD "the Mahalanobis distance" and the square root keeps a usable dynamic
        range before normalisation (squared distances of sky pixels reach 10^4).
    clip : float
        Distances are clipped at this value before normalisation (standard deviations; 6.0).
    normalization : str
        ``"fixed"`` (default): CDM = min(d, clip) / clip, the same scale for every image, so that the
        thresholds of section 2.7.5.2 (e.g. 0.4) mean the same colour distance everywhere (0.4 * 6 =
        2.4 sigma, inside which ~88 % of a 3-D Gaussian lies). ``"minmax"``: (d - min) / (max - min)
        per image, the literal "normalised to [0, 1]".
    morph_size : int
        Side of the square structuring element of the opening then closing (px). Thesis: 3. 0 = off.
    diffusion : DiffusionParams
        Perona-Malik diffusion applied after the morphology [56].
    """

    squared: bool = False
    clip: float = 6.0
    normalization: str = "fixed"
    morph_size: int = 3
    diffusion: DiffusionParams = DiffusionParams()

    def __post_init__(self):
        if not self.clip > 0:
            raise ValueError(f"clip must be > 0; got {self.clip!r}.")
        if self.normalization not in ("fixed", "minmax"):
            raise ValueError(f"normalization must be 'fixed' or 'minmax'; got {self.normalization!r}.")
        if self.morph_size < 0:
            raise ValueError(f"morph_size must be >= 0; got {self.morph_size!r}.")
        if not isinstance(self.diffusion, DiffusionParams):
            raise TypeError("diffusion must be a DiffusionParams.")


def color_distance_map(image: np.ndarray, model: ColorModel | None = None,
                       params: CDMParams = CDMParams()) -> np.ndarray:
    """Colour distance map of an RGB image: low values are tree-coloured (section 2.2.2).

    Parameters
    ----------
    image : numpy.ndarray
        ``(H, W, 3)`` RGB, uint8 or float in [0, 1].
    model : ColorModel, optional
        Tree colour model; ``None`` uses :meth:`ColorModel.default`.
    params : CDMParams
        Distance, normalisation, morphology and diffusion parameters.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32 in [0, 1].

    Notes
    -----
    1. CD_j(c) = (c - mu_j)^T Sigma_j^-1 (c - mu_j), CDM = min_j CD_j (Eq. 2.7-2.8), square root
       unless ``params.squared``.
    2. Clip at ``params.clip`` and scale to [0, 1] (see :class:`CDMParams` for why).
    3. 3x3 opening then 3x3 closing (grey-level morphology, OpenCV) against isolated noise pixels.
    4. Perona-Malik diffusion [56].
    5. Normalise to [0, 1] again (diffusion keeps the range; "minmax" re-stretches).

    References
    ----------
    Thesis section 2.2.2, Eq. 2.7-2.8.
    """
    if not isinstance(params, CDMParams):
        raise TypeError(f"params must be a CDMParams; got {type(params).__name__}.")
    return _cdm_checked(check_image(image), ColorModel.default() if model is None else model, params)


def _cdm_checked(rgb: np.ndarray, model: ColorModel, params: CDMParams) -> np.ndarray:
    """:func:`color_distance_map` of an image already validated by ``check_image``."""
    d = mahalanobis_min(rgb * np.float32(255.0), model, squared=params.squared)
    np.minimum(d, np.float32(params.clip), out=d)
    if params.normalization == "fixed":
        d *= np.float32(1.0 / params.clip)
    else:
        d = _minmax(d)
    if params.morph_size > 0:
        se = np.ones((params.morph_size, params.morph_size), np.uint8)
        d = cv2.morphologyEx(d, cv2.MORPH_OPEN, se)  # suppresses bright details < 3x3
        d = cv2.morphologyEx(d, cv2.MORPH_CLOSE, se)  # suppresses dark details < 3x3
    d = anisotropic_diffusion(d, params.diffusion)
    if params.normalization == "minmax":
        d = _minmax(d)
    return np.clip(d, 0.0, 1.0, out=d)


def _minmax(x: np.ndarray) -> np.ndarray:
    lo, hi = float(x.min()), float(x.max())
    if hi - lo < 1e-12:
        return np.zeros_like(x, dtype=np.float32)
    return ((x - lo) * np.float32(1.0 / (hi - lo))).astype(np.float32, copy=False)
