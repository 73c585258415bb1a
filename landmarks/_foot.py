"""Whether a trunk's foot is seen: the rows below its base against the ground beside its lowest rows.

NOT IN THE THESIS. A base is where the trunk meets the ground only when what lies just below it is the
ground the trunk stands on. At the foot, the ground continues at the same image rows on both sides of
the trunk, so the rows just below the base look like the strips beside the sides' lowest rows. Where
something nearer hides the foot (a bush, a rock, a nearer trunk) or the sides stopped on the trunk
itself, the region below the base is that occluder or bark, and it differs from what lies beside the
trunk above it: the base is then the bottom of the trunk's visible part, and its flat-ground range is
long. The flag lets the application treat such a base by its bearing alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FootParams", "foot_hidden"]


@dataclass(frozen=True)
class FootParams:
    """The hidden-foot test (``landmarks._foot.foot_hidden``).

    Attributes
    ----------
    rgb : float
        A base's foot is hidden when the mean RGB of the rows below it differs by more than this from the
        mean RGB of either strip beside the sides' lowest rows (RGB distance, RGB in [0, 1]; 0: off, no
        trunk is flagged).
    below_rows : float
        Rows below the base looked at: this fraction of the trunk's width at its base, clipped to
        [``min_rows``, ``max_below_px``] (fraction of the width).
    side_rows : float
        Rows of the strips beside the sides, ending at the base row: this multiple of the width,
        clipped to [``min_rows``, ``max_side_px``] (widths).
    strip_width : float
        Width of each strip beside a side: this fraction of the trunk's width, at least ``min_rows``
        pixels (fraction of the width).
    min_rows : int
        Smallest number of rows (and columns of a strip) looked at (pixels).
    max_below_px : int
        Largest number of rows below the base looked at (pixels).
    max_side_px : int
        Largest number of rows of the strips beside the sides (pixels).
    """

    rgb: float = 0.0  # RGB distance, RGB in [0, 1] (0: off)
    below_rows: float = 0.5  # fraction of the width
    side_rows: float = 1.0  # widths
    strip_width: float = 0.5  # fraction of the width
    min_rows: int = 3  # pixels
    max_below_px: int = 8  # pixels
    max_side_px: int = 12  # pixels

    def __post_init__(self) -> None:
        for name in ("rgb", "below_rows", "side_rows", "strip_width"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val) or val < 0:
                raise ValueError(f"FootParams.{name}: expected a finite number >= 0, got {val!r}")
        for name in ("min_rows", "max_below_px", "max_side_px"):
            val = getattr(self, name)
            if not isinstance(val, (int, np.integer)) or isinstance(val, bool) or val < 1:
                raise ValueError(f"FootParams.{name}: expected an integer >= 1 (pixels), got {val!r}")

    @property
    def enabled(self) -> bool:
        return self.rgb > 0


def _mean(image: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> np.ndarray | None:
    """Mean RGB over rows r0..r1 and columns c0..c1 clipped to the image (None when empty)."""
    H, W = image.shape[:2]
    r0, r1, c0, c1 = max(r0, 0), min(r1, H - 1), max(c0, 0), min(c1, W - 1)
    if r1 < r0 or c1 < c0:
        return None
    return image[r0 : r1 + 1, c0 : c1 + 1].reshape(-1, image.shape[2]).mean(axis=0)


def foot_hidden(left: np.ndarray, right: np.ndarray, image: np.ndarray, params: FootParams) -> bool:
    """Whether the region below a trunk's base is unlike the ground beside its lowest rows.

    Parameters
    ----------
    left, right : ndarray (N, 2)
        The trunk's side contours, (u, v) pixels ordered top to bottom (their last points end at the base).
    image : ndarray (H, W, 3)
        RGB in [0, 1], the image the sides were found in.
    params : FootParams

    Returns
    -------
    bool
        True when the foot is hidden; False when the test is off, when the rows below or both strips lie
        outside the image (a base on the bottom row), or when the rows below match a strip.

    Notes
    -----
    1. v_b = the lower of the sides' last rows, u_l, u_r their last columns, w = max(u_r - u_l, 1).
    2. Below: rows v_b + 1 .. v_b + k, k = clip(round(``below_rows`` w), ``min_rows``, ``max_below_px``),
       columns floor(u_l) + 2 .. ceil(u_r) - 2 (inside the sides); m_b its mean RGB.
    3. Beside: rows v_b - n .. v_b, n = clip(round(``side_rows`` w), ``min_rows``, ``max_side_px``); the
       left strip columns floor(u_l) - 1 - s .. floor(u_l) - 1, the right one ceil(u_r) + 1 .. ceil(u_r)
       + 1 + s, s = max(``min_rows``, round(``strip_width`` w)); m_l, m_r their mean RGB (clipped to the
       image; a strip outside it is left out).
    4. Hidden when max(|m_b - m_l|, |m_b - m_r|) > ``rgb`` over the strips inside the image: the ground
       below the base is not what lies beside the trunk on one side at least.
    """
    if not isinstance(params, FootParams):
        raise TypeError(f"params: expected FootParams, got {type(params).__name__}")
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image: expected an RGB array of shape (H, W, 3), got shape {img.shape}")
    left, right = np.asarray(left, dtype=float), np.asarray(right, dtype=float)
    if left.ndim != 2 or left.shape[1] != 2 or len(left) == 0 or right.ndim != 2 or right.shape[1] != 2 or len(right) == 0:
        raise ValueError(f"left, right: expected side contours of shape (N, 2), got {left.shape} and {right.shape}")
    if not params.enabled:
        return False
    vb = int(np.floor(max(left[-1, 1], right[-1, 1])))
    ul, ur = float(left[-1, 0]), float(right[-1, 0])
    w = max(ur - ul, 1.0)
    k = int(min(max(round(params.below_rows * w), params.min_rows), params.max_below_px))
    n = int(min(max(round(params.side_rows * w), params.min_rows), params.max_side_px))
    s = max(params.min_rows, int(round(params.strip_width * w)))
    fl, cr = int(np.floor(ul)), int(np.ceil(ur))
    below = _mean(img, vb + 1, vb + k, fl + 2, cr - 2)
    if below is None:
        return False
    strips = [m for m in (_mean(img, vb - n, vb, fl - 1 - s, fl - 1), _mean(img, vb - n, vb, cr + 1, cr + 1 + s))
              if m is not None]
    if not strips:
        return False
    return bool(max(float(np.linalg.norm(below - m)) for m in strips) > params.rgb)
