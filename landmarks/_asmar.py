"""The comparison method of Asmar et al. as implemented in the thesis (sections 1.3 and 3.2).

Quasi-vertical edges from a Canny detector "in the vertical direction" on the intensity image only;
perceptual grouping by continuity and symmetry on geometry alone (no colour, no edge masks, no band
statistics, no Gabor pruning, no proximity grouping); the thesis's own trunk choice (2.7.5.4) in
place of the Ground-Sky line, as in section 3.2.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

__all__ = ["AsmarParams", "vertical_canny", "intensity_of"]


@dataclass(frozen=True)
class AsmarParams:
    """Parameters of the vertical Canny edge detector of the Asmar baseline.

    Attributes
    ----------
    sigma : float
        Gaussian smoothing before differentiation (pixels). sqrt(2), MATLAB's ``edge(..,'canny')``
        default, which the thesis's Matlab implementation most likely used.
    not_edge_fraction : float
        The high hysteresis threshold is the quantile of the vertical-edge gradient magnitude
        below which this fraction of pixels lies (0.7, MATLAB's default ``PercentOfPixelsNotEdges``).
    low_ratio : float
        Low threshold = ``low_ratio`` x high threshold (0.4, MATLAB's default).
    min_high : float
        Floor of the high threshold (Sobel response of an intensity in [0, 1]; a step of 0.025
        after smoothing). Choice: a pure quantile threshold turns sensor noise into edges in an
        image without structure; the floor keeps a featureless image edge-free.
    """

    sigma: float = float(np.sqrt(2.0))  # pixels
    not_edge_fraction: float = 0.7  # dimensionless
    low_ratio: float = 0.4  # dimensionless
    min_high: float = 0.1  # Sobel units (intensity in [0, 1])

    def __post_init__(self) -> None:
        if not self.sigma > 0:
            raise ValueError(f"AsmarParams.sigma: expected > 0 pixels, got {self.sigma!r}")
        if not (0.0 < self.not_edge_fraction < 1.0):
            raise ValueError(f"AsmarParams.not_edge_fraction: expected in (0, 1), got {self.not_edge_fraction!r}")
        if not (0.0 < self.low_ratio < 1.0):
            raise ValueError(f"AsmarParams.low_ratio: expected in (0, 1), got {self.low_ratio!r}")


def intensity_of(rgb: np.ndarray) -> np.ndarray:
    """Luminance (ITU-R BT.601 weights) of a float RGB image in [0, 1]."""
    return (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]).astype(np.float32)


def vertical_canny(intensity: np.ndarray, params: AsmarParams | None = None) -> np.ndarray:
    """Canny edges restricted to quasi-vertical edges (Asmar et al., thesis section 1.3).

    Parameters
    ----------
    intensity : ndarray (H, W) float
    params : AsmarParams, optional

    Returns
    -------
    ndarray (H, W) bool

    Notes
    -----
    1. Gaussian smoothing (sigma) and Sobel derivatives g_u, g_v.
    2. Only pixels whose gradient is closer to horizontal than to vertical (|g_u| >= |g_v|, i.e. a
       quasi-vertical edge) are kept; magnitude |g_u|.
    3. Non-maximum suppression across the edge, i.e. along the row.
    4. Hysteresis: 8-connected chains of pixels above the low threshold that contain a pixel above
       the high threshold.
    """
    p = params or AsmarParams()
    I = np.asarray(intensity, dtype=np.float32)
    if I.ndim != 2:
        raise ValueError(f"intensity: expected a 2-D (H, W) map, got shape {I.shape}")
    s = cv2.GaussianBlur(I, (0, 0), p.sigma, borderType=cv2.BORDER_REPLICATE)
    gu = cv2.Sobel(s, cv2.CV_32F, 1, 0, ksize=3)
    gv = cv2.Sobel(s, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.abs(gu)
    vert = mag >= np.abs(gv)
    nms = np.zeros_like(vert)
    c = mag[:, 1:-1]
    nms[:, 1:-1] = (c >= mag[:, :-2]) & (c > mag[:, 2:]) & vert[:, 1:-1]
    vals = mag[vert]
    if vals.size == 0 or float(vals.max()) <= 0:
        return np.zeros(I.shape, bool)
    high = float(np.quantile(mag, p.not_edge_fraction))
    high = max(high, p.min_high, 1e-6)
    low = p.low_ratio * high
    weak = nms & (mag > low)
    strong = nms & (mag > high)
    lab, n = ndimage.label(weak, structure=np.ones((3, 3), bool))
    if n == 0:
        return np.zeros(I.shape, bool)
    keep = np.zeros(n + 1, bool)
    keep[np.unique(lab[strong])] = True
    keep[0] = False
    return keep[lab]
