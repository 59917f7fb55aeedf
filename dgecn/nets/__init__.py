"""Image networks of the extractors (DESIGN: backbone, depth net + DRN, segmentation, KFA).

So far: the torchvision-compatible ResNet backbones."""

from .resnet import RESNET_LAYERS, BackboneWeightsError, BasicBlock, Bottleneck, ResNet

__all__ = ["RESNET_LAYERS", "BackboneWeightsError", "BasicBlock", "Bottleneck", "ResNet"]
