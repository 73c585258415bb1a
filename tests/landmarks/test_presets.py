"""DetectorParams.default() and DetectorParams.thesis(): what the thesis preset switches off."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from landmarks._detector import DetectorParams, detect_trunks

sys.path.insert(0, str(Path(__file__).parent))
from test_part2_detector import BARS, POLE, scene  # noqa: E402


def _fields(obj, prefix=""):
    """Flatten nested dataclasses into {dotted.path: value}."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            out.update(_fields(v, f"{prefix}{f.name}."))
        else:
            out[f"{prefix}{f.name}"] = v
    return out


def _diff(a, b):
    from landmarks._stages import StageParams

    fa = _fields(dataclasses.replace(a, stages=a.stages or StageParams()))
    fb = _fields(dataclasses.replace(b, stages=b.stages or StageParams()))
    return {k: (fa[k], fb[k]) for k in fa if fa[k] != fb[k]}


THESIS_CHANGES = {
    "stages.cdm.squared": True,
    "stages.cdm.normalization": "minmax",
    "stages.cdm.clip": float("inf"),
    "stages.energy.gabor.decimate": False,
    "stages.edgeflow.propagation": "2d",
    "stages.edgeflow.min_strength": 0.0,
    "stages.edgeflow.min_strength_ratio": 0.0,
    "linking.bridge_gap": 0,
    "linking.min_length": 10,
    "symmetry.color_fraction": 0.8,
    "symmetry.max_interior": 1.0,
    "symmetry.border_sides": False,
    "symmetry.extra_models": (),
    "symmetry.side_roles": False,
    "choice.side_roles": False,
    "choice.min_overlap": 0.0,
    "choice.apply_base_rule": True,
    "choice.split.enabled": False,
    "base.extend": False,
    "trim_ends": (),
    "enlarge": True,
    "verify.enabled": False,
    "pyramid.levels": (),
    "stacks.enabled": False,
}


def test_default_preset_is_the_default_constructor():
    assert DetectorParams.default() == DetectorParams()


def test_thesis_preset_differs_from_the_default_exactly_in_the_documented_fields():
    d = _diff(DetectorParams.default(), DetectorParams.thesis())
    got = {k: v[1] for k, v in d.items()}
    assert got == THESIS_CHANGES, f"thesis preset changes {got}, expected {THESIS_CHANGES}"
    doc = DetectorParams.thesis.__doc__
    missing = [k for k in THESIS_CHANGES if k not in doc]
    assert not missing, f"fields changed by the preset but not in its docstring table: {missing}"


def test_thesis_preset_keeps_the_thesis_constants():
    p = DetectorParams.thesis()
    assert (p.continuity.l_th, p.continuity.theta_th, p.continuity.cl_th, p.continuity.c_th) == (
        40.0, np.pi / 4, np.pi / 6, 1.5), p.continuity  # table 2.1
    assert p.symmetry.color_threshold == 0.4 and p.symmetry.color_fraction == 0.8, p.symmetry
    assert p.choice.base_rule_ratio == 0.5 and p.choice.apply_base_rule, p.choice
    assert p.proximity.d_th == 15.0 and p.working_width == 640, (p.proximity, p.working_width)


def test_thesis_preset_finds_the_drawn_bars_and_not_the_pole():
    trunks = sorted(detect_trunks(scene(), method="edgeflow", params=DetectorParams.thesis()),
                    key=lambda t: t.base[0])
    bases = [tuple(round(x, 1) for x in t.base) for t in trunks]
    assert len(trunks) == len(BARS), f"expected {len(BARS)} trunks, got bases {bases}"
    for (uc, w, v0, v1), t in zip(BARS, trunks):
        exp = np.array([uc - 0.5, v1 - 1])
        err = float(np.hypot(*(np.asarray(t.base) - exp)))
        assert err <= 3.0, f"base {t.base} vs expected {tuple(exp)}: {err:.1f} px > 3 px"
    assert all(abs(t.base[0] - POLE[0]) > POLE[1] for t in trunks), f"a trunk on the pole: {bases}"
