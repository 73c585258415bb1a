"""Candidate tracks: tentative landmarks built from the observations no mapped landmark took.

A candidate holds its sightings (rays) in the odometry frame, where consecutive poses are consistent, and
its triangulated point. It becomes a landmark only once it has been seen often enough from viewpoints with
enough parallax to triangulate it consistently (:meth:`CandidateTracks.ready`), so that detections that do
not repeat never enter the map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from slam._observations import Observation
from slam.association._gating import BIG
from slam.association._model import chi2_ppf, predict_observation, residual, wrap_angle, z_and_R
from slam.association._params import AssociationParams
from slam.association._triangulation import DriftModel, Ray, triangulate
from slam.association._width import log_diameter, log_diameter_samples, width_row

__all__ = ["Candidate", "CandidateTracks"]


@dataclass
class Candidate:
    """One candidate track: its key, sightings, the step of its last sighting and its triangulated point
    (odometry frame) with covariance, None while it has none."""

    key: int
    rays: list
    last_step: int
    xy: np.ndarray | None = None
    cov: np.ndarray | None = None


class CandidateTracks:
    """The live candidate tracks of an associator.

    Parameters
    ----------
    params : AssociationParams
    depth_from_widths : bool
        Bearing-only tracks whose sightings all carry a width are promoted without the parallax and sigma
        tests (:meth:`ready`, Notes 6).
    """

    def __init__(self, params: AssociationParams, depth_from_widths: bool = False):
        self.params = params
        self.depth_from_widths = depth_from_widths
        self.cp = params.candidates
        self.tracks: dict[int, Candidate] = {}
        self.next_key = 0
        self.drift = DriftModel()

    def __len__(self) -> int:
        return len(self.tracks)

    def _use_range(self, o: Observation) -> bool:
        return self.params.use_range and o.has_range

    def drift_for(self, rays) -> bool:
        """Whether sightings are weighed with the drift model: ranged sightings, once odometry is recorded."""
        return self.drift.steps > 0 and any(self._use_range(r.observation) for r in rays)

    def triangulate(self, rays, anchor=None, iterations=5):
        """:func:`triangulate` of a track's rays, with the drift model where :meth:`drift_for` applies."""
        if self.drift_for(rays):
            return triangulate(rays, iterations, drift=self.drift, anchor=anchor,
                               heading_sigma_per_m=self.cp.heading_sigma_rad_per_m)
        return triangulate(rays, iterations, heading_sigma_per_m=self.cp.heading_sigma_rad_per_m)

    # ---------------------------------------------------------------- growing
    def add_known(self, step, opose, o: Observation, serial):
        """Known mode: the sighting joins the track of its landmark id (started if new)."""
        c = self.tracks.get(o.landmark_id)
        if c is None:
            c = self.tracks[o.landmark_id] = Candidate(o.landmark_id, [], step)
        c.rays.append(Ray(step, opose.copy(), o, serial))
        c.last_step = step

    def extend(self, step, opose, observations, serials, unmatched, pending: list):
        """Auto mode: the observations no landmark took, against the tracks (one-to-one, one sighting per
        track and frame, by :meth:`cost`); the rest start new tracks. Appends the indices to ``pending``."""
        p = self.params
        tier = list(self.tracks.values())
        if unmatched and tier:
            cost = np.full((len(unmatched), len(tier)), BIG)
            for jj, c in enumerate(tier):
                if c.last_step == step:
                    continue                                   # one sighting per candidate per frame
                for ii, i in enumerate(unmatched):
                    cost[ii, jj] = self.cost(c, step, opose, observations[i])
            rows, cols = linear_sum_assignment(cost)
            taken = set()
            for ii, jj in zip(rows, cols):
                if cost[ii, jj] < BIG:
                    i = unmatched[ii]
                    c = tier[jj]
                    c.rays.append(Ray(step, opose.copy(), observations[i], serials[i]))
                    c.last_step = step
                    c.xy, c.cov, _ = self.triangulate(c.rays)
                    taken.add(i)
                    pending.append(i)
            unmatched = [i for i in unmatched if i not in taken]
        for i in unmatched:
            o = observations[i]
            key = self.next_key
            self.next_key += 1
            c = Candidate(key, [Ray(step, opose.copy(), o, serials[i])], step)
            if o.has_range and p.use_range:
                c.xy, c.cov, _ = self.triangulate(c.rays)
            self.tracks[key] = c
            pending.append(i)

    def cost(self, c: Candidate, step, pose, o: Observation) -> float:
        """Cost of observation ``o`` (made from odometry pose ``pose`` at ``step``) joining track ``c``,
        ``BIG`` when it cannot.

        Notes
        -----
        1. A track with a point: the chi-square gate of o's innovation against it, S = H_l P H_l^T + R with
           P the triangulation's covariance plus the drift since its sightings (:class:`DriftModel` where
           :meth:`drift_for` applies, else ``relative_pose_sigma_m``^2 I); cost d2.
        2. A single bearing-only sighting: the change of world bearing dphi must stay within 3 sigma +
           ``bearing_slack_rad`` + baseline / 2 (the parallax of the baseline), and the two rays
           must not diverge; cost (dphi / s)^2 / 4 + 1.
        3. With ``gates.width_sigma_log`` and a bearing-only ``o`` with an ``angular_width``: in 1, the
           log-width row against the track's ln D (:func:`slam.association._width.width_row`, the distance's
           variance from P) adds a degree of freedom; in 2, the log-width change y = ln alpha - ln alpha_0
           must stay within 3 s_w, s_w^2 = 2 sigma_log^2 + (baseline / 2)^2 (the distance changes by at most
           the baseline, and a tree closer than 2 m is not tracked), and adds (y / s_w)^2 to the cost.
        """
        p = self.params
        ur = self._use_range(o)
        if c.xy is not None:
            d = c.xy - pose[:2]
            if float(d @ d) > (p.max_range_m * 1.1) ** 2:
                return BIG
            zhat, _, H_l = predict_observation(pose, c.xy, ur)
            z, R = z_and_R(o, ur)
            y = residual(z, zhat)
            if self.drift_for(c.rays):
                # triangulation (relative to the last sighting) + drift of dead reckoning since then
                anchor = max(r.step for r in c.rays)
                S = H_l @ c.cov @ H_l.T + R + self.drift.covariance([step] * len(z), H_l, c.xy, anchor)
            else:
                P = c.cov + (self.cp.relative_pose_sigma_m ** 2) * np.eye(2)     # triangulation + local pose drift
                S = H_l @ P @ H_l.T + R
            d2 = float(y @ np.linalg.solve(S, y))
            dof = len(z)
            sw = p.gates.width_sigma_log
            if sw is not None and not ur and o.angular_width is not None:
                w = width_row(pose, c.xy, o, log_diameter(log_diameter_samples(c.xy, c.rays), sw), sw)
                if w is not None:                    # the log-width row (its correlation with the bearing's left out)
                    d2 += w[0] ** 2 / (w[3] + float(w[2] @ c.cov @ w[2]))
                    dof += 1
            return d2 if d2 <= chi2_ppf(p.gates.probability, dof) else BIG
        # a single bearing-only sighting: compare world bearings, allowing for the parallax of the baseline
        r0 = c.rays[-1]
        phi0 = r0.pose[2] + r0.observation.bearing
        phi1 = pose[2] + o.bearing
        dphi = float(wrap_angle(phi1 - phi0))
        base = float(np.linalg.norm(pose[:2] - r0.pose[:2]))
        s = math.hypot(o.sigma_bearing, r0.observation.sigma_bearing)
        tol = 3.0 * s + self.cp.bearing_slack_rad + base / 2.0      # parallax <= baseline / 2 m
        if abs(dphi) > tol:
            return BIG
        # the two rays must not diverge: their intersection, if any, lies in front of both
        u0 = np.array([math.cos(phi0), math.sin(phi0)])
        u1 = np.array([math.cos(phi1), math.sin(phi1)])
        A = np.column_stack([u0, -u1])
        if abs(np.linalg.det(A)) > 1e-6:
            s0, s1 = np.linalg.solve(A, pose[:2] - r0.pose[:2])      # t0 + s0 u0 = t1 + s1 u1
            if (s0 < 0 or s1 < 0) and abs(dphi) > 3.0 * s:
                return BIG
        cost = (dphi / s) ** 2 / 4.0 + 1.0
        sw = p.gates.width_sigma_log
        a0 = r0.observation.angular_width
        if sw is not None and not ur and o.angular_width is not None and a0 is not None:
            s_w2 = 2.0 * sw ** 2 + (base / 2.0) ** 2
            y2 = math.log(o.angular_width / a0) ** 2 / s_w2
            if y2 > 9.0:
                return BIG
            cost += y2
        return cost

    def expire(self, step):
        """Drop the tracks not seen for more than ``timeout_steps``."""
        T = self.cp.timeout_steps
        for key in [k for k, c in self.tracks.items() if step - c.last_step > T]:
            del self.tracks[key]

    # ---------------------------------------------------------------- promotion tests
    def ready(self, c: Candidate):
        """The point and covariance of a track that may become a landmark (odometry frame), else None.

        Notes
        -----
        1. Enough sightings: ``min_views_range`` with a range, ``min_views`` bearing-only.
        2. Consistent: the triangulation's chi-square passes at 99.9 % (dof = rows - 2); failing that, the
           track without one sighting (every one for tracks of up to 8, else the largest whitened residual)
           that passes with the smallest chi-square, the sighting then leaving the track.
        3. Not on top of a viewpoint (``min_range_m``) nor beyond 1.2 ``max_range_m``.
        4. Bearing-only: parallax of at least ``min_parallax_deg``, every residual within 5 sigma (in front
           of every viewpoint), major-axis sigma at most ``max_init_sigma_m``.
        5. Auto mode with ``gates.width_sigma_log``: in 2, a bearing-only track's log-diameters ln D_i
           (:func:`slam.association._width.log_diameter_samples` at its point) must agree,
           sum (ln D_i - mean)^2 / sigma_log^2 within chi2_0.999(n - 1): one tree has one diameter.
        6. With ``depth_from_widths``, auto mode, a bearing-only track whose sightings all carry an
           ``angular_width`` that fails 4 only for its parallax or its sigma is tried again without both: the
           back end fuses the point's covariance (long along the ray when the parallax is small) with a
           diameter prior and the widths, which give the depth to about the prior's spread.
        """
        p, cp = self.params, self.cp
        rays = c.rays
        ranged = [r for r in rays if r.observation.has_range and p.use_range]
        if ranged:
            if len(rays) < cp.min_views_range:
                return None
        elif len(rays) < cp.min_views:
            return None
        if not p.use_range:
            rays = [Ray(r.step, r.pose, Observation(r.observation.bearing, r.observation.sigma_bearing,
                                                      landmark_id=r.observation.landmark_id), r.serial)
                    for r in rays]

        sw = p.gates.width_sigma_log
        width = sw is not None and p.mode == "auto" and not ranged

        def consistent(rs):
            xy, cov, c2 = self.triangulate(rs)
            if xy is None:
                return None
            dof = sum(2 if r.observation.has_range else 1 for r in rs) - 2
            if dof > 0 and c2 > chi2_ppf(0.999, dof):
                return None
            if width:                                            # 5. one tree, one diameter
                ld = log_diameter_samples(xy, rs)
                if ld.size >= 2 and float(np.sum((ld - ld.mean()) ** 2)) > chi2_ppf(0.999, ld.size - 1) * sw ** 2:
                    return None
            return xy, cov, c2

        got = consistent(rays)
        if got is None and len(rays) > (cp.min_views_range if ranged else cp.min_views):
            # one bad sighting (an outlier that joined the track) must not poison it: leave one out
            # (every subset for short tracks; for long ones, drop the largest whitened residual once)
            if len(rays) <= 8:
                drops = range(len(rays))
            else:
                xy0, _, _ = self.triangulate(rays)
                if xy0 is None:
                    drops = []
                else:
                    res = [abs(float(wrap_angle(predict_observation(r.pose, xy0)[0][0] - r.observation.bearing)))
                           / r.observation.sigma_bearing for r in rays]
                    drops = [int(np.argmax(res))]
            best = None
            for k in drops:
                g = consistent(rays[:k] + rays[k + 1:])
                if g is not None and (best is None or g[2] < best[0][2]):
                    best = (g, k)
            if best is not None:
                got, k = best
                drop = rays[k]
                c.rays = [r for r in c.rays if not (r.step == drop.step and r.serial == drop.serial)]
                rays = rays[:k] + rays[k + 1:]
        if got is None:
            return None
        xy, cov, _ = got
        waive = (self.depth_from_widths and not ranged and p.mode == "auto"
                 and all(r.observation.angular_width is not None for r in c.rays))
        dist = np.hypot(*(xy[None, :] - np.array([r.pose[:2] for r in rays])).T)
        if dist.min() < cp.min_range_m or dist.max() > p.max_range_m * 1.2:
            return None                                             # on top of a viewpoint, or out of range
        if not ranged:
            phi = np.array([math.atan2(xy[1] - r.pose[1], xy[0] - r.pose[0]) for r in rays])
            spread = float(np.ptp(wrap_angle(phi - phi[0])))
            if math.degrees(spread) < cp.min_parallax_deg and not waive:
                return None                                         # (6: the widths give the depth)
            for r in rays:                                          # in front of every viewpoint
                zhat, _, _ = predict_observation(r.pose, xy)
                if abs(float(wrap_angle(zhat[0] - r.observation.bearing))) > 5 * r.observation.sigma_bearing:
                    return None
        if not ranged and not waive and math.sqrt(max(np.linalg.eigvalsh(cov))) > cp.max_init_sigma_m:
            return None                                             # (a range-bearing sighting constrains)
        return xy, cov
