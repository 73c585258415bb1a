"""One interface for the SLAM back ends, chosen by name.

A back end is fed one frame at a time::

    backend = make_backend("gtsam", SlamParams())
    for odometry, observations in stream:
        backend.predict(odometry)           # (dx, dy, dtheta) in the robot frame of the previous pose
        backend.update(observations)        # list of Observation (may be empty)
    backend.finalize()                      # optional final batch step (gtsam); a no-op for the EKF
    est = backend.estimate()                # poses (N, 3), landmarks {id: (xy, cov)}, ...
"""

from __future__ import annotations

from slam.ekf import EkfSlam, InverseDepthEkfSlam, resolve_inverse_depth
from slam.graph import GraphSlam
from slam._params import SlamParams
from slam._types import Backend

__all__ = ["make_backend", "BACKENDS"]

BACKENDS = ("ekf", "gtsam")


def make_backend(name: str, params: SlamParams | None = None, landmark_ids=None) -> Backend:
    """Create a back end by name.

    Parameters
    ----------
    name : str
        "ekf" (filterpy EKF-SLAM; the inverse-depth EKF of :mod:`slam.ekf._inverse` with known association
        on bearing-only streams, :func:`slam.ekf.resolve_inverse_depth`) or "gtsam" (iSAM2 factor
        graph).
    params : SlamParams, optional
        Defaults to ``SlamParams()``.
    landmark_ids : iterable of int, optional
        Known association: the landmark ids observations may carry (others raise ValueError).

    Returns
    -------
    Backend
    """
    if params is None:
        params = SlamParams()
    if not isinstance(params, SlamParams):
        raise TypeError(f"params: expected slam.SlamParams, got {type(params).__name__}")
    if not isinstance(name, str) or name.lower() not in BACKENDS:
        raise ValueError(f"backend name: expected one of {BACKENDS}, got {name!r}")
    if name.lower() == "ekf":
        if params.association.loop_closure is not None:
            raise ValueError("SlamParams.association.loop_closure: the EKF back end cannot apply the merges of "
                             "the loop-closure registration (a filter cannot re-key past sightings); use "
                             "backend 'gtsam' or loop_closure=None")
        inverse = resolve_inverse_depth(params)     # None: the Euclidean EKF
        if inverse is not None:
            return InverseDepthEkfSlam(params, landmark_ids, inverse=inverse)
        return EkfSlam(params, landmark_ids)
    return GraphSlam(params, landmark_ids)
