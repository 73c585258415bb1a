"""Input checks shared by every detector entry point (images and single-channel maps).

The detector of Ali (2010) needs colour: the colour distance map of thesis section 2.2 is computed
from the RGB value of every pixel, so grayscale images are refused (see :func:`check_image`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["check_image", "check_map", "MIN_IMAGE_SIDE"]

#: Smallest accepted image side in pixels. The larger-scale odd Gabor filter of section 2.3 has a
#: carrier period of 1 / U_l = 20 px, so smaller images cannot hold one period of it.
MIN_IMAGE_SIDE = 16


def _describe(a) -> str:
    if isinstance(a, np.ndarray):
        return f"an array of shape {a.shape} and dtype {a.dtype}"
    return f"an object of type {type(a).__name__}"


def check_image(image, name: str = "image") -> np.ndarray:
    """Validate an RGB image and return it as float32 RGB in [0, 1].

    Parameters
    ----------
    image : numpy.ndarray
        ``(H, W, 3)`` RGB image (OpenCV reads BGR: convert first), either ``uint8`` (0-255) or floating
        point with every value in [0, 1]. ``H`` and ``W`` must be at least :data:`MIN_IMAGE_SIDE`.
    name : str
        Name of the argument, used in error messages.

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` float32 copy of the image scaled to [0, 1] (C-contiguous).

    Raises
    ------
    TypeError
        If ``image`` is not a numpy array or its dtype is neither uint8 nor floating point.
    ValueError
        If the shape is not ``(H, W, 3)`` (grayscale ``(H, W)`` / ``(H, W, 1)`` and RGBA are refused
        with an explanation), the image is smaller than :data:`MIN_IMAGE_SIDE`, or a float image has
        NaN/inf or values outside [0, 1].

    Notes
    -----
    Grayscale input is refused rather than silently replicated to three channels: the tree colour
    model and the colour distance map (thesis section 2.2, Eq. 2.7-2.8) are what distinguish a trunk
    from a background of similar intensity, and a gray pixel replicated to (g, g, g) would give a
    meaningless colour distance. Callers who really want that can pass ``np.dstack([g, g, g])``.

    References
    ----------
    Ali, H. (2010). Detection of tree trunks as visual landmarks in outdoor environments. MSc thesis,
    Bilkent University, sections 2.1 (pre-processing, RGB input) and 2.2 (colour is required).
    """
    if not isinstance(image, np.ndarray):
        raise TypeError(
            f"{name} must be a numpy array of shape (H, W, 3) (RGB, uint8 or float in [0, 1]); "
            f"got {_describe(image)}. Convert with numpy.asarray(...) first."
        )
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        raise ValueError(
            f"{name} is grayscale ({_describe(image)}); the detector needs an RGB image of shape "
            "(H, W, 3) because the tree colour distance map (thesis section 2.2) is computed from each "
            "pixel's colour. Pass the colour image, or np.dstack([g, g, g]) if you accept a colour map "
            "that carries no colour information."
        )
    if image.ndim == 3 and image.shape[2] == 4:
        raise ValueError(
            f"{name} has 4 channels ({_describe(image)}); expected RGB (H, W, 3). Drop the alpha "
            "channel with image[..., :3]."
        )
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3) (RGB); got {_describe(image)}.")
    h, w = image.shape[:2]
    if h < MIN_IMAGE_SIDE or w < MIN_IMAGE_SIDE:
        raise ValueError(
            f"{name} is {'empty' if h * w == 0 else 'too small'}: {h}x{w} pixels; expected at least "
            f"{MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} (the larger-scale Gabor filter has a 20 px period)."
        )
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image, dtype=np.float32) * np.float32(1.0 / 255.0)
    if image.dtype == np.bool_ or not np.issubdtype(image.dtype, np.floating):
        raise TypeError(
            f"{name} must be uint8 (0-255) or floating point in [0, 1]; got dtype {image.dtype}. "
            "Convert, e.g. (img / 65535).astype(np.float32) for 16-bit images."
        )
    out = np.ascontiguousarray(image, dtype=np.float32)
    if not np.isfinite(out).all():
        n_bad = int((~np.isfinite(out)).sum())
        raise ValueError(f"{name} contains {n_bad} NaN or infinite values; expected finite values in [0, 1].")
    lo, hi = float(out.min()), float(out.max())
    if lo < 0.0 or hi > 1.0:
        raise ValueError(
            f"{name} is floating point with values in [{lo:.4g}, {hi:.4g}]; expected [0, 1]. "
            "Divide a 0-255 float image by 255 or pass it as uint8."
        )
    return out


def check_map(image_map, name: str = "image_map", shape: tuple[int, int] | None = None) -> np.ndarray:
    """Validate a single-channel real map ``(H, W)`` and return it as float32.

    Parameters
    ----------
    image_map : numpy.ndarray
        ``(H, W)`` real-valued, finite array (bool, integer or float).
    name : str
        Name of the argument, used in error messages.
    shape : tuple of int, optional
        Required ``(H, W)``; checked when given.

    Returns
    -------
    numpy.ndarray
        float32 ``(H, W)`` array (a view when the input already is float32).

    Raises
    ------
    TypeError
        Not a numpy array, or complex/object dtype.
    ValueError
        Wrong number of dimensions, wrong shape, empty, or non-finite values.
    """
    if not isinstance(image_map, np.ndarray):
        raise TypeError(f"{name} must be a numpy array of shape (H, W); got {_describe(image_map)}.")
    if image_map.ndim != 2:
        raise ValueError(f"{name} must be a single-channel map of shape (H, W); got {_describe(image_map)}.")
    if image_map.size == 0:
        raise ValueError(f"{name} is empty ({_describe(image_map)}).")
    if shape is not None and tuple(image_map.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}; got {tuple(image_map.shape)}.")
    if not (np.issubdtype(image_map.dtype, np.floating) or np.issubdtype(image_map.dtype, np.integer)
            or image_map.dtype == np.bool_):
        raise TypeError(f"{name} must be real-valued (bool, integer or float); got dtype {image_map.dtype}.")
    out = np.asarray(image_map, dtype=np.float32)
    if not np.isfinite(out).all():
        raise ValueError(f"{name} contains NaN or infinite values; expected finite values.")
    return out
