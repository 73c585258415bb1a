"""The per-frame associator shared by the EKF and the factor graph.

Mapped landmarks are matched to observations by chi-square gating on the innovation and global nearest
neighbour (:func:`assign_to_map`). Observations that match no landmark feed candidate tracks
(:class:`CandidateTracks`), which are promoted to landmarks once they triangulate consistently and do not
fall on a mapped landmark. In known-association mode the landmark ids come from the caller and only the
triangulation tests apply. Optionally, recent landmarks are registered as a whole against old ones to close
loops (``AssociationParams.loop_closure``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from slam._loop_closure import register_landmarks
from slam._observations import Observation
from slam.association._candidates import CandidateTracks
from slam.association._gating import assign_to_map, nearest_neighbours, width_fallback
from slam.association._model import chi2_ppf
from slam.association._params import AssociationParams, association_noise
from slam.association._triangulation import Ray
from slam.association._width import log_diameter, log_diameter_samples

__all__ = ["AssociationResult", "Associator", "NewLandmark"]


@dataclass
class NewLandmark:
    """A candidate promoted to the map: its id, triangulated position and covariance, and its sightings."""

    landmark_id: int
    xy: np.ndarray
    cov: np.ndarray
    rays: list


@dataclass
class AssociationResult:
    """Outcome of one frame.

    matches : list of (observation index, landmark id) for mapped landmarks.
    new_landmarks : candidates promoted this frame (the current sightings among their rays).
    pending : observation indices held in candidate tracks.
    merges : list of (recent landmark id, old landmark id) accepted by the loop-closure registration
        (``AssociationParams.loop_closure``): the two are one tree; the recent id is not used again.
    width_ranges : dict
        Observation index (among ``matches``) -> (range, sigma) of the observations paired through their
        width (``gates.width_ratio``): the back end uses that range in place of theirs.
    """

    matches: list = field(default_factory=list)
    new_landmarks: list = field(default_factory=list)
    pending: list = field(default_factory=list)
    merges: list = field(default_factory=list)
    width_ranges: dict = field(default_factory=dict)

    def observation(self, i: int, observations) -> Observation:
        """``observations[i]`` as the back end is to use it: with its width's range where ``i`` is in
        ``width_ranges``."""
        o = observations[i]
        if i not in self.width_ranges or not o.has_range:
            return o
        r, s = self.width_ranges[i]
        return replace(o, range=r, sigma_range=s)


class Associator:
    """Stateful data association: gating + GNN against the map, candidate tracks for the rest.

    Parameters
    ----------
    params : AssociationParams
    landmark_ids : iterable of int, optional
        Known-association mode: the ids the caller may use; any other id raises ValueError.
    depth_from_widths : bool
        The back end takes a new bearing-only landmark's depth from its sightings' widths (a diameter in its
        state): candidate tracks whose sightings all carry an ``angular_width`` are promoted without the
        parallax and sigma tests (:meth:`CandidateTracks.ready`, Notes 6).

    Attributes
    ----------
    rejected_candidates : int
        Candidates not promoted because their point fell on a mapped landmark.
    ambiguous_observations : int
        Observations set aside as ambiguous (``gates.reject_ambiguous``).
    merged : dict
        Recent landmark id -> old landmark id, the loop-closure merges accepted so far.
    registrations : int
        Loop-closure tests run; ``last_registration`` the last :class:`slam.Registration` computed.
    """

    def __init__(self, params: AssociationParams = AssociationParams(), landmark_ids=None,
                 depth_from_widths: bool = False):
        if not isinstance(params, AssociationParams):
            raise TypeError(f"params: expected AssociationParams, got {type(params).__name__}")
        if not isinstance(depth_from_widths, bool):
            raise TypeError(f"depth_from_widths: expected a bool, got {depth_from_widths!r}")
        self.params = params
        self.allowed_ids = None if landmark_ids is None else frozenset(int(i) for i in landmark_ids)
        self.tracks = CandidateTracks(params, depth_from_widths)
        self._next_landmark_id = 0
        self.rejected_candidates = 0
        self.ambiguous_observations = 0
        self._last_seen: dict[int, int] = {}       # landmark id -> last step it was associated at
        self._original: dict[int, tuple] = {}      # id(gate observation) -> (gate observation, observation)
        self._promoted: dict[int, int] = {}        # landmark id -> step it entered the map (loop closure)
        self._first_seen: dict[int, int] = {}      # landmark id -> step of its first sighting
        self._local_cov: dict[int, np.ndarray] = {}   # landmark id -> covariance at promotion (local)
        self._diameters: dict[int, list] = {}     # landmark id -> diameters alpha r of its sightings, metres
        self._log_d: dict[int, list] = {}         # landmark id -> ln D of its bearing-only sightings (widths)
        self.merged: dict[int, int] = {}
        self.registrations = 0
        self.last_registration = None
        self._pose = self._opose = None

    @property
    def drift(self):
        """The :class:`DriftModel` of the candidate tracks."""
        return self.tracks.drift

    @property
    def n_candidates(self) -> int:
        """Number of live candidate tracks."""
        return len(self.tracks)

    def motion(self, odo_pose, Q_u):
        """Record one odometry step (dead-reckoned pose after it, its 3x3 covariance): ranged candidate tracks
        then weigh their sightings with the drift of dead reckoning between them (:class:`DriftModel`).
        Back ends call this from ``predict``; without it the fixed ``candidates.heading_sigma_rad_per_m`` and
        ``candidates.relative_pose_sigma_m`` stand in."""
        self.tracks.drift.add(odo_pose, Q_u)

    def _gate_obs(self, o: Observation) -> Observation:
        """The observation with the association sigmas (:func:`association_noise`), remembered so that a
        promoted landmark's rays carry the caller's observation (:meth:`_factor_rays`)."""
        g = association_noise(o, self.params)
        if g is not o:
            self._original[id(g)] = (g, o)
        return g

    def _factor_rays(self, rays):
        """Rays with the observations the caller gave (factor noise), not the association ones."""
        out = []
        for r in rays:
            got = self._original.pop(id(r.observation), None)
            out.append(r if got is None else Ray(r.step, r.pose, got[1], r.serial))
        return out

    # ---------------------------------------------------------------- checks
    def check_known(self, observations, mapped_ids):
        """Known mode: every observation needs a landmark id, and an allowed one."""
        for i, o in enumerate(observations):
            if o.landmark_id is None:
                raise ValueError(f"observations[{i}].landmark_id: known-association mode needs a landmark id "
                                 f"on every observation, got None; use association='auto' for anonymous ones")
            if o.landmark_id < 0:
                raise ValueError(f"observations[{i}].landmark_id: expected an id >= 0, got {o.landmark_id}")
            if self.allowed_ids is not None and o.landmark_id not in self.allowed_ids:
                raise ValueError(f"observations[{i}].landmark_id: unknown landmark id {o.landmark_id}; "
                                 f"the back end was given {len(self.allowed_ids)} ids (landmark_ids=...)")
        ids = [o.landmark_id for o in observations]
        if len(set(ids)) != len(ids):
            raise ValueError(f"observations: the same landmark id appears twice in one frame: {sorted(ids)}")

    # ---------------------------------------------------------------- main entry
    def associate(self, step, pose, P_pose, landmarks, observations, serials=None,
                  odo_pose=None, map_landmarks=None, diameters=None) -> AssociationResult:
        """Associate one frame of observations.

        Parameters
        ----------
        step : int
            Index of the current pose.
        pose : ndarray, shape (3,)
            Current pose estimate.
        P_pose : ndarray, shape (3, 3)
            Its covariance.
        landmarks : dict
            Mapped landmarks: ``{id: (xy (2,), P_ll (2, 2), P_xl (3, 2) or None)}``, P_xl the pose-landmark
            cross-covariance (None when the back end does not have it; it is then taken as zero).
        observations : list of Observation
        serials : list of int, optional
            The back end's running number of each observation, kept in the candidate rays so that the
            back end can tell which earlier sightings a new landmark was built from.
        odo_pose : ndarray, shape (3,), optional
            The dead-reckoned (odometry-only) pose of this step. Candidate tracks live in this frame, where
            consecutive poses are consistent, unlike filter estimates that jump at updates; a promoted
            landmark is moved to the map frame through the current pose. Defaults to ``pose``.
        map_landmarks : callable, optional
            ``map_landmarks()`` -> ``{id: xy (2,)}`` of every mapped landmark (not only those in range), for
            the loop-closure registration (``loop_closure``); called only when the test runs.
        diameters : dict, optional
            The back end's own ln D of its landmarks for the log-width rows of the gates
            (``gates.width_sigma_log``): ``{id: (ln D, variance, cross)}``, cross (5,) the covariance of ln D
            with (pose x, y, theta, l_x, l_y). None: the associator's estimates from the landmarks' sightings
            (:meth:`log_diameters`).

        Returns
        -------
        AssociationResult
        """
        p = self.params
        if map_landmarks is not None and not callable(map_landmarks):
            raise TypeError(f"map_landmarks: expected None or a callable () -> {{id: xy}}, got "
                            f"{type(map_landmarks).__name__}")
        P_pose_in = np.asarray(P_pose, dtype=float)
        pose = np.asarray(pose, dtype=float)
        result = AssociationResult()
        if self._original:      # keep only the gate observations candidate tracks still hold
            live = {id(r.observation) for c in self.tracks.tracks.values() for r in c.rays}
            self._original = {k: v for k, v in self._original.items() if k in live}
        observations = [self._gate_obs(o) for o in observations]   # association noise (gates.sigma_*)
        if serials is None:
            serials = [-1 - i for i in range(len(observations))]      # unique within the frame
        opose = pose.copy() if odo_pose is None else np.asarray(odo_pose, dtype=float).copy()
        self._pose, self._opose = pose, opose
        ids = list(landmarks.keys()) if isinstance(landmarks, dict) else []
        if p.mode == "known":
            self.check_known(observations, ids)
            unmatched = []
            for i, o in enumerate(observations):
                if o.landmark_id in landmarks:
                    result.matches.append((i, o.landmark_id))
                else:
                    unmatched.append(i)
            for i in unmatched:
                self.tracks.add_known(step, opose, observations[i], serials[i])
                result.pending.append(i)
            self._promote(step, result, landmarks, known=True)
            self.tracks.expire(step)
            return result
        # ---------------- auto: gate + GNN against mapped landmarks
        matches, unmatched, n_aside = assign_to_map(p, pose, P_pose, landmarks, ids, observations,
                                                    self.log_diameters() if diameters is None else diameters)
        if p.gates.width_sigma_log is not None:
            for i, lid in matches:
                self._add_log_diameter(lid, landmarks[lid][0], Ray(step, pose, observations[i], -1))
        if p.gates.width_ratio is not None and p.use_range:
            for i, lid in matches:
                self._add_diameter(lid, observations[i])
            # a range too long for the width it is seen under: the landmark seen again, its base up the trunk
            got = width_fallback(p, pose, P_pose, landmarks, observations, unmatched, matches, self.diameters())
            gone = {i for i, _, _, _ in got}
            unmatched = [i for i in unmatched if i not in gone]
            matches = matches + [(i, lid) for i, lid, _, _ in got]
            result.width_ranges = {i: (r, s) for i, _, r, s in got}
        result.matches.extend(matches)
        self.ambiguous_observations += n_aside
        for i, lid in result.matches:
            self._last_seen[lid] = step
        # ---------------- auto: remaining observations against candidate tracks
        self.tracks.extend(step, opose, observations, serials, unmatched, result.pending)
        self._promote(step, result, landmarks, known=False)
        self.tracks.expire(step)
        lc = p.loop_closure
        if lc is not None and map_landmarks is not None and (result.new_landmarks or step % lc.every_steps == 0):
            result.merges = self._register(step, P_pose_in, map_landmarks)
        return result

    def _add_diameter(self, lid, o: Observation):
        """Record the diameter alpha r that ranged sighting ``o`` with an angular width gives landmark ``lid``."""
        if o.has_range and o.angular_width is not None:
            self._diameters.setdefault(lid, []).append(o.angular_width * o.range)

    def _add_log_diameter(self, lid, xy, *rays):
        """Record ln D = ln alpha + ln |xy - t| of bearing-only sightings ``rays`` of landmark ``lid`` at ``xy``
        (``gates.width_sigma_log``)."""
        rays = [r for r in rays if not (self.params.use_range and r.observation.has_range)]
        got = log_diameter_samples(xy, rays)
        if got.size:
            self._log_d.setdefault(lid, []).extend(got.tolist())

    def log_diameters(self) -> dict:
        """Landmark id -> (ln D, variance) from its bearing-only sightings with a width
        (:func:`slam.association._width.log_diameter`); empty without ``gates.width_sigma_log``."""
        s = self.params.gates.width_sigma_log
        if s is None:
            return {}
        return {lid: log_diameter(v, s) for lid, v in self._log_d.items() if v}

    def diameters(self) -> dict:
        """Landmark id -> its diameter, metres: the median of the diameters alpha r of its sightings paired
        through the ranged gate or at promotion (``gates.width_ratio``), for the landmarks with at least
        ``gates.width_min_sightings`` of them. The median ignores the detections wider than their trunk and
        the bases found up it."""
        n = self.params.gates.width_min_sightings
        return {lid: float(np.median(d)) for lid, d in self._diameters.items() if len(d) >= n}

    def gnn(self, pose, P_pose, landmarks, observations, probability=None, online_gate: bool = False,
            diameters=None):
        """Gating and global nearest neighbour of one frame, without side effects
        (:func:`slam.association.nearest_neighbours` with this associator's parameters and, with
        ``gates.width_sigma_log``, the landmarks' ``diameters`` {id: (ln D, variance)}, by default its own
        :meth:`log_diameters`)."""
        return nearest_neighbours(self.params, pose, P_pose, landmarks, observations, probability, online_gate,
                                  self.log_diameters() if diameters is None else diameters)

    # ---------------------------------------------------------------- promotion
    def _to_map(self, xy, cov):
        """Odometry frame -> map frame through the current pose: l = T_map T_odo^-1 p."""
        po, pm = self._opose, self._pose
        co, so = math.cos(po[2]), math.sin(po[2])
        d = xy - po[:2]
        m = np.array([co * d[0] + so * d[1], -so * d[0] + co * d[1]])     # robot frame
        a = pm[2] - po[2]
        Rm = np.array([[math.cos(pm[2]), -math.sin(pm[2])], [math.sin(pm[2]), math.cos(pm[2])]])
        Ra = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        return pm[:2] + Rm @ m, Ra @ cov @ Ra.T

    def _promote(self, step, result, landmarks, known: bool):
        """Promote the tracks seen this frame that are ready (:meth:`CandidateTracks.ready`).

        Notes
        -----
        The point is moved to the map frame (:meth:`_to_map`), its covariance widened by
        ``candidates.relative_pose_sigma_m``^2 I when its sightings span several steps without the drift
        model. In auto mode a point inside the ``candidates.new_landmark_gate_probability`` gate (2 dof,
        covariance C + P_ll) of a mapped landmark within 10 m is that landmark seen again: the track is dropped
        (``rejected_candidates``).
        """
        p = self.params
        gate2 = chi2_ppf(p.candidates.new_landmark_gate_probability, 2)
        tracks = self.tracks
        for key in list(tracks.tracks):
            c = tracks.tracks[key]
            if c.last_step != step:
                continue
            ready = tracks.ready(c)
            if ready is None:
                continue
            xy, cov = ready
            xy_odo = xy
            if len({r.step for r in c.rays}) > 1 and not tracks.drift_for(c.rays):
                cov = cov + (p.candidates.relative_pose_sigma_m ** 2) * np.eye(2)   # poses of old sightings drifted
            xy, cov = self._to_map(xy, cov)
            if not known:
                # a point on top of a mapped landmark is that landmark seen again, not a new one
                clash = False
                for lid, (lxy, P_ll, _) in landmarks.items():
                    d = xy - np.asarray(lxy)
                    if float(d @ d) > 100.0:
                        continue
                    if float(d @ np.linalg.solve(cov + P_ll, d)) < gate2:
                        clash = True
                        break
                if clash:
                    del tracks.tracks[key]
                    self.rejected_candidates += 1
                    continue
                lid = self._next_landmark_id
                self._next_landmark_id += 1
            else:
                lid = c.key
            if not known and p.gates.width_ratio is not None:
                for r in c.rays:
                    self._add_diameter(lid, r.observation)
            if not known and p.gates.width_sigma_log is not None:
                self._add_log_diameter(lid, xy_odo, *c.rays)      # rays and point in the odometry frame
            result.new_landmarks.append(NewLandmark(lid, xy, cov, self._factor_rays(c.rays)))
            self._last_seen[lid] = step
            if not known:
                self._promoted[lid] = step
                self._first_seen[lid] = min(r.step for r in c.rays)
                self._local_cov[lid] = np.asarray(cov, dtype=float)
            del tracks.tracks[key]

    # ---------------------------------------------------------------- loop closure
    def _register(self, step, P_pose, map_landmarks):
        """Loop closure by registration of the recent landmarks against the old ones (``loop_closure``).

        Notes
        -----
        1. A: landmarks promoted within ``window_steps``; B: landmarks not associated for more than
           ``old_steps``; a pair (A_i, B_j) only when B_j was last associated before A_i's first sighting
           (a tree cannot be two landmarks seen at the same time). Positions from the back end (``map_landmarks``),
           covariances those of the promotion (the triangulation relative to the pose then: local).
        2. :func:`slam._loop_closure.register_landmarks` with search radius ``search_radius_m`` +
           ``search_pose_sigmas`` x sqrt(largest eigenvalue of the pose's x-y covariance).
        3. Accepted pairs become merges: the recent id is an alias of the old one, which counts as seen now.
        """
        lc = self.params.loop_closure
        A = [lid for lid, s in self._promoted.items() if step - s <= lc.window_steps and lid not in self.merged]
        if len(A) < lc.min_pairs:
            return []
        first = max(self._first_seen[lid] for lid in A)
        Aset = set(A)
        B = [lid for lid, s in self._last_seen.items()
             if lid not in Aset and lid not in self.merged and step - s > lc.old_steps and s < first]
        if len(B) < lc.min_pairs:
            return []
        xy = map_landmarks()
        A = [lid for lid in A if lid in xy]
        B = [lid for lid in B if lid in xy]
        if len(A) < lc.min_pairs or len(B) < lc.min_pairs:
            return []
        radius = lc.search_radius_m
        if lc.search_pose_sigmas > 0:
            radius += lc.search_pose_sigmas * math.sqrt(max(float(np.max(np.linalg.eigvalsh(P_pose[:2, :2]))), 0.0))
        cov = lambda ids: np.array([self._local_cov.get(lid, np.zeros((2, 2))) for lid in ids])
        allowed = (np.array([self._first_seen[lid] for lid in A])[:, None]
                   > np.array([self._last_seen[lid] for lid in B])[None, :])    # never seen at the same time
        reg = register_landmarks(np.array([xy[lid] for lid in A]), cov(A), np.array([xy[lid] for lid in B]),
                                 cov(B), lc, search_radius_m=radius, allowed=allowed)
        self.registrations += 1
        self.last_registration = reg
        if not reg.accepted:
            return []
        merges = [(A[i], B[j]) for i, j in reg.pairs]
        for new, old in merges:
            self.merged[new] = old
            self._last_seen[old] = step
            self._last_seen.pop(new, None)
            self._promoted.pop(new, None)
        return merges
