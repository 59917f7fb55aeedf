"""Training losses (paper section 3.4): L_d, L_s, L_k (offsets, or our heatmap form) and L_p, and the dense xyz term of GDR-Net (and of ``extractor.xyz_aux``)."""

from .depth import photometric_error, photometric_loss, smoothness_loss, ssim_dissimilarity, ssim_stats, supervised_depth_loss, unwarped_error, warp_view
from .keypoint import confidence_loss, heatmap_keypoints, heatmap_loss, heatmap_targets, keypoint_error_sums, keypoint_error_vs_centre, keypoint_loss
from .pose import point_matching_loss, reprojection_loss
from .segmentation import focal_loss
from .xyz import xyz_error_vs_centre, xyz_loss

__all__ = [
    "confidence_loss",
    "focal_loss",
    "heatmap_keypoints",
    "heatmap_loss",
    "heatmap_targets",
    "keypoint_error_vs_centre",
    "keypoint_error_sums",
    "keypoint_loss",
    "photometric_error",
    "photometric_loss",
    "point_matching_loss",
    "reprojection_loss",
    "smoothness_loss",
    "ssim_dissimilarity",
    "ssim_stats",
    "supervised_depth_loss",
    "unwarped_error",
    "warp_view",
    "xyz_error_vs_centre",
    "xyz_loss",
]
