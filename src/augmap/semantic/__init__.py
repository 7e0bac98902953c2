"""RGB-D semantics: camera models, depth alignment, projection into the map, detectors, and
multi-view fusion of object masks into labelled map objects."""

from augmap.merge.objects import ACTIONS, DEFAULT_ACTIONS, ObjectAction, action_for
from augmap.semantic.camera import (
    Intrinsics,
    align_depth_to_color,
    backproject,
    depth_from_millimetres,
)
from augmap.semantic.detectors import (
    Detection,
    Detector,
    GroundTruthDetector,
    OnnxSegmentationDetector,
    RGBDFrame,
    ground_truth_detections,
)
from augmap.semantic.fusion import FusionParams, SemanticFusion
from augmap.semantic.objects import SemanticObject
from augmap.semantic.projection import (
    MapPoints,
    camera_mount,
    map_from_camera,
    model_error_profile,
    project,
    project_angle_model,
    project_pinhole,
)

__all__ = [
    "ACTIONS",
    "DEFAULT_ACTIONS",
    "Detection",
    "Detector",
    "FusionParams",
    "GroundTruthDetector",
    "Intrinsics",
    "MapPoints",
    "ObjectAction",
    "OnnxSegmentationDetector",
    "RGBDFrame",
    "SemanticFusion",
    "SemanticObject",
    "action_for",
    "align_depth_to_color",
    "backproject",
    "camera_mount",
    "depth_from_millimetres",
    "ground_truth_detections",
    "map_from_camera",
    "model_error_profile",
    "project",
    "project_angle_model",
    "project_pinhole",
]
