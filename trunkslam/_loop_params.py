"""The closed loop's settings: :class:`LoopParams`, its dense-stand preset and the loop's detector configuration."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from slam import SlamParams
from slam._backend import BACKENDS
from slam._observations import ObservationParams
from trunkslam._oracle import OracleParams

__all__ = ["DETECTORS", "DENSE_STAND_MAX_RANGE_M", "dense_stand_slam", "LoopParams", "loop_detector_params",
           "ParallaxParams", "ShadowParams"]

DETECTORS = ("edgeflow", "gabor", "asmar", "oracle")
DENSE_STAND_MAX_RANGE_M = 20.0   # LoopParams.dense_stand(): detections farther than this are not handed over
DENSE_STAND_MIN_SIGHTINGS = 8    # LoopParams.dense_stand(): landmarks seen fewer times are not resolved
DENSE_STAND_MAX_RANGE_RESIDUAL_M = 0.8   # LoopParams.dense_stand(): median |range residual| above this, metres
DENSE_STAND_GROUND_CUT = 3.0   # LoopParams.dense_stand(): BaseParams.ground_cut of its detector, trunk widths


def dense_stand_slam(bearing_only: bool = False) -> SlamParams:
    """The back ends' settings of :meth:`LoopParams.dense_stand`: :meth:`slam.SlamParams.closed_loop` (of a
    bearing-only stream with ``bearing_only``) without the graph's range bias per landmark or the bearing
    weight from the width's consistency or the width gate (measured in parks only)."""
    p = SlamParams.closed_loop(bearing_only=bearing_only)
    a = replace(p.association, gates=replace(p.association.gates, width_ratio=None))
    return replace(p, association=a, graph=replace(p.graph, range_bias_sigma_m=None, width_outlier_ratio=None))


def _check_number(name: str, v, zero_ok: bool, unit: str):
    if (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
            or (v < 0 if zero_ok else v <= 0)):
        raise ValueError(f"{name}: expected a finite number of {unit} {'>= 0' if zero_ok else '> 0'}, got {v!r}")


@dataclass(frozen=True)
class ShadowParams:
    """The end-of-run test of a landmark B against a nearer landmark A whose displaced copy it is
    (:func:`trunkslam._map_resolve.shadowed_landmarks`): B is left out of the reported map.

    Parameters
    ----------
    bearing_sigma_deg : float
        Bearing sigma of the test, degrees: the detector's bearing error with the uncertainty of the
        smoothed poses and of A's position.
    max_bearing_chi2 : float
        B's bearings fit A when the mean of their squared residuals at A's position, over
        ``bearing_sigma_deg`` squared, is at most this (dimensionless).
    min_range_excess_m : float
        B's ranges must exceed A's predicted ones by at least this in the median, metres: B is read behind A.
    co_sighting_deg : float
        A and B sighted in one frame with bearings closer than this, degrees, are two trees and are not judged.
    """

    bearing_sigma_deg: float = 1.0
    max_bearing_chi2: float = 3.0
    min_range_excess_m: float = 1.0
    co_sighting_deg: float = 3.0

    def __post_init__(self):
        _check_number("ShadowParams.bearing_sigma_deg", self.bearing_sigma_deg, False, "degrees")
        _check_number("ShadowParams.max_bearing_chi2", self.max_bearing_chi2, False, "squared sigmas")
        _check_number("ShadowParams.min_range_excess_m", self.min_range_excess_m, True, "metres")
        _check_number("ShadowParams.co_sighting_deg", self.co_sighting_deg, False, "degrees")


@dataclass(frozen=True)
class ParallaxParams:
    """The end-of-run test of a landmark against its bearings' parallax
    (:func:`trunkslam._map_resolve.parallax_landmarks`): a landmark whose bearings alone place it farther
    than both limits from its estimate is left out of the reported map.

    Parameters
    ----------
    max_shift_sigma : float
        Largest shift to the bearing-only position, in standard deviations of that position along the shift.
    min_shift_m : float
        Shifts up to this many metres are kept whatever their sigma.
    """

    max_shift_sigma: float = 5.0
    min_shift_m: float = 1.0

    def __post_init__(self):
        _check_number("ParallaxParams.max_shift_sigma", self.max_shift_sigma, False, "standard deviations")
        _check_number("ParallaxParams.min_shift_m", self.min_shift_m, True, "metres")


@dataclass(frozen=True)
class LoopParams:
    """What a closed-loop run does.

    Parameters
    ----------
    detector : str
        "edgeflow", "gabor", "asmar" (``landmarks.detect_trunks`` methods) or "oracle" (ground truth).
    backends : tuple of str
        Back ends to run, each of ``slam.BACKENDS``.
    association : str
        "auto" (the back ends associate) or "known" (true tree ids are handed over; oracle only).
    oracle : OracleParams
        Errors of the oracle detector.
    observation : ObservationParams
        Pixel noise of the base points (-> bearing sigma) and the range. The loop's default adds the
        flat-ground range of each base (``use_range=True``): the camera's mount height and pitch are
        known, and a forward-looking camera sees a tree ahead over only a few degrees of parallax, which
        the heading drift of odometry swamps. ``--bearing-only`` turns it off.
        ``ObservationParams(range_to_axis=True)`` moves a real detector's range from the trunk's foot to
        its axis (the radius from the trunk's width at the base, :func:`base_width_px`); it is off because
        wide detections (forest) give wrong radii.
    slam : SlamParams
        Settings of the back ends. The loop sets the run-specific fields itself: the association mode
        (from ``association``), ``initial_pose`` (the true first pose), ``final_batch`` and ``use_range``
        (from ``observation``), and, for gtsam bearing-only runs, the promotion parallax below. Default
        :meth:`slam.SlamParams.closed_loop`: a range bias per landmark in the graph (sigma 0.5 m; a
        detector's flat-ground ranges are off by a per-tree constant when a base is found on a shadow or
        up the trunk), the bearing weight and the gate from each detection's width (a base found up the
        trunk paired with its tree at the range its width gives) and the right-invariant EKF.
        ``SlamParams.ranged()`` is the plain graph; bearing-only runs take
        ``SlamParams.closed_loop(bearing_only=True)``.
    seed : int
        Seed of the oracle's noise.
    odometry_floor_xy_m, odometry_floor_theta_rad : float
        Floors of the per-step odometry sigmas handed to the back ends (metres, radians): the
        simulator's noise is zero for a step of zero length, a filter must never be told that.
    final_batch : bool
        gtsam: batch Levenberg-Marquardt at the end of the run.
    bearing_only_min_parallax_deg : float or None
        gtsam, bearing-only runs: the parallax a candidate track needs before it becomes a landmark,
        degrees, in place of the associator's 5 (None: the associator's). A camera looking ahead sees a
        tree at 8-30 m over 4-15 degrees of parallax per pass, so at 5 degrees many trees never enter the
        map; gtsam re-solves every landmark in its batch step, so one that enters loose is fixed later.
        The EKF keeps 5 degrees: it linearises a landmark once, where it enters.
    border_trunks : tuple of str
        Real detectors: the back ends that are handed the trunks whose one side is the image border
        (``landmarks.SymmetryParams.border_sides``, :func:`cut_by_border`); the others get them dropped
        before the observations are made (the detector's score still counts them). Such a trunk's base is
        the midpoint of its one real side and the border column, so its bearing is biased towards the
        image centre. Default ``("gtsam",)``: the smoother's robust kernel and batch step absorb the bias
        and gain from the extra sightings, while the filter cannot undo a biased update. ``()`` drops them
        for both (``trunkslam run --drop-border-trunks``).
    resolve_biased_map : bool
        gtsam with ``slam.graph.range_bias_sigma_m``: report each landmark re-solved from its sightings at the
        smoothed poses with unbiased ranges (:func:`resolve_landmarks`) instead of the graph's landmark,
        whose depth follows its bearings' parallax once its range bias is free.
    resolve_range_sigma_fraction : float
        The re-solve's range noise, per metre of range (m/m): sigma_r^2 = J_r Sigma_uv J_r^T + (f r)^2 with
        this f in place of ``observation.range_sigma_fraction``. The graph's 0.1 also covers each tree's
        constant range offset (modelled there by the bias variables); what is left once it is removed is
        about 2.5 % of the range, so 0.025.
    resolve_to_axis : bool
        Real detectors: in the re-solve, move each landmark's ranges from the trunk's foot (the nearest
        point of the trunk, where the base pixel is) to its axis (where the map's tree is) by the median
        over its sightings of the radius each sighting's width gives (``range_to_axis`` of
        :func:`observations_from_pixels`: R = r s / (1 - s), s = sin(alpha / 2), 0 above
        ``observation.max_radius_m``). A tree has one radius, so the median is robust to the wide
        detections that make the per-sighting correction harmful inside the graph. Only the reported map
        changes; the trajectory does not. Ignored when ``observation.range_to_axis`` already corrects
        every range.
    resolve_max_short_range_m : float or None
        gtsam with ``slam.graph.range_bias_sigma_m``: a landmark whose range bias at the graph's optimum is
        below minus this, metres (its ranges shorter than its distance: bases found below the trunk's foot,
        on its shadow or on the ground in front of it), is not resolved. Such a base is a point on the
        ground nearer the camera, which the bearings see as well, so neither the ranges nor the parallax
        place the tree. The landmark stays in the graph, and the trajectory keeps its sightings, but it is
        left out of the reported map and counted in ``metrics.json``'s ``unresolved_landmarks``. A
        positive bias (a base up the trunk, a foot hidden behind something) leaves the bearings on the
        trunk's axis and is not judged. None: every landmark is reported.
    resolve_min_ranged_fraction : float or None
        gtsam with ``slam.graph.range_bias_sigma_m``, ranged runs: a landmark fewer than this fraction of whose
        sightings have a range (bases at or above the horizon or beyond ``observation.max_range_m``: a
        crown, a hidden foot, a false alarm in the canopy) is not resolved either: placed by parallax alone,
        from sightings not known to be of one trunk's foot. Left out of the map and counted with the
        above. None: not judged.
    resolve_min_sightings : int or None
        Any back end, ranged or not: a landmark with fewer sightings than this at the end of the run (a
        recurring false alarm, a short run of displaced bases, a piece split off a tree) is left out of
        the reported map and counted in ``unresolved_landmarks`` (:func:`few_sighting_landmarks`); it stays
        in the back end. None (the default): not judged.
    resolve_max_range_residual_m : float or None
        Any back end, ranged runs: a landmark the median of whose absolute range residuals at the back end's
        final estimate exceeds this, metres (:func:`range_residual_landmarks`: its sightings came from two
        trees on nearly one ray, or from bases displaced by different amounts, and it sits between them),
        is left out of the reported map the same way. Measured on the back end's own map (in a dense stand,
        without the graph's range bias). None (the default): not judged.
    resolve_shadowed : ShadowParams or None
        gtsam, ranged runs: at the end of the run, at its smoothed poses, a landmark B whose sightings' bearings point at a
        nearer landmark A over the whole run's parallax, whose ranges are longer than A's predicted ones,
        and which is never sighted in one frame with A near A's bearing, is a run of A's tree's sightings
        whose bases were found up the trunk (a foot hidden by a bush or a rock, sides that stopped on the
        bark), which the association did not pair with A: B is left out of the reported map and counted in
        ``unresolved_landmarks`` (:func:`shadowed_landmarks`). None (the default): not judged.
    resolve_parallax : ParallaxParams or None
        gtsam, ranged runs: a landmark whose bearings alone, at the run's smoothed poses, place it
        farther from its estimate than ``ParallaxParams`` allows (a tree whose bases were found up the trunk
        in most of its sightings, its ranges all long by a similar fraction, so that they agree with the
        landmark they place behind the trunk) is left out of the reported map the same way
        (:func:`parallax_landmarks`). None (the default): not judged.
    max_detection_range_m : float or None
        Detections whose flat-ground range exceeds this, or that have none (a base at or above the
        horizon), are not handed to the back ends, metres (None: every detection is). In a stand whose
        trees are a few metres apart, a far tree has neighbours behind and in front of it within a degree
        of its bearing, and its flat-ground range, whose error grows like r^2 / (f h), cannot tell them
        apart: a far sighting paired with the wrong one of them bends the trajectory, and far sightings
        of two trees start one candidate track. A base displaced up the trunk also reads as a far one.
        The trees are seen again when nearer. Own association with ranges only: with the true ids
        (``association="known"``) or bearings only every detection is handed over. Off by default: in a
        sparse stand far sightings are unambiguous and carry information the loop needs;
        :meth:`dense_stand` turns it on at 20 m.
    detector_params : landmarks.DetectorParams or None
        The real detectors' parameters (None: ``landmarks.DetectorParams()``, the detector's own
        defaults). Default :func:`loop_detector_params`: the detector's defaults with three steps off
        (the base refinement's ``"surround"`` rule and its 5-width cap, the split of touching trunks,
        the extra tree colours of the colour check). Those steps raise the detector's clean rate and
        recall, but the loop needs accurate foot rows for its ranges and few repeated false alarms, and
        on the loop's tuning seeds they made its trajectories worse and its false alarms more frequent
        (docs/experiments.md, "Closed loop"); and with one step on: the base refinement's search for the
        foot (``BaseParams.foot_search``), which cuts sides that ran down a trunk's cast shadow where the
        region leaves the bark's colour (a camera facing the sun; the shadow's flat-ground ranges are
        metres short).
    """

    detector: str = "edgeflow"
    backends: tuple = ("ekf", "gtsam")
    association: str = "auto"
    oracle: OracleParams = field(default_factory=OracleParams)
    observation: ObservationParams = field(default_factory=lambda: ObservationParams(use_range=True))
    slam: SlamParams = field(default_factory=SlamParams.closed_loop)
    seed: int = 0
    odometry_floor_xy_m: float = 1e-3
    odometry_floor_theta_rad: float = 1e-4
    final_batch: bool = True
    bearing_only_min_parallax_deg: float | None = 3.0
    resolve_biased_map: bool = True
    resolve_range_sigma_fraction: float = 0.025
    resolve_to_axis: bool = True
    resolve_max_short_range_m: float | None = 0.5
    resolve_min_ranged_fraction: float | None = 0.5
    resolve_min_sightings: int | None = None
    resolve_max_range_residual_m: float | None = None
    resolve_shadowed: ShadowParams | None = None
    resolve_parallax: ParallaxParams | None = None
    border_trunks: tuple = ("gtsam",)
    max_detection_range_m: float | None = None
    detector_params: Any = field(default_factory=lambda: loop_detector_params())

    @classmethod
    def dense_stand(cls, **overrides) -> LoopParams:
        """The loop's configuration for a dense stand (trees a few metres apart, as in ``forest``): the
        defaults with ``max_detection_range_m`` 20 m, so that far sightings, which cannot tell a tree from
        its neighbours on nearly the same ray, do not reach the back ends, and without the graph's range
        bias per landmark (``slam.graph.range_bias_sigma_m`` None, :data:`dense_stand_slam`): among close
        trees a landmark's free bias lets its depth follow whichever tree its sightings came from, while
        the plain ranges hold it (and gtsam's end-of-run re-association, which needs unbiased ranges, runs).
        Its detector has no search for the foot (``loop_detector_params(foot_search=0.0)``): under a canopy no
        hard cast shadow lies below a foot, and the rows the search cuts there are bark. It has the base
        refinement's ground cut instead (``loop_detector_params(ground_cut=3.0)``): among close trunks a side
        often runs on past the foot down the edge of a nearer trunk beside it, and litter as bright as the
        bark lets the extension cross the foot; the cut moves such a base up to where the region between the
        sides turns from the bark's colour to that of the ground beside them. Its reported maps
        leave out the landmarks seen fewer than 8 times (``resolve_min_sightings``), those whose ranges
        miss them by more than 0.8 m in the median (``resolve_max_range_residual_m``), those whose bearings
        alone place them elsewhere (``resolve_parallax``) and the displaced copies of a nearer landmark
        (``resolve_shadowed``): a tree's sightings whose bases were found up the trunk, read behind it
        (these two gtsam's only: they need the smoothed poses; the EKF's are each the filter's at its time).

        Parameters
        ----------
        **overrides
            Any other ``LoopParams`` field (``detector``, ``oracle``, ``observation``, ...).

        Returns
        -------
        LoopParams
        """
        return cls(**{"max_detection_range_m": DENSE_STAND_MAX_RANGE_M, "slam": dense_stand_slam(),
                      "detector_params": loop_detector_params(foot_search=0.0, ground_cut=DENSE_STAND_GROUND_CUT),
                      "resolve_min_sightings": DENSE_STAND_MIN_SIGHTINGS,
                      "resolve_max_range_residual_m": DENSE_STAND_MAX_RANGE_RESIDUAL_M,
                      "resolve_shadowed": ShadowParams(), "resolve_parallax": ParallaxParams(), **overrides})

    def __post_init__(self):
        if self.bearing_only_min_parallax_deg is not None and not (
                math.isfinite(self.bearing_only_min_parallax_deg) and self.bearing_only_min_parallax_deg > 0):
            raise ValueError(f"bearing_only_min_parallax_deg: expected a positive angle in degrees or None, "
                             f"got {self.bearing_only_min_parallax_deg}")
        if not isinstance(self.slam, SlamParams):
            raise TypeError(f"LoopParams.slam: expected slam.SlamParams, got {type(self.slam).__name__}")
        if self.detector not in DETECTORS:
            raise ValueError(f"detector: expected one of {DETECTORS}, got {self.detector!r}")
        if not (math.isfinite(self.resolve_range_sigma_fraction) and self.resolve_range_sigma_fraction >= 0):
            raise ValueError(f"resolve_range_sigma_fraction: expected a finite fraction >= 0 of the range "
                             f"(metres per metre), got {self.resolve_range_sigma_fraction}")
        m = self.resolve_max_short_range_m
        if m is not None and (isinstance(m, bool) or not isinstance(m, (int, float)) or not math.isfinite(m)
                              or m < 0):
            raise ValueError(f"resolve_max_short_range_m: expected None or a number of metres >= 0, got {m!r}")
        f = self.resolve_min_ranged_fraction
        if f is not None and (isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 <= f <= 1):
            raise ValueError(f"resolve_min_ranged_fraction: expected None or a fraction in [0, 1], got {f!r}")
        n = self.resolve_min_sightings
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            raise ValueError(f"resolve_min_sightings: expected None or an integer number of sightings >= 1, "
                             f"got {n!r}")
        e = self.resolve_max_range_residual_m
        if e is not None and (isinstance(e, bool) or not isinstance(e, (int, float)) or not math.isfinite(e)
                              or e <= 0):
            raise ValueError(f"resolve_max_range_residual_m: expected None or a positive number of metres, "
                             f"got {e!r}")
        if self.resolve_shadowed is not None and not isinstance(self.resolve_shadowed, ShadowParams):
            raise TypeError(f"LoopParams.resolve_shadowed: expected ShadowParams or None, got "
                            f"{type(self.resolve_shadowed).__name__}")
        if self.resolve_parallax is not None and not isinstance(self.resolve_parallax, ParallaxParams):
            raise TypeError(f"LoopParams.resolve_parallax: expected ParallaxParams or None, got "
                            f"{type(self.resolve_parallax).__name__}")
        if isinstance(self.border_trunks, (str, bool)) or any(b not in BACKENDS for b in self.border_trunks):
            raise ValueError(f"border_trunks: expected a tuple of back-end names from {BACKENDS} (the back ends "
                             f"that get border-cut trunks; () for none), got {self.border_trunks!r}")
        r = self.max_detection_range_m
        if r is not None and (isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r)
                              or r <= 0):
            raise ValueError(f"max_detection_range_m: expected None or a positive number of metres, got {r!r}")
        from landmarks._detector import DetectorParams

        if self.detector_params is not None and not isinstance(self.detector_params, DetectorParams):
            raise TypeError(f"LoopParams.detector_params: expected landmarks.DetectorParams or None, got "
                            f"{type(self.detector_params).__name__}")
        bad = [b for b in self.backends if b not in BACKENDS]
        if not self.backends or bad:
            raise ValueError(f"backends: expected a non-empty subset of {BACKENDS}, got {tuple(self.backends)}")
        if self.association not in ("auto", "known"):
            raise ValueError(f"association: expected 'auto' or 'known', got {self.association!r}")
        if self.association == "known" and self.detector != "oracle":
            raise ValueError("association='known' needs detector='oracle': only the oracle knows which tree "
                             "a detection belongs to; use association='auto' with a real detector")


def loop_detector_params(foot_search: float = 1.0, ground_cut: float = 0.0):
    """The detector configuration of the closed loop.

    Parameters
    ----------
    foot_search : float
        ``BaseParams.foot_search`` of the base refinement: how far up the sides' lowest rows the foot is
        looked for (trunk widths; 0: off, as :meth:`LoopParams.dense_stand` has it).
    ground_cut : float
        ``BaseParams.ground_cut`` of the base refinement: how far up the sides' lowest rows ground between
        them is looked for after the extension (trunk widths; 0: off; :meth:`LoopParams.dense_stand`: 3).

    Returns
    -------
    landmarks.DetectorParams
        ``DetectorParams()`` with the base refinement's mean rule and its search for the foot
        (``BaseParams(rule="mean", max_rows=3.0, max_rows_px=60, foot_search=foot_search)``: sides that run
        down a trunk's cast shadow are cut where the shadow begins), no split of touching trunks (``SplitParams(enabled=False)``)
        and the thesis's colour check (``SymmetryParams(extra_models=())``); contours of at least 10 px
        (``LinkingParams(min_length=10)``); the learned verification
        off (``VerifyParams(enabled=False)``), small frames enlarged to the working width
        (``enlarge=True``), one level (``PyramidParams(levels=())``) and no stacked trunks
        (``StackParams(enabled=False)``), as the loop was measured with.

    Notes
    -----
    Why the loop keeps it: see ``LoopParams.detector_params``. References: thesis sections 2.7.5.2 (colour check) and 2.7.5.4
    (trunk choice and base); the three steps it turns off are not in the thesis.
    """
    if not (isinstance(foot_search, (int, float)) and not isinstance(foot_search, bool)
            and math.isfinite(foot_search) and foot_search >= 0):
        raise ValueError(f"foot_search: expected a number of trunk widths >= 0 (0 = off), got {foot_search!r}")
    if not (isinstance(ground_cut, (int, float)) and not isinstance(ground_cut, bool)
            and math.isfinite(ground_cut) and ground_cut >= 0):
        raise ValueError(f"ground_cut: expected a number of trunk widths >= 0 (0 = off), got {ground_cut!r}")
    from landmarks._base import BaseParams
    from landmarks._detector import DetectorParams
    from landmarks._linking import LinkingParams
    from landmarks._symmetry import SymmetryParams
    from landmarks._trunks import ChoiceParams, SplitParams

    from landmarks._pyramid import PyramidParams
    from landmarks._stacks import StackParams
    from landmarks._verify import VerifyParams

    return DetectorParams(base=replace(BaseParams(), rule="mean", max_rows=3.0, max_rows_px=60, foot_search=float(foot_search),
                                        ground_cut=float(ground_cut)),
                          symmetry=replace(SymmetryParams(), extra_models=()),
                          linking=replace(LinkingParams(), min_length=10),
                          choice=replace(ChoiceParams(), split=replace(SplitParams(), enabled=False)),
                          verify=VerifyParams(enabled=False), enlarge=True, pyramid=PyramidParams(levels=()),
                          stacks=StackParams(enabled=False))
