"""SLAM with trunk bases as landmarks: observations, data association, EKF, factor graph, metrics."""

from slam.association import AssociationParams, Associator, predict_observation, triangulate
from slam._loop_closure import LoopClosureParams, Registration, register_landmarks
from slam._backend import Backend, Estimate, OdometryNoise, SlamParams, make_backend
from slam._metrics import (ate_rmse, dead_reckoning, evaluate_run, map_metrics, pose_nees,
                           rpe_per_metre)
from slam._observations import Observation, ObservationParams, observations_from_pixels
from slam._world2d import World2DParams, simulate_world

__all__ = ["Observation", "ObservationParams", "observations_from_pixels",
           "AssociationParams", "Associator", "predict_observation", "triangulate",
           "LoopClosureParams", "Registration", "register_landmarks",
           "Backend", "Estimate", "OdometryNoise", "SlamParams", "make_backend",
           "ate_rmse", "rpe_per_metre", "map_metrics", "pose_nees", "dead_reckoning", "evaluate_run",
           "World2DParams", "simulate_world"]
