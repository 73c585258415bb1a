"""Settings of the data association, and the association noise of an observation."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from slam._loop_closure import LoopClosureParams
from slam._observations import Observation

__all__ = ["AssociationParams", "CandidateParams", "GateParams", "association_noise"]


def _probability(owner: str, name: str, p: float):
    if not 0 < p < 1:
        raise ValueError(f"{owner}.{name}: expected a probability in (0, 1), got {p}")


@dataclass(frozen=True)
class GateParams:
    """The gates of mapped landmarks (auto mode).

    Parameters
    ----------
    probability : float
        Chi-square gate on the innovation, probability (dof = measurement dimension).
    sigma_bearing_rad : float, optional
        Bearing sigma used for association only (gates, candidate tracks, triangulation tests; in known
        mode the triangulation tests that decide when a landmark enters), rad; the back end's factors keep
        the observation's own sigma. None: the observation's. For a sensor whose stated noise is far
        looser than its real one, so that the gates are not tens of degrees wide.
    sigma_range_m : float, optional
        Range sigma used for association only, metres (None: the observation's).
    reject_ambiguous : bool
        An observation inside the gate of two or more mapped landmarks is not associated, and one inside
        the gate of a mapped landmark that the assignment gave to another observation does not start or
        extend a candidate track: both are set aside (neither matched nor pending), so an ambiguous
        sighting can neither merge two trees nor split one.
    width_ratio : float or None
        Ranged observations with an ``angular_width`` alpha: a tree has one diameter, and each mapped
        landmark keeps the median D of the diameters alpha r its sightings gave. An observation that no
        gate took, whose own alpha r exceeds a landmark's D by more than this factor (its range too long
        for the width it is seen under: a base found up the trunk), is gated again against that landmark
        with its range replaced by the width's range D / alpha (sigma ``width_range_sigma_fraction`` of
        it), and, inside that gate, paired with it so (global nearest neighbour over such pairings) instead
        of starting a candidate track behind the tree. None: off.
    width_range_sigma_fraction : float
        Standard deviation of the width's range D / alpha, fraction of it (the spread of a detector's
        widths, about 25 % of the range on ``forest``).
    width_min_sightings : int
        A landmark has a diameter D (and is offered to ``width_ratio``) once at least this many of its ranged
        sightings with a width were paired with it: the median of fewer does not tell one trunk's width.
    width_sigma_log : float or None
        Bearing-only sightings with an ``angular_width`` alpha: each landmark and each triangulated candidate
        track keeps ln D = ln alpha + ln d of its sightings (d the estimated distance), and a sighting's
        log-width residual ln alpha - (ln D - ln d), sigma this (natural log) plus the estimate's own,
        is one more degree of freedom of its gates against landmarks and tracks; a track whose ln D disagree
        (chi-square over its sightings at 99.9 %) is not promoted. None: widths not used. The default is the
        spread of ln(alpha d / D) of edgeflow's detections against their trees on ``park``
        (``benchmarks/width_noise.py``); a sighting without a width, or with a range, is gated as before.
    """

    probability: float = 0.99
    sigma_bearing_rad: float | None = None
    sigma_range_m: float | None = None
    reject_ambiguous: bool = False
    width_ratio: float | None = None
    width_range_sigma_fraction: float = 0.3
    width_min_sightings: int = 3
    width_sigma_log: float | None = 0.19             # natural log

    def __post_init__(self):
        _probability("GateParams", "probability", self.probability)
        w = self.width_ratio
        if w is not None and (isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w)
                              or w <= 1):
            raise ValueError(f"GateParams.width_ratio: expected None or a factor > 1, got {w!r}")
        f = self.width_range_sigma_fraction
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not (math.isfinite(f) and f > 0):
            raise ValueError(f"GateParams.width_range_sigma_fraction: expected a positive fraction of the "
                             f"range, got {f!r}")
        n = self.width_min_sightings
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"GateParams.width_min_sightings: expected an integer >= 1, got {n!r}")
        for name in ("sigma_bearing_rad", "sigma_range_m", "width_sigma_log"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"GateParams.{name}: expected None or a finite value > 0, got {v}")


@dataclass(frozen=True)
class CandidateParams:
    """Candidate tracks and their promotion to landmarks.

    Parameters
    ----------
    min_range_m : float
        A triangulated point closer than this to any of its viewpoints is rejected, metres.
    min_views : int
        Bearing-only sightings a candidate needs before it may become a landmark.
    min_views_range : int
        Sightings with range a candidate needs (1 lets a single range-bearing sighting initialise). A range
        near the horizon is loose, so two false alarms at about the same bearing in nearby frames can make a
        consistent pair; 3 asks for a third.
    min_parallax_deg : float
        Bearing-only: smallest spread of viewing directions at the triangulated point, degrees.
    max_init_sigma_m : float
        Bearing-only: largest standard deviation (major axis) of a triangulated point that may enter the
        map, metres (a sighting with a range always constrains the point). The EKF caps it further
        (``SlamParams.ekf_max_init_sigma_m``).
    timeout_steps : int
        A candidate not seen for this many steps is dropped, steps.
    bearing_slack_rad : float
        Single-ray candidates: extra tolerance on the change of world bearing between two sightings, rad.
    relative_pose_sigma_m : float
        Drift of the pose estimate over a candidate's life, added to its triangulation covariance, metres.
    heading_sigma_rad_per_m : float
        Heading drift of dead reckoning per metre between two sightings of a candidate, rad/m (inflates
        the bearing sigmas of the triangulation).
    new_landmark_gate_probability : float
        A triangulated candidate this close (chi-square, 2 dof) to a mapped landmark is not inserted,
        probability.

    Notes
    -----
    Ranged candidate tracks are weighed and gated with the drift of dead reckoning between their sightings
    (:class:`DriftModel`) when the back end reports its odometry (:meth:`Associator.motion`); otherwise, and
    for bearing-only tracks, ``heading_sigma_rad_per_m`` and ``relative_pose_sigma_m`` stand in.
    """

    min_range_m: float = 1.0
    min_views: int = 3
    min_views_range: int = 3
    min_parallax_deg: float = 5.0
    max_init_sigma_m: float = 1.5
    timeout_steps: int = 40
    bearing_slack_rad: float = 0.05
    relative_pose_sigma_m: float = 0.2
    heading_sigma_rad_per_m: float = 0.003
    new_landmark_gate_probability: float = 0.999

    def __post_init__(self):
        _probability("CandidateParams", "new_landmark_gate_probability", self.new_landmark_gate_probability)
        for name in ("min_views", "min_views_range", "timeout_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"CandidateParams.{name}: expected an integer >= 1, got {getattr(self, name)}")
        if self.min_views < 2:
            raise ValueError(f"CandidateParams.min_views: a bearing-only landmark needs >= 2 views, "
                             f"got {self.min_views}")
        if not self.max_init_sigma_m > 0:
            raise ValueError(f"CandidateParams.max_init_sigma_m: expected > 0, got {self.max_init_sigma_m}")


@dataclass(frozen=True)
class AssociationParams:
    """Data association settings: the sensor, the gates, the candidate tracks, the loop closure.

    Parameters
    ----------
    mode : str
        "auto" (the association is inferred) or "known" (observations carry landmark ids).
    max_range_m : float
        Landmarks predicted farther than this are not matched, metres (the sensor's range).
    use_range : bool
        Use observation ranges when present (False: bearings only, whatever the observations carry).
    gates : GateParams
        The gates of mapped landmarks.
    candidates : CandidateParams
        Candidate tracks and their promotion to landmarks.
    loop_closure : LoopClosureParams, optional
        Auto association: loop closure by map-to-map registration (:func:`slam._loop_closure.
        register_landmarks`). Every ``every_steps`` steps, and at each promotion, the landmarks promoted
        within ``window_steps`` are matched as a whole to the landmarks not associated for ``old_steps``;
        an accepted registration's pairs are reported as merges (recent id -> old id) in
        :class:`AssociationResult` and the recent id is an alias of the old one from then on (the back end
        drops it from the landmarks it hands over). Needs the back end to pass ``map_landmarks`` to
        :meth:`Associator.associate` (gtsam does; the EKF refuses the option). None (default): off.
    """

    mode: str = "auto"
    max_range_m: float = 30.0
    use_range: bool = True
    gates: GateParams = field(default_factory=GateParams)
    candidates: CandidateParams = field(default_factory=CandidateParams)
    loop_closure: LoopClosureParams | None = None

    def __post_init__(self):
        if self.mode not in ("auto", "known"):
            raise ValueError(f"AssociationParams.mode: expected 'auto' or 'known', got {self.mode!r}")
        if not self.max_range_m > 0:
            raise ValueError(f"AssociationParams.max_range_m: expected > 0, got {self.max_range_m}")
        for name, cls in (("gates", GateParams), ("candidates", CandidateParams)):
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"AssociationParams.{name}: expected {cls.__name__}, got "
                                f"{type(getattr(self, name)).__name__}")
        if self.loop_closure is not None and not isinstance(self.loop_closure, LoopClosureParams):
            raise TypeError(f"AssociationParams.loop_closure: expected None or LoopClosureParams, got "
                            f"{type(self.loop_closure).__name__}")


def association_noise(o: Observation, params: AssociationParams) -> Observation:
    """The observation with the association's sigmas where they are set.

    Parameters
    ----------
    o : Observation
    params : AssociationParams
        ``gates.sigma_bearing_rad`` and ``gates.sigma_range_m`` (None: keep ``o``'s own).

    Returns
    -------
    Observation
        ``o`` itself when neither is set, else a copy with those sigmas (the range sigma only for a
        sighting with a range); bearing, range and landmark id unchanged. The gates of the online
        association and of the end-of-run stages (``SlamParams.reassociate_online_gate``) use it; the
        factors keep ``o``'s own sigmas.
    """
    g = params.gates
    if g.sigma_bearing_rad is None and g.sigma_range_m is None:
        return o
    sb = o.sigma_bearing if g.sigma_bearing_rad is None else float(g.sigma_bearing_rad)
    sr = o.sigma_range
    if o.has_range and g.sigma_range_m is not None:
        sr = float(g.sigma_range_m)
    return replace(o, sigma_bearing=sb, sigma_range=sr)
