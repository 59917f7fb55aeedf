"""Training losses (paper section 3.4)."""

from .pose import point_matching_loss, reprojection_loss

__all__ = ["point_matching_loss", "reprojection_loss"]
