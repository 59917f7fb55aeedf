"""PnP heads: one interface (``PnPHead.forward(corr) -> PoseEstimate``), one module per head."""

from .base import PnPHead, PoseEstimate, decode_allo6d_site
from .pointnet import PointNetPnP
from .ransac_epnp import RansacEPnP, RansacParams, solve_ransac_epnp

__all__ = ["PnPHead", "PointNetPnP", "PoseEstimate", "RansacEPnP", "RansacParams", "decode_allo6d_site", "solve_ransac_epnp"]
