"""The measured oracle: trunk bases from the ground truth with errors drawn from the measured detector-error
model (``trunkslam._error_model``), frame after frame, so that the back ends meet the real detector's
errors (heavy-tailed displaced bases that stay displaced, misses that last, false alarms that recur on
the same place on the ground, splits and merges) without rendering or detecting.
"""

from __future__ import annotations

import math

import numpy as np

from trunkslam._error_model import DetectorErrorModel, Mixture
from trunkslam._error_stats import close_pairs
from trunkslam._oracle import OracleDetection

__all__ = ["MeasuredOracle", "markov_next", "as_trunks"]


def markov_next(prev: bool | None, marginal: float, stay: float) -> float:
    """Probability that a two-state chain is in its "on" state now.

    Parameters
    ----------
    prev : bool or None
        Its state in the previous frame (None: not seen then).
    marginal : float
        The stationary probability pi of "on".
    stay : float
        P(on now | on before) = s.

    Returns
    -------
    float
        pi without a previous state; s after "on"; after "off" pi (1 - s) / (1 - pi), which keeps pi
        stationary (pi = pi s + (1 - pi) q), clipped to [0, 1] when s < pi would need q > 1.
    """
    if prev is None:
        return marginal
    if prev:
        return stay
    if marginal >= 1.0:
        return 1.0
    return float(np.clip(marginal * (1.0 - stay) / (1.0 - marginal), 0.0, 1.0))


class MeasuredOracle:
    """Draws one frame's detections after another from a :class:`DetectorErrorModel`.

    Parameters
    ----------
    model : DetectorErrorModel
    camera : sim.PinholeCamera
        The run's camera (``project_robot``, ``ground_point``; width and height those of the model).
    rng : numpy.random.Generator
        Source of all randomness.

    Notes
    -----
    Per frame (:meth:`frame`), given the labels and the true pose:

    1. Candidates: the labelled trunks whose ``base_uv`` lies in the image, salient or not (class
       ``salient`` or ``other`` of the model).
    2. Merges: each close pair of salient candidates (:func:`trunkslam._error_stats.close_pairs`) is, with
       probability ``merges.per_close_pair``, reported as one detection at the midpoint of the two bases
       plus the merge's offset (``offset_mean_px``, ``offset_sigma_px``), with the id of the wider trunk.
    3. Detection: a salient trunk is missed with the probability of its range and visible fraction, as a
       Markov chain over frames (:func:`markov_next` with ``misses.stay_missed``); another trunk is detected
       with its class's probability per range bin.
    4. Base error: whether the trunk's base is displaced (in a wide component) follows a Markov chain
       (``stay_wide``) with the bin's wide weight as its stationary probability; a displaced base keeps its
       wide component, a newly displaced one draws it by the wide weights. The standardised error z follows
       an AR(1), z_k = rho z_(k-1) + sqrt(1 - rho^2) n_k, while the trunk stays in one component from one
       frame to the next (fresh otherwise); e = mu_c + s_c z.
    5. Splits: a detected salient trunk gets a second detection (no id) with probability
       ``splits.per_detection``, its offset drawn in units of the trunk's width.
    6. False alarms: structures on the ground. Each one of the last frame recurs with probability
       ``persist``, reported at its ground point's projection plus N(0, jitter^2) (it dies when that leaves
       the image); Poisson(per_frame (1 - persist)) new ones appear in grid cells drawn from ``grid_prob``
       (uniform within the cell) and are put on the ground by the flat-ground back-projection (one at or
       above the horizon is reported once and not kept).
    """

    def __init__(self, model: DetectorErrorModel, camera, rng: np.random.Generator):
        if not isinstance(model, DetectorErrorModel):
            raise TypeError(f"model: expected DetectorErrorModel, got {type(model).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng: expected numpy.random.Generator, got {type(rng).__name__}")
        size = (int(camera.width), int(camera.height))
        if size != tuple(model.image_size):
            raise ValueError(f"model: measured on {model.image_size[0]}x{model.image_size[1]} images, the camera's "
                             f"are {size[0]}x{size[1]}; fit a model on runs of this image size")
        self.model, self.camera, self.rng = model, camera, rng
        self._trees: dict = {}          # tree id -> (frame, detected, component, z)
        self._ghosts = np.zeros((0, 2))   # world (x, y) of the false alarms of the last frame
        self._k = 0

    def frame(self, labels: dict, pose) -> list[OracleDetection]:
        """The detections of the next frame: true detections (with their tree ids) first, then splits and
        false alarms (tree id None)."""
        if not isinstance(labels, dict) or "trunks" not in labels:
            raise ValueError("labels: expected one frame's label dict with a 'trunks' list (labels/*.json)")
        W, H = self.model.image_size
        cand = [t for t in labels["trunks"] if t.get("base_uv") is not None
                and 0 <= float(t["base_uv"][0]) <= W - 1 and 0 <= float(t["base_uv"][1]) <= H - 1]
        out = self._merges(cand)
        merged = {tid for _, ids, _ in out for tid in ids}
        true, extra = [], []
        for t in cand:
            tid = int(t["tree_id"])
            if tid in merged:
                self._trees.pop(tid, None)
                continue
            det = self._detect(t)
            if det is None:
                continue
            true.append(OracleDetection(det, tid, float(t["width_px"])))
            sp = self.model.splits
            if t.get("salient") and self.rng.random() < sp.per_detection:
                off = (np.asarray(sp.mean_over_width) + np.asarray(sp.sigma_over_width)
                       * self.rng.standard_normal(2)) * float(t["width_px"])
                extra.append(OracleDetection(tuple(float(c) for c in np.asarray(t["base_uv"], float) + off), None))
        true = [OracleDetection(b, ids[0], w) for b, ids, w in out] + true
        fa = self._false_alarms(pose)
        self._k += 1
        return true + extra + fa

    # --- steps -----------------------------------------------------------------------------------------

    def _merges(self, cand) -> list:
        sal = [t for t in cand if t.get("salient")]
        p = self.model.merges.per_close_pair
        used, out = set(), []
        if p <= 0:
            return out
        for a, b in close_pairs(sal, self.model.merges.close_gap_px):
            if a in used or b in used or self.rng.random() >= p:
                continue
            used.update((a, b))
            ta, tb = sal[a], sal[b]
            mid = 0.5 * (np.asarray(ta["base_uv"], float) + np.asarray(tb["base_uv"], float))
            mm = self.model.merges
            e = np.asarray(mm.offset_mean_px) + np.asarray(mm.offset_sigma_px) * self.rng.standard_normal(2)
            first = ta if float(ta["width_px"]) >= float(tb["width_px"]) else tb
            second = tb if first is ta else ta
            span = abs(float(ta["base_uv"][0]) - float(tb["base_uv"][0])) + 0.5 * (float(ta["width_px"])
                                                                              + float(tb["width_px"]))
            out.append((tuple(float(c) for c in mid + e), (int(first["tree_id"]), int(second["tree_id"])), span))
        return out

    def _detect(self, t):
        """The drawn base of one candidate, or None when it is missed this frame."""
        tid, r = int(t["tree_id"]), float(t["range"])
        salient = bool(t.get("salient"))
        cls = self.model.salient if salient else self.model.other
        prev = self._trees.get(tid)
        seen = prev is not None and prev[0] == self._k - 1
        if salient:
            mm = self.model.misses
            p_miss = markov_next((not prev[1]) if seen else None, mm.miss_prob(r, float(t.get("visible_fraction", 1.0))),
                                 mm.stay_missed)
            detected = self.rng.random() >= p_miss
        else:
            i = int(np.clip(np.searchsorted(cls.range_bins_m, r, side="right") - 1, 0, len(cls.detect_prob) - 1))
            detected = self.rng.random() < cls.detect_prob[i]
        if not detected:
            self._trees[tid] = (self._k, False, None, None)
            return None
        m: Mixture = cls.mixture(r)
        was_on = seen and prev[1]
        prev_c = prev[2] if was_on else None              # the component of the last detection, 0 the core
        wide = self.rng.random() < markov_next(None if prev_c is None else prev_c > 0, m.weight_wide, cls.stay_wide)
        k = len(m.weights)
        if not wide:
            c = 0
        elif prev_c is not None and 0 < prev_c < k:
            c = prev_c                                    # a displaced base stays displaced the same way
        else:
            c = 1 + int(self.rng.choice(k - 1, p=np.asarray(m.weights[1:]) / max(sum(m.weights[1:]), 1e-300)))
        n = self.rng.standard_normal(2)
        if prev_c == c and prev[3] is not None:
            rho = np.asarray(cls.rho)
            z = rho * prev[3] + np.sqrt(1.0 - rho ** 2) * n        # AR(1) within one component
        else:
            z = n
        e = np.asarray(m.means[c]) + np.asarray(m.sigmas[c]) * z
        self._trees[tid] = (self._k, True, c, z)
        return tuple(float(c) for c in np.asarray(t["base_uv"], float) + e)

    def _false_alarms(self, pose) -> list[OracleDetection]:
        from sim._camera import robot_to_world, world_to_robot

        fm = self.model.false_alarms
        W, H = self.model.image_size
        rng = self.rng
        out, kept = [], []
        if len(self._ghosts):
            alive = self._ghosts[rng.random(len(self._ghosts)) < fm.persist]
            if len(alive):
                xy_r = world_to_robot(alive, pose)
                uv, depth = self.camera.project_robot(np.column_stack([xy_r, np.zeros(len(xy_r))]))
                uv = uv + rng.normal(0.0, fm.jitter_sigma_px, uv.shape)
                ok = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
                for j in np.flatnonzero(ok):
                    out.append(OracleDetection((float(uv[j, 0]), float(uv[j, 1])), None))
                    kept.append(alive[j])
        n_new = int(rng.poisson(fm.birth_per_frame)) if fm.birth_per_frame > 0 else 0
        if n_new:
            gc, gr = fm.grid_shape
            cells = rng.choice(gc * gr, size=n_new, p=np.asarray(fm.grid_prob) / np.sum(fm.grid_prob))
            u = (cells % gc + rng.random(n_new)) * W / gc
            v = (cells // gc + rng.random(n_new)) * H / gr
            uv = np.column_stack([np.clip(u, 0, W - 1), np.clip(v, 0, H - 1)])
            xy = robot_to_world(self.camera.ground_point(uv), pose)
            for j in range(n_new):
                out.append(OracleDetection((float(uv[j, 0]), float(uv[j, 1])), None))
                if np.all(np.isfinite(xy[j])) and math.hypot(*(xy[j] - np.asarray(pose[:2], float))) < 1e3:
                    kept.append(xy[j])
        self._ghosts = np.array(kept, dtype=float).reshape(-1, 2)
        return out


def as_trunks(detections) -> list:
    """The measured oracle's detections as ``landmarks.Trunk`` objects, so that the closed loop treats them as
    it treats a detector's: each is a vertical segment 40 px tall above its base, its side contours one
    width apart at the base (the label's ``width_px``, the span of both trunks for a merge, 0 for a false
    alarm or a split). The width is what moves the reported map's ranges from the foot to the axis
    (``LoopParams.resolve_to_axis``) and what tells a trunk cut by the image border (``cut_by_border``)."""
    from landmarks import Trunk

    out = []
    for d in detections:
        u, v = d.base
        h = 0.5 * (d.width_px or 0.0)
        out.append(Trunk(base=(u, v), top=(u, v - 40.0), left=[[u - h, v - 40.0], [u - h, v]],
                         right=[[u + h, v - 40.0], [u + h, v]], width=2.0 * h, score=1.0))
    return out
