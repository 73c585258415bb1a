"""The settings of the SLAM back ends, nested by stage, and the named presets for the kinds of stream.

A back end reads ``SlamParams.stream`` (what the observations carry and where the map is anchored),
``odometry``, ``association``, its own group (``ekf`` or ``graph`` and ``end_of_run``) and ``prune``. Build
one with a preset, :meth:`SlamParams.bearing_only`, :meth:`SlamParams.ranged`,
:meth:`SlamParams.victoria_park` or :meth:`SlamParams.closed_loop`, and change single values with
``dataclasses.replace``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from slam.association import AssociationParams, CandidateParams, GateParams
from slam._end_of_run import BATCH_DETECTION_FRACTION, BatchLandmarkParams, EndOfRunParams, PruneParams
from slam._loop_closure import LoopClosureParams

__all__ = ["OdometryNoise", "StreamParams", "InverseDepthParams", "DiameterParams", "EkfParams", "GraphParams",
           "EndOfRunParams",
           "PruneParams", "BatchLandmarkParams", "SlamParams", "BATCH_DETECTION_FRACTION"]

CLOSED_LOOP_WIDTH_OUTLIER_RATIO = 1.5     # SlamParams.closed_loop(): GraphParams.width_outlier_ratio
CLOSED_LOOP_WIDTH_GATE_RATIO = 1.5        # SlamParams.closed_loop(): GateParams.width_ratio
VICTORIA_GATE_SIGMA_BEARING_RAD = 0.05     # residual RMS at the reference: 0.048 rad
VICTORIA_GATE_SIGMA_RANGE_M = 0.25         # residual RMS at the reference: 0.237 m
VICTORIA_PRUNE_OUTLIER_SIGMA = 1.0         # auto: residual cut at the batch optimum, in the file's sigmas
VICTORIA_OUTLIER_ROUNDS = 2                # auto: rounds of cutting such sightings (EndOfRunParams.outlier_rounds)
# Loop closure by map registration (SlamParams.victoria_park(..., loop_closure=True)), set from the file's
# statistics: at the first revisit (pose 500) the iSAM2 pose is 15 m / 0.39 rad from the reference with sigmas
# 1.2 m / 0.043 rad, i.e. the odometry covariance is 9-12x overconfident, so the search radius is 10 m + 3 sigma
# x 10 = 30 sigma of the pose, and the rotation bound twice the heading error seen there; the floor 0.3 m is
# about the residual RMS (range 0.24 m, bearing 0.048 rad at 5 m); 100 steps are about 60 m of path (median
# step 0.61 m).
VICTORIA_LOOP_CLOSURE = dict(search_radius_m=10.0, search_pose_sigmas=30.0, max_rotation_rad=0.8,
                             sigma_floor_m=0.3, window_steps=100, old_steps=100, every_steps=10)
# the EKF's own association on Victoria Park with ranges (SlamParams.victoria_park(backend="ekf")): updates
# with the association noise, 3 ranged sightings before a tree enters the map
VICTORIA_EKF_AUTO = {"update_noise": "association", "min_views_range": 3}


@dataclass(frozen=True)
class OdometryNoise:
    """Odometry noise model, per step, in the robot frame of the previous pose.

    sigma_xy = translation_fraction * d + min_sigma_xy_m and
    sigma_theta = rotation_rad_per_m * d + min_sigma_theta_rad, d = sqrt(dx^2 + dy^2).

    Parameters
    ----------
    translation_fraction : float
        Standard deviation of dx and of dy per metre travelled (fraction, 0.02 = 2 %).
    rotation_rad_per_m : float
        Standard deviation of dtheta per metre travelled, radians per metre (1 degree per metre).
    min_sigma_xy_m : float
        Floor of sigma_xy, metres.
    min_sigma_theta_rad : float
        Floor of sigma_theta, radians.
    """

    translation_fraction: float = 0.02
    rotation_rad_per_m: float = math.radians(1.0)
    min_sigma_xy_m: float = 1e-3
    min_sigma_theta_rad: float = 1e-4

    def __post_init__(self):
        for name in ("translation_fraction", "rotation_rad_per_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"OdometryNoise.{name}: expected a finite value >= 0, got {getattr(self, name)}")
        for name in ("min_sigma_xy_m", "min_sigma_theta_rad"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"OdometryNoise.{name}: expected a finite value > 0, got {getattr(self, name)}")

    def covariance(self, odometry) -> np.ndarray:
        """Q_u = diag(sigma_xy^2, sigma_xy^2, sigma_theta^2) of one step ``odometry`` = (dx, dy, dtheta)."""
        d = math.hypot(float(odometry[0]), float(odometry[1]))
        s_xy = self.translation_fraction * d + self.min_sigma_xy_m
        s_th = self.rotation_rad_per_m * d + self.min_sigma_theta_rad
        return np.diag([s_xy ** 2, s_xy ** 2, s_th ** 2])


@dataclass(frozen=True)
class StreamParams:
    """What the observations carry and where the map frame is anchored.

    Parameters
    ----------
    use_range : bool
        Use observation ranges (False: bearing-only, ranges are dropped on entry).
    initial_pose : tuple of float
        Pose of the first frame (x m, y m, theta rad); the map frame is anchored there.
    prior_sigmas : tuple of float
        Standard deviations of the prior on the first pose (m, m, rad).
    """

    use_range: bool = False
    initial_pose: tuple = (0.0, 0.0, 0.0)
    prior_sigmas: tuple = (1e-3, 1e-3, 1e-4)

    def __post_init__(self):
        p0 = np.asarray(self.initial_pose, dtype=float)
        if p0.shape != (3,) or not np.all(np.isfinite(p0)):
            raise ValueError(f"StreamParams.initial_pose: expected 3 finite numbers (x m, y m, theta rad), got "
                             f"{self.initial_pose}")
        s = np.asarray(self.prior_sigmas, dtype=float)
        if s.shape != (3,) or not np.all(s > 0):
            raise ValueError(f"StreamParams.prior_sigmas: expected 3 positive sigmas (m, m, rad), got "
                             f"{self.prior_sigmas}")


@dataclass(frozen=True)
class InverseDepthParams:
    """Settings of the inverse-depth landmarks (the EKF with known association on bearing-only streams).

    Parameters
    ----------
    initial_inverse_depth : float, optional
        Prior mean rho_0 of the inverse depth of a new landmark, 1/m. None: 2 / max_range (the
        association's ``max_range_m``; 0.1, i.e. 10 m, for a 20 m sensor).
    sigma_inverse_depth : float, optional
        Prior standard deviation sigma_rho of the inverse depth, 1/m. None: 1 / max_range, so that
        rho_0 +- 2 sigma_rho = [0, 4 / max_range]: depths from a quarter of the sensor's range to infinity
        (a tree is first seen near the sensor's range, at the edge of the field of view, or both).
    min_inverse_depth : float
        After an update rho is kept at or above this value, 1/m (a point behind its anchor, rho < 0, is
        not a tree in view; the bearing model flips there).
    convert_linearity : float
        A landmark is converted to (x, y) once Civera's linearity index of the depth coding
        L_d = 4 sigma_d |cos alpha| / d_1 falls below this (sigma_d = sigma_rho / rho^2 the depth sigma
        along the anchor ray, d_1 the distance from the current pose, alpha the angle between the anchor
        ray and the current one; Civera et al. 2008, Sec. VI, switch at 10 %). 0: never converted.
    report_max_relative_sigma : float
        ``estimate()`` lists an unconverted landmark as a map point only if sigma_rho / rho is below this
        (its depth known to that fraction); the others stay in the filter but are not reported.
    """

    initial_inverse_depth: float | None = None
    sigma_inverse_depth: float | None = None
    min_inverse_depth: float = 0.01
    convert_linearity: float = 0.1
    report_max_relative_sigma: float = 0.3

    def __post_init__(self):
        for name in ("sigma_inverse_depth", "min_inverse_depth"):
            v = getattr(self, name)
            if v is None and name == "sigma_inverse_depth":
                continue
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"InverseDepthParams.{name}: expected a finite value > 0 (1/m), got {v}")
        r0 = self.initial_inverse_depth
        if r0 is not None and not (math.isfinite(r0) and r0 >= self.min_inverse_depth):
            raise ValueError(f"InverseDepthParams.initial_inverse_depth: expected None or a finite value >= "
                             f"min_inverse_depth ({self.min_inverse_depth}), got {r0}")
        if not (math.isfinite(self.convert_linearity) and self.convert_linearity >= 0):
            raise ValueError(f"InverseDepthParams.convert_linearity: expected a finite value >= 0, got "
                             f"{self.convert_linearity}")
        if not self.report_max_relative_sigma > 0:
            raise ValueError(f"InverseDepthParams.report_max_relative_sigma: expected > 0, got "
                             f"{self.report_max_relative_sigma}")


@dataclass(frozen=True)
class DiameterParams:
    """A trunk's diameter as a third state of each EKF landmark, x_j = (x, y, ln D) (bearing-only streams whose
    sightings carry an ``angular_width``).

    Parameters
    ----------
    prior_m : float
        Median of the diameter prior of a new landmark, metres (exp of the prior's mean of ln D).
    prior_sigma_log : float
        Standard deviation of that prior's ln D (natural log).
    sigma_log : float or None
        Standard deviation of one sighting's log-width error ln alpha - (ln D - ln d), natural log. None: the
        association's ``GateParams.width_sigma_log``.
    correlation : float
        Correlation of a tree's log-width errors between consecutive sightings (an AR(1) process, in [0, 1)):
        the filter updates with R = sigma_log^2 (1 + rho) / (1 - rho), the variance of white noise carrying
        as much information per sighting as the correlated sequence does over a long track.
    """

    prior_m: float = 0.41
    prior_sigma_log: float = 0.36
    sigma_log: float | None = None
    correlation: float = 0.62

    def __post_init__(self):
        for name in ("prior_m", "prior_sigma_log"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"DiameterParams.{name}: expected a finite value > 0, got {v!r}")
        s = self.sigma_log
        if s is not None and (isinstance(s, bool) or not isinstance(s, (int, float))
                              or not (math.isfinite(s) and s > 0)):
            raise ValueError(f"DiameterParams.sigma_log: expected None or a finite sigma > 0 (natural log), got {s!r}")
        r = self.correlation
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0 <= r < 1:
            raise ValueError(f"DiameterParams.correlation: expected a correlation in [0, 1), got {r!r}")

    @property
    def prior_log(self) -> float:
        """ln of ``prior_m``, the prior's mean of ln D."""
        return math.log(self.prior_m)

    def variance(self, sigma_log: float) -> float:
        """R of one sighting's log-width row: sigma^2 (1 + rho) / (1 - rho), sigma ``sigma_log`` or the given
        one when it is None."""
        s = sigma_log if self.sigma_log is None else self.sigma_log
        return s ** 2 * (1.0 + self.correlation) / (1.0 - self.correlation)


@dataclass(frozen=True)
class EkfParams:
    """Settings of the EKF back end.

    Parameters
    ----------
    linearisation : str
        How the filter linearises (:class:`slam.ekf.SlamEKF`, Notes): "invariant" the right-invariant EKF
        (Barrau and Bonnabel 2015: errors in SE_{1+L}(2) coordinates, where the unobservable subspace does
        not depend on the estimate, so the filter gains no information about the global heading that the
        measurements do not carry; the bearing-only preset's), "standard" F and H at the latest estimates
        (the ranged preset's).
    max_init_sigma_m : float
        Cap on ``AssociationParams.candidates.max_init_sigma_m``, metres: a bearing-only point is far from Gaussian
        while its depth is loose, and the filter linearises at it once and for all.
    clone_window_steps : int or None
        The pose of each frame with a sighting held in a candidate track is cloned into the state and kept
        this many steps, so that a promoted landmark is initialised from all its sightings with the right
        correlations (:meth:`slam.ekf.SlamEKF.add_landmark_from_sightings`); 0 inserts it with its
        triangulation covariance relative to the current pose. None: 60 with known association, 0 with own
        association (whose candidate tracks may hold wrong sightings).
    init_iterations : int
        Relinearisations of that initialisation (an iterated update; 1 = plain EKF).
    max_relative_sigma_fraction : float or None
        A matched bearing-only sighting of a landmark whose position relative to the robot is more uncertain
        than this fraction of its range (sigma_rel > f r) gets R (sigma_rel / (f r))^8: a first-order update
        about a point that close, relative to its uncertainty, is overconfident (:class:`slam.ekf.EkfSlam`,
        Notes). None: 0.1 with known association, no inflation (inf) with own association.
    init_gate_probability : float
        Chi-square test of the initialisation from cloned poses (:meth:`slam.ekf.SlamEKF.
        add_landmark_from_sightings`, Notes 7): a promoted landmark whose null-space residual (m - 2 degrees
        of freedom for m sightings) has a NIS above this quantile is not inserted; with known association
        its sightings are kept and used again at the next promotion of the same id. 1: no test.
    update_noise : str
        The measurement noise R of each update: "stated", the observation's own sigmas; "association", the
        association noise (:func:`slam.association.association_noise`: the ``AssociationParams.gates.
        sigma_bearing_rad`` / ``sigma_range_m`` that are set replace the stated ones), the noise
        the gates and a new landmark's triangulation already assume. For data whose stated sigmas are loose
        the filter otherwise takes a fraction of the bearings' information, and its pose sigma and gates
        grow.
    inverse_depth : InverseDepthParams
        Known association on a bearing-only stream with the stated noise: the inverse-depth EKF
        (:class:`slam.ekf.InverseDepthEkfSlam`; Civera, Davison and Montiel 2008, in 2-D) with these
        settings: a landmark enters from its first bearing as (anchor, direction, inverse depth) and is
        converted to (x, y) once its depth is linear enough.
    diameter : DiameterParams or None
        On a bearing-only stream, each landmark carries ln D of its trunk as a third state: a sighting with an
        ``angular_width`` alpha is one more measurement row ln alpha = ln D - ln d (d the distance from the
        robot), which refines the depth and the diameter together, and the association's log-width gate
        (``GateParams.width_sigma_log``) uses that state with its covariance (:class:`slam.ekf.EkfSlam`,
        Notes 5). As the widths give a new landmark its depth (to about the prior's spread), candidate tracks
        whose sightings all carry a width are promoted without waiting for parallax; with known association
        an inverse-depth landmark takes its first depth alpha / D from them (:class:`slam.ekf.InverseDepthEKF`,
        Notes 5). None: landmarks are points; streams with ranges never carry it, nor do sightings without
        widths.
    """

    linearisation: str = "invariant"
    max_init_sigma_m: float = 1.5
    clone_window_steps: int | None = None
    init_iterations: int = 5
    max_relative_sigma_fraction: float | None = None
    init_gate_probability: float = 0.99
    update_noise: str = "stated"
    inverse_depth: InverseDepthParams = field(default_factory=InverseDepthParams)
    diameter: DiameterParams | None = field(default_factory=DiameterParams)

    def __post_init__(self):
        if self.linearisation not in ("standard", "invariant"):
            raise ValueError(f"EkfParams.linearisation: expected 'standard' or 'invariant', got "
                             f"{self.linearisation!r}")
        if not self.max_init_sigma_m > 0:
            raise ValueError(f"EkfParams.max_init_sigma_m: expected > 0 (metres), got {self.max_init_sigma_m}")
        if self.clone_window_steps is not None and int(self.clone_window_steps) < 0:
            raise ValueError(f"EkfParams.clone_window_steps: expected None or an integer >= 0 (steps), got "
                             f"{self.clone_window_steps}")
        if int(self.init_iterations) < 1:
            raise ValueError(f"EkfParams.init_iterations: expected an integer >= 1, got {self.init_iterations}")
        if self.max_relative_sigma_fraction is not None and not self.max_relative_sigma_fraction > 0:
            raise ValueError(f"EkfParams.max_relative_sigma_fraction: expected None or > 0 (math.inf: never "
                             f"inflate R), got {self.max_relative_sigma_fraction}")
        if not 0 < self.init_gate_probability <= 1:
            raise ValueError(f"EkfParams.init_gate_probability: expected a probability in (0, 1] (1: no test), "
                             f"got {self.init_gate_probability}")
        if self.update_noise not in ("stated", "association"):
            raise ValueError(f"EkfParams.update_noise: expected 'stated' or 'association', got "
                             f"{self.update_noise!r}")
        if not isinstance(self.inverse_depth, InverseDepthParams):
            raise TypeError(f"EkfParams.inverse_depth: expected InverseDepthParams, got {self.inverse_depth!r}")
        if self.diameter is not None and not isinstance(self.diameter, DiameterParams):
            raise TypeError(f"EkfParams.diameter: expected None or DiameterParams, got {self.diameter!r}")


@dataclass(frozen=True)
class GraphParams:
    """Settings of the factor graph back end online (gtsam iSAM2).

    Parameters
    ----------
    huber_k : float
        Huber threshold of the observation noise, in standard deviations.
    landmark_prior_sigma_m : float or None
        A weak prior on each landmark at its initial value, metres (None: none). A landmark whose sightings
        turn out inconsistent (a wrong association down-weighted by Huber) can slide along its rays until
        its bearings no longer constrain it; 1000 m adds 1e-6 m^-2 of information, far below that of one
        bearing, and keeps the linear system positive definite.
    relinearize_threshold : float
        iSAM2 relinearisation threshold (on the tangent-space delta).
    relinearize_skip : int
        iSAM2 checks for relinearisation every this many updates.
    isam_every_steps : int
        Steps buffered between iSAM2 updates when no association needs the estimate (known association).
    factorization : str
        "CHOLESKY" or "QR", the factorisation of iSAM2 and of the batch step (the marginals of the batch
        optimum stay Cholesky: gtsam's Python Marginals has no QR option; iSAM2's are the fallback).
        Cholesky squares the condition number; QR does not: a long unanchored chain of dead reckoning
        closed by a landmark can make Cholesky meet a non-positive pivot although the system is positive
        definite.
    range_bias_sigma_m : float or None
        One range-bias variable per landmark, b_j ~ N(0, sigma^2), metres; a ranged sighting is then a
        bearing factor and a range factor predicting |l_j - t_k| + b_j (:class:`slam.graph.GraphSlam`).
        None: no bias, one bearing-range factor per sighting.
    width_outlier_ratio : float or None
        A ranged sighting with an ``angular_width`` gives its tree's diameter as width x range; when that is
        more than this ratio (dimensionless, > 1) above or below the median of the landmark's earlier
        sightings' diameters (at least ``width_outlier_min_sightings`` of them), its bearing sigma is
        multiplied by ``width_outlier_sigma_scale``: a detection whose width is off (a shadow edge or a
        neighbour's contour in it) or whose range is off (a base found up the trunk) is also one whose
        bearing is off. None: every sighting keeps its sigma.
    width_outlier_sigma_scale : float
        Factor (>= 1) on the bearing sigma of such a sighting.
    width_outlier_min_sightings : int
        Earlier sightings with a diameter a landmark needs before its median is trusted.
    """

    huber_k: float = 1.345
    landmark_prior_sigma_m: float | None = 1000.0
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 1
    isam_every_steps: int = 1
    factorization: str = "CHOLESKY"
    range_bias_sigma_m: float | None = None
    width_outlier_ratio: float | None = None         # dimensionless (> 1)
    width_outlier_sigma_scale: float = 10.0          # dimensionless (>= 1)
    width_outlier_min_sightings: int = 3

    def __post_init__(self):
        if not self.huber_k > 0:
            raise ValueError(f"GraphParams.huber_k: expected > 0 (in sigmas), got {self.huber_k}")
        if self.landmark_prior_sigma_m is not None and not self.landmark_prior_sigma_m > 0:
            raise ValueError(f"GraphParams.landmark_prior_sigma_m: expected None or > 0 (metres), got "
                             f"{self.landmark_prior_sigma_m}")
        for name in ("relinearize_skip", "isam_every_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"GraphParams.{name}: expected an integer >= 1, got {getattr(self, name)}")
        if self.factorization not in ("CHOLESKY", "QR"):
            raise ValueError(f"GraphParams.factorization: expected 'CHOLESKY' or 'QR', got {self.factorization!r}")
        rb = self.range_bias_sigma_m
        if rb is not None and not (math.isfinite(float(rb)) and float(rb) > 0):
            raise ValueError(f"GraphParams.range_bias_sigma_m: expected None or a positive number of metres, "
                             f"got {rb}")
        wr = self.width_outlier_ratio
        if wr is not None and not (math.isfinite(float(wr)) and float(wr) > 1):
            raise ValueError(f"GraphParams.width_outlier_ratio: expected None or a ratio > 1, got {wr}")
        if not (math.isfinite(float(self.width_outlier_sigma_scale)) and float(self.width_outlier_sigma_scale) >= 1):
            raise ValueError(f"GraphParams.width_outlier_sigma_scale: expected a factor >= 1, got "
                             f"{self.width_outlier_sigma_scale}")
        if int(self.width_outlier_min_sightings) < 1:
            raise ValueError(f"GraphParams.width_outlier_min_sightings: expected an integer >= 1, got "
                             f"{self.width_outlier_min_sightings}")


@dataclass(frozen=True)
class SlamParams:
    """Settings of both back ends, by stage (each back end reads the groups it needs).

    Parameters
    ----------
    stream : StreamParams
        Ranges used or not, the first pose and its prior.
    odometry : OdometryNoise
        Used when ``predict`` gets no covariance.
    association : AssociationParams
        Mode ("auto" / "known"), gates, landmark initialisation.
    ekf : EkfParams
        The EKF back end.
    graph : GraphParams
        The factor graph back end online.
    end_of_run : EndOfRunParams
        The factor graph's ``finalize`` (batch step and end-of-run stages).
    prune : PruneParams
        The landmarks that leave the map at ``finalize`` with own association (both back ends).

    Notes
    -----
    The defaults are those of a bearing-only stream (:meth:`bearing_only`). The presets set what depends on
    the kind of stream: :meth:`bearing_only`, :meth:`ranged`, :meth:`victoria_park` (the Victoria Park file)
    and :meth:`closed_loop` (the simulated closed loop's detections).
    """

    stream: StreamParams = field(default_factory=StreamParams)
    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    association: AssociationParams = field(default_factory=AssociationParams)
    ekf: EkfParams = field(default_factory=EkfParams)
    graph: GraphParams = field(default_factory=GraphParams)
    end_of_run: EndOfRunParams = field(default_factory=EndOfRunParams)
    prune: PruneParams = field(default_factory=PruneParams)

    def __post_init__(self):
        for name, cls in (("stream", StreamParams), ("odometry", OdometryNoise), ("association", AssociationParams),
                          ("ekf", EkfParams), ("graph", GraphParams), ("end_of_run", EndOfRunParams),
                          ("prune", PruneParams)):
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"SlamParams.{name}: expected {cls.__name__}, got {type(getattr(self, name)).__name__}")

    @classmethod
    def bearing_only(cls, association: AssociationParams | None = None, initial_pose=(0.0, 0.0, 0.0)) -> SlamParams:
        """Bearing-only streams: the right-invariant EKF, and the factor graph's end-of-run batch landmark
        creation (2 rounds) and loop closure by joint compatibility (3 pairs at least).

        Parameters
        ----------
        association : AssociationParams, optional
            Default ``AssociationParams()``.
        initial_pose : tuple of float
            Pose of the first frame (x m, y m, theta rad).

        Notes
        -----
        Online a bearing-only tree enters the map only after parallax, so many trees seen 10-40 times
        never do; the creation at the smoothed poses brings them in.
        """
        return cls(stream=StreamParams(use_range=False, initial_pose=tuple(initial_pose)),
                   association=AssociationParams() if association is None else association)

    @classmethod
    def ranged(cls, association: AssociationParams | None = None, initial_pose=(0.0, 0.0, 0.0)) -> SlamParams:
        """Range-bearing streams: the standard EKF, and no batch landmark creation or loop closure by landmark
        pairs at the end (a tree enters the map online from two or three ranged sightings, and the creation
        mostly made second landmarks of revisited trees). Parameters as :meth:`bearing_only`."""
        p = cls.bearing_only(association, initial_pose)
        return replace(p, stream=replace(p.stream, use_range=True), ekf=replace(p.ekf, linearisation="standard"),
                       end_of_run=replace(p.end_of_run, batch_landmark_rounds=0, merge_min_pairs=0))

    @classmethod
    def closed_loop(cls, bearing_only: bool = False) -> SlamParams:
        """The simulated closed loop's detections: :meth:`ranged` (or :meth:`bearing_only`) with a range bias
        per landmark in the graph (0.5 m: a detector's flat-ground ranges are off by a per-tree constant, a
        base found above or below the foot), the bearing weight from the width's consistency
        (``GraphParams.width_outlier_ratio`` 1.5: a detection whose width x range is off its tree's diameter
        carries most of the bearings' error tail), the width gate (``GateParams.width_ratio`` 1.5: a ranged
        sighting no gate took whose range is too long for the width it is seen under, a base found up the
        trunk, is paired with the landmark its width fits, at the width's range, instead of starting a
        landmark behind the tree) and the right-invariant EKF. Its bearing-only sightings do not use their widths
        in the gates (``GateParams.width_sigma_log`` None)."""
        p = cls.bearing_only() if bearing_only else cls.ranged()
        g = replace(p.graph, range_bias_sigma_m=0.5, width_outlier_ratio=CLOSED_LOOP_WIDTH_OUTLIER_RATIO)
        a = replace(p.association, gates=replace(p.association.gates, width_ratio=CLOSED_LOOP_WIDTH_GATE_RATIO,
                                                 width_sigma_log=None))
        return replace(p, graph=g, association=a, ekf=replace(p.ekf, linearisation="invariant"))

    @classmethod
    def victoria_park(cls, association: str = "known", bearing_only: bool = False, final_batch: bool = True,
                      loop_closure: bool = False, backend: str | None = None) -> SlamParams:
        """The Victoria Park file (laser trunks, 25 m range, 0.2 rad / 0.63 m stated noise).

        Parameters
        ----------
        association : str
            "known" (the file's ids) or "auto".
        bearing_only : bool
            Drop the ranges.
        final_batch : bool
            The factor graph's batch step at the end.
        loop_closure : bool
            Own association only: the map-registration loop closure (``VICTORIA_LOOP_CLOSURE``).
        backend : str or None
            "ekf" with own association and ranges adds the EKF's own settings (``VICTORIA_EKF_AUTO``: the
            updates in the association noise, 3 ranged sightings before a tree enters the map); None or
            "gtsam": the settings below only.

        Notes
        -----
        1. Own association gates in the noise of the residuals at the reference solution (0.05 rad / 0.25 m,
           not the file's 0.2 rad / 0.63 m) and rejects ambiguous sightings; known association on bearings
           only uses the same bearing noise to decide when a tree's bearings triangulate it (the factors keep
           0.2 rad).
        2. Own association: 2 end-of-run outlier rounds at 1 sigma of the file's noise (4.2 sigma of the
           bearing residual RMS, 2.7 sigma of the range RMS).
        3. The factor graph's batch landmark creation and loop closure by landmark pairs stay off on bearings
           only with own association: with the file's 0.2 rad bearings the trajectory stays dead reckoning and
           tracks made at those poses took bad trees.
        4. Huber at 3 sigma, iSAM2 relinearisation every 10 updates at 0.1, known association buffers 10
           steps between iSAM2 updates; bearing-only runs factor with QR (a long unanchored chain).
        """
        if association not in ("known", "auto"):
            raise ValueError(f"association: expected 'known' or 'auto', got {association!r}")
        if backend not in (None, "gtsam", "ekf"):
            raise ValueError(f"backend: expected None, 'gtsam' or 'ekf', got {backend!r}")
        gate = {}
        if association == "auto":
            gate = dict(sigma_bearing_rad=VICTORIA_GATE_SIGMA_BEARING_RAD,
                        sigma_range_m=VICTORIA_GATE_SIGMA_RANGE_M, reject_ambiguous=True)
        elif bearing_only:
            gate = dict(sigma_bearing_rad=VICTORIA_GATE_SIGMA_BEARING_RAD)
        closure = None
        if loop_closure:
            if association != "auto":
                raise ValueError(f"loop_closure: only with association='auto', got {association!r}")
            closure = LoopClosureParams(**VICTORIA_LOOP_CLOSURE)
        ekf_auto = backend == "ekf" and association == "auto" and not bearing_only
        views = VICTORIA_EKF_AUTO["min_views_range"] if ekf_auto else 2
        ap = AssociationParams(mode=association, max_range_m=25.0, gates=GateParams(probability=0.99, **gate),
                               candidates=CandidateParams(min_views_range=1 if association == "known" else views),
                               loop_closure=closure)
        p = cls.bearing_only(ap) if bearing_only else cls.ranged(ap)
        end = replace(p.end_of_run, final_batch=final_batch)
        prune = p.prune
        if association == "auto":
            end = replace(end, outlier_rounds=VICTORIA_OUTLIER_ROUNDS)
            prune = replace(prune, outlier_sigma=VICTORIA_PRUNE_OUTLIER_SIGMA)
        if association == "auto" and bearing_only:
            end = replace(end, batch_landmark_rounds=0, merge_min_pairs=0)
        ekf = replace(p.ekf, update_noise=VICTORIA_EKF_AUTO["update_noise"]) if ekf_auto else p.ekf
        graph = replace(p.graph, huber_k=3.0, isam_every_steps=10 if association == "known" else 1,
                        relinearize_skip=10, relinearize_threshold=0.1,
                        factorization="QR" if bearing_only else "CHOLESKY")
        return replace(p, end_of_run=end, prune=prune, ekf=ekf, graph=graph)
