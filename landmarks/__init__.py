"""The trunk detector of Ali (2010, MSc thesis), one private module per stage of chapter 2."""

__all__: list[str] = []

# appearance stages, thesis sections 2.2-2.6
from landmarks._color import CDMParams, ColorModel, color_distance_map  # noqa: E402
from landmarks._color_fit import ColorTrainParams, fit_color_model  # noqa: E402
from landmarks._diffusion import DiffusionParams, anisotropic_diffusion  # noqa: E402
from landmarks._edgeflow import EdgeFlowParams, modified_edge_flow  # noqa: E402
from landmarks._gabor import EdgeEnergyParams, GaborParams, HysteresisParams, edge_energies  # noqa: E402
from landmarks._gabor_edges import GaborEdgeParams, gabor_vertical_edges  # noqa: E402
from landmarks._regional import (  # noqa: E402
    BandStats, EdgeMaskParams, band_statistics, contour_polarity, edge_classification_mask, suitable_band)
from landmarks._stages import IntensityParams, StageParams, Stages, compute_stages, save_stage_panels  # noqa: E402
from landmarks._validate import check_image  # noqa: E402

__all__ += [
    "ColorModel", "ColorTrainParams", "CDMParams", "fit_color_model", "color_distance_map",
    "DiffusionParams", "anisotropic_diffusion",
    "GaborParams", "HysteresisParams", "EdgeEnergyParams", "edge_energies",
    "EdgeFlowParams", "modified_edge_flow",
    "GaborEdgeParams", "gabor_vertical_edges",
    "EdgeMaskParams", "edge_classification_mask", "contour_polarity", "suitable_band", "BandStats",
    "band_statistics",
    "IntensityParams", "StageParams", "Stages", "compute_stages", "save_stage_panels",
    "check_image",
]

# grouping into trunks (section 2.7), the Asmar baseline, detection JSON, evaluation
from landmarks._detector import DetectorParams, Trunk, detect_trunks  # noqa: E402
from landmarks._evaluate import DetectorScore, evaluate_frame, evaluate_photos  # noqa: E402
from landmarks._evaluate_boxes import BoxEvalParams, evaluate_box_frame, evaluate_box_photos, read_yolo_boxes  # noqa: E402,E501
from landmarks._io import read_detections, write_detections  # noqa: E402

__all__ += [
    "Trunk",
    "DetectorParams",
    "detect_trunks",
    "read_detections",
    "write_detections",
    "DetectorScore",
    "evaluate_frame",
    "evaluate_photos",
    "BoxEvalParams",
    "read_yolo_boxes",
    "evaluate_box_frame",
    "evaluate_box_photos",
]
