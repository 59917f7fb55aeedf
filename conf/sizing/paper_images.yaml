# @package _global_
# The paper's network on images (shared by paper_synth, paper_lmo, paper_ycbv), for a GPU:
# ResNet-50 at full width (paper 3: "we use ResNet50 to extract the 2D features"; point
# extractor.backbone.weights at a local torchvision resnet50 file for ImageNet weights), 256-px
# zoom-in RoIs with 64 x 64 correspondence grids (GDR-Net's sizes, which DGECN follows), wider
# fusion. The paper gives no schedule; the lr is GDR-Net's order for fine-tuning a ResNet-50.
# The ResNet's every field is set here, so it replaces the default Lite0 (a group override is
# not allowed in a sizing file).
extractor:
  backbone:
    name: resnet
    depth: 50
    width: 1.0
    weights: null           # a local torchvision resnet50 file for ImageNet weights
    channels_last: false
  fpn_channels: 128
  roi_size: 256
  out_size: 64
  roi_features: crop        # zoom-in crops through the backbone again (GDR-Net's dynamic zoom-in)
  keypoint_head: offset     # the paper's correspondence head (3.3): per-cell offsets + confidences
  symmetry_aware: false     # the paper's targets: the annotated pose
  depth_channels: 64
  fuse_channels: 128
  kfa:
    channels: 64
    hidden: 64
model:
  optimizer:
    lr: 2.0e-4
trainer:
  accelerator: gpu
dgpnp_refine: none          # the paper's DG-PnP: its pose as regressed, no LM (conf/pairing/dgecn_dgpnp.yaml)
