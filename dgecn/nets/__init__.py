"""Image networks of the extractors: backbone, FPN, depth net + DRN, segmentation, KFA."""

from .depth import DepthDecoder, DepthNet, disparity_to_depth, drn_refine
from .fpn import FPNDecoder
from .kfa import KNNFeatureAggregation
from .resnet import RESNET_LAYERS, BackboneWeightsError, BasicBlock, Bottleneck, ResNet
from .segmentation import SegmentationHead, instances_from_segmentation

__all__ = [
    "RESNET_LAYERS",
    "BackboneWeightsError",
    "BasicBlock",
    "Bottleneck",
    "DepthDecoder",
    "DepthNet",
    "FPNDecoder",
    "KNNFeatureAggregation",
    "ResNet",
    "SegmentationHead",
    "disparity_to_depth",
    "drn_refine",
    "instances_from_segmentation",
]
