"""Factor-graph SLAM on gtsam: Pose2 / Point2 variables, iSAM2 while driving, batch LM at the end.

Keys: ``X(i)`` is the pose of frame i, ``L(j)`` landmark j, ``B(j)`` the range bias of landmark j when
``SlamParams.range_bias_sigma_m`` is set (``gtsam.symbol_shorthand``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import gtsam
from scipy.linalg import solve_triangular
from gtsam.symbol_shorthand import B, L, X

from slam.association import Associator, association_noise, chi2_ppf as _chi2_ppf
from slam._batch_gnc import gnc_weights
from slam._batch_landmarks import batch_tracks
from slam._batch_merge import landmark_pairs_jcbb
from slam._backend import (Estimate, SlamParams, check_odometry, compose, landmarks_to_prune, resolve_batch_stages,
                           sighting_residuals, strip_range)

__all__ = ["GraphSlam"]

MERGE_SIGMA_M = 0.05          # BetweenFactorPoint2(L(old), L(new), 0): two landmarks found to be one tree
_KEY_DIM = {"x": 3, "l": 2, "b": 1}   # tangent dimension of X(i) Pose2, L(j) Point2, B(j) double
DENSE_MAX_UNKNOWNS = 4000     # global re-association: dense covariance up to this many unknowns (128 MB), else
                              # gtsam.Marginals' joint marginal per frame
POSE_BAND_MAX = 8             # end-of-run stages: the banded covariance (_banded_covariance) up to this
                              # half-bandwidth of the pose block (the odometry chain: 5), else as above
BANDED_MAX_ENTRIES = 20_000_000  # ... and up to this many (pose unknowns x other unknowns), 160 MB an array
MERGE_EXTRA_UPDATES = 3       # iSAM2 updates after a merge (a loop closure moves many poses far)


def _odometry_noise(Q):
    """Gaussian noise of a BetweenFactorPose2 from the 3x3 covariance of (dx, dy, dtheta)."""
    if np.count_nonzero(Q - np.diag(np.diag(Q))) == 0:
        return gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(np.diag(Q)))
    return gtsam.noiseModel.Gaussian.Covariance(Q)


def _unbiased(o, b):
    """The sighting ``o`` with its range corrected by the landmark's range bias ``b`` (r - b), for residual
    tests; unchanged without a range or a bias, or when the corrected range would not be positive."""
    if b is None or not o.has_range or not o.range - b > 0:
        return o
    return replace(o, range=o.range - b)


def _body_to_world(theta):
    """R = blockdiag(R(theta), 1): rotates a Pose2 covariance block from gtsam's body-frame tangent
    (x, y, theta) to world axes, P_world = R P_body R^T."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _dense_covariance(graph, values):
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


def _banded_covariance(graph, values):
    """Blocks of Sigma = Lambda^-1 without the dense inverse, for graphs whose pose block is banded.

    Lambda = J^T W J (``graph`` linearised at ``values``, robust weights at the current residuals, as
    :func:`_dense_covariance` and ``gtsam.Marginals``) is ordered poses first (X(0), X(1), ... in step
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
        A^-1 is formed; :meth:`GraphSlam._global_reassociate` needs a pose's own block). None when there
        are no poses, the pose block's half-bandwidth exceeds ``POSE_BAND_MAX`` or the pose-other blocks
        would hold more than ``BANDED_MAX_ENTRIES`` numbers (then the caller falls back to
        :func:`_dense_covariance` or ``gtsam.Marginals``).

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
                raise ValueError("block: two different poses are not formed by _banded_covariance")
            i0 = sa.start
            Z = zb[dd[:3, :3], i0 + mm[:3, :3]]
            return Z + W[sa] @ AiC[sa].T
        if xa:
            return -W[sa, sb.start - n_x:sb.stop - n_x]
        if xb:
            return -W[sb, sa.start - n_x:sa.stop - n_x].T
        return Sinv[sa.start - n_x:sa.stop - n_x, sb.start - n_x:sb.stop - n_x]
    return block


class GraphSlam:
    """gtsam back end (``make_backend("gtsam", ...)``).

    Parameters
    ----------
    params : SlamParams
    landmark_ids : iterable of int, optional
        Known association: allowed landmark ids.

    Notes
    -----
    The graph is built step by step:

    1. ``PriorFactorPose2(X(0), initial_pose, PRIOR_NOISE)`` anchors the map frame.
    2. ``predict``: ``BetweenFactorPose2(X(k), X(k+1), odometry, ODOMETRY_NOISE)``, initial value
       X(k+1) = X(k) (+) odometry.
    3. ``update``: association (:class:`slam.Associator`, gating with the iSAM2 joint marginal of the
       current pose and the landmarks in range); a matched observation adds
       ``BearingFactor2D(X(k), L(j), bearing, OBS_NOISE)`` (``BearingRangeFactor2D`` with a range), with
       OBS_NOISE = Huber(k = ``huber_k``) on the observation's sigma(s) so one wrong bearing cannot drag
       the map; a landmark enters only when its candidate track is triangulable (several views with
       parallax, or a range), with its triangulated initial value and a factor for each of its sightings,
       so the linear system never has an unconstrained landmark (no IndeterminantLinearSystemException);
       a weak ``PriorFactorPoint2`` (``landmark_prior_sigma_m``) keeps it so if its sightings later prove
       inconsistent.
    4. iSAM2 updates once per frame (every ``isam_every_steps`` frames in known-association mode, which
       needs no estimate to associate).
    5. ``finalize``: batch Levenberg-Marquardt over the whole graph, started from the iSAM2 estimate.
    Marginal covariances come from iSAM2 (or from ``gtsam.Marginals`` after the batch step).

    With ``range_bias_sigma_m`` (off by default) a sighting with a range enters as two factors,
    ``BearingFactor2D`` and ``RangeFactorWithTransformBias2D(X(k), L(j), B(j))``: the range is predicted as
    |l_j - t_k| + b_j with one bias b_j per landmark, ``PriorFactorDouble(B(j), 0, RANGE_BIAS_PRIOR)``.
    A detector that places a tree's base consistently off (its foot joined with its shadow, the base found
    up the trunk) biases all of that tree's flat-ground ranges by about the same metres; as noise, such a
    bias pulls every pose that sees the tree, as a nuisance variable it is absorbed where the views'
    parallax can tell it from the landmark's depth. For the gate, a landmark is moved along the ray by its
    bias (its apparent position) and its covariance widened by sigma_b^2 along the ray.

    With ``batch_landmark_rounds`` (session 8), after the global re-association ``finalize`` also creates
    landmarks from the detections left unpaired (:meth:`_batch_create`) and, with ``batch_merge_min_pairs``,
    closes loops by the joint compatibility of landmark pairs (:meth:`_batch_merge`), optionally after
    opening the loops the online association closed (:meth:`_batch_split`), each round followed by the
    global re-association again.

    With ``association.loop_closure`` the associator may report merges (recent id -> old id, a loop closed by
    map registration). A merge adds ``BetweenFactorPoint2(L(old), L(new), (0, 0), MERGE_NOISE)`` (sigma
    ``MERGE_SIGMA_M``): L(new) keeps its factors and is tied to L(old); L(new) is no longer handed to the
    associator, its sightings, ``n_obs`` and ``assignments`` move to the old id, and the outputs show one
    landmark. iSAM2 then runs ``MERGE_EXTRA_UPDATES`` more updates (relinearisation after the jump).
    """

    def __init__(self, params: SlamParams, landmark_ids=None):
        params = resolve_batch_stages(params)          # the batch stages' None: by the stream (session 10)
        self.params = params
        self.assoc = Associator(params.association, landmark_ids)
        self.PRIOR_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(params.prior_sigmas, dtype=float))
        if params.robust_kernel == "geman_mcclure":
            self.ROBUST_KERNEL = gtsam.noiseModel.mEstimator.GemanMcClure.Create(params.geman_mcclure_c)
        else:
            self.ROBUST_KERNEL = gtsam.noiseModel.mEstimator.Huber.Create(params.huber_k)    # robust kernel
        if params.landmark_prior_sigma_m is not None:
            self.LANDMARK_PRIOR_NOISE = gtsam.noiseModel.Isotropic.Sigma(2, params.landmark_prior_sigma_m)
        if params.range_bias_sigma_m is not None:
            self.RANGE_BIAS_PRIOR = gtsam.noiseModel.Isotropic.Sigma(1, params.range_bias_sigma_m)
        self._biased: set[int] = set()                  # landmarks with a range-bias variable B(j)
        isam_params = gtsam.ISAM2Params()
        isam_params.setRelinearizeThreshold(params.relinearize_threshold)
        isam_params.relinearizeSkip = params.relinearize_skip
        isam_params.setFactorization(params.factorization)
        self.isam = gtsam.ISAM2(isam_params)
        self.step = 0
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        p0 = gtsam.Pose2(*(float(v) for v in params.initial_pose))
        self._new_factors.add(gtsam.PriorFactorPose2(X(0), p0, self.PRIOR_NOISE))   # 1. prior on X(0)
        self._new_values.insert(X(0), p0)
        self._current = p0                         # latest estimate of X(step)
        self._landmarks: set[int] = set()
        self.n_obs: dict[int, int] = {}
        self.serial = 0
        self._odo = np.asarray(params.initial_pose, dtype=float).copy()   # dead-reckoned pose
        self.assignments: dict[int, int] = {}
        self._since_flush = 0
        self._batch: gtsam.Values | None = None
        self._batch_graph = None
        self._sightings: dict[int, list] = {}          # landmark id -> [(step, Observation, serial)]
        self.pruned: list[int] = []                     # landmarks dropped by finalize()
        self.outlier_sightings_removed = 0              # sightings cut by finalize() (outlier_rounds)
        self.MERGE_NOISE = gtsam.noiseModel.Isotropic.Sigma(2, MERGE_SIGMA_M)
        self.merged: dict[int, int] = {}                # recent id -> old id (loop closure by registration)
        self._factor_lid: dict[int, int] = {}           # serial -> L(j) its factor is on, when j was merged
        self._remove: list[int] = []                    # iSAM2 factor indices to remove at the next flush
        self._raw: dict[int, tuple] = {}                # step -> (observations, serials), reassociate_rounds
        self.global_changes: list[int] = []             # pairings changed per global re-association round
        self.gnc_rejected = 0                           # pairings the end-of-run GNC removed (batch_gnc)

    # ---------------------------------------------------------------- helpers
    def _flush(self):
        if self._new_factors.size() == 0 and self._new_values.size() == 0 and not self._remove:
            return
        self.isam.update(self._new_factors, self._new_values, self._remove)
        self._remove = []
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._current = self.isam.calculateEstimatePose2(X(self.step))
        self._since_flush = 0

    def _obs_noise(self, o):
        if o.has_range:
            base = gtsam.noiseModel.Diagonal.Sigmas(np.array([o.sigma_bearing, o.sigma_range]))
        else:
            base = gtsam.noiseModel.Isotropic.Sigma(1, o.sigma_bearing)
        return gtsam.noiseModel.Robust.Create(self.ROBUST_KERNEL, base)            # OBS_NOISE: Huber on sigma(s)

    def _obs_factor(self, step, lid, o, robust: bool = True):
        noise = self._obs_noise(o) if robust else self._obs_noise(o).noise()     # plain Gaussian for GNC
        if o.has_range:
            return gtsam.BearingRangeFactor2D(X(step), L(lid), gtsam.Rot2(o.bearing), o.range, noise)
        return gtsam.BearingFactor2D(X(step), L(lid), gtsam.Rot2(o.bearing), noise)

    def _add_obs_factors(self, step, lid, o, serial=None):
        """Add the factor(s) of one sighting to the pending graph: :meth:`_obs_factor`, or with
        ``range_bias_sigma_m`` and a range, a bearing factor and a range factor with the landmark's bias
        B(j) (created at its first ranged sighting, with its prior)."""
        if self.params.range_bias_sigma_m is None or not o.has_range:
            self._new_factors.add(self._obs_factor(step, lid, o))
            return
        if lid not in self._biased:
            self._biased.add(lid)
            self._new_values.insert(B(lid), 0.0)
            self._new_factors.add(gtsam.PriorFactorDouble(B(lid), 0.0, self.RANGE_BIAS_PRIOR))   # b_j ~ N(0, s_b^2)
        b_noise = gtsam.noiseModel.Robust.Create(self.ROBUST_KERNEL, gtsam.noiseModel.Isotropic.Sigma(1, o.sigma_bearing))
        r_noise = gtsam.noiseModel.Robust.Create(self.ROBUST_KERNEL, gtsam.noiseModel.Isotropic.Sigma(1, o.sigma_range))
        self._new_factors.add(gtsam.BearingFactor2D(X(step), L(lid), gtsam.Rot2(o.bearing), b_noise))
        self._new_factors.add(gtsam.RangeFactorWithTransformBias2D(X(step), L(lid), B(lid), o.range, r_noise,
                                                                   gtsam.Pose2()))   # r = |l - t| + b

    def _pose_array(self, pose):
        return np.array([pose.x(), pose.y(), pose.theta()])

    def _poses_at(self, values) -> np.ndarray:
        """(step + 1, 3) array of the poses X(0..step) in ``values`` (x, y, theta)."""
        return np.array([self._pose_array(values.atPose2(X(i))) for i in range(self.step + 1)])

    # ---------------------------------------------------------------- interface
    def predict(self, odometry, covariance=None) -> None:
        """Add the next pose with its odometry factor."""
        u, Q_u = check_odometry(odometry, covariance)
        if Q_u is None:
            Q_u = self.params.odometry.covariance(u)
        self._odo = compose(self._odo, u)
        self.assoc.motion(self._odo, Q_u)               # drift model of the candidate tracks
        delta = gtsam.Pose2(float(u[0]), float(u[1]), float(u[2]))
        ODOMETRY_NOISE = _odometry_noise(Q_u)
        self._new_factors.add(gtsam.BetweenFactorPose2(X(self.step), X(self.step + 1), delta,
                                                       ODOMETRY_NOISE))        # 2. odometry factor
        self._current = self._current.compose(delta)                          # X(k+1) = X(k) (+) u
        self.step += 1
        self._new_values.insert(X(self.step), self._current)
        self._since_flush += 1
        self._batch = None

    def _landmark_table(self, k=None):
        """Joint marginals of pose X(k) (default: the current one) and the landmarks in range of it.

        Returns ``({id: (xy, P_ll, P_xl)}, P_pose)`` in world axes (gtsam's Pose2 covariance is in the
        body frame: its blocks are rotated by :func:`_body_to_world`), or ``({}, None)`` when no landmark
        is in range.
        """
        current = k is None
        k = self.step if current else k
        pose = self._pose_array(self._current if current else self.isam.calculateEstimatePose2(X(k)))
        rmax = self.params.association.max_range_m * 1.1
        near = []
        for lid in self._landmarks:
            xy = self.isam.calculateEstimatePoint2(L(lid))
            if np.hypot(xy[0] - pose[0], xy[1] - pose[1]) <= rmax:
                near.append((lid, np.asarray(xy, dtype=float)))
        if not near:
            return {}, None
        keys = gtsam.KeyVector([X(k)] + [L(lid) for lid, _ in near])
        jm = self.isam.jointMarginalCovariance(keys)
        Rw = _body_to_world(pose[2])
        P_pose = Rw @ jm.at(X(k), X(k)) @ Rw.T          # Pose2 covariance: body -> world axes
        table = {}
        var_b = None if self.params.range_bias_sigma_m is None else self.params.range_bias_sigma_m ** 2
        for lid, xy in near:
            P_ll = jm.at(L(lid), L(lid))
            if var_b is not None and lid in self._biased:
                d = xy - pose[:2]
                u = d / max(float(np.hypot(*d)), 1e-9)
                xy = xy + self.isam.calculateEstimateDouble(B(lid)) * u     # apparent point: range |l - t| + b
                P_ll = P_ll + var_b * np.outer(u, u)                        # the prior's variance, an upper bound
            table[lid] = (xy, P_ll, Rw @ jm.at(X(k), L(lid)))
        return table, P_pose

    def update(self, observations) -> list:
        """Associate one frame and add its factors; return the landmark id of each observation."""
        obs = strip_range(observations, self.params.use_range)
        serials = list(range(self.serial, self.serial + len(obs)))
        self.serial += len(obs)
        out = [None] * len(obs)
        if obs:
            if self.params.association.mode == "auto":
                self._flush()
                table, P_pose = self._landmark_table()        # world axes
                if P_pose is None:
                    P_pose = np.zeros((3, 3))
            else:
                table = {lid: (None, None, None) for lid in self._landmarks}
                P_pose = np.zeros((3, 3))
            pose = self._pose_array(self._current)
            mapq = None
            if self.params.association.mode == "auto" and self.params.association.loop_closure is not None:
                mapq = self._map_landmarks
            res = self.assoc.associate(self.step, pose, P_pose, table, obs, serials, self._odo, mapq)
            for i, lid in res.matches:
                self._add_obs_factors(self.step, lid, obs[i], serials[i])        # 3. observation factor
                self._sightings.setdefault(lid, []).append((self.step, obs[i], serials[i]))
                out[i] = lid
                self.n_obs[lid] = self.n_obs.get(lid, 0) + 1
                self.assignments[serials[i]] = lid
            for nl in res.new_landmarks:
                if nl.landmark_id in self._landmarks:
                    continue
                self._new_values.insert(L(nl.landmark_id), gtsam.Point2(*nl.xy))  # triangulated L(j)
                if self.params.landmark_prior_sigma_m is not None:
                    self._new_factors.add(gtsam.PriorFactorPoint2(L(nl.landmark_id), gtsam.Point2(*nl.xy),
                                                                  self.LANDMARK_PRIOR_NOISE))
                for r in nl.rays:
                    self._add_obs_factors(r.step, nl.landmark_id, r.observation, r.serial)
                    self._sightings.setdefault(nl.landmark_id, []).append((r.step, r.observation, r.serial))
                    self.assignments[r.serial] = nl.landmark_id
                    if r.step == self.step:
                        out[serials.index(r.serial)] = nl.landmark_id
                self._landmarks.add(nl.landmark_id)
                self.n_obs[nl.landmark_id] = len(nl.rays)
            if res.merges:
                self._merge(res.merges, out, serials)
        if (obs and (self.params.reassociate_rounds > 0 or self.params.batch_landmark_rounds > 0)
                and self.params.association.mode == "auto"):
            self._raw[self.step] = (obs, serials)
        if self.params.association.mode == "auto" or self._since_flush >= self.params.isam_every_steps:
            self._flush()
        self._batch = None
        return out

    def _map_landmarks(self):
        """{id: xy} of every landmark in the map (iSAM2's current estimate), for the loop-closure test."""
        est = self.isam.calculateEstimatePoint2
        out = {}
        for lid in self._landmarks:
            if self._new_values.exists(L(lid)):
                out[lid] = np.asarray(self._new_values.atPoint2(L(lid)), dtype=float)
            else:
                out[lid] = np.asarray(est(L(lid)), dtype=float)
        return out

    def _merge(self, merges, out, serials):
        """Apply the associator's merges: tie L(new) to L(old), and count its sightings as the old one's."""
        for new, old in merges:
            if new not in self._landmarks or old not in self._landmarks:
                continue
            self._new_factors.add(gtsam.BetweenFactorPoint2(L(old), L(new), gtsam.Point2(0.0, 0.0),
                                                            self.MERGE_NOISE))        # l_new - l_old = 0
            self._landmarks.discard(new)
            self.merged[new] = old
            for k, o, serial in self._sightings.pop(new, []):
                self._factor_lid.setdefault(serial, new)
                self._sightings.setdefault(old, []).append((k, o, serial))
                self.assignments[serial] = old
            self.n_obs[old] = self.n_obs.get(old, 0) + self.n_obs.pop(new, 0)
            for i, lid in enumerate(out):
                if lid == new:
                    out[i] = old
        self._flush()
        for _ in range(MERGE_EXTRA_UPDATES):
            self.isam.update()
        self._current = self.isam.calculateEstimatePose2(X(self.step))

    def finalize(self) -> None:
        """Flush iSAM2, then (``final_batch``) batch Levenberg-Marquardt from its estimate."""
        self._flush()
        if not self.params.final_batch:
            return
        graph = self.isam.getFactorsUnsafe()
        initial = self.isam.calculateEstimate()
        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(self.params.lm_max_iterations)
        lm.setRelativeErrorTol(1e-8)
        lm.setAbsoluteErrorTol(1e-8)
        if self.params.factorization == "QR":
            lm.setLinearSolverType("MULTIFRONTAL_QR")
        self._batch_graph = graph
        self._batch = gtsam.LevenbergMarquardtOptimizer(graph, initial, lm).optimize()
        if self.params.association.mode == "auto":
            self._prune(lm)
            gnc = self.params.batch_gnc
            if gnc is not None and gnc.stage in ("start", "both") and not self._biased:
                self._gnc_reject(lm)
            if self.params.batch_remap and not self._biased and not self.merged:
                self._batch_remap(lm)
            if self.params.reassociate_rounds > 0 and not self._biased:
                self._global_reassociate(lm)
            if not self._biased:
                for _ in range(int(self.params.batch_landmark_rounds)):
                    created = self._batch_create(lm)
                    merged = False
                    if self.params.batch_merge_min_pairs > 0:
                        state = self._snapshot()
                        split = self.params.batch_merge_split and self._batch_split(lm)
                        if split and not self._split_kept:
                            self._restore(state)        # the online closures are consistent: kept
                            split = False
                        merged = self._batch_merge(lm) or split
                    if not (created or merged):
                        break
                    if self.params.reassociate_rounds > 0:
                        self._global_reassociate(lm)
            if gnc is not None and gnc.stage in ("end", "both") and not self._biased:
                self._gnc_reject(lm)

    def _gnc_reject(self, lm) -> int:
        """Reject online pairings by graduated non-convexity at the batch optimum (``SlamParams.batch_gnc``).

        Notes
        -----
        1. The batch graph is rebuilt with each sighting's observation factor under its plain Gaussian noise
           (:meth:`_obs_factor` without the kernel); every other factor (prior, odometry, landmark priors,
           merges, sightings on a merged alias) is a known inlier.
        2. :func:`slam._batch_gnc.gnc_weights` from the Huber optimum (Yang, Antonante, Tzoumas and Carlone,
           RA-L 2020): the sightings whose weight ends below ``weight_threshold`` lose their pairing (the
           detection is unassigned again, so the global re-association and the batch creation may place it).
        3. The batch graph keeps the other factors with the usual kernel; batch LM from the previous optimum,
           then :meth:`_prune` (landmarks left with too few consistent sightings are dropped).

        Returns the number of pairings removed (0 also when GNC fails: the optimum is kept).
        """
        gp = self.params.batch_gnc
        aliases = set(self.merged)
        graph = self._batch_graph
        plain = gtsam.NonlinearFactorGraph()
        inliers, owner = [], {}                         # factor index in plain -> (lid, serial)
        for i in range(graph.size()):
            f = graph.at(i)
            if f is None:
                continue
            fk = list(f.keys())
            is_obs = (len(fk) == 2 and gtsam.Symbol(fk[0]).chr() == ord("x")
                      and gtsam.Symbol(fk[1]).chr() == ord("l")
                      and gtsam.Symbol(fk[1]).index() not in aliases)
            if not is_obs:
                inliers.append(plain.size())
                plain.add(f)
        fixed = set(self._factor_lid)                   # sightings on a merged alias: left as they are
        for lid in sorted(self._landmarks):
            for k, o, serial in self._sightings.get(lid, []):
                if serial in fixed:
                    continue
                owner[plain.size()] = (lid, serial)
                plain.add(self._obs_factor(k, lid, o, robust=False))
        if not owner:
            return 0
        try:
            _, weights = gnc_weights(plain, self._batch, inliers, gp, lm)
        except RuntimeError:
            return 0
        out = {owner[i] for i in owner if float(weights[i]) < gp.weight_threshold}
        self.gnc_rejected = len(out)
        if not out:
            return 0
        out_serials = {serial for _, serial in out}
        g = gtsam.NonlinearFactorGraph()
        for i in inliers:
            g.add(plain.at(i))
        for lid in sorted(self._landmarks):
            keep = []
            for k, o, serial in self._sightings.get(lid, []):
                if serial in out_serials:
                    self.assignments.pop(serial, None)
                    continue
                keep.append((k, o, serial))
                if serial not in fixed:
                    g.add(self._obs_factor(k, lid, o))
            self._sightings[lid] = keep
            self.n_obs[lid] = len(keep)
        for i in range(graph.size()):                   # the aliases' sightings, as they were
            f = graph.at(i)
            if f is None:
                continue
            fk = list(f.keys())
            if (len(fk) == 2 and gtsam.Symbol(fk[0]).chr() == ord("x") and gtsam.Symbol(fk[1]).chr() == ord("l")
                    and gtsam.Symbol(fk[1]).index() in aliases):
                g.add(f)
        try:
            opt = gtsam.LevenbergMarquardtOptimizer(g, gtsam.Values(self._batch), lm).optimize()
        except RuntimeError:
            return 0
        self._batch, self._batch_graph = opt, g
        self._prune(lm)
        return len(out)

    def _prune(self, lm):
        """Drop the landmarks :func:`slam._backend.landmarks_to_prune` rejects at the batch optimum, with all
        their factors, and run the batch step again without them; then (``outlier_rounds``) remove the
        inconsistent sightings of the kept landmarks and run the batch step again, round by round.

        Notes
        -----
        1. Residuals at the batch optimum: a sighting is inconsistent when its whitened residual
           |z - h(x_k, l_j)| / sigma exceeds ``prune_outlier_sigma``.
        2. Landmarks: :func:`slam._backend.landmarks_to_prune` (too few inliers, no baseline, mostly
           outliers) lose all their factors.
        3. Each round: the factors of the inconsistent sightings of the other landmarks go (their
           observations become unassigned); batch LM again from the previous optimum. A landmark left
           with too few sightings is then dropped by step 2 of the next round.
        """
        rounds = int(self.params.outlier_rounds)
        for r in range(rounds + 1):
            vals = self._batch
            poses = self._poses_at(vals)
            lms = {lid: np.asarray(vals.atPoint2(L(lid)), dtype=float) for lid in self._landmarks}
            bias = {lid: vals.atDouble(B(lid)) for lid in self._biased}
            sightings = {lid: [(k, _unbiased(o, bias.get(lid))) for k, o, _ in s]
                         for lid, s in self._sightings.items()}
            drop = landmarks_to_prune(self.params, poses, lms, sightings, check_residuals=True)
            cut = {}                                             # lid -> steps of the sightings removed
            if r > 0:
                for lid, s in sightings.items():
                    if lid in drop or not s:
                        continue
                    res = sighting_residuals(poses, lms[lid], s)
                    bad = {s[n][0] for n in np.flatnonzero(res > self.params.prune_outlier_sigma)}
                    if bad:
                        cut[lid] = bad
            if not drop and not cut:
                return
            aliases = {new for new, old in self.merged.items() if old in drop}
            keys = ({L(lid) for lid in set(drop) | aliases}
                    | {B(lid) for lid in set(drop) | aliases if lid in self._biased})
            pairs = {(X(k), L(self._factor_lid.get(serial, lid)))
                     for lid, ks in cut.items() for k, _, serial in self._sightings[lid] if k in ks}
            graph = gtsam.NonlinearFactorGraph()
            old = self._batch_graph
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
            self._batch_graph = graph
            self._batch = gtsam.LevenbergMarquardtOptimizer(graph, initial, lm).optimize()
            for lid in drop:
                self._landmarks.discard(lid)
                self._biased.discard(lid)
                self.n_obs.pop(lid, None)
                for _, _, serial in self._sightings.pop(lid, []):
                    self.assignments.pop(serial, None)
            self.pruned.extend(drop)
            for lid, ks in cut.items():
                keep = []
                for k, o, serial in self._sightings[lid]:
                    if k in ks:
                        self.assignments.pop(serial, None)
                    else:
                        keep.append((k, o, serial))
                self._sightings[lid] = keep
                self.n_obs[lid] = len(keep)
                self.outlier_sightings_removed += len(ks)

    def _global_reassociate(self, lm):
        """End-of-run global re-association at the batch optimum (``SlamParams.reassociate_rounds``).

        Notes
        -----
        Each round, at the batch optimum x* with its marginals (``gtsam.Marginals``, the information
        matrix of the whole graph at x*):

        1. For every frame k and every landmark j within 1.1 x ``max_range_m`` of X(k)*: the joint
           marginal of (X(k), L(j)) rotated to world axes, and for each raw detection o of the frame
           (all of them, associated or not) the gate of :func:`slam.association.gate_pair`,
           y = z - h(x_k, l_j), S = H P H^T + R, d2 = y^T S^-1 y <= chi2_p(dim z) with
           p = ``reassociate_gate_probability``; one-to-one per frame by ``linear_sum_assignment`` on
           d2 + ln det S (:meth:`slam.Associator.gnn`). With ``reassociate_online_gate`` (default) the gate
           is the online stage's: R from the association noise (``AssociationParams.gates.sigma_*``), and
           with ``reject_ambiguous`` a detection inside
           the gates of two or more candidate landmarks gets none.
        2. The observation factors (keys (X, L)) of the batch graph are replaced by those of the new
           pairings; the prior, odometry, landmark-prior and merge factors stay.
        3. Landmarks :func:`slam._backend.landmarks_to_prune` rejects on the new pairings at x* (too few
           sightings, no baseline; residuals at x*) lose their factors and their variable.
        4. Batch Levenberg-Marquardt from x*. A round that changes no pairing ends the loop.

        Step 1 uses :func:`_banded_covariance` when the pose block is banded (the odometry chain; session
        10: the same blocks to roundoff, Monte Carlo seeds 0..29 and Victoria Park with the full stage set
        gave the same pairings), else :func:`_dense_covariance` up to ``DENSE_MAX_UNKNOWNS`` scalar
        unknowns, and ``gtsam.Marginals.jointMarginalCovariance`` per frame beyond (the same blocks,
        slower per frame).

        This is the batch form of lazy data association (Haehnel, Burgard, Wegbreit and Thrun, ISRR
        2003): the smoothed estimate re-decides every pairing, and detections the online matching left
        unassigned can join the map. The map's landmarks are fixed here (none is created).
        Sightings whose factors are on a merged alias (loop closure) are left as they are.
        """
        ap = self.params.association
        rmax2 = (ap.max_range_m * 1.1) ** 2
        aliases = set(self.merged)
        J = self._score(self._batch_graph, self._batch, len(self.assignments))
        self.global_scores = [J]
        for _ in range(int(self.params.reassociate_rounds)):
            vals, graph = self._batch, self._batch_graph
            try:
                banded = _banded_covariance(graph, vals)   # None: the pose block is not banded
                dense = banded is None and (sum(_KEY_DIM[chr(gtsam.Symbol(key).chr())] for key in vals.keys())
                                            <= DENSE_MAX_UNKNOWNS)
                if dense:
                    cov, at = _dense_covariance(graph, vals)
                elif banded is None:                    # large graphs: gtsam's joint marginals per frame
                    marg = gtsam.Marginals(graph, vals)
            except (np.linalg.LinAlgError, RuntimeError):
                return                                  # singular at the optimum: keep it as it is
            lms = {lid: np.asarray(vals.atPoint2(L(lid)), dtype=float) for lid in self._landmarks}
            poses = self._poses_at(vals)
            new_assign = {}                             # serial -> lid
            new_sightings: dict[int, list] = {}
            fixed = {s for s in self._factor_lid}       # sightings on a merged alias: not re-decided
            W = self.params.reassociate_window_steps
            if W is not None:                           # steps of each landmark's present sightings
                seen = {lid: np.sort([k for k, _, _ in self._sightings.get(lid, [])]) for lid in lms}
            for k, (obs, serials) in self._raw.items():
                pose = poses[k]
                near = [lid for lid, xy in lms.items()
                        if float((xy[0] - pose[0]) ** 2 + (xy[1] - pose[1]) ** 2) <= rmax2]
                if W is not None:                       # only landmarks seen within W steps of k
                    near = [lid for lid in near if seen[lid].size and
                            np.min(np.abs(seen[lid] - k)) <= W]
                free = [i for i, s in enumerate(serials) if s not in fixed]
                if not near or not free:
                    continue
                Rw = _body_to_world(pose[2])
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
                got = self.assoc.gnn(pose, P_pose, table, [obs[i] for i in free],
                                     self.params.reassociate_gate_probability,
                                     online_gate=self.params.reassociate_online_gate)
                for i, lid in zip(free, got):
                    if lid is not None:
                        new_assign[serials[i]] = lid
                        new_sightings.setdefault(lid, []).append((k, obs[i], serials[i]))
            old_assign = {s: lid for s, lid in self.assignments.items() if s not in fixed}
            changed = sum(1 for s in set(old_assign) | set(new_assign) if old_assign.get(s) != new_assign.get(s))
            self.global_changes.append(changed)
            if changed == 0:
                return
            drop = set(landmarks_to_prune(self.params, poses, lms,
                                          {lid: [(k, o) for k, o, _ in new_sightings.get(lid, [])] for lid in lms},
                                          check_residuals=True))
            drop_keys = {L(lid) for lid in drop} | {L(a) for a, o in self.merged.items() if o in drop}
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
                    g.add(self._obs_factor(k, lid, o))
            initial = gtsam.Values(vals)
            for key in drop_keys:
                if initial.exists(key):
                    initial.erase(key)
            try:
                opt = gtsam.LevenbergMarquardtOptimizer(g, initial, lm).optimize()
            except RuntimeError:
                return                                  # keep the previous optimum and pairings
            n_new = len(fixed) + sum(len(s) for lid, s in new_sightings.items() if lid not in drop)
            J_new = self._score(g, opt, n_new)
            self.global_scores.append(J_new)
            if self.params.reassociate_accept_better and not J_new < J:
                return                                  # the round does not lower the score: rejected
            J = J_new
            self._batch, self._batch_graph = opt, g
            for lid in drop:
                self._landmarks.discard(lid)
            self.pruned.extend(sorted(drop))
            keep_fixed = {s: lid for s, lid in self.assignments.items() if s in fixed}
            self.assignments = {**keep_fixed, **{s: lid for s, lid in new_assign.items() if lid not in drop}}
            fixed_s = {lid: [e for e in self._sightings.get(lid, []) if e[2] in fixed] for lid in self._landmarks}
            self._sightings = {lid: fixed_s.get(lid, []) + new_sightings.get(lid, []) for lid in self._landmarks}
            self.n_obs = {lid: len(s) for lid, s in self._sightings.items()}

    def _score(self, graph, values, n_paired: int) -> float:
        """J = 2 E(x) + chi2_p(1) x (detections left unpaired), p = ``reassociate_gate_probability``, E the
        (robust) error of ``graph`` at ``values`` and ``n_paired`` the detections it pairs: the score by which
        :meth:`_global_reassociate`, :meth:`_batch_create` and :meth:`_batch_remap` keep a change."""
        n_raw = sum(len(o_k) for o_k, _ in self._raw.values())
        return 2.0 * graph.error(values) + _chi2_ppf(self.params.reassociate_gate_probability, 1) * (n_raw - n_paired)

    def _tracks_from_detections(self, values, unpaired_only: bool):
        """The run's detections (``unpaired_only``: those no landmark holds) grouped into batch tracks at
        the poses in ``values`` (:func:`slam._batch_landmarks.batch_tracks` with ``SlamParams.batch_landmarks`` and the
        association's range limits; in the association noise with ``reassociate_online_gate``). Returns
        (steps, observations, serials, tracks); a track's members index the three lists."""
        ap = self.params.association
        steps, obs, sers = [], [], []
        for k, (o_k, s_k) in self._raw.items():
            for o, s in zip(o_k, s_k):
                if not (unpaired_only and s in self.assignments):
                    steps.append(k)
                    obs.append(o)
                    sers.append(s)
        bp = replace(self.params.batch_landmarks, max_range_m=float(ap.max_range_m),
                     min_range_m=min(float(ap.candidates.min_range_m), float(ap.max_range_m) / 2))
        ray_obs = [association_noise(o, ap) for o in obs] if self.params.reassociate_online_gate else obs
        return steps, obs, sers, batch_tracks(self._poses_at(values), steps, ray_obs, bp)

    def _add_tracks(self, g, initial, tracks, nid, steps, obs, sers) -> dict:
        """Put each batch track in ``g`` / ``initial`` as a new landmark L(nid), L(nid + 1), ...: its
        triangulated point, its weak prior (``landmark_prior_sigma_m``) and one observation factor per member
        detection (indices into ``steps``, ``obs``, ``sers``). Returns {landmark id: [(step, observation,
        serial), ...]} of the tracks added."""
        new = {}
        for t in tracks:
            initial.insert(L(nid), gtsam.Point2(*t.xy))
            if self.params.landmark_prior_sigma_m is not None:
                g.add(gtsam.PriorFactorPoint2(L(nid), gtsam.Point2(*t.xy), self.LANDMARK_PRIOR_NOISE))
            for i in t.members:
                g.add(self._obs_factor(steps[i], nid, obs[i]))
            new[nid] = [(steps[i], obs[i], sers[i]) for i in t.members]
            nid += 1
        return new

    def _batch_create(self, lm) -> bool:
        """Batch landmark creation from the detections left unpaired (``SlamParams.batch_landmark_rounds``).

        Notes
        -----
        1. The raw detections of every frame whose serial has no landmark (neither the online association
           nor the global re-association paired them; with ``reassociate_online_gate`` in the association
           noise ``AssociationParams.gates.sigma_*``) are grouped at the batch optimum x* into tracks of
           one point each (:func:`slam._batch_landmarks.batch_tracks`: ray voting, one sighting per
           frame, views, parallax, sigma and chi-square tests, ``SlamParams.batch_landmarks`` with the
           association's range limits).
        2. Each track becomes a landmark L(j), j a new id, at its triangulated point, with the weak
           landmark prior and a bearing factor per sighting; batch LM from x*.
        3. The step is kept only if it lowers J = 2 E(x) + chi2_p(1) x (detections left unpaired), the
           score of :meth:`_global_reassociate` (with ``reassociate_accept_better``); otherwise the graph is
           left as it was.
        Returns True when landmarks were added. This creates the landmarks that the online tests kept out
        (far trees with little parallax at dead-reckoned poses, stretches where the pose drifted) from the
        smoothed trajectory, the delayed initialisation of bearing-only SLAM done in batch (Bailey, ICRA 2003).
        """
        vals, graph = self._batch, self._batch_graph
        steps, obs, sers, tracks = self._tracks_from_detections(vals, unpaired_only=True)
        if not tracks:
            return False
        J = self._score(graph, vals, len(self.assignments))
        g = gtsam.NonlinearFactorGraph(graph)
        initial = gtsam.Values(vals)
        used = {lid for lid in self._landmarks} | set(self.pruned) | set(self.merged) | set(self.merged.values())
        nid = max([self.assoc._next_landmark_id - 1, *used, -1]) + 1
        if not hasattr(self, "_first_batch_id"):
            self._first_batch_id = nid                  # diagnostics: ids from here on are batch-created
        new = self._add_tracks(g, initial, tracks, nid, steps, obs, sers)
        nid += len(new)
        try:
            opt = gtsam.LevenbergMarquardtOptimizer(g, initial, lm).optimize()
        except RuntimeError:
            return False
        J_new = self._score(g, opt, len(self.assignments) + sum(len(s) for s in new.values()))
        self.batch_scores = getattr(self, "batch_scores", []) + [(J, J_new, len(new))]
        if self.params.reassociate_accept_better and not J_new < J:
            return False
        self._batch, self._batch_graph = opt, g
        self.assoc._next_landmark_id = max(self.assoc._next_landmark_id, nid)
        for lid, s in new.items():
            self._landmarks.add(lid)
            self._sightings[lid] = list(s)
            self.n_obs[lid] = len(s)
            for _, _, serial in s:
                self.assignments[serial] = lid
        self.batch_created = getattr(self, "batch_created", 0) + len(new)
        return True

    def _batch_remap(self, lm) -> bool:
        """Map again from every detection at the batch optimum (``SlamParams.batch_remap``, session 11).

        Notes
        -----
        1. At the batch optimum x* of the online run, every raw detection (paired or not) is grouped into
           tracks of one point each by :func:`slam._batch_landmarks.batch_tracks` (the creation's settings
           and noise, :meth:`_batch_create` step 1), i.e. the whole map is initialised again in batch from
           the smoothed trajectory (delayed multi-view initialisation, Bailey, ICRA 2003), so a landmark the
           online matching built from the sightings of two trees, or that absorbed a neighbour's sightings,
           does not survive into the end-of-run stages.
        2. The graph keeps the prior and odometry factors; every landmark variable, its prior and its
           observation factors are replaced by those of the tracks; batch LM from x*.
        3. Kept only when it lowers J = 2 E(x) + chi2_p(1) x (detections left unpaired), the score of
           :meth:`_global_reassociate` and :meth:`_batch_create`; otherwise the online map stays.
        The global re-association, the batch creation and the loop closure by joint compatibility then
        run on the new map as usual. Skipped after a loop-closure merge (aliases) and on range-bias graphs.
        Returns True when the new map was kept.
        """
        vals, graph = self._batch, self._batch_graph
        steps, obs, sers, tracks = self._tracks_from_detections(vals, unpaired_only=False)
        if not tracks:
            return False
        J = self._score(graph, vals, len(self.assignments))
        g = gtsam.NonlinearFactorGraph()
        for i in range(graph.size()):
            f = graph.at(i)
            if f is None or any(gtsam.Symbol(key).chr() == ord("l") for key in f.keys()):
                continue                                # landmark priors and observation factors go
            g.add(f)
        initial = gtsam.Values()
        for i in range(self.step + 1):
            initial.insert(X(i), vals.atPose2(X(i)))
        used = set(self._landmarks) | set(self.pruned)
        nid = max([self.assoc._next_landmark_id - 1, *used, -1]) + 1
        first = nid
        new = self._add_tracks(g, initial, tracks, nid, steps, obs, sers)
        nid += len(new)
        try:
            opt = gtsam.LevenbergMarquardtOptimizer(g, initial, lm).optimize()
        except RuntimeError:
            return False
        J_new = self._score(g, opt, sum(len(v) for v in new.values()))
        self.remap_scores = (J, J_new, len(self._landmarks), len(new))
        if self.params.reassociate_accept_better and not J_new < J:
            return False
        self.pruned.extend(sorted(self._landmarks))     # the online landmarks are gone from the map
        self._batch, self._batch_graph = opt, g
        self.assoc._next_landmark_id = max(self.assoc._next_landmark_id, nid)
        self._first_batch_id = getattr(self, "_first_batch_id", first)
        self._landmarks = set(new)
        self._sightings = {lid: list(v) for lid, v in new.items()}
        self.n_obs = {lid: len(v) for lid, v in new.items()}
        self.assignments = {serial: lid for lid, v in new.items() for _, _, serial in v}
        return True

    def _snapshot(self):
        return (self._batch, self._batch_graph, set(self._landmarks), {k: list(v) for k, v in self._sightings.items()},
                dict(self.n_obs), dict(self.assignments))

    def _restore(self, state):
        (self._batch, self._batch_graph, self._landmarks, self._sightings, self.n_obs, self.assignments) = state

    def _batch_split(self, lm) -> bool:
        """Open the loops the online association closed (``SlamParams.batch_merge_split``).

        Notes
        -----
        1. A landmark whose sorted sighting steps have gaps of more than ``batch_merge_gap_steps`` is cut
           there into visits; the first visit keeps L(j), each later visit with at least
           ``prune_min_observations`` sightings becomes a landmark of a new id at L(j)'s position (its
           factors move to it, with the weak prior), a shorter one loses its factors (unpaired).
        2. Batch LM from x* gives the open optimum x_o. The closures are a joint hypothesis: if
           2 (E(x*) - E_open(x_o)) <= chi2_p(2 n) for the n landmarks added (p = ``batch_merge_probability``),
           they are consistent, and the split is marked not kept (``_split_kept`` False: the caller restores
           the closed graph unless the joint test of landmark pairs finds closures); otherwise the open
           graph stays, and only :meth:`_batch_merge` may close the loops again.
        Returns True when a landmark was split.
        """
        self._split_kept = False
        gap = int(self.params.batch_merge_gap_steps)
        tied = set(self.merged) | set(self.merged.values())
        vals, graph = self._batch, self._batch_graph
        used = set(self._landmarks) | set(self.pruned) | tied
        nid = max([self.assoc._next_landmark_id - 1, *used, -1]) + 1
        move, drop, pieces = {}, set(), {}          # (step, serial) -> new id; serials dropped; new id -> old
        for lid in sorted(self._landmarks):
            if lid in tied:
                continue
            s = sorted(self._sightings.get(lid, []), key=lambda e: e[0])
            if len(s) < 2:
                continue
            cuts = [i for i in range(1, len(s)) if s[i][0] - s[i - 1][0] > gap]
            if not cuts:
                continue
            bounds = [0, *cuts, len(s)]
            for a, b in zip(bounds[1:-1], bounds[2:]):
                seg = s[a:b]
                if len(seg) >= self.params.prune_min_observations:
                    pieces[nid] = lid
                    for e in seg:
                        move[e[2]] = nid
                    nid += 1
                else:
                    drop.update(e[2] for e in seg)
        if not pieces:
            return False
        moved_pairs = {}
        for lid in self._landmarks:
            for k, o, serial in self._sightings.get(lid, []):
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
            if self.params.landmark_prior_sigma_m is not None:
                g.add(gtsam.PriorFactorPoint2(L(new), xy, self.LANDMARK_PRIOR_NOISE))
        sightings = {lid: [] for lid in self._landmarks}
        sightings.update({new: [] for new in pieces})
        for lid in self._landmarks:
            for k, o, serial in self._sightings.get(lid, []):
                if serial in drop:
                    continue
                to = move.get(serial, lid)
                sightings[to].append((k, o, serial))
                if (X(k), L(lid)) in moved_pairs:
                    g.add(self._obs_factor(k, to, o))
        try:
            opt = gtsam.LevenbergMarquardtOptimizer(g, initial, lm).optimize()
        except RuntimeError:
            return False
        rise = 2.0 * (graph.error(vals) - g.error(opt))
        self.batch_split_log = getattr(self, "batch_split_log", []) + [(len(pieces), len(drop), rise)]
        self._batch, self._batch_graph = opt, g
        self._landmarks = set(self._landmarks) | set(pieces)
        self._sightings = sightings
        self.n_obs = {lid: len(s) for lid, s in sightings.items()}
        for serial in drop:
            self.assignments.pop(serial, None)
        for serial, to in move.items():
            self.assignments[serial] = to
        self.assoc._next_landmark_id = max(self.assoc._next_landmark_id, nid)
        self._split_kept = rise > _chi2_ppf(self.params.batch_merge_probability, 2 * len(pieces))
        return True

    def _batch_merge(self, lm) -> bool:
        """Loop closure by joint compatibility of landmark pairs at the batch optimum
        (``SlamParams.batch_merge_min_pairs``).

        Notes
        -----
        1. The joint covariance of the landmarks at x* (:func:`_banded_covariance`'s S^-1 when the pose
           block is banded, else :func:`_dense_covariance`, or ``gtsam.Marginals.jointMarginalCovariance``
           of all of them beyond ``DENSE_MAX_UNKNOWNS``).
        2. :func:`slam._batch_merge.landmark_pairs_jcbb`: the (old, new) pairs, new first seen more than
           ``batch_merge_gap_steps`` after old was last seen (with ``batch_merge_visits``: no sighting of new
           within that many steps of one of old), that every largest jointly compatible hypothesis holds,
           at least ``batch_merge_min_pairs`` of them.
        3. Each new landmark's observation factors move to its old one (its variable and prior go); batch
           LM from x*. Kept only if the error rises by at most chi2_p(2 m) / 2 for m pairs (the joint test
           on the nonlinear graph: 2 (E' - E) ~ chi2(2 m) when the pairs are right); otherwise undone.
        Landmarks tied by an online merge (``loop_closure``) are left out. Returns True when pairs merged.
        """
        vals, graph = self._batch, self._batch_graph
        tied = set(self.merged) | set(self.merged.values())
        ids = [lid for lid in sorted(self._landmarks) if lid not in tied and self._sightings.get(lid)]
        if len(ids) < 2:
            return False
        try:
            banded = _banded_covariance(graph, vals)
            dense = banded is None and (sum(_KEY_DIM[chr(gtsam.Symbol(key).chr())] for key in vals.keys())
                                        <= DENSE_MAX_UNKNOWNS)
            if banded is not None:
                block = lambda a, b: banded(L(a), L(b))
            elif dense:
                cov, at = _dense_covariance(graph, vals)
                block = lambda a, b: cov[at[L(a)], at[L(b)]]
            else:
                jm = gtsam.Marginals(graph, vals).jointMarginalCovariance(gtsam.KeyVector([L(i) for i in ids]))
                block = lambda a, b: jm.at(L(a), L(b))
        except (np.linalg.LinAlgError, RuntimeError):
            return False
        xy = {lid: np.asarray(vals.atPoint2(L(lid)), dtype=float) for lid in ids}
        spans = {lid: (min(k for k, _, _ in self._sightings[lid]), max(k for k, _, _ in self._sightings[lid]))
                 for lid in ids}
        p = self.params
        visits = ({lid: [k for k, _, _ in self._sightings[lid]] for lid in ids} if p.batch_merge_visits
                  else None)
        pairs = landmark_pairs_jcbb(xy, spans, block, p.batch_merge_gap_steps, p.batch_merge_probability,
                                    p.batch_merge_min_pairs, steps=visits)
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
            for k, o, _ in self._sightings[b]:
                g.add(self._obs_factor(k, a, o))
        initial = gtsam.Values(vals)
        for b in gone:
            initial.erase(L(b))
        try:
            opt = gtsam.LevenbergMarquardtOptimizer(g, initial, lm).optimize()
        except RuntimeError:
            return False
        rise = 2.0 * (g.error(opt) - graph.error(vals))
        self.batch_merge_log = getattr(self, "batch_merge_log", []) + [(list(pairs), rise)]
        if rise > _chi2_ppf(p.batch_merge_probability, 2 * len(pairs)):
            return False
        self._batch, self._batch_graph = opt, g
        for b, a in gone.items():
            moved = self._sightings.pop(b)
            self._sightings[a] = self._sightings.get(a, []) + moved
            for _, _, serial in moved:
                self.assignments[serial] = a
            self.n_obs[a] = len(self._sightings[a])
            self.n_obs.pop(b, None)
            self._landmarks.discard(b)
        self.batch_merges = getattr(self, "batch_merges", 0) + len(pairs)
        return True

    def refine(self, iterations: int = 5) -> None:
        """Extra iSAM2 updates without new factors (each one more relinearisation and solve)."""
        self._flush()
        for _ in range(int(iterations)):
            self.isam.update()
        self._current = self.isam.calculateEstimatePose2(X(self.step))
        self._batch = None

    def graph(self) -> gtsam.NonlinearFactorGraph:
        """All factors added so far (flushes pending ones)."""
        self._flush()
        return self.isam.getFactorsUnsafe()

    def values(self) -> gtsam.Values:
        """The current estimate as gtsam Values (batch result after ``finalize``)."""
        self._flush()
        return self._batch if self._batch is not None else self.isam.calculateEstimate()

    def current_pose(self) -> np.ndarray:
        """iSAM2's estimate of the latest pose (x, y, theta) after the last update, O(1) (flushes pending
        factors first; :meth:`estimate` costs O(N))."""
        if self._batch is not None:
            return self._pose_array(self._batch.atPose2(X(self.step)))
        self._flush()
        return self._pose_array(self._current)

    def estimate(self, pose_covariances: bool = False) -> Estimate:
        """Smoothed poses of every frame, landmarks with marginal covariances.

        Parameters
        ----------
        pose_covariances : bool
            Also compute the marginal covariance of every pose (costly on long runs). gtsam expresses a
            Pose2 covariance in the body frame; it is rotated here to world (x, y) axes.
        """
        vals = self.values()
        poses = self._poses_at(vals)
        cov = self.isam.marginalCovariance
        if self._batch is not None:
            try:
                cov = gtsam.Marginals(self._batch_graph, self._batch).marginalCovariance
            except RuntimeError:
                # the batch optimum's Hessian can be (numerically) singular where iSAM2's was not, e.g.
                # a landmark pushed far along its rays by Huber-weighted wrong sightings: fall back to
                # iSAM2's marginals, NaN where those fail too (the Python Marginals has no QR option)
                pass

        def safe(key, n):
            try:
                return np.asarray(cov(key))
            except (RuntimeError, IndexError):         # IndexError: iSAM2 lacks a batch-created landmark
                return np.full((n, n), np.nan)

        lms = {}
        for lid in sorted(self._landmarks):
            lms[lid] = (np.asarray(vals.atPoint2(L(lid)), dtype=float), safe(L(lid), 2))
        pcov = None
        if pose_covariances:
            pcov = np.empty((self.step + 1, 3, 3))
            for i in range(self.step + 1):
                Rw = _body_to_world(poses[i, 2])
                pcov[i] = Rw @ safe(X(i), 3) @ Rw.T
        return Estimate(poses, lms, pcov, dict(self.n_obs))
