"""Every intermediate map of the appearance half of the detector (thesis sections 2.1-2.6) for one
image, with per-stage timings, and PNG panels of them like the thesis's figures 2.4 and 2.10-2.18."""

from __future__ import annotations

import math
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ._color import CDMParams, ColorModel, _cdm_checked
from ._diffusion import DiffusionParams, anisotropic_diffusion
from ._edgeflow import (EdgeFlowParams, edge_flow_from_probabilities, edge_flow_join, edge_flow_part,
                        edge_flow_probability_terms)
from ._gabor import EdgeEnergyParams, edge_energies, hysteresis_energy, odd_gabor_kernel
from ._gabor_edges import GaborEdgeParams, gabor_vertical_edges
from ._regional import EdgeMaskParams, edge_classification_mask, horizontal_doog
from ._validate import check_image

_POOL: list = [None, None]  # [pid, executor]: one worker thread per process, recreated after fork


def _pool() -> ThreadPoolExecutor:
    if _POOL[0] != os.getpid():
        _POOL[:] = [os.getpid(), ThreadPoolExecutor(max_workers=1, thread_name_prefix="trunkslam-stages")]
    return _POOL[1]


__all__ = ["IntensityParams", "StageParams", "Stages", "compute_stages", "save_stage_panels",
           "EDGE_MAPS"]


@dataclass(frozen=True)
class IntensityParams:
    """The intensity image (section 2.1 step 3).

    Attributes
    ----------
    weights : tuple of float
        RGB weights of the gray-scale conversion (dimensionless). Default ITU-R BT.601 luma
        (0.299, 0.587, 0.114), the usual "gray-scale"; the thesis does not specify.
    diffusion : DiffusionParams
        Perona-Malik smoothing [56].
    """

    weights: tuple = (0.299, 0.587, 0.114)
    diffusion: DiffusionParams = DiffusionParams()

    def __post_init__(self):
        if len(self.weights) != 3 or any(x < 0 for x in self.weights) or sum(self.weights) <= 0:
            raise ValueError(f"weights must be three non-negative numbers with a positive sum; got {self.weights!r}.")


def _intensity_checked(rgb: np.ndarray, params: IntensityParams) -> np.ndarray:
    """Gray-scale image of a checked ``(H, W, 3)`` float32 RGB image, anisotropically diffused and
    min-max normalised to [0, 1] (section 2.1 step 3; a constant image gives zeros)."""
    wts = np.asarray(params.weights, np.float32) / np.float32(sum(params.weights))
    g = cv2.transform(rgb, wts[None, :])  # weighted sum of R, G, B per pixel
    g = anisotropic_diffusion(g, params.diffusion)
    lo, hi = float(g.min()), float(g.max())
    if hi - lo < 1e-9:
        return np.zeros_like(g)
    return ((g - lo) * np.float32(1.0 / (hi - lo))).astype(np.float32)


@dataclass(frozen=True)
class StageParams:
    """Parameters of every appearance stage, bundled (each a frozen dataclass with thesis defaults).

    Attributes
    ----------
    intensity : IntensityParams
        Section 2.1 step 3.
    cdm : CDMParams
        Section 2.2.2.
    energy : EdgeEnergyParams
        Section 2.3 (Gabor bank and hysteresis).
    edgeflow : EdgeFlowParams
        Section 2.4.2.
    gabor_edges : GaborEdgeParams
        Section 2.5.
    masks : EdgeMaskParams
        Section 2.6.1.
    """

    intensity: IntensityParams = IntensityParams()
    cdm: CDMParams = CDMParams()
    energy: EdgeEnergyParams = EdgeEnergyParams()
    edgeflow: EdgeFlowParams = EdgeFlowParams()
    gabor_edges: GaborEdgeParams = GaborEdgeParams()
    masks: EdgeMaskParams = EdgeMaskParams()

    def __post_init__(self):
        for name, cls in (("intensity", IntensityParams), ("cdm", CDMParams), ("energy", EdgeEnergyParams),
                          ("edgeflow", EdgeFlowParams), ("gabor_edges", GaborEdgeParams),
                          ("masks", EdgeMaskParams)):
            v = getattr(self, name)
            if not isinstance(v, cls):
                raise TypeError(f"StageParams.{name} must be a {cls.__name__}; got {type(v).__name__}.")


@dataclass
class Stages:
    """All intermediate maps of one image (sections 2.1-2.6). Shapes: H x W of the image, K orientations.

    Attributes
    ----------
    image : (H, W, 3) float32 RGB in [0, 1].
    intensity : (H, W) float32, diffused and normalised (section 2.1).
    cdm : (H, W) float32 colour distance map in [0, 1], low = tree-coloured (section 2.2.2).
    gabor_intensity, gabor_cdm : (K, H, W) float32 edge energies |O_1n| at the larger scale (2.3.2).
    gabor_fused_raw : (K, H, W) float32 their sum per orientation, before hysteresis.
    gabor_fused : (K, H, W) float32 after hysteresis (2.3.2 step 4).
    vertical_energy : (H, W) float32, ``gabor_fused[0]`` (orientation theta = 0: vertical edges),
        used by sections 2.5 and 2.7.3.
    edge_probability : (2K, H, W) float32 combined P(s, theta_i), theta_i = i pi / K (2.4.2 step 2.1).
    edge_probability_intensity, edge_probability_cdm : (H, W) float32 P(s, 0) per map (Figure 2.13).
    flow : (H, W) complex64 initial edge flow (Eq. 2.24); ``flow_stable`` after propagation.
    flow_iterations : int, propagation iterations run.
    edgeflow_edges : (H, W) bool, Modified Edge Flow edges, thinned (2.4.2).
    gabor_edges : (H, W) bool, row-wise maxima of ``vertical_energy`` (2.5).
        (The edge-flow fields, or ``gabor_edges``, are None when ``compute_stages`` was not asked
        for that edge map, see its ``edges``.)
    doog_intensity, doog_cdm : (H, W) float32 horizontal DooG responses (Figure 2.17).
    mask_intensity, mask_cdm : (H, W) int8 labels +1 / -1 / 0 (2.6.1, Figure 2.18).
    timings : dict of str to float, milliseconds per stage and ``total`` (wall clock of the whole
        call). Stages run on two threads overlap: ``cdm`` overlaps ``intensity``, the intensity
        mask and the intensity term of ``edgeflow_probabilities``; the colour term of
        ``edgeflow_probabilities`` overlaps ``gabor`` (which includes the hysteresis, split over
        both threads) and ``masks`` overlaps ``edgeflow``, so the parts sum to more than ``total``;
        ``edgeflow`` is the rest of the edge flow (Eq. 2.23-2.24, propagation, boundaries, thinning)
        on the main thread, the upper half of the rows and the join; with ``propagation="rows"`` the
        second thread computes the lower rows after the colour edge mask, inside ``masks`` (which
        also holds the intensity edge mask, computed while the colour distance map is made).
        ``cpu_main`` and ``cpu_side`` are the CPU times of the two threads and ``cpu_critical_path``
        the sum over the three parallel phases of the busier thread's CPU time: the wall time the
        call would take on two otherwise idle cores (the machine being shared makes wall times noisy).
    params : StageParams used.
    """

    image: np.ndarray
    intensity: np.ndarray
    cdm: np.ndarray
    gabor_intensity: np.ndarray
    gabor_cdm: np.ndarray
    gabor_fused_raw: np.ndarray
    gabor_fused: np.ndarray
    vertical_energy: np.ndarray
    edge_probability: np.ndarray
    edge_probability_intensity: np.ndarray
    edge_probability_cdm: np.ndarray
    flow: np.ndarray
    flow_stable: np.ndarray
    flow_iterations: int
    edgeflow_edges: np.ndarray
    gabor_edges: np.ndarray
    doog_intensity: np.ndarray
    doog_cdm: np.ndarray
    mask_intensity: np.ndarray
    mask_cdm: np.ndarray
    timings: dict = field(default_factory=dict)
    params: StageParams = field(default_factory=StageParams)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.intensity.shape


EDGE_MAPS = ("edgeflow", "gabor")
_FLOW_MAIN_SHARE = 0.5  # rows of the edge flow on the main thread (the other one computes a mask first)
_FLOW_ROW_STEP = 8


def _flow_split_row(h: int, w: int) -> int:
    """First row of the second thread's block of the edge flow: about _FLOW_MAIN_SHARE of the rows,
    rounded so that the upper block holds a multiple of 64 pixels (both blocks then split OpenCV's
    and numpy's SIMD loops at the same pixels as the whole image does)."""
    step = max(64 // math.gcd(w, 64), _FLOW_ROW_STEP)
    return int(min(max(round(h * _FLOW_MAIN_SHARE / step) * step, step), h - 1))


def compute_stages(image: np.ndarray, color_model: ColorModel | None = None,
                   params: StageParams | None = None, edges=EDGE_MAPS) -> Stages:
    """Run every appearance stage of the detector on one image and keep all intermediate maps.

    Parameters
    ----------
    image : numpy.ndarray
        ``(H, W, 3)`` RGB, uint8 or float in [0, 1] (see :func:`landmarks.check_image`).
    color_model : ColorModel, optional
        Tree colour model; ``None`` uses the shipped default (:meth:`ColorModel.default`).
    params : StageParams, optional
        Parameters of every stage; ``None`` uses the thesis defaults.
    edges : sequence of {"edgeflow", "gabor"}
        Edge maps to compute (default both). Without ``"edgeflow"`` the Modified Edge Flow (step 4)
        is skipped and its fields (``edge_probability*``, ``flow``, ``flow_stable``,
        ``edgeflow_edges``) are None, ``flow_iterations`` 0; without ``"gabor"``, ``gabor_edges``
        is None. The detector asks only for the map its method uses (the edge flow is a third of
        the time of these stages); the other maps do not depend on this choice.

    Returns
    -------
    Stages

    Notes
    -----
    1. Intensity image, diffused, normalised (2.1 step 3).
    2. Colour distance map (2.2.2, Eq. 2.7-2.8).
    3. Odd Gabor edge energies of both maps at the larger scale, fused, hysteresis (2.3).
    4. Modified Edge Flow (2.4.2).
    5. Gabor-based vertical edges (2.5).
    6. Edge classification masks of both maps (2.6.1).

    References
    ----------
    Thesis sections 2.1-2.6, Figure 2.2.
    """
    params = StageParams() if params is None else params
    if not isinstance(params, StageParams):
        raise TypeError(f"params must be a StageParams or None; got {type(params).__name__}.")
    if isinstance(edges, str) or not set(edges) <= set(EDGE_MAPS):
        raise ValueError(f"edges: expected a sequence of names from {EDGE_MAPS}, got {edges!r}")
    want_flow, want_gabor = "edgeflow" in edges, "gabor" in edges
    if color_model is not None and not isinstance(color_model, ColorModel):
        raise TypeError(f"color_model must be a ColorModel or None; got {type(color_model).__name__}.")
    t = {}
    cpu_main, cpu_side = {}, {}  # thread CPU time (ms) per phase, for the critical-path estimate
    t0 = time.perf_counter()
    c0 = time.thread_time()
    rgb = check_image(image)
    model = ColorModel.default() if color_model is None else color_model
    if not isinstance(model, ColorModel):
        raise TypeError(f"color_model must be a ColorModel or None; got {type(model).__name__}.")
    t["validate"] = (time.perf_counter() - t0) * 1e3
    cpu_main["validate"] = (time.thread_time() - c0) * 1e3

    def _run(f, *a):  # result, wall ms, this thread's CPU ms
        ts, cs = time.perf_counter(), time.thread_time()
        r = f(*a)
        return r, (time.perf_counter() - ts) * 1e3, (time.thread_time() - cs) * 1e3

    pool = _pool()
    k = params.energy.gabor.n_orientations
    # Phase 1. The intensity image and the colour distance map are independent: two threads (numpy
    # and OpenCV release the GIL), one per core of the target machine. The colour distance map takes
    # longer, so this thread goes on with what needs only the intensity: its edge mask and its
    # term of the edge-flow probabilities.
    fut = pool.submit(_run, _cdm_checked, rgb, model, params.cdm)
    inten, t["intensity"], cpu_i = _run(_intensity_checked, rgb, params.intensity)
    c1 = time.thread_time()
    (mi, ri), t["masks"], _ = _run(edge_classification_mask, inten, params.masks, True)
    pr_i, t_pi = None, 0.0
    if want_flow:
        pr_i, t_pi, _ = _run(edge_flow_probability_terms, inten, None, k, params.edgeflow)
    cpu_main["maps"] = cpu_i + (time.thread_time() - c1) * 1e3
    cdm, t["cdm"], cpu_side["maps"] = fut.result()
    t["intensity+cdm (parallel)"] = (time.perf_counter() - t0) * 1e3 - t["validate"]

    # Phase 2. Gabor energies here; the colour term of the edge-flow probabilities and the
    # hysteresis of some orientations on the second thread.
    t1, c1 = time.perf_counter(), time.thread_time()
    fused_raw: list = [None]
    fused = None
    done = threading.Event()
    split = k // 2 if want_flow else 1  # orientations whose hysteresis runs on this thread

    def _side_energy():
        pr_ = edge_flow_probability_terms(cdm, pr_i, k, params.edgeflow) if want_flow else None
        done.wait()  # the energies come from the main thread
        _hyst(split, k)
        return pr_

    def _hyst(lo, hi):
        for n in range(lo, hi):
            fused[n] = hysteresis_energy(fused_raw[0][n], params.energy.hysteresis)  # 2.3.2 step 4

    fut_p = pool.submit(_run, _side_energy)
    try:
        en = edge_energies(inten, cdm, params.energy, apply_hysteresis=False, return_signed=False)
        fused_raw[0] = en["fused_raw"]
        fused = np.empty_like(en["fused_raw"])
    finally:
        done.set()
    _hyst(0, split)
    pr, t_pc, cpu_side["energy"] = fut_p.result()
    t["edgeflow_probabilities"] = t_pi + t_pc  # both terms; the second one's wall time includes the side hysteresis
    en["fused"] = fused
    t["gabor"] = (time.perf_counter() - t1) * 1e3
    cpu_main["energy"] = (time.thread_time() - c1) * 1e3

    # Phase 3. The edge flow with propagation "rows" works row by row: this thread takes the upper
    # rows, the second one the colour edge mask and then the lower rows (the same result as the
    # whole image, see edge_flow_part).
    h = inten.shape[0]
    split_flow = want_flow and params.edgeflow.propagation == "rows" and h >= 2 * _FLOW_ROW_STEP
    r_split = _flow_split_row(h, inten.shape[1]) if split_flow else h

    def _side_work():
        m = edge_classification_mask(cdm, params.masks, return_response=True)
        part = edge_flow_part(pr["probability"], en["fused"], params.edgeflow, (r_split, h)) if split_flow else None
        return m, part

    fut_m = pool.submit(_run, _side_work)
    t1, c1 = time.perf_counter(), time.thread_time()
    if split_flow:
        top = edge_flow_part(pr["probability"], en["fused"], params.edgeflow, (0, r_split))
    elif want_flow:
        ef = edge_flow_from_probabilities(pr["probability"], en["fused"], params.edgeflow)
        ef.update(pr)
    else:
        ef = dict.fromkeys(("probability", "probability_intensity", "probability_cdm", "flow", "flow_stable",
                            "edges"))
        ef["iterations"] = 0
    t_flow = (time.perf_counter() - t1) * 1e3
    vert = en["fused"][0]
    t1 = time.perf_counter()
    gedges = gabor_vertical_edges(vert, params.gabor_edges) if want_gabor else None
    t["gabor_edges"] = (time.perf_counter() - t1) * 1e3
    ((mc, rc), bottom), t_side, cpu_side["edges"] = fut_m.result()
    t["masks"] += t_side
    if split_flow:
        t1 = time.perf_counter()
        ef = edge_flow_join([top, bottom], params.edgeflow)
        ef.update(pr)
        t_flow += (time.perf_counter() - t1) * 1e3
    t["edgeflow"] = t_flow
    cpu_main["edges"] = (time.thread_time() - c1) * 1e3
    t["total"] = (time.perf_counter() - t0) * 1e3
    t["cpu_main"] = sum(cpu_main.values())
    t["cpu_side"] = sum(cpu_side.values())
    # what the wall time would be with two idle cores: each phase lasts as long as its busier thread
    t["cpu_critical_path"] = sum(max(cpu_main.get(ph, 0.0), cpu_side.get(ph, 0.0))
                                 for ph in ("validate", "maps", "energy", "edges"))
    for ph in ("maps", "energy", "edges"):  # per phase, for balancing the two threads
        t[f"cpu_{ph}_main"], t[f"cpu_{ph}_side"] = cpu_main.get(ph, 0.0), cpu_side.get(ph, 0.0)

    return Stages(image=rgb, intensity=inten, cdm=cdm, gabor_intensity=en["intensity"], gabor_cdm=en["cdm"],
                  gabor_fused_raw=en["fused_raw"], gabor_fused=en["fused"], vertical_energy=vert,
                  edge_probability=ef["probability"], edge_probability_intensity=ef["probability_intensity"],
                  edge_probability_cdm=ef["probability_cdm"], flow=ef["flow"], flow_stable=ef["flow_stable"],
                  flow_iterations=int(ef["iterations"]), edgeflow_edges=ef["edges"], gabor_edges=gedges,
                  doog_intensity=ri, doog_cdm=rc, mask_intensity=mi, mask_cdm=mc, timings=t, params=params)


def _overlay(rgb: np.ndarray, edges: np.ndarray, color=(1.0, 0.1, 0.1)) -> np.ndarray:
    out = rgb.copy()
    k = cv2.dilate(edges.astype(np.uint8), np.ones((2, 2), np.uint8)).astype(bool)
    out[k] = color
    return out


def save_stage_panels(stages: Stages, out_dir) -> list[Path]:
    """Write PNG panels of every stage, like the thesis's figures 2.4 and 2.10-2.18.

    Parameters
    ----------
    stages : Stages
        Output of :func:`compute_stages`.
    out_dir : str or pathlib.Path
        Directory (created if needed).

    Returns
    -------
    list of pathlib.Path
        The files written, in order: ``fig2_9_odd_gabor_filters.png`` (the K odd filters used),
        ``fig2_16_doog_filter.png`` (the DooG of the masks), ``fig2_4_color_transform.png`` (image,
        intensity, CDM),
        ``fig2_10_gabor_responses.png`` (intensity energies at the K orientations),
        ``fig2_12_edge_energy_vertical.png`` (vertical energies of intensity, CDM, fused before and
        after hysteresis), ``fig2_13_edge_probability.png`` (P(s, 0) of intensity, CDM, combined),
        ``fig2_14_edgeflow_edges.png``, ``fig2_15_gabor_edges.png`` (13 and 14 only when the edge
        flow was computed, 15 only with the Gabor edges),
        ``fig2_17_edge_masks.png`` (DooG responses) and ``fig2_18_labeled_masks.png``.
    """
    if not isinstance(stages, Stages):
        raise TypeError(f"stages must be a Stages (from compute_stages); got {type(stages).__name__}.")
    from matplotlib.figure import Figure  # no pyplot: no global backend or figure state

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    h, w = stages.shape
    k = stages.gabor_fused.shape[0]
    written = []

    def panel(name, items, suptitle):
        n = len(items)
        fig = Figure(figsize=(3.2 * n * w / max(h, w) + 0.5, 3.2 * h / max(h, w) + 0.8))
        axes = fig.subplots(1, n, squeeze=False)
        for ax, (img, title, kw) in zip(axes[0], items):
            ax.imshow(img, **kw)
            ax.set_title(title, fontsize=8)
            ax.axis("off")
        fig.suptitle(suptitle, fontsize=9)
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=110)
        written.append(p)

    gray = {"cmap": "gray"}
    gp = stages.params.energy.gabor
    kern = [odd_gabor_kernel(gp.scale, n, gp, size=97) for n in range(k)]
    lim = float(max(np.abs(x).max() for x in kern)) or 1.0
    panel("fig2_9_odd_gabor_filters.png",
          [(kern[n], f"theta = {180 * n / k:.0f} deg", {"cmap": "gray", "vmin": -lim, "vmax": lim})
           for n in range(k)],
          f"Fig. 2.9: odd Gabor filters, scale m = {gp.scale} (convolution kernels, 97 x 97 px)")
    mp = stages.params.masks
    r = int(np.ceil(mp.offset / 2 + 3 * mp.sigma))
    impulse = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
    impulse[r, r] = 1.0
    doog = horizontal_doog(impulse, mp.sigma, mp.offset)  # impulse response = convolution kernel
    lim = float(np.abs(doog).max()) or 1.0
    panel("fig2_16_doog_filter.png",
          [(doog, f"sigma {mp.sigma} px, d {mp.offset} px", {"cmap": "gray", "vmin": -lim, "vmax": lim})],
          "Fig. 2.16: horizontal DooG of the edge masks (convolution kernel)")
    panel("fig2_4_color_transform.png",
          [(stages.image, "(a) image", {}), (stages.intensity, "(b) intensity (diffused)", gray),
           (stages.cdm, "(c) colour distance map", {"cmap": "gray", "vmin": 0, "vmax": 1})],
          "Fig. 2.4: colour transformation (dark = tree-coloured)")
    panel("fig2_10_gabor_responses.png",
          [(stages.gabor_intensity[n], f"theta = {180 * n / k:.0f} deg", gray) for n in range(k)],
          "Fig. 2.10: odd Gabor edge energy of the intensity image (larger scale)")
    panel("fig2_12_edge_energy_vertical.png",
          [(stages.gabor_intensity[0], "(a) intensity", gray), (stages.gabor_cdm[0], "(b) colour distance", gray),
           (stages.gabor_fused_raw[0], "(c) fused, before hysteresis", gray),
           (stages.gabor_fused[0], "(d) fused, after hysteresis", gray)],
          "Fig. 2.12: edge energy at the vertical orientation")
    has_flow = stages.edgeflow_edges is not None
    if has_flow:
        prob0 = stages.edge_probability[0]
        panel("fig2_13_edge_probability.png",
              [(stages.edge_probability_intensity, "intensity P(s, 0)", {"cmap": "gray", "vmin": 0, "vmax": 1}),
               (stages.edge_probability_cdm, "colour P(s, 0)", {"cmap": "gray", "vmin": 0, "vmax": 1}),
               (prob0, "weighted sum", {"cmap": "gray", "vmin": 0, "vmax": 1})],
              "Fig. 2.13: edge probability at the vertical orientation")
        panel("fig2_14_edgeflow_edges.png",
              [(stages.edgeflow_edges, "edge map (propagation: " + (
                  "rows, closed form)" if stages.params.edgeflow.propagation == "rows"
                  else f"2-D, {stages.flow_iterations} iterations)"), gray),
               (_overlay(stages.image, stages.edgeflow_edges), "overlay", {})],
              "Fig. 2.14: quasi-vertical edges, Modified Edge Flow")
    if stages.gabor_edges is not None:
        panel("fig2_15_gabor_edges.png",
              [(stages.vertical_energy, "(a) vertical Gabor energy", gray),
               (stages.gabor_edges, "(b) row-wise local maxima", gray)],
              "Fig. 2.15: Gabor-based edges")
    lim_i = float(np.abs(stages.doog_intensity).max()) or 1.0
    lim_c = float(np.abs(stages.doog_cdm).max()) or 1.0
    panel("fig2_17_edge_masks.png",
          [(stages.doog_intensity, "intensity edge mask", {"cmap": "gray", "vmin": -lim_i, "vmax": lim_i}),
           (stages.doog_cdm, "colour edge mask", {"cmap": "gray", "vmin": -lim_c, "vmax": lim_c})],
          "Fig. 2.17: horizontal DooG responses (bright +, dark -)")
    panel("fig2_18_labeled_masks.png",
          [(stages.mask_intensity, "intensity (+1 white, -1 black)", {"cmap": "gray", "vmin": -1, "vmax": 1}),
           (stages.mask_cdm, "colour (+1 white, -1 black)", {"cmap": "gray", "vmin": -1, "vmax": 1})],
          "Fig. 2.18: labelled edge masks")
    return written
