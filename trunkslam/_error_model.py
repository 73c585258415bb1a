"""The measured detector-error model: what the measured oracle draws from, fitted on sighting records.

The model (file format ``trunkslam-detector-errors/1`` of docs/formats.md; :func:`save_error_model` writes
it, :func:`load_error_model` reads it) holds, for the salient trunks and separately for the other trunks
whose base projects into the image, per range bin: the detection probability and a mixture of the base
error (du, dv) in pixels, a narrow core and two wide components (in practice one up the trunk, one below
the axis), each a diagonal Gaussian with its own mean; the frame-to-frame persistence of the component and of the error; the salient trunks' miss
rate by range and visible fraction and its persistence; false alarms as structures on the ground that are
born, recur and die; splits and merges.

Why a core + wide mixture and not a Student-t: the detector's displaced bases are one-sided (a base found
up the trunk has dv < 0, a foot in front of a thick trunk's axis dv > 0) and they stay displaced for the
same tree over many frames. A mixture component has its own mean, so the asymmetric tail is kept, and its
membership is a state that can persist from frame to frame (a Markov chain); a Student-t is symmetric
about one centre and has no such state. Two wide components rather than one: on ``park`` the displaced
bases lie mostly below the axis and a single wide Gaussian gave the tail up the trunk as much weight.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from trunkslam._error_stats import ErrorRecords, ErrorStatsParams, bin_index, consecutive_pairs

__all__ = ["ERROR_MODEL_FORMAT", "Mixture", "BaseErrorModel", "MissModel", "FalseAlarmModel", "SplitModel",
           "MergeModel", "DetectorErrorModel", "fit_mixture", "responsibilities", "fit_error_model",
           "save_error_model", "load_error_model", "draw_mixture"]

ERROR_MODEL_FORMAT = "trunkslam-detector-errors/1"
SIGMA_FLOOR_PX = 0.3        # no component narrower than this (pixels): rounding of the labels
MIN_BIN_SAMPLES = 40        # fewer detections in a range bin: the bin takes the fit of its whole class


@dataclass(frozen=True)
class Mixture:
    """A diagonal Gaussian mixture of the base error (du, dv), pixels: a core and one or more wide components.

    Parameters
    ----------
    weights : tuple of float
        Weight of each component, the core first; they sum to 1.
    means, sigmas : tuple of (float, float)
        Mean and standard deviation of (du, dv) in each component, pixels (sigmas > 0).
    n : int
        Detections the fit was made on.
    """

    weights: tuple
    means: tuple
    sigmas: tuple
    n: int = 0

    def __post_init__(self):
        k = len(self.weights)
        if k < 2 or len(self.means) != k or len(self.sigmas) != k:
            raise ValueError(f"Mixture: expected >= 2 components (a core and wide ones) with one weight, mean and "
                             f"sigma each, got {len(self.weights)}, {len(self.means)}, {len(self.sigmas)}")
        _check_prob("Mixture.weights", self.weights)
        if abs(sum(self.weights) - 1.0) > 1e-6:
            raise ValueError(f"Mixture.weights: expected weights summing to 1, got {sum(self.weights)}")
        for name in ("means", "sigmas"):
            for v in getattr(self, name):
                if len(v) != 2 or not all(isinstance(c, (int, float)) and math.isfinite(c) for c in v):
                    raise ValueError(f"Mixture.{name}: expected pairs of finite numbers (du, dv) in pixels, got {v!r}")
                if name == "sigmas" and min(v) <= 0:
                    raise ValueError(f"Mixture.sigmas: expected positive standard deviations, got {v!r}")

    @property
    def weight_wide(self) -> float:
        """The weight of all wide components together."""
        return float(1.0 - self.weights[0])


@dataclass(frozen=True)
class BaseErrorModel:
    """Detection and base error of one class of trunks, per range bin.

    Parameters
    ----------
    range_bins_m : tuple of float
        Range bin edges, metres (beyond the last edge: the last bin).
    detect_prob : tuple of float
        Probability that a trunk of this class is detected, per bin (for the salient class the miss table
        of :class:`MissModel` is used instead).
    mixtures : tuple of Mixture
        The base error per bin.
    stay_wide : float
        Probability that a trunk whose base was in a wide component stays in a wide one in its next detection
        (consecutive frames); the measured oracle keeps it in the same one.
    rho : tuple of 2 floats
        Lag-1 correlation of the standardised error (du, dv) between consecutive detections of a trunk in
        the same component.
    """

    range_bins_m: tuple
    detect_prob: tuple
    mixtures: tuple
    stay_wide: float
    rho: tuple

    def __post_init__(self):
        nb = len(self.range_bins_m) - 1
        if nb < 1 or np.any(np.diff(self.range_bins_m) <= 0):
            raise ValueError(f"BaseErrorModel.range_bins_m: expected >= 2 increasing edges, got {self.range_bins_m!r}")
        if len(self.detect_prob) != nb or len(self.mixtures) != nb:
            raise ValueError(f"BaseErrorModel: expected {nb} detection probabilities and mixtures (one per range "
                             f"bin), got {len(self.detect_prob)} and {len(self.mixtures)}")
        _check_prob("BaseErrorModel.detect_prob", self.detect_prob)
        _check_prob("BaseErrorModel.stay_wide", (self.stay_wide,))
        if len(self.rho) != 2 or not all(-1.0 < r < 1.0 for r in self.rho):
            raise ValueError(f"BaseErrorModel.rho: expected two correlations in (-1, 1), got {self.rho!r}")

    def mixture(self, range_m: float) -> Mixture:
        return self.mixtures[int(bin_index([range_m], self.range_bins_m)[0])]


@dataclass(frozen=True)
class MissModel:
    """Misses of salient trunks.

    Parameters
    ----------
    range_bins_m, visibility_bins : tuple of float
        Bin edges: range (metres) and visible fraction.
    rate : tuple of tuples
        Miss probability per range bin (rows) and visible-fraction bin (columns).
    stay_missed : float
        Probability that a trunk missed in one frame is missed in the next too (salient in both).
    """

    range_bins_m: tuple
    visibility_bins: tuple
    rate: tuple
    stay_missed: float

    def __post_init__(self):
        shape = (len(self.range_bins_m) - 1, len(self.visibility_bins) - 1)
        if len(self.rate) != shape[0] or any(len(r) != shape[1] for r in self.rate):
            raise ValueError(f"MissModel.rate: expected {shape[0]} rows (range bins) of {shape[1]} miss "
                             f"probabilities (visibility bins)")
        for row in self.rate:
            _check_prob("MissModel.rate", row)
        _check_prob("MissModel.stay_missed", (self.stay_missed,))

    def miss_prob(self, range_m: float, visible_fraction: float) -> float:
        i = int(bin_index([range_m], self.range_bins_m)[0])
        j = int(bin_index([visible_fraction], self.visibility_bins)[0])
        return float(self.rate[i][j])


@dataclass(frozen=True)
class FalseAlarmModel:
    """False alarms: structures on the ground that the detector takes for trunk bases.

    Parameters
    ----------
    per_frame : float
        Mean false alarms per frame.
    persist : float
        Probability that a false alarm is reported again in the next frame at its ground point's new
        projection (world persistence).
    jitter_sigma_px : float
        Spread of a recurring false alarm about that projection, pixels.
    grid_shape : tuple of 2 ints
        (columns, rows) of the image grid of ``grid_prob``.
    grid_prob : tuple of float
        Where new false alarms appear: probability of each grid cell, row by row from the top (sums to 1).
    """

    per_frame: float
    persist: float
    jitter_sigma_px: float
    grid_shape: tuple
    grid_prob: tuple

    def __post_init__(self):
        if not (math.isfinite(self.per_frame) and self.per_frame >= 0):
            raise ValueError(f"FalseAlarmModel.per_frame: expected a mean count >= 0, got {self.per_frame!r}")
        _check_prob("FalseAlarmModel.persist", (self.persist,))
        if self.persist >= 1.0:
            raise ValueError("FalseAlarmModel.persist: expected a probability below 1 (a false alarm that never "
                             "dies)")
        if not (math.isfinite(self.jitter_sigma_px) and self.jitter_sigma_px > 0):
            raise ValueError(f"FalseAlarmModel.jitter_sigma_px: expected a positive sigma in pixels, got "
                             f"{self.jitter_sigma_px!r}")
        if len(self.grid_shape) != 2 or min(self.grid_shape) < 1:
            raise ValueError(f"FalseAlarmModel.grid_shape: expected (columns, rows) >= 1, got {self.grid_shape!r}")
        if len(self.grid_prob) != self.grid_shape[0] * self.grid_shape[1]:
            raise ValueError(f"FalseAlarmModel.grid_prob: expected {self.grid_shape[0] * self.grid_shape[1]} "
                             f"cell probabilities, got {len(self.grid_prob)}")
        _check_prob("FalseAlarmModel.grid_prob", self.grid_prob)
        if abs(sum(self.grid_prob) - 1.0) > 1e-6:
            raise ValueError(f"FalseAlarmModel.grid_prob: expected probabilities summing to 1, got "
                             f"{sum(self.grid_prob)}")

    @property
    def birth_per_frame(self) -> float:
        """New false alarms per frame: the mean count of a birth-death process with this persistence."""
        return self.per_frame * (1.0 - self.persist)


@dataclass(frozen=True)
class SplitModel:
    """A second detection on a detected salient trunk.

    Parameters
    ----------
    per_detection : float
        Probability of a split per detected salient trunk.
    mean_over_width, sigma_over_width : tuple of 2 floats
        Mean and standard deviation of the extra base's offset (du, dv) from the true base, in units of the
        trunk's image width.
    """

    per_detection: float
    mean_over_width: tuple
    sigma_over_width: tuple

    def __post_init__(self):
        _check_prob("SplitModel.per_detection", (self.per_detection,))
        if len(self.sigma_over_width) != 2 or min(self.sigma_over_width) <= 0:
            raise ValueError(f"SplitModel.sigma_over_width: expected two positive numbers, got "
                             f"{self.sigma_over_width!r}")


@dataclass(frozen=True)
class MergeModel:
    """Two close salient trunks reported as one detection.

    Parameters
    ----------
    per_close_pair : float
        Probability that a close pair is merged in a frame.
    close_gap_px : float
        A close pair: gap at the bases |u1 - u2| - (w1 + w2) / 2 below this, pixels.
    offset_mean_px, offset_sigma_px : tuple of 2 floats
        Mean and standard deviation of the merged detection's base (du, dv) from the midpoint of the two
        true bases, pixels.
    """

    per_close_pair: float
    close_gap_px: float
    offset_mean_px: tuple = (0.0, 0.0)
    offset_sigma_px: tuple = (1.0, 1.0)

    def __post_init__(self):
        _check_prob("MergeModel.per_close_pair", (self.per_close_pair,))
        if not (math.isfinite(self.close_gap_px) and self.close_gap_px > 0):
            raise ValueError(f"MergeModel.close_gap_px: expected a positive gap in pixels, got {self.close_gap_px!r}")
        if len(self.offset_sigma_px) != 2 or min(self.offset_sigma_px) <= 0 or len(self.offset_mean_px) != 2:
            raise ValueError(f"MergeModel.offset_mean_px, offset_sigma_px: expected two numbers each, the sigmas "
                             f"positive, got {self.offset_mean_px!r}, {self.offset_sigma_px!r}")


@dataclass(frozen=True)
class DetectorErrorModel:
    """The measured detector-error model (format ``trunkslam-detector-errors/1``).

    Parameters
    ----------
    salient, other : BaseErrorModel
        Salient trunks, and the other labelled trunks whose base projects into the image (partly hidden,
        base hidden, thin or short).
    misses : MissModel
    false_alarms : FalseAlarmModel
    splits : SplitModel
    merges : MergeModel
    image_size : tuple of 2 ints
        (width, height) of the images it was measured on, pixels.
    source : str
        What it was fitted on (scenes, seeds, frames, detector).
    """

    salient: BaseErrorModel
    other: BaseErrorModel
    misses: MissModel
    false_alarms: FalseAlarmModel
    splits: SplitModel
    merges: MergeModel
    image_size: tuple
    source: str = ""


def _check_prob(name, values) -> None:
    for v in values:
        if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 1.0):
            raise ValueError(f"{name}: expected probabilities in [0, 1], got {v!r}")


def _robust_sigma(x) -> np.ndarray:
    """1.4826 MAD per column (the sigma of a Gaussian core, unmoved by the tail)."""
    return 1.4826 * np.median(np.abs(x - np.median(x, axis=0)), axis=0)


def fit_mixture(x, *, n_wide: int = 2, max_iter: int = 300, tol: float = 1e-7) -> Mixture:
    """Fit the core + wide mixture to base errors by EM.

    Parameters
    ----------
    x : (N, 2) array
        Base errors (du, dv), pixels; N >= 2.
    n_wide : int
        Wide components beside the core (default 2: bases found up the trunk, dv < 0, and below its axis,
        dv > 0, are not symmetric, and one wide Gaussian would give both tails the same weight).
    max_iter, tol : int, float
        EM iterations at most, and the change of the mean log-likelihood that stops them.

    Returns
    -------
    Mixture
        The core first; each wide component kept at least as wide as the core on each axis (so that they
        cannot trade places).

    Notes
    -----
    1. Start: the core at the median with the robust sigma s0 (1.4826 MAD); the errors outside the core
       (beyond 3 s0 on an axis) split at the median dv into n_wide groups by dv, each wide component at its
       group's mean and spread (at least 2 s0), weight 0.2 in all.
    2. E step: responsibilities r_ik = w_k N(x_i; mu_k, diag s_k^2) / sum_j (...).
    3. M step: w_k = mean r_ik, mu_k = sum r_ik x_i / sum r_ik, s_k^2 = sum r_ik (x_i - mu_k)^2 / sum r_ik,
       floored at 0.3 px; a wide component's sigma raised to the core's where it is narrower.
    4. Stop when the mean log-likelihood changes by less than ``tol``.

    References
    ----------
    Dempster, Laird and Rubin (1977), the EM algorithm; McLachlan and Peel (2000), Finite Mixture Models.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != 2 or len(x) < 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"fit_mixture: expected an (N, 2) array of finite base errors (du, dv) with N >= 2, got "
                         f"shape {x.shape}")
    if not isinstance(n_wide, int) or n_wide < 1:
        raise ValueError(f"fit_mixture: n_wide: expected an integer >= 1, got {n_wide!r}")
    med = np.median(x, axis=0)
    s0 = np.maximum(_robust_sigma(x), SIGMA_FLOOR_PX)
    out = x[np.any(np.abs(x - med) > 3 * s0, axis=1)]
    if len(out) < 2 * n_wide:
        out = x
    groups = np.array_split(out[np.argsort(out[:, 1])], n_wide)
    mu = np.array([med] + [g.mean(axis=0) if len(g) else x.mean(axis=0) for g in groups])
    sd = np.array([s0] + [np.maximum(g.std(axis=0) if len(g) > 1 else x.std(axis=0), 2 * s0) for g in groups])
    w = np.array([0.8] + [0.2 / n_wide] * n_wide)
    prev = -np.inf
    for _ in range(max_iter):
        z = (x[:, None, :] - mu[None]) / sd[None]                        # (N, K, 2)
        logp = np.log(w)[None] - 0.5 * np.sum(z ** 2, axis=2) - np.sum(np.log(sd), axis=1)[None] - math.log(2 * math.pi)
        top = logp.max(axis=1, keepdims=True)
        ll = top[:, 0] + np.log(np.exp(logp - top).sum(axis=1))
        r = np.exp(logp - ll[:, None])                                    # E step
        nk = r.sum(axis=0) + 1e-12
        w = np.clip(nk / len(x), 1e-6, 1.0)                               # M step
        w = w / w.sum()
        mu = (r.T @ x) / nk[:, None]
        sd = np.sqrt(np.maximum(np.einsum("nk,nkd->kd", r, (x[:, None, :] - mu[None]) ** 2) / nk[:, None],
                                SIGMA_FLOOR_PX ** 2))
        sd[1:] = np.maximum(sd[1:], sd[0])                                # the wide ones stay the wider
        if abs(ll.mean() - prev) < tol:
            break
        prev = ll.mean()
    return Mixture(tuple(map(float, w)), tuple(tuple(map(float, m)) for m in mu),
                   tuple(tuple(map(float, v)) for v in sd), int(len(x)))


def responsibilities(m: Mixture, x) -> np.ndarray:
    """Posterior probability (N, K) of each component of ``m`` for each error (N, 2)."""
    x = np.asarray(x, dtype=float).reshape(-1, 2)
    mu, sd = np.asarray(m.means), np.asarray(m.sigmas)
    z = (x[:, None, :] - mu[None]) / sd[None]
    logp = np.log(np.maximum(np.asarray(m.weights), 1e-300))[None] - 0.5 * np.sum(z ** 2, axis=2) - np.sum(np.log(sd), axis=1)[None]
    logp -= logp.max(axis=1, keepdims=True)
    p = np.exp(logp)
    return p / p.sum(axis=1, keepdims=True)


def draw_mixture(m: Mixture, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` independent errors (n, 2) drawn from the mixture, pixels."""
    c = rng.choice(len(m.weights), size=n, p=np.asarray(m.weights) / np.sum(m.weights))
    return np.asarray(m.means)[c] + np.asarray(m.sigmas)[c] * rng.standard_normal((n, 2))


def _fit_class(s: dict, sel: np.ndarray, edges) -> BaseErrorModel:
    """Per-range-bin detection probability and mixture of one class; the persistence of its errors."""
    det = sel & s["detected"]
    if det.sum() < 2:
        raise ValueError(f"fit_error_model: fewer than 2 detected sightings ({int(det.sum())}) in a class of "
                         "trunks; measure more frames")
    e = np.column_stack([s["du"], s["dv"]])
    pooled = fit_mixture(e[det])
    b = bin_index(s["range_m"], edges)
    mixtures, probs = [], []
    for i in range(len(edges) - 1):
        m = sel & (b == i)
        d = m & s["detected"]
        probs.append(float(d.sum() / m.sum()) if m.any() else float(det.sum() / sel.sum()))
        mixtures.append(fit_mixture(e[d]) if d.sum() >= MIN_BIN_SAMPLES else pooled)
    comp = np.zeros(len(e), dtype=int)
    z = np.zeros_like(e)
    for i in range(len(edges) - 1):
        d = det & (b == i)
        if not d.any():
            continue
        mx = mixtures[i]
        comp[d] = np.argmax(responsibilities(mx, e[d]), axis=1)
        z[d] = (e[d] - np.asarray(mx.means)[comp[d]]) / np.asarray(mx.sigmas)[comp[d]]
    wide = comp > 0
    idx = np.flatnonzero(det)
    pairs = idx[consecutive_pairs(s["run"][idx], s["frame"][idx], s["tree_id"][idx])]
    was_wide = wide[pairs[:, 0]]
    stay = float(wide[pairs[was_wide, 1]].mean()) if was_wide.any() else 0.0
    same = pairs[comp[pairs[:, 0]] == comp[pairs[:, 1]]]
    rho = []
    for axis in (0, 1):
        a, c = z[same[:, 0], axis], z[same[:, 1], axis]
        r = float(np.corrcoef(a, c)[0, 1]) if len(same) > 2 and np.std(a) > 0 and np.std(c) > 0 else 0.0
        rho.append(float(np.clip(r, -0.99, 0.99)))
    return BaseErrorModel(tuple(float(v) for v in edges), tuple(probs), tuple(mixtures), stay, tuple(rho))


def fit_error_model(rec: ErrorRecords, params: ErrorStatsParams = ErrorStatsParams(), *, source: str = "",
                    grid_shape=(8, 6)) -> DetectorErrorModel:
    """Fit the detector-error model to measured records.

    Parameters
    ----------
    rec : ErrorRecords
        From :func:`trunkslam._error_stats.measure_detection_errors` (several runs: ``merge_records``).
    params : ErrorStatsParams
        The bins and the recurrence radius the records were measured with.
    source : str
        What the records are (written into the model).
    grid_shape : (int, int)
        Columns and rows of the false alarms' image grid.

    Returns
    -------
    DetectorErrorModel

    Notes
    -----
    1. Per class (salient; other trunks with their base in the image) and range bin: the detection rate and
       the core + wide mixture (:func:`fit_mixture`; a bin with fewer than 40 detections takes the class's
       pooled fit).
    2. Each detection is put in the component of higher responsibility; over consecutive detections of a
       tree, stay_wide = P(a wide one at k + 1 | a wide one at k), and rho the lag-1 correlation of the standardised
       errors (e - mu_c) / s_c of pairs in the same component.
    3. Misses of salient trunks: the rate per range x visible-fraction bin (an empty cell takes the class's
       rate), and P(missed at k + 1 | missed at k).
    4. False alarms: the mean count per frame, P(recurs at the world point's projection in the next frame),
       the recurrences' spread about it (1.4826 MAD, pooled over u and v), and the grid of where they appear
       (with one count added per cell, so that no cell is impossible).
    5. Splits: the rate per detected salient trunk, the offset's mean and sigma over the trunk's width.
       Merges: merged close pairs over close pairs, and the mean and sigma of the merged base's offset from
       the midpoint of the two true bases.
    """
    if not isinstance(rec, ErrorRecords):
        raise TypeError(f"rec: expected ErrorRecords (measure_detection_errors), got {type(rec).__name__}")
    s = rec.sightings
    if not len(s.get("frame", ())):
        raise ValueError("fit_error_model: the records hold no sighting; measure runs with labelled trunks")
    sal = s["salient"]
    salient = _fit_class(s, sal, params.range_bins_m)
    other = _fit_class(s, ~sal, params.range_bins_m) if (~sal & s["detected"]).sum() >= 2 else \
        BaseErrorModel(salient.range_bins_m, (0.0,) * len(salient.mixtures), salient.mixtures, salient.stay_wide,
                       salient.rho)
    rb = bin_index(s["range_m"], params.range_bins_m)
    vb = bin_index(s["visible_fraction"], params.visibility_bins)
    overall = float(1.0 - s["detected"][sal].mean()) if sal.any() else 0.0
    rate = tuple(tuple(float(1.0 - s["detected"][c].mean()) if (c := sal & (rb == i) & (vb == j)).sum() >= 10
                       else overall for j in range(len(params.visibility_bins) - 1))
                 for i in range(len(params.range_bins_m) - 1))
    missed = ~s["detected"][sal]
    pm = missed[consecutive_pairs(s["run"][sal], s["frame"][sal], s["tree_id"][sal])]
    misses = MissModel(tuple(map(float, params.range_bins_m)), tuple(map(float, params.visibility_bins)), rate,
                       float(pm[pm[:, 0], 1].mean()) if pm[:, 0].any() else overall)
    fa = rec.false_alarms
    W, H = (int(v) for v in rec.image_size)
    nxt = fa["has_next"]
    persist = float(fa["recurs_world"][nxt].mean()) if nxt.any() else 0.0
    jit = np.concatenate([fa["jitter_du"], fa["jitter_dv"]])
    jit = jit[np.isfinite(jit)]
    jitter = float(max(1.4826 * np.median(np.abs(jit - np.median(jit))), 1.0)) if len(jit) >= 5 else 3.0
    gc, gr = (int(v) for v in grid_shape)
    counts = np.ones((gr, gc))
    if len(fa["u"]):
        ci = np.clip((fa["u"] / W * gc).astype(int), 0, gc - 1)
        ri = np.clip((fa["v"] / H * gr).astype(int), 0, gr - 1)
        np.add.at(counts, (ri, ci), 1.0)
    false_alarms = FalseAlarmModel(len(fa["u"]) / max(rec.frames, 1), min(persist, 0.99), jitter, (gc, gr),
                                   tuple(float(v) for v in (counts / counts.sum()).ravel()))
    sp = rec.splits
    n_det = int((sal & s["detected"]).sum())
    if len(sp["du"]) >= 2:
        ow = np.column_stack([sp["du"], sp["dv"]]) / np.maximum(sp["width_px"], 1e-9)[:, None]
        mean_w, sig_w = tuple(map(float, ow.mean(axis=0))), tuple(float(max(v, 1e-3)) for v in ow.std(axis=0))
    else:
        mean_w, sig_w = (0.0, 0.0), (0.5, 0.5)
    splits = SplitModel(min(len(sp["du"]) / n_det, 1.0) if n_det else 0.0, mean_w, sig_w)
    mo = np.array(rec.merge_offsets, dtype=float).reshape(-1, 2)
    merges = MergeModel(rec.merges / rec.close_pairs if rec.close_pairs else 0.0, float(params.close_gap_px),
                        *((tuple(map(float, mo.mean(axis=0))), tuple(float(max(v, SIGMA_FLOOR_PX)) for v in mo.std(axis=0)))
                          if len(mo) >= 2 else ((0.0, 0.0), (1.0, 1.0))))
    return DetectorErrorModel(salient, other, misses, false_alarms, splits, merges, (W, H), source)


# --- the file ---------------------------------------------------------------------------------------------

def _to_lists(o):
    if isinstance(o, dict):
        return {k: _to_lists(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_to_lists(v) for v in o]
    return o


def save_error_model(model: DetectorErrorModel, path) -> Path:
    """Write ``model`` as a ``trunkslam-detector-errors/1`` JSON file (docs/formats.md); return the path."""
    if not isinstance(model, DetectorErrorModel):
        raise TypeError(f"model: expected DetectorErrorModel, got {type(model).__name__}")
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise ValueError(f"{path}: its folder {path.parent} does not exist; create it first")
    d = {"format": ERROR_MODEL_FORMAT, **_to_lists(asdict(model))}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(d, indent=1))
    tmp.replace(path)
    return path


def _tuples(o):
    if isinstance(o, list):
        return tuple(_tuples(v) for v in o)
    return o


def _section(d: dict, key: str, cls, path):
    import dataclasses

    if not isinstance(d.get(key), dict):
        raise ValueError(f"{path}: missing or malformed section {key!r} (docs/formats.md, detector-error model)")
    sec = d[key]
    names = {f.name for f in dataclasses.fields(cls)}
    missing = sorted(n for n in names if n not in sec)
    extra = sorted(set(sec) - names)
    if missing or extra:
        raise ValueError(f"{path}: section {key!r}: missing keys {missing}, unknown keys {extra}")
    return {k: _tuples(v) for k, v in sec.items()}


def load_error_model(path) -> DetectorErrorModel:
    """Read a ``trunkslam-detector-errors/1`` JSON file; a bad file raises ValueError naming it and the field."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such detector-error model file (write one with "
                         "benchmarks/fit_error_model.py)")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(d, dict) or d.get("format") != ERROR_MODEL_FORMAT:
        got = d.get("format") if isinstance(d, dict) else type(d).__name__
        raise ValueError(f"{path}: expected format {ERROR_MODEL_FORMAT!r}, got {got!r}")
    try:
        parts = {}
        for key in ("salient", "other"):
            sec = _section(d, key, BaseErrorModel, path)
            if not isinstance(sec["mixtures"], tuple) or not all(isinstance(m, dict) for m in d[key]["mixtures"]):
                raise ValueError(f"{path}: {key}.mixtures: expected a list of mixtures")
            sec["mixtures"] = tuple(Mixture(**{k: _tuples(v) for k, v in m.items()}) for m in d[key]["mixtures"])
            parts[key] = BaseErrorModel(**sec)
        for key, cls in (("misses", MissModel), ("false_alarms", FalseAlarmModel), ("splits", SplitModel),
                         ("merges", MergeModel)):
            parts[key] = cls(**_section(d, key, cls, path))
        size = d.get("image_size")
        if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)):
            raise ValueError(f"image_size: expected [width, height] in pixels, got {size!r}")
        return DetectorErrorModel(**parts, image_size=tuple(size), source=str(d.get("source", "")))
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
