"""The closed loop's reported map: each landmark re-solved from its sightings at the smoothed poses.

After gtsam with a range bias per landmark, a landmark's depth follows its bearings' parallax; the map
reported is each landmark re-solved with unbiased ranges (:func:`resolve_landmarks`), from the sightings
:func:`map_sightings` gathers, the ranges moved from the trunk's foot to its axis by the radius the
detections' widths give (:func:`base_width_px`). A landmark whose ranges the graph found too short
(:func:`short_range_landmarks`), or most of whose sightings had no range (:func:`rangeless_landmarks`), is not
resolved and stays out of that map. In a dense stand, where the graph has no range bias and the map is
the back end's own, a landmark seen fewer than a few times (:func:`few_sighting_landmarks`), or whose
ranges disagree with its position (:func:`range_residual_landmarks`), stays out of it as well; and, judged at
the end of the run with the whole run's parallax, one whose bearings alone place it elsewhere
(:func:`parallax_landmarks`), or that is a displaced copy of a nearer landmark (:func:`shadowed_landmarks`).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

__all__ = ["base_width_px", "few_sighting_landmarks", "landmark_sightings", "map_sightings", "parallax_landmarks",
           "range_residual_landmarks", "rangeless_landmarks", "resolve_landmarks", "shadowed_landmarks",
           "short_range_landmarks"]


def _as_poses(poses) -> np.ndarray:
    """``poses`` as a float (N, 3) array of (x, y, theta); ValueError naming the shape otherwise."""
    P = np.asarray(poses, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"poses: expected an array of shape (N, 3), got shape {P.shape}")
    return P


def _check_limits(*limits):
    """Each (name, value, zero_ok): a finite number, > 0 (>= 0 with zero_ok); ValueError naming it otherwise."""
    for name, v, zero_ok in limits:
        if (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                or (v < 0 if zero_ok else v <= 0)):
            raise ValueError(f"{name}: expected a finite {'number >= 0' if zero_ok else 'positive number'}, "
                             f"got {v!r}")


def base_width_px(trunk, rows: int = 5) -> float:
    """Width of a detected trunk at its base, pixels: median u of the lowest ``rows`` points of its right
    side contour minus that of its left one (``trunk.width``, the mean over its height, when a side has
    no points). A tapering trunk is widest at its foot: the mean width was 4 % below it on ``park``."""
    left, right = np.asarray(trunk.left, dtype=float), np.asarray(trunk.right, dtype=float)
    if len(left) == 0 or len(right) == 0:
        return float(trunk.width)
    w = float(np.median(right[-rows:, 0]) - np.median(left[-rows:, 0]))       # sides ordered top to bottom
    return w if w >= 0 else float(trunk.width)


def map_sightings(assignments, handed, handed_map, ranges_at_axis: bool = False) -> dict:
    """Each landmark's sightings as the map re-solve uses them (:class:`LoopParams` ``resolve_*``).

    Parameters
    ----------
    assignments : dict
        Observation serial -> landmark id (the back end's ``assignments``).
    handed : list of (int, Observation)
        Frame and observation of every serial, as the back end got them (ranges to the trunk's foot
        unless ``ranges_at_axis``).
    handed_map : list of Observation
        The same observations made with the re-solve's settings: the range noise of
        ``resolve_range_sigma_fraction`` and, with real detections, ranges to the axis.
    ranges_at_axis : bool
        The back end's ranges already reach the axis (``observation.range_to_axis``): no offset.

    Returns
    -------
    dict
        Landmark id -> list of (frame, Observation): the back end's bearing, its range moved by the
        landmark's radius, and the re-solve's range sigma.

    Notes
    -----
    1. R_i = r_axis,i - r_foot,i for each ranged sighting i of the landmark (0 where the width gave no
       radius).
    2. R = median_i R_i: a tree has one radius, and the median ignores the sightings whose detection was
       wider than the trunk.
    3. z_r <- z_r + R, sigma_r <- the re-solve's sigma_r.
    """
    if len(handed_map) != len(handed):
        raise ValueError(f"handed_map: expected one observation per handed one ({len(handed)}), "
                         f"got {len(handed_map)}")
    per = landmark_sightings(assignments, range(len(handed)))                    # lid -> its serials
    out = {}
    for lid, serials in per.items():
        radii = [handed_map[i].range - handed[i][1].range for i in serials
                 if handed[i][1].has_range and handed_map[i].has_range]
        R = 0.0 if ranges_at_axis or not radii else float(np.median(radii))         # 2. one radius per tree
        s = []
        for i in serials:
            k, o = handed[i]
            m = handed_map[i]
            if o.has_range and m.has_range:
                o = replace(o, range=o.range + R, sigma_range=m.sigma_range)       # 3.
            s.append((k, o))
        out[lid] = s
    return out


def resolve_landmarks(poses, sightings: dict, landmarks: dict, huber_k: float = 1.345,
                      iterations: int = 10) -> dict:
    """Each landmark re-solved from its own sightings at fixed poses, with unbiased ranges.

    Parameters
    ----------
    poses : array_like (N, 3)
        The back end's poses (x, y, theta) of every frame.
    sightings : dict
        Landmark id -> list of (frame index, ``slam.Observation``) assigned to it.
    landmarks : dict
        Landmark id -> (xy, covariance) from the back end: the starting points; a landmark without
        sightings, or whose system is singular, is returned unchanged.
    huber_k : float
        Huber threshold on the whitened residuals, standard deviations (the graph's default).
    iterations : int
        Gauss-Newton iterations at most (stops when the step is below 0.1 mm).

    Returns
    -------
    dict
        Landmark id -> (xy, covariance); the covariance is the back end's (it includes the uncertainty
        of the poses, which a re-solve at fixed poses would leave out).

    Notes
    -----
    Used after gtsam with ``SlamParams.graph.range_bias_sigma_m``: there the per-landmark range biases take the
    biased trees' pull off the trajectory, but the landmark itself is placed where its bearings'
    parallax says, and edgeflow's bearings carry per-tree biases too (0.3-0.8 degrees, changing with
    range). The map is reported with each bias at its prior mean, zero:

    1. For each landmark l with sightings (k, z): r = wrap(z_b - h_b(x_k, l)) / sigma_b and, with a range,
       (z_r - |l - t_k|) / sigma_r (``slam.association.predict_observation``).
    2. Huber weights w = min(1, k / |r|); Gauss-Newton step dl = argmin |sqrt(w) (r - H_l dl)|^2.
    3. Repeat from the new l.
    """
    P = _as_poses(poses)
    if not huber_k > 0:
        raise ValueError(f"huber_k: expected > 0 standard deviations, got {huber_k}")
    out = {}
    for lid, (xy, cov) in landmarks.items():
        lm, _ = _solve_landmark(P, sightings.get(lid, []), xy, huber_k, iterations, lid)
        out[lid] = (np.asarray(xy, dtype=float) if lm is None else lm, cov)
    return out


def _solve_landmark(P, s, xy, huber_k: float, iterations: int, lid):
    """One landmark's Huber-weighted Gauss-Newton solve from its sightings ``s`` at fixed poses ``P``
    (:func:`resolve_landmarks`'s steps): its position and its information matrix J^T J (whitened), or
    (None, None) without sightings or when the system is singular."""
    from slam.association import predict_observation

    lm = np.asarray(xy, dtype=float).copy()
    if not s:
        return None, None
    for _ in range(int(iterations)):
        A, y = [], []
        for k, o in s:
            if not 0 <= k < len(P):
                raise ValueError(f"sightings[{lid}]: frame {k} outside the {len(P)} poses")
            zhat, _, H_l = predict_observation(P[k], lm, o.has_range)
            e = [math.atan2(math.sin(o.bearing - zhat[0]), math.cos(o.bearing - zhat[0]))]   # wrapped
            sg = [o.sigma_bearing]
            if o.has_range:
                e.append(o.range - zhat[1])
                sg.append(o.sigma_range)
            r = np.array(e) / np.array(sg)                                       # whitened residual
            w = np.sqrt(np.minimum(1.0, huber_k / np.maximum(np.abs(r), 1e-12)))   # sqrt Huber weight
            A.append(w[:, None] * H_l / np.array(sg)[:, None])
            y.append(w * r)
        A, y = np.vstack(A), np.concatenate(y)
        if np.linalg.cond(A.T @ A) > 1e12:
            return None, None
        dl = np.linalg.solve(A.T @ A, A.T @ y)                                  # (A^T A) dl = A^T y
        lm = lm + dl
        if np.hypot(*dl) < 1e-4:
            break
    return lm, A.T @ A


def short_range_landmarks(biases: dict, max_short_m: float) -> list:
    """The landmarks whose ranges are shorter than their distance by more than ``max_short_m``.

    Parameters
    ----------
    biases : dict
        Landmark id -> range bias b at the graph's optimum, metres (its ranged sightings are predicted as
        |l - t| + b; the back end's ``range_biases``).
    max_short_m : float
        Largest shortfall kept, metres (>= 0).

    Returns
    -------
    list
        The ids with b < -max_short_m, sorted: landmarks that are not resolved
        (``LoopParams.resolve_max_short_range_m``).

    Notes
    -----
    A base found below the trunk's foot (on the trunk's shadow, on the ground in front of it) is a
    ground point nearer the camera: its flat-ground range is short, and its bearing follows that point
    too, so the landmark's position, from the ranges or from the parallax, is the point's and not the
    tree's. The graph's bias absorbs only what the ranges disagree with the bearings, so the test is one
    sided: a base up the trunk leaves the bearings on the axis.
    """
    if not (isinstance(max_short_m, (int, float)) and not isinstance(max_short_m, bool)
            and math.isfinite(max_short_m) and max_short_m >= 0):
        raise ValueError(f"max_short_m: expected a number of metres >= 0, got {max_short_m!r}")
    bad = [b for b in biases.values() if not math.isfinite(float(b))]
    if bad:
        raise ValueError(f"biases: expected finite range biases in metres, got {bad[0]}")
    return sorted(lid for lid, b in biases.items() if float(b) < -max_short_m)


def rangeless_landmarks(sightings: dict, min_ranged_fraction: float) -> list:
    """The landmarks fewer than ``min_ranged_fraction`` of whose sightings have a range.

    Parameters
    ----------
    sightings : dict
        Landmark id -> list of (frame, ``slam.Observation``) (:func:`map_sightings`).
    min_ranged_fraction : float
        Smallest fraction of ranged sightings kept, in [0, 1].

    Returns
    -------
    list
        The ids below it, sorted (a landmark without sightings is not judged): landmarks that are not
        resolved (``LoopParams.resolve_min_ranged_fraction``).

    Notes
    -----
    In a ranged stream a sighting has no range when its base is at or above the horizon or beyond the
    ranging limit (``ObservationParams.max_range_m``): a crown, a trunk whose foot was hidden, a false
    alarm in the canopy. A landmark made mostly of those is placed by its bearings' parallax alone, and
    its sightings are not known to be of one trunk's foot.
    """
    f = min_ranged_fraction
    if not (isinstance(f, (int, float)) and not isinstance(f, bool) and 0 <= f <= 1):
        raise ValueError(f"min_ranged_fraction: expected a fraction in [0, 1], got {f!r}")
    out = []
    for lid, s in sightings.items():
        if s and sum(1 for _, o in s if o.has_range) < f * len(s):
            out.append(lid)
    return sorted(out)


def landmark_sightings(assignments, handed) -> dict:
    """Each landmark's sightings as the back end got them.

    Parameters
    ----------
    assignments : dict
        Observation serial -> landmark id (the back end's ``assignments``).
    handed : list of (int, Observation)
        Frame and observation of every serial.

    Returns
    -------
    dict
        Landmark id -> list of (frame, Observation), in serial order.
    """
    out = {}
    for serial in sorted(assignments):
        if not 0 <= serial < len(handed):
            raise ValueError(f"assignments: serial {serial} outside the {len(handed)} handed observations")
        out.setdefault(assignments[serial], []).append(handed[serial])
    return out


def few_sighting_landmarks(sightings: dict, min_sightings: int) -> list:
    """The landmarks seen fewer than ``min_sightings`` times.

    Parameters
    ----------
    sightings : dict
        Landmark id -> list of (frame, ``slam.Observation``) (:func:`landmark_sightings`).
    min_sightings : int
        Fewest sightings kept (>= 1).

    Returns
    -------
    list
        The ids below it, sorted (``LoopParams.resolve_min_sightings``).

    Notes
    -----
    At 0.2 m a frame a tree in view is seen tens of times; a landmark made of a handful of sightings is a
    false alarm that recurred, a short run of one tree's displaced bases, or a tree split off the landmark
    that holds the rest of its sightings.
    """
    n = min_sightings
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"min_sightings: expected an integer >= 1, got {n!r}")
    return sorted(lid for lid, s in sightings.items() if len(s) < n)


def range_residual_landmarks(poses, sightings: dict, landmarks: dict, max_residual_m: float) -> list:
    """The landmarks whose ranges disagree with their estimated position by more than ``max_residual_m``.

    Parameters
    ----------
    poses : array_like (N, 3)
        The back end's poses (x, y, theta) of every frame.
    sightings : dict
        Landmark id -> list of (frame, ``slam.Observation``) (:func:`landmark_sightings`).
    landmarks : dict
        Landmark id -> (xy, covariance), the back end's estimate.
    max_residual_m : float
        Largest median absolute range residual kept, metres (> 0).

    Returns
    -------
    list
        The ids above it, sorted (a landmark without a ranged sighting is not judged;
        ``LoopParams.resolve_max_range_residual_m``).

    Notes
    -----
    1. e_i = z_r,i - |l - t_k(i)| for each ranged sighting i of landmark l, at the back end's poses.
    2. The landmark is not resolved when median_i |e_i| > ``max_residual_m``.

    A landmark of one trunk's feet leaves residuals of the range noise (a few decimetres at 10 m). One
    whose sightings came from two trees on nearly the same ray, or from bases displaced up or down the
    trunk by different amounts, sits between them, and half of its ranges miss it by metres.
    """
    from slam.association import predict_observation

    P = _as_poses(poses)
    m = max_residual_m
    if isinstance(m, bool) or not isinstance(m, (int, float)) or not math.isfinite(m) or m <= 0:
        raise ValueError(f"max_residual_m: expected a positive number of metres, got {m!r}")
    out = []
    for lid, (xy, _) in landmarks.items():
        e = []
        for k, o in sightings.get(lid, []):
            if not 0 <= k < len(P):
                raise ValueError(f"sightings[{lid}]: frame {k} outside the {len(P)} poses")
            if o.has_range:
                e.append(o.range - predict_observation(P[k], np.asarray(xy, dtype=float), True)[0][1])   # 1.
        if e and float(np.median(np.abs(e))) > m:                                   # 2.
            out.append(lid)
    return sorted(out)


def shadowed_landmarks(poses, sightings: dict, landmarks: dict, bearing_sigma_rad: float, max_bearing_chi2: float,
                       min_range_excess_m: float, co_sighting_deg: float) -> dict:
    """The landmarks made of a nearer landmark's sightings with ranges too long, each with that landmark.

    Parameters
    ----------
    poses : array_like (N, 3)
        The back end's poses (x, y, theta) of every frame, at the end of the run.
    sightings : dict
        Landmark id -> list of (frame, ``slam.Observation``) (:func:`landmark_sightings`).
    landmarks : dict
        Landmark id -> (xy, covariance), the back end's estimate: the landmarks judged, and those they are
        judged against.
    bearing_sigma_rad : float
        Bearing sigma of the test, radians (> 0): the detector's bearing error with the poses' and the
        landmark's uncertainty.
    max_bearing_chi2 : float
        Largest mean of e_i^2 / ``bearing_sigma_rad``^2 over B's sightings at A's position (> 0).
    min_range_excess_m : float
        Smallest median of B's ranges minus A's predicted ones, metres (>= 0).
    co_sighting_deg : float
        A and B sighted in one frame with bearings closer than this, degrees (> 0), are two trees.

    Returns
    -------
    dict
        B id -> A id for each landmark B judged a displaced copy of the nearer landmark A, sorted by B.

    Notes
    -----
    A trunk whose foot a bush or a rock hides, or whose sides stop on the bark above it, is found with its
    base up the trunk: its flat-ground range is long, its bearing the trunk's. A run of such sightings that
    the association did not pair with the tree's landmark A forms a landmark B behind it, on the rays
    through A. For each ordered pair (B, A), with B's sightings i at frames k(i):

    1. e_i = wrap(z_b,i - h_b(x_k(i), A)).
    2. B's bearings fit A: chi2 = mean_i e_i^2 / sigma^2 <= ``max_bearing_chi2``, over the whole run's
       parallax (a real tree behind A leaves A's rays as the robot moves sideways).
    3. B is read behind A: median_i (z_r,i - |A - t_k(i)|) over B's ranged sightings >=
       ``min_range_excess_m`` (a landmark without ranged sightings is not judged).
    4. No frame holds a sighting of A and one of B within ``co_sighting_deg`` of each other: one trunk gives
       one detection a frame, two trees on nearly one ray give two.
    5. The pairs that pass, by increasing chi2: B is taken as A's copy unless B or A is already taken as
       a copy or B already stands as another one's A (a copy does not hide a third landmark).
    """
    P = _as_poses(poses)
    _check_limits(("bearing_sigma_rad", bearing_sigma_rad, False), ("max_bearing_chi2", max_bearing_chi2, False),
                  ("min_range_excess_m", min_range_excess_m, True), ("co_sighting_deg", co_sighting_deg, False))
    per = {}
    for lid, s in sightings.items():
        if lid not in landmarks or not s:
            continue
        k = np.array([f for f, _ in s], dtype=int)
        if k.min() < 0 or k.max() >= len(P):
            raise ValueError(f"sightings[{lid}]: a frame outside the {len(P)} poses")
        per[lid] = (k, np.array([o.bearing for _, o in s]),
                    np.array([o.range if o.has_range else np.nan for _, o in s]))
    co = math.radians(co_sighting_deg)
    pairs = []
    for b, (k, z, r) in per.items():
        t, ranged = P[k], np.isfinite(r)
        if not ranged.any():
            continue
        for a, (ka, za, _) in per.items():
            if a == b:
                continue
            d = np.asarray(landmarks[a][0], dtype=float)[None, :] - t[:, :2]
            if np.median(r[ranged] - np.hypot(d[ranged, 0], d[ranged, 1])) < min_range_excess_m:   # 3.
                continue
            e = z - (np.arctan2(d[:, 1], d[:, 0]) - t[:, 2])
            e = np.arctan2(np.sin(e), np.cos(e))                                     # 1.
            chi2 = float(np.mean(e * e)) / bearing_sigma_rad ** 2
            if chi2 > max_bearing_chi2:                                              # 2.
                continue
            if any(np.min(np.abs(np.angle(np.exp(1j * (z[k == f][:, None] - za[ka == f][None, :]))))) < co
                   for f in np.intersect1d(k, ka)):                                  # 4.
                continue
            pairs.append((chi2, b, a))
    out = {}
    for _, b, a in sorted(pairs):                                                    # 5.
        if b in out or a in out or b in out.values():
            continue
        out[b] = a
    return dict(sorted(out.items()))


def parallax_landmarks(poses, sightings: dict, landmarks: dict, max_shift_sigma: float, min_shift_m: float,
                       huber_k: float = 1.345) -> list:
    """The landmarks whose bearings alone place them far from where their ranges hold them.

    Parameters
    ----------
    poses : array_like (N, 3)
        The back end's poses (x, y, theta) of every frame, at the end of the run.
    sightings : dict
        Landmark id -> list of (frame, ``slam.Observation``) (:func:`landmark_sightings`).
    landmarks : dict
        Landmark id -> (xy, covariance), the back end's estimate.
    max_shift_sigma : float
        Largest shift kept, in standard deviations of the bearing-only position along the shift (> 0).
    min_shift_m : float
        Shifts up to this many metres are kept whatever their sigma (>= 0).
    huber_k : float
        Huber threshold of the bearing-only solve, standard deviations (the graph's default).

    Returns
    -------
    list
        The ids whose shift exceeds both, sorted (a landmark whose bearings alone do not fix a position is
        not judged).

    Notes
    -----
    A tree whose bases were found up the trunk in most of its sightings (a bush or a rock before its foot)
    reads a few tens of per cent long every time; its landmark sits metres behind the trunk, its ranges
    agree with it (:func:`range_residual_landmarks` does not see it), and only the parallax of its bearings
    disagrees:

    1. l_b = the landmark re-solved from its sightings' bearings alone at the poses (Huber, Gauss-Newton
       from the estimate; :func:`resolve_landmarks`'s steps), with information matrix J^T J.
    2. d = l_b - l, u = d / |d|, sigma = sqrt(u^T (J^T J)^-1 u).
    3. The landmark is left out when |d| > ``min_shift_m`` and |d| > ``max_shift_sigma`` sigma.
    """
    P = _as_poses(poses)
    _check_limits(("max_shift_sigma", max_shift_sigma, False), ("min_shift_m", min_shift_m, True))
    out = []
    for lid, (xy, _) in landmarks.items():
        s = [(k, replace(o, range=None, sigma_range=None)) for k, o in sightings.get(lid, [])]
        lb, info = _solve_landmark(P, s, xy, huber_k, 15, lid)                        # 1.
        if lb is None:
            continue
        d = lb - np.asarray(xy, dtype=float)
        n = float(np.hypot(*d))
        if n <= min_shift_m:
            continue
        u = d / n
        if n > max_shift_sigma * math.sqrt(float(u @ np.linalg.solve(info, u))):       # 2., 3.
            out.append(lid)
    return sorted(out)
