"""Loop closure at the end of a run by joint compatibility of landmark pairs.

At a batch optimum with its joint covariance, a landmark first seen long after another was last seen may be
the same tree seen again (a revisit the online association turned into a new landmark). One pair alone
cannot tell a revisited tree from its neighbour when the pose has drifted by a tree's spacing; several
pairs at once can: their differences share the drift, which their joint covariance carries, so a shifted
hypothesis fails the joint test where each pair passes its own (Neira and Tardos, "Data association in
stochastic mapping using the joint compatibility test", IEEE T-RA 2001, here over map landmarks instead of
one frame's observations).
"""

from __future__ import annotations

import numpy as np

from slam.association._model import chi2_ppf

__all__ = ["landmark_pairs_jcbb"]


def landmark_pairs_jcbb(xy: dict, steps: dict, block, gap_steps: int, probability: float = 0.99,
                        min_pairs: int = 3, max_rows: int = 40):
    """The largest jointly compatible set of (old, new) landmark pairs.

    Parameters
    ----------
    xy : dict
        ``{id: (2,) position}`` at the batch optimum, world frame, metres.
    steps : dict
        ``{id: sighting steps}`` of each landmark.
    block : callable
        ``block(a, b)`` -> the 2x2 cross-covariance of landmarks a and b (``block(a, a)`` the marginal).
    gap_steps : int
        A pair (a, b) is a candidate only when b is first seen after a and no sighting of b lies within
        this many steps of a sighting of a, min_ij |k_b,i - k_a,j| > ``gap_steps`` (a revisit, not one
        tree split by a short gap the re-association handles). A new landmark seen between two visits of
        an old one that the online association had closed is a candidate too.
    probability : float
        Chi-square probability of the individual gate (2 dof) and the joint test (2 m dof for m pairs).
    min_pairs : int
        Fewest pairs of an accepted hypothesis; fewer gives [].
    max_rows : int
        At most this many new landmarks (those with the fewest candidates first) enter the search.
    Returns
    -------
    list of (old id, new id)
        The pairs that every jointly compatible hypothesis of the largest size holds (a pair on which two
        such hypotheses differ is ambiguous and left out); empty when fewer than ``min_pairs`` remain.

    Notes
    -----
    1. Individual gate: d = l_b - l_a, S_ab = P_aa + P_bb - P_ab - P_ba, d^T S_ab^-1 d <= chi2_p(2).
    2. Joint test of pairs (a_1, b_1) ... (a_m, b_m): D = [d_1; ...; d_m] with
       C_ij = P_{b_i b_j} - P_{b_i a_j} - P_{a_i b_j} + P_{a_i a_j}, D^T C^-1 D <= chi2_p(2 m).
    3. Branch and bound over the new landmarks (rows), each paired with one unused old candidate or none;
       a branch is cut when it cannot reach the largest size found (at most 20000 branches). Every
       landmark takes part in at most one pair. The answer is the intersection of the hypotheses of the
       largest size.
    """
    if not 0 < probability < 1:
        raise ValueError(f"probability: expected a value in (0, 1), got {probability}")
    if int(min_pairs) < 1:
        raise ValueError(f"min_pairs: expected an integer >= 1, got {min_pairs}")
    if int(gap_steps) < 0:
        raise ValueError(f"gap_steps: expected an integer >= 0, got {gap_steps}")
    ids = sorted(xy)
    g2 = chi2_ppf(probability, 2)
    steps = {i: np.sort(np.asarray(steps[i], dtype=np.int64).reshape(-1)) for i in ids}
    if any(steps[i].size == 0 for i in ids):
        raise ValueError("steps: expected at least one sighting step per landmark")

    def separated(a, b):
        """b is a revisit candidate of a (``gap_steps``)."""
        ka, kb = steps[a], steps[b]
        if not kb[0] > ka[0]:
            return False                                    # b first seen after a
        j = np.searchsorted(ka, kb)                         # nearest sightings of a around each of b's
        lo = np.abs(kb - ka[np.maximum(j - 1, 0)])
        hi = np.abs(ka[np.minimum(j, ka.size - 1)] - kb)
        return int(np.minimum(lo, hi).min()) > gap_steps    # min_ij |k_b,i - k_a,j| > gap

    cand = {}
    for b in ids:
        for a in ids:
            if a == b or not separated(a, b):
                continue
            d = np.asarray(xy[b], float) - np.asarray(xy[a], float)
            S = block(a, a) + block(b, b) - block(a, b) - block(b, a)
            try:
                d2 = float(d @ np.linalg.solve(S, d))
            except np.linalg.LinAlgError:
                continue
            if d2 <= g2:
                cand.setdefault(b, []).append((d2, a))
    rows = sorted(cand, key=lambda b: (len(cand[b]), b))[:int(max_rows)]
    for b in rows:
        cand[b].sort()
    best = {"n": 0, "all": []}                              # the largest size, its hypotheses

    def joint_d2(H):
        D = np.concatenate([np.asarray(xy[b], float) - np.asarray(xy[a], float) for a, b in H])
        m = len(H)
        C = np.zeros((2 * m, 2 * m))
        for i, (ai, bi) in enumerate(H):
            for j, (aj, bj) in enumerate(H):
                C[2 * i:2 * i + 2, 2 * j:2 * j + 2] = block(bi, bj) - block(bi, aj) - block(ai, bj) + block(ai, aj)
        try:
            return float(D @ np.linalg.solve(C, D))
        except np.linalg.LinAlgError:
            return np.inf

    calls = [0]

    def search(r, H, used):
        calls[0] += 1
        if calls[0] > 20000:
            return
        if r == len(rows):
            n = len(H)
            if n == 0:
                return
            if n > best["n"]:
                best.update(n=n, all=[frozenset(H)])
            elif n == best["n"]:
                best["all"].append(frozenset(H))
            return
        if len(H) + (len(rows) - r) < best["n"]:
            return                                          # cannot reach the best size
        b = rows[r]
        for _, a in cand[b]:
            if a in used or b in used:
                continue
            H2 = H + [(a, b)]
            if joint_d2(H2) <= chi2_ppf(probability, 2 * len(H2)):
                search(r + 1, H2, used | {a, b})
        search(r + 1, H, used)

    search(0, [], frozenset())
    if best["n"] == 0:
        return []
    agreed = frozenset.intersection(*best["all"])
    if len(agreed) < int(min_pairs):
        return []
    return sorted(agreed, key=lambda ab: ab[1])
