"""One interface for the SLAM back ends, chosen by name.

A back end is fed one frame at a time::

    backend = make_backend("gtsam", SlamParams())
    for odometry, observations in stream:
        backend.predict(odometry)           # (dx, dy, dtheta) in the robot frame of the previous pose
        backend.update(observations)        # list of Observation (may be empty)
    backend.finalize()                      # optional final batch step (gtsam); a no-op for the EKF
    est = backend.estimate()                # poses (N, 3), landmarks {id: (xy, cov)}, ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from slam.association import AssociationParams
from slam._batch_gnc import GncParams
from slam._batch_landmarks import BatchLandmarkParams

__all__ = ["Backend", "Estimate", "OdometryNoise", "SlamParams", "make_backend", "BACKENDS"]

BACKENDS = ("ekf", "gtsam")
BATCH_DETECTION_FRACTION = 0.3   # SlamParams.batch_landmarks' min_detection_fraction (session 8's `blf0.3`)

if TYPE_CHECKING:                   # the annotation of SlamParams.ekf_inverse_depth (that module imports this one)
    from slam._ekf_inverse import InverseDepthParams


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
class SlamParams:
    """Settings of both back ends (each reads the fields it needs).

    Parameters
    ----------
    odometry : OdometryNoise
        Used when ``predict`` gets no covariance.
    association : AssociationParams
        Mode ("auto" / "known"), gates, landmark initialisation.
    use_range : bool
        Use observation ranges (False: bearing-only, ranges are dropped on entry).
    initial_pose : tuple of float
        Pose of the first frame (x m, y m, theta rad); the map frame is anchored there.
    prior_sigmas : tuple of float
        Standard deviations of the prior on the first pose (m, m, rad).
    huber_k : float
        gtsam: Huber threshold of the observation noise, in standard deviations.
    robust_kernel : str
        gtsam: the M-estimator of the observation factors: "huber" (default, threshold ``huber_k``) or
        "geman_mcclure" (redescending, rho(r) = c^2 r^2 / 2 / (c^2 + r^2) on the whitened residual r,
        c = ``geman_mcclure_c``): a wrong association far off weighs nearly nothing instead of pulling
        linearly (session 5, "Association pass (session 5)" in docs/JOURNAL.md).
    geman_mcclure_c : float
        gtsam: scale c of the Geman-McClure kernel, in standard deviations.
    landmark_prior_sigma_m : float
        gtsam: a weak prior on each landmark at its initial value, metres (None: none). A landmark whose
        sightings turn out inconsistent (a wrong association down-weighted by Huber) can slide along its
        rays until its bearings no longer constrain it; 1000 m adds 1e-6 m^-2 of information, far below
        that of one bearing, and keeps the linear system positive definite. (100 m was not negligible on
        Victoria Park, where initial values are up to ~150 m off: it moved the trajectory by 0.7 m.)
    relinearize_threshold : float
        gtsam: iSAM2 relinearisation threshold (on the tangent-space delta).
    relinearize_skip : int
        gtsam: iSAM2 checks for relinearisation every this many updates.
    isam_every_steps : int
        gtsam: steps buffered between iSAM2 updates when no association needs the estimate (known mode).
    final_batch : bool
        gtsam: ``finalize()`` runs batch Levenberg-Marquardt on the whole graph from the iSAM2 estimate.
    lm_max_iterations : int
        gtsam: iteration cap of that batch step.
    factorization : str
        gtsam: "CHOLESKY" or "QR", the factorisation of iSAM2 and of the batch step (the marginals of the
        batch optimum stay Cholesky: gtsam's Python Marginals has no QR option; iSAM2's are the fallback).
        Cholesky squares the condition number; QR does not. Victoria Park bearing-only needs QR: 3900 poses
        of dead reckoning pass before the first landmark triangulates (bearing sigma 0.2 rad), and that
        landmark's loop closure across the long, unanchored chain makes iSAM2's Cholesky meet a
        non-positive pivot (IndeterminantLinearSystemException at x3938) although the system is positive
        definite: QR factors the same linearisation (checked on the failing update).
    ekf_max_init_sigma_m : float
        EKF: cap on ``association.candidates.max_init_sigma_m``, metres. A bearing-only point is far from Gaussian
        while its depth is loose, and the filter linearises at it once and for all. With the drift model
        (``ekf_drift_model``) 0.5 m is better: on the 2-D Monte Carlo (seeds 100-107, known association)
        1.5 m gave a mean pose NEES of 15.8, 0.5 m 3.95; without it 0.5 m made the filter diverge on 4 of 25
        seeds (mean ATE 5.0 m against 3.1 m), so the default stays 1.5 m.
    ekf_drift_model : bool
        EKF: feed the odometry covariances to the associator's drift model (:class:`slam.association.
        DriftModel`); gtsam always does. Off by default, measured on simulated ``park`` runs: with it the
        EKF went from 0.28 to 0.14 m ATE with the oracle and 0.3 false alarms per frame (300 frames), but
        from 0.26 to 0.30 m with edgeflow (640 px) and from 0.24 to 1.63 m, 8 spurious landmarks, with
        edgeflow at 320 x 240 and a noisier gyro, where its tracks took in biased bases.
    ekf_clone_window_steps : int or None
        EKF: the pose of each frame with a sighting held in a candidate track is cloned into the state and
        kept this many steps, so that a promoted landmark is initialised from all its sightings with the
        right correlations (:meth:`slam._ekf.SlamEKF.add_landmark_from_sightings`); 0 inserts it with its
        triangulation covariance relative to the current pose, the old way, which made the filter
        overconfident. None (default): 60 with known association, 0 with auto association. Measured on
        the 2-D Monte Carlo, seeds 0-9, with ``ekf_max_relative_sigma_fraction`` 0.1: known association
        mean ATE 3.27 -> 1.15 m, mean pose NEES 44 -> 3.4; auto association 2.62 -> 1.87 m, but on the
        small world of ``tests/slam/test_backends.py`` (auto, seeds 1-4) it lost the loop on seed 1
        (0.34 -> 0.61 m, odometry 0.61 m), so auto keeps the old way until the association is settled.
        Candidate tracks rarely live longer than their 40-step timeout; 100 gave the same as 60.
    ekf_init_iterations : int
        EKF: relinearisations of that initialisation (an iterated update; 1 = plain EKF).
    ekf_max_relative_sigma_fraction : float or None
        EKF: a matched sighting of a landmark whose position relative to the robot is more uncertain than
        this fraction of its range (sigma_rel > f r) gets R (sigma_rel / (f r))^8: a first-order update
        about a point that close, relative to its uncertainty, is overconfident (:class:`slam._ekf.EkfSlam`,
        Notes). None (default): 0.1 with known association, no inflation (inf) with auto association.
        Tuned on the 2-D Monte Carlo seeds 0-9, known association, with the clone initialisation: mean pose
        NEES 3.4 with this inflation at 0.1; dropping such sightings instead: 3.0 (0.05), 3.1 (0.1),
        3.75 (0.15), 8.4 (0.2); neither: 91 (seeds 0-3).
    ekf_drop_rangeless : bool
        EKF, range-bearing streams (``use_range``): drop the sightings that carry no range (base at or
        above the horizon, or beyond the sensor's range) before association (:class:`slam._ekf.EkfSlam`,
        Notes, 0). Measured with edgeflow, EKF ATE without -> with: the ``tests/loop`` small park with the
        seeds-1, 4, 5 colour model 3.05 -> 0.22 m (gtsam 0.18 m), with the shipped model 0.196 -> 0.221 m;
        ``park`` 600 frames seed 1 0.207 -> 0.209 m, seed 3 0.295 -> 0.274 m. No effect on bearing-only
        streams.
    ekf_update_gate_probability : float or None
        EKF: a matched sighting of a mature landmark (``ekf_gate_min_sightings``) whose normalised
        innovation against the filter exceeds the chi-square quantile of this probability is not used.
        None (default): the associator's gate only. Measured: no clear effect (``park`` seed 1 0.209 ->
        0.194 m at 0.99, 0.227 m at 0.95; seed 3 0.274 -> 0.287 m / 0.274 m; 2-D Monte Carlo, auto, seeds
        0-9, with clones: 1.867 -> 1.869 m).
    ekf_gate_min_sightings : int
        EKF: sightings a landmark needs before ``ekf_update_gate_probability`` applies to it.
    ekf_max_missed_frames : int or None
        EKF, auto association: a landmark predicted in view but not matched in this many frames in a row
        is deleted (marginalised out; :class:`slam._ekf.EkfSlam`, Notes, 5). None (default): never.
    ekf_existence_max_sightings : int
        EKF: only landmarks with fewer sightings than this can be deleted by ``ekf_max_missed_frames``
        (a tree seen many times that the detector then misses for a while stays).
    ekf_visible_fraction : float
        EKF: a landmark is predicted in view when its predicted bearing is within this fraction of the
        largest |bearing| seen so far (the field of view, learned from the observations) and its range
        between twice ``association.candidates.min_range_m`` and this fraction of ``association.max_range_m``.
    ekf_range_bias_sigma_m : float or None
        EKF, range-bearing streams: each landmark promoted from ranged sightings gets a range-bias state
        b ~ N(0, sigma^2), metres, and its ranges are predicted as |l - t| + b
        (:meth:`slam._ekf.SlamEKF.add_range_bias`); the EKF's counterpart of gtsam's
        ``range_bias_sigma_m`` (edgeflow's flat-ground ranges are off by a per-tree constant: a base
        found above or below the foot). None (default): no bias. Measured on ``park`` 600 frames
        (edgeflow, cached detections) EKF ATE none / 0.25 / 0.35 / 0.5 / 1.0 m: seed 1 0.209 / 0.213 /
        0.223 / 0.236 / 0.288 m, seed 3 0.274 / 0.208 / 0.182 / 0.158 / 0.132 m; the ``tests/loop`` small
        park 0.220 / 0.215 / 0.210 / 0.202 / 0.190 m (shipped colour model), 0.220 / 0.229 / 0.236 /
        0.248 / 0.276 m (seeds-1, 4, 5 model); held-out ``park`` seed 2 at 0.5: 0.291 -> 0.318 m. Mixed,
        so off.
    ekf_linearisation : str or None
        EKF: how the filter linearises (:class:`slam._ekf.SlamEKF`, Notes): "standard" F and H at the
        latest estimates; "fej" first-estimates Jacobians (Huang, Mourikis and Roumeliotis 2008); "oc" the
        standard H projected so that the global translation and rotation stay unobservable
        (observability-constrained EKF, Huang et al. 2010); "invariant" the right-invariant EKF (Barrau
        and Bonnabel 2015: errors in SE_{1+L}(2) coordinates, where the unobservable subspace does not
        depend on the estimate). The last three keep the filter from gaining information about the
        global heading that the measurements do not carry. None (default): "invariant" on bearing-only
        streams (known association since 2026-12-17, own association since session 10), "standard" with
        ranges (:func:`slam._ekf.resolve_linearisation`). Measured on the 2-D Monte Carlo (bearing
        only, 2026-12-17, tuning seeds 10-39, standard -> invariant): known association mean pose NEES
        4.54 -> 3.21, mean ATE 1.635 -> 1.459 m; auto 3.223 -> 2.460 m; "fej" diverged (seeds 10-12:
        20 m), "oc" went overconfident on seeds 14, 22, 24 (NEES 74, 50, 414). Own association kept
        "standard" until session 10 because on the small world of ``tests/slam/test_backends.py`` (seed 1)
        the invariant EKF's median landmark error was 0.92 m against 0.72 m (seeds 2-4: better, 1.44 /
        1.54 / 2.56 -> 1.12 / 1.04 / 2.41 m); in session 10 auto went 3.028 -> 2.430 m on tuning seeds
        0..29 (better on 17 of 30) and 2.878 -> 2.192 m held out (seeds 100..149, better on 32 of 50), so
        it became the default ("standard" gives the old one). Range-bearing streams keep "standard"
        because on Victoria Park (known) the ATE against the reference went from 3.52 to 4.49 m (graph
        error 8.5e4 -> 2.4e3 x the reference's).
    ekf_update_iterations : int
        EKF: linearisations of each update by a sighting with a range (iterated EKF,
        :meth:`slam._ekf.SlamEKF.iterate`; 1: the plain update). Bearing-only sightings keep 1 (iterating
        single bearings diverged, EKF consistency pass); only with ``ekf_linearisation`` "standard" or
        "invariant" (the other two fix their linearisation points).
    ekf_smoother_lag_steps : int
        EKF: fixed-lag smoothing of the trajectory over this many frames (:class:`slam._ekf.EkfSlam`,
        Notes, 6: the pose of each frame is kept in the state as a clone for that many steps, corrected by
        every later update); 0 (default): the filtered pose of each frame.
    ekf_init_gate_probability : float or None
        EKF: chi-square test of the initialisation from cloned poses (:meth:`slam._ekf.SlamEKF.
        add_landmark_from_sightings`, Notes 7): a promoted landmark whose null-space residual (m - 2
        degrees of freedom for m sightings) has a NIS above this quantile is not inserted; with known
        association its sightings are kept and used again at the next promotion of the same id.
        None (default): 0.99 (the associator's gate probability) wherever that initialisation is used
        (``ekf_clone_window_steps`` > 0: by default with known association only); 1.0: no test. Measured
        on the 2-D Monte Carlo, tuning seeds 0-49, known association (2026-12-17, session 5): no test
        mean pose NEES 3.058, mean ATE 1.285 m; 0.99: 3.060, 1.285 m (3 seeds changed); 0.95: 3.013,
        1.303 m (30 seeds changed). What it is for: on seed 143 a landmark triangulated from clones whose
        headings a badly initialised landmark had pulled 6 degrees off failed it (NIS 48.7 on 23 degrees
        of freedom) and, used anyway, turned the heading by 8.8 degrees in one update.
    ekf_inverse_depth : slam._ekf_inverse.InverseDepthParams, False or None
        EKF, bearing-only (``use_range`` False): the inverse-depth EKF (:class:`slam._ekf_inverse.
        InverseDepthEkfSlam`; Civera, Davison and Montiel 2008, in 2-D): a landmark enters from its first
        bearing as (anchor, direction, inverse depth) and is converted to (x, y) once its depth is linear
        enough. None (default since session 11): the inverse-depth EKF with known association on
        bearing-only streams, the Euclidean EKF otherwise (:func:`slam._ekf_inverse.resolve_inverse_depth`);
        False: the Euclidean EKF always. Measured on the 2-D Monte Carlo, held-out seeds 100..149
        (``bench_montecarlo.py --configs ekf/known/euc ekf/known``): known association mean ATE 1.332 ->
        0.693 m (3.27x -> 1.70x the limit), mean pose NEES 3.51 -> 3.38 (session 8); own association
        2.878 -> 3.850 m (worse: wrong matches, not the filter; docs/JOURNAL.md "EKF pass (session 8)"), so
        own association keeps the Euclidean EKF. ``make_backend("ekf", ...)`` raises ValueError when it is
        set with ranges.
    ekf_update_noise : str
        EKF: the measurement noise R of each update. "stated" (default): the observation's own sigmas.
        "association": the association noise (:func:`slam.association.association_noise`: the
        ``AssociationParams.gates.sigma_bearing_rad`` / ``sigma_range_m`` that are set replace the
        stated ones), i.e. the noise the gates and a new landmark's triangulation already assume; without
        those settings the same as "stated". For data whose stated sigmas are loose (Victoria Park: the file
        states 0.2 rad / 0.63 m, the residuals at the reference are 0.048 rad / 0.237 m RMS) the filter
        otherwise takes a quarter of the bearing information, its pose sigma grows, and with it the gates.
        Victoria Park, EKF auto (session 10; with ``min_views_range`` 3, ``victoria_params(backend="ekf")``):
        57 -> 6 of 151 trees bad (docs/JOURNAL.md "EKF pass (session 10)").
    ekf_match_window_steps : int or None
        EKF, auto association: test of a match against the landmark's recent sightings (session 10,
        :class:`slam._ekf.EkfSlam` Notes, 2): when the landmark has >= 2 sightings used by the filter in the
        last this many steps, those and the new one are triangulated from the dead-reckoned poses with the
        drift covariance between them (:class:`slam.association.DriftModel`); a chi-square above
        ``ekf_match_probability`` refuses the match (the sighting is not used). None (default): off.
        Measured on the 2-D Monte Carlo, tuning seeds 0..29, with ``ekf_linearisation="invariant"`` (mean
        ATE 2.430 m): 20 steps 2.514 m (better on 16, worse on 14), with ``ekf_redecide`` 2.367 m (16 / 14;
        69 re-decisions in 30 runs, 3.9x the time): no gain beyond the seed-to-seed noise, so off.
    ekf_match_probability : float
        ``ekf_match_window_steps``: the chi-square probability of that test.
    ekf_redecide : bool
        ``ekf_match_window_steps``: when a match fails that test but passes it without one earlier matched
        sighting of the landmark in the window, that earlier pairing is taken as the wrong one: the state is
        rolled back to its step, the pairing forbidden, and the frames since replayed (bounded-lag
        re-decision, :class:`slam._ekf.EkfSlam` Notes, 2). False (default): the new match is refused.
    prune_min_observations : int
        Auto association, at ``finalize``: a landmark with fewer consistent sightings than this is dropped
        from the map (a false alarm that repeated a few times, never confirmed after it entered the map).
    prune_min_baseline_m : float
        Auto association, at ``finalize``: a landmark whose consistent sightings were all made within this
        distance of each other (seen from one place only) is dropped, metres.
    prune_outlier_sigma : float
        gtsam, auto association: a sighting whose whitened residual at the batch optimum exceeds this many
        sigmas is inconsistent with its landmark.
    prune_max_outlier_fraction : float
        gtsam, auto association: a landmark with more inconsistent sightings than this fraction is
        dropped (most likely several trees merged), and the batch step is run again without it.
    outlier_rounds : int
        gtsam, auto association, at ``finalize``: rounds of removing the inconsistent sightings (whitened
        residual > ``prune_outlier_sigma`` at the batch optimum) of the landmarks that are kept, each
        followed by the batch step again. Huber only down-weights a wrong association linearly; a
        sighting of another tree or a false alarm that joined a track keeps pulling. 0: none.
    reassociate_rounds : int
        gtsam, auto association, at ``finalize`` (after pruning): rounds of global re-association at the
        batch optimum (:meth:`slam._graph.GraphSlam._global_reassociate`): every raw detection of every
        frame, including those never associated, is gated again against every landmark in range with the
        optimum's joint marginal of (X(k), L(j)) at ``reassociate_gate_probability``, one-to-one per
        frame (``linear_sum_assignment`` on d2 + ln det S); all observation factors are replaced by the
        new pairings, landmarks left with too few consistent sightings are dropped
        (:func:`landmarks_to_prune`), and batch LM runs again from the previous optimum. A round that
        changes no pairing ends the loop. Default 3 (with ``reassociate_window_steps`` = 10 and the
        online gate ``reassociate_online_gate``; session 9, docs/JOURNAL.md "Association pass (session 9)"): 2-D
        Monte Carlo held out (seeds 100..149, session 7) mean ATE 2.148 -> 1.572 m (5.27x -> 3.86x the
        limit, better on 40 of 50 seeds, median runtime 4.4 -> 8.8 s); Victoria Park auto (``trunkslam
        victoria --backend gtsam --association auto``) 7 of 151 trees merged or split (the <= 5 % target,
        as without the rounds), ATE vs reference 3.440 -> 3.433 m, runtime 80 -> 119 s (load 6-8).
        Range-bias graphs (the closed loop's default, ``range_bias_sigma_m``) skip the pass; its
        bearing-only and ``range_bias_sigma_m=None`` runs take it. 0: none, the default of sessions 1-8
        exactly (the window is then unused).
    reassociate_gate_probability : float
        gtsam: the chi-square gate of that re-association (probability in (0, 1)).
    reassociate_accept_better : bool
        gtsam: keep a re-association round only if it lowers the score J = 2 E(x*) + c (n_raw - n_paired),
        E the graph's (robust) error at the new optimum, c = chi2_p(1) at ``reassociate_gate_probability``
        the cost of leaving a detection unpaired; a round that does not lower J is undone and ends the loop.
    reassociate_window_steps : int or None
        gtsam: a detection of frame k is gated only against landmarks with a sighting within this many
        steps of k (None: every landmark in range). A small window repairs pairings near the landmark's
        own track (missed true sightings, false alarms) without closing new loops at the end, where one
        bearing cannot tell a shifted map from a shifted pose. Default 10 (session 9, with
        ``reassociate_rounds`` = 3: the session-7 Monte Carlo choice ``gra3/grw10``, tuning seeds 0..29).
    reassociate_online_gate : bool
        gtsam: the end-of-run stages associate as the online stage does (session 9): the global
        re-association gates with :meth:`slam.Associator.gnn` ``(online_gate=True)``, i.e. with the association
        noise (``AssociationParams.gates``: ``sigma_*`` and ``reject_ambiguous``), and the
        batch landmark creation groups the rays with the association's bearing and range sigmas; the factors
        keep the observations' own sigmas. False: the observations' sigmas and no ambiguity rejection
        (sessions 7-8). The same where the association sets none of these (the 2-D Monte Carlo); on Victoria
        Park (stated 0.2 rad, association 0.05 rad) the rounds with False merged 28 trees (6 online),
        docs/JOURNAL.md "Association pass (session 9)".
    batch_landmark_rounds : int
        gtsam, auto association, at ``finalize`` (after the global re-association): rounds of batch landmark
        creation (:meth:`slam._graph.GraphSlam._batch_create`): the detections left unpaired are grouped into
        multi-view tracks at the batch optimum (:func:`slam._batch_landmarks.batch_tracks`), each becomes a
        landmark with its sightings' factors, batch LM runs again and the global re-association
        (``reassociate_rounds``) runs again. A round that finds no track, or does not lower the score of
        ``reassociate_accept_better``, ends the loop. 0: none (the default of sessions 8-9). None (default since
        session 10, :func:`resolve_batch_stages`): 2 on bearing-only streams (``use_range=False``), 0 with
        ranges.
    batch_landmarks : BatchLandmarkParams
        gtsam: the settings of that track search (views, parallax, sigma, gates). Default: the
        BatchLandmarkParams defaults with ``min_detection_fraction`` 0.3 (``BATCH_DETECTION_FRACTION``,
        session 8's choice; the class's own default is 0.5).
    batch_merge_min_pairs : int
        gtsam, in each of those rounds (after the creation): a loop closure by joint compatibility of
        landmark pairs (:meth:`slam._graph.GraphSlam._batch_merge`, :func:`slam._batch_merge.landmark_pairs_jcbb`):
        landmarks first seen more than ``batch_merge_gap_steps`` after another was last seen are paired
        with old ones when at least this many pairs are jointly compatible at ``batch_merge_probability``
        under the batch optimum's joint covariance; each new landmark's sightings then move to its old
        one. 0: none. None (default since session 10): 3 on bearing-only streams, 0 with ranges.
    batch_merge_gap_steps : int
        gtsam: that gap, steps.
    batch_merge_split : bool
        gtsam: before that test, open every loop the online association closed: a landmark whose sightings
        have a gap of more than ``batch_merge_gap_steps`` steps is split into one landmark per visit
        (:meth:`slam._graph.GraphSlam._batch_split`); if the closed graph is jointly consistent with the
        open one (2 (E_closed - E_open) <= chi2_p(2 x pieces added)) the closures are kept as they were,
        otherwise the loops are closed again only by the joint test of landmark pairs. None (default since
        session 10): True on bearing-only streams, False with ranges.
    batch_merge_visits : bool
        gtsam: that test's candidates by visits (session 10): a landmark is a revisit candidate of an older
        one when none of its sightings lies within ``batch_merge_gap_steps`` of one of the older one's, so
        a duplicate made between two visits of a landmark the online association closed can join it
        (:func:`slam._batch_merge.landmark_pairs_jcbb` ``steps``). False: first seen more than the
        gap after the other was last seen (session 8). None (default since session 10): True on bearing-only
        streams, False with ranges.
    batch_merge_probability : float
        gtsam: the chi-square probability of that test (and of the check of the error after the merge).
    range_bias_sigma_m : float or None
        gtsam: one range-bias variable per landmark, b_j ~ N(0, sigma^2), metres; a ranged sighting is
        then a bearing factor and a range factor predicting |l_j - t_k| + b_j (:class:`slam._graph.GraphSlam`).
        None (default): no bias, one bearing-range factor per sighting.
    batch_gnc : GncParams or None
        gtsam, auto association, at ``finalize`` (session 11): outlier rejection of the online pairings by
        graduated non-convexity (:mod:`slam._batch_gnc`, Yang et al. 2020): the batch graph with its
        observation factors under a TLS or Geman-McClure kernel reached by GNC, the odometry and priors
        known inliers; the sightings it rejects lose their pairing and the batch step runs again with the
        usual kernel (:meth:`slam._graph.GraphSlam._gnc_reject`). Range-bias graphs skip it. None (default):
        off: on the Monte Carlo tuning seeds 0..29 GNC-TLS before the rounds gave 1.065 m against the
        default's 1.090 m (12 seeds better, 15 worse), after every stage 1.156 m; the wrong-tree pairings
        that cost most fit their landmarks at the optimum (docs/JOURNAL.md "Association pass (session 11)").
    batch_remap : bool
        gtsam, auto association, at ``finalize`` (session 11): after the pruning, the whole map is made again
        from every detection at the batch optimum (:meth:`slam._graph.GraphSlam._batch_remap`, the batch
        creation's tracks over all detections, kept when the score J falls) before the global re-association
        and the other end-of-run stages. False (default): off (Monte Carlo tuning seeds 0..12 and 15..21:
        1.107 m against the default's 1.042 m, 9 seeds better, 11 worse).
    """

    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    association: AssociationParams = field(default_factory=AssociationParams)
    use_range: bool = False
    initial_pose: tuple = (0.0, 0.0, 0.0)
    prior_sigmas: tuple = (1e-3, 1e-3, 1e-4)
    huber_k: float = 1.345
    robust_kernel: str = "huber"
    geman_mcclure_c: float = 1.0
    landmark_prior_sigma_m: float | None = 1000.0
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 1
    isam_every_steps: int = 1
    final_batch: bool = True
    lm_max_iterations: int = 100
    factorization: str = "CHOLESKY"
    ekf_max_init_sigma_m: float = 1.5
    ekf_drift_model: bool = False
    ekf_clone_window_steps: int | None = None
    ekf_init_iterations: int = 5
    ekf_max_relative_sigma_fraction: float | None = None
    ekf_drop_rangeless: bool = True
    ekf_update_gate_probability: float | None = None
    ekf_gate_min_sightings: int = 10
    ekf_max_missed_frames: int | None = None
    ekf_existence_max_sightings: int = 1000000
    ekf_visible_fraction: float = 0.8
    ekf_range_bias_sigma_m: float | None = None
    ekf_linearisation: str | None = None
    ekf_update_iterations: int = 1
    ekf_smoother_lag_steps: int = 0
    ekf_init_gate_probability: float | None = None
    ekf_inverse_depth: InverseDepthParams | bool | None = None
    ekf_update_noise: str = "stated"
    ekf_match_window_steps: int | None = None
    ekf_match_probability: float = 0.999
    ekf_redecide: bool = False
    prune_min_observations: int = 4
    prune_min_baseline_m: float = 0.3
    prune_outlier_sigma: float = 3.0
    prune_max_outlier_fraction: float = 0.5
    outlier_rounds: int = 0
    reassociate_rounds: int = 3
    reassociate_gate_probability: float = 0.99
    reassociate_accept_better: bool = True
    reassociate_window_steps: int | None = 10
    reassociate_online_gate: bool = True
    batch_landmark_rounds: int | None = None
    batch_landmarks: BatchLandmarkParams = field(
        default_factory=lambda: BatchLandmarkParams(min_detection_fraction=BATCH_DETECTION_FRACTION))
    batch_merge_min_pairs: int | None = None
    batch_merge_gap_steps: int = 50
    batch_merge_probability: float = 0.99
    batch_merge_split: bool | None = None
    batch_merge_visits: bool | None = None
    range_bias_sigma_m: float | None = None
    batch_gnc: GncParams | None = None
    batch_remap: bool = False

    def __post_init__(self):
        if not isinstance(self.odometry, OdometryNoise):
            raise TypeError(f"SlamParams.odometry: expected OdometryNoise, got {type(self.odometry).__name__}")
        if not isinstance(self.association, AssociationParams):
            raise TypeError(f"SlamParams.association: expected AssociationParams, got "
                            f"{type(self.association).__name__}")
        p0 = np.asarray(self.initial_pose, dtype=float)
        if p0.shape != (3,) or not np.all(np.isfinite(p0)):
            raise ValueError(f"SlamParams.initial_pose: expected 3 finite numbers (x, y, theta), got "
                             f"{self.initial_pose}")
        s = np.asarray(self.prior_sigmas, dtype=float)
        if s.shape != (3,) or not np.all(s > 0):
            raise ValueError(f"SlamParams.prior_sigmas: expected 3 positive sigmas, got {self.prior_sigmas}")
        if not self.huber_k > 0:
            raise ValueError(f"SlamParams.huber_k: expected > 0 (in sigmas), got {self.huber_k}")
        if self.robust_kernel not in ("huber", "geman_mcclure"):
            raise ValueError(f"SlamParams.robust_kernel: expected 'huber' or 'geman_mcclure', got "
                             f"{self.robust_kernel!r}")
        if not self.geman_mcclure_c > 0:
            raise ValueError(f"SlamParams.geman_mcclure_c: expected > 0 (in sigmas), got {self.geman_mcclure_c}")
        if self.factorization not in ("CHOLESKY", "QR"):
            raise ValueError(f"SlamParams.factorization: expected 'CHOLESKY' or 'QR', got {self.factorization!r}")
        if int(self.outlier_rounds) < 0:
            raise ValueError(f"SlamParams.outlier_rounds: expected an integer >= 0, got {self.outlier_rounds}")
        if int(self.reassociate_rounds) < 0:
            raise ValueError(f"SlamParams.reassociate_rounds: expected an integer >= 0, got "
                             f"{self.reassociate_rounds}")
        if not 0 < self.reassociate_gate_probability < 1:
            raise ValueError(f"SlamParams.reassociate_gate_probability: expected a probability in (0, 1), got "
                             f"{self.reassociate_gate_probability}")
        if self.reassociate_window_steps is not None and int(self.reassociate_window_steps) < 0:
            raise ValueError(f"SlamParams.reassociate_window_steps: expected None or an integer >= 0, got "
                             f"{self.reassociate_window_steps}")
        if self.batch_landmark_rounds is not None and int(self.batch_landmark_rounds) < 0:
            raise ValueError(f"SlamParams.batch_landmark_rounds: expected None or an integer >= 0, got "
                             f"{self.batch_landmark_rounds}")
        if self.batch_merge_min_pairs is not None and int(self.batch_merge_min_pairs) < 0:
            raise ValueError(f"SlamParams.batch_merge_min_pairs: expected None or an integer >= 0, got "
                             f"{self.batch_merge_min_pairs}")
        if int(self.batch_merge_gap_steps) < 0:
            raise ValueError(f"SlamParams.batch_merge_gap_steps: expected an integer >= 0, got "
                             f"{self.batch_merge_gap_steps}")
        if not 0 < self.batch_merge_probability < 1:
            raise ValueError(f"SlamParams.batch_merge_probability: expected a probability in (0, 1), got "
                             f"{self.batch_merge_probability}")
        if self.batch_gnc is not None and not isinstance(self.batch_gnc, GncParams):
            raise TypeError(f"SlamParams.batch_gnc: expected None or GncParams, got {type(self.batch_gnc).__name__}")
        if not isinstance(self.batch_landmarks, BatchLandmarkParams):
            raise TypeError(f"SlamParams.batch_landmarks: expected BatchLandmarkParams, got "
                            f"{type(self.batch_landmarks).__name__}")
        if self.range_bias_sigma_m is not None and not (math.isfinite(float(self.range_bias_sigma_m))
                                                        and float(self.range_bias_sigma_m) > 0):
            raise ValueError(f"SlamParams.range_bias_sigma_m: expected None or a positive number of metres, got "
                             f"{self.range_bias_sigma_m}")
        if self.ekf_clone_window_steps is not None and int(self.ekf_clone_window_steps) < 0:
            raise ValueError(f"SlamParams.ekf_clone_window_steps: expected None or an integer >= 0, got "
                             f"{self.ekf_clone_window_steps}")
        if self.ekf_max_relative_sigma_fraction is not None and not self.ekf_max_relative_sigma_fraction > 0:
            raise ValueError(f"SlamParams.ekf_max_relative_sigma_fraction: expected None or > 0 (math.inf: "
                             f"never inflate R), got {self.ekf_max_relative_sigma_fraction}")
        g = self.ekf_update_gate_probability
        if g is not None and not 0 < g < 1:
            raise ValueError(f"SlamParams.ekf_update_gate_probability: expected None or a probability in (0, 1), "
                             f"got {g}")
        gi = self.ekf_init_gate_probability
        if gi is not None and not 0 < gi <= 1:
            raise ValueError(f"SlamParams.ekf_init_gate_probability: expected None or a probability in (0, 1] "
                             f"(1: no test), got {gi}")
        if self.ekf_inverse_depth is not None and self.ekf_inverse_depth is not False:
            from slam._ekf_inverse import InverseDepthParams    # here: slam._ekf_inverse imports this module
            if not isinstance(self.ekf_inverse_depth, InverseDepthParams):
                raise TypeError(f"SlamParams.ekf_inverse_depth: expected None, False or slam._ekf_inverse."
                                f"InverseDepthParams, got {self.ekf_inverse_depth!r}")
        if int(self.ekf_smoother_lag_steps) < 0:
            raise ValueError(f"SlamParams.ekf_smoother_lag_steps: expected an integer >= 0, got "
                             f"{self.ekf_smoother_lag_steps}")
        if self.ekf_max_missed_frames is not None and int(self.ekf_max_missed_frames) < 1:
            raise ValueError(f"SlamParams.ekf_max_missed_frames: expected None or an integer >= 1, got "
                             f"{self.ekf_max_missed_frames}")
        rb = self.ekf_range_bias_sigma_m
        if rb is not None and not (math.isfinite(float(rb)) and float(rb) > 0):
            raise ValueError(f"SlamParams.ekf_range_bias_sigma_m: expected None or a positive number of metres, "
                             f"got {rb}")
        if self.ekf_linearisation not in (None, "standard", "fej", "oc", "invariant"):
            raise ValueError(f"SlamParams.ekf_linearisation: expected None, 'standard', 'fej', 'oc' or 'invariant', got "
                             f"{self.ekf_linearisation!r}")
        w = self.ekf_match_window_steps
        if w is not None and (isinstance(w, bool) or int(w) != w or w < 1):
            raise ValueError(f"SlamParams.ekf_match_window_steps: expected None or an integer >= 1 (steps), got {w}")
        if not 0 < self.ekf_match_probability < 1:
            raise ValueError(f"SlamParams.ekf_match_probability: expected a probability in (0, 1), got "
                             f"{self.ekf_match_probability}")
        if self.ekf_update_noise not in ("stated", "association"):
            raise ValueError(f"SlamParams.ekf_update_noise: expected 'stated' or 'association', got "
                             f"{self.ekf_update_noise!r}")
        if not 0 < self.ekf_visible_fraction <= 1:
            raise ValueError(f"SlamParams.ekf_visible_fraction: expected a fraction in (0, 1], got "
                             f"{self.ekf_visible_fraction}")
        for name in ("relinearize_skip", "isam_every_steps", "lm_max_iterations", "ekf_init_iterations",
                     "ekf_update_iterations",
                     "ekf_gate_min_sightings", "ekf_existence_max_sightings"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"SlamParams.{name}: expected an integer >= 1, got {getattr(self, name)}")


@dataclass
class Estimate:
    """What a back end knows now.

    Attributes
    ----------
    poses : ndarray, shape (N, 3)
        One pose per frame so far (EKF: filtered at that frame; gtsam: smoothed).
    landmarks : dict
        ``{landmark_id: (xy (2,), cov (2, 2))}``.
    pose_covariances : ndarray, shape (N, 3, 3) or None
        Marginal covariance of each pose (EKF: filtered; gtsam: only when asked for).
    n_obs : dict
        ``{landmark_id: number of observations used}``.
    """

    poses: np.ndarray
    landmarks: dict
    pose_covariances: np.ndarray | None = None
    n_obs: dict = field(default_factory=dict)


@runtime_checkable
class Backend(Protocol):
    """The interface both back ends implement."""

    def predict(self, odometry, covariance=None) -> None:
        """Move by ``odometry`` = (dx, dy, dtheta) in the previous robot frame (covariance 3x3 optional)."""

    def update(self, observations) -> list:
        """Use one frame of observations; return the landmark id given to each (None: not in the map yet)."""

    def estimate(self, pose_covariances: bool = False) -> Estimate:
        """The current estimate."""

    def current_pose(self) -> np.ndarray:
        """The estimate of the latest pose (x, y, theta), cheap (no full trajectory)."""

    def finalize(self) -> None:
        """End of the run (gtsam: optional batch optimisation)."""


def resolve_batch_stages(params: SlamParams) -> SlamParams:
    """``params`` with the gtsam end-of-run batch stages' None settings resolved by the stream.

    Parameters
    ----------
    params : SlamParams
        ``batch_landmark_rounds``, ``batch_merge_min_pairs``, ``batch_merge_split`` and
        ``batch_merge_visits`` may be None.

    Returns
    -------
    SlamParams
        The same settings with each None replaced: on bearing-only streams (``use_range=False``) 2, 3,
        True, True (session 8's batch landmark creation and loop closure by joint compatibility, with
        session 10's candidates by visits); with ranges 0, 0, False, False (the stages off).

    Notes
    -----
    Why by the stream (session 10, docs/JOURNAL.md "Batch stages pass (session 10)"):
    1. Bearing-only (the 2-D Monte Carlo, held out 100..149): the stages take gtsam's mean ATE from
       1.572 m to 1.255 m (3.86x -> 3.08x the limit, below odometry on 33 -> 42 of 50 seeds; tuning
       0..29 1.688 -> 1.077 m). Online, a bearing-only tree enters the map only after parallax, so
       many trees seen 10-40 times never do; the creation at the smoothed poses brings them in.
    2. With ranges a tree enters the map from 2-3 ranged sightings online; on Victoria Park (auto) the
       creation mostly made second landmarks of revisited trees, which the joint test then had to
       merge: 7 -> 8 of 151 trees bad by the file's ids, ATE 3.433 -> 3.545 m, 72 -> 143 s.
    The closed loop's default range-bias graph skips every end-of-run stage anyway.
    """
    if not isinstance(params, SlamParams):
        raise TypeError(f"params: expected SlamParams, got {type(params).__name__}")
    bo = not params.use_range
    on = {"batch_landmark_rounds": 2 if bo else 0, "batch_merge_min_pairs": 3 if bo else 0,
          "batch_merge_split": bo, "batch_merge_visits": bo}
    kw = {k: v for k, v in on.items() if getattr(params, k) is None}
    return replace(params, **kw) if kw else params


def check_odometry(odometry, covariance=None):
    """Validate one odometry step; return (u (3,), Q_u (3, 3) or None)."""
    u = np.asarray(odometry, dtype=float).reshape(-1)
    if u.shape != (3,):
        raise ValueError(f"odometry: expected (dx, dy, dtheta), 3 numbers, got shape {np.shape(odometry)}")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"odometry: expected finite (dx m, dy m, dtheta rad), got {u.tolist()}")
    if covariance is None:
        return u, None
    Q = np.asarray(covariance, dtype=float)
    if Q.shape != (3, 3) or not np.all(np.isfinite(Q)):
        raise ValueError(f"odometry covariance: expected a finite 3x3 matrix, got shape {Q.shape}")
    Q = 0.5 * (Q + Q.T)
    if np.min(np.linalg.eigvalsh(Q)) <= 0:
        raise ValueError("odometry covariance: expected a positive definite matrix; its eigenvalues are "
                         f"{np.linalg.eigvalsh(Q).tolist()}")
    return u, Q


def compose(pose, u) -> np.ndarray:
    """pose (+) u: t' = t + R(theta) [dx, dy], theta' = wrap(theta + dtheta)."""
    x, y, th = (float(v) for v in pose)
    c, s = math.cos(th), math.sin(th)
    t = th + float(u[2])
    return np.array([x + c * u[0] - s * u[1], y + s * u[0] + c * u[1], math.atan2(math.sin(t), math.cos(t))])


def strip_range(observations, use_range: bool):
    """Bearing-only mode: drop the ranges of the observations."""
    from slam._observations import Observation, check_observations
    obs = check_observations(observations)
    if use_range:
        return obs
    return [o if o.range is None else Observation(o.bearing, o.sigma_bearing, landmark_id=o.landmark_id)
            for o in obs]


def sighting_residuals(poses, xy, sightings) -> np.ndarray:
    """Largest whitened residual |z - h(x_k, l)| / sigma of each sighting (step, Observation) of a landmark."""
    from slam.association import predict_observation
    out = np.empty(len(sightings))
    for n, (k, o) in enumerate(sightings):
        zhat, _, _ = predict_observation(poses[k], xy, o.has_range)
        rb = math.atan2(math.sin(o.bearing - zhat[0]), math.cos(o.bearing - zhat[0])) / o.sigma_bearing
        out[n] = abs(rb) if not o.has_range else max(abs(rb), abs(o.range - zhat[1]) / o.sigma_range)
    return out


def landmarks_to_prune(params: SlamParams, poses, landmarks: dict, sightings: dict, check_residuals: bool):
    """Auto association: the landmarks that are not kept at the end of a run.

    Parameters
    ----------
    params : SlamParams
    poses : (N, 3) estimated poses; landmarks : {id: xy}; sightings : {id: [(step, Observation), ...]}.
    check_residuals : bool
        Also judge the residuals (meaningful at a smoothed optimum, not for a filter's past poses).

    Notes
    -----
    1. With ``check_residuals``, a sighting is an inlier when its whitened residual is at most
       ``prune_outlier_sigma``; a landmark with more than ``prune_max_outlier_fraction`` outliers goes.
    2. A landmark with fewer than ``prune_min_observations`` inliers goes (a false alarm that repeated
       a few times, never confirmed).
    3. A landmark whose inlier viewpoints all lie within ``prune_min_baseline_m`` of the first goes
       (seen from one place only).
    """
    drop = []
    poses = np.asarray(poses, dtype=float)
    for lid, xy in landmarks.items():
        s = sightings.get(lid, [])
        if check_residuals and s:
            res = sighting_residuals(poses, np.asarray(xy, dtype=float), s)
            inl = [si for si, r in zip(s, res) if r <= params.prune_outlier_sigma]
            if len(s) - len(inl) > params.prune_max_outlier_fraction * len(s):
                drop.append(lid)
                continue
        else:
            inl = s
        if len(inl) < params.prune_min_observations:
            drop.append(lid)
            continue
        t = poses[[k for k, _ in inl], :2]
        if float(np.max(np.hypot(*(t - t[0]).T))) < params.prune_min_baseline_m:
            drop.append(lid)
    return drop


def make_backend(name: str, params: SlamParams | None = None, landmark_ids=None) -> Backend:
    """Create a back end by name.

    Parameters
    ----------
    name : str
        "ekf" (filterpy EKF-SLAM; the inverse-depth EKF of :mod:`slam._ekf_inverse` when
        ``params.ekf_inverse_depth`` is set, and by default with known association on bearing-only streams,
        :func:`slam._ekf_inverse.resolve_inverse_depth`) or "gtsam" (iSAM2 factor graph).
    params : SlamParams, optional
        Defaults to ``SlamParams()``.
    landmark_ids : iterable of int, optional
        Known association: the landmark ids observations may carry (others raise ValueError).

    Returns
    -------
    Backend
    """
    if params is None:
        params = SlamParams()
    if not isinstance(params, SlamParams):
        raise TypeError(f"params: expected slam.SlamParams, got {type(params).__name__}")
    if not isinstance(name, str) or name.lower() not in BACKENDS:
        raise ValueError(f"backend name: expected one of {BACKENDS}, got {name!r}")
    if name.lower() == "ekf":
        if params.association.loop_closure is not None:
            raise ValueError("SlamParams.association.loop_closure: the EKF back end cannot apply the merges of "
                             "the loop-closure registration (a filter cannot re-key past sightings); use "
                             "backend 'gtsam' or loop_closure=None")
        from slam._ekf_inverse import InverseDepthEkfSlam, InverseDepthParams, resolve_inverse_depth
        if isinstance(params.ekf_inverse_depth, InverseDepthParams) and params.use_range:
            raise ValueError("SlamParams.ekf_inverse_depth: the inverse-depth EKF is for bearing-only "
                             "streams; set ekf_inverse_depth=None or use_range=False")
        inverse = resolve_inverse_depth(params)     # None: the Euclidean EKF
        if inverse is not None:
            return InverseDepthEkfSlam(params, landmark_ids, inverse=inverse)
        from slam._ekf import EkfSlam
        return EkfSlam(params, landmark_ids)
    from slam._graph import GraphSlam
    return GraphSlam(params, landmark_ids)
