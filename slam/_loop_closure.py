"""Loop closure by map-to-map registration: recent landmarks matched to old ones as a whole.

A single frame holds one or two trees (Victoria Park) or a few bearings (the Monte Carlo), too few for a
joint test when the pose has drifted beyond the gates. The landmarks built over the last stretch of the
run are locally consistent even when the map frame has drifted: their pairwise distances are right. This
module finds the largest set of one-to-one pairs between such a recent set A and the old landmarks B that
one rigid SE(2) transform explains, and refuses it when another, different transform explains almost as
many (the repetitive structure of a tree grid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slam.association._model import chi2_ppf

__all__ = ["LoopClosureParams", "Registration", "register_landmarks", "fit_se2"]


@dataclass(frozen=True)
class LoopClosureParams:
    """Settings of the map-to-map loop-closure test (:func:`register_landmarks`, and its use in
    :class:`slam.Associator`).

    Parameters
    ----------
    distance_sigmas : float
        Pairwise compatibility: |d_A(i, i') - d_B(j, j')| <= k sigma_d, k = this (sigma_d from both pairs'
        covariances along their lines, the floor and ``distance_fraction``).
    sigma_floor_m : float
        Added (as sigma^2 I) to every landmark's covariance, metres: what a landmark covariance leaves out
        (the tree's radius, the linearisation, the local drift between sightings).
    distance_fraction : float
        Extra sigma of a pairwise distance proportional to it (local scale and bending of a drifted map),
        fraction of the distance.
    probability : float
        Chi-square test of the residuals after the SE(2) fit (dof 2n - 3), probability.
    min_pairs : int
        Fewest pairs an accepted registration has (3: two points fix an SE(2) transform, the third tests it).
    ambiguity_margin : int
        The best hypothesis must have at least this many more pairs than the best alternative (a different
        transform, ``distinct_shift_m`` / ``distinct_rotation_rad``, sharing at most one of its pairs).
    distinct_shift_m : float
        Two transforms are different when they move the centroid of the best hypothesis's A points more
        than this apart, metres...
    distinct_rotation_rad : float
        ... or differ in rotation by more than this, rad.
    search_radius_m : float
        A pair (i, j) is considered only when A_i and B_j are at most this far apart (the prior on the
        transform's size), metres; the associator widens it with the pose uncertainty
        (``search_pose_sigmas``).
    max_rotation_rad : float
        Largest rotation of an accepted transform, rad (prior on the heading drift).
    max_nodes : int
        Budget of the maximal-clique search (recursive calls); beyond it the best found so far is used.
    window_steps : int
        Associator: landmarks promoted within this many steps form the recent set A.
    old_steps : int
        Associator: landmarks not associated for more than this many steps (and not in A) form the old set B.
    every_steps : int
        Associator: the test runs every this many steps, and at every step a landmark is promoted.
    search_pose_sigmas : float
        Associator: the search radius is ``search_radius_m`` + this x the current pose's position sigma
        (largest standard deviation of its x-y covariance), so that a generous prior follows the drift.
    """

    distance_sigmas: float = 3.0
    sigma_floor_m: float = 0.2
    distance_fraction: float = 0.02
    probability: float = 0.99
    min_pairs: int = 3
    ambiguity_margin: int = 2
    distinct_shift_m: float = 1.0
    distinct_rotation_rad: float = 0.05
    search_radius_m: float = 10.0
    max_rotation_rad: float = 0.5
    max_nodes: int = 20000
    window_steps: int = 100
    old_steps: int = 100
    every_steps: int = 10
    search_pose_sigmas: float = 0.0

    def __post_init__(self):
        for name in ("distance_sigmas", "sigma_floor_m", "search_radius_m", "max_rotation_rad",
                     "distinct_shift_m", "distinct_rotation_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"LoopClosureParams.{name}: expected a finite value > 0, got {v}")
        for name in ("distance_fraction", "search_pose_sigmas"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"LoopClosureParams.{name}: expected a finite value >= 0, got {v}")
        if not 0 < self.probability < 1:
            raise ValueError(f"LoopClosureParams.probability: expected a probability in (0, 1), got "
                             f"{self.probability}")
        if int(self.min_pairs) < 2:
            raise ValueError(f"LoopClosureParams.min_pairs: expected an integer >= 2 (two pairs fix the "
                             f"transform), got {self.min_pairs}")
        for name in ("ambiguity_margin", "max_nodes", "window_steps", "old_steps", "every_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"LoopClosureParams.{name}: expected an integer >= 1, got {getattr(self, name)}")


@dataclass
class Registration:
    """Outcome of :func:`register_landmarks`.

    Attributes
    ----------
    accepted : bool
        The best hypothesis passed every test.
    pairs : ndarray, shape (n, 2), int
        (index in A, index in B) of the best hypothesis (empty when there is none).
    theta : float
        Rotation of the fitted transform B ~ R(theta) A + t, rad.
    t : ndarray, shape (2,)
        Its translation, metres.
    chi2 : float
        Sum of the squared Mahalanobis residuals at the fit (dof 2n - 3).
    n_second : int
        Pairs of the best alternative (a different transform, at most one pair shared; 0: none).
    reason : str
        Why it was refused ("" when accepted).
    """

    accepted: bool
    pairs: np.ndarray
    theta: float
    t: np.ndarray
    chi2: float
    n_second: int
    reason: str


def fit_se2(a, b, w=None):
    """Weighted least-squares rigid transform b ~ R(theta) a + t in 2-D (Kabsch / Umeyama without scale).

    Parameters
    ----------
    a, b : array_like, shape (n, 2)
        Corresponding points, n >= 2.
    w : array_like, shape (n,), optional
        Positive weights (default 1).

    Returns
    -------
    theta : float
    t : ndarray, shape (2,)

    Notes
    -----
    With weighted centroids a_bar, b_bar and H = sum w_i (a_i - a_bar)(b_i - b_bar)^T, the rotation
    maximising sum w_i (b_i - b_bar) . R (a_i - a_bar) is theta = atan2(H_01 - H_10, H_00 + H_11), and
    t = b_bar - R a_bar.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    w = np.ones(len(a)) if w is None else np.asarray(w, dtype=float)
    W = w / w.sum()
    ca, cb = W @ a, W @ b                                        # weighted centroids
    H = (W[:, None] * (a - ca)).T @ (b - cb)                    # H = sum w (a - a_bar)(b - b_bar)^T
    theta = math.atan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
    R = _rot(theta)
    return theta, cb - R @ ca                                    # t = b_bar - R a_bar


def _rot(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


def _check_set(name, xy, cov):
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"{name}: expected positions of shape (n, 2), got shape {xy.shape}")
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (len(xy), 2, 2):
        raise ValueError(f"{name} covariances: expected shape ({len(xy)}, 2, 2), got {cov.shape}")
    if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(cov))):
        raise ValueError(f"{name}: expected finite positions and covariances, got NaN or inf")
    if len(xy) and np.min(np.linalg.eigvalsh(0.5 * (cov + np.transpose(cov, (0, 2, 1))))) < -1e-12:
        raise ValueError(f"{name} covariances: expected positive semi-definite 2x2 matrices")
    return xy, cov


def _max_cliques(adj, n, budget):
    """Maximal cliques of size >= 2 of an undirected graph (Bron-Kerbosch with pivoting), within a budget
    of recursive calls. ``adj`` is a list of sets."""
    out = []
    calls = [0]

    def bk(R, P, X):
        calls[0] += 1
        if calls[0] > budget:
            return
        if not P and not X:
            if len(R) >= 2:
                out.append(R)
            return
        u = max(P | X, key=lambda v: len(adj[v] & P))          # pivot: most neighbours in P
        for v in list(P - adj[u]):
            bk(R + [v], P & adj[v], X & adj[v])
            P = P - {v}
            X = X | {v}

    bk([], set(range(n)), set())
    return out


def register_landmarks(xy_a, cov_a, xy_b, cov_b, params: LoopClosureParams = LoopClosureParams(),
                       search_radius_m: float | None = None, allowed=None) -> Registration:
    """Find the largest one-to-one pairing of landmark sets A and B consistent with one rigid SE(2) transform.

    Parameters
    ----------
    xy_a : array_like, shape (n_a, 2)
        Recent landmarks (locally consistent, possibly drifted as a whole), metres.
    cov_a : array_like, shape (n_a, 2, 2)
        Their covariances (local: relative to each other, not to the map origin), m^2.
    xy_b : array_like, shape (n_b, 2)
        Old landmarks, metres.
    cov_b : array_like, shape (n_b, 2, 2)
        Their covariances, m^2.
    params : LoopClosureParams
    search_radius_m : float, optional
        Overrides ``params.search_radius_m``: pair (i, j) only when |A_i - B_j| <= this.
    allowed : array_like of bool, shape (n_a, n_b), optional
        Pairs that may be made at all (e.g. False where A_i and B_j were seen at the same time: two trees).

    Returns
    -------
    Registration
        ``pairs`` index A and B; the transform maps A onto B.

    Notes
    -----
    1. Candidate pairs: (i, j) with |A_i - B_j| <= the search radius (and ``allowed``); every covariance gets
       ``sigma_floor_m``^2 I.
    2. Compatibility graph: pairs (i, j), (i', j') with i != i', j != j' are compatible when
       |d_A - d_B| <= k sigma_d, d_A = |A_i - A_i'|, d_B = |B_j - B_j'|,
       sigma_d^2 = u_A^T (P_i + P_i') u_A + u_B^T (P_j + P_j') u_B + (f d_B)^2 (u the unit vectors of the two
       lines, f = ``distance_fraction``), and when the rotation of line A onto line B is within
       ``max_rotation_rad`` (plus its own uncertainty, k sigma_d / d).
    3. Hypotheses: the maximal cliques of that graph (Bron-Kerbosch with pivoting; a clique is one-to-one by
       construction). For each, the weighted SE(2) fit (:func:`fit_se2`, weights 1 / trace S_i) and
       chi2 = sum r_i^T S_i^-1 r_i, r_i = B_j - (R A_i + t), S_i = R P_i R^T + P_j; the pair with the largest
       term is dropped until chi2 <= chi2_p(2n - 3) (or fewer than 2 pairs are left).
    4. Best: most pairs, then smallest chi2. Second: most pairs among the alternatives, the hypotheses that
       share at most one pair with the best and whose transform differs (``distinct_shift_m`` at the best's
       A centroid, or ``distinct_rotation_rad``); one that shares more is a variant of the best, not
       another explanation. Cliques are fitted
       largest first, and the search stops at cliques of n_best - ``ambiguity_margin`` pairs or fewer, or
       when neither they nor the best reach ``min_pairs`` (they cannot change the decision), so
       ``n_second`` is exact only above that.
    5. Accepted when the best has >= ``min_pairs`` pairs, |theta| <= ``max_rotation_rad`` and
       n_best - n_second >= ``ambiguity_margin``.

    References
    ----------
    Bailey, Nebot, Rosenblatt and Durrant-Whyte, "Data association for mobile robot navigation: a graph
    theoretic approach", ICRA 2000 (maximum common subgraph of two landmark sets); Neira, Tardos and
    Castellanos, "Linear time vehicle relocation in SLAM", ICRA 2003 (geometric constraints, the pose
    correction unknown); Umeyama, IEEE TPAMI 13(4), 1991 (the rigid fit).
    """
    if not isinstance(params, LoopClosureParams):
        raise TypeError(f"params: expected LoopClosureParams, got {type(params).__name__}")
    xy_a, cov_a = _check_set("xy_a", xy_a, cov_a)
    xy_b, cov_b = _check_set("xy_b", xy_b, cov_b)
    if allowed is not None:
        allowed = np.asarray(allowed)
        if allowed.shape != (len(xy_a), len(xy_b)) or allowed.dtype != bool:
            raise ValueError(f"allowed: expected a boolean array of shape ({len(xy_a)}, {len(xy_b)}), got "
                             f"{allowed.dtype} of shape {allowed.shape}")
    radius = params.search_radius_m if search_radius_m is None else float(search_radius_m)
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"search_radius_m: expected a finite value > 0, got {search_radius_m}")
    none = Registration(False, np.zeros((0, 2), dtype=int), 0.0, np.zeros(2), math.inf, 0, "")
    if len(xy_a) < 2 or len(xy_b) < 2:
        none.reason = f"too few landmarks (A {len(xy_a)}, B {len(xy_b)})"
        return none
    f2 = params.sigma_floor_m ** 2
    Pa = cov_a + f2 * np.eye(2)
    Pb = cov_b + f2 * np.eye(2)
    # 1. candidate pairs within the search radius
    D = np.linalg.norm(xy_a[:, None, :] - xy_b[None, :, :], axis=2)
    ia, jb = np.nonzero((D <= radius) & (True if allowed is None else allowed))
    n = len(ia)
    if n < 2:
        none.reason = f"{n} candidate pairs within {radius:.1f} m"
        return none
    # 2. pairwise compatibility, vectorised over the (n, n) node pairs
    k = params.distance_sigmas
    va = xy_a[ia][None, :, :] - xy_a[ia][:, None, :]                # A_i' - A_i
    vb = xy_b[jb][None, :, :] - xy_b[jb][:, None, :]
    dA = np.linalg.norm(va, axis=2)
    dB = np.linalg.norm(vb, axis=2)
    ua = va / np.maximum(dA, 1e-9)[..., None]
    ub = vb / np.maximum(dB, 1e-9)[..., None]
    PA = Pa[ia][:, None] + Pa[ia][None, :]                          # P_i + P_i'
    PB = Pb[jb][:, None] + Pb[jb][None, :]
    var_d = (np.einsum("...k,...kl,...l->...", ua, PA, ua) + np.einsum("...k,...kl,...l->...", ub, PB, ub)
             + (params.distance_fraction * dB) ** 2)                # sigma_d^2
    sd = np.sqrt(var_d)
    comp = np.abs(dA - dB) <= k * sd
    comp &= (ia[:, None] != ia[None, :]) & (jb[:, None] != jb[None, :])
    rot = np.arctan2(ua[..., 0] * ub[..., 1] - ua[..., 1] * ub[..., 0], np.einsum("...k,...k->...", ua, ub))
    comp &= np.abs(rot) <= params.max_rotation_rad + k * sd / np.maximum(np.minimum(dA, dB), 1e-9)
    adj = [set(np.flatnonzero(comp[u]).tolist()) for u in range(n)]
    # 3. hypotheses: maximal cliques, each fitted and tested
    hyps = []
    n_best = 0
    for clique in sorted(_max_cliques(adj, n, int(params.max_nodes)), key=len, reverse=True):
        if len(clique) <= n_best - params.ambiguity_margin or max(n_best, len(clique)) < params.min_pairs:
            break       # smaller cliques (a fit only drops pairs) cannot change the decision
        h = _fit_and_test(clique, ia, jb, xy_a, xy_b, Pa, Pb, params.probability)
        if h is not None:
            hyps.append(h)
            n_best = max(n_best, len(h[0]))
    if not hyps:
        none.reason = "no consistent hypothesis"
        return none
    # 4. best, and the best with a different transform
    hyps.sort(key=lambda h: (-len(h[0]), h[3]))
    best = hyps[0]
    nodes, theta, t, c2 = best
    c_a = xy_a[ia[nodes]].mean(axis=0)
    p_best = _rot(theta) @ c_a + t
    n_second = 0
    best_pairs = {(int(ia[u]), int(jb[u])) for u in nodes}
    for h in hyps[1:]:
        p_h = _rot(h[1]) @ c_a + h[2]
        shared = len(best_pairs & {(int(ia[u]), int(jb[u])) for u in h[0]})
        if shared <= 1 and (np.linalg.norm(p_h - p_best) > params.distinct_shift_m
                            or abs(_wrap(h[1] - theta)) > params.distinct_rotation_rad):
            n_second = len(h[0])
            break
    pairs = np.column_stack([ia[nodes], jb[nodes]]).astype(int)
    out = Registration(False, pairs, float(theta), np.asarray(t, dtype=float), float(c2), n_second, "")
    # 5. acceptance
    if len(nodes) < params.min_pairs:
        out.reason = f"{len(nodes)} pairs < min_pairs {params.min_pairs}"
    elif abs(theta) > params.max_rotation_rad:
        out.reason = f"rotation {theta:.3f} rad beyond max_rotation_rad {params.max_rotation_rad}"
    elif len(nodes) - n_second < params.ambiguity_margin:
        out.reason = f"ambiguous: {len(nodes)} pairs against {n_second} for another transform"
    else:
        out.accepted = True
    return out


def _fit_and_test(clique, ia, jb, xy_a, xy_b, Pa, Pb, probability):
    """Fit SE(2) to a clique's pairs; drop the worst pair until chi-square passes. (nodes, theta, t, chi2)."""
    nodes = list(clique)
    while len(nodes) >= 2:
        a, b = xy_a[ia[nodes]], xy_b[jb[nodes]]
        S0 = Pa[ia[nodes]] + Pb[jb[nodes]]
        theta, t = fit_se2(a, b, 1.0 / np.trace(S0, axis1=1, axis2=2))
        R = _rot(theta)
        S = np.einsum("kl,nlm,pm->nkp", R, Pa[ia[nodes]], R) + Pb[jb[nodes]]   # R P_i R^T + P_j
        r = b - (a @ R.T + t)                                         # r_i = B_j - (R A_i + t)
        terms = np.einsum("nk,nk->n", r, np.linalg.solve(S, r[..., None])[..., 0])
        c2 = float(terms.sum())
        dof = 2 * len(nodes) - 3
        if c2 <= chi2_ppf(probability, dof):
            return nodes, theta, t, c2
        nodes.pop(int(np.argmax(terms)))
    return None
