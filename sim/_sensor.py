"""Camera and sensor effects applied to a rendered frame: blur, vignetting, exposure, white balance,
noise, gamma and JPEG compression (the ``[sensor]`` table of a scene spec, docs/formats.md).

The renderer draws an ideal image; a real camera blurs it (defocus, motion during the exposure), darkens
its corners, scales it by an exposure and per-channel white-balance gains that are not quite right, adds
signal-dependent noise, applies a tone curve and stores it as a JPEG. :func:`apply_sensor` applies these
steps in that order to an RGB uint8 array; with every field at its default it returns the input
unchanged, so scenes that do not state a ``[sensor]`` table render exactly as without this stage.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["apply_sensor", "sensor_rng", "sensor_is_identity", "SENSOR_STREAM"]

#: ``spawn_key`` of the per-frame sensor-noise streams of ``SeedSequence(seed)`` (0-2 are the layout,
#: texture and odometry streams, 3 the scene-content stream).
SENSOR_STREAM = 4


def sensor_rng(seed: int, frame: int) -> np.random.Generator:
    """The noise generator of frame ``frame`` of a run with seed ``seed``.

    Each frame has its own stream (``SeedSequence(seed, spawn_key=(4, frame))``), so a frame's noise
    does not depend on which other frames were rendered, and the layout, texture and odometry streams
    are left as they were.
    """
    if not (isinstance(seed, (int, np.integer)) and 0 <= int(seed) < 2**32):
        raise ValueError(f"seed: expected an integer in [0, 2^32 - 1], got {seed!r}")
    if not (isinstance(frame, (int, np.integer)) and int(frame) >= 0):
        raise ValueError(f"frame: expected a non-negative integer, got {frame!r}")
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(SENSOR_STREAM, int(frame))))


def sensor_is_identity(sensor) -> bool:
    """True when every effect of ``sensor`` (a ``scenes.SensorSpec``) is off."""
    return (sensor.defocus_px == 0 and sensor.motion_blur_px == 0 and sensor.vignetting == 0
            and sensor.exposure_gain == 1 and tuple(sensor.white_balance) == (1.0, 1.0, 1.0)
            and sensor.read_noise_dn == 0 and sensor.shot_noise_dn == 0 and sensor.gamma == 1
            and sensor.jpeg_quality == 0)


def _pillbox(radius: float) -> np.ndarray:
    """A disk point-spread function of ``radius`` px, area-sampled at 4 x 4 points per pixel."""
    n = int(math.ceil(radius))
    s = (np.arange(4) + 0.5) / 4 - 0.5
    g = np.arange(-n, n + 1, dtype=float)
    xx = (g[:, None] + s[None, :]).reshape(-1)
    inside = (xx[:, None] ** 2 + xx[None, :] ** 2) <= radius ** 2
    k = inside.reshape(2 * n + 1, 4, 2 * n + 1, 4).mean(axis=(1, 3))
    return k / k.sum()


def _motion_kernel(length: float, angle_deg: float) -> np.ndarray:
    """A line point-spread function ``length`` px long at ``angle_deg`` from the image u axis."""
    n = int(math.ceil(length / 2)) + 1
    k = np.zeros((2 * n + 1, 2 * n + 1), np.float32)
    a = math.radians(angle_deg)
    for t in np.linspace(-length / 2, length / 2, max(2, int(math.ceil(length * 4)))):
        k[int(round(n - t * math.sin(a))), int(round(n + t * math.cos(a)))] += 1.0
    return k / k.sum()


def _check(sensor):
    names = ("defocus_px", "motion_blur_px", "motion_blur_deg", "vignetting", "exposure_gain",
             "read_noise_dn", "shot_noise_dn", "gamma")
    for name in names:
        v = getattr(sensor, name, None)
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ValueError(f"sensor.{name}: expected a finite number, got {v!r}")
    for name in ("defocus_px", "motion_blur_px", "vignetting", "read_noise_dn", "shot_noise_dn"):
        if getattr(sensor, name) < 0:
            raise ValueError(f"sensor.{name}: expected a value >= 0 (0 = off), got {getattr(sensor, name)!r}")
    if sensor.vignetting > 1:
        raise ValueError(f"sensor.vignetting: expected a value in [0, 1], got {sensor.vignetting!r}")
    for name in ("exposure_gain", "gamma"):
        if getattr(sensor, name) <= 0:
            raise ValueError(f"sensor.{name}: expected a value > 0 (1 = off), got {getattr(sensor, name)!r}")
    wb = tuple(sensor.white_balance)
    if len(wb) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in wb):
        raise ValueError(f"sensor.white_balance: expected three positive gains [r, g, b], got {wb!r}")
    q = sensor.jpeg_quality
    if not (isinstance(q, (int, np.integer)) and 0 <= q <= 100):
        raise ValueError(f"sensor.jpeg_quality: expected an integer in [0, 100] (0 = no JPEG), got {q!r}")


def apply_sensor(rgb, sensor, rng: np.random.Generator | None) -> np.ndarray:
    """The frame a camera with ``sensor``'s optics and sensor would have stored.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
        The rendered image (RGB).
    sensor : scenes.SensorSpec
        The effects (fields and units in docs/formats.md, ``[sensor]``).
    rng : numpy.random.Generator or None
        Noise source (:func:`sensor_rng` of the run's seed and the frame); may be None when both
        noise fields are 0.

    Returns
    -------
    (H, W, 3) uint8
        The input itself when every effect is off, else a new array.

    Notes
    -----
    Steps, on values x in [0, 1] (the rendered image taken as linear in scene radiance):

    1. Defocus: convolution with a disk of radius ``defocus_px`` (geometric-optics blur circle)
       [1, sec. 3.2.2]. Motion: convolution with a line ``motion_blur_px`` long at ``motion_blur_deg``
       from the image u axis (uniform motion during the exposure) [1, sec. 3.2.2].
    2. Vignetting: x * (1 - v rho^2), rho the distance from the image centre over the half diagonal, so
       the corners lose the fraction v = ``vignetting`` (the quadratic term of the cos^4 law) [1, sec. 2.3.3].
    3. Exposure and white balance: x * g * (w_r, w_g, w_b) per channel (``exposure_gain``,
       ``white_balance``: gains a camera's auto-exposure and auto white balance got wrong) [1, sec. 2.3.2].
    4. Noise, in digital numbers (DN, 0..255): y = 255 x + N(0, sigma_r^2 + k * 255 x), read noise
       sigma_r = ``read_noise_dn`` and photon (shot) noise of variance proportional to the signal, k =
       ``shot_noise_dn`` DN per photo-electron (the Gaussian approximation of the Poisson-Gaussian
       model) [2].
    5. Clip to [0, 255]; tone curve 255 (y / 255)^(1 / gamma) (``gamma`` > 1 brightens the mid-tones);
       round to 8 bits.
    6. JPEG: encode at ``jpeg_quality`` (OpenCV's libjpeg, 4:2:0 chroma subsampling) and decode [1, sec. 2.3.3].

    References
    ----------
    .. [1] R. Szeliski, *Computer Vision: Algorithms and Applications*, 2nd ed., Springer, 2022
       (sec. 2.3 the digital camera, sec. 3.2 linear filtering).
    .. [2] A. Foi, M. Trimeche, V. Katkovnik, K. Egiazarian, "Practical Poissonian-Gaussian noise modeling
       and fitting for single-image raw-data", IEEE Trans. Image Processing 17(10), 2008.
    """
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 image, got {a.dtype} with shape {a.shape}")
    _check(sensor)
    if sensor_is_identity(sensor):
        return rgb
    noisy = sensor.read_noise_dn > 0 or sensor.shot_noise_dn > 0
    if noisy and rng is None:
        raise ValueError("rng: expected a numpy Generator (sim.sensor_rng(seed, frame)) when sensor noise is on, "
                         "got None")
    x = a.astype(np.float32) / 255.0
    if sensor.defocus_px > 0:
        x = cv2.filter2D(x, -1, _pillbox(float(sensor.defocus_px)).astype(np.float32),
                         borderType=cv2.BORDER_REFLECT)
    if sensor.motion_blur_px > 0:
        x = cv2.filter2D(x, -1, _motion_kernel(float(sensor.motion_blur_px), float(sensor.motion_blur_deg)),
                         borderType=cv2.BORDER_REFLECT)
    H, W = x.shape[:2]
    if sensor.vignetting > 0:
        v, u = np.mgrid[0:H, 0:W].astype(np.float32)
        rho2 = ((u - (W - 1) / 2) ** 2 + (v - (H - 1) / 2) ** 2) / (((W - 1) / 2) ** 2 + ((H - 1) / 2) ** 2)
        x = x * (1.0 - float(sensor.vignetting) * rho2)[..., None]
    gains = float(sensor.exposure_gain) * np.asarray(sensor.white_balance, np.float32)
    y = x * (255.0 * gains)[None, None, :]
    if noisy:
        var = float(sensor.read_noise_dn) ** 2 + float(sensor.shot_noise_dn) * np.maximum(y, 0.0)
        y = y + rng.standard_normal(y.shape, dtype=np.float32) * np.sqrt(var)
    y = np.clip(y, 0.0, 255.0)
    if sensor.gamma != 1:
        y = 255.0 * (y / 255.0) ** (1.0 / float(sensor.gamma))
    out = np.rint(y).astype(np.uint8)
    if sensor.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, int(sensor.jpeg_quality)])
        if not ok:   # pragma: no cover - libjpeg failure
            raise OSError("JPEG encoding of a frame failed")
        out = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return out
