"""Pose metrics: functional BOP-style errors, recall/AUC summaries and the ``PoseMetrics`` Metric."""

from .functional import (
    MEDIAN_KEYS,
    PART_KEYS,
    RECALL_KEYS,
    PointIndex,
    add,
    add_median_errors,
    add_part_recalls,
    adi,
    auc_thresholds,
    auc_vocap,
    proj,
    proj_sym,
    rotation_error,
    summarize_pose_errors,
)
from .pose_metrics import PoseMetrics

__all__ = [
    "MEDIAN_KEYS",
    "PART_KEYS",
    "RECALL_KEYS",
    "PointIndex",
    "PoseMetrics",
    "add",
    "add_median_errors",
    "add_part_recalls",
    "adi",
    "auc_thresholds",
    "auc_vocap",
    "proj",
    "proj_sym",
    "rotation_error",
    "summarize_pose_errors",
]
