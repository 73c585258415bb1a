"""EKF-SLAM back end: association, updates and landmark initialisation around :class:`slam.ekf.SlamEKF`."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.stats import chi2

from slam.association import Associator, association_noise
from slam._params import SlamParams
from slam._types import Estimate, check_odometry, compose, landmarks_to_prune, strip_range
from slam.ekf._diameter import triangulate_widths
from slam.ekf._filter import SlamEKF

__all__ = ["EkfSlam"]


class EkfSlam:
    """EKF-SLAM back end (``make_backend("ekf", ...)``).

    Parameters
    ----------
    params : SlamParams
    landmark_ids : iterable of int, optional
        Known association: allowed landmark ids.

    Notes
    -----
    Per frame:

    0. In a range-bearing stream (``StreamParams.use_range``) a sighting without a range is dropped before
       association: its base point is at or above the horizon, or beyond the sensor's range, which a
       trunk's foot on flat ground within range is not; a detector's false alarms on canopy outlines
       against the sky are exactly that. Their bearings fall near the bearings of the trees below them,
       and a filter that updates with them (or builds bearing-only landmarks from them) keeps the error
       for good.
    1. ``predict`` applies :meth:`SlamEKF.predict_odometry`.
    2. ``update`` associates the observations (:class:`slam.Associator`, gating with the joint
       pose-landmark covariance of the filter) and applies one sequential update per matched
       observation.
       When the landmark's position relative to the robot is uncertain compared with its range,
       sigma_rel > f r (f = ``EkfParams.max_relative_sigma_fraction``, sigma_rel from
       :meth:`SlamEKF.relative_sigma`), the first-order update about the estimate is overconfident (the
       bearing's Jacobian varies as 1/r and turns with the point), so the R of a bearing-only sighting
       is inflated to R (sigma_rel / (f r))^8: such a sighting barely counts, yet the landmark is not
       frozen as it would be if the sighting were dropped. A sighting with a range pins the relative
       position itself and is not inflated.
       The R of a matched sighting is the observation's stated noise, or with
       ``EkfParams.update_noise="association"`` the association noise
       (:func:`slam.association.association_noise`: ``AssociationParams.gates.sigma_*`` where set), the
       noise the gate and the triangulation of a new landmark assume: for data whose stated sigmas are
       loose, the filter otherwise takes a fraction of the bearings' information, its pose sigma grows,
       and single sightings then match trees metres away.
    3. It initialises the landmarks promoted from candidate tracks. With a clone window > 0
       (``EkfParams.clone_window_steps``) the pose of every frame with a sighting held in a candidate
       track has been cloned into the state, and a promoted landmark is initialised from all its sightings
       whose poses are still there
       (:meth:`SlamEKF.add_landmark_from_sightings`: every sighting used once, correlations right). When
       fewer than two of its viewpoints are in the state, or with the window 0, it is inserted with the
       triangulation's covariance relative to the current pose (:meth:`SlamEKF.add_landmark`, the earlier
       sightings then being discarded).
       The initialisation from clones is first put to a chi-square test at
       ``EkfParams.init_gate_probability`` (:meth:`SlamEKF.add_landmark_from_sightings`, Notes 7): a
       landmark whose null-space residual is inconsistent with the filter is not inserted
       (``refused_inits``); with known association its sightings are kept and added to those of the next
       promotion of the same id.
    4. Clones older than the window are marginalised out (dropped from x and P).
    5. With ``EkfParams.diameter`` on a bearing-only stream (and a log-width sigma, its own or
       ``GateParams.width_sigma_log``), a landmark promoted from sightings with an ``angular_width`` alpha
       carries ln D: inserted relative to the pose, (l, ln D) is the joint solution of the sightings' bearings,
       their log-widths ln alpha_i = ln D - ln |l - t_i| and the diameter prior (:func:`slam.ekf._diameter.
       triangulate_widths`, the viewpoints held fixed relative to the current pose, started from the track's
       triangulated point and from the point at D / alpha along the last ray, its covariance widened by
       ``candidates.relative_pose_sigma_m`` as the track's): at low parallax the bearings' own depth minimum
       may lie metres short with a covariance computed there, so the triangulated point is not taken as a
       Gaussian prior. Initialised from clones, ln D gets the
       prior and then one log-width update from each sighting's pose in the state. Each later matched
       sighting with a width is one more update by its log-width row after its bearing
       (:meth:`SlamEKF.update_width`, R from ``DiameterParams.variance``), so depth and diameter are refined
       together and their covariance keeps what the earlier pairings implied; the association's log-width
       gate uses this ln D with its covariance with the pose and the point. The depth being the widths' as
       well, candidate tracks whose sightings all have widths are promoted without waiting for parallax
       (:class:`slam.Associator`, ``depth_from_widths``).

    The trajectory is the filtered pose of each frame.
    """

    def __init__(self, params: SlamParams, landmark_ids=None):
        self.params = params
        P0 = np.diag(np.square(np.asarray(params.stream.prior_sigmas, dtype=float)))
        known = params.association.mode == "known"
        self.linearisation = params.ekf.linearisation
        self.kf = SlamEKF(np.asarray(params.stream.initial_pose, dtype=float), P0, self.linearisation)
        ap = params.association
        if ap.candidates.max_init_sigma_m > params.ekf.max_init_sigma_m:
            ap = replace(ap, candidates=replace(ap.candidates, max_init_sigma_m=params.ekf.max_init_sigma_m))
        dp = params.ekf.diameter                                  # Notes, 5: ln D in the state
        sw = None if dp is None else (ap.gates.width_sigma_log if dp.sigma_log is None else dp.sigma_log)
        self._diam = dp if (sw is not None and not params.stream.use_range) else None
        self._diam_R = None if self._diam is None else dp.variance(sw)
        self.assoc = Associator(ap, landmark_ids, depth_from_widths=self._diam is not None)
        self.step = 0
        self._poses = [self.kf.x[:3, 0].copy()]
        self._pose_covs = [self.kf.P[:3, :3].copy()]
        self.n_obs: dict[int, int] = {}
        self.serial = 0
        self._odo = np.asarray(params.stream.initial_pose, dtype=float).copy()   # dead-reckoned pose
        self.assignments: dict[int, int] = {}          # observation serial -> landmark id
        self._sightings: dict[int, list] = {}          # landmark id -> [(step, Observation, serial)]
        self.pruned: list[int] = []                     # landmarks dropped by finalize()
        self.init_nis: list[float] = []                 # NIS of each initialisation from clones
        self.refused_inits = 0                          # initialisations that failed the chi-square test
        self._deferred: dict[int, list] = {}            # known ids: rays of a refused initialisation
        self.downweighted_updates = 0                   # matched sightings with R inflated (Notes, 2)
        self.dropped_rangeless = 0                      # rangeless sightings dropped (Notes, 0)
        W = params.ekf.clone_window_steps
        self._clone_window = int(W) if W is not None else (60 if known else 0)
        f = params.ekf.max_relative_sigma_fraction
        self._max_rel_fraction = float(f) if f is not None else (0.1 if known else math.inf)
        gi = params.ekf.init_gate_probability                     # Notes, 3; 1: no test
        self._init_gate = None if gi >= 1 else float(gi)
        self._assoc_noise = params.ekf.update_noise == "association"   # Notes, 2: R of the updates
        self._pose_assoc = self.kf.x[:3, 0].copy()               # the pose the association used this frame

    def predict(self, odometry, covariance=None) -> None:
        """Odometry prediction; see :meth:`SlamEKF.predict_odometry`."""
        u, Q_u = check_odometry(odometry, covariance)
        if Q_u is None:
            Q_u = self.params.odometry.covariance(u)
        self._odo = compose(self._odo, u)
        self.kf.predict_odometry(u, Q_u)
        self.step += 1
        self._poses.append(self.kf.x[:3, 0].copy())
        self._pose_covs.append(self.kf.P[:3, :3].copy())

    def _landmark_table(self):
        """{id: (xy, P_ll, P_xl)} of the mapped landmarks, for the associator."""
        kf = self.kf
        return {lid: (kf.x[c:c + 2, 0], kf.P[c:c + 2, c:c + 2], kf.P[:3, c:c + 2]) for lid, c in kf.index.items()}

    def _diameter_table(self):
        """{id: (ln D, variance, cross)} of the landmarks with ln D in the state, cross (5,) its covariance
        with (pose, l), for the association's log-width gates; the others as the associator estimates them."""
        kf = self.kf
        out = dict(self.assoc.log_diameters())
        for lid, cd in kf.diameter.items():
            c = kf.index[lid]
            out[lid] = (float(kf.x[cd, 0]), float(kf.P[cd, cd]), kf.P[cd, [0, 1, 2, c, c + 1]].copy())
        return out

    def _viewpoints(self, rays):
        """The positions of rays (odometry frame) in the map frame of this frame's association (the
        associator's odometry -> map transform through the pose it was given)."""
        po, pm = self._odo, self._pose_assoc
        a = pm[2] - po[2]
        Ra = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        return np.array([pm[:2] + Ra @ (np.asarray(r.pose[:2], dtype=float) - po[:2]) for r in rays]).reshape(-1, 2)

    def _add_relative(self, nl, rays):
        """Insert a promoted landmark relative to the current pose (Notes, 3), with ln D (Notes, 5) when the
        diameter is a state and its sightings have widths."""
        kf = self.kf
        if self._diam is None or all(r.observation.angular_width is None for r in rays):
            kf.add_landmark(nl.landmark_id, nl.xy, nl.cov)
            return
        dp, cp = self._diam, self.params.association.candidates
        t = self._viewpoints(rays)
        a = self._pose_assoc[2] - self._odo[2]                       # odometry -> map rotation
        phi = np.array([r.pose[2] + r.observation.bearing + a for r in rays])
        sig = np.hypot([r.observation.sigma_bearing for r in rays],
                       cp.heading_sigma_rad_per_m * np.hypot(*(t - t[-1]).T))   # as the track's triangulation
        la = np.array([math.nan if r.observation.angular_width is None else math.log(r.observation.angular_width)
                       for r in rays])
        depth = math.exp(dp.prior_log - float(np.nanmean(la)))      # D / alpha at the prior's D
        start = t[-1] + depth * np.array([math.cos(phi[-1]), math.sin(phi[-1])])
        s, P = triangulate_widths(t, phi, sig, la, dp.prior_log, dp.prior_sigma_log ** 2, self._diam_R,
                                  [np.asarray(nl.xy, dtype=float), start])
        if s is None:                                                # no solution in front: the point, the prior
            s = np.r_[nl.xy, dp.prior_log]
            P = np.zeros((3, 3))
            P[:2, :2], P[2, 2] = nl.cov, dp.prior_sigma_log ** 2
        elif len({r.step for r in rays}) > 1:
            P[:2, :2] += cp.relative_pose_sigma_m ** 2 * np.eye(2)  # the local drift, as at the track's promotion
        kf.add_landmark(nl.landmark_id, s, P)

    def _add_widths(self, lid, sightings):
        """Give a landmark initialised from its sightings ln D: the prior, then one log-width update per
        sighting with a width from its pose in the state (Notes, 5)."""
        wide = [(c, o) for c, o in sightings if o.angular_width is not None] if self._diam is not None else []
        if not wide:
            return
        kf = self.kf
        kf.add_diameter(lid, self._diam.prior_log, self._diam.prior_sigma_log ** 2)
        for c, o in wide:
            kf.update_width(c, lid, o.angular_width, self._diam_R)

    def _insert(self, nl) -> list | None:
        """Initialise a promoted landmark from its sightings with poses in the state, else relative.

        Returns the rays it was initialised from (with known association, those of an earlier promotion
        of the same id that failed the initialisation's chi-square test come first), or None when it
        failed the test (Notes, 3) and was not inserted."""
        kf = self.kf
        rays = list(nl.rays)
        if nl.landmark_id in self._deferred:                        # known ids: the refused sightings
            serials = {r.serial for r in rays}
            rays = [r for r in self._deferred.pop(nl.landmark_id) if r.serial not in serials] + rays
        sightings = []
        for r in rays:
            if r.step == self.step:
                sightings.append((0, r.observation))              # seen from the current pose
            elif r.step in kf.clones and r.step >= self.step - self._clone_window:
                sightings.append((kf.clones[r.step], r.observation))
        if self._clone_window > 0 and len({c for c, _ in sightings}) >= 2:
            m = sum(2 if o.has_range else 1 for _, o in sightings)  # measurement rows
            gate = None if self._init_gate is None or m <= 2 else float(chi2.ppf(self._init_gate, m - 2))
            nis = kf.add_landmark_from_sightings(nl.landmark_id, sightings, self.params.ekf.init_iterations,
                                                 nis_gate=gate)
            if nis is not None and gate is not None and nis > gate:
                self.refused_inits += 1                           # chi-square test failed: not inserted
                if self.params.association.mode == "known":
                    self._deferred[nl.landmark_id] = rays         # tried again at its next promotion
                return None
            if nis is not None:
                self.init_nis.append(nis)
                self._add_widths(nl.landmark_id, sightings)
                return rays
        self._add_relative(nl, rays)
        return rays

    def update(self, observations) -> list:
        """Associate and apply one frame of observations; return the landmark id of each (None: pending
        or not used)."""
        obs_all = strip_range(observations, self.params.stream.use_range)
        serials_all = list(range(self.serial, self.serial + len(obs_all)))
        self.serial += len(obs_all)
        keep = list(range(len(obs_all)))
        if self.params.stream.use_range:
            keep = [i for i in keep if obs_all[i].has_range]          # Notes, 0
            self.dropped_rangeless += len(obs_all) - len(keep)
        obs = [obs_all[i] for i in keep]
        serials = [serials_all[i] for i in keep]
        out = [None] * len(obs)
        if obs:
            kf = self.kf
            self._pose_assoc = kf.x[:3, 0].copy()
            res = self.assoc.associate(self.step, kf.x[:3, 0].copy(), kf.P[:3, :3].copy(),
                                       self._landmark_table(), obs, serials, self._odo,
                                       diameters=self._diameter_table() if self._diam is not None else None)
            for i, lid in res.matches:
                o = res.observation(i, obs)
                c = kf.index[lid]
                cols = np.array([0, 1, 2, c, c + 1])
                with_range = o.has_range
                H = kf.observation_jacobian(cols, with_range)       # dh/d[x_r, l]
                no = association_noise(o, self.params.association) if self._assoc_noise else o   # Notes, 2
                if with_range:
                    z = np.array([o.bearing, o.range])
                    R = np.diag([no.sigma_bearing ** 2, no.sigma_range ** 2])
                else:
                    z = np.array([o.bearing])
                    R = np.array([[no.sigma_bearing ** 2]])
                r_lm = max(math.hypot(*(kf.x[c:c + 2, 0] - kf.x[:2, 0])), 1e-9)
                ratio = kf.relative_sigma(lid) / (self._max_rel_fraction * r_lm)   # sigma_rel / (f r)
                if ratio > 1.0 and not with_range:
                    R = R * ratio ** 8                 # R' = R (sigma_rel / (f r))^8: see Notes, 2
                    self.downweighted_updates += 1
                y, S = kf.innovation(z, R, H, cols)
                kf.z = z.copy()
                kf.update_residual(y, R, H, cols)
                if lid in kf.diameter and o.angular_width is not None and not with_range:   # Notes, 5
                    R_w = self._diam_R * max(ratio, 1.0) ** 8      # inflated as the bearing's R (Notes, 2)
                    kf.update_width(0, lid, o.angular_width, R_w)
                out[i] = lid
                self.n_obs[lid] = self.n_obs.get(lid, 0) + 1
                self.assignments[serials[i]] = lid
                self._sightings.setdefault(lid, []).append((self.step, o, serials[i]))
            used_now = set()
            refused_now = False
            for nl in res.new_landmarks:
                if nl.landmark_id in kf.index:
                    continue
                rays = self._insert(nl)
                if rays is None:                                    # refused (Notes, 3)
                    refused_now |= any(r.step == self.step for r in nl.rays)   # its clone is needed
                    continue
                self.n_obs[nl.landmark_id] = len(rays)
                for r in rays:
                    self.assignments[r.serial] = nl.landmark_id
                    self._sightings.setdefault(nl.landmark_id, []).append((r.step, r.observation, r.serial))
                    if r.step == self.step:
                        out[serials.index(r.serial)] = nl.landmark_id
                        used_now.add(serials.index(r.serial))
            if self._clone_window > 0 and (refused_now or any(i not in used_now for i in res.pending)):
                kf.add_clone(self.step)                     # sightings held in candidate tracks
        old = [st for st in self.kf.clones if st < self.step - self._clone_window]
        if old:
            self.kf.remove_clones(old)                      # marginalised: dropped from x and P
        self._poses[-1] = self.kf.x[:3, 0].copy()
        self._pose_covs[-1] = self.kf.P[:3, :3].copy()
        out_all = [None] * len(obs_all)
        for j, i in enumerate(keep):
            out_all[i] = out[j]
        return out_all

    def _delete(self, lid):
        """Marginalise a landmark out of the state and forget its sightings (they no longer count)."""
        self.kf.remove_landmark(lid)
        self.n_obs.pop(lid, None)
        for _, _, serial in self._sightings.pop(lid, []):
            self.assignments.pop(serial, None)

    def diameters(self) -> dict:
        """Landmark id -> (diameter D m, sigma of ln D) of the landmarks with ln D in the state."""
        kf = self.kf
        return {lid: (math.exp(float(kf.x[c, 0])), math.sqrt(max(float(kf.P[c, c]), 0.0)))
                for lid, c in kf.diameter.items()}

    def current_pose(self) -> np.ndarray:
        """The filtered pose of the latest frame (x, y, theta), O(1)."""
        return self.kf.x[:3, 0].copy()

    def estimate(self, pose_covariances: bool = True) -> Estimate:
        """Filtered poses of every frame, current landmark means and marginal covariances."""
        kf = self.kf
        lms = {lid: (kf.x[c:c + 2, 0].copy(), kf.P[c:c + 2, c:c + 2].copy()) for lid, c in kf.index.items()}
        return Estimate(np.array(self._poses), lms, np.array(self._pose_covs), dict(self.n_obs))

    def finalize(self) -> None:
        """Auto association: drop the landmarks with too few sightings or seen from one place only
        (:func:`slam._types.landmarks_to_prune` without the residual test: a filter's past poses are
        not smoothed); the trajectory is left as filtered."""
        if self.params.association.mode != "auto":
            return
        kf = self.kf
        lms = {lid: kf.x[c:c + 2, 0] for lid, c in kf.index.items()}
        sightings = {lid: [(k, o) for k, o, _ in s] for lid, s in self._sightings.items()}
        poses = self.estimate().poses
        for lid in landmarks_to_prune(self.params, poses, lms, sightings, check_residuals=False):
            self._delete(lid)
