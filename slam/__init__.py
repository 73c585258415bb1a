"""SLAM with trunk bases as landmarks: observations, data association, EKF, factor graph, metrics."""

from slam.association import (AssociationParams, Associator, CandidateParams, GateParams, predict_observation,
                              triangulate)
from slam._loop_closure import LoopClosureParams, Registration, register_landmarks
from slam._backend import make_backend
from slam._params import (BatchLandmarkParams, DiameterParams, EkfParams, EndOfRunParams, GraphParams,
                          InverseDepthParams, OdometryNoise, PruneParams, SlamParams, StreamParams)
from slam._types import Backend, Estimate
from slam._consistency import ConsistencyParams, consistency
from slam._metrics import (ate_rmse, dead_reckoning, evaluate_run, map_metrics, pose_nees,
                           rpe_per_metre)
from slam._observations import Observation, ObservationParams, observations_from_pixels
from slam.datasets import World2DParams, simulate_world

__all__ = ["Observation", "ObservationParams", "observations_from_pixels",
           "AssociationParams", "GateParams", "CandidateParams", "Associator", "predict_observation", "triangulate",
           "LoopClosureParams", "Registration", "register_landmarks",
           "Backend", "Estimate", "make_backend", "SlamParams", "StreamParams", "OdometryNoise", "EkfParams",
           "InverseDepthParams", "DiameterParams", "GraphParams", "EndOfRunParams", "BatchLandmarkParams",
           "PruneParams",
           "ate_rmse", "rpe_per_metre", "map_metrics", "pose_nees", "dead_reckoning", "evaluate_run",
           "World2DParams", "simulate_world", "ConsistencyParams", "consistency"]
