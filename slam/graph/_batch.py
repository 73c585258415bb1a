"""End-of-run stages of the factor graph at the batch optimum that change the map: landmarks created from the
detections left unpaired, and the loop closure by joint compatibility of landmark pairs (after opening the
loops the online association closed).

Each function takes the :class:`slam.graph.GraphSlam` after its batch step (``gs``) and the
Levenberg-Marquardt settings ``lm``, and updates its batch graph, optimum and books.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import gtsam
from gtsam.symbol_shorthand import L, X

from slam.association import association_noise, chi2_ppf, landmark_pairs_jcbb
from slam.graph import _covariance as covariance
from slam.graph._reassociate import score
from slam.graph._tracks import batch_tracks

__all__ = ["batch_create", "batch_split", "batch_merge", "snapshot", "restore"]


def tracks_from_detections(gs, values):
    """The run's detections that no landmark holds grouped into batch tracks at the poses in ``values``
    (:func:`slam.graph._tracks.batch_tracks` with ``EndOfRunParams.batch_landmarks`` and the
    association's range limits, in the association noise). Returns (steps, observations, serials,
    tracks); a track's members index the three lists."""
    ap = gs.params.association
    steps, obs, sers = [], [], []
    for k, (o_k, s_k) in gs._raw.items():
        for o, s in zip(o_k, s_k):
            if s not in gs.assignments:
                steps.append(k)
                obs.append(o)
                sers.append(s)
    bp = replace(gs.params.end_of_run.batch_landmarks, max_range_m=float(ap.max_range_m),
                 min_range_m=min(float(ap.candidates.min_range_m), float(ap.max_range_m) / 2))
    ray_obs = [association_noise(o, ap) for o in obs]
    return steps, obs, sers, batch_tracks(gs._poses_at(values), steps, ray_obs, bp)

def add_tracks(gs, g, initial, tracks, nid, steps, obs, sers) -> dict:
    """Put each batch track in ``g`` / ``initial`` as a new landmark L(nid), L(nid + 1), ...: its
    triangulated point, its weak prior (``GraphParams.landmark_prior_sigma_m``) and one observation factor per member
    detection (indices into ``steps``, ``obs``, ``sers``). Returns {landmark id: [(step, observation,
    serial), ...]} of the tracks added."""
    new = {}
    for t in tracks:
        initial.insert(L(nid), gtsam.Point2(*t.xy))
        if gs.params.graph.landmark_prior_sigma_m is not None:
            g.add(gtsam.PriorFactorPoint2(L(nid), gtsam.Point2(*t.xy), gs.LANDMARK_PRIOR_NOISE))
        for i in t.members:
            g.add(gs._obs_factor(steps[i], nid, obs[i]))
        new[nid] = [(steps[i], obs[i], sers[i]) for i in t.members]
        nid += 1
    return new

def batch_create(gs, lm) -> bool:
    """Batch landmark creation from the detections left unpaired (``EndOfRunParams.batch_landmark_rounds``).

    Notes
    -----
    1. The raw detections of every frame whose serial has no landmark (neither the online association
       nor the global re-association paired them; in the association noise
       ``AssociationParams.gates.sigma_*``) are grouped at the batch optimum x* into tracks of
       one point each (:func:`slam.graph._tracks.batch_tracks`: ray voting, one sighting per
       frame, views, parallax, sigma and chi-square tests, ``EndOfRunParams.batch_landmarks`` with the
       association's range limits).
    2. Each track becomes a landmark L(j), j a new id, at its triangulated point, with the weak
       landmark prior and a bearing factor per sighting; batch LM from x*.
    3. The step is kept only if it lowers J = 2 E(x) + chi2_p(1) x (detections left unpaired), the
       score of :func:`global_reassociate`; otherwise the graph is
       left as it was.
    Returns True when landmarks were added. This creates the landmarks that the online tests kept out
    (far trees with little parallax at dead-reckoned poses, stretches where the pose drifted) from the
    smoothed trajectory, the delayed initialisation of bearing-only SLAM done in batch (Bailey, ICRA 2003).
    """
    vals, graph = gs._batch, gs._batch_graph
    steps, obs, sers, tracks = tracks_from_detections(gs, vals)
    if not tracks:
        return False
    J = score(gs, graph, vals, len(gs.assignments))
    g = gtsam.NonlinearFactorGraph(graph)
    initial = gtsam.Values(vals)
    used = {lid for lid in gs._landmarks} | set(gs.pruned) | set(gs.merged) | set(gs.merged.values())
    nid = max([gs.assoc._next_landmark_id - 1, *used, -1]) + 1
    if not hasattr(gs, "_first_batch_id"):
        gs._first_batch_id = nid                  # diagnostics: ids from here on are batch-created
    new = add_tracks(gs, g, initial, tracks, nid, steps, obs, sers)
    nid += len(new)
    try:
        opt = gtsam.LevenbergMarquardtOptimizer(g, initial, lm).optimize()
    except RuntimeError:
        return False
    J_new = score(gs, g, opt, len(gs.assignments) + sum(len(s) for s in new.values()))
    gs.batch_scores = getattr(gs, "batch_scores", []) + [(J, J_new, len(new))]
    if not J_new < J:
        return False
    gs._batch, gs._batch_graph = opt, g
    gs.assoc._next_landmark_id = max(gs.assoc._next_landmark_id, nid)
    for lid, s in new.items():
        gs._landmarks.add(lid)
        gs._sightings[lid] = list(s)
        gs.n_obs[lid] = len(s)
        for _, _, serial in s:
            gs.assignments[serial] = lid
    gs.batch_created = getattr(gs, "batch_created", 0) + len(new)
    return True

def snapshot(gs):
    return (gs._batch, gs._batch_graph, set(gs._landmarks), {k: list(v) for k, v in gs._sightings.items()},
            dict(gs.n_obs), dict(gs.assignments))

def restore(gs, state):
    (gs._batch, gs._batch_graph, gs._landmarks, gs._sightings, gs.n_obs, gs.assignments) = state

def batch_split(gs, lm) -> bool:
    """Open the loops the online association closed (before the loop closure by joint compatibility).

    Notes
    -----
    1. A landmark whose sorted sighting steps have gaps of more than ``EndOfRunParams.merge_gap_steps`` is cut
       there into visits; the first visit keeps L(j), each later visit with at least
       ``PruneParams.min_observations`` sightings becomes a landmark of a new id at L(j)'s position (its
       factors move to it, with the weak prior), a shorter one loses its factors (unpaired).
    2. Batch LM from x* gives the open optimum x_o. The closures are a joint hypothesis: if
       2 (E(x*) - E_open(x_o)) <= chi2_p(2 n) for the n landmarks added (p = ``EndOfRunParams.merge_probability``),
       they are consistent, and the split is marked not kept (``_split_kept`` False: the caller restores
       the closed graph unless the joint test of landmark pairs finds closures); otherwise the open
       graph stays, and only :func:`batch_merge` may close the loops again.
    Returns True when a landmark was split.
    """
    gs._split_kept = False
    gap = int(gs.params.end_of_run.merge_gap_steps)
    tied = set(gs.merged) | set(gs.merged.values())
    vals, graph = gs._batch, gs._batch_graph
    used = set(gs._landmarks) | set(gs.pruned) | tied
    nid = max([gs.assoc._next_landmark_id - 1, *used, -1]) + 1
    move, drop, pieces = {}, set(), {}          # (step, serial) -> new id; serials dropped; new id -> old
    for lid in sorted(gs._landmarks):
        if lid in tied:
            continue
        s = sorted(gs._sightings.get(lid, []), key=lambda e: e[0])
        if len(s) < 2:
            continue
        cuts = [i for i in range(1, len(s)) if s[i][0] - s[i - 1][0] > gap]
        if not cuts:
            continue
        bounds = [0, *cuts, len(s)]
        for a, b in zip(bounds[1:-1], bounds[2:]):
            seg = s[a:b]
            if len(seg) >= gs.params.prune.min_observations:
                pieces[nid] = lid
                for e in seg:
                    move[e[2]] = nid
                nid += 1
            else:
                drop.update(e[2] for e in seg)
    if not pieces:
        return False
    moved_pairs = {}
    for lid in gs._landmarks:
        for k, o, serial in gs._sightings.get(lid, []):
            if serial in move or serial in drop:
                moved_pairs.setdefault((X(k), L(lid)), []).append(serial)
    g = gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        fk = tuple(f.keys())
        if len(fk) == 2 and fk in moved_pairs:
            continue                            # re-added below (or dropped)
        g.add(f)
    initial = gtsam.Values(vals)
    for new, old in pieces.items():
        xy = vals.atPoint2(L(old))
        initial.insert(L(new), xy)
        if gs.params.graph.landmark_prior_sigma_m is not None:
            g.add(gtsam.PriorFactorPoint2(L(new), xy, gs.LANDMARK_PRIOR_NOISE))
    sightings = {lid: [] for lid in gs._landmarks}
    sightings.update({new: [] for new in pieces})
    for lid in gs._landmarks:
        for k, o, serial in gs._sightings.get(lid, []):
            if serial in drop:
                continue
            to = move.get(serial, lid)
            sightings[to].append((k, o, serial))
            if (X(k), L(lid)) in moved_pairs:
                g.add(gs._obs_factor(k, to, o))
    try:
        opt = gtsam.LevenbergMarquardtOptimizer(g, initial, lm).optimize()
    except RuntimeError:
        return False
    rise = 2.0 * (graph.error(vals) - g.error(opt))
    gs.batch_split_log = getattr(gs, "batch_split_log", []) + [(len(pieces), len(drop), rise)]
    gs._batch, gs._batch_graph = opt, g
    gs._landmarks = set(gs._landmarks) | set(pieces)
    gs._sightings = sightings
    gs.n_obs = {lid: len(s) for lid, s in sightings.items()}
    for serial in drop:
        gs.assignments.pop(serial, None)
    for serial, to in move.items():
        gs.assignments[serial] = to
    gs.assoc._next_landmark_id = max(gs.assoc._next_landmark_id, nid)
    gs._split_kept = rise > chi2_ppf(gs.params.end_of_run.merge_probability, 2 * len(pieces))
    return True

def batch_merge(gs, lm) -> bool:
    """Loop closure by joint compatibility of landmark pairs at the batch optimum
    (``EndOfRunParams.merge_min_pairs``).

    Notes
    -----
    1. The joint covariance of the landmarks at x* (:func:`slam.graph._covariance.banded_covariance`'s S^-1
       when the pose block is banded, else :func:`slam.graph._covariance.dense_covariance`, or
       ``gtsam.Marginals.jointMarginalCovariance`` of all of them beyond ``DENSE_MAX_UNKNOWNS``).
    2. :func:`slam.association.landmark_pairs_jcbb`: the (old, new) pairs, new first seen after old and no
       sighting of new within ``EndOfRunParams.merge_gap_steps`` of one of old, that every largest jointly
       compatible hypothesis holds, at least ``EndOfRunParams.merge_min_pairs`` of them.
    3. Each new landmark's observation factors move to its old one (its variable and prior go); batch
       LM from x*. Kept only if the error rises by at most chi2_p(2 m) / 2 for m pairs (the joint test
       on the nonlinear graph: 2 (E' - E) ~ chi2(2 m) when the pairs are right); otherwise undone.
    Landmarks tied by an online merge (``loop_closure``) are left out. Returns True when pairs merged.
    """
    vals, graph = gs._batch, gs._batch_graph
    tied = set(gs.merged) | set(gs.merged.values())
    ids = [lid for lid in sorted(gs._landmarks) if lid not in tied and gs._sightings.get(lid)]
    if len(ids) < 2:
        return False
    try:
        banded = covariance.banded_covariance(graph, vals)
        dense = banded is None and (covariance.n_unknowns(vals) <= covariance.DENSE_MAX_UNKNOWNS)
        if banded is not None:
            block = lambda a, b: banded(L(a), L(b))
        elif dense:
            cov, at = covariance.dense_covariance(graph, vals)
            block = lambda a, b: cov[at[L(a)], at[L(b)]]
        else:
            jm = gtsam.Marginals(graph, vals).jointMarginalCovariance(gtsam.KeyVector([L(i) for i in ids]))
            block = lambda a, b: jm.at(L(a), L(b))
    except (np.linalg.LinAlgError, RuntimeError):
        return False
    xy = {lid: np.asarray(vals.atPoint2(L(lid)), dtype=float) for lid in ids}
    p = gs.params
    visits = {lid: [k for k, _, _ in gs._sightings[lid]] for lid in ids}
    pairs = landmark_pairs_jcbb(xy, visits, block, p.end_of_run.merge_gap_steps, p.end_of_run.merge_probability,
                                p.end_of_run.merge_min_pairs)
    if not pairs:
        return False
    gone = {b: a for a, b in pairs}
    g = gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None or any(key in {L(b) for b in gone} for key in f.keys()):
            continue
        g.add(f)
    for b, a in gone.items():
        for k, o, _ in gs._sightings[b]:
            g.add(gs._obs_factor(k, a, o))
    initial = gtsam.Values(vals)
    for b in gone:
        initial.erase(L(b))
    try:
        opt = gtsam.LevenbergMarquardtOptimizer(g, initial, lm).optimize()
    except RuntimeError:
        return False
    rise = 2.0 * (g.error(opt) - graph.error(vals))
    gs.batch_merge_log = getattr(gs, "batch_merge_log", []) + [(list(pairs), rise)]
    if rise > chi2_ppf(p.end_of_run.merge_probability, 2 * len(pairs)):
        return False
    gs._batch, gs._batch_graph = opt, g
    for b, a in gone.items():
        moved = gs._sightings.pop(b)
        gs._sightings[a] = gs._sightings.get(a, []) + moved
        for _, _, serial in moved:
            gs.assignments[serial] = a
        gs.n_obs[a] = len(gs._sightings[a])
        gs.n_obs.pop(b, None)
        gs._landmarks.discard(b)
    gs.batch_merges = getattr(gs, "batch_merges", 0) + len(pairs)
    return True
