"""The public trunk detector: part 1 stages + the perceptual grouping of thesis section 2.7."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from landmarks._asmar import AsmarParams, intensity_of, vertical_canny
from landmarks._base import BaseParams, extend_bases
from landmarks._continuity import ContinuityParams, group_continuity
from landmarks._linking import LinkingParams, link_edges
from landmarks._proximity import ProximityParams, group_proximity
from landmarks._pruning import PruningParams, prune_contours, trim_contour_ends
from landmarks._pyramid import PyramidParams, coarse_widths, merge_levels
from landmarks._stacks import StackParams, add_stacked, stacked_pairs
from landmarks._symmetry import SymmetricPair, SymmetryParams, group_symmetry
from landmarks._trunks import ChoiceParams, choose_trunks, split_trunks
from landmarks._verify import VerifyParams, verify_trunks

__all__ = ["Trunk", "DetectorParams", "METHODS", "detect_trunks", "run_detector", "DetectionSteps",
           "to_working_resolution"]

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
        """The trunk as in ``trunkslam-detections/1`` (docs/formats.md)."""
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
            raise ValueError(f"Trunk.from_dict: missing field(s) {missing}; see docs/formats.md 'Detections'")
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
    background_model : ColorModel or None
        Mixture of background colours (sky, ground, foliage; not in the thesis). When given, the
        colour check of 2.7.5.2 counts a pixel as tree-coloured only if, besides its colour distance
        below the threshold, its colour is more likely under the tree model than under this one
        (``landmarks._color.background_wins``, log-likelihood ratio above ``background_margin``).
        None (default) is the thesis's check. Not used by ``"asmar"``.
    background_margin : float
        Margin of that likelihood ratio (nats).
    base : BaseParams
        Base refinement after the trunk choice (``landmarks._base.extend_bases``, not in the
        thesis; on by default, ``BaseParams(extend=False)`` is the thesis's base). Not applied to
        ``"asmar"``, the thesis's comparison method.
    trim_threshold : float
        Difference across a contour (map units) below which a row at a contour end is trimmed
        (``threshold`` of ``trim_contour_ends``; 0.04).
    trim_min_piece : int
        ``min_piece`` of ``trim_contour_ends`` (pixels): short, isolated runs of differing rows at a
        contour end are trimmed as well (0: off).
    trim_relative : float
        ``relative`` of ``trim_contour_ends``: a row differs only if its difference is also at least
        this fraction of the contour's median difference in the same map (0.15; 0: off).
    working_width : int or None
        Width (pixels) at which the detector works; the image is resized to it, keeping the aspect
        ratio, and the trunks are mapped back to the input's pixels. Thesis 2.1 step 1 resizes to
        640x480, the size every pixel parameter (filter scales, 15 px proximity, 30 px symmetry length,
        band widths) is set for. None works at the input size.
    enlarge : bool
        An input narrower than ``working_width`` is enlarged to it (True, thesis 2.1 step 1) or
        worked on at its own size (False, the default; only larger inputs are shrunk). Enlarging
        adds no detail; it makes every trunk wider in pixels than the grouping's pixel constants
        expect, and costs the square of the factor in time.
    verify : VerifyParams
        Learned verification of the chosen trunks by their regional attributes
        (``landmarks._verify``, not in the thesis; ``VerifyParams(enabled=False)`` is the thesis).
    pyramid : PyramidParams
        Coarse levels for wide trunks (``landmarks._pyramid``, not in the thesis;
        ``PyramidParams(levels=())`` is the thesis): the detector also runs at a fraction of the
        working width, within a pixel budget, and the coarse trunks replace the fine ones they
        overlap. Not applied to ``"asmar"``.
    presmooth : float
        When shrinking by a factor s > 1, a Gaussian of sigma = presmooth * (s - 1) input pixels is
        applied first (anti-aliasing; 0.5 (s - 1) is close to the ideal decimation filter for the
        bilinear resampling that follows, and 0 for s <= 1). Enlarging (a smaller input) uses bilinear
        interpolation alone, which adds no aliasing.
    trim_ends : tuple of str
        Methods whose contour ends are cut where neither side differs, before symmetry grouping
        (an addition to the thesis, see ``landmarks._pruning.trim_contour_ends``): it stops the edges
        that run on past a trunk's end, which put bases several pixels low.
    stacks : StackParams
        Trunks made of stacked pairs of short side pieces, added after the trunk choice where no
        chosen trunk is (``landmarks._stacks``, not in the thesis; ``StackParams(enabled=False)`` is
        the thesis). Not applied to ``"asmar"``.
    """

    stages: Any = None
    linking: LinkingParams = LinkingParams()
    continuity: ContinuityParams = ContinuityParams()
    pruning: PruningParams = PruningParams()
    proximity: ProximityParams = ProximityParams()
    symmetry: SymmetryParams = SymmetryParams()
    choice: ChoiceParams = ChoiceParams()
    asmar: AsmarParams = AsmarParams()
    background_model: Any = None
    background_margin: float = 0.0  # nats
    base: BaseParams = BaseParams()
    trim_ends: tuple = ("edgeflow", "gabor")
    trim_threshold: float = 0.04  # map units ([0, 1])
    trim_min_piece: int = 8  # pixels
    trim_relative: float = 0.15  # dimensionless
    working_width: int | None = 640  # pixels
    enlarge: bool = False
    presmooth: float = 0.5  # dimensionless (Gaussian sigma per unit of shrink factor - 1)
    verify: VerifyParams = VerifyParams()
    pyramid: PyramidParams = PyramidParams()
    stacks: StackParams = StackParams()

    @classmethod
    def default(cls) -> "DetectorParams":
        """The detector's defaults (``DetectorParams()``): the thesis plus the additions of each stage."""
        return cls()

    @classmethod
    def thesis(cls) -> "DetectorParams":
        """The detector as chapter 2 of the thesis gives it: every addition off, the thesis's constants.

        Returns
        -------
        DetectorParams
            Differs from :meth:`default` in these fields (default -> thesis, section):

            ============================================  ====================  ==================  =============
            field                                         default               thesis              thesis
            ============================================  ====================  ==================  =============
            stages.cdm.squared                            False                 True                Eq. 2.8
            stages.cdm.normalization                      "fixed"               "minmax"            2.2.2
            stages.cdm.clip                               6.0                   inf (no clip)       2.2.2
            stages.energy.gabor.decimate                  True                  False               2.3.2
            stages.edgeflow.propagation                   "rows"                "2d"                2.4.1.3
            stages.edgeflow.min_strength                  0.05                  0.0                 2.4.2 step 3
            stages.edgeflow.min_strength_ratio            0.15                  0.0                 2.4.2 step 3
            linking.bridge_gap                            2                     0                   2.7.1
            linking.min_length                            6                     10                  2.7.1 (no number)
            symmetry.color_fraction                       0.7                   0.8                 2.7.5.2
            symmetry.max_interior                         0.4                   1.0 (off)           2.7.5.2
            symmetry.border_sides                         True                  False               2.7.5
            symmetry.extra_models                         ("lowcontrast",)      ()                  2.7.5.2
            symmetry.side_roles                           True                  False               2.7.5.3
            choice.side_roles                             True                  False               2.7.5.4 (3)
            choice.min_overlap                            0.5                   0.0                 2.7.5.4 (2)
            choice.apply_base_rule                        False                 True                2.7.5.4
            choice.split.enabled                          True                  False               2.7.5.4
            base.extend                                   True                  False               2.7.5.3
            trim_ends                                     ("edgeflow", "gabor") ()                  2.7.4-2.7.5
            verify.enabled                                True                  False               2.7.5.2
            enlarge                                       False                 True                2.1 step 1
            pyramid.levels                                (0.5, 0.25)           ()                  2.1 step 1
            stacks.enabled                                True                  False               2.7.5
            ============================================  ====================  ==================  =============

            ``background_model`` is None in both. Every other field keeps its default: either the
            thesis gives that value (table 2.1, the 15 px of 2.7.4, the seven constraints of 2.7.5.1,
            Eq. 2.27, the 1/10 selection, the 0.4 colour threshold, o = 1 and w = 3 of 2.6.2, the
            Gabor bank of 2.3.1, the 640 px width of 2.1 step 1), or it gives none and the default is
            the implementation's choice (the Perona-Malik constants, the hysteresis thresholds, the
            DooG scales, the pruning ratio, the "minimal" differences of
            2.7.5.4, the ratio of its last heuristic).

        Notes
        -----
        Readings where the thesis is ambiguous:

        1. Colour distance map (2.2.2): Eq. 2.8 as printed, the squared Mahalanobis distance, not
           clipped, then min-max normalised per image after the morphology and the diffusion
           ("the resulting CDM is normalized to the range [0, 1]"); the 0.4 threshold of 2.7.5.2 is
           then a fraction of each image's range.
        2. Edge flow (2.4.2 step 3): edges at every meeting of opposing non-zero flows, no strength
           threshold; the propagation of 2.4.1.3 run on the full flow vectors (``"2d"``).
        3. Gabor energies (2.3.2): the bank applied at full resolution (``decimate`` is a speed
           measure); the reflect padding against wrap-around is kept (the thesis filters in the
           frequency domain without saying how the borders are treated).
        4. Table 2.4 (2.7.4): as its text's example reads (``ProximityParams.table = "text"``); the
           printed table contradicts that example.
        5. Selection (2.7.5.3): within 1/10 of the best strength of both contours of the pair
           (``select_both``); each equivalence set represented by its mutually maximal pair; base and
           top from the sides of the potential trunk region, i.e. the extended contours of 2.7.5.2
           (``base_from_extended``).
        6. Trunk choice (2.7.5.4): heuristic 2 on any shared row, heuristic 3 on any shared contour,
           the base rule with half the longest trunk's length.
        7. Edge-mask tables 2.5-2.7 (2.7.5.2): table 2.5 with rows = the left side S1, as the text
           reads (a negative left side and a positive right side accept; a positive left side
           rejects); table 2.7 with rows = the intensity decision, columns = the colour decision. As
           printed, 2.7 rejects a pair only when its colour decision is unknown, or a colour reject
           meets an intensity unknown (``landmarks._symmetry_checks``).
        """
        from landmarks._color import CDMParams
        from landmarks._edgeflow import EdgeFlowParams
        from landmarks._gabor import EdgeEnergyParams, GaborParams
        from landmarks._stages import StageParams
        from landmarks._trunks import SplitParams

        stages = StageParams(
            cdm=CDMParams(squared=True, normalization="minmax", clip=float("inf")),
            energy=EdgeEnergyParams(gabor=GaborParams(decimate=False)),
            edgeflow=EdgeFlowParams(propagation="2d", min_strength=0.0, min_strength_ratio=0.0),
        )
        return cls(
            stages=stages,
            linking=LinkingParams(min_length=10, bridge_gap=0),
            symmetry=SymmetryParams(color_fraction=0.8, max_interior=1.0, border_sides=False, extra_models=(),
                                    side_roles=False),
            choice=ChoiceParams(side_roles=False, min_overlap=0.0, apply_base_rule=True,
                                split=SplitParams(enabled=False)),
            base=BaseParams(extend=False),
            trim_ends=(),
            verify=VerifyParams(enabled=False),
            enlarge=True,
            pyramid=PyramidParams(levels=()),
            stacks=StackParams(enabled=False),
        )

    def __post_init__(self) -> None:
        w = self.working_width
        if w is not None and (not isinstance(w, (int, np.integer)) or isinstance(w, bool) or w < 16):
            raise ValueError(f"DetectorParams.working_width: expected None or an integer >= 16 (pixels), got {w!r}")
        if not (np.isfinite(self.presmooth) and self.presmooth >= 0):
            raise ValueError(f"DetectorParams.presmooth: expected a finite number >= 0, got {self.presmooth!r}")
        if not isinstance(self.base, BaseParams):
            raise TypeError(f"DetectorParams.base: expected a BaseParams, got {type(self.base).__name__}; "
                            "use BaseParams(extend=False) for the thesis's base")
        from landmarks._color import ColorModel   # lazily, as in run_detector

        if self.background_model is not None and not isinstance(self.background_model, ColorModel):
            raise TypeError(f"DetectorParams.background_model: expected None or a ColorModel, got "
                            f"{type(self.background_model).__name__}")
        if not np.isfinite(self.background_margin):
            raise ValueError(f"DetectorParams.background_margin: expected a finite number (nats), got "
                             f"{self.background_margin!r}")


@dataclass
class DetectionSteps:
    """Intermediate results of one detection, for the panels of figure 2.37 and for timing.

    ``image`` and ``trunks`` are in the input's pixels; ``work_image``, ``edges``, the contours of
    every grouping step and ``work_trunks`` are at the working resolution, ``scale`` = (sx, sy) the
    working size divided by the input size. ``proximity`` holds the contours after proximity
    grouping and contour-end trimming (the input of symmetry grouping), ``untrimmed`` the same
    before trimming. ``chosen`` holds the chosen trunks (pairs) before the learned verification and
    ``probability`` its probability for each (None when it did not run). ``work_trunks`` are the
    finest level's; ``trunks`` include the coarse levels' (``DetectorParams.pyramid``).
    """

    image: np.ndarray
    edges: np.ndarray
    linked: list = field(default_factory=list)
    continuity: list = field(default_factory=list)
    pruned: list = field(default_factory=list)
    proximity: list = field(default_factory=list)
    untrimmed: list = field(default_factory=list)
    symmetric: list = field(default_factory=list)
    trunks: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    stages: Any = None
    work_image: Any = None
    work_trunks: list = field(default_factory=list)
    scale: tuple = (1.0, 1.0)
    chosen: list = field(default_factory=list)
    probability: Any = None


def to_working_resolution(rgb: np.ndarray, width: int | None, presmooth: float = 0.5):
    """Resize an image to the detector's working width (thesis 2.1 step 1), keeping the aspect ratio.

    Parameters
    ----------
    rgb : ndarray (H, W, 3) float32
    width : int or None
        Target width in pixels (None: unchanged).
    presmooth : float
        Anti-aliasing Gaussian sigma per unit of shrink factor minus one (input pixels).

    Returns
    -------
    (ndarray, (float, float))
        The resized image and (sx, sy) = new size / input size.

    Notes
    -----
    1. s = W / width; if s == 1 the image is returned unchanged.
    2. If s > 1 (shrinking), Gaussian blur with sigma = presmooth (s - 1) input pixels.
    3. Bilinear resize to (width, round(H / s)); a point maps as u' = (u + 0.5) sx - 0.5.
    """
    import cv2

    H, W = rgb.shape[:2]
    if width is None or width == W:
        return rgb, (1.0, 1.0)
    h = max(16, int(round(H * width / W)))
    s = W / width
    src = rgb
    if s > 1 and presmooth > 0:
        sigma = presmooth * (s - 1)
        src = cv2.GaussianBlur(rgb, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT)
    out = cv2.resize(src, (int(width), h), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(out, dtype=np.float32), (width / W, h / H)


def _map_back(t: Trunk, scale: tuple) -> Trunk:
    """A trunk found at the working resolution in input pixels (inverse of u' = (u + 0.5) s - 0.5)."""
    sx, sy = scale
    if sx == 1.0 and sy == 1.0:
        return t
    k = np.array([sx, sy])

    def back(a):
        return (np.asarray(a, dtype=np.float64) + 0.5) / k - 0.5

    return Trunk(back(t.base), back(t.top), back(t.left), back(t.right), t.width / sx, t.score)


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    return method


def run_detector(image, *, method: str = "edgeflow", color_model=None, params: DetectorParams | None = None,
                 all_stages: bool = False) -> DetectionSteps:
    """Run the detector and keep every grouping step (see :func:`detect_trunks`).

    Part 1 computes only the edge map the method uses (``compute_stages(..., edges=(method,))``);
    ``all_stages=True`` computes both, for the panels of ``trunkslam detect --stages``. The
    detections do not depend on it."""
    from landmarks._validate import check_image

    _check_method(method)
    p = params or DetectorParams()
    if not isinstance(p, DetectorParams):
        raise TypeError(f"params: expected a DetectorParams, got {type(p).__name__}")
    rgb_in = check_image(image, "image")
    t = {}
    t0 = time.perf_counter()
    width = p.working_width
    if width is not None and not p.enlarge and rgb_in.shape[1] < width:
        width = None  # a narrow input is not enlarged (DetectorParams.enlarge)
    rgb, scale = to_working_resolution(rgb_in, width, p.presmooth)  # thesis 2.1 step 1
    if method == "asmar":
        I = intensity_of(rgb)
        edges = vertical_canny(I, p.asmar)
        stages = None
        cdm = mi = mc = energy = None
    else:
        from landmarks._stages import compute_stages

        stages = compute_stages(rgb, color_model=color_model, params=p.stages,
                                edges=("edgeflow", "gabor") if all_stages else (method,))
        edges = stages.edgeflow_edges if method == "edgeflow" else stages.gabor_edges
        cdm, mi, mc, energy = stages.cdm, stages.mask_intensity, stages.mask_cdm, stages.vertical_energy
    t["edges_ms"] = (time.perf_counter() - t0) * 1e3
    steps = DetectionSteps(image=rgb_in, edges=edges, stages=stages, work_image=rgb, scale=scale)
    t1 = time.perf_counter()
    steps.linked = link_edges(edges, p.linking)  # 2.7.1
    t["linking_ms"] = (time.perf_counter() - t1) * 1e3
    t1 = time.perf_counter()
    if method == "asmar":
        cont = ContinuityParams(**{**p.continuity.__dict__, "verify": False})
        steps.continuity = group_continuity(steps.linked, params=cont)  # 2.7.2, geometry only
        steps.pruned = steps.continuity  # no Gabor pruning
        steps.proximity = steps.continuity  # no proximity grouping
        steps.untrimmed = steps.proximity
        # geometry only, and the thesis's per-contour selection: side roles would let the
        # background between two trunks through where no colour check removes it (forest seed 2: asmar
        # false alarms 25.5 -> 57.1 %)
        sym = SymmetryParams(**{**p.symmetry.__dict__, "use_color": False, "use_masks": False, "side_roles": False})
        t["continuity_ms"] = (time.perf_counter() - t1) * 1e3
        t1 = time.perf_counter()
        steps.symmetric = group_symmetry(steps.proximity, params=sym)
    else:
        steps.continuity = group_continuity(steps.linked, cdm, mi, mc, p.continuity)  # 2.7.2
        t["continuity_ms"] = (time.perf_counter() - t1) * 1e3
        t1 = time.perf_counter()
        steps.pruned = prune_contours(steps.continuity, energy, p.pruning)  # 2.7.3
        steps.proximity = group_proximity(steps.pruned, cdm, mi, mc, p.proximity)  # 2.7.4
        steps.untrimmed = steps.proximity
        if method in p.trim_ends:
            steps.proximity = trim_contour_ends(
                steps.proximity, [cdm, stages.intensity], threshold=p.trim_threshold,
                min_length=p.linking.min_length, min_piece=p.trim_min_piece,
                relative=p.trim_relative,
            )
        t["prune_proximity_ms"] = (time.perf_counter() - t1) * 1e3
        t1 = time.perf_counter()
        cdm_check = cdm
        if p.background_model is not None:
            from landmarks._color import ColorModel, background_wins

            tree = color_model if color_model is not None else ColorModel.default()
            bg = background_wins(rgb, tree, p.background_model, p.background_margin)
            cdm_check = np.where(bg, np.float32(1.0), cdm)  # background-coloured: fails the colour check
        steps.symmetric = group_symmetry(steps.proximity, cdm_check, mi, mc, p.symmetry, rgb, color_model)  # 2.7.5
    t["symmetry_ms"] = (time.perf_counter() - t1) * 1e3
    t1 = time.perf_counter()
    # asmar: the thesis's rules (heuristic 3 on any shared contour, heuristic 2 on any shared row)
    choice = replace(p.choice, side_roles=False, min_overlap=0.0) if method == "asmar" else p.choice
    chosen = choose_trunks(steps.symmetric, choice)  # 2.7.5.4
    if method != "asmar" and method in p.choice.split.methods and p.choice.split.enabled:  # not in the thesis
        chosen = split_trunks(chosen, edges, cdm, p.choice.split, mi, mc, p.symmetry)  # landmarks._trunks
    if method != "asmar" and p.stacks.enabled:  # not in the thesis (landmarks._stacks)
        stacked = stacked_pairs(steps.continuity, steps.proximity, cdm_check, mi, mc, p.stacks, p.symmetry)
        chosen = add_stacked(chosen, stacked, p.choice)
    if method != "asmar" and p.base.extend:
        chosen = extend_bases(chosen, cdm, stages.intensity, p.base, image=stages.image)  # not in the thesis (landmarks._base)
    steps.chosen = chosen
    if method in p.verify.methods and p.verify.enabled:  # not in the thesis (landmarks._verify)
        chosen, steps.probability = verify_trunks(chosen, stages.image, cdm, stages.intensity, edges, p.verify)
    steps.work_trunks = [Trunk.from_pair(q) for q in chosen]
    steps.trunks = [_map_back(q, scale) for q in steps.work_trunks]
    if method != "asmar":  # not in the thesis (landmarks._pyramid)
        for w in coarse_widths(rgb.shape[:2], p.pyramid):
            sub = replace(p, working_width=w, pyramid=replace(p.pyramid, levels=()))
            coarse = run_detector(rgb_in, method=method, color_model=color_model, params=sub).trunks
            steps.trunks = merge_levels(steps.trunks, coarse, p.pyramid.widen)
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
        In the input image's pixels, sorted left to right by base u; empty when no trunk is found.

    Notes
    -----
    0. The image is resized to ``params.working_width`` (default 640 px, thesis 2.1 step 1) and the
       trunks are mapped back to the input's pixels at the end.
    1. Part 1 (``compute_stages``): colour distance map, Gabor energies, edge maps, edge masks.
    2. Edge linking (2.7.1).
    3. Continuity grouping with regional verification (2.7.2).
    4. Gabor-based pruning (2.7.3).
    5. Proximity grouping (2.7.4).
    6. Symmetry grouping with the colour check and edge masks (2.7.5.1-2.7.5.3); the colour check
       also accepts the colours of ``params.symmetry.extra_models`` (not in the thesis).
    7. Trunk choice (2.7.5.4); not in the thesis (``params.choice.split``, edgeflow): a trunk with a
       long interior edge line, spanning two touching trunks, is split (``landmarks._trunks.split_trunks``).
       Not in the thesis (``params.stacks``): short pieces of the continuity step's contours paired
       across a trunk and stacked over the rows make trunks of their own, added where no chosen trunk
       is (``landmarks._stacks``).
    8. Optional, not in the thesis (``params.base.extend``): bases moved down while the region below
       still looks like the trunk (``landmarks._base.extend_bases``).
    9. Optional, not in the thesis (``params.verify``): trunks whose regional attributes a learned
       logistic model finds unlike a trunk's are dropped (``landmarks._verify.verify_trunks``).
    10. Optional, not in the thesis (``params.pyramid``): steps 0-9 again at a coarser width, within
        a pixel budget; its trunks replace the finer ones they overlap (``landmarks._pyramid``).

    References
    ----------
    Ali (2010), chapter 2 (figure 2.37 shows the steps); Asmar et al. as described in 1.3 and 3.2.
    """
    return run_detector(image, method=method, color_model=color_model, params=params).trunks
