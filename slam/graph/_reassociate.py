"""End-of-run stages of the factor graph at the batch optimum: pruning and outlier rounds, the global
re-association, and the score by which the stages keep a change.

Each function takes the :class:`slam.graph.GraphSlam` after its batch step (``gs``) and the
Levenberg-Marquardt settings ``lm``, and updates its batch graph, optimum and books.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import gtsam
from gtsam.symbol_shorthand import B, L, X

from slam.association import Ray, chi2_ppf
from slam.association._width import log_diameter, log_diameter_samples
from slam._types import landmarks_to_prune, sighting_residuals
from slam.graph import _covariance as covariance

__all__ = ["prune", "global_reassociate", "score"]


def _unbiased(o, b):
    """The sighting ``o`` with its range corrected by the landmark's range bias ``b`` (r - b), for residual
    tests; unchanged without a range or a bias, or when the corrected range would not be positive."""
    if b is None or not o.has_range or not o.range - b > 0:
        return o
    return replace(o, range=o.range - b)


def prune(gs, lm):
    """Drop the landmarks :func:`slam._types.landmarks_to_prune` rejects at the batch optimum, with all
    their factors, and run the batch step again without them; then (``EndOfRunParams.outlier_rounds``) remove the
    inconsistent sightings of the kept landmarks and run the batch step again, round by round.

    Notes
    -----
    1. Residuals at the batch optimum: a sighting is inconsistent when its whitened residual
       |z - h(x_k, l_j)| / sigma exceeds ``PruneParams.outlier_sigma``.
    2. Landmarks: :func:`slam._types.landmarks_to_prune` (too few inliers, no baseline, mostly
       outliers) lose all their factors.
    3. Each round: the factors of the inconsistent sightings of the other landmarks go (their
       observations become unassigned); batch LM again from the previous optimum. A landmark left
       with too few sightings is then dropped by step 2 of the next round.
    """
    rounds = int(gs.params.end_of_run.outlier_rounds)
    for r in range(rounds + 1):
        vals = gs._batch
        poses = gs._poses_at(vals)
        lms = {lid: np.asarray(vals.atPoint2(L(lid)), dtype=float) for lid in gs._landmarks}
        bias = {lid: vals.atDouble(B(lid)) for lid in gs._biased}
        sightings = {lid: [(k, _unbiased(o, bias.get(lid))) for k, o, _ in s]
                     for lid, s in gs._sightings.items()}
        drop = landmarks_to_prune(gs.params, poses, lms, sightings, check_residuals=True)
        cut = {}                                             # lid -> steps of the sightings removed
        if r > 0:
            for lid, s in sightings.items():
                if lid in drop or not s:
                    continue
                res = sighting_residuals(poses, lms[lid], s)
                bad = {s[n][0] for n in np.flatnonzero(res > gs.params.prune.outlier_sigma)}
                if bad:
                    cut[lid] = bad
        if not drop and not cut:
            return
        aliases = {new for new, old in gs.merged.items() if old in drop}
        keys = ({L(lid) for lid in set(drop) | aliases}
                | {B(lid) for lid in set(drop) | aliases if lid in gs._biased})
        pairs = {(X(k), L(gs._factor_lid.get(serial, lid)))
                 for lid, ks in cut.items() for k, _, serial in gs._sightings[lid] if k in ks}
        graph = gtsam.NonlinearFactorGraph()
        old = gs._batch_graph
        for i in range(old.size()):
            f = old.at(i)
            if f is None:
                continue
            fk = tuple(f.keys())
            if any(k in keys for k in fk) or (len(fk) >= 2 and fk[:2] in pairs):   # (X, L[, B])
                continue
            graph.add(f)
        initial = gtsam.Values(vals)
        for k in keys:
            initial.erase(k)
        gs._batch_graph = graph
        gs._batch = gtsam.LevenbergMarquardtOptimizer(graph, initial, lm).optimize()
        for lid in drop:
            gs._landmarks.discard(lid)
            gs._biased.discard(lid)
            gs.n_obs.pop(lid, None)
            for _, _, serial in gs._sightings.pop(lid, []):
                gs.assignments.pop(serial, None)
        gs.pruned.extend(drop)
        for lid, ks in cut.items():
            keep = []
            for k, o, serial in gs._sightings[lid]:
                if k in ks:
                    gs.assignments.pop(serial, None)
                else:
                    keep.append((k, o, serial))
            gs._sightings[lid] = keep
            gs.n_obs[lid] = len(keep)
            gs.outlier_sightings_removed += len(ks)

def global_reassociate(gs, lm):
    """End-of-run global re-association at the batch optimum (``EndOfRunParams.reassociate_rounds``).

    Notes
    -----
    Each round, at the batch optimum x* with its marginals (``gtsam.Marginals``, the information
    matrix of the whole graph at x*):

    1. For every frame k and every landmark j within 1.1 x ``max_range_m`` of X(k)*: the joint
       marginal of (X(k), L(j)) rotated to world axes, and for each raw detection o of the frame
       (all of them, associated or not) the gate of :func:`slam.association.gate_pair`,
       y = z - h(x_k, l_j), S = H P H^T + R, d2 = y^T S^-1 y <= chi2_p(dim z) with
       p = ``EndOfRunParams.reassociate_gate_probability``; one-to-one per frame by ``linear_sum_assignment`` on
       d2 + ln det S (:meth:`slam.Associator.gnn`). The gate is the online stage's: R from the association
       noise (``AssociationParams.gates.sigma_*``), and with ``gates.reject_ambiguous`` a detection inside
       the gates of two or more candidate landmarks gets none. With ``gates.width_sigma_log`` each landmark's
       ln D is that of its present bearing-only sightings at x* (:func:`log_diameters_at`).
    2. The observation factors (keys (X, L)) of the batch graph are replaced by those of the new
       pairings; the prior, odometry, landmark-prior and merge factors stay.
    3. Landmarks :func:`slam._types.landmarks_to_prune` rejects on the new pairings at x* (too few
       sightings, no baseline; residuals at x*) lose their factors and their variable.
    4. Batch Levenberg-Marquardt from x*. A round that changes no pairing ends the loop.

    Step 1 uses :func:`slam.graph._covariance.banded_covariance` when the pose block is banded (the
    odometry chain; the same blocks as the dense inverse to roundoff), else
    :func:`slam.graph._covariance.dense_covariance` up to ``DENSE_MAX_UNKNOWNS`` scalar unknowns, and
    ``gtsam.Marginals.jointMarginalCovariance`` per frame beyond (the same blocks, slower per frame).

    This is the batch form of lazy data association (Haehnel, Burgard, Wegbreit and Thrun, ISRR
    2003): the smoothed estimate re-decides every pairing, and detections the online matching left
    unassigned can join the map. The map's landmarks are fixed here (none is created).
    Sightings whose factors are on a merged alias (loop closure) are left as they are.
    """
    ap = gs.params.association
    rmax2 = (ap.max_range_m * 1.1) ** 2
    aliases = set(gs.merged)
    J = score(gs, gs._batch_graph, gs._batch, len(gs.assignments))
    gs.global_scores = [J]
    for _ in range(int(gs.params.end_of_run.reassociate_rounds)):
        vals, graph = gs._batch, gs._batch_graph
        try:
            banded = covariance.banded_covariance(graph, vals)   # None: the pose block is not banded
            dense = banded is None and (covariance.n_unknowns(vals) <= covariance.DENSE_MAX_UNKNOWNS)
            if dense:
                cov, at = covariance.dense_covariance(graph, vals)
            elif banded is None:                    # large graphs: gtsam's joint marginals per frame
                marg = gtsam.Marginals(graph, vals)
        except (np.linalg.LinAlgError, RuntimeError):
            return                                  # singular at the optimum: keep it as it is
        lms = {lid: np.asarray(vals.atPoint2(L(lid)), dtype=float) for lid in gs._landmarks}
        poses = gs._poses_at(vals)
        diam = log_diameters_at(gs, poses, lms)
        new_assign = {}                             # serial -> lid
        new_sightings: dict[int, list] = {}
        fixed = {s for s in gs._factor_lid}       # sightings on a merged alias: not re-decided
        W = gs.params.end_of_run.reassociate_window_steps
        if W is not None:                           # steps of each landmark's present sightings
            seen = {lid: np.sort([k for k, _, _ in gs._sightings.get(lid, [])]) for lid in lms}
        for k, (obs, serials) in gs._raw.items():
            pose = poses[k]
            near = [lid for lid, xy in lms.items()
                    if float((xy[0] - pose[0]) ** 2 + (xy[1] - pose[1]) ** 2) <= rmax2]
            if W is not None:                       # only landmarks seen within W steps of k
                near = [lid for lid in near if seen[lid].size and
                        np.min(np.abs(seen[lid] - k)) <= W]
            free = [i for i, s in enumerate(serials) if s not in fixed]
            if not near or not free:
                continue
            Rw = covariance.body_to_world(pose[2])
            if banded is not None:
                blk = banded
            elif dense:
                blk = lambda a, b: cov[at[a], at[b]]
            else:
                try:
                    jm = marg.jointMarginalCovariance(gtsam.KeyVector([X(k)] + [L(lid) for lid in near]))
                except RuntimeError:
                    continue
                blk = jm.at
            P_pose = Rw @ blk(X(k), X(k)) @ Rw.T
            table = {lid: (lms[lid], blk(L(lid), L(lid)), Rw @ blk(X(k), L(lid))) for lid in near}
            got = gs.assoc.gnn(pose, P_pose, table, [obs[i] for i in free],
                                 gs.params.end_of_run.reassociate_gate_probability, online_gate=True,
                                 diameters=diam)
            for i, lid in zip(free, got):
                if lid is not None:
                    new_assign[serials[i]] = lid
                    new_sightings.setdefault(lid, []).append((k, obs[i], serials[i]))
        old_assign = {s: lid for s, lid in gs.assignments.items() if s not in fixed}
        changed = sum(1 for s in set(old_assign) | set(new_assign) if old_assign.get(s) != new_assign.get(s))
        gs.global_changes.append(changed)
        if changed == 0:
            return
        drop = set(landmarks_to_prune(gs.params, poses, lms,
                                      {lid: [(k, o) for k, o, _ in new_sightings.get(lid, [])] for lid in lms},
                                      check_residuals=True))
        drop_keys = {L(lid) for lid in drop} | {L(a) for a, o in gs.merged.items() if o in drop}
        g = gtsam.NonlinearFactorGraph()
        for i in range(graph.size()):
            f = graph.at(i)
            if f is None:
                continue
            fk = list(f.keys())
            if any(key in drop_keys for key in fk):
                continue
            is_obs = (len(fk) == 2 and gtsam.Symbol(fk[0]).chr() == ord("x")
                      and gtsam.Symbol(fk[1]).chr() == ord("l")
                      and gtsam.Symbol(fk[1]).index() not in aliases)
            if not is_obs:
                g.add(f)
        for lid, s in new_sightings.items():
            if lid in drop:
                continue
            for k, o, serial in s:
                g.add(gs._obs_factor(k, lid, o))
        initial = gtsam.Values(vals)
        for key in drop_keys:
            if initial.exists(key):
                initial.erase(key)
        try:
            opt = gtsam.LevenbergMarquardtOptimizer(g, initial, lm).optimize()
        except RuntimeError:
            return                                  # keep the previous optimum and pairings
        n_new = len(fixed) + sum(len(s) for lid, s in new_sightings.items() if lid not in drop)
        J_new = score(gs, g, opt, n_new)
        gs.global_scores.append(J_new)
        if not J_new < J:
            return                                  # the round does not lower the score: rejected
        J = J_new
        gs._batch, gs._batch_graph = opt, g
        for lid in drop:
            gs._landmarks.discard(lid)
        gs.pruned.extend(sorted(drop))
        keep_fixed = {s: lid for s, lid in gs.assignments.items() if s in fixed}
        gs.assignments = {**keep_fixed, **{s: lid for s, lid in new_assign.items() if lid not in drop}}
        fixed_s = {lid: [e for e in gs._sightings.get(lid, []) if e[2] in fixed] for lid in gs._landmarks}
        gs._sightings = {lid: fixed_s.get(lid, []) + new_sightings.get(lid, []) for lid in gs._landmarks}
        gs.n_obs = {lid: len(s) for lid, s in gs._sightings.items()}

def log_diameters_at(gs, poses, lms):
    """Landmark id -> (ln D, variance) of its present bearing-only sightings with a width, at poses ``poses``
    and points ``lms`` (:func:`slam.association._width.log_diameter`); None without ``gates.width_sigma_log``."""
    ap = gs.params.association
    sw = ap.gates.width_sigma_log
    if sw is None:
        return None
    out = {}
    for lid, xy in lms.items():
        rays = [Ray(k, poses[k], o, serial) for k, o, serial in gs._sightings.get(lid, [])
                if not (ap.use_range and o.has_range)]
        got = log_diameter(log_diameter_samples(xy, rays), sw)
        if got is not None:
            out[lid] = got
    return out


def score(gs, graph, values, n_paired: int) -> float:
    """J = 2 E(x) + chi2_p(1) x (detections left unpaired), p = ``EndOfRunParams.reassociate_gate_probability``, E the
    (robust) error of ``graph`` at ``values`` and ``n_paired`` the detections it pairs: the score by which
    :func:`global_reassociate` and :func:`batch_create` keep a change."""
    n_raw = sum(len(o_k) for o_k, _ in gs._raw.values())
    p = gs.params.end_of_run.reassociate_gate_probability
    return 2.0 * graph.error(values) + chi2_ppf(p, 1) * (n_raw - n_paired)
