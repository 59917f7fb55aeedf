"""2D-3D correspondence extractors and their common output, ``Correspondences``."""

from .base import Correspondences
from .dgecn import DGECNExtractor
from .pvnet import PVNetExtractor
from .simulated import SimulatedExtractor

__all__ = ["Correspondences", "DGECNExtractor", "PVNetExtractor", "SimulatedExtractor"]
