"""Factor-graph SLAM on gtsam: Pose2 / Point2 variables, iSAM2 while driving, batch LM at the end.

Keys: ``X(i)`` is the pose of frame i, ``L(j)`` landmark j, ``B(j)`` the range bias of landmark j when
``GraphParams.range_bias_sigma_m`` is set (``gtsam.symbol_shorthand``).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import gtsam
from gtsam.symbol_shorthand import B, L, X

from slam.association import Associator
from slam._params import SlamParams
from slam._types import Estimate, check_odometry, compose, strip_range
from slam.graph import _covariance as covariance
from slam.graph._batch import batch_create, batch_merge, batch_split, restore, snapshot
from slam.graph._reassociate import global_reassociate, prune

__all__ = ["GraphSlam"]

MERGE_SIGMA_M = 0.05          # BetweenFactorPoint2(L(old), L(new), 0): two landmarks found to be one tree
MERGE_EXTRA_UPDATES = 3       # iSAM2 updates after a merge (a loop closure moves many poses far)


def _odometry_noise(Q):
    """Gaussian noise of a BetweenFactorPose2 from the 3x3 covariance of (dx, dy, dtheta)."""
    if np.count_nonzero(Q - np.diag(np.diag(Q))) == 0:
        return gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(np.diag(Q)))
    return gtsam.noiseModel.Gaussian.Covariance(Q)


class GraphSlam:
    """gtsam back end (``make_backend("gtsam", ...)``).

    Parameters
    ----------
    params : SlamParams
    landmark_ids : iterable of int, optional
        Known association: allowed landmark ids.

    Notes
    -----
    The graph is built step by step:

    1. ``PriorFactorPose2(X(0), initial_pose, PRIOR_NOISE)`` anchors the map frame.
    2. ``predict``: ``BetweenFactorPose2(X(k), X(k+1), odometry, ODOMETRY_NOISE)``, initial value
       X(k+1) = X(k) (+) odometry.
    3. ``update``: association (:class:`slam.Associator`, gating with the iSAM2 joint marginal of the
       current pose and the landmarks in range); a matched observation adds
       ``BearingFactor2D(X(k), L(j), bearing, OBS_NOISE)`` (``BearingRangeFactor2D`` with a range), with
       OBS_NOISE = Huber(k = ``GraphParams.huber_k``) on the observation's sigma(s) so one wrong bearing cannot drag
       the map; a landmark enters only when its candidate track is triangulable (several views with
       parallax, or a range), with its triangulated initial value and a factor for each of its sightings,
       so the linear system never has an unconstrained landmark (no IndeterminantLinearSystemException);
       a weak ``PriorFactorPoint2`` (``GraphParams.landmark_prior_sigma_m``) keeps it so if its sightings later prove
       inconsistent.
    4. iSAM2 updates once per frame (every ``GraphParams.isam_every_steps`` frames in known-association mode, which
       needs no estimate to associate).
    5. ``finalize``: batch Levenberg-Marquardt over the whole graph, started from the iSAM2 estimate.
    Marginal covariances come from iSAM2 (or from ``gtsam.Marginals`` after the batch step).

    With ``GraphParams.range_bias_sigma_m`` (off by default) a sighting with a range enters as two factors,
    ``BearingFactor2D`` and ``RangeFactorWithTransformBias2D(X(k), L(j), B(j))``: the range is predicted as
    |l_j - t_k| + b_j with one bias b_j per landmark, ``PriorFactorDouble(B(j), 0, RANGE_BIAS_PRIOR)``.
    A detector that places a tree's base consistently off (its foot joined with its shadow, the base found
    up the trunk) biases all of that tree's flat-ground ranges by about the same metres; as noise, such a
    bias pulls every pose that sees the tree, as a nuisance variable it is absorbed where the views'
    parallax can tell it from the landmark's depth. For the gate, a landmark is moved along the ray by its
    bias (its apparent position) and its covariance widened by sigma_b^2 along the ray.

    With own association ``finalize`` runs the end-of-run stages (``EndOfRunParams``): the pruning and
    outlier rounds, the global re-association (:func:`slam.graph._reassociate.global_reassociate`), and
    with ``batch_landmark_rounds`` the creation of landmarks from the detections left unpaired
    (:func:`slam.graph._batch.batch_create`) and, with ``merge_min_pairs``, the loop closure by joint
    compatibility of landmark pairs (:func:`slam.graph._batch.batch_merge`) after opening the loops the
    online association closed (:func:`slam.graph._batch.batch_split`), each round followed by the global
    re-association again.

    With ``association.loop_closure`` the associator may report merges (recent id -> old id, a loop closed by
    map registration). A merge adds ``BetweenFactorPoint2(L(old), L(new), (0, 0), MERGE_NOISE)`` (sigma
    ``MERGE_SIGMA_M``): L(new) keeps its factors and is tied to L(old); L(new) is no longer handed to the
    associator, its sightings, ``n_obs`` and ``assignments`` move to the old id, and the outputs show one
    landmark. iSAM2 then runs ``MERGE_EXTRA_UPDATES`` more updates (relinearisation after the jump).
    """

    def __init__(self, params: SlamParams, landmark_ids=None):
        self.params = params
        self.assoc = Associator(params.association, landmark_ids)
        self.PRIOR_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(params.stream.prior_sigmas, dtype=float))
        self.ROBUST_KERNEL = gtsam.noiseModel.mEstimator.Huber.Create(params.graph.huber_k)    # robust kernel
        if params.graph.landmark_prior_sigma_m is not None:
            self.LANDMARK_PRIOR_NOISE = gtsam.noiseModel.Isotropic.Sigma(2, params.graph.landmark_prior_sigma_m)
        if params.graph.range_bias_sigma_m is not None:
            self.RANGE_BIAS_PRIOR = gtsam.noiseModel.Isotropic.Sigma(1, params.graph.range_bias_sigma_m)
        self._biased: set[int] = set()                  # landmarks with a range-bias variable B(j)
        self._diameters: dict[int, list] = {}           # landmark id -> diameters of its sightings, metres
        self.width_outliers = 0                         # sightings whose bearing sigma the width widened
        isam_params = gtsam.ISAM2Params()
        isam_params.setRelinearizeThreshold(params.graph.relinearize_threshold)
        isam_params.relinearizeSkip = params.graph.relinearize_skip
        isam_params.setFactorization(params.graph.factorization)
        self.isam = gtsam.ISAM2(isam_params)
        self.step = 0
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        p0 = gtsam.Pose2(*(float(v) for v in params.stream.initial_pose))
        self._new_factors.add(gtsam.PriorFactorPose2(X(0), p0, self.PRIOR_NOISE))   # 1. prior on X(0)
        self._new_values.insert(X(0), p0)
        self._current = p0                         # latest estimate of X(step)
        self._landmarks: set[int] = set()
        self.n_obs: dict[int, int] = {}
        self.serial = 0
        self._odo = np.asarray(params.stream.initial_pose, dtype=float).copy()   # dead-reckoned pose
        self.assignments: dict[int, int] = {}
        self._since_flush = 0
        self._batch: gtsam.Values | None = None
        self._batch_graph = None
        self._sightings: dict[int, list] = {}          # landmark id -> [(step, Observation, serial)]
        self.pruned: list[int] = []                     # landmarks dropped by finalize()
        self.outlier_sightings_removed = 0              # sightings cut by finalize() (outlier_rounds)
        self.MERGE_NOISE = gtsam.noiseModel.Isotropic.Sigma(2, MERGE_SIGMA_M)
        self.merged: dict[int, int] = {}                # recent id -> old id (loop closure by registration)
        self._factor_lid: dict[int, int] = {}           # serial -> L(j) its factor is on, when j was merged
        self._raw: dict[int, tuple] = {}                # step -> (observations, serials), reassociate_rounds
        self.global_changes: list[int] = []             # pairings changed per global re-association round

    # ---------------------------------------------------------------- factors and values
    def _flush(self):
        if self._new_factors.size() == 0 and self._new_values.size() == 0:
            return
        self.isam.update(self._new_factors, self._new_values)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._current = self.isam.calculateEstimatePose2(X(self.step))
        self._since_flush = 0

    def _obs_noise(self, o):
        if o.has_range:
            base = gtsam.noiseModel.Diagonal.Sigmas(np.array([o.sigma_bearing, o.sigma_range]))
        else:
            base = gtsam.noiseModel.Isotropic.Sigma(1, o.sigma_bearing)
        return gtsam.noiseModel.Robust.Create(self.ROBUST_KERNEL, base)            # OBS_NOISE: Huber on sigma(s)

    def _obs_factor(self, step, lid, o):
        noise = self._obs_noise(o)
        if o.has_range:
            return gtsam.BearingRangeFactor2D(X(step), L(lid), gtsam.Rot2(o.bearing), o.range, noise)
        return gtsam.BearingFactor2D(X(step), L(lid), gtsam.Rot2(o.bearing), noise)

    def _add_obs_factors(self, step, lid, o):
        """Add the factor(s) of one sighting to the pending graph: :meth:`_obs_factor`, or with
        ``range_bias_sigma_m`` and a range, a bearing factor and a range factor with the landmark's bias
        B(j) (created at its first ranged sighting, with its prior); the sighting first goes through
        :meth:`_width_weighted`. Returns the observation the factors were made from."""
        o = self._width_weighted(lid, o)
        if self.params.graph.range_bias_sigma_m is None or not o.has_range:
            self._new_factors.add(self._obs_factor(step, lid, o))
            return o
        if lid not in self._biased:
            self._biased.add(lid)
            self._new_values.insert(B(lid), 0.0)
            self._new_factors.add(gtsam.PriorFactorDouble(B(lid), 0.0, self.RANGE_BIAS_PRIOR))   # b_j ~ N(0, s_b^2)
        b_noise = gtsam.noiseModel.Robust.Create(self.ROBUST_KERNEL, gtsam.noiseModel.Isotropic.Sigma(1, o.sigma_bearing))
        r_noise = gtsam.noiseModel.Robust.Create(self.ROBUST_KERNEL, gtsam.noiseModel.Isotropic.Sigma(1, o.sigma_range))
        self._new_factors.add(gtsam.BearingFactor2D(X(step), L(lid), gtsam.Rot2(o.bearing), b_noise))
        self._new_factors.add(gtsam.RangeFactorWithTransformBias2D(X(step), L(lid), B(lid), o.range, r_noise,
                                                                   gtsam.Pose2()))   # r = |l - t| + b
        return o

    def _width_weighted(self, lid, o):
        """The sighting ``o`` of landmark ``lid``, its bearing sigma widened when its diameter is off.

        Notes
        -----
        1. Without ``GraphParams.width_outlier_ratio``, a range or an ``angular_width``: ``o`` unchanged.
        2. Its diameter D = 2 r sin(alpha / 2) / (1 - sin(alpha / 2)) (the cylinder of
           :func:`slam.observations_from_pixels` step 5; about alpha r) is compared with the median D_med of
           the landmark's earlier ones (at least ``width_outlier_min_sightings``); then D is recorded.
        3. max(D / D_med, D_med / D) > ``width_outlier_ratio``: sigma_b x ``width_outlier_sigma_scale``.
        """
        g = self.params.graph
        if g.width_outlier_ratio is None or not o.has_range or o.angular_width is None:
            return o
        s = math.sin(min(o.angular_width, math.pi / 2) / 2)
        d = 2.0 * o.range * s / (1.0 - s)
        seen = self._diameters.setdefault(lid, [])
        widen = False
        if len(seen) >= int(g.width_outlier_min_sightings):
            med = float(np.median(seen))
            widen = max(d / med, med / d) > g.width_outlier_ratio
        seen.append(d)
        if not widen:
            return o
        self.width_outliers += 1
        return replace(o, sigma_bearing=o.sigma_bearing * g.width_outlier_sigma_scale)

    def _pose_array(self, pose):
        return np.array([pose.x(), pose.y(), pose.theta()])

    def _poses_at(self, values) -> np.ndarray:
        """(step + 1, 3) array of the poses X(0..step) in ``values`` (x, y, theta)."""
        return np.array([self._pose_array(values.atPose2(X(i))) for i in range(self.step + 1)])

    # ---------------------------------------------------------------- interface
    def predict(self, odometry, covariance=None) -> None:
        """Add the next pose with its odometry factor."""
        u, Q_u = check_odometry(odometry, covariance)
        if Q_u is None:
            Q_u = self.params.odometry.covariance(u)
        self._odo = compose(self._odo, u)
        self.assoc.motion(self._odo, Q_u)               # drift model of the candidate tracks
        delta = gtsam.Pose2(float(u[0]), float(u[1]), float(u[2]))
        ODOMETRY_NOISE = _odometry_noise(Q_u)
        self._new_factors.add(gtsam.BetweenFactorPose2(X(self.step), X(self.step + 1), delta,
                                                       ODOMETRY_NOISE))        # 2. odometry factor
        self._current = self._current.compose(delta)                          # X(k+1) = X(k) (+) u
        self.step += 1
        self._new_values.insert(X(self.step), self._current)
        self._since_flush += 1
        self._batch = None

    def _landmark_table(self, k=None):
        """Joint marginals of pose X(k) (default: the current one) and the landmarks in range of it.

        Returns ``({id: (xy, P_ll, P_xl)}, P_pose)`` in world axes (gtsam's Pose2 covariance is in the
        body frame: its blocks are rotated by :func:`slam.graph._covariance.body_to_world`), or ``({}, None)``
        when no landmark
        is in range.
        """
        current = k is None
        k = self.step if current else k
        pose = self._pose_array(self._current if current else self.isam.calculateEstimatePose2(X(k)))
        rmax = self.params.association.max_range_m * 1.1
        near = []
        for lid in self._landmarks:
            xy = self.isam.calculateEstimatePoint2(L(lid))
            if np.hypot(xy[0] - pose[0], xy[1] - pose[1]) <= rmax:
                near.append((lid, np.asarray(xy, dtype=float)))
        if not near:
            return {}, None
        keys = gtsam.KeyVector([X(k)] + [L(lid) for lid, _ in near])
        jm = self.isam.jointMarginalCovariance(keys)
        Rw = covariance.body_to_world(pose[2])
        P_pose = Rw @ jm.at(X(k), X(k)) @ Rw.T          # Pose2 covariance: body -> world axes
        table = {}
        var_b = None if self.params.graph.range_bias_sigma_m is None else self.params.graph.range_bias_sigma_m ** 2
        for lid, xy in near:
            P_ll = jm.at(L(lid), L(lid))
            if var_b is not None and lid in self._biased:
                d = xy - pose[:2]
                u = d / max(float(np.hypot(*d)), 1e-9)
                xy = xy + self.isam.calculateEstimateDouble(B(lid)) * u     # apparent point: range |l - t| + b
                P_ll = P_ll + var_b * np.outer(u, u)                        # the prior's variance, an upper bound
            table[lid] = (xy, P_ll, Rw @ jm.at(X(k), L(lid)))
        return table, P_pose

    def update(self, observations) -> list:
        """Associate one frame and add its factors; return the landmark id of each observation."""
        obs = strip_range(observations, self.params.stream.use_range)
        serials = list(range(self.serial, self.serial + len(obs)))
        self.serial += len(obs)
        out = [None] * len(obs)
        if obs:
            if self.params.association.mode == "auto":
                self._flush()
                table, P_pose = self._landmark_table()        # world axes
                if P_pose is None:
                    P_pose = np.zeros((3, 3))
            else:
                table = {lid: (None, None, None) for lid in self._landmarks}
                P_pose = np.zeros((3, 3))
            pose = self._pose_array(self._current)
            mapq = None
            if self.params.association.mode == "auto" and self.params.association.loop_closure is not None:
                mapq = self._map_landmarks
            res = self.assoc.associate(self.step, pose, P_pose, table, obs, serials, self._odo, mapq)
            if res.width_ranges:                    # paired through their width: the width's range
                obs = [res.observation(i, obs) for i in range(len(obs))]
            for i, lid in res.matches:
                o = self._add_obs_factors(self.step, lid, obs[i])                # 3. observation factor
                self._sightings.setdefault(lid, []).append((self.step, o, serials[i]))
                out[i] = lid
                self.n_obs[lid] = self.n_obs.get(lid, 0) + 1
                self.assignments[serials[i]] = lid
            for nl in res.new_landmarks:
                if nl.landmark_id in self._landmarks:
                    continue
                self._new_values.insert(L(nl.landmark_id), gtsam.Point2(*nl.xy))  # triangulated L(j)
                if self.params.graph.landmark_prior_sigma_m is not None:
                    self._new_factors.add(gtsam.PriorFactorPoint2(L(nl.landmark_id), gtsam.Point2(*nl.xy),
                                                                  self.LANDMARK_PRIOR_NOISE))
                for r in nl.rays:
                    o = self._add_obs_factors(r.step, nl.landmark_id, r.observation)
                    self._sightings.setdefault(nl.landmark_id, []).append((r.step, o, r.serial))
                    self.assignments[r.serial] = nl.landmark_id
                    if r.step == self.step:
                        out[serials.index(r.serial)] = nl.landmark_id
                self._landmarks.add(nl.landmark_id)
                self.n_obs[nl.landmark_id] = len(nl.rays)
            if res.merges:
                self._merge(res.merges, out, serials)
        if (obs and (self.params.end_of_run.reassociate_rounds > 0 or self.params.end_of_run.batch_landmark_rounds > 0)
                and self.params.association.mode == "auto"):
            self._raw[self.step] = (obs, serials)
        if self.params.association.mode == "auto" or self._since_flush >= self.params.graph.isam_every_steps:
            self._flush()
        self._batch = None
        return out

    def _map_landmarks(self):
        """{id: xy} of every landmark in the map (iSAM2's current estimate), for the loop-closure test."""
        est = self.isam.calculateEstimatePoint2
        out = {}
        for lid in self._landmarks:
            if self._new_values.exists(L(lid)):
                out[lid] = np.asarray(self._new_values.atPoint2(L(lid)), dtype=float)
            else:
                out[lid] = np.asarray(est(L(lid)), dtype=float)
        return out

    def _merge(self, merges, out, serials):
        """Apply the associator's merges: tie L(new) to L(old), and count its sightings as the old one's."""
        for new, old in merges:
            if new not in self._landmarks or old not in self._landmarks:
                continue
            self._new_factors.add(gtsam.BetweenFactorPoint2(L(old), L(new), gtsam.Point2(0.0, 0.0),
                                                            self.MERGE_NOISE))        # l_new - l_old = 0
            self._landmarks.discard(new)
            self.merged[new] = old
            for k, o, serial in self._sightings.pop(new, []):
                self._factor_lid.setdefault(serial, new)
                self._sightings.setdefault(old, []).append((k, o, serial))
                self.assignments[serial] = old
            self.n_obs[old] = self.n_obs.get(old, 0) + self.n_obs.pop(new, 0)
            for i, lid in enumerate(out):
                if lid == new:
                    out[i] = old
        self._flush()
        for _ in range(MERGE_EXTRA_UPDATES):
            self.isam.update()
        self._current = self.isam.calculateEstimatePose2(X(self.step))

    def finalize(self) -> None:
        """Flush iSAM2, then (``EndOfRunParams.final_batch``) batch Levenberg-Marquardt from its estimate."""
        self._flush()
        if not self.params.end_of_run.final_batch:
            return
        graph = self.isam.getFactorsUnsafe()
        initial = self.isam.calculateEstimate()
        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(self.params.end_of_run.lm_max_iterations)
        lm.setRelativeErrorTol(1e-8)
        lm.setAbsoluteErrorTol(1e-8)
        if self.params.graph.factorization == "QR":
            lm.setLinearSolverType("MULTIFRONTAL_QR")
        self._batch_graph = graph
        self._batch = gtsam.LevenbergMarquardtOptimizer(graph, initial, lm).optimize()
        if self.params.association.mode == "auto":
            prune(self, lm)
            if self.params.end_of_run.reassociate_rounds > 0 and not self._biased:
                global_reassociate(self, lm)
            if not self._biased:
                for _ in range(int(self.params.end_of_run.batch_landmark_rounds)):
                    created = batch_create(self, lm)
                    merged = False
                    if self.params.end_of_run.merge_min_pairs > 0:
                        state = snapshot(self)
                        split = batch_split(self, lm)
                        if split and not self._split_kept:
                            restore(self, state)        # the online closures are consistent: kept
                            split = False
                        merged = batch_merge(self, lm) or split
                    if not (created or merged):
                        break
                    if self.params.end_of_run.reassociate_rounds > 0:
                        global_reassociate(self, lm)

    def range_biases(self) -> dict:
        """{landmark id: b} the range bias of each landmark of the map that has one (``GraphParams.range_bias_sigma_m``;
        its ranged sightings are predicted as |l - t| + b), metres, at the current values (the batch optimum
        after ``finalize``). Empty without range biases."""
        vals = self.values()
        return {lid: float(vals.atDouble(B(lid))) for lid in sorted(self._biased & self._landmarks)
                if vals.exists(B(lid))}

    def refine(self, iterations: int = 5) -> None:
        """Extra iSAM2 updates without new factors (each one more relinearisation and solve)."""
        self._flush()
        for _ in range(int(iterations)):
            self.isam.update()
        self._current = self.isam.calculateEstimatePose2(X(self.step))
        self._batch = None

    def graph(self) -> gtsam.NonlinearFactorGraph:
        """All factors added so far (flushes pending ones)."""
        self._flush()
        return self.isam.getFactorsUnsafe()

    def values(self) -> gtsam.Values:
        """The current estimate as gtsam Values (batch result after ``finalize``)."""
        self._flush()
        return self._batch if self._batch is not None else self.isam.calculateEstimate()

    def current_pose(self) -> np.ndarray:
        """iSAM2's estimate of the latest pose (x, y, theta) after the last update, O(1) (flushes pending
        factors first; :meth:`estimate` costs O(N))."""
        if self._batch is not None:
            return self._pose_array(self._batch.atPose2(X(self.step)))
        self._flush()
        return self._pose_array(self._current)

    def estimate(self, pose_covariances: bool = False) -> Estimate:
        """Smoothed poses of every frame, landmarks with marginal covariances.

        Parameters
        ----------
        pose_covariances : bool
            Also compute the marginal covariance of every pose (costly on long runs). gtsam expresses a
            Pose2 covariance in the body frame; it is rotated here to world (x, y) axes.
        """
        vals = self.values()
        poses = self._poses_at(vals)
        cov = self.isam.marginalCovariance
        if self._batch is not None:
            try:
                cov = gtsam.Marginals(self._batch_graph, self._batch).marginalCovariance
            except RuntimeError:
                # the batch optimum's Hessian can be (numerically) singular where iSAM2's was not, e.g.
                # a landmark pushed far along its rays by Huber-weighted wrong sightings: fall back to
                # iSAM2's marginals, NaN where those fail too (the Python Marginals has no QR option)
                pass

        def safe(key, n):
            try:
                return np.asarray(cov(key))
            except (RuntimeError, IndexError):         # IndexError: iSAM2 lacks a batch-created landmark
                return np.full((n, n), np.nan)

        lms = {}
        for lid in sorted(self._landmarks):
            lms[lid] = (np.asarray(vals.atPoint2(L(lid)), dtype=float), safe(L(lid), 2))
        pcov = None
        if pose_covariances:
            pcov = np.empty((self.step + 1, 3, 3))
            for i in range(self.step + 1):
                Rw = covariance.body_to_world(poses[i, 2])
                pcov[i] = Rw @ safe(X(i), 3) @ Rw.T
        return Estimate(poses, lms, pcov, dict(self.n_obs))
