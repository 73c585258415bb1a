"""Overlays of detected trunks (thesis figure 2.1) and grouping-step panels (figure 2.37)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

__all__ = ["draw_trunks", "draw_contours", "grouping_panels", "save_overlay", "save_grouping_panels"]

_LEFT = (255, 40, 40)
_RIGHT = (40, 120, 255)
_BASE = (255, 230, 0)


def _to_u8(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"image: expected (H, W, 3) RGB or (H, W), got shape {a.shape}")
    if a.dtype != np.uint8:
        a = np.clip(np.asarray(a, dtype=np.float64) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(a.copy())


def _poly(c: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(c)).astype(np.int32).reshape(-1, 1, 2)


def draw_trunks(image: np.ndarray, trunks, thickness: int | None = None) -> np.ndarray:
    """RGB uint8 overlay: thick lines on each trunk's side contours and a diamond at its base.

    Parameters
    ----------
    image : ndarray (H, W, 3)
        RGB, uint8 or float in [0, 1].
    trunks : list of Trunk
    thickness : int, optional
        Line thickness in pixels (default scales with the image, 3 px at 640x480).

    Returns
    -------
    ndarray (H, W, 3) uint8

    References
    ----------
    Ali (2010), figure 2.1 (edges drawn thick, base marked by a diamond).
    """
    out = _to_u8(image)
    H, W = out.shape[:2]
    th = thickness or max(2, int(round(3 * max(H, W) / 640)))
    r = 3 * th
    for t in trunks:
        cv2.polylines(out, [_poly(t.left)], False, _LEFT, th, cv2.LINE_AA)
        cv2.polylines(out, [_poly(t.right)], False, _RIGHT, th, cv2.LINE_AA)
        u, v = t.base
        diamond = np.array([[u, v - r], [u + r, v], [u, v + r], [u - r, v]]).round().astype(np.int32)
        cv2.fillPoly(out, [diamond.reshape(-1, 1, 2)], _BASE, cv2.LINE_AA)
        cv2.polylines(out, [diamond.reshape(-1, 1, 2)], True, (0, 0, 0), max(1, th // 2), cv2.LINE_AA)
    return out


def draw_contours(image: np.ndarray, contours, seed: int = 0, dim: float = 0.45) -> np.ndarray:
    """Contours in distinct colours over a dimmed copy of the image (one panel of figure 2.37)."""
    base = (_to_u8(image).astype(np.float32) * dim).astype(np.uint8)
    rng = np.random.default_rng(seed)
    H, W = base.shape[:2]
    for c in contours:
        col = tuple(int(x) for x in rng.integers(80, 256, 3))
        ci = np.round(np.asarray(c)).astype(np.int64)
        ok = (ci[:, 0] >= 0) & (ci[:, 0] < W) & (ci[:, 1] >= 0) & (ci[:, 1] < H)
        base[ci[ok, 1], ci[ok, 0]] = col
    return base


def _label(tile: np.ndarray, text: str) -> np.ndarray:
    cv2.rectangle(tile, (0, 0), (tile.shape[1], 22), (0, 0, 0), -1)
    cv2.putText(tile, text, (5, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def grouping_panels(steps) -> np.ndarray:
    """The eight panels of figure 2.37 as one RGB uint8 image (2 rows x 4 columns).

    (a) image, (b) quasi-vertical edges, (c) edge linking, (d) continuity, (e) Gabor pruning,
    (f) proximity, (g) symmetry (pairs), (h) final trunks.
    """
    from landmarks._detector import Trunk

    img = steps.work_image if steps.work_image is not None else steps.image  # contours are in working pixels
    edges = _to_u8(img)
    edges = (edges * 0.45).astype(np.uint8)
    edges[np.asarray(steps.edges, bool)] = (255, 255, 255)
    sym = [Trunk.from_pair(p) for p in steps.symmetric]
    tiles = [
        _label(_to_u8(img), "(a) image"),
        _label(edges, "(b) edges"),
        _label(draw_contours(img, steps.linked), "(c) linking"),
        _label(draw_contours(img, steps.continuity), "(d) continuity"),
        _label(draw_contours(img, steps.pruned), "(e) Gabor pruning"),
        _label(draw_contours(img, steps.proximity), "(f) proximity"),
        _label(draw_trunks((_to_u8(img) * 0.6).astype(np.uint8), sym, 2), "(g) symmetry"),
        _label(draw_trunks(img, steps.work_trunks), "(h) final"),
    ]
    row1 = np.concatenate(tiles[:4], axis=1)
    row2 = np.concatenate(tiles[4:], axis=1)
    return np.concatenate([row1, row2], axis=0)


def _write_png(path, rgb: np.ndarray) -> Path:
    path = Path(path)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: cannot write the PNG")
    return path


def save_overlay(path, image: np.ndarray, trunks) -> Path:
    """Write :func:`draw_trunks` to a PNG file."""
    return _write_png(path, draw_trunks(image, trunks))


def save_grouping_panels(path, steps) -> Path:
    """Write :func:`grouping_panels` to a PNG file."""
    return _write_png(path, grouping_panels(steps))
