"""SLAM with trunk bases as landmarks: observations, data association, EKF, factor graph, metrics."""

__all__: list[str] = []
