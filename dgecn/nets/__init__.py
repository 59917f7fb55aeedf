"""Image networks of the extractors: backbones (ResNet, EfficientNet-Lite0/1/2), FPN, depth net + DRN, segmentation, KFA, the RoI context block."""

from .backbones import BACKBONES, build_backbone
from .depth import DepthDecoder, DepthNet, disparity_to_depth, drn_refine
from .efficientnet import EfficientNetLite, EfficientNetLite0
from .fpn import FPNDecoder
from .kfa import KNNFeatureAggregation
from .resnet import RESNET_LAYERS, BackboneWeightsError, BasicBlock, Bottleneck, ResNet
from .roi_context import RoIContext
from .segmentation import SegmentationHead, instances_from_segmentation

__all__ = [
    "BACKBONES",
    "EfficientNetLite",
    "EfficientNetLite0",
    "build_backbone",
    "RESNET_LAYERS",
    "BackboneWeightsError",
    "BasicBlock",
    "Bottleneck",
    "DepthDecoder",
    "DepthNet",
    "FPNDecoder",
    "KNNFeatureAggregation",
    "ResNet",
    "RoIContext",
    "SegmentationHead",
    "disparity_to_depth",
    "drn_refine",
    "instances_from_segmentation",
]
