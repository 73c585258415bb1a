"""Gating and assignment of one frame's observations to the mapped landmarks.

Each pairing is tested by the chi-square gate on its innovation over the joint (pose, landmark) covariance;
the pairings inside their gates are assigned one-to-one by global nearest neighbour
(``scipy.optimize.linear_sum_assignment`` on the cost d2 + ln det S).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from slam._observations import Observation
from slam.association._model import chi2_ppf, predict_observation, residual, z_and_R
from slam.association._params import AssociationParams, association_noise
from slam.association._width import width_row

__all__ = ["BIG", "assign_to_map", "gate_pair", "gateable", "nearest_neighbours", "width_fallback"]

BIG = 1e12                   # cost of a forbidden pairing in an assignment matrix
MIN_GATING_RANGE_M = 0.25    # a landmark this close to the robot is not matched (bearing Jacobian ~ 1/r)


def gateable(params: AssociationParams, pose, xy) -> bool:
    """Whether a mapped landmark at ``xy`` may be gated from ``pose``: its distance d = |xy - t| lies in
    [0.25 m, 1.1 ``max_range_m``] (closer, h(x) is singular: the bearing Jacobian ~ 1 / d)."""
    d = np.asarray(xy, dtype=float) - pose[:2]
    r2 = float(d @ d)
    return MIN_GATING_RANGE_M ** 2 <= r2 <= (params.max_range_m * 1.1) ** 2


def gate_pair(params: AssociationParams, pose, P_pose, xy, P_ll, P_xl, o: Observation, probability=None,
              log_diameter=None):
    """Chi-square gate of one observation against one mapped landmark.

    Parameters
    ----------
    params : AssociationParams
    pose : ndarray, shape (3,)
    P_pose : ndarray, shape (3, 3)
        Pose covariance.
    xy, P_ll, P_xl : ndarray
        The landmark's position (2,), covariance (2, 2) and pose-landmark cross-covariance (3, 2) or None
        (taken as zero).
    o : Observation
    probability : float, optional
        The gate's chi-square probability (default ``params.gates.probability``).
    log_diameter : tuple, optional
        The landmark's ln D and its variance: with ``gates.width_sigma_log``, a bearing-only ``o`` with an
        ``angular_width`` gets its log-width row (:func:`slam.association._width.width_row`), one more
        degree of freedom. A third value, the covariance (5,) of ln D with (pose x, y, theta, l_x, l_y) (a
        back end whose state holds ln D), enters S with the rest of the joint covariance.

    Returns
    -------
    d2 : float
        The Mahalanobis distance y^T S^-1 y, S = H P H^T + R with H = [H_x, H_l] over the joint (pose,
        landmark) covariance.
    cost : float or None
        The assignment cost d2 + ln det S (-2 ln N(y; 0, S) + const), None outside the gate.
    """
    ur = params.use_range and o.has_range
    zhat, H_x, H_l = predict_observation(pose, xy, ur)
    z, R = z_and_R(o, ur)
    y = residual(z, zhat)
    sw = params.gates.width_sigma_log
    w = None if (sw is None or ur) else width_row(pose, xy, o, log_diameter, sw)
    if w is not None and len(log_diameter) > 2:                   # ln D in the back end's state
        y = np.append(y, w[0])
        H = np.zeros((2, 6))
        H[0, :3], H[0, 3:5] = H_x[0], H_l[0]
        H[1, :3], H[1, 3:5], H[1, 5] = w[1], w[2], 1.0
        P6 = np.zeros((6, 6))
        P6[:3, :3], P6[3:5, 3:5], P6[5, 5] = P_pose, P_ll, log_diameter[1]
        if P_xl is not None:
            P6[:3, 3:5], P6[3:5, :3] = P_xl, np.transpose(P_xl)
        P6[5, :5] = P6[:5, 5] = log_diameter[2]
        S = H @ P6 @ H.T + np.diag([R[0, 0], sw ** 2])                # H P H^T + R over (pose, l, ln D)
        return _gate(params, y, S, probability)
    if w is not None:                                             # the log-width row
        y, H_x, H_l = np.append(y, w[0]), np.vstack([H_x, w[1]]), np.vstack([H_l, w[2]])
        R = np.diag([R[0, 0], w[3]])
    PxlHl = (H_x @ P_xl @ H_l.T) if P_xl is not None else 0.0
    S = H_x @ P_pose @ H_x.T + H_l @ P_ll @ H_l.T + PxlHl + np.transpose(PxlHl) + R   # H P H^T + R
    return _gate(params, y, S, probability)


def _gate(params, y, S, probability):
    """(d2, cost) of an innovation y with covariance S (:func:`gate_pair`, Returns)."""
    d2 = float(y @ np.linalg.solve(S, y))                         # Mahalanobis y^T S^-1 y
    if d2 > chi2_ppf(params.gates.probability if probability is None else probability, len(y)):
        return d2, None
    return d2, d2 + math.log(np.linalg.det(S))


def _cost_matrix(params, pose, P_pose, landmarks, ids, observations, probability=None, diameters=None):
    """Assignment costs (observations x landmarks), ``BIG`` outside the gates or for a landmark that is not
    gateable; ``diameters`` {id: (ln D, variance)} for the log-width rows."""
    cost = np.full((len(observations), len(ids)), BIG)
    diameters = diameters or {}
    for j, lid in enumerate(ids):
        xy, P_ll, P_xl = landmarks[lid]
        if not gateable(params, pose, xy):
            continue                        # out of range, or so close that h(x) is singular
        for i, o in enumerate(observations):
            _, cost_ij = gate_pair(params, pose, P_pose, xy, P_ll, P_xl, o, probability, diameters.get(lid))
            if cost_ij is not None:
                cost[i, j] = cost_ij
    return cost


def assign_to_map(params: AssociationParams, pose, P_pose, landmarks: dict, ids: list, observations,
                  diameters=None):
    """Match a frame's observations to the mapped landmarks: gates, then global nearest neighbour.

    Parameters
    ----------
    params : AssociationParams
    pose : ndarray, shape (3,)
    P_pose : ndarray, shape (3, 3)
    landmarks : dict
        ``{id: (xy, P_ll, P_xl)}``.
    ids : list of int
        The landmark ids, in the order of the assignment's columns.
    observations : list of Observation
        With the association noise already applied.
    diameters : dict, optional
        Landmark id -> (ln D, variance), the log-width rows of the gates (``gates.width_sigma_log``).

    Returns
    -------
    matches : list of (observation index, landmark id)
    unmatched : list of int
        The observations left for the candidate tracks (unmatched and not set aside).
    n_aside : int
        Observations set aside as ambiguous (``gates.reject_ambiguous``).
    """
    unmatched = list(range(len(observations)))
    matches = []
    if not (ids and observations):
        return matches, unmatched, 0
    cost = _cost_matrix(params, pose, P_pose, landmarks, ids, observations, diameters=diameters)
    gated = np.sum(cost < BIG, axis=1)
    aside = set()
    if params.gates.reject_ambiguous:
        # inside two gates: which landmark it is cannot be told, so neither gets it
        aside = {int(i) for i in np.flatnonzero(gated >= 2)}
        cost[list(aside), :] = BIG
    rows, cols = linear_sum_assignment(cost)
    taken = set()
    for i, j in zip(rows, cols):
        if cost[i, j] < BIG:
            matches.append((int(i), ids[j]))
            taken.add(int(i))
    if params.gates.reject_ambiguous:
        # inside a mapped landmark's gate but not given it (another observation was closer): not a new tree
        # either, or it would start a duplicate of that landmark
        aside |= {int(i) for i in np.flatnonzero(gated >= 1) if int(i) not in taken}
    unmatched = [i for i in unmatched if i not in taken and i not in aside]
    return matches, unmatched, len(aside)


def width_fallback(params: AssociationParams, pose, P_pose, landmarks: dict, observations, unmatched, matches,
                   diameters: dict) -> list:
    """The unmatched observations whose range is too long for their width, paired with the width's range.

    Parameters
    ----------
    params : AssociationParams
        ``gates.width_ratio`` (not None) and ``gates.width_range_sigma_fraction``.
    pose, P_pose : ndarray
        Current pose (3,) and its covariance (3, 3).
    landmarks : dict
        ``{id: (xy, P_ll, P_xl)}``.
    observations : list of Observation
        With the association noise already applied.
    unmatched : list of int
        The observations :func:`assign_to_map` left over.
    matches : list of (observation index, landmark id)
        The frame's pairings so far (their landmarks are not offered again).
    diameters : dict
        Landmark id -> its diameter D, metres (landmarks without one are not offered).

    Returns
    -------
    list of (observation index, landmark id, range r_w, sigma of r_w)
        One-to-one pairings by global nearest neighbour on the cost of :func:`gate_pair`.

    Notes
    -----
    1. Candidates: unmatched observations with a range r and an angular width alpha; landmarks not paired
       this frame, with a diameter D, gateable.
    2. A pairing is tried only when alpha r > ``width_ratio`` D: the observation's range implies a trunk too
       thick for this landmark, as a base found up the trunk does (its flat-ground range metres too long,
       its width unchanged), while a farther tree has a range and width of its own.
    3. The observation with r_w = D / alpha (a cylinder of diameter D at distance d is seen under about
       D / d) and sigma ``width_range_sigma_fraction`` r_w, through the landmark's gate.
    """
    g = params.gates
    taken = {lid for _, lid in matches}
    rows = [i for i in unmatched if observations[i].has_range and observations[i].angular_width is not None]
    ids = [lid for lid in landmarks if lid not in taken and lid in diameters
           and gateable(params, pose, landmarks[lid][0])]
    if not (rows and ids):
        return []
    cost = np.full((len(rows), len(ids)), BIG)
    ranges = np.zeros((len(rows), len(ids)))
    for a, i in enumerate(rows):
        o = observations[i]
        for b, lid in enumerate(ids):
            D = diameters[lid]
            if not o.angular_width * o.range > g.width_ratio * D:        # 2. range too long for its width
                continue
            r_w = D / o.angular_width                                    # 3. the width's range
            ow = replace(o, range=r_w, sigma_range=g.width_range_sigma_fraction * r_w)
            xy, P_ll, P_xl = landmarks[lid]
            _, c = gate_pair(params, pose, P_pose, xy, P_ll, P_xl, ow)
            if c is not None:
                cost[a, b], ranges[a, b] = c, r_w
    return [(rows[int(a)], ids[int(b)], float(ranges[a, b]), g.width_range_sigma_fraction * float(ranges[a, b]))
            for a, b in zip(*linear_sum_assignment(cost)) if cost[a, b] < BIG]


def nearest_neighbours(params: AssociationParams, pose, P_pose, landmarks: dict, observations, probability=None,
                       online_gate: bool = False, diameters=None) -> list:
    """Gating and global nearest neighbour of one frame, without state (the end-of-run re-association).

    Parameters
    ----------
    params : AssociationParams
    pose : ndarray, shape (3,)
    P_pose : ndarray, shape (3, 3)
    landmarks : dict
        ``{id: (xy, P_ll, P_xl)}``.
    observations : list of Observation
    probability : float, optional
        The gate's chi-square probability (default ``gates.probability``).
    online_gate : bool
        Gate as the online association does: the association noise (:func:`association_noise`) in R and,
        with ``gates.reject_ambiguous``, an observation inside the gates of two or more landmarks gets None.
        False: the observations' own sigmas, no ambiguity rejection.
    diameters : dict, optional
        Landmark id -> (ln D, variance), the log-width rows of the gates (``gates.width_sigma_log``).

    Returns
    -------
    list
        The landmark id given to each observation, None where it is inside no gate, lost the assignment
        or (``online_gate`` with ``gates.reject_ambiguous``) was ambiguous.
    """
    out = [None] * len(observations)
    ids = list(landmarks)
    if not ids or not observations:
        return out
    pose = np.asarray(pose, dtype=float)
    gate_obs = [association_noise(o, params) for o in observations] if online_gate else list(observations)
    cost = _cost_matrix(params, pose, P_pose, landmarks, ids, gate_obs, probability, diameters)
    if online_gate and params.gates.reject_ambiguous:
        # inside two gates: which landmark it is cannot be told, so neither gets it (as assign_to_map)
        cost[np.sum(cost < BIG, axis=1) >= 2, :] = BIG
    for i, j in zip(*linear_sum_assignment(cost)):
        if cost[i, j] < BIG:
            out[int(i)] = ids[j]
    return out
