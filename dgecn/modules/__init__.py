"""LightningModules: one base (metrics, test conditions, results, optimiser), one per stage."""

from .base import PoseModule, PoseTargets, pose_targets
from .pnp_stage import PnPStage

__all__ = ["PnPStage", "PoseModule", "PoseTargets", "pose_targets"]
