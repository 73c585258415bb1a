"""Data for the back ends: the 2-D simulated world and the Victoria Park file."""

from slam.datasets._victoria import (VictoriaPark, association_score, fill_missing_landmarks, graph_error,
                                     load_victoria, odometry_consistency, reference_residuals, reference_solution,
                                     run_victoria, victoria_graph, victoria_odometry_cov_scale)
from slam.datasets._victoria_plot import plot_victoria
from slam.datasets._world2d import World2D, World2DParams, circular_loop, random_forest, run_world, simulate_world

__all__ = ["World2DParams", "World2D", "random_forest", "circular_loop", "simulate_world", "run_world",
           "VictoriaPark", "load_victoria", "victoria_graph", "reference_solution", "graph_error",
           "fill_missing_landmarks", "reference_residuals", "run_victoria", "association_score",
           "odometry_consistency", "victoria_odometry_cov_scale", "plot_victoria"]
