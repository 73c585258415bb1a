"""MuJoCo forest simulator: spec -> layout -> textures -> MJCF -> off-screen renders and ground truth."""

from sim._camera import DISTORTION_MODELS, PinholeCamera, pose_to_matrix, robot_to_world, world_to_robot
from sim._camera_file import read_camera_mount, read_camera_yaml, write_camera_yaml
from sim._gl import select_backend
from sim._layout import Tree
from sim._rundir import (Run, TreeRecord, read_run, write_frame, write_labels, write_mask,
                         write_odometry_csv, write_poses_csv, write_run_json, write_trees_csv)
from sim._sensor import apply_sensor, sensor_rng
from sim._simulate import simulate
from sim._traverse import (OdometryNoise, integrate_odometry, make_path, relative_motion,
                           simulate_odometry, trajectory)
from sim._world import World, build_world, silhouette_mask, trunk_labels

__all__ = [
    "PinholeCamera", "DISTORTION_MODELS", "read_camera_yaml", "read_camera_mount", "write_camera_yaml", "pose_to_matrix", "robot_to_world", "world_to_robot",
    "simulate", "build_world", "World", "Tree", "trunk_labels", "silhouette_mask",
    "read_run", "Run", "TreeRecord", "write_run_json", "write_trees_csv", "write_poses_csv",
    "write_odometry_csv", "write_frame", "write_mask", "write_labels",
    "trajectory", "make_path", "relative_motion", "OdometryNoise", "simulate_odometry",
    "integrate_odometry", "select_backend", "apply_sensor", "sensor_rng",
]
