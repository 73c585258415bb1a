"""Batch landmark creation at the end of a run: multi-view tracks from the detections left unpaired.

At a smoothed optimum (poses locally far better than the online dead-reckoned ones) the detections that
neither the online association nor the global re-association paired are grouped into tracks of one tree
each by ray voting and a consistent triangulation, one sighting per frame.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from slam._end_of_run import BatchLandmarkParams
from slam.association import chi2_ppf
from slam._observations import Observation

__all__ = ["BatchTrack", "batch_tracks"]


@dataclass(frozen=True)
class BatchTrack:
    """One track found by :func:`batch_tracks`: the triangulated point (world, metres), its 2x2
    covariance at the fixed poses, the indices of its sightings into the input list and its chi-square."""

    xy: np.ndarray
    cov: np.ndarray
    members: tuple
    chi2: float
    parallax_deg: float


def _fit(P, b, sb2, rr, sr, xy0, iterations=8):
    """Gauss-Newton triangulation of a point from sightings at fixed poses.

    Minimises sum_i (b_i - h_b(x_i, l))^2 / sb2_i (+ (r_i - |l - t_i|)^2 / sr_i^2 for the sightings with a
    range) over l, with h_b = atan2(l_y - y, l_x - x) - theta: P (m, 3) the poses, b the bearings, sb2 the
    bearing variances (the observation's plus the pose heading's), rr the ranges (NaN: none), sr their
    sigmas. Returns (xy, cov = (J^T W J)^-1, chi2) or None when the normal matrix is singular.
    """
    xy = np.asarray(xy0, dtype=float).copy()
    has_r = np.isfinite(rr)
    for it in range(iterations + 1):
        dx, dy = xy[0] - P[:, 0], xy[1] - P[:, 1]
        q = np.maximum(dx * dx + dy * dy, 1e-12)
        e = b - (np.arctan2(dy, dx) - P[:, 2])
        e = np.arctan2(np.sin(e), np.cos(e))                   # wrapped bearing residual
        Jb = np.stack([-dy / q, dx / q], axis=1)                # d bearing / d l
        w = 1.0 / sb2
        A = (Jb * w[:, None]).T @ Jb
        g = (Jb * (w * e)[:, None]).sum(axis=0)
        chi = float(np.sum(w * e * e))
        if has_r.any():
            r = np.sqrt(q[has_r])
            er = rr[has_r] - r
            Jr = np.stack([dx[has_r] / r, dy[has_r] / r], axis=1)   # d range / d l
            wr = 1.0 / sr[has_r] ** 2
            A = A + (Jr * wr[:, None]).T @ Jr
            g = g + (Jr * (wr * er)[:, None]).sum(axis=0)
            chi += float(np.sum(wr * er * er))
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        if not det > 1e-12 * max(A[0, 0] * A[1, 1], 1e-300):
            return None
        Ai = np.array([[A[1, 1], -A[0, 1]], [-A[1, 0], A[0, 0]]]) / det
        if it == iterations:
            break
        step = Ai @ g                                          # (J^T W J) dl = J^T W e
        xy = xy + step
        if float(step @ step) < 1e-10:
            iterations = it + 1                                # one more pass for chi2 and cov at xy
    return xy, Ai, chi


def _parallax_deg(poses, steps, xy):
    """Spread of the directions from ``xy`` to the viewpoints (max - min of the unwrapped angles), degrees."""
    ang = np.arctan2(poses[steps, 1] - xy[1], poses[steps, 0] - xy[0])
    ang = np.unwrap(np.sort(ang))
    # the smallest arc holding all directions: 2 pi minus the largest gap between sorted directions
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    return math.degrees(2 * np.pi - float(np.max(gaps)))


def batch_tracks(poses, steps, observations, params: BatchLandmarkParams = BatchLandmarkParams()):
    """Group sightings at known (smoothed) poses into tracks of one point each.

    Parameters
    ----------
    poses : array_like, shape (N, 3)
        Poses (x, y, theta) of the frames, world frame (a batch optimum).
    steps : sequence of int
        The frame of each sighting.
    observations : sequence of Observation
        The sightings (bearing in the robot frame, optionally a range).
    params : BatchLandmarkParams

    Returns
    -------
    list of BatchTrack
        Disjoint tracks, at most one sighting per frame each, best voted first.

    Notes
    -----
    1. Voting (a Hough transform over the plane): each sighting's ray from its pose at world bearing
       theta_k + b is sampled every cell_m / 2 between ``min_range_m`` and ``max_range_m`` (within 3 sigma
       of its range when it has one), and each sample marks its cell and the 8 around it; a cell's vote is
       the number of distinct frames that marked it.
    2. Track of a cell (:func:`_track_at`): the unused sightings whose ray passes within
       ``gate_sigmas`` whitened bearing residuals (sigma^2 = sigma_b^2 + ``pose_heading_sigma_rad``^2) of the
       cell's centre, plus one cell of slack, the one with the smallest residual per frame; Gauss-Newton
       triangulation (:func:`_fit`), then the sightings re-gated at the fitted point and fitted again
       (twice).
    3. A track is kept when it has >= ``min_views`` frames, a parallax of >= ``min_parallax_deg`` at its
       point (:func:`_parallax_deg`), a major-axis sigma <= ``max_sigma_m`` and a chi-square below
       chi2_p(m - 2) (m residual terms), and (with ``fov_deg``) when it was detected in at least
       ``min_detection_fraction`` of the frames from its first to its last sighting in which its point is
       in the field of view and range.
    4. Best first (lazy greedy): the track of every cell with >= ``min_views`` votes is built, and the one
       with the most sightings (then the lowest chi-square) is taken and its sightings used up; a track
       that shares a used sighting is rebuilt from its cell over the sightings left before it may be taken.
       A cell whose gathered sightings were already tried is skipped.
    The mechanism is the multi-view landmark initialisation of bearing-only SLAM (Bailey, "Constrained
    initialisation for bearing-only SLAM", ICRA 2003; Deans and Hebert 2000), run in batch on smoothed poses
    as in the delayed triangulation of structure from motion.
    """
    if not isinstance(params, BatchLandmarkParams):
        raise TypeError(f"params: expected BatchLandmarkParams, got {type(params).__name__}")
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3 or not np.all(np.isfinite(poses)):
        raise ValueError(f"poses: expected a finite (N, 3) array, got shape {poses.shape}")
    steps = np.asarray(steps, dtype=int).reshape(-1)
    obs = list(observations)
    if len(obs) != steps.size:
        raise ValueError(f"observations: expected one per step ({steps.size}), got {len(obs)}")
    if steps.size and (steps.min() < 0 or steps.max() >= len(poses)):
        raise ValueError(f"steps: expected frame indices in [0, {len(poses)}), got {steps.min()}..{steps.max()}")
    for o in obs:
        if not isinstance(o, Observation):
            raise TypeError(f"observations: expected slam.Observation, got {type(o).__name__}")
    p = params
    n = steps.size
    if n < p.min_views:
        return []
    # 1. voting
    c = p.cell_m
    ds = c / 2
    phi = np.array([poses[k, 2] + o.bearing for k, o in zip(steps, obs)])
    sb = np.array([math.hypot(o.sigma_bearing, p.pose_heading_sigma_rad) for o in obs])
    cells, owners = [], []
    for i, o in enumerate(obs):
        r0, r1 = p.min_range_m, p.max_range_m
        if o.has_range:
            r0, r1 = max(r0, o.range - 3 * o.sigma_range), min(r1, o.range + 3 * o.sigma_range)
        if r1 <= r0:
            continue
        r = np.arange(r0, r1 + ds, ds)
        pts = poses[steps[i], :2] + r[:, None] * np.array([math.cos(phi[i]), math.sin(phi[i])])
        ij = np.floor(pts / c).astype(np.int64)
        cells.append(ij)
        owners.append(np.full(len(ij), i))
    if not cells:
        return []
    ij = np.concatenate(cells)
    own = np.concatenate(owners)
    offs = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)])
    ij9 = (ij[:, None, :] + offs[None]).reshape(-1, 2)
    own9 = np.repeat(own, 9)
    frame9 = steps[own9]
    key = (ij9[:, 0] << 32) ^ (ij9[:, 1] & 0xFFFFFFFF)
    pairs = np.unique(np.stack([key, frame9], axis=1), axis=0)          # (cell, frame) once
    ukey, votes = np.unique(pairs[:, 0], return_counts=True)
    order = np.argsort(-votes, kind="stable")
    ukey, votes = ukey[order], votes[order]
    ukey, votes = ukey[votes >= p.min_views], votes[votes >= p.min_views]
    # 2. greedy extraction
    bearing = np.array([o.bearing for o in obs])
    rr = np.array([o.range if o.has_range else np.nan for o in obs])
    sr = np.array([o.sigma_range if o.has_range else np.inf for o in obs])
    sb2 = sb ** 2
    used = np.zeros(n, dtype=bool)
    half_fov = None if p.fov_deg is None else math.radians(p.fov_deg) / 2
    ctx = (poses, steps, phi, sb, sb2, bearing, rr, sr, p, half_fov)
    # 2. best first (lazy greedy): every voted cell's track, the largest taken first; a track whose
    # sightings were used meanwhile is rebuilt from its cell before it can be taken
    heap, tried = [], set()
    for kk in ukey:
        ci = int(kk >> 32)
        cj = int(np.int64(kk & 0xFFFFFFFF).astype(np.int32))
        centre = (np.array([ci, cj], dtype=float) + 0.5) * c
        t = _track_at(ctx, used, centre, tried)
        if t is not None:
            heapq.heappush(heap, (-len(t.members), t.chi2, len(heap), centre, t))
    out = []
    while heap and len(out) < int(p.max_tracks):
        _, _, tie, centre, t = heapq.heappop(heap)
        if used[list(t.members)].any():
            t = _track_at(ctx, used, centre, None)
            if t is not None:
                heapq.heappush(heap, (-len(t.members), t.chi2, tie, centre, t))
            continue
        used[list(t.members)] = True
        out.append(t)
    return out


def _track_at(ctx, used, centre, tried):
    """The track grown from the cell centred at ``centre`` over the unused sightings (steps 2-3 of
    :func:`batch_tracks`), or None when it fails a test (or, with ``tried``, gathers a set of sightings
    already tried)."""
    poses, steps, phi, sb, sb2, bearing, rr, sr, p, half_fov = ctx

    def fit(members, xy):
        return _fit(poses[steps[members]], bearing[members], sb2[members], rr[members], sr[members], xy)

    members = _gather(poses, steps, phi, sb, rr, sr, used, centre, p, slack_m=p.cell_m)
    if tried is not None:
        sig0 = tuple(members)
        if sig0 in tried:                                       # a neighbour's cell gathered the same rays
            return None
        tried.add(sig0)
    got, xy = None, centre
    for _ in range(3):
        if len(members) < p.min_views:
            return None
        got = fit(members, xy)
        if got is None:
            return None
        xy = got[0]
        members = _gather(poses, steps, phi, sb, rr, sr, used, xy, p, slack_m=0.0)
    if len(members) < p.min_views:
        return None
    got = fit(members, xy)
    if got is None:
        return None
    xy, cov, chi = got
    m = len(members) + int(np.isfinite(rr[members]).sum())
    par = _parallax_deg(poses, steps[members], xy)
    sig = math.sqrt(max(float(np.linalg.eigvalsh(cov)[-1]), 0.0))
    rng = np.hypot(*(xy - poses[steps[members], :2]).T)
    if (par < p.min_parallax_deg or sig > p.max_sigma_m or chi > chi2_ppf(p.chi2_probability, m - 2)
            or np.any(rng > p.max_range_m * 1.1) or np.any(rng < p.min_range_m)):
        return None
    if half_fov is not None:                                    # detected in enough of the frames in view
        k0, k1 = int(steps[members].min()), int(steps[members].max())
        Q = poses[k0:k1 + 1]
        d = xy[None, :] - Q[:, :2]
        r = np.hypot(d[:, 0], d[:, 1])
        a = np.arctan2(d[:, 1], d[:, 0]) - Q[:, 2]
        a = np.abs(np.arctan2(np.sin(a), np.cos(a)))
        in_view = int(np.sum((a <= half_fov) & (r >= p.min_range_m) & (r <= p.max_range_m)))
        if len(members) < p.min_detection_fraction * max(in_view, 1):
            return None
    return BatchTrack(xy, cov, tuple(int(i) for i in members), float(chi), float(par))


def _gather(poses, steps, phi, sb, rr, sr, used, xy, p, slack_m):
    """Indices of the unused sightings whose ray points at ``xy`` (whitened bearing residual <=
    ``gate_sigmas``, with ``slack_m`` of lateral slack, range inside [min_range_m, 1.1 max_range_m] and
    within 3 sigma of its own range), the one with the smallest residual per frame."""
    d = xy[None, :] - poses[steps, :2]
    r = np.hypot(d[:, 0], d[:, 1])
    e = np.arctan2(d[:, 1], d[:, 0]) - phi
    e = np.abs(np.arctan2(np.sin(e), np.cos(e)))
    lateral = np.maximum(r * e - slack_m, 0.0) / np.maximum(r, 1e-9)    # angle left after the slack
    w = lateral / sb
    ok = (~used) & (w <= p.gate_sigmas) & (r >= p.min_range_m) & (r <= p.max_range_m * 1.1)
    ok &= ~(np.abs(rr - r) > 3 * sr)                                     # NaN (no range) compares False
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return []
    order = idx[np.lexsort((w[idx], steps[idx]))]                       # by frame, then residual
    first = np.concatenate([[True], steps[order][1:] != steps[order][:-1]])
    return sorted(int(i) for i in order[first])
