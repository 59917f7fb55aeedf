"""2D-3D correspondence extractors and their common output, ``Correspondences``."""

from .base import Correspondences
from .dgecn import DGECNExtractor
from .gdrnet import GDRNetExtractor
from .pvnet import PVNetExtractor
from .segdriven import SegDrivenExtractor, bbox_keypoints
from .simulated import SimulatedExtractor

__all__ = ["Correspondences", "DGECNExtractor", "GDRNetExtractor", "PVNetExtractor", "SegDrivenExtractor", "SimulatedExtractor", "bbox_keypoints"]
