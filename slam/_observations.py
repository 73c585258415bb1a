"""Observations of trunk bases: bearing (and optionally range) in the robot frame, with uncertainty.

The SLAM core knows nothing about images: :func:`observations_from_pixels` takes pixel coordinates and
a camera object duck-typed like ``sim.PinholeCamera`` (it needs ``pixel_bearing(uv)`` and
``ground_point(uv)``, both vectorised over (N, 2) pixel arrays).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Observation", "ObservationParams", "observations_from_pixels", "check_observations"]


@dataclass(frozen=True)
class Observation:
    """One sighting of a landmark from the current robot pose.

    Parameters
    ----------
    bearing : float
        atan2(y_r, x_r) of the landmark in the robot frame, radians, left positive, in (-pi, pi].
    sigma_bearing : float
        Standard deviation of ``bearing``, radians (> 0).
    range : float or None
        Horizontal distance robot origin -> trunk axis at the ground, metres; None for bearing-only.
    sigma_range : float or None
        Standard deviation of ``range``, metres (> 0); required when ``range`` is given.
    landmark_id : int or None
        The landmark's id when the caller knows the association (known-association mode), else None.
    angular_width : float or None
        Angle the trunk subtends at its base, radians, in (0, pi); None when not measured. A tree has one
        diameter D, seen under about D / d at distance d, so a sighting whose width and range give another
        diameter than the landmark's other sightings is a suspect one (``GraphParams.width_outlier_ratio``).
    """

    bearing: float
    sigma_bearing: float
    range: float | None = None
    sigma_range: float | None = None
    landmark_id: int | None = None
    angular_width: float | None = None

    def __post_init__(self):
        b, s = float(self.bearing), float(self.sigma_bearing)
        if not math.isfinite(b):
            raise ValueError(f"Observation.bearing: expected a finite angle in radians, got {self.bearing}")
        if not (math.isfinite(s) and s > 0):
            raise ValueError(f"Observation.sigma_bearing: expected a positive finite value in radians, "
                             f"got {self.sigma_bearing}")
        object.__setattr__(self, "bearing", math.atan2(math.sin(b), math.cos(b)))   # wrap to (-pi, pi]
        object.__setattr__(self, "sigma_bearing", s)
        if self.range is not None:
            r = float(self.range)
            if not (math.isfinite(r) and r > 0):
                raise ValueError(f"Observation.range: expected a positive finite distance in metres or None, "
                                 f"got {self.range}")
            if self.sigma_range is None or not (math.isfinite(float(self.sigma_range))
                                                and float(self.sigma_range) > 0):
                raise ValueError(f"Observation.sigma_range: a range needs a positive finite sigma in metres, "
                                 f"got {self.sigma_range}")
            object.__setattr__(self, "range", r)
            object.__setattr__(self, "sigma_range", float(self.sigma_range))
        elif self.sigma_range is not None:
            raise ValueError("Observation.sigma_range: given without a range; pass range= too or drop it")
        if self.landmark_id is not None:
            if isinstance(self.landmark_id, bool) or not isinstance(self.landmark_id, (int, np.integer)):
                raise TypeError(f"Observation.landmark_id: expected an int or None, got "
                                f"{type(self.landmark_id).__name__} {self.landmark_id!r}")
            object.__setattr__(self, "landmark_id", int(self.landmark_id))

        if self.angular_width is not None:
            a = self.angular_width
            if isinstance(a, bool) or not isinstance(a, (int, float, np.floating, np.integer)):
                raise TypeError(f"Observation.angular_width: expected a float in radians or None, got "
                                f"{type(a).__name__} {a!r}")
            if not (math.isfinite(float(a)) and 0 < float(a) < math.pi):
                raise ValueError(f"Observation.angular_width: expected a finite angle in (0, pi) radians or "
                                 f"None, got {a}")
            object.__setattr__(self, "angular_width", float(a))

    @property
    def has_range(self) -> bool:
        """True when the observation carries a range."""
        return self.range is not None


def check_observations(observations) -> list[Observation]:
    """Return ``observations`` as a list, raising TypeError if an element is not an :class:`Observation`."""
    if isinstance(observations, Observation):
        raise TypeError("observations: expected a list of Observation, got a single Observation; wrap it "
                        "in a list")
    obs = list(observations)
    for i, o in enumerate(obs):
        if not isinstance(o, Observation):
            raise TypeError(f"observations[{i}]: expected slam.Observation, got {type(o).__name__}")
    return obs


@dataclass(frozen=True)
class ObservationParams:
    """How pixel detections of trunk bases become bearings (and ranges).

    Parameters
    ----------
    pixel_sigma_px : float
        Standard deviation of the detected base point in u (and in v unless ``pixel_sigma_v_px`` is
        given), pixels.
    pixel_sigma_v_px : float or None
        Standard deviation in v, pixels; None: ``pixel_sigma_px`` (isotropic). The range depends on v
        only (through dr/dv ~ r^2 / (f h)), the bearing mostly on u.
    use_range : bool
        Add a range from the flat-ground back-projection of the base (default False: bearing-only).
    range_sigma_fraction : float
        Extra range uncertainty proportional to range (ground not flat, pitch error), fraction of range.
    min_range_sigma_m : float
        Floor of the range standard deviation, metres.
    max_range_m : float
        Ranges beyond this are dropped (the observation stays bearing-only), metres.
    range_to_axis : bool
        With ``widths_px`` given to :func:`observations_from_pixels`: add the trunk's radius, estimated
        from its width at the base, to the flat-ground range. A detector finds the lowest point of the
        trunk's silhouette, which is the point of the trunk's foot nearest to the camera, one radius in
        front of the axis that the map holds. Off for base points that are already on the axis (the
        oracle's).
    max_radius_m : float
        ``range_to_axis``: a width that gives a radius above this is not one trunk's (two merged trunks,
        a trunk with its shadow) and is not used, metres.
    jacobian_step_px : float
        Step of the central differences for the Jacobians w.r.t. (u, v), pixels.
    """

    pixel_sigma_px: float = 2.0
    pixel_sigma_v_px: float | None = None
    use_range: bool = False
    range_sigma_fraction: float = 0.1
    min_range_sigma_m: float = 0.1
    max_range_m: float = 30.0
    range_to_axis: bool = False
    max_radius_m: float = 0.4
    jacobian_step_px: float = 0.5

    def __post_init__(self):
        for name in ("pixel_sigma_px", "min_range_sigma_m", "max_range_m", "max_radius_m", "jacobian_step_px"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ObservationParams.{name}: expected a positive finite number, got {v}")
        if self.pixel_sigma_v_px is not None and not (math.isfinite(float(self.pixel_sigma_v_px))
                                                      and float(self.pixel_sigma_v_px) > 0):
            raise ValueError(f"ObservationParams.pixel_sigma_v_px: expected a positive finite number of "
                             f"pixels or None, got {self.pixel_sigma_v_px}")
        if not (math.isfinite(self.range_sigma_fraction) and self.range_sigma_fraction >= 0):
            raise ValueError(f"ObservationParams.range_sigma_fraction: expected >= 0, "
                             f"got {self.range_sigma_fraction}")


def observations_from_pixels(bases_uv, camera, params: ObservationParams = ObservationParams(),
                             landmark_ids=None, widths_px=None) -> list[Observation]:
    """Bearings (and optional ranges) of trunk bases seen at pixels ``bases_uv``.

    Parameters
    ----------
    bases_uv : array_like, shape (N, 2)
        Pixel coordinates (u, v) of the trunk bases (OpenCV convention).
    camera : object
        Camera model with ``pixel_bearing(uv) -> (N,)`` and ``ground_point(uv) -> (N, 2)``, like
        ``sim.PinholeCamera``.
    params : ObservationParams
        Pixel noise and range options.
    landmark_ids : sequence of int, optional
        Known landmark ids, one per base (known-association mode).
    widths_px : sequence of float, optional
        Width of each trunk at its base, pixels (NaN or 0: unknown): each observation's
        ``angular_width``, and with ``params.range_to_axis`` the foot -> axis range correction.

    Returns
    -------
    list of Observation
        One per base, in order.

    Notes
    -----
    1. b = camera.pixel_bearing(u, v).
    2. J_b = [db/du, db/dv] by central differences; sigma_b^2 = J_b Sigma_uv J_b^T with
       Sigma_uv = diag(sigma_u^2, sigma_v^2) (first-order propagation of the pixel noise).
    3. With ``use_range``: r = |camera.ground_point(u, v)| (flat ground), J_r likewise and
       sigma_r^2 = J_r Sigma_uv J_r^T + (range_sigma_fraction r)^2, floored at ``min_range_sigma_m``.
       The ray through the base is nearly parallel to the ground far away, so dr/dv grows like r^2 / (f h):
       the range is much less certain than the bearing and worse with distance. Bases at or above the
       horizon, or farther than ``max_range_m``, keep a bearing only.
    4. With a width w: the trunk subtends alpha = |b(u - w/2, v) - b(u + w/2, v)|, the observation's
       ``angular_width`` (None for w NaN or 0).
    5. With ``range_to_axis`` and a width w: a cylinder of radius R whose axis is at distance d is seen under sin(alpha / 2) = R / d, and the
       base point is its nearest point, at r = d - R, so R = r s / (1 - s) with s = sin(alpha / 2), and
       the range becomes r + R, unless R > ``max_radius_m``. (The error of R, about 5 % of R, is left out
       of sigma_r: a centimetre.)
    """
    uv = np.asarray(bases_uv, dtype=float)
    if uv.ndim == 1 and uv.size == 2:
        uv = uv[None, :]
    if uv.size == 0:
        return []
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"bases_uv: expected an array of shape (N, 2) of pixel coordinates, got shape "
                         f"{np.shape(bases_uv)}")
    if not np.all(np.isfinite(uv)):
        raise ValueError(f"bases_uv: expected finite pixel coordinates, got NaN/inf in rows "
                         f"{np.flatnonzero(~np.all(np.isfinite(uv), axis=1)).tolist()}")
    for attr in ("pixel_bearing", "ground_point"):
        if not callable(getattr(camera, attr, None)):
            raise TypeError(f"camera: expected an object with a {attr}(uv) method like sim.PinholeCamera, "
                            f"got {type(camera).__name__}")
    if not isinstance(params, ObservationParams):
        raise TypeError(f"params: expected ObservationParams, got {type(params).__name__}")
    n = len(uv)
    if landmark_ids is not None:
        landmark_ids = list(landmark_ids)
        if len(landmark_ids) != n:
            raise ValueError(f"landmark_ids: expected one id per base ({n}), got {len(landmark_ids)}")
    if widths_px is not None:
        widths_px = np.asarray(widths_px, dtype=float).reshape(-1)
        if len(widths_px) != n:
            raise ValueError(f"widths_px: expected one width per base ({n}), got {len(widths_px)}")
        if np.any(widths_px[np.isfinite(widths_px)] < 0):
            raise ValueError("widths_px: expected widths >= 0 pixels (NaN for unknown)")
    h = params.jacobian_step_px
    s_u = params.pixel_sigma_px
    s_v = params.pixel_sigma_px if params.pixel_sigma_v_px is None else float(params.pixel_sigma_v_px)
    du, dv = np.array([h, 0.0]), np.array([0.0, h])

    def wrap(a):
        return np.arctan2(np.sin(a), np.cos(a))

    b = np.asarray(camera.pixel_bearing(uv), dtype=float)
    db_du = wrap(camera.pixel_bearing(uv + du) - camera.pixel_bearing(uv - du)) / (2 * h)
    db_dv = wrap(camera.pixel_bearing(uv + dv) - camera.pixel_bearing(uv - dv)) / (2 * h)
    sigma_b = np.hypot(s_u * db_du, s_v * db_dv)          # sqrt(J Sigma_uv J^T), Sigma_uv = diag(s_u^2, s_v^2)
    sigma_b = np.maximum(sigma_b, 1e-9)

    alpha = None
    if widths_px is not None:
        half = np.where(np.isfinite(widths_px), widths_px, 0.0)[:, None] * np.array([0.5, 0.0])
        alpha = np.abs(wrap(camera.pixel_bearing(uv - half) - camera.pixel_bearing(uv + half)))
    r = sigma_r = None
    if params.use_range:
        r = np.linalg.norm(camera.ground_point(uv), axis=1)
        dr_du = (np.linalg.norm(camera.ground_point(uv + du), axis=1)
                 - np.linalg.norm(camera.ground_point(uv - du), axis=1)) / (2 * h)
        dr_dv = (np.linalg.norm(camera.ground_point(uv + dv), axis=1)
                 - np.linalg.norm(camera.ground_point(uv - dv), axis=1)) / (2 * h)
        sigma_r = np.sqrt((s_u * dr_du) ** 2 + (s_v * dr_dv) ** 2
                          + (params.range_sigma_fraction * r) ** 2)      # J_r Sigma_uv J_r^T + (k r)^2
        sigma_r = np.maximum(sigma_r, params.min_range_sigma_m)
        if params.range_to_axis and widths_px is not None:
            s_half = np.sin(np.minimum(alpha, np.pi / 2) / 2)
            R = r * s_half / (1.0 - s_half)                              # d = r + R, R = r s / (1 - s)
            r = r + np.where(R <= params.max_radius_m, R, 0.0)               # wider: not one trunk's width

    out = []
    for i in range(n):
        lid = None if landmark_ids is None else landmark_ids[i]
        ri = si = None
        if r is not None and np.isfinite(r[i]) and np.isfinite(sigma_r[i]) and 0 < r[i] <= params.max_range_m:
            ri, si = float(r[i]), float(sigma_r[i])
        ai = float(alpha[i]) if alpha is not None and 0 < alpha[i] < math.pi else None
        out.append(Observation(float(b[i]), float(sigma_b[i]), ri, si, lid, ai))
    return out
