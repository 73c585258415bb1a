"""trunkslam: tree trunks as landmarks for robots.

The toolkit's libraries are the top-level packages ``scenes`` (built-in scene specs), ``sim`` (the
MuJoCo forest simulator), ``landmarks`` (the trunk detector) and ``slam`` (observations, association,
EKF and factor-graph back ends, metrics). This package is the application that joins them: the closed
loop (a simulated run, an image folder or a ROS bag through detection and both back ends), the oracle
detector, the detector's score on a run, loop reports, the live view, sweeps, and the ``trunkslam``
command.

The application's names are imported on first use, so that ``import trunkslam`` (for ``__version__``
or the command line) does not load MuJoCo or gtsam.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "LoopParams": "trunkslam._loop_params",
    "LoopResult": "trunkslam._closed_loop",
    "closed_loop": "trunkslam._closed_loop",
    "Sequence": "trunkslam._sequence",
    "read_sequence": "trunkslam._sequence",
    "read_bag": "trunkslam._bag",
    "export_bag": "trunkslam._bag_export",
    "write_sequence_report": "trunkslam._report",
    "OracleParams": "trunkslam._oracle",
    "oracle_detections": "trunkslam._oracle",
    "DetectorErrorModel": "trunkslam._error_model",
    "fit_error_model": "trunkslam._error_model",
    "save_error_model": "trunkslam._error_model",
    "load_error_model": "trunkslam._error_model",
    "measure_detection_errors": "trunkslam._error_stats",
    "error_statistics": "trunkslam._error_stats",
    "MeasuredOracle": "trunkslam._oracle_measured",
    "evaluate_detector_run": "trunkslam._detector_eval",
    "write_report": "trunkslam._report",
    "SweepConfig": "trunkslam._sweep",
    "load_sweep_config": "trunkslam._sweep",
    "run_sweep": "trunkslam._sweep",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'trunkslam' has no attribute {name!r}")
