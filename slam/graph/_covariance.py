"""Joint covariances of the unknowns of a factor graph at an optimum, for the end-of-run stages.

Keys: ``X(i)`` is the pose of frame i, ``L(j)`` landmark j, ``B(j)`` the range bias of landmark j.
"""

from __future__ import annotations

import numpy as np
import gtsam
from scipy.linalg import solve_triangular

__all__ = ["dense_covariance", "banded_covariance", "body_to_world", "n_unknowns", "DENSE_MAX_UNKNOWNS"]

_KEY_DIM = {"x": 3, "l": 2, "b": 1}   # tangent dimension of X(i) Pose2, L(j) Point2, B(j) double
DENSE_MAX_UNKNOWNS = 4000     # global re-association: dense covariance up to this many unknowns (128 MB), else
                              # gtsam.Marginals' joint marginal per frame
POSE_BAND_MAX = 8             # end-of-run stages: the banded covariance (banded_covariance) up to this
                              # half-bandwidth of the pose block (the odometry chain: 5), else as above
BANDED_MAX_ENTRIES = 20_000_000  # ... and up to this many (pose unknowns x other unknowns), 160 MB an array


def n_unknowns(values) -> int:
    """Number of scalar unknowns (tangent dimensions) of ``values``."""
    return sum(_KEY_DIM[chr(gtsam.Symbol(key).chr())] for key in values.keys())


def body_to_world(theta):
    """R = blockdiag(R(theta), 1): rotates a Pose2 covariance block from gtsam's body-frame tangent
    (x, y, theta) to world axes, P_world = R P_body R^T."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def dense_covariance(graph, values):
    """Covariance of all variables at ``values``: the inverse of the dense Gauss-Newton information
    matrix Lambda = J^T W J of ``graph`` linearised there (robust weights at the current residuals, as
    ``gtsam.Marginals`` does), Sigma = Lambda^-1 by Cholesky.

    Returns ``(Sigma, at)`` with ``at[key]`` the slice of a variable's rows (Pose2: body-frame tangent
    (x, y, theta), as gtsam's marginals). Dense: O(n^3) for n scalar unknowns (about 1300 for 400 poses
    and 50 landmarks: a fraction of a second, against tens of ms per ``jointMarginalCovariance`` call).
    Raises ``numpy.linalg.LinAlgError`` when Lambda is not positive definite.
    """
    ordering = gtsam.Ordering()
    at, n = {}, 0
    for key in values.keys():
        ordering.push_back(key)
        d = _KEY_DIM[chr(gtsam.Symbol(key).chr())]
        at[key] = slice(n, n + d)
        n += d
    Lam, _ = graph.linearize(values).hessian(ordering)
    C = np.linalg.cholesky(Lam)                         # Lambda = C C^T (LinAlgError if not PD)
    Ci = solve_triangular(C, np.eye(n), lower=True)     # C^-1
    return Ci.T @ Ci, at                                # Sigma = C^-T C^-1


def banded_covariance(graph, values):
    """Blocks of Sigma = Lambda^-1 without the dense inverse, for graphs whose pose block is banded.

    Lambda = J^T W J (``graph`` linearised at ``values``, robust weights at the current residuals, as
    :func:`dense_covariance` and ``gtsam.Marginals``) is ordered poses first (X(0), X(1), ... in step
    order), then the other variables (landmarks, range biases):

        Lambda = [[A, C], [C^T, D]],   A the pose block (banded: prior and odometry chain),

    and (Schur complement on the poses; Golub and Van Loan, Matrix Computations, 4.3 / 3.1.3)

        S = D - C^T A^-1 C,   Sigma_ll = S^-1,   Sigma_xl = -A^-1 C S^-1,
        Sigma_xx = A^-1 + (A^-1 C) S^-1 (A^-1 C)^T,

    with A = U^T U by banded Cholesky (``scipy.linalg.cholesky_banded``), A^-1 C by banded solves, and
    the entries of A^-1 inside the band by the selected-inversion recursion of Takahashi, Fagan and Chin
    (1973): from U Z = U^-T (lower triangular, diagonal 1 / u_ii), for i from the last row up and j in
    [i, i + p],

        Z_ij = (delta_ij / u_ii - sum_{k=i+1}^{i+p} u_ik Z_kj) / u_ii.

    Cost O(n p^2 + n m^2) for n pose unknowns, half-bandwidth p and m other unknowns, against O((n + m)^3)
    for the dense inverse, and no per-frame elimination as ``gtsam.Marginals.jointMarginalCovariance``.

    Returns
    -------
    callable or None
        ``block(a, b)`` -> the (dim a, dim b) block of Sigma for keys a, b (Pose2: body-frame tangent
        (x, y, theta), as gtsam's marginals); two different poses are not available (only the band of
        A^-1 is formed; :func:`slam.graph._reassociate.global_reassociate` needs a pose's own block). None
        when there are no poses, the pose block's half-bandwidth exceeds ``POSE_BAND_MAX`` or the pose-other blocks
        would hold more than ``BANDED_MAX_ENTRIES`` numbers (then the caller falls back to
        :func:`dense_covariance` or ``gtsam.Marginals``).

    Raises ``numpy.linalg.LinAlgError`` when A or S is not positive definite.
    """
    from scipy.linalg import cho_solve_banded, cholesky_banded
    from scipy.sparse import csc_matrix

    keys = sorted(values.keys())              # the column order of GaussianFactorGraph.sparseJacobian_
    col, n_all = {}, 0
    for key in keys:
        col[key] = n_all
        n_all += _KEY_DIM[chr(gtsam.Symbol(key).chr())]
    poses = sorted((gtsam.Symbol(k).index(), k) for k in keys if gtsam.Symbol(k).chr() == ord("x"))
    others = [k for k in keys if gtsam.Symbol(k).chr() != ord("x")]
    if not poses or POSE_BAND_MAX < 0:
        return None
    at, perm, n = {}, [], 0
    for key in [k for _, k in poses] + others:       # poses first, in step order
        d = _KEY_DIM[chr(gtsam.Symbol(key).chr())]
        at[key] = slice(n, n + d)
        perm.extend(range(col[key], col[key] + d))
        n += d
    n_x = 3 * len(poses)
    if n_x * (n - n_x) > BANDED_MAX_ENTRIES:                  # the dense (poses x others) blocks: memory
        return None
    T = np.asarray(graph.linearize(values).sparseJacobian_())   # (row, col, value), 1-based; col n+1: rhs
    r, c, v = T[0].astype(np.int64) - 1, T[1].astype(np.int64) - 1, T[2]
    keep = c < n_all
    inv = np.empty(n_all, dtype=np.int64)
    inv[np.asarray(perm)] = np.arange(n_all)
    J = csc_matrix((v[keep], (r[keep], inv[c[keep]])), shape=(int(r.max()) + 1 if r.size else 0, n_all))
    Lam = (J.T @ J).tocsr()
    A = Lam[:n_x, :n_x].tocoo()
    p = max(int(np.max(np.abs(A.row - A.col))) if A.nnz else 0, 2)
    if p > POSE_BAND_MAX:
        return None
    up = A.row <= A.col
    ab = np.zeros((p + 1, n_x))
    ab[p + A.row[up] - A.col[up], A.col[up]] = A.data[up]     # upper band storage: ab[p + i - j, j] = A_ij
    cb = cholesky_banded(ab, lower=False)                      # A = U^T U, U_ij = cb[p + i - j, j]
    Cm = Lam[:n_x, n_x:].toarray()
    D = Lam[n_x:, n_x:].toarray()
    AiC = cho_solve_banded((cb, False), Cm) if Cm.size else Cm
    S = D - Cm.T @ AiC
    if S.size:
        Ci = np.linalg.inv(np.linalg.cholesky(S))             # S = C C^T (LinAlgError if not PD)
        Sinv = Ci.T @ Ci
    else:
        Sinv = S
    W = AiC @ Sinv                                             # A^-1 C S^-1 = -Sigma_xl
    # selected inversion: zb[d, i] = Z_{i, i+d} = (A^-1)_{i, i+d}, d = 0..p
    zb = [[0.0] * (n_x + p) for _ in range(p + 1)]
    u = [[0.0] * (n_x + p) for _ in range(p + 1)]
    for d in range(p + 1):
        u[d][:n_x - d] = cb[p - d, d:].tolist()                # u[d][i] = U_{i, i+d}
    for i in range(n_x - 1, -1, -1):                           # scalar loops: p <= 8, faster than numpy here
        q = min(p, n_x - 1 - i)
        uii = u[0][i]
        ui = [u[kk][i] for kk in range(1, q + 1)]
        row = []
        for jj in range(1, q + 1):
            acc = 0.0
            for kk in range(1, q + 1):                         # Z_{i+kk, i+jj}
                acc += ui[kk - 1] * (zb[kk - jj][i + jj] if kk >= jj else zb[jj - kk][i + kk])
            row.append(-acc / uii)
        for jj in range(1, q + 1):
            zb[jj][i] = row[jj - 1]
        zb[0][i] = (1.0 / uii - sum(a * b for a, b in zip(ui, row))) / uii
    zb = np.asarray(zb)
    ar = np.arange(3)
    dd = np.abs(ar[:, None] - ar[None, :])
    mm = np.minimum(ar[:, None], ar[None, :])

    def block(a, b):
        sa, sb = at[a], at[b]
        xa, xb = sa.start < n_x, sb.start < n_x
        if xa and xb:
            if a != b:
                raise ValueError("block: two different poses are not formed by banded_covariance")
            i0 = sa.start
            Z = zb[dd[:3, :3], i0 + mm[:3, :3]]
            return Z + W[sa] @ AiC[sa].T
        if xa:
            return -W[sa, sb.start - n_x:sb.stop - n_x]
        if xb:
            return -W[sb, sa.start - n_x:sa.stop - n_x].T
        return Sinv[sa.start - n_x:sa.stop - n_x, sb.start - n_x:sb.stop - n_x]
    return block
