"""Odd Gabor wavelet bank of Manjunath and Ma and the Gabor-based edge energy (thesis section 2.3).

The filters are built directly in the frequency domain (Eq. 2.11 with the design of Eq. 2.13), only
their odd (imaginary, sine) part is kept, which has zero DC by construction. One real FFT per input map
is computed and reused by all orientations; banks are cached per padded image size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import scipy.fft as sfft

from ._validate import check_map

__all__ = [
    "GaborParams",
    "HysteresisParams",
    "EdgeEnergyParams",
    "manjunath_ma_design",
    "odd_gabor_frequency_response",
    "odd_gabor_kernel",
    "odd_gabor_bank",
    "gabor_responses",
    "hysteresis_energy",
    "edge_energies",
]


@dataclass(frozen=True)
class GaborParams:
    """The Manjunath-Ma odd Gabor bank (thesis section 2.3.1, Eq. 2.10-2.13).

    Attributes
    ----------
    u_low : float
        Lowest centre frequency U_l (cycles/pixel). Thesis: 0.05.
    u_high : float
        Highest centre frequency U_h (cycles/pixel). Thesis: 0.45.
    n_orientations : int
        K, orientations theta_n = n pi / K (count). Thesis: 4.
    n_scales : int
        S (count). Thesis: 2.
    scale : int
        Scale index m used for the edge energies (Eq. 2.14): the thesis sets m = 1, the larger scale
        (centre frequency U_h a^-1 = U_l = 0.05 cycles/px, a 20 px period).
    pad_sigmas : float
        The maps are reflect-padded by ``pad_sigmas`` times the largest spatial standard deviation of
        the filter before the FFT, so the circular convolution does not wrap opposite borders into each
        other (dimensionless; 0 = no padding). Not in the thesis (it uses 128x128 filters).
    workers : int
        Threads of ``scipy.fft`` (count); 2 = both cores of the target machine.
    decimate : bool
        Filter at half resolution when the filter's passband lies below 0.25 cycles/px (true for the
        larger scale: it ends near 0.05 + 5 * 0.034 = 0.22 cycles/px): the padded map is reduced by
        ``cv2.pyrDown`` (5-tap binomial, frequency response cos^4(pi f) per axis, sample i = full-res
        sample 2i), filtered at the same physical frequencies and upsampled 2x by ``cv2.pyrUp``
        (the same binomial, aligned), the bank being divided by cos^8(pi f_x) cos^8(pi f_y) so both
        binomials are undone inside the passband. 4x fewer FFT samples; differs from the
        full-resolution result by ~1-3 % RMS (tested). Not in the thesis; a speed measure.
    """

    u_low: float = 0.05
    u_high: float = 0.45
    n_orientations: int = 4
    n_scales: int = 2
    scale: int = 1
    pad_sigmas: float = 2.0
    workers: int = 2
    decimate: bool = True

    def __post_init__(self):
        if not (0.0 < self.u_low < self.u_high <= 0.5):
            raise ValueError(
                f"need 0 < u_low < u_high <= 0.5 cycles/pixel; got u_low={self.u_low}, u_high={self.u_high}."
            )
        if self.n_orientations < 1 or self.n_scales < 2:
            raise ValueError(
                f"need n_orientations >= 1 and n_scales >= 2 (Eq. 2.13 divides by S - 1); "
                f"got {self.n_orientations}, {self.n_scales}."
            )
        if not (0 <= self.scale < self.n_scales):
            raise ValueError(f"scale must be in [0, {self.n_scales - 1}]; got {self.scale}.")
        if self.pad_sigmas < 0 or self.workers < 1:
            raise ValueError("pad_sigmas must be >= 0 and workers >= 1.")


def manjunath_ma_design(params: GaborParams = GaborParams()) -> dict:
    """Scale factor and bandwidths of the Manjunath-Ma design (Eq. 2.13).

    Returns
    -------
    dict
        ``a``, ``sigma_u``, ``sigma_v`` (of the mother wavelet, cycles/px), and per scale m the lists
        ``W`` (centre frequency U_h a^-m), ``sigma_u_m``, ``sigma_v_m`` (cycles/px), ``sigma_x_m``,
        ``sigma_y_m`` (spatial, px; sigma_x = 1 / (2 pi sigma_u)).
    """
    ul, uh, k, s = params.u_low, params.u_high, params.n_orientations, params.n_scales
    ln2 = math.log(2.0)
    a = (uh / ul) ** (1.0 / (s - 1))  # Eq. 2.13
    su = (a - 1.0) * uh / ((a + 1.0) * math.sqrt(2.0 * ln2))  # Eq. 2.13
    sv = (math.tan(math.pi / (2.0 * k)) * (uh - 2.0 * ln2 * su * su / uh)
          / math.sqrt(2.0 * ln2 - (2.0 * ln2) ** 2 * su * su / (uh * uh)))  # Eq. 2.13
    ms = range(s)
    w = [uh * a ** (-m) for m in ms]  # dilation a^-m of Eq. 2.12 moves the centre to U_h a^-m
    sum_ = [su * a ** (-m) for m in ms]
    svm = [sv * a ** (-m) for m in ms]
    return {"a": a, "sigma_u": su, "sigma_v": sv, "W": w, "sigma_u_m": sum_, "sigma_v_m": svm,
            "sigma_x_m": [1.0 / (2 * math.pi * x) for x in sum_],
            "sigma_y_m": [1.0 / (2 * math.pi * x) for x in svm]}


def _odd_response(fy: np.ndarray, fx: np.ndarray, m: int, n: int, params: GaborParams) -> np.ndarray:
    d = manjunath_ma_design(params)
    theta = n * math.pi / params.n_orientations  # Eq. 2.12: theta = n pi / K
    w, su, sv = d["W"][m], d["sigma_u_m"][m], d["sigma_v_m"][m]
    c, s = math.cos(theta), math.sin(theta)

    def g(u, v):  # Eq. 2.11 (rotated): Gaussian centred at W along the orientation theta
        ur = u * c + v * s
        vr = -u * s + v * c
        return np.exp(-0.5 * (((ur - w) / su) ** 2 + (vr / sv) ** 2))

    # Odd (imaginary, sine) part of the complex filter: FT = j (G(f) - G(-f)); purely imaginary and
    # antisymmetric, hence zero at DC. The sign makes a step that rises along theta respond positively.
    h = 1j * (g(fx, fy) - g(-fx, -fy))
    return h


def odd_gabor_frequency_response(shape: tuple[int, int], m: int, n: int,
                                 params: GaborParams = GaborParams(), real_fft: bool = False) -> np.ndarray:
    """Frequency response of the odd Gabor filter g_mn^odd on an FFT grid of ``shape``.

    Parameters
    ----------
    shape : (int, int)
        ``(H, W)`` of the (padded) map.
    m, n : int
        Scale and orientation indices (Eq. 2.12).
    params : GaborParams
    real_fft : bool
        Return the ``(H, W // 2 + 1)`` half plane of ``numpy.fft.rfft2`` instead of the full plane.

    Returns
    -------
    numpy.ndarray
        complex128 response; H[0, 0] = 0 (zero DC), peak magnitude 1 at the centre frequency.
    """
    h, w = int(shape[0]), int(shape[1])
    fy = np.fft.fftfreq(h)[:, None]
    fx = (np.fft.rfftfreq(w) if real_fft else np.fft.fftfreq(w))[None, :]
    out = _odd_response(fy, fx, m, n, params)
    out[0, 0] = 0.0  # admissibility: zero DC gain (section 2.3.1); already ~0 by antisymmetry
    return out


def odd_gabor_kernel(m: int, n: int, params: GaborParams = GaborParams(), size: int = 129) -> np.ndarray:
    """Spatial odd Gabor kernel (for display and tests), centred in a ``size`` x ``size`` array."""
    hf = odd_gabor_frequency_response((size, size), m, n, params)
    k = np.real(np.fft.ifft2(hf))
    return np.fft.fftshift(k).astype(np.float32)


def _can_decimate(params: GaborParams) -> bool:
    d = manjunath_ma_design(params)
    m = params.scale
    return params.decimate and d["W"][m] + 5.0 * d["sigma_u_m"][m] < 0.25


@lru_cache(maxsize=16)
def odd_gabor_bank(shape: tuple[int, int], params: GaborParams = GaborParams(), half: bool = False) -> np.ndarray:
    """Odd filters of scale ``params.scale`` at all K orientations, rfft layout, cached per shape.

    Parameters
    ----------
    shape : (int, int)
        ``(H, W)`` of the padded map.
    params : GaborParams
    half : bool
        Sample the filters on the ``(H / 2, W / 2)`` grid of the pyrDown-reduced map (frequencies
        |f| < 0.25 cycles/px of the full grid), divided by the pyrDown and pyrUp responses.

    Returns
    -------
    numpy.ndarray
        ``(K, H', W' // 2 + 1)`` complex64 (read-only); ``H' = H / 2`` etc. when ``half``.
    """
    h, w = shape
    if half:
        fy = (np.fft.fftfreq(h // 2) * 0.5)[:, None]  # physical frequencies of the half grid
        fx = (np.fft.rfftfreq(w // 2) * 0.5)[None, :]
    else:
        fy = np.fft.fftfreq(h)[:, None]
        fx = np.fft.rfftfreq(w)[None, :]
    bank = np.stack([_odd_response(fy, fx, params.scale, n, params) for n in range(params.n_orientations)])
    if half:  # undo the cos^4 responses of the pyrDown and pyrUp binomials inside the passband
        bank = bank / np.maximum((np.cos(np.pi * fy) ** 8) * (np.cos(np.pi * fx) ** 8), 1e-3)
    bank[:, 0, 0] = 0.0  # zero DC
    bank = bank.astype(np.complex64)
    bank.setflags(write=False)
    return bank


def _pad_width(params: GaborParams) -> int:
    d = manjunath_ma_design(params)
    return int(math.ceil(params.pad_sigmas * max(d["sigma_x_m"][params.scale], d["sigma_y_m"][params.scale])))


def gabor_responses(maps, params: GaborParams = GaborParams()) -> np.ndarray:
    """Signed odd Gabor responses O_mn = I * g_mn^odd (Eq. 2.14) at scale ``params.scale``.

    Parameters
    ----------
    maps : sequence of numpy.ndarray
        One or more ``(H, W)`` maps of the same shape (intensity, colour distance map).
    params : GaborParams

    Returns
    -------
    numpy.ndarray
        ``(len(maps), K, H, W)`` float32 real responses; positive where the map rises along theta_n.

    Notes
    -----
    1. Reflect-pad every map by ``pad_sigmas`` filter standard deviations, to a fast FFT size.
    2. One real FFT per map (``scipy.fft.rfft2``, float32, ``workers`` threads).
    3. Multiply by the cached bank of K odd filters and inverse real FFT all products at once; with
       ``decimate``, only the |f| < 0.25 part of the spectrum (where the filter is non-zero) is
       inverted, on the half-size grid, and the signed responses are upsampled 2x (bicubic, sample
       2i of the full grid = sample i of the half grid).
    4. Crop the padding. The odd filter is real in space, so Real{O} is O itself (Eq. 2.14).

    References
    ----------
    Thesis section 2.3.2, Eq. 2.14, and Figure 2.11 (steps 1-2).
    """
    if isinstance(maps, np.ndarray) and maps.ndim == 2:
        maps = [maps]
    maps = [check_map(mp, f"maps[{i}]") for i, mp in enumerate(maps)]
    if not maps:
        raise ValueError("maps is empty; give at least one (H, W) map.")
    h, w = maps[0].shape
    for i, mp in enumerate(maps):
        if mp.shape != (h, w):
            raise ValueError(f"maps[{i}] has shape {mp.shape}; all maps must have shape {(h, w)}.")
    p = _pad_width(params)
    half = _can_decimate(params)
    k = params.n_orientations
    if not half:
        hp = sfft.next_fast_len(h + 2 * p, real=True)
        wp = sfft.next_fast_len(w + 2 * p, real=True)
    else:
        h2 = sfft.next_fast_len((h + 2 * p + 1) // 2, real=True)
        w2 = sfft.next_fast_len((w + 2 * p + 1) // 2, real=True)
        hp, wp = 2 * h2, 2 * w2
    top, left = p, p
    shape_f = (hp // 2, wp // 2) if half else (hp, wp)
    stack = np.empty((len(maps),) + shape_f, np.float32)
    for i, mp in enumerate(maps):
        padded = cv2.copyMakeBorder(mp, top, hp - h - top, left, wp - w - left, cv2.BORDER_REFLECT_101)
        stack[i] = cv2.pyrDown(padded) if half else padded
    spec = sfft.rfft2(stack, workers=params.workers)  # one spectrum per map, complex64
    bank = odd_gabor_bank((hp, wp), params, half=half)
    res = sfft.irfft2(spec[:, None] * bank[None], s=shape_f, workers=params.workers)
    if not half:
        return np.ascontiguousarray(res[:, :, top:top + h, left:left + w], dtype=np.float32)
    res = res.astype(np.float32, copy=False)
    # cv2.pyrUp puts half-grid sample i at full-grid sample 2i and interpolates with the binomial
    # kernel (passband response cos^4(pi f) per axis, undone in the bank); crop the padding after.
    out = np.empty((len(maps), k, h, w), np.float32)
    for i in range(len(maps)):
        for j in range(k):
            out[i, j] = cv2.pyrUp(res[i, j], dstsize=(wp, hp))[top:top + h, left:left + w]
    return out


@dataclass(frozen=True)
class HysteresisParams:
    """Hysteresis thresholding of the fused edge energy (section 2.3.2 step 4; thresholds not given).

    A pixel keeps its energy if it lies in an 8-connected region of energy > low that contains a pixel
    of energy >= high; all other energies become 0. high = max(high_ratio * r, high_floor) and
    low = low_ratio / high_ratio * high, where r is the ``reference_quantile`` quantile of the energy
    of that orientation: relative thresholds follow the image contrast, the floor keeps a flat image
    from promoting noise.

    Attributes
    ----------
    high_ratio : float
        Dimensionless, default 0.25 (of the 99th percentile).
    low_ratio : float
        Dimensionless, default 0.08.
    reference_quantile : float
        Quantile (0-1) used as the robust maximum r, default 0.99.
    high_floor : float
        Minimum high threshold in energy units (the maps are in [0, 1]), default 0.01.
    """

    high_ratio: float = 0.25
    low_ratio: float = 0.08
    reference_quantile: float = 0.99
    high_floor: float = 0.01

    def __post_init__(self):
        if not (0.0 <= self.low_ratio <= self.high_ratio):
            raise ValueError(f"need 0 <= low_ratio <= high_ratio; got {self.low_ratio}, {self.high_ratio}.")
        if not (0.0 < self.reference_quantile <= 1.0) or self.high_floor < 0:
            raise ValueError("reference_quantile must be in (0, 1] and high_floor >= 0.")


def hysteresis_energy(energy: np.ndarray, params: HysteresisParams = HysteresisParams()) -> np.ndarray:
    """Remove weak energies of one orientation by hysteresis (section 2.3.2 step 4).

    Parameters
    ----------
    energy : numpy.ndarray
        ``(H, W)`` non-negative edge energy.
    params : HysteresisParams

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32: the energy where kept, 0 elsewhere.
    """
    e = check_map(energy, "energy")
    s = max(1, int(np.sqrt(e.size / 10000.0)))  # ~10k samples suffice for the quantile
    r = float(np.quantile(e[::s, ::s], params.reference_quantile))
    high = max(params.high_ratio * r, params.high_floor)
    low = high * (params.low_ratio / params.high_ratio) if params.high_ratio > 0 else 0.0
    weak = (e > low).astype(np.uint8)
    n, labels = cv2.connectedComponents(weak, connectivity=8)
    keep = np.bincount(labels[e >= high], minlength=n) > 0
    keep[0] = False  # background label
    return e * keep.astype(np.float32)[labels]


@dataclass(frozen=True)
class EdgeEnergyParams:
    """Gabor-based edge energy (section 2.3): the bank and the hysteresis.

    Attributes
    ----------
    gabor : GaborParams
    hysteresis : HysteresisParams
    """

    gabor: GaborParams = GaborParams()
    hysteresis: HysteresisParams = HysteresisParams()


def edge_energies(intensity: np.ndarray, cdm: np.ndarray, params: EdgeEnergyParams = EdgeEnergyParams(),
                  apply_hysteresis: bool = True, return_signed: bool = True):
    """Edge energies of the intensity image and the CDM, fused and thresholded (section 2.3.2).

    Parameters
    ----------
    intensity, cdm : numpy.ndarray
        ``(H, W)`` diffused, normalised maps.
    params : EdgeEnergyParams
    apply_hysteresis : bool
        False leaves out step 4 (``"fused"`` is then absent), for callers that threshold the
        orientations themselves with :func:`hysteresis_energy`.
    return_signed : bool
        False drops ``"signed"`` and takes the magnitudes in place (saves a 2 x K x H x W buffer).

    Returns
    -------
    dict
        ``"signed"``: ``(2, K, H, W)`` signed responses (intensity, CDM); ``"intensity"``, ``"cdm"``:
        ``(K, H, W)`` edge energies |O_1n|; ``"fused_raw"``: their per-orientation sum;
        ``"fused"``: after hysteresis. All float32.

    Notes
    -----
    Figure 2.11: (1) FFT of both maps, (2) multiply by the odd filters at the larger scale and
    inverse FFT, (3) fuse by point-wise sum per orientation, (4) hysteresis per orientation.
    The thesis calls Real{O} the edge energy; we take its magnitude |O| because the odd response is
    signed (its sign is the edge polarity) and the energy of Eq. 2.15-2.24 is a non-negative strength,
    equal for theta and theta + pi.

    References
    ----------
    Thesis section 2.3.2, Eq. 2.14, Figures 2.11-2.12.
    """
    i = check_map(intensity, "intensity")
    c = check_map(cdm, "cdm", shape=i.shape)
    signed = gabor_responses([i, c], params.gabor)
    e = np.abs(signed) if return_signed else np.abs(signed, out=signed)
    fused_raw = e[0] + e[1]  # step 3: point-wise sum per orientation
    out = {"intensity": e[0], "cdm": e[1], "fused_raw": fused_raw}
    if return_signed:
        out["signed"] = signed
    if apply_hysteresis:
        out["fused"] = np.stack([hysteresis_energy(f, params.hysteresis) for f in fused_raw])  # step 4
    return out
