"""The oracle detector: trunk bases from the simulator's ground truth, with controlled errors.

It tells detector errors from back-end errors: with no noise, no dropout and no false alarms, and the
true tree ids handed to the back end (known association), a closed-loop run measures the limit of the
back end on that trajectory. It reads only label dicts (``labels/*.json`` of ``docs/formats.md``) and the
image size, never images.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["OracleParams", "OracleDetection", "oracle_detections"]


@dataclass(frozen=True)
class OracleParams:
    """Errors the oracle adds to the ground truth.

    Parameters
    ----------
    pixel_sigma_px : float
        Standard deviation of the Gaussian noise added to u and v of each base point, pixels.
    dropout : float
        Probability that a salient trunk is not reported in a frame, in [0, 1).
    false_alarms_per_frame : float
        Mean of the Poisson number of spurious bases per frame, placed uniformly below the horizon row.
    salient_only : bool
        Report only salient trunks (the detector evaluation's ground truth); otherwise every trunk whose
        base is visible.
    model : trunkslam.DetectorErrorModel or None
        The measured detector-error model (:meth:`measured`): the errors are drawn from it frame after
        frame (``trunkslam._oracle_measured.MeasuredOracle``) in place of the three simple ones above,
        which must then stay 0, and from every labelled trunk whose base projects into the image
        (``salient_only`` does not apply). None: the simple oracle.
    """

    pixel_sigma_px: float = 0.0
    dropout: float = 0.0
    false_alarms_per_frame: float = 0.0
    salient_only: bool = True
    model: object = None

    @classmethod
    def measured(cls, model) -> "OracleParams":
        """The measured oracle: errors drawn from a :class:`trunkslam.DetectorErrorModel` (a fitted model, or
        the path of its ``trunkslam-detector-errors/1`` file)."""
        from pathlib import Path

        from trunkslam._error_model import load_error_model

        return cls(model=load_error_model(model) if isinstance(model, (str, Path)) else model)

    def __post_init__(self):
        if self.model is not None:
            from trunkslam._error_model import DetectorErrorModel

            if not isinstance(self.model, DetectorErrorModel):
                raise TypeError(f"OracleParams.model: expected trunkslam.DetectorErrorModel or None, got "
                                f"{type(self.model).__name__}")
            if self.pixel_sigma_px or self.dropout or self.false_alarms_per_frame:
                raise ValueError("OracleParams: a measured model replaces pixel_sigma_px, dropout and "
                                 "false_alarms_per_frame; leave them 0 (OracleParams.measured(model))")
        if not (math.isfinite(self.pixel_sigma_px) and self.pixel_sigma_px >= 0):
            raise ValueError(f"OracleParams.pixel_sigma_px: expected >= 0 pixels, got {self.pixel_sigma_px}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"OracleParams.dropout: expected a probability in [0, 1), got {self.dropout}")
        if not (math.isfinite(self.false_alarms_per_frame) and self.false_alarms_per_frame >= 0):
            raise ValueError("OracleParams.false_alarms_per_frame: expected a mean count >= 0, got "
                             f"{self.false_alarms_per_frame}")


@dataclass(frozen=True)
class OracleDetection:
    """One oracle base point: pixel (u, v), the true tree id (None for a false alarm) and, from the measured
    oracle, the trunk's image width in pixels (None: not given)."""

    base: tuple
    tree_id: int | None
    width_px: float | None = None


def oracle_detections(labels: dict, image_size, params: OracleParams = OracleParams(), *,
                      rng: np.random.Generator, horizon_v: float | None = None) -> list[OracleDetection]:
    """Base points of the labelled trunks of one frame, perturbed as ``params`` says.

    Parameters
    ----------
    labels : dict
        One frame's labels as in ``labels/*.json`` (key ``trunks``, each with ``tree_id``, ``base_uv``,
        ``salient``, ``base_visible``).
    image_size : tuple of int
        (width, height) in pixels: false alarms are drawn inside the image.
    params : OracleParams
    rng : numpy.random.Generator
        Source of all randomness (pass a seeded one for repeatable runs).
    horizon_v : float, optional
        Row of the horizon; false alarms are drawn below it (default: the middle row).

    Returns
    -------
    list of OracleDetection
        True detections first (in label order), then false alarms.

    Notes
    -----
    1. Keep the trunks that are salient (or, with ``salient_only=False``, whose base is visible).
    2. Drop each with probability ``dropout``.
    3. Add N(0, pixel_sigma_px^2) to u and v.
    4. Add Poisson(false_alarms_per_frame) bases uniform over the image below ``horizon_v``.
    """
    if not isinstance(labels, dict) or "trunks" not in labels:
        raise ValueError("labels: expected one frame's label dict with a 'trunks' list (labels/*.json)")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected numpy.random.Generator, got {type(rng).__name__}")
    width, height = (int(s) for s in image_size)
    out: list[OracleDetection] = []
    for t in labels["trunks"]:
        keep = bool(t.get("salient")) if params.salient_only else bool(t.get("base_visible"))
        if not keep:
            continue
        if params.dropout > 0 and rng.random() < params.dropout:
            continue
        u, v = (float(c) for c in t["base_uv"])
        if params.pixel_sigma_px > 0:
            u, v = u + rng.normal(0.0, params.pixel_sigma_px), v + rng.normal(0.0, params.pixel_sigma_px)
        out.append(OracleDetection((u, v), int(t["tree_id"])))
    n_false = rng.poisson(params.false_alarms_per_frame) if params.false_alarms_per_frame > 0 else 0
    v0 = height / 2.0 if horizon_v is None else float(np.clip(horizon_v, 0, height - 1))
    for _ in range(int(n_false)):
        out.append(OracleDetection((float(rng.uniform(0, width - 1)), float(rng.uniform(v0, height - 1))), None))
    return out
