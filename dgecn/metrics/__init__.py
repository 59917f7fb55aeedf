"""Pose metrics: functional BOP-style errors, recall/AUC summaries and the ``PoseMetrics`` Metric."""

from .functional import (
    RECALL_KEYS,
    PointIndex,
    add,
    adi,
    auc_thresholds,
    auc_vocap,
    proj,
    proj_sym,
    summarize_pose_errors,
)
from .pose_metrics import PoseMetrics

__all__ = [
    "RECALL_KEYS",
    "PointIndex",
    "PoseMetrics",
    "add",
    "adi",
    "auc_thresholds",
    "auc_vocap",
    "proj",
    "proj_sym",
    "summarize_pose_errors",
]
