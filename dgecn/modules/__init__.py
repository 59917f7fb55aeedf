"""LightningModules: one base (metrics, test conditions, results, optimiser), one per stage."""

from .base import PoseModule, PoseTargets, pose_targets
from .dgecn import DGECN, match_instances
from .pnp_stage import PnPStage

__all__ = ["DGECN", "PnPStage", "PoseModule", "PoseTargets", "match_instances", "pose_targets"]
