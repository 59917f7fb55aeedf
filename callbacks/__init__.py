"""Lightning callbacks (training guards, visualisation) and Hydra callbacks."""

from .bop_results import BOPResultsWriter
from .dgecn_images import DGECNImageLogger, dgecn_panel
from .finite_check import FiniteCheck
from .pose_images import PoseImageLogger, draw_pose_overlay
from .resume_state import ResumeState

__all__ = ["BOPResultsWriter", "DGECNImageLogger", "dgecn_panel", "FiniteCheck", "PoseImageLogger", "draw_pose_overlay", "ResumeState"]
