"""Whether a back end's estimate agrees with its own noise model: the consistency verdict of a run.

Without ground truth (a robot's own recording) the evidence is the back end's own factors: the factor graph's
whitened residuals at its optimum, and the EKF's normalised innovations of the updates it made. With ground
truth the pose NEES is judged as well. Each statistic is compared with its one-sided chi-square bound: a run
whose noise model holds lies below it 99 times in 100 (a statistic far below it, about 0.3 per degree of
freedom on the closed loop, says the stated noise is pessimistic); a diverged run (odometry noise told far too
small, an unmodelled heading bias, wrong associations believed) lies above it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.stats import chi2

__all__ = ["ConsistencyParams", "residual_statistic", "consistency", "CONSISTENCY_KEYS"]

CONSISTENCY_KEYS = ("consistency", "residual_chi2_per_dof", "residual_dof", "residual_chi2_upper",
                    "nees_pose_upper", "consistency_reasons")


@dataclass(frozen=True)
class ConsistencyParams:
    """Bounds of the consistency verdict.

    Parameters
    ----------
    probability : float
        Probability of the one-sided chi-square bound (0.99: a consistent statistic lies below it 99 times
        in 100).
    residual_tolerance : float
        The residual statistic (chi-square per degree of freedom) may exceed its chi-square bound by this
        factor before the run is called inconsistent (dimensionless; 1: the bound itself). The closed loop's
        healthy runs sit at about 0.3 per degree of freedom (its range sigma, 10 % of the range, is
        pessimistic), its diverged forest runs above 1.
    nees_tolerance : float
        The mean pose NEES may exceed the 3-degree-of-freedom chi-square bound by this factor
        (dimensionless). The poses of one run are strongly correlated, so their mean varies far more than
        that of independent draws; a healthy run stays below the single-pose bound.
    """

    probability: float = 0.99
    residual_tolerance: float = 1.0
    nees_tolerance: float = 1.0

    def __post_init__(self):
        if not 0.5 < self.probability < 1:
            raise ValueError(f"ConsistencyParams.probability: expected a probability in (0.5, 1), got "
                             f"{self.probability}")
        for name in ("residual_tolerance", "nees_tolerance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 1):
                raise ValueError(f"ConsistencyParams.{name}: expected a finite factor >= 1, got {v}")


def _graph_statistic(backend):
    """(chi-square, degrees of freedom) of a GraphSlam's factors at its current values."""
    graph, values = backend.graph(), backend.values()
    keys = set(values.keys())
    total, rows, used = 0.0, 0, set()
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None or not set(f.keys()) <= keys:
            continue                                # a factor of a landmark that left the map
        total += 2.0 * f.error(values)              # gtsam's error is 0.5 |whitened residual|^2 (robust cost)
        rows += int(f.dim())
        used.update(f.keys())
    dims = sum(_variable_dim(k) for k in used)
    return total, rows - dims


def _variable_dim(key) -> int:
    """Tangent dimension of one variable of the graph by its symbol (x: Pose2 3, l: Point2 2, else a double)."""
    import gtsam

    ch = chr(gtsam.Symbol(key).chr())
    return {"x": 3, "l": 2}.get(ch, 1)


def residual_statistic(backend):
    """The back end's own consistency evidence: (chi-square, degrees of freedom, what it is).

    Parameters
    ----------
    backend : slam.graph.GraphSlam or slam.ekf.EkfSlam
        After the run (``finalize`` called).

    Returns
    -------
    tuple (float, int, str)
        gtsam: twice the graph's error at its final values (the whitened squared residuals of every factor,
        robust kernels applied) and the factor rows minus the variables' dimensions. EKF: the sum of the
        normalised innovations squared of every update it made and their rows.
    """
    if hasattr(backend, "graph") and hasattr(backend, "values"):
        total, dof = _graph_statistic(backend)
        return float(total), int(dof), "graph residuals at the optimum"
    kf = getattr(backend, "kf", None)
    if kf is not None and hasattr(kf, "nis_total"):
        return float(kf.nis_total), int(kf.nis_rows), "normalised innovations of the updates"
    raise TypeError(f"backend: expected a slam back end (GraphSlam or EkfSlam), got {type(backend).__name__}")


def consistency(backend, nees_pose_mean: float = float("nan"),
                params: ConsistencyParams = ConsistencyParams()) -> dict:
    """The consistency verdict of one back end's run.

    Parameters
    ----------
    backend : slam back end
        After ``finalize``.
    nees_pose_mean : float
        The run's mean pose NEES (``slam.evaluate_run``), NaN without ground truth or covariances.
    params : ConsistencyParams

    Returns
    -------
    dict
        ``consistency`` ("consistent" or "inconsistent"), ``residual_chi2_per_dof`` and ``residual_dof``
        (:func:`residual_statistic`), ``residual_chi2_upper`` (the bound it is judged against, per degree of
        freedom), ``nees_pose_upper`` (the NEES bound, NaN when no NEES is given), and ``consistency_reasons``
        (a list of sentences, empty when consistent): the keys ``CONSISTENCY_KEYS``.

    Notes
    -----
    1. s = chi-square / dof; its bound u = ``residual_tolerance`` chi2.ppf(p, dof) / dof.
    2. The NEES bound u_N = ``nees_tolerance`` chi2.ppf(p, 3).
    3. Inconsistent when s > u or the mean NEES > u_N (a statistic below its bound says the noise model is
       pessimistic, not that the estimate diverged).
    """
    if not isinstance(params, ConsistencyParams):
        raise TypeError(f"params: expected ConsistencyParams, got {type(params).__name__}")
    total, dof, what = residual_statistic(backend)
    nan = float("nan")
    s = total / dof if dof > 0 else nan
    upper = params.residual_tolerance * float(chi2.ppf(params.probability, dof)) / dof if dof > 0 else nan
    reasons = []
    if math.isfinite(s) and s > upper:
        reasons.append(f"{what}: {s:.2f} per degree of freedom ({dof} dof), above its bound {upper:.2f}")
    nees = float(nees_pose_mean)
    nees_upper = params.nees_tolerance * float(chi2.ppf(params.probability, 3)) if math.isfinite(nees) else nan
    if math.isfinite(nees) and nees > nees_upper:
        reasons.append(f"mean pose NEES {nees:.2f}, above its bound {nees_upper:.2f}")
    return {"consistency": "inconsistent" if reasons else "consistent", "residual_chi2_per_dof": s,
            "residual_dof": int(dof), "residual_chi2_upper": upper, "nees_pose_upper": nees_upper,
            "consistency_reasons": reasons}
