"""The colour check's extra tree colours (SymmetryParams.extra_models; not in the thesis:
extra_models=() is the thesis's colour check of 2.7.5.2 with the detector's colour model alone)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from landmarks._color import ColorModel, color_distance_map
from landmarks._detector import DetectorParams, run_detector
from landmarks._symmetry import SymmetryParams
from landmarks._symmetry_checks import _extra_models

# a pine bark of the lowcontrast scene's model (its component of mean 101 / 56 / 43 in RGB) that the
# shipped model rates above the colour check's threshold 0.4
PINE = np.array([101.0, 56.0, 43.0]) / 255
BLUE = np.array([0.2, 0.3, 0.8])
BAR = (300, 30, 90, 400)  # u0, width, v top, v end (exclusive)


def scene(colour, seed: int = 0, H: int = 480, W: int = 640) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.empty((H, W, 3), np.float32)
    img[:] = (0.45, 0.62, 0.35)  # grass
    img[:200] = (0.62, 0.75, 0.9)  # sky
    img += rng.normal(0, 0.02, img.shape).astype(np.float32)
    u0, w, v0, v1 = BAR
    rows = np.arange(v1 - v0)[:, None, None]
    img[v0:v1, u0:u0 + w] = colour + rng.normal(0, 0.02, (v1 - v0, w, 1)) + 0.02 * np.sin(rows / 3.0)
    return np.clip(img, 0, 1)


def thesis() -> DetectorParams:
    d = DetectorParams()
    return replace(d, symmetry=replace(d.symmetry, extra_models=()))


def test_a_bar_of_pine_bark_outside_the_shipped_model_is_accepted_with_the_extra_colours():
    img = scene(PINE)
    u0, w, v0, v1 = BAR
    cdm = color_distance_map(img)
    med = float(np.median(cdm[v0 + 10:v1 - 10, u0 + 3:u0 + w - 3]))
    assert med > 0.4, f"precondition: the shipped model must rate the bar above 0.4, median {med:.2f}"
    assert run_detector(img, params=thesis()).trunks == [], "the thesis's check (extra_models=()) rejects it"
    trunks = run_detector(img).trunks
    assert len(trunks) == 1, f"expected the bar, got {len(trunks)} trunks"
    exp = (u0 + (w - 1) / 2, v1 - 1)
    err = float(np.hypot(trunks[0].base[0] - exp[0], trunks[0].base[1] - exp[1]))
    assert err <= 3.0, f"base {trunks[0].base}, expected {exp} within 3 px ({err:.1f})"


def test_a_blue_pole_stays_rejected():
    assert run_detector(scene(BLUE)).trunks == [], "a non-bark colour must fail the colour check"


def test_the_scene_model_itself_is_not_counted_twice():
    lc = ColorModel.for_scene("lowcontrast")
    assert _extra_models(("lowcontrast",), lc) == []
    assert _extra_models(("lowcontrast",), ColorModel.default()) == [lc]
    assert _extra_models((lc,), None) == [lc]


def test_extra_models_are_checked():
    with pytest.raises(TypeError, match="SymmetryParams.extra_models"):
        SymmetryParams(extra_models=["lowcontrast"])
    with pytest.raises(ValueError, match="SymmetryParams.extra_sigma"):
        SymmetryParams(extra_sigma=-1.0)
    with pytest.raises(ValueError, match="scene_color_nosuchscene"):
        _extra_models(("nosuchscene",))
    with pytest.raises(TypeError, match="SymmetryParams.extra_models"):
        _extra_models((3,))
