"""Settings of the end of a run: the pruning of the map (both back ends) and the factor graph's end-of-run stages."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["PruneParams", "BatchLandmarkParams", "EndOfRunParams", "BATCH_DETECTION_FRACTION"]

BATCH_DETECTION_FRACTION = 0.3   # EndOfRunParams.batch_landmarks' min_detection_fraction


@dataclass(frozen=True)
class PruneParams:
    """Which landmarks leave the map at ``finalize`` with own association (both back ends).

    Parameters
    ----------
    min_observations : int
        A landmark with fewer consistent sightings than this is dropped (a false alarm that repeated a few
        times, never confirmed after it entered the map).
    min_baseline_m : float
        A landmark whose consistent sightings were all made within this distance of each other (seen from
        one place only) is dropped, metres.
    outlier_sigma : float
        gtsam: a sighting whose whitened residual at the batch optimum exceeds this many sigmas is
        inconsistent with its landmark.
    max_outlier_fraction : float
        gtsam: a landmark with more inconsistent sightings than this fraction is dropped (most likely
        several trees merged), and the batch step is run again without it.
    """

    min_observations: int = 4
    min_baseline_m: float = 0.3
    outlier_sigma: float = 3.0
    max_outlier_fraction: float = 0.5

    def __post_init__(self):
        if int(self.min_observations) < 0:
            raise ValueError(f"PruneParams.min_observations: expected an integer >= 0, got {self.min_observations}")
        for name in ("min_baseline_m", "outlier_sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"PruneParams.{name}: expected a finite value >= 0, got {v}")
        if not 0 <= self.max_outlier_fraction <= 1:
            raise ValueError(f"PruneParams.max_outlier_fraction: expected a fraction in [0, 1], got "
                             f"{self.max_outlier_fraction}")


@dataclass(frozen=True)
class BatchLandmarkParams:
    """Settings of :func:`slam.graph._tracks.batch_tracks` (landmarks created from unpaired detections).

    Parameters
    ----------
    min_views : int
        Fewest sightings (distinct frames) of a track.
    min_parallax_deg : float
        Smallest spread of the viewing directions from the triangulated point, degrees.
    max_sigma_m : float
        Largest major-axis standard deviation of the triangulated point (from the bearings' information
        at the fixed poses), metres.
    pose_heading_sigma_rad : float
        Heading uncertainty of a smoothed pose relative to its neighbours, added in quadrature to each
        bearing's sigma for the track's gates and chi-square test, radians.
    gate_sigmas : float
        A sighting joins a track when its whitened bearing residual is at most this.
    chi2_probability : float
        The track's residuals must pass chi2_p(n - 2) (bearing-only; n - 2 + number of ranges with
        ranges).
    cell_m : float
        Cell side of the voting grid, metres.
    min_range_m, max_range_m : float
        Range interval along each ray that votes, metres.
    max_tracks : int
        At most this many tracks are returned (the best voted first).
    fov_deg : float or None
        Horizontal field of view of the sensor, degrees, for the detection-fraction test; None: no test.
    min_detection_fraction : float
        A track must be detected in at least this fraction of the frames between its first and last
        sighting in which its point lies inside the field of view and the range interval (a tree is
        detected with P_D ~ 0.9 there; false alarms that line up by chance are spread over many frames).
    """

    min_views: int = 5
    min_parallax_deg: float = 3.0
    max_sigma_m: float = 1.5
    pose_heading_sigma_rad: float = math.radians(0.5)
    gate_sigmas: float = 3.0
    chi2_probability: float = 0.99
    cell_m: float = 0.5
    min_range_m: float = 0.5
    max_range_m: float = 20.0
    max_tracks: int = 200
    fov_deg: float | None = 60.0
    min_detection_fraction: float = 0.5

    def __post_init__(self):
        if int(self.min_views) < 3:
            raise ValueError(f"BatchLandmarkParams.min_views: expected an integer >= 3, got {self.min_views}")
        for name in ("min_parallax_deg", "pose_heading_sigma_rad", "min_range_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"BatchLandmarkParams.{name}: expected a finite value >= 0, got {v}")
        for name in ("max_sigma_m", "gate_sigmas", "cell_m", "max_range_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"BatchLandmarkParams.{name}: expected a finite value > 0, got {v}")
        if not self.max_range_m > self.min_range_m:
            raise ValueError(f"BatchLandmarkParams.max_range_m: expected more than min_range_m "
                             f"({self.min_range_m}), got {self.max_range_m}")
        if not 0 < self.chi2_probability < 1:
            raise ValueError(f"BatchLandmarkParams.chi2_probability: expected a probability in (0, 1), got "
                             f"{self.chi2_probability}")
        if self.fov_deg is not None and not (math.isfinite(self.fov_deg) and 0 < self.fov_deg <= 360):
            raise ValueError(f"BatchLandmarkParams.fov_deg: expected None or degrees in (0, 360], got {self.fov_deg}")
        if not 0 <= self.min_detection_fraction <= 1:
            raise ValueError(f"BatchLandmarkParams.min_detection_fraction: expected a fraction in [0, 1], got "
                             f"{self.min_detection_fraction}")
        if int(self.max_tracks) < 0:
            raise ValueError(f"BatchLandmarkParams.max_tracks: expected an integer >= 0, got {self.max_tracks}")


@dataclass(frozen=True)
class EndOfRunParams:
    """The factor graph's ``finalize``: the batch step and, with own association, the stages after it.

    The defaults are a bearing-only stream's (:meth:`slam.SlamParams.bearing_only`); with ranges a tree enters
    the map online from two or three ranged sightings, and :meth:`slam.SlamParams.ranged` turns the batch
    landmark creation and the loop closure by landmark pairs off (``batch_landmark_rounds`` 0,
    ``merge_min_pairs`` 0). Graphs with range biases (``GraphParams.range_bias_sigma_m``) skip every stage
    after the pruning.

    Parameters
    ----------
    final_batch : bool
        ``finalize()`` runs batch Levenberg-Marquardt on the whole graph from the iSAM2 estimate.
    lm_max_iterations : int
        Iteration cap of that batch step.
    outlier_rounds : int
        Own association: rounds of removing the inconsistent sightings (whitened residual above
        ``PruneParams.outlier_sigma`` at the batch optimum) of the landmarks that are kept, each followed by
        the batch step again. Huber only down-weights a wrong association linearly; a sighting of another
        tree or a false alarm that joined a track keeps pulling. 0: none.
    reassociate_rounds : int
        Own association, after the pruning: rounds of global re-association at the batch optimum
        (:func:`slam.graph._reassociate.global_reassociate`): every raw detection of every frame, including
        those never associated, is gated again against every landmark in range with the optimum's joint
        marginal of (X(k), L(j)) at ``reassociate_gate_probability``, one-to-one per frame; the observation
        factors are replaced by the new pairings, landmarks left with too few consistent sightings are
        dropped, and batch LM runs again from the previous optimum. A round that changes no pairing, or
        does not lower the score J = 2 E(x*) + chi2_p(1) (detections left unpaired), ends the loop.
        0: none.
    reassociate_gate_probability : float
        The chi-square gate of that re-association (probability in (0, 1)).
    reassociate_window_steps : int or None
        A detection of frame k is gated only against landmarks with a sighting within this many steps of k
        (None: every landmark in range): the rounds repair pairings near the landmark's own track without
        closing new loops at the end, where one bearing cannot tell a shifted map from a shifted pose.
    batch_landmark_rounds : int
        Own association, after the global re-association: rounds of batch landmark creation
        (:func:`slam.graph._batch.batch_create`): the detections left unpaired are grouped into multi-view
        tracks at the batch optimum (``batch_landmarks``), each becomes a landmark with its sightings'
        factors, batch LM and the global re-association run again. A round that finds no track and closes
        no loop ends the loop. 0: none.
    batch_landmarks : BatchLandmarkParams
        The settings of that track search (views, parallax, sigma, gates); ``min_detection_fraction``
        ``BATCH_DETECTION_FRACTION``.
    merge_min_pairs : int
        In each of those rounds, after the creation: the loops the online association closed are opened
        (:func:`slam.graph._batch.batch_split`; kept closed when the closed graph is jointly consistent
        with the open one), then a loop closure by joint compatibility of landmark pairs
        (:func:`slam.association.landmark_pairs_jcbb`): a landmark none of whose sightings lies within
        ``merge_gap_steps`` of an older one's is paired with it when at least this many pairs are jointly
        compatible at ``merge_probability`` under the batch optimum's joint covariance. 0: none.
    merge_gap_steps : int
        That gap, steps.
    merge_probability : float
        The chi-square probability of that test (and of the check of the error after the merge).
    """

    final_batch: bool = True
    lm_max_iterations: int = 100
    outlier_rounds: int = 0
    reassociate_rounds: int = 3
    reassociate_gate_probability: float = 0.99
    reassociate_window_steps: int | None = 10
    batch_landmark_rounds: int = 2
    batch_landmarks: BatchLandmarkParams = field(
        default_factory=lambda: BatchLandmarkParams(min_detection_fraction=BATCH_DETECTION_FRACTION))
    merge_min_pairs: int = 3
    merge_gap_steps: int = 50
    merge_probability: float = 0.99

    def __post_init__(self):
        for name in ("outlier_rounds", "reassociate_rounds", "batch_landmark_rounds", "merge_min_pairs",
                     "merge_gap_steps"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"EndOfRunParams.{name}: expected an integer >= 0, got {getattr(self, name)}")
        if int(self.lm_max_iterations) < 1:
            raise ValueError(f"EndOfRunParams.lm_max_iterations: expected an integer >= 1, got "
                             f"{self.lm_max_iterations}")
        for name in ("reassociate_gate_probability", "merge_probability"):
            if not 0 < getattr(self, name) < 1:
                raise ValueError(f"EndOfRunParams.{name}: expected a probability in (0, 1), got "
                                 f"{getattr(self, name)}")
        if self.reassociate_window_steps is not None and int(self.reassociate_window_steps) < 0:
            raise ValueError(f"EndOfRunParams.reassociate_window_steps: expected None or an integer >= 0 "
                             f"(steps), got {self.reassociate_window_steps}")
        if not isinstance(self.batch_landmarks, BatchLandmarkParams):
            raise TypeError(f"EndOfRunParams.batch_landmarks: expected BatchLandmarkParams, got "
                            f"{type(self.batch_landmarks).__name__}")
