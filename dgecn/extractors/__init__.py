"""2D-3D correspondence extractors and their common output, ``Correspondences``."""

from .base import Correspondences

__all__ = ["Correspondences"]
