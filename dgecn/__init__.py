"""dgecn: Depth-Guided Edge Convolutional Network (CVPR 2022) and learned-PnP ablations."""

__version__ = "0.1.0"
