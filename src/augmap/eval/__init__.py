"""Evaluation: map and object IoU, semantic completeness, position error, object precision and
recall, detection mAP (COCO-style)."""

from augmap.eval.metrics import (
    DetectionReport,
    ObjectMatch,
    ObjectReport,
    TruthObject,
    average_precision,
    detection_map,
    evaluate_detector,
    evaluate_objects,
    map_iou,
    mask_iou,
    match_objects,
    object_iou,
    polygon_iou,
    position_error,
    rasterize_polygon,
    semantic_completeness,
)

__all__ = [
    "DetectionReport",
    "ObjectMatch",
    "ObjectReport",
    "TruthObject",
    "average_precision",
    "detection_map",
    "evaluate_detector",
    "evaluate_objects",
    "map_iou",
    "mask_iou",
    "match_objects",
    "object_iou",
    "polygon_iou",
    "position_error",
    "rasterize_polygon",
    "semantic_completeness",
]
