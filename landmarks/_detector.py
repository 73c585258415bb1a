"""The public trunk detector: part 1 stages + the perceptual grouping of thesis section 2.7."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from landmarks._asmar import AsmarParams, intensity_of, vertical_canny
from landmarks._continuity import ContinuityParams, group_continuity
from landmarks._linking import LinkingParams, link_edges
from landmarks._proximity import ProximityParams, group_proximity
from landmarks._pruning import PruningParams, prune_contours, trim_contour_ends
from landmarks._symmetry import SymmetricPair, SymmetryParams, group_symmetry
from landmarks._trunks import ChoiceParams, choose_trunks

__all__ = ["Trunk", "DetectorParams", "METHODS", "detect_trunks", "run_detector", "DetectionSteps"]

METHODS = ("edgeflow", "gabor", "asmar")


def _as_points(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 1:
        raise ValueError(f"Trunk.{name}: expected an (N, 2) array of [u, v] with N >= 1, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"Trunk.{name}: coordinates must be finite")
    return a


def _as_uv(x, name: str) -> tuple[float, float]:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.size != 2 or not np.isfinite(a).all():
        raise ValueError(f"Trunk.{name}: expected a finite [u, v] pair, got {x!r}")
    return float(a[0]), float(a[1])


@dataclass(frozen=True, eq=False)
class Trunk:
    """A detected trunk (thesis section 2.7.5.3).

    Attributes
    ----------
    base : (float, float)
        (u, v) pixels: midpoint of the bottom end points of the two side contours.
    top : (float, float)
        (u, v) pixels: midpoint of the top end points.
    left, right : ndarray (N, 2)
        Left and right side contours, (u, v) pixels ordered top to bottom.
    width : float
        Mean horizontal distance between the sides (pixels, delta_d of Eq. 2.27).
    score : float
        Symmetry strength S of the pair (Eq. 2.27, dimensionless).
    """

    base: tuple[float, float]
    top: tuple[float, float]
    left: np.ndarray = field(repr=False)
    right: np.ndarray = field(repr=False)
    width: float
    score: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "base", _as_uv(self.base, "base"))
        object.__setattr__(self, "top", _as_uv(self.top, "top"))
        object.__setattr__(self, "left", _as_points(self.left, "left"))
        object.__setattr__(self, "right", _as_points(self.right, "right"))
        w = float(self.width)
        if not np.isfinite(w) or w < 0:
            raise ValueError(f"Trunk.width: expected a finite non-negative number of pixels, got {self.width!r}")
        object.__setattr__(self, "width", w)
        s = float(self.score)
        if not np.isfinite(s):
            raise ValueError(f"Trunk.score: expected a finite number, got {self.score!r}")
        object.__setattr__(self, "score", s)

    def to_dict(self) -> dict:
        """The trunk as in ``trunkslam-detections/1`` (PROTOCOL.md)."""
        return {
            "base": [self.base[0], self.base[1]],
            "top": [self.top[0], self.top[1]],
            "width": self.width,
            "score": self.score,
            "left": self.left.tolist(),
            "right": self.right.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Trunk":
        """Inverse of :meth:`to_dict`; raises ValueError naming a missing or bad field."""
        if not isinstance(d, dict):
            raise TypeError(f"Trunk.from_dict: expected a dict, got {type(d).__name__}")
        missing = [k for k in ("base", "top", "width", "score", "left", "right") if k not in d]
        if missing:
            raise ValueError(f"Trunk.from_dict: missing field(s) {missing}; see PROTOCOL.md 'Detections'")
        return cls(d["base"], d["top"], d["left"], d["right"], d["width"], d["score"])

    @classmethod
    def from_pair(cls, p: SymmetricPair) -> "Trunk":
        return cls(p.base, p.top, p.left, p.right, p.width, p.strength)


@dataclass(frozen=True)
class DetectorParams:
    """All parameters of the detector, one frozen dataclass per stage (thesis defaults).

    Attributes
    ----------
    stages : object or None
        Part 1's parameters, passed unchanged to ``compute_stages`` (None: its defaults).
    linking, continuity, pruning, proximity, symmetry, choice
        Parameters of sections 2.7.1-2.7.5.4.
    asmar : AsmarParams
        Vertical Canny of the Asmar baseline.
    trim_ends : tuple of str
        Methods whose contour ends are cut where neither side differs, before symmetry grouping
        (an addition to the thesis, see ``landmarks._pruning.trim_contour_ends``). Default
        both of the thesis's methods: it corrects the Gabor edges that run on past a trunk's end
        (bases 5-8 px low on drawn bars without it, within 3 px with it) and brings edgeflow's
        bases on drawn bars from 3.5 to 1 px; on the seed-1 simulator runs (4 scenes, 40 frames,
        every 3rd, colour model trained on them) edgeflow was unchanged within noise (C 211 vs
        219, clean 0.60 vs 0.59 with/without).
    """

    stages: Any = None
    linking: LinkingParams = LinkingParams()
    continuity: ContinuityParams = ContinuityParams()
    pruning: PruningParams = PruningParams()
    proximity: ProximityParams = ProximityParams()
    symmetry: SymmetryParams = SymmetryParams()
    choice: ChoiceParams = ChoiceParams()
    asmar: AsmarParams = AsmarParams()
    trim_ends: tuple = ("edgeflow", "gabor")


@dataclass
class DetectionSteps:
    """Intermediate results of one detection, for the panels of figure 2.37 and for timing."""

    image: np.ndarray
    edges: np.ndarray
    linked: list = field(default_factory=list)
    continuity: list = field(default_factory=list)
    pruned: list = field(default_factory=list)
    proximity: list = field(default_factory=list)
    symmetric: list = field(default_factory=list)
    trunks: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    stages: Any = None


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    return method


def run_detector(image, *, method: str = "edgeflow", color_model=None, params: DetectorParams | None = None) -> DetectionSteps:
    """Run the detector and keep every grouping step (see :func:`detect_trunks`)."""
    from landmarks._validate import check_image

    _check_method(method)
    p = params or DetectorParams()
    if not isinstance(p, DetectorParams):
        raise TypeError(f"params: expected a DetectorParams, got {type(p).__name__}")
    rgb = check_image(image, "image")
    t = {}
    t0 = time.perf_counter()
    if method == "asmar":
        I = intensity_of(rgb)
        edges = vertical_canny(I, p.asmar)
        stages = None
        cdm = mi = mc = energy = None
    else:
        from landmarks._stages import compute_stages

        stages = compute_stages(rgb, color_model=color_model, params=p.stages)
        edges = stages.edgeflow_edges if method == "edgeflow" else stages.gabor_edges
        cdm, mi, mc, energy = stages.cdm, stages.mask_intensity, stages.mask_cdm, stages.vertical_energy
    t["edges_ms"] = (time.perf_counter() - t0) * 1e3
    steps = DetectionSteps(image=rgb, edges=edges, stages=stages)
    t1 = time.perf_counter()
    steps.linked = link_edges(edges, p.linking)  # 2.7.1
    t["linking_ms"] = (time.perf_counter() - t1) * 1e3
    t1 = time.perf_counter()
    if method == "asmar":
        cont = ContinuityParams(**{**p.continuity.__dict__, "verify": False})
        steps.continuity = group_continuity(steps.linked, params=cont)  # 2.7.2, geometry only
        steps.pruned = steps.continuity  # no Gabor pruning
        steps.proximity = steps.continuity  # no proximity grouping
        sym = SymmetryParams(**{**p.symmetry.__dict__, "use_color": False, "use_masks": False})
        t["continuity_ms"] = (time.perf_counter() - t1) * 1e3
        t1 = time.perf_counter()
        steps.symmetric = group_symmetry(steps.proximity, params=sym)
    else:
        steps.continuity = group_continuity(steps.linked, cdm, mi, mc, p.continuity)  # 2.7.2
        t["continuity_ms"] = (time.perf_counter() - t1) * 1e3
        t1 = time.perf_counter()
        steps.pruned = prune_contours(steps.continuity, energy, p.pruning)  # 2.7.3
        steps.proximity = group_proximity(steps.pruned, cdm, mi, mc, p.proximity)  # 2.7.4
        if method in p.trim_ends:
            steps.proximity = trim_contour_ends(
                steps.proximity, [cdm, stages.intensity], min_length=p.linking.min_length
            )
        t["prune_proximity_ms"] = (time.perf_counter() - t1) * 1e3
        t1 = time.perf_counter()
        steps.symmetric = group_symmetry(steps.proximity, cdm, mi, mc, p.symmetry)  # 2.7.5
    t["symmetry_ms"] = (time.perf_counter() - t1) * 1e3
    t1 = time.perf_counter()
    steps.trunks = [Trunk.from_pair(q) for q in choose_trunks(steps.symmetric, p.choice)]  # 2.7.5.4
    t["choice_ms"] = (time.perf_counter() - t1) * 1e3
    t["total_ms"] = (time.perf_counter() - t0) * 1e3
    steps.timings = t
    return steps


def detect_trunks(image, *, method: str = "edgeflow", color_model=None, params: DetectorParams | None = None) -> list[Trunk]:
    """Detect tree trunks in an RGB image (thesis chapter 2).

    Parameters
    ----------
    image : ndarray (H, W, 3)
        RGB, uint8 or float in [0, 1] (OpenCV reads BGR: convert first).
    method : {"edgeflow", "gabor", "asmar"}
        Quasi-vertical edges by the Modified Edge Flow (2.4.2) or the Gabor detector (2.5), each
        followed by the full grouping of 2.7; or the Asmar et al. baseline (1.3, 3.2): vertical
        Canny on intensity, continuity and symmetry on geometry only, same trunk choice.
    color_model : ColorModel, optional
        Tree colour model (default: ``ColorModel.default()``). Unused by ``"asmar"``.
    params : DetectorParams, optional

    Returns
    -------
    list of Trunk
        Sorted left to right by base u; empty when no trunk is found.

    Notes
    -----
    1. Part 1 (``compute_stages``): colour distance map, Gabor energies, edge maps, edge masks.
    2. Edge linking (2.7.1).
    3. Continuity grouping with regional verification (2.7.2).
    4. Gabor-based pruning (2.7.3).
    5. Proximity grouping (2.7.4).
    6. Symmetry grouping with the colour check and edge masks (2.7.5.1-2.7.5.3).
    7. Trunk choice (2.7.5.4).

    References
    ----------
    Ali (2010), chapter 2 (figure 2.37 shows the steps); Asmar et al. as described in 1.3 and 3.2.
    """
    return run_detector(image, method=method, color_model=color_model, params=params).trunks
