"""Lightning callbacks (training guards, visualisation), Hydra callbacks and the resumable CSV logger."""

from .bop_results import BOPResultsWriter
from .csv_logger import ResumableCSVLogger
from .dgecn_images import DGECNImageLogger, dgecn_panel
from .finite_check import FiniteCheck
from .pose_images import PoseImageLogger, draw_pose_overlay
from .resume_state import ResumeState

__all__ = ["BOPResultsWriter", "DGECNImageLogger", "dgecn_panel", "FiniteCheck", "PoseImageLogger", "draw_pose_overlay", "ResumableCSVLogger", "ResumeState"]
