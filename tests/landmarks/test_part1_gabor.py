"""Manjunath-Ma odd Gabor bank (2.3.1, Eq. 2.10-2.13), edge energies and hysteresis (2.3.2),
Perona-Malik diffusion (2.1, [56])."""

import math

import cv2
import numpy as np
import pytest

from landmarks import DiffusionParams, GaborParams, HysteresisParams, anisotropic_diffusion, edge_energies
from landmarks._gabor import (
    gabor_responses, hysteresis_energy, manjunath_ma_design, odd_gabor_frequency_response, odd_gabor_kernel)

P = GaborParams()


def test_design_follows_eq_2_13():
    d = manjunath_ma_design(P)
    assert d["a"] == pytest.approx(9.0)  # (0.45 / 0.05)^(1 / (2 - 1))
    assert d["sigma_u"] == pytest.approx(8 * 0.45 / (10 * math.sqrt(2 * math.log(2))))
    assert d["W"] == pytest.approx([0.45, 0.05])


@pytest.mark.parametrize("m", [0, 1])
@pytest.mark.parametrize("n", range(4))
def test_zero_dc_and_peak_at_own_orientation_and_frequency(m, n):
    size = 256
    h = odd_gabor_frequency_response((size, size), m, n, P)
    assert h[0, 0] == 0 and np.abs(h.real).max() == 0, "odd filter: purely imaginary, zero DC"
    k = odd_gabor_kernel(m, n, P, size=129)
    assert abs(k.sum()) < 1e-5 * np.abs(k).sum(), "spatial kernel must sum to zero"
    fy = np.fft.fftfreq(size)[:, None] * np.ones((1, size))
    fx = np.fft.fftfreq(size)[None, :] * np.ones((size, 1))
    iy, ix = np.unravel_index(np.argmax(np.abs(h)), h.shape)
    f_peak = np.array([fx[iy, ix], fy[iy, ix]])
    theta = n * math.pi / 4
    w = manjunath_ma_design(P)["W"][m]
    f_own = w * np.array([math.cos(theta), math.sin(theta)])
    # the smaller scale (W = 0.45, sigma_u = 0.31) is so wide that subtracting G(-f) moves the odd
    # filter's peak by ~0.01 cycles/px; the larger scale peaks on the grid point nearest W
    tol = 1.5 / size if m == 1 else 0.02
    assert min(np.linalg.norm(f_peak - f_own), np.linalg.norm(f_peak + f_own)) <= tol, (f_peak, f_own)


def _grating(theta, f, size=160):
    v, u = np.mgrid[0:size, 0:size].astype(np.float32)
    return (0.5 + 0.4 * np.sin(2 * np.pi * f * (u * math.cos(theta) + v * math.sin(theta)))).astype(np.float32)


def test_responses_are_largest_for_own_orientation_and_frequency():
    """Energy of each larger-scale filter over gratings: maximal at its own theta and at U_l."""
    thetas = [n * math.pi / 4 for n in range(4)]
    freqs = [0.02, 0.05, 0.1, 0.2]
    energy = np.zeros((4, 4, len(freqs)))  # filter n, grating orientation, grating frequency
    for t, th in enumerate(thetas):
        for j, f in enumerate(freqs):
            r = gabor_responses([_grating(th, f)], P)[0]
            energy[:, t, j] = np.sqrt((r[:, 30:-30, 30:-30] ** 2).mean(axis=(1, 2)))
    for n in range(4):
        t_best, j_best = np.unravel_index(np.argmax(energy[n]), energy[n].shape)
        assert (t_best, freqs[j_best]) == (n, 0.05), f"filter {n} peaks at {t_best}, {freqs[j_best]}"
        # orientation selectivity at the own frequency
        assert energy[n, n, 1] > 2 * np.delete(energy[n, :, 1], n).max()


def test_step_sign_and_decimated_filtering_match_full_resolution():
    img = np.zeros((96, 128), np.float32)
    img[:, 64:] = 1.0  # rises along +u
    r = gabor_responses([img], P)[0]
    assert r[0, 48, 63] > 0.3 and r[0, 48, 64] > 0.3, "theta = 0 responds positively to a rising step"
    assert np.abs(r[2, 20:-20, 20:-20]).max() < 0.05 * r[0].max(), "theta = 90 deg ignores a vertical step"
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.random((120, 150)).astype(np.float32), (0, 0), 1.5)
    a = gabor_responses([tex], P)
    b = gabor_responses([tex], GaborParams(decimate=False))
    rel = np.sqrt(np.mean((a - b) ** 2) / np.mean(b ** 2))
    print("decimated vs full relative RMS", rel)
    assert rel < 0.03


def test_constant_map_has_no_energy():
    e = edge_energies(np.full((64, 64), 0.7, np.float32), np.full((64, 64), 0.2, np.float32))
    assert np.abs(e["signed"]).max() < 1e-5 and not e["fused"].any()


def test_hysteresis_keeps_weak_energy_connected_to_strong_and_drops_isolated_weak():
    e = np.zeros((40, 40), np.float32)
    e[5:30, 10] = 0.2  # weak line ...
    e[28, 10] = 1.0  # ... touching one strong pixel
    e[5:30, 30] = 0.2  # weak line alone
    out = hysteresis_energy(e, HysteresisParams(high_ratio=0.5, low_ratio=0.1, reference_quantile=1.0))
    assert (out[5:30, 10] > 0).all() and not out[:, 30].any()
    np.testing.assert_array_equal(out[5:30, 10], e[5:30, 10])


def test_diffusion_conserves_mean_smooths_noise_keeps_edges():
    rng = np.random.default_rng(0)
    img = np.zeros((60, 60), np.float32)
    img[:, 30:] = 1.0
    noisy = img + rng.normal(0, 0.05, img.shape).astype(np.float32)
    out = anisotropic_diffusion(noisy, DiffusionParams(iterations=10))
    assert out.mean() == pytest.approx(noisy.mean(), abs=1e-5), "zero-flux scheme conserves the mean"
    assert out[:, 5:25].std() < 0.6 * noisy[:, 5:25].std()
    gauss = cv2.GaussianBlur(noisy, (0, 0), 2.0)
    assert (out[:, 31] - out[:, 28]).mean() > (gauss[:, 31] - gauss[:, 28]).mean(), "edge kept sharper than blur"
    assert (anisotropic_diffusion(noisy, DiffusionParams(iterations=0)) == noisy).all()
    with pytest.raises(ValueError, match="step must be in"):
        DiffusionParams(step=0.5)
