"""Events in a closed-loop run's online error: where it starts to grow, and the revisit with the error around it.

Used by ``bench_seeds.py``: :func:`error_onset` compares a run's online position error with the limit's;
:func:`revisit_frame` finds where the true path comes back to a place it has been (a loop-closure
opportunity) and :func:`revisit_errors` gives the error just before it and once the trees seen there could be
paired again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OnsetParams:
    """Where a run's error starts to grow (:func:`error_onset`).

    Parameters
    ----------
    factor : float
        The run's error must exceed this multiple of the limit's, at the same time.
    floor_m : float
        ... and this many metres.
    hold_s : float
        ... for at least this many seconds without a break.
    """

    factor: float = 2.0
    floor_m: float = 0.2
    hold_s: float = 5.0

    def __post_init__(self):
        for name, lo in (("factor", 1.0), ("floor_m", 0.0), ("hold_s", 0.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= lo):
                raise ValueError(f"OnsetParams.{name}: expected a finite number >= {lo}, got {v!r}")


def error_onset(times, error, limit_error, params: OnsetParams = OnsetParams()) -> float | None:
    """The first time from which ``error`` stays above max(factor x ``limit_error``, floor) for ``hold_s``.

    Parameters
    ----------
    times : (N,) array
        Increasing times, seconds.
    error, limit_error : (N,) array
        The run's and the limit's position errors at those times, metres.
    params : OnsetParams

    Returns
    -------
    float or None
        The onset time (seconds, from ``times``), None when the error never stays above for that long.

    Notes
    -----
    A stretch above the threshold counts from its first sample to the first sample below it (or to the
    last sample when the run ends above it), so a stretch that reaches the end of the run counts only if
    it lasts ``hold_s``.
    """
    t, e, lim = (np.asarray(a, dtype=float) for a in (times, error, limit_error))
    if t.ndim != 1 or e.shape != t.shape or lim.shape != t.shape:
        raise ValueError(f"error_onset: expected times, error, limit_error of one shape (N,), got "
                         f"{t.shape}, {e.shape}, {lim.shape}")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise ValueError("error_onset: times must increase strictly")
    above = e > np.maximum(params.factor * lim, params.floor_m)
    k = 0
    while k < len(t):
        if not above[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(t) and above[j + 1]:
            j += 1
        end = t[j + 1] if j + 1 < len(t) else t[j]
        if end - t[k] >= params.hold_s:
            return float(t[k])
        k = j + 1
    return None


@dataclass(frozen=True)
class RevisitParams:
    """Where the true path comes back to an earlier pose (:func:`revisit_frame`), and the error around it.

    Parameters
    ----------
    radius_m : float
        Within this distance of the earlier pose, metres (the view overlaps the earlier one; it is also the
        scorer's 2 m match gate).
    min_path_m : float
        The earlier pose lies at least this much path length behind, metres (the trees seen there are no
        longer in view; a robot that stands still does not revisit itself).
    max_heading_deg : float
        Heading within this of the earlier pose's, degrees (the camera sees the same trees again).
    window_s : float
        The errors before and after are means over windows this long, seconds.
    settle_s : float
        The window after starts this long after the revisit, seconds (the time to see the earlier trees
        again and pair them with their landmarks).
    """

    radius_m: float = 2.0
    min_path_m: float = 20.0
    max_heading_deg: float = 45.0
    window_s: float = 2.0
    settle_s: float = 2.0

    def __post_init__(self):
        for name in ("radius_m", "min_path_m", "max_heading_deg", "window_s", "settle_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"RevisitParams.{name}: expected a finite number >= 0, got {v!r}")


def revisit_frame(poses, params: RevisitParams = RevisitParams()) -> int | None:
    """The first frame whose true pose comes back near a pose at least ``min_path_m`` of path earlier.

    Parameters
    ----------
    poses : (N, 3) array
        True poses x, y (metres), theta (radians), one per frame.
    params : RevisitParams

    Returns
    -------
    int or None
        The frame index, None when the path never comes back.

    Notes
    -----
    1. The path length s_k is the sum of the steps up to frame k.
    2. For each frame k in order, the candidates are the frames j with s_j <= s_k - ``min_path_m``.
    3. Frame k is the revisit if a candidate lies within ``radius_m`` and ``max_heading_deg`` of it.
    """
    P = np.asarray(poses, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
        raise ValueError(f"revisit_frame: expected finite poses of shape (N, 3) (x, y, theta), got {P.shape}")
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(P[:, :2], axis=0).T))])
    max_dth = math.radians(params.max_heading_deg)
    for k in range(len(P)):
        n = int(np.searchsorted(s, s[k] - params.min_path_m, side="right"))   # s_j <= s_k - L for j < n
        if n == 0:
            continue
        d = np.hypot(*(P[:n, :2] - P[k, :2]).T)
        dth = np.abs(np.angle(np.exp(1j * (P[:n, 2] - P[k, 2]))))
        if np.any((d <= params.radius_m) & (dth <= max_dth)):
            return k
    return None


def revisit_errors(times, error, frame, params: RevisitParams = RevisitParams()) -> tuple:
    """The mean error over ``window_s`` before ``frame`` and over ``window_s`` from ``settle_s`` after it.

    Returns ``(before, after)`` in the unit of ``error``, each None when its window holds no sample (a
    revisit at the very start or end of the run); ``(None, None)`` when ``frame`` is None.
    """
    if frame is None:
        return None, None
    t, e = np.asarray(times, dtype=float), np.asarray(error, dtype=float)
    if e.shape != t.shape or not 0 <= frame < len(t):
        raise ValueError(f"revisit_errors: expected error of the shape of times {t.shape} and a frame in "
                         f"[0, {len(t)}), got {e.shape} and {frame}")
    tr, w, a = t[frame], params.window_s, params.settle_s
    means = [e[m].mean() if m.any() else None for m in ((t >= tr - w) & (t < tr), (t >= tr + a) & (t < tr + a + w))]
    return tuple(None if v is None else float(v) for v in means)
