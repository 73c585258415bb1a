"""Outlier rejection of the online pairings by graduated non-convexity at the end of a run (session 11).

The online association commits every pairing to iSAM2 as it is made; a wrong one (a false alarm, or another
tree's sighting, taken by a mapped landmark) stays in the graph and, under the Huber kernel, keeps pulling the
batch optimum at which the end-of-run stages (:meth:`slam._graph.GraphSlam._global_reassociate` and the batch
creation) then gate every detection again. This module finds the optimum with the observation factors under a
redescending kernel reached by graduated non-convexity, so that the wrong pairings stop pulling, and names the
sightings the kernel rejects; the back end drops those pairings and solves again with its own kernel.

References
----------
Yang, Antonante, Tzoumas and Carlone, "Graduated non-convexity for robust spatial perception: from
non-minimal solvers to global outlier rejection", IEEE RA-L 5(2), 2020 (gtsam's ``GncOptimizer``).
Black and Rangarajan, "On the unification of line processes, outlier rejection, and robust statistics",
IJCV 19(1), 1996 (the outlier process / weight form of a robust kernel).
Suenderhauf and Protzel, "Switchable constraints for robust pose graph SLAM", IROS 2012, and Agarwal, Tipaldi,
Spinello, Stachniss and Burgard, "Robust map optimization using dynamic covariance scaling", ICRA 2013: a
switch variable per constraint is a Geman-McClure-like kernel on it, the same family.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam

__all__ = ["GncParams", "gnc_weights"]

_LOSSES = ("gm", "tls")
_STAGES = ("start", "end", "both")


@dataclass(frozen=True)
class GncParams:
    """Settings of the end-of-run GNC outlier rejection (``SlamParams.batch_gnc``).

    Parameters
    ----------
    loss : str
        "tls" (truncated least squares: a factor is in, weight 1, or out, weight 0) or "gm" (Geman-McClure,
        weights in [0, 1]); the surrogate gtsam's ``GncOptimizer`` graduates from convex to this loss.
    inlier_probability : float
        The chi-square probability of the inlier cost threshold of each observation factor (its dimension
        as the degrees of freedom; ``setInlierCostThresholdsAtProbability``): 0.99 puts the border of a
        bearing factor at 2.58 sigma.
    weight_threshold : float
        A sighting whose final GNC weight is below this is a rejected pairing (dimensionless, in (0, 1)).
    max_iterations : int
        Cap on GNC's outer iterations (each one a Levenberg-Marquardt solve).
    stage : str
        Where ``finalize`` runs it: "start" (after the first batch step and the pruning, before the global
        re-association, so that the rounds re-decide every pairing at the robust optimum), "end" (after every
        end-of-run stage) or "both".
    """

    loss: str = "tls"
    inlier_probability: float = 0.99
    weight_threshold: float = 0.5
    max_iterations: int = 100
    stage: str = "start"

    def __post_init__(self):
        if self.loss not in _LOSSES:
            raise ValueError(f"GncParams.loss: expected one of {_LOSSES}, got {self.loss!r}")
        if not 0.0 < float(self.inlier_probability) < 1.0:
            raise ValueError(f"GncParams.inlier_probability: expected a probability in (0, 1), got "
                             f"{self.inlier_probability}")
        if not 0.0 < float(self.weight_threshold) < 1.0:
            raise ValueError(f"GncParams.weight_threshold: expected a weight in (0, 1), got {self.weight_threshold}")
        if int(self.max_iterations) < 1 or int(self.max_iterations) != self.max_iterations:
            raise ValueError(f"GncParams.max_iterations: expected an integer >= 1, got {self.max_iterations}")
        if self.stage not in _STAGES:
            raise ValueError(f"GncParams.stage: expected one of {_STAGES}, got {self.stage!r}")


def gnc_weights(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, known_inliers, params: GncParams,
                lm: gtsam.LevenbergMarquardtParams | None = None):
    """Robust optimum and per-factor weights by graduated non-convexity.

    Parameters
    ----------
    graph : gtsam.NonlinearFactorGraph
        Factors with plain Gaussian noise models (GNC applies its own kernel through the weights).
    initial : gtsam.Values
        Starting point (the back end's Huber batch optimum).
    known_inliers : sequence of int
        Indices of the factors that are never rejected (prior, odometry, landmark priors, merges).
    params : GncParams
    lm : gtsam.LevenbergMarquardtParams, optional
        Settings of the inner solves.

    Returns
    -------
    values : gtsam.Values
        The GNC optimum.
    weights : ndarray, shape (graph.size(),)
        The final weight of every factor (1 for the known inliers).

    Notes
    -----
    1. mu starts where the surrogate is convex over the residuals at ``initial`` (for GM mu_0 = 2 r_max^2 /
       barc^2, Yang et al. 2020, Sec. IV) and is graduated towards the true loss (GM: mu / 1.4 each step down
       to 1; TLS: mu x 1.4 upwards), each step: weighted least squares (LM) at fixed weights, then the weights
       in closed form from the residuals (Black-Rangarajan duality, Yang et al. 2020, Eq. (8) and (10)).
    2. barc^2 of each factor is the chi-square quantile at ``inlier_probability`` of its dimension.
    """
    if not isinstance(params, GncParams):
        raise TypeError(f"params: expected GncParams, got {type(params).__name__}")
    gp = gtsam.GncLMParams(lm if lm is not None else gtsam.LevenbergMarquardtParams())
    gp.setLossType(gtsam.GncLossType.TLS if params.loss == "tls" else gtsam.GncLossType.GM)
    if int(params.max_iterations) != gp.maxIterations:   # gtsam warns on every call, even to its default
        gp.setMaxIterations(int(params.max_iterations))
    inl = sorted(int(i) for i in known_inliers)
    if any(not 0 <= i < graph.size() for i in inl):
        raise ValueError(f"known_inliers: expected factor indices in [0, {graph.size()}), got {inl[:3]}...")
    gp.setKnownInliers(inl)
    opt = gtsam.GncLMOptimizer(graph, initial, gp)
    opt.setInlierCostThresholdsAtProbability(float(params.inlier_probability))
    values = opt.optimize()
    return values, opt.getWeights()
