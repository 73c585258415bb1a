"""The trunk detector of Ali (2010, MSc thesis), one private module per stage of chapter 2."""

__all__: list[str] = []

# part 2 (issue 4): grouping into trunks, the Asmar baseline, detection JSON, evaluation
from landmarks._detector import DetectorParams, Trunk, detect_trunks  # noqa: E402
from landmarks._evaluate import DetectorScore, evaluate_frame, evaluate_photos, evaluate_run  # noqa: E402
from landmarks._io import read_detections, write_detections  # noqa: E402

__all__ += [
    "Trunk",
    "DetectorParams",
    "detect_trunks",
    "read_detections",
    "write_detections",
    "DetectorScore",
    "evaluate_frame",
    "evaluate_run",
    "evaluate_photos",
]
