"""Procedural textures (numpy, seeded): bark per species, ground, foliage, rock, facades.

All textures tile seamlessly: the noise is band-limited white noise filtered in the Fourier domain,
hence periodic in both image axes (the bark wraps around the trunk, the ground repeats). Images are
float RGB in [0, 1], shape (H, W, 3); :func:`to_png` encodes them.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["periodic_noise", "bark_texture", "ground_texture", "foliage_texture", "rock_texture",
           "facade_texture", "mean_colour", "luminance", "to_png", "BARK_SIZE"]

#: Bark texture size (width, height) in pixels; texels are square on the trunk at the ground.
BARK_SIZE = (256, 512)


def luminance(rgb) -> np.ndarray:
    """Rec. 601 luma of RGB values in [0, 1] (last axis)."""
    rgb = np.asarray(rgb, dtype=float)
    return rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114


def mean_colour(img) -> np.ndarray:
    """Mean RGB of a texture."""
    return np.asarray(img, dtype=float).reshape(-1, 3).mean(axis=0)


def to_png(img) -> bytes:
    """Encode a float RGB image in [0, 1] as PNG bytes."""
    u8 = np.clip(np.rint(np.asarray(img) * 255.0), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(u8, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def periodic_noise(rng: np.random.Generator, h: int, w: int, sy: float, sx: float) -> np.ndarray:
    """Tileable Gaussian noise of unit variance with correlation lengths ``sy``, ``sx`` pixels.

    White noise times a Gaussian low-pass in the Fourier domain (periodic in both axes).
    """
    white = rng.standard_normal((h, w), dtype=np.float32)
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    g = np.exp(-2.0 * (np.pi ** 2) * ((fy * sy) ** 2 + (fx * sx) ** 2))   # FT of a Gaussian kernel
    out = np.fft.irfft2(np.fft.rfft2(white) * g, s=(h, w))
    sd = out.std()
    return out / sd if sd > 0 else out


def _fbm(rng, h, w, sy, sx, octaves=4, gain=0.5):
    """Sum of octaves of periodic noise (fractal look)."""
    acc = np.zeros((h, w))
    amp, tot = 1.0, 0.0
    for k in range(octaves):
        acc += amp * periodic_noise(rng, h, w, max(sy / 2 ** k, 0.6), max(sx / 2 ** k, 0.6))
        tot += amp
        amp *= gain
    return acc / tot


def _colourise(base, field, contrast):
    """base RGB times (1 + contrast * field), broadcast over pixels."""
    return np.clip(np.asarray(base)[None, None, :] * (1.0 + contrast * field[..., None]), 0.0, 1.0)


def bark_texture(species: str, rng: np.random.Generator, size=BARK_SIZE) -> np.ndarray:
    """A tileable bark texture of one species.

    Parameters
    ----------
    species : str
        ``beech`` smooth grey, ``oak`` dark with deep vertical furrows, ``birch`` white with dark
        horizontal lenticels and black patches, ``pine`` reddish plates with dark cracks, ``plane``
        camouflage patches, ``street`` generic grey-brown with fine fissures.
    rng : numpy.random.Generator
        The variation within the species comes from here.
    size : (int, int)
        (width, height) in pixels; u runs around the trunk, v up it.
    """
    w, h = size
    jitter = rng.uniform(-0.04, 0.04, 3)
    if species == "beech":
        base = np.array([0.52, 0.52, 0.49]) + jitter
        f = 0.6 * _fbm(rng, h, w, 40, 30) + 0.4 * periodic_noise(rng, h, w, 3, 8)
        img = _colourise(base, f, 0.12)
        rings = periodic_noise(rng, h, w, 2.0, 25.0)       # faint horizontal marks
        img *= 1.0 - 0.12 * (rings > 1.6)[..., None]
    elif species == "oak":
        base = np.array([0.33, 0.29, 0.25]) + jitter
        ridges = periodic_noise(rng, h, w, 60.0, 5.0)        # long vertical ridges
        furrow = np.clip(1.0 - np.abs(ridges) * 1.4, 0, 1) ** 2
        img = _colourise(base, 0.5 * _fbm(rng, h, w, 12, 6), 0.35)
        img *= (1.0 - 0.75 * furrow)[..., None]
    elif species == "birch":
        base = np.array([0.86, 0.85, 0.80]) + jitter / 2
        img = _colourise(base, _fbm(rng, h, w, 20, 30), 0.05)
        lent = periodic_noise(rng, h, w, 1.5, 14.0)          # short horizontal dashes
        img *= (1.0 - 0.8 * (lent > 2.0))[..., None]
        patch = _fbm(rng, h, w, 18, 22)
        img = np.where((patch > 1.3)[..., None], np.array([0.12, 0.11, 0.10]), img)
    elif species == "pine":
        base = np.array([0.58, 0.32, 0.20]) + jitter
        plates = _fbm(rng, h, w, 26, 14, octaves=3)
        img = _colourise(base, plates, 0.25)
        cracks = np.abs(periodic_noise(rng, h, w, 22, 10)) < 0.18
        img = np.where(cracks[..., None], base * 0.35, img)
    elif species == "plane":
        c1, c2, c3 = np.array([0.62, 0.60, 0.48]), np.array([0.45, 0.47, 0.36]), np.array([0.72, 0.70, 0.60])
        f = _fbm(rng, h, w, 30, 30, octaves=3)
        img = np.where((f > 0.4)[..., None], c2, np.where((f < -0.5)[..., None], c3, c1)) + jitter
        img = _colourise(np.ones(3), periodic_noise(rng, h, w, 3, 3), 0.04) * img
    elif species == "street":
        base = np.array([0.40, 0.36, 0.32]) + jitter
        img = _colourise(base, _fbm(rng, h, w, 20, 10), 0.25)
        fiss = np.abs(periodic_noise(rng, h, w, 30, 3)) < 0.12
        img = np.where(fiss[..., None], base * 0.5, img)
    else:
        raise ValueError(f"species: expected one of beech, oak, birch, pine, plane, street, got {species!r}")
    return np.clip(img, 0.0, 1.0)


def ground_texture(kind: str, rng: np.random.Generator, trunk_colours=(), share: float = 0.0,
                   size: int = 512) -> np.ndarray:
    """A tileable ground texture; ``share`` of its texels in patches of ``trunk_colours``.

    Parameters
    ----------
    kind : str
        ``grass``, ``litter`` (leaves and twigs), ``moss`` or ``pavement``.
    trunk_colours : sequence of RGB
        Colours of the scene's bark; patches (bark pieces, twigs, bare soil) take them.
    share : float
        Fraction of the texture covered by those patches.
    """
    n = size
    if kind == "grass":
        img = _colourise(np.array([0.30, 0.45, 0.18]), 0.6 * _fbm(rng, n, n, 40, 40)
                         + 0.4 * periodic_noise(rng, n, n, 1.2, 1.2), 0.3)
        dry = _fbm(rng, n, n, 25, 25, octaves=2) > 1.0
        img = np.where(dry[..., None], img * np.array([1.25, 1.05, 0.8]), img)
    elif kind == "litter":
        f = _fbm(rng, n, n, 10, 10, octaves=3)
        leaf = np.where((f > 0.3)[..., None], np.array([0.55, 0.33, 0.15]),
                        np.where((f < -0.6)[..., None], np.array([0.25, 0.18, 0.11]), np.array([0.42, 0.30, 0.17])))
        img = leaf * (1.0 + 0.15 * periodic_noise(rng, n, n, 2, 2))[..., None]
    elif kind == "moss":
        img = _colourise(np.array([0.30, 0.42, 0.20]), _fbm(rng, n, n, 16, 16), 0.25)
    elif kind == "pavement":
        img = _colourise(np.array([0.55, 0.54, 0.52]), 0.5 * _fbm(rng, n, n, 20, 20)
                         + 0.5 * periodic_noise(rng, n, n, 1.5, 1.5), 0.12)
        step = n // 4
        lines = np.zeros((n, n), bool)
        for k in range(0, n, step):
            lines[k:k + 3, :] = True
            lines[:, k:k + 3] = True
        img = np.where(lines[..., None], img * 0.6, img)
    else:
        raise ValueError(f"kind: expected grass, litter, moss or pavement, got {kind!r}")
    cols = [np.asarray(c, float) for c in trunk_colours]
    if share > 0 and cols:
        f = _fbm(rng, n, n, 4, 4, octaves=2)       # small pieces: bark flakes, twigs, bare patches
        thr = np.quantile(f, 1.0 - share)
        which = rng.integers(0, len(cols), (n // 32 + 1, n // 32 + 1))
        idx = np.kron(which, np.ones((32, 32), int))[:n, :n]
        # bark pieces on the ground lie in the shade of the grass/litter: a little darker
        patch_col = 0.8 * np.stack(cols)[idx] * (1.0 + 0.15 * periodic_noise(rng, n, n, 2, 2))[..., None]
        img = np.where((f > thr)[..., None], patch_col, img)
    return np.clip(img, 0.0, 1.0)


def foliage_texture(rng: np.random.Generator, base=(0.22, 0.38, 0.12), size: int = 256) -> np.ndarray:
    """Leafy speckle for crowns and bushes."""
    f = 0.6 * periodic_noise(rng, size, size, 2.0, 2.0) + 0.4 * _fbm(rng, size, size, 20, 20)
    img = _colourise(np.asarray(base), f, 0.35)
    gaps = periodic_noise(rng, size, size, 3, 3) > 1.8
    return np.clip(np.where(gaps[..., None], np.asarray(base) * 0.35, img), 0, 1)


def rock_texture(rng: np.random.Generator, size: int = 128) -> np.ndarray:
    """Grey speckled stone."""
    return _colourise(np.array([0.48, 0.47, 0.45]), 0.6 * _fbm(rng, size, size, 12, 12)
                      + 0.4 * periodic_noise(rng, size, size, 1.0, 1.0), 0.2)


def facade_texture(rng: np.random.Generator, size=(256, 256)) -> np.ndarray:
    """A building front: wall colour, a grid of dark windows with light frames, vertical pilasters.

    One texture tile is one storey (3 m) high and one window bay (3 m) wide.
    """
    w, h = size
    wall = np.array(rng.choice([[0.72, 0.66, 0.55], [0.62, 0.40, 0.33], [0.80, 0.78, 0.72],
                                [0.55, 0.56, 0.58]]), float)
    img = _colourise(wall, 0.5 * _fbm(rng, h, w, 10, 10), 0.08)
    u = np.arange(w)[None, :] / w
    v = np.arange(h)[:, None] / h
    win = (np.abs(u - 0.5) < 0.22) & (np.abs(v - 0.55) < 0.28)
    frame = (np.abs(u - 0.5) < 0.25) & (np.abs(v - 0.55) < 0.31) & ~win
    img = np.where(win[..., None], np.array([0.12, 0.15, 0.2]) + 0.08 * (v > 0.55)[..., None], img)
    img = np.where(frame[..., None], np.array([0.9, 0.9, 0.88]), img)
    pil = (u < 0.05) | (u > 0.95)
    img = np.where(np.broadcast_to(pil, (h, w))[..., None], wall * 0.7, img)
    return np.clip(img, 0, 1)
