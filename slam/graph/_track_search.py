"""End-of-run search over whole tracks: the association re-decided a landmark's track at a time, by the score
with misses, with warm-started re-solves.

The partition of the run's detections into landmarks (tracks) and false alarms is changed by moves on whole
tracks in the manner of MCMC data association (Oh, Russell and Sastry 2009): merge two tracks, split one,
switch the tails of two tracks at a step, extend one by the unpaired detections on its ray, and delete one.
Each move is scored at the poses of the batch optimum with the moved landmarks re-solved alone; a round of
moves is kept only when the whole graph, re-solved by Levenberg-Marquardt from the previous optimum, has a
lower score.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import gtsam
from gtsam.symbol_shorthand import L, X

from slam.association import chi2_ppf
from slam.graph._batch import tracks_from_detections

__all__ = ["TrackSearchParams", "track_search", "track_energy"]


@dataclass(frozen=True)
class TrackSearchParams:
    """Settings of :func:`track_search`.

    Parameters
    ----------
    moves : tuple of str
        The moves proposed (:func:`track_search`, step 2): any of "death", "split", "extension", "merge",
        "switch", "birth".
    trim_sigma : float or None
        In every track a move makes, a sighting whose whitened residual at the track's re-solved point
        exceeds this many sigmas is freed (becomes a false alarm), so that a merge of two trees pays a
        false alarm per sighting of the other tree instead of the Huber kernel's linear cost; None: none.
    rounds : int
        Rounds of (greedy descent at fixed poses, then a re-solve of the whole graph); a round whose
        re-solved score is not lower ends the search.
    max_moves : int
        Moves applied per round at most.
    detection_probability : float
        P_D of a tree in view: a paired detection costs -2 ln P_D, a landmark in view in a frame without
        a detection of it -2 ln (1 - P_D).
    false_alarm_cost : float or None
        Cost of a detection left unpaired; None: chi2_p(1) with the end-of-run gate probability (the
        score of :func:`slam.graph._reassociate.score`).
    landmark_cost : float
        Cost of each landmark in the map (its birth).
    fov_deg : float
        Horizontal field of view, degrees, for the misses.
    view_margin_deg : float
        A landmark counts as in view only this far inside the field of view, degrees.
    range_margin_m : float
        ... and this far inside the association's range interval, metres.
    min_sightings : int
        A track with fewer sightings is not a landmark (its detections become false alarms).
    max_sigma_m : float
        A track whose point, re-solved at fixed poses, has a major-axis sigma above this is not a landmark,
        metres.
    pair_bearing_deg : float
        Two landmarks are candidates for a merge or a switch when, in some frame where both are in view,
        their bearings differ by less than this, degrees ...
    pair_distance_m : float
        ... or when they lie within this distance of each other, metres.
    switch_steps : int
        At most this many switch steps tried per pair (evenly spaced over their sightings).
    time_budget_s : float
        Processor-time budget of the whole search, seconds.
    """

    moves: tuple = ("death", "split", "extension", "merge", "switch", "birth")
    trim_sigma: float | None = None
    rounds: int = 3
    max_moves: int = 200
    detection_probability: float = 0.9
    false_alarm_cost: float | None = None
    landmark_cost: float = 0.0
    fov_deg: float = 60.0
    view_margin_deg: float = 2.0
    range_margin_m: float = 1.0
    min_sightings: int = 4
    max_sigma_m: float = 3.0
    pair_bearing_deg: float = 5.0
    pair_distance_m: float = 3.0
    switch_steps: int = 30
    time_budget_s: float = 30.0


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class _Scorer:
    """Track costs at fixed poses: the landmark re-solved alone (IRLS Huber), its residuals, hits and misses."""

    def __init__(self, poses, params: TrackSearchParams, huber_k, min_range, max_range):
        self.P = np.asarray(poses, dtype=float)
        self.p = params
        self.k = float(huber_k)
        pd = params.detection_probability
        self.c_hit = -2.0 * math.log(pd)
        self.c_miss = -2.0 * math.log(1.0 - pd)
        self.half = math.radians(params.fov_deg / 2.0 - params.view_margin_deg)
        self.rmin = min_range + params.range_margin_m
        self.rmax = max_range - params.range_margin_m

    def view(self, xy):
        """(bearing (N,), in-view mask (N,)) of point ``xy`` from every pose."""
        d = xy[None, :] - self.P[:, :2]
        r = np.hypot(d[:, 0], d[:, 1])
        b = _wrap(np.arctan2(d[:, 1], d[:, 0]) - self.P[:, 2])
        return b, (np.abs(b) <= self.half) & (r >= self.rmin) & (r <= self.rmax)

    def _residuals(self, xy, ks, z, sb, zr, sr):
        d = xy[None, :] - self.P[ks, :2]
        q = np.maximum(d[:, 0] ** 2 + d[:, 1] ** 2, 1e-12)
        rb = _wrap(z - (np.arctan2(d[:, 1], d[:, 0]) - self.P[ks, 2])) / sb      # (z - h) / sigma
        Jb = np.column_stack([-d[:, 1] / q, d[:, 0] / q]) / sb[:, None]           # dh/dl / sigma
        if zr is None:
            return rb[:, None], Jb[:, None, :]
        rq = np.sqrt(q)
        has = np.isfinite(zr)
        rr = np.where(has, (np.nan_to_num(zr) - rq) / sr, 0.0)
        Jr = np.where(has[:, None], np.column_stack([d[:, 0] / rq, d[:, 1] / rq]) / sr[:, None], 0.0)
        return np.stack([rb, rr], axis=1), np.stack([Jb, Jr], axis=1)

    def solve(self, xy0, track, iterations: int = 6):
        """Re-solve a track's point from ``xy0``; returns (xy, 2 E, valid)."""
        ks, z, sb, zr, sr = track
        xy = np.asarray(xy0, dtype=float).copy()
        for _ in range(iterations):
            r, J = self._residuals(xy, ks, z, sb, zr, sr)
            e = np.sqrt(np.sum(r ** 2, axis=1))
            w = np.where(e <= self.k, 1.0, self.k / np.maximum(e, 1e-12))          # Huber IRLS weights
            H = np.einsum("n,nmi,nmj->ij", w, J, J)
            g = np.einsum("n,nmi,nm->i", w, J, r)
            try:
                step = np.linalg.solve(H + 1e-9 * np.eye(2), g)
            except np.linalg.LinAlgError:
                return xy, math.inf, False
            xy = xy + step
            if float(np.hypot(*step)) < 1e-4:
                break
        r, J = self._residuals(xy, ks, z, sb, zr, sr)
        e = np.sqrt(np.sum(r ** 2, axis=1))
        two_e = float(np.sum(np.where(e <= self.k, e ** 2, 2 * self.k * e - self.k ** 2)))  # 2 x gtsam's Huber
        H = np.einsum("nmi,nmj->ij", J, J)
        lam = np.linalg.eigvalsh(H)
        valid = bool(len(ks) >= self.p.min_sightings and lam[0] > 0 and 1.0 / math.sqrt(lam[0]) <= self.p.max_sigma_m)
        return xy, two_e, valid

    def cost(self, xy0, track):
        """(cost, xy, valid) of a track: 2 E + hits + misses + landmark cost, at fixed poses."""
        xy, two_e, valid = self.solve(xy0, track)
        if not valid:
            return math.inf, xy, False
        _, vis = self.view(xy)
        vis[track[0]] = False
        return two_e + self.c_hit * len(track[0]) + self.c_miss * int(vis.sum()) + self.p.landmark_cost, xy, True


def _track(entries):
    """Arrays (steps, bearings, bearing sigmas, ranges or None, range sigmas or None) of [(k, o, serial)]."""
    ks = np.array([k for k, _, _ in entries], dtype=int)
    z = np.array([o.bearing for _, o, _ in entries], dtype=float)
    sb = np.array([o.sigma_bearing for _, o, _ in entries], dtype=float)
    if any(o.has_range for _, o, _ in entries):
        zr = np.array([o.range if o.has_range else np.nan for _, o, _ in entries], dtype=float)
        sr = np.array([o.sigma_range if o.has_range else 1.0 for _, o, _ in entries], dtype=float)
        return ks, z, sb, zr, sr
    return ks, z, sb, None, None


def track_energy(gs, values, sightings: dict, params: TrackSearchParams) -> float:
    """Score with misses of an association at ``values``: 2 E of every factor but the observations' at the
    values, plus, per landmark of ``sightings`` ({id: [(k, o, serial)]}), 2 E of its sightings at its point
    re-solved at fixed poses with hits and misses, plus the false-alarm cost of every unpaired detection."""
    sc = _scorer(gs, values, params)
    c_fa = _fa_cost(gs, params)
    n_raw = sum(len(o_k) for o_k, _ in gs._raw.values())
    total, paired = 0.0, 0
    for lid, s in sightings.items():
        if not s:
            continue
        xy0 = (np.asarray(values.atPoint2(L(lid)), dtype=float) if values.exists(L(lid))
               else _initial_point(sc, s))
        c, _, ok = sc.cost(xy0, _track(s))
        if ok:
            total += c
            paired += len(s)
    return total + c_fa * (n_raw - paired) + 2.0 * _odometry_error(gs, values)


def _odometry_error(gs, values) -> float:
    g = gs._batch_graph
    e = 0.0
    for i in range(g.size()):
        f = g.at(i)
        if f is None:
            continue
        fk = list(f.keys())
        if all(gtsam.Symbol(key).chr() == ord("x") for key in fk):
            e += f.error(values)
    return e


def _fa_cost(gs, params):
    if params.false_alarm_cost is not None:
        return float(params.false_alarm_cost)
    return chi2_ppf(gs.params.end_of_run.reassociate_gate_probability, 1)


def _scorer(gs, values, params):
    ap = gs.params.association
    poses = gs._poses_at(values)
    return _Scorer(poses, params, gs.params.graph.huber_k, float(ap.candidates.min_range_m), float(ap.max_range_m))


def _initial_point(sc, entries):
    """Least-squares intersection of a track's rays at fixed poses (a start for :meth:`_Scorer.solve`)."""
    A = np.zeros((2, 2))
    bvec = np.zeros(2)
    for k, o, _ in entries:
        th = sc.P[k, 2] + o.bearing
        n = np.array([-math.sin(th), math.cos(th)])
        A += np.outer(n, n)
        bvec += n * (n @ sc.P[k, :2])
    try:
        return np.linalg.solve(A + 1e-6 * np.eye(2), bvec)
    except np.linalg.LinAlgError:
        return sc.P[entries[0][0], :2].copy()


class _Move:
    """A change of the partition: landmarks removed, tracks added (entries, xy, cost), detections freed
    (to false alarms) and taken (from false alarms)."""

    __slots__ = ("delta", "removed", "added", "freed", "taken")

    def __init__(self, delta, removed, added, freed=(), taken=()):
        self.delta, self.removed, self.added, self.freed, self.taken = delta, removed, added, list(freed), list(taken)


class _Search:
    """Greedy descent over whole-track moves at fixed poses."""

    def __init__(self, sc, tracks, xy, unpaired, c_fa, params: TrackSearchParams, fixed):
        self.sc, self.p, self.c_fa, self.fixed = sc, params, c_fa, fixed
        self.tracks = {lid: sorted(s, key=lambda e: e[0]) for lid, s in tracks.items()}
        self.xy, self.cost = {}, {}
        for lid, s in self.tracks.items():
            c, p, ok = sc.cost(xy[lid], _track(s))
            self.xy[lid] = p if ok else np.asarray(xy[lid], dtype=float)
            self.cost[lid] = c if ok else self.c_fa * len(s)      # an invalid landmark scores as false alarms
        self.unpaired = unpaired                                   # step -> [(k, o, serial)]
        self.next_id = 0
        self.views = {lid: sc.view(self.xy[lid]) for lid in self.tracks}
        self.births = {}
        self.taken_serials = set()

    # -- a list of entries as a track: (cost of the kept part, xy, entries kept, entries freed)
    def _eval(self, entries, xy0):
        if len(entries) < self.p.min_sightings:
            return 0.0, None, [], list(entries)
        c, xy, ok = self.sc.cost(xy0, _track(entries))
        if not ok:
            return 0.0, None, [], list(entries)
        if self.p.trim_sigma is not None:
            r, _ = self.sc._residuals(xy, *_track(entries))
            out = np.sqrt(np.sum(r ** 2, axis=1)) > self.p.trim_sigma
            if out.any():
                kept = [e for e, o in zip(entries, out) if not o]
                freed = [e for e, o in zip(entries, out) if o]
                if len(kept) < self.p.min_sightings:
                    return 0.0, None, [], list(entries)
                c, xy, ok = self.sc.cost(xy, _track(kept))
                if not ok:
                    return 0.0, None, [], list(entries)
                return c, xy, kept, freed
        return c, xy, list(entries), []

    def _compose(self, removed, parts):
        """A move replacing ``removed`` by the tracks ``parts`` [(entries, xy0)] (invalid ones freed)."""
        old = sum(self.cost[lid] for lid in removed)
        new, added, freed = 0.0, [], []
        for entries, xy0 in parts:
            c, xy, kept, fr = self._eval(entries, xy0)
            new += c
            if kept:
                added.append((kept, xy, c))
            freed += fr
        return new - old, added, freed

    def single_moves(self, lid):
        s, xy = self.tracks[lid], self.xy[lid]
        out = []
        if "death" in self.p.moves:
            out.append(_Move(self.c_fa * len(s) - self.cost[lid], [lid], [], s))      # death
        steps = sorted({k for k, _, _ in s})
        for t in (self._cuts(steps) if "split" in self.p.moves else []):                                                 # split / reduction
            a = [e for e in s if e[0] < t]
            b = [e for e in s if e[0] >= t]
            d, added, freed = self._compose([lid], [(a, xy), (b, xy)])
            out.append(_Move(d + self.c_fa * len(freed), [lid], added, freed))
        b, vis = self.views[lid]                                                    # extension
        have = {k for k, _, _ in s}
        take = []
        for k in np.flatnonzero(vis):
            if k in have or k not in self.unpaired:
                continue
            cand = [(abs(_wrap(o.bearing - b[k])) / o.sigma_bearing, (kk, o, ser)) for kk, o, ser in self.unpaired[k]]
            cand = [c for c in cand if c[0] <= 3.0]
            if cand:
                take.append(min(cand, key=lambda c: c[0])[1])
        if take and "extension" in self.p.moves:
            d, added, freed = self._compose([lid], [(s + take, xy)])
            out.append(_Move(d + self.c_fa * (len(freed) - len(take)), [lid], added, freed, take))
        return out

    def _cuts(self, steps):
        cuts = steps[1:]
        n = self.p.switch_steps
        if len(cuts) > n:
            cuts = [cuts[int(i)] for i in np.linspace(0, len(cuts) - 1, n)]
        return cuts

    def pair_moves(self, i, j):
        si, sj = self.tracks[i], self.tracks[j]
        xi, xj = self.xy[i], self.xy[j]
        out = []
        ki = {e[0]: e for e in si}
        kj = {e[0]: e for e in sj}
        both = set(ki) & set(kj)                                                    # merge
        base = [e for e in si if e[0] not in both] + [e for e in sj if e[0] not in both]
        if len(base) >= 2 and "merge" in self.p.moves:
            c0, xy0, ok = self.sc.cost(0.5 * (xi + xj), _track(sorted(base, key=lambda e: e[0])))
            if ok:
                bview, _ = self.sc.view(xy0)
                pick, freed = [], []
                for k in both:
                    ri = abs(_wrap(ki[k][1].bearing - bview[k])) / ki[k][1].sigma_bearing
                    rj = abs(_wrap(kj[k][1].bearing - bview[k])) / kj[k][1].sigma_bearing
                    (pick if ri <= rj else freed).append(ki[k])
                    (freed if ri <= rj else pick).append(kj[k])
                merged = sorted(base + pick, key=lambda e: e[0])
                d, added, fr = self._compose([i, j], [(merged, xy0)])
                out.append(_Move(d + self.c_fa * (len(fr) + len(freed)), [i, j], added, fr + freed))
        steps = sorted({e[0] for e in si} | {e[0] for e in sj})                    # switch
        for t in (self._cuts(steps) if "switch" in self.p.moves else []):
            a = [e for e in si if e[0] < t] + [e for e in sj if e[0] >= t]
            b = [e for e in sj if e[0] < t] + [e for e in si if e[0] >= t]
            if not a or not b or len(a) == len(si) and all(x is y for x, y in zip(a, si)):
                continue
            d, added, freed = self._compose([i, j], [(a, xi), (b, xj)])
            out.append(_Move(d + self.c_fa * len(freed), [i, j], added, freed))
        return out

    def is_pair(self, i, j):
        if float(np.hypot(*(self.xy[i] - self.xy[j]))) <= self.p.pair_distance_m:
            return True
        bi, vi = self.views[i]
        bj, vj = self.views[j]
        both = vi & vj
        return bool(both.any() and np.min(np.abs(_wrap(bi[both] - bj[both]))) <= math.radians(self.p.pair_bearing_deg))

    def set_births(self, tracks):
        """Birth moves: each candidate track (entries, all unpaired now) as a new landmark."""
        self.births = {}
        for n, entries in enumerate(tracks if "birth" in self.p.moves else []):
            if len(entries) < self.p.min_sightings:
                continue
            c, xy, ok = self.sc.cost(_initial_point(self.sc, entries), _track(sorted(entries, key=lambda e: e[0])))
            if ok:
                self.births[n] = _Move(c - self.c_fa * len(entries), [], [(list(entries), xy, c)], (), entries)

    def apply(self, m: _Move, new_id):
        self.taken_serials |= {e[2] for e in m.taken}
        self.taken_serials -= {e[2] for e in m.freed}
        for lid in m.removed:
            for dct in (self.tracks, self.xy, self.cost, self.views):
                dct.pop(lid)
        ids = []
        for entries, xy, c in m.added:
            lid = new_id()
            self.tracks[lid] = sorted(entries, key=lambda e: e[0])
            self.xy[lid], self.cost[lid] = xy, c
            self.views[lid] = self.sc.view(xy)
            ids.append(lid)
        for e in m.freed:
            self.unpaired.setdefault(e[0], []).append(e)
        for e in m.taken:
            self.unpaired[e[0]] = [u for u in self.unpaired[e[0]] if u[2] != e[2]]
        return ids

    def descend(self, new_id, deadline):
        """Apply the best move while one lowers the cost (at most ``max_moves``); returns the moves applied."""
        best_single, best_pair = {}, {}
        def refresh_single(lid):
            if lid in self.fixed:
                return
            ms = self.single_moves(lid)
            if ms:
                best_single[lid] = min(ms, key=lambda m: m.delta)
        def refresh_pairs(lid):
            if lid in self.fixed:
                return
            for other in self.tracks:
                if other == lid or other in self.fixed or not self.is_pair(lid, other):
                    continue
                key = (min(lid, other), max(lid, other))
                ms = self.pair_moves(*key)
                if ms:
                    best_pair[key] = min(ms, key=lambda m: m.delta)
        for lid in list(self.tracks):
            refresh_single(lid)
        ids = sorted(self.tracks)
        for a_, i in enumerate(ids):
            if i in self.fixed:
                continue
            for j in ids[a_ + 1:]:
                if j not in self.fixed and self.is_pair(i, j):
                    ms = self.pair_moves(i, j)
                    if ms:
                        best_pair[(i, j)] = min(ms, key=lambda m: m.delta)
        applied = 0
        while applied < self.p.max_moves and time.process_time() < deadline:
            cands = list(best_single.values()) + list(best_pair.values()) + list(self.births.values())
            if not cands:
                break
            m = min(cands, key=lambda m: m.delta)
            if not m.delta < -1e-6:
                break
            new = self.apply(m, new_id)
            applied += 1
            gone = set(m.removed)
            for lid in gone:
                best_single.pop(lid, None)
            for key in [k for k in best_pair if k[0] in gone or k[1] in gone]:
                best_pair.pop(key)
            touched = set(new)
            frames = [e[0] for e in m.freed] + [e[0] for e in m.taken]
            if frames:                              # the extension moves of landmarks in view there may change
                touched |= {lid for lid in self.tracks if lid not in self.fixed and self.views[lid][1][frames].any()}
            for key in [k for k in self.births if any(e[2] in self.taken_serials for e in self.births[k].taken)]:
                self.births.pop(key)
            for lid in touched:
                refresh_single(lid)
            for lid in new:
                refresh_pairs(lid)
        return applied


def _misses(sc, xy, entries) -> int:
    _, vis = sc.view(np.asarray(xy, dtype=float))
    vis[[k for k, _, _ in entries]] = False
    return int(vis.sum())


def _full_score(gs, graph, values, sightings, params, c_fa) -> float:
    """2 E(x) of the whole graph + hits, misses and landmark costs of ``sightings`` at x + false alarms."""
    sc = _scorer(gs, values, params)
    n_raw = sum(len(o_k) for o_k, _ in gs._raw.values())
    paired = sum(len(s) for s in sightings.values())
    misses = sum(_misses(sc, values.atPoint2(L(lid)), s) for lid, s in sightings.items() if s)
    return (2.0 * graph.error(values) + sc.c_hit * paired + sc.c_miss * misses
            + params.landmark_cost * sum(1 for s in sightings.values() if s) + c_fa * (n_raw - paired))


def track_search(gs, lm, params: TrackSearchParams = TrackSearchParams()) -> int:
    """Re-decide whole tracks at the end of a run (after the other end-of-run stages).

    Parameters
    ----------
    gs : slam.graph.GraphSlam
        After ``finalize`` (its batch optimum, graph, sightings and raw detections).
    lm : gtsam.LevenbergMarquardtParams
    params : TrackSearchParams

    Returns
    -------
    int
        Moves kept.

    Notes
    -----
    The state is a partition of the run's detections into tracks (one landmark each, at most one detection
    per frame) and false alarms; its energy is the end-of-run score with misses,

        J = 2 E(x*) - 2 ln P_D (paired) - 2 ln (1 - P_D) (misses) + c_L (landmarks) + c_F (unpaired),

    a miss being a frame in which a landmark's point at x* lies inside the field of view and range (less
    the margins) without a detection of it, c_F the false-alarm cost. Each round:

    1. At the poses of the batch optimum, every track's point is re-solved alone (iteratively reweighted
       Gauss-Newton under the graph's Huber kernel) and costed by its part of J.
    2. Moves on whole tracks (Oh, Russell and Sastry 2009): *death* (a track's detections become false
       alarms), *split* at a step (with *reduction*: a part too short or unresolved is freed), *extension*
       (the unpaired detection nearest the landmark's predicted bearing, within 3 sigma, in each frame where
       it is in view and missed), and for pairs of landmarks whose bearings come within
       ``pair_bearing_deg`` in a common frame or whose points lie within ``pair_distance_m``, *merge* (the
       frame's better-fitting detection kept where both have one) and *switch* (the tails after a step
       exchanged). The move that lowers J most is applied, the moves of the tracks it touched are
       re-costed, until none lowers J (greedy descent, the zero-temperature limit of the sampler).
    3. The observation factors of the changed landmarks are replaced by those of the new tracks (new
       landmarks at their re-solved points, with the weak landmark prior), and batch Levenberg-Marquardt
       runs from the previous optimum (warm start). The round is kept when J at the new optimum is lower
       than before; otherwise the previous state is restored and the search ends.

    References
    ----------
    S. Oh, S. Russell and S. Sastry, "Markov chain Monte Carlo data association for multi-target
    tracking", IEEE Transactions on Automatic Control 54(3), 2009.
    """
    t_end = time.process_time() + params.time_budget_s
    c_fa = _fa_cost(gs, params)
    tied = set(gs.merged) | set(gs.merged.values())
    kept = 0
    used = set(gs._landmarks) | set(gs.pruned) | tied
    nid = [max([gs.assoc._next_landmark_id - 1, *used, -1]) + 1]

    def new_id():
        nid[0] += 1
        return nid[0] - 1

    J = _full_score(gs, gs._batch_graph, gs._batch, gs._sightings, params, c_fa)
    gs.track_search_scores = [J]
    for _ in range(int(params.rounds)):
        if time.process_time() >= t_end:
            break
        vals, graph = gs._batch, gs._batch_graph
        sc = _scorer(gs, vals, params)
        unpaired = {}
        for k, (o_k, s_k) in gs._raw.items():
            for o, s in zip(o_k, s_k):
                if s not in gs.assignments:
                    unpaired.setdefault(k, []).append((k, o, s))
        tracks = {lid: list(gs._sightings.get(lid, [])) for lid in gs._landmarks}
        xy = {lid: np.asarray(vals.atPoint2(L(lid)), dtype=float) for lid in tracks}
        search = _Search(sc, tracks, xy, unpaired, c_fa, params, tied)
        steps, obs, sers, cand = tracks_from_detections(gs, vals)
        search.set_births([[(steps[i], obs[i], sers[i]) for i in t.members] for t in cand])
        before = {lid: list(s) for lid, s in search.tracks.items()}
        if search.descend(new_id, t_end) == 0:
            break
        removed = [lid for lid in before if lid not in search.tracks]
        added = [lid for lid in search.tracks if lid not in before]
        drop = {L(lid) for lid in removed}
        g = gtsam.NonlinearFactorGraph()
        for i in range(graph.size()):
            f = graph.at(i)
            if f is not None and not any(key in drop for key in f.keys()):
                g.add(f)
        initial = gtsam.Values(vals)
        for key in drop:
            initial.erase(key)
        for lid in added:
            initial.insert(L(lid), gtsam.Point2(*search.xy[lid]))
            if gs.params.graph.landmark_prior_sigma_m is not None:
                g.add(gtsam.PriorFactorPoint2(L(lid), gtsam.Point2(*search.xy[lid]), gs.LANDMARK_PRIOR_NOISE))
            for k, o, _ in search.tracks[lid]:
                g.add(gs._obs_factor(k, lid, o))
        try:
            opt = gtsam.LevenbergMarquardtOptimizer(g, initial, lm).optimize()
        except RuntimeError:
            break
        J_new = _full_score(gs, g, opt, search.tracks, params, c_fa)
        gs.track_search_scores.append(J_new)
        if not J_new < J:
            break
        J = J_new
        kept += len(removed) + len(added)
        gs._batch, gs._batch_graph = opt, g
        gs._landmarks = set(search.tracks)
        gs._sightings = {lid: list(s) for lid, s in search.tracks.items()}
        gs.n_obs = {lid: len(s) for lid, s in gs._sightings.items()}
        gs.assignments = {**{s: lid for s, lid in gs.assignments.items() if lid in tied},
                          **{e[2]: lid for lid, s in search.tracks.items() for e in s}}
        gs.pruned.extend(removed)
        gs.assoc._next_landmark_id = max(gs.assoc._next_landmark_id, nid[0])
    return kept
