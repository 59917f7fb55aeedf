"""Lightning callbacks (training guards, visualisation) and Hydra callbacks."""

from .finite_check import FiniteCheck
from .pose_images import PoseImageLogger, draw_pose_overlay

__all__ = ["FiniteCheck", "PoseImageLogger", "draw_pose_overlay"]
