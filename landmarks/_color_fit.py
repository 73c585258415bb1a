"""Fitting the tree colour model (thesis section 2.2.1).

A Gaussian mixture in RGB (0-255 scale) fitted by EM with k-means initialisation (scikit-learn's
``GaussianMixture``) to the trunk pixels of training images, its number of components chosen by the
Minimum Description Length (Eq. 2.6) unless given.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ._color import ColorModel
from ._validate import check_image

__all__ = ["ColorTrainParams", "fit_color_model", "mdl_score", "trunk_mask_from_array"]


@dataclass(frozen=True)
class ColorTrainParams:
    """Training parameters of the tree colour model (thesis section 2.2.1).

    Attributes
    ----------
    median_size : int
        Side of the median filter applied to training images (px). Thesis: 5 (5x5).
    min_components, max_components : int
        Range of K searched by MDL, Eq. 2.6 (count). The thesis does not give the range; 1-8.
    tol : float
        EM stopping threshold on the change of the negative log-likelihood, Eq. 2.1, **per sample**
        (nats). scikit-learn compares the change of the mean log-likelihood, i.e. Eq. 2.1 divided by n.
    max_iter : int
        EM iteration cap (count).
    reg_covar : float
        Added to the covariance diagonals ((0-255)^2); keeps Sigma_j invertible for near-constant
        colours (e.g. saturated pixels). 1.0 = a standard deviation floor of 1 grey level.
    max_pixels : int
        Training pixels are subsampled uniformly at random to at most this many (count).
    seed : int
        Seed of the subsampling and of k-means.
    """

    median_size: int = 5
    min_components: int = 1
    max_components: int = 8
    tol: float = 1e-4
    max_iter: int = 300
    reg_covar: float = 1.0
    max_pixels: int = 60000
    seed: int = 0

    def __post_init__(self):
        if self.median_size < 1 or self.median_size % 2 == 0:
            raise ValueError(f"median_size must be an odd integer >= 1; got {self.median_size!r}.")
        if not (1 <= self.min_components <= self.max_components):
            raise ValueError(
                f"need 1 <= min_components <= max_components; got {self.min_components}, {self.max_components}."
            )
        if self.tol <= 0 or self.max_iter < 1 or self.reg_covar < 0 or self.max_pixels < 10:
            raise ValueError("tol > 0, max_iter >= 1, reg_covar >= 0 and max_pixels >= 10 are required.")


def trunk_mask_from_array(mask: np.ndarray, name: str = "mask") -> np.ndarray:
    """Turn an annotation mask into a boolean trunk mask.

    Parameters
    ----------
    mask : numpy.ndarray
        ``(H, W)`` bool/integer mask (any non-zero pixel is trunk) or ``(H, W, 3)`` **RGB** colour mask
        in which (128, 0, 0) is trunk (the convention of ``docs/formats.md`` and the cherry set).
    name : str
        Name for error messages.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool.
    """
    if not isinstance(mask, np.ndarray):
        raise TypeError(f"{name} must be a numpy array; got {type(mask).__name__}.")
    if mask.ndim == 2:
        return mask != 0
    if mask.ndim == 3 and mask.shape[2] == 3:
        return (mask[..., 0] == 128) & (mask[..., 1] == 0) & (mask[..., 2] == 0)
    raise ValueError(f"{name} must be (H, W) or (H, W, 3) RGB; got shape {mask.shape}.")


def _training_pixels(images, masks, params: ColorTrainParams) -> np.ndarray:
    if isinstance(images, np.ndarray):
        images = [images]
        masks = None if masks is None else [masks]
    images = list(images)
    if not images:
        raise ValueError("images is empty; give at least one training image (or pixels=...).")
    if masks is not None:
        masks = list(masks)
        if len(masks) != len(images):
            raise ValueError(f"got {len(images)} images but {len(masks)} masks; they must pair up.")
    chunks = []
    for i, img in enumerate(images):
        rgb = check_image(img, f"images[{i}]")
        u8 = np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)
        # Sec. 2.2.1 step 2: 5x5 median filter against noise before sampling tree-coloured pixels
        u8 = cv2.medianBlur(u8, params.median_size) if params.median_size > 1 else u8
        if masks is None:
            sel = u8.reshape(-1, 3)
        else:
            m = trunk_mask_from_array(masks[i], f"masks[{i}]")
            if m.shape != u8.shape[:2]:
                raise ValueError(f"masks[{i}] has shape {m.shape}, images[{i}] has {u8.shape[:2]}; must match.")
            sel = u8[m]
        chunks.append(sel.astype(np.float64))
    x = np.concatenate(chunks, axis=0)
    if x.shape[0] < 10:
        raise ValueError(f"only {x.shape[0]} training pixels selected by the masks; need at least 10.")
    return x


def _n_free_parameters(k: int, d: int = 3) -> int:
    # Eq. 2.6: kappa_M = (k - 1) + k d + k d (d + 1) / 2
    return (k - 1) + k * d + k * d * (d + 1) // 2


def mdl_score(log_likelihood_total: float, k: int, n: int, d: int = 3) -> float:
    """Description length of a k-component GMM, Eq. 2.6: kappa_M / 2 log n - sum_i log p(x_i).

    Parameters
    ----------
    log_likelihood_total : float
        sum_i log sum_j alpha_j p(x_i | j) over the n training samples (nats).
    k, n, d : int
        Components, samples, dimension.

    Returns
    -------
    float
        The MDL value to minimise over k (nats).
    """
    return 0.5 * _n_free_parameters(k, d) * np.log(n) - log_likelihood_total


def fit_color_model(images=None, masks=None, *, pixels=None, n_components: int | None = None,
                    params: ColorTrainParams = ColorTrainParams(), provenance: dict | None = None,
                    return_scores: bool = False, progress: bool = False):
    """Fit the tree colour GMM by EM (k-means start), K by MDL (Eq. 2.6) unless given.

    Parameters
    ----------
    images : sequence of numpy.ndarray or numpy.ndarray, optional
        RGB training images (uint8 or float in [0, 1]). Ignored when ``pixels`` is given.
    masks : sequence of numpy.ndarray, optional
        One trunk mask per image (see :func:`trunk_mask_from_array`); without masks every pixel of the
        images is a training sample (images that are crops of bark).
    pixels : numpy.ndarray, optional
        ``(N, 3)`` RGB samples on a 0-255 scale, used directly (no median filter).
    n_components : int, optional
        Number of components; ``None`` chooses it by MDL over ``params.min_components`` ..
        ``params.max_components``.
    params : ColorTrainParams
        Training parameters.
    provenance : dict, optional
        Stored in the model (where the data came from); counts of pixels and K are added.
    return_scores : bool
        Also return ``{k: MDL}`` for every k tried.
    progress : bool
        Show a tqdm progress bar over the k tried (the CLI does).

    Returns
    -------
    ColorModel or (ColorModel, dict)

    Notes
    -----
    1. Training images are median filtered 5x5 and the masked pixels collected (section 2.2.1 step 2).
    2. The samples are subsampled to at most ``params.max_pixels`` (seeded).
    3. For each k, EM (Eq. 2.2-2.5) from a k-means initialisation, stopped when the change of the
       negative log-likelihood (Eq. 2.1) per sample is below ``params.tol``.
    4. k* = argmin_k [kappa_M / 2 log n - sum_i log sum_j alpha_j p(x_i|j)] (Eq. 2.6).

    References
    ----------
    Thesis section 2.2.1, Eq. 2.1-2.6.
    """
    from sklearn.mixture import GaussianMixture

    if not isinstance(params, ColorTrainParams):
        raise TypeError(f"params must be a ColorTrainParams; got {type(params).__name__}.")
    if pixels is not None:
        x = np.asarray(pixels, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"pixels must have shape (N, 3) (RGB 0-255); got {x.shape}.")
        if not np.isfinite(x).all():
            raise ValueError("pixels contains NaN or infinite values.")
        if x.shape[0] < 10:
            raise ValueError(f"pixels has {x.shape[0]} rows; need at least 10 samples.")
        if x.min() < 0 or x.max() > 255:
            raise ValueError(f"pixels must be on a 0-255 scale; got range [{x.min():.4g}, {x.max():.4g}].")
    elif images is not None:
        x = _training_pixels(images, masks, params)
    else:
        raise ValueError("give training images (with masks) or pixels=(N, 3) RGB samples.")
    n_total = x.shape[0]
    rng = np.random.default_rng(params.seed)
    if n_total > params.max_pixels:
        x = x[rng.choice(n_total, params.max_pixels, replace=False)]
    n = x.shape[0]
    if n_components is not None:
        if not isinstance(n_components, (int, np.integer)) or n_components < 1:
            raise ValueError(f"n_components must be a positive integer or None; got {n_components!r}.")
        ks = [int(n_components)]
    else:
        ks = list(range(params.min_components, params.max_components + 1))
    best, best_score, scores = None, np.inf, {}
    if progress:
        from tqdm import tqdm

        ks = tqdm(ks, desc="EM + MDL", unit="K")
    for k in ks:
        if k > n:
            break
        gmm = GaussianMixture(n_components=k, covariance_type="full", tol=params.tol,
                              max_iter=params.max_iter, reg_covar=params.reg_covar,
                              init_params="kmeans", random_state=params.seed)
        gmm.fit(x)
        loglik = float(gmm.score(x)) * n  # sum_i log p(x_i | M)
        s = mdl_score(loglik, k, n)  # Eq. 2.6
        scores[k] = s
        if s < best_score:
            best, best_score = gmm, s
    prov = dict(provenance or {})
    prov.update({"training_pixels": int(n_total), "pixels_used": int(n),
                 "n_components_selection": "MDL (Eq. 2.6)" if n_components is None else "given",
                 "mdl_scores": {str(k): float(v) for k, v in scores.items()}})
    order = np.argsort(-best.weights_)
    w = best.weights_[order]
    model = ColorModel(w / w.sum(), best.means_[order], best.covariances_[order], prov)
    return (model, scores) if return_scores else model
