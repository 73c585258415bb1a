"""MuJoCo forest simulator: spec -> layout -> textures -> MJCF -> off-screen renders and ground truth."""

from sim._camera import PinholeCamera, pose_to_matrix, robot_to_world, world_to_robot

__all__ = ["PinholeCamera", "pose_to_matrix", "robot_to_world", "world_to_robot"]
