"""Lightning callbacks (training guards, visualisation) and Hydra callbacks."""

from .bop_results import BOPResultsWriter
from .finite_check import FiniteCheck
from .pose_images import PoseImageLogger, draw_pose_overlay

__all__ = ["BOPResultsWriter", "FiniteCheck", "PoseImageLogger", "draw_pose_overlay"]
