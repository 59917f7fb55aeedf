"""PnP heads: one interface (``PnPHead.forward(corr) -> PoseEstimate``), one module per head."""

from .base import PnPHead, PoseEstimate
from .learned import LearnedPnPHead
from .bpnp import BPnP, bpnp_solve
from .cluster import ClusterPnP
from .dgpnp import DGPnP
from .oracle import OraclePnP
from .patch import PatchPnP, splat_hypotheses
from .pointnet import PointNetPnP
from .ransac_epnp import RansacEPnP, RansacParams, solve_ransac_epnp
from .uncertainty import UncertaintyPnP, keypoint_distributions, uncertainty_pnp

__all__ = [
    "BPnP",
    "ClusterPnP",
    "DGPnP",
    "LearnedPnPHead",
    "OraclePnP",
    "PatchPnP",
    "PnPHead",
    "PointNetPnP",
    "PoseEstimate",
    "RansacEPnP",
    "RansacParams",
    "UncertaintyPnP",
    "bpnp_solve",
    "keypoint_distributions",
    "solve_ransac_epnp",
    "splat_hypotheses",
    "uncertainty_pnp",
]
