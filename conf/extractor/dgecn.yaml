# DGECN's extractor (paper 3.1-3.3): shared backbone, FCN segmentation -> instances, depth net with
# the DRN, KFA, dense fusion, per-cell keypoint offsets + confidences -> top-M hypotheses.
# A partial: the model builds it for the dataset's objects. Why each default is what it is, with
# the figures that chose it: docs/dgecn_defaults.md.
defaults:
  - backbone: efficientnet_lite0   # extractor/backbone=efficientnet_lite0|efficientnet_lite1|efficientnet_lite2|resnet: ImageNet-pretrained
                                   # Lite0 (its weights are in a PyPI wheel, a core dependency); why: docs/dgecn_defaults.md
  - _self_

_target_: dgecn.extractors.DGECNExtractor
_partial_: true
num_groups: 9             # the FPS keypoints + the centre (data.num_keypoints + 1)
num_hypotheses: 64        # per keypoint, handed to the PnP head
fpn_channels: 64
roi_size: 128             # zoom-in crop (pixels) ...
out_size: 32              # ... and its correspondence grid (roi_size / 4)
roi_features: align       # align: the full image's FPN features resampled on the RoI grid (RoIAlign, one backbone pass; on 2 CPU
                          # cores half the RoIs' cost) | crop: the backbone + FPN again on each RoI's zoom-in crop (the paper's sizes,
                          # profile=paper; profile=cpu|cpu_long on synth keep it). Why: docs/dgecn_defaults.md
roi_depth: drn            # drn: the hypotheses' 3D points from the DRN depth (the paper) | refine: that depth x exp(r), r per cell from
                          # a head on the fused RoI features + log(DRN median / (diameter x f / roi_scale)), trained on the GT depth
                          # (model.lambdas.roi_depth; ours)
roi_context: 0            # levels of a RoI-wide encoder-decoder between the fusion and the heads (2: 32 -> 16 -> 8 cells and back; a cell
                          # sees about 20 of the 32 cells, not 5); 0 = none, the paper's head (ours)
xyz_aux: false            # true: an auxiliary head regresses each cell's model coordinates (GDR-Net's xyz map, L1 in the visible mask,
                          # model.lambdas.xyz) from the fused features the keypoint head reads; the hypotheses stay the keypoints (ours)
use_depth: true           # Table 4: the depth features G_d and G_l in the extractor
depth_net: null           # run the depth net (L_d; the hypotheses' 3D points for DG-PnP) without G_d/G_l too; null = use_depth
depth:
  min_depth: ${oc.select:data.depth_range.0,0.1}
  max_depth: ${oc.select:data.depth_range.1,3.0}
  tau: 0.1                # DRN: |D_A - D_B| > tau x mean -> uncertain
  drn: remove             # remove (paper) | mean | off
  loss: photometric       # photometric (self-supervised, neighbour views; the paper) | supervised (GT depth) | both
  smoothness: 1.0e-3      # edge-aware smoothness weight (Monodepth2)
  photometric_scale: 0.5  # the photometric loss at half the image size (its cost /4; 1 = full size)
  object_weight: 1.0      # supervised/both: the objects' pixels (visible masks) weigh this x the background's in the GT-depth term
kfa:
  k: 8
  channels: 32
  hidden: 32
  scale: 0.05             # metres per unit of the neighbours' relative positions
  window: 3               # cells: the neighbours are looked for in a 7x7 window first, exhaustively where it cannot hold them (the same
                          # neighbours: 99.9 % of the pixels' sets identical on a trained DRN's depth, the rest equal distances; 4x faster); null = exhaustive
depth_channels: 32
coords: true              # the cells' RoI coordinates as 2 more channels of the correspondence head
class_aware: true         # one output slice per object, picked by the RoI's obj_id (GDR-Net's class-aware heads)
fuse_channels: 64
conf_scale: 4.0           # confidence target exp(-error / conf_scale), grid cells (ours; the paper gives none; SegDriven's exp(-error)
                          # is 1). profile=cpu|cpu_long on synth keep 1 (conf/sizing/). Why: docs/dgecn_defaults.md
keypoint_head: heatmap    # heatmap (ours): per keypoint a softmax over the RoI's cells + sub-cell offsets, hypotheses = its likeliest
                          # cells anywhere in the RoI | offset: per-cell votes + confidences (the paper's, SegDriven's; profile=cpu|paper
                          # keep it). Why: docs/dgecn_defaults.md
heatmap_sigma: 1.5        # heatmap: the target Gaussian's width, cells
heatmap_weight: 10.0      # heatmap: its terms' weight in loss_kp, x model.lambdas.kp (0.1, chosen for the offsets' cells) = 1
seg_gamma: 2.0            # focal loss
min_area: 4               # smallest instance, stride-4 cells
pad_scale: ${oc.select:data.pad_scale,1.5}
mask_threshold: 0.5
symmetry_aware: true      # true: keypoint targets of symmetric objects from their canonical equivalent pose (closest to the
                          # camera frame), so a flipped brick or a turned cone has one target (ours; a heatmap's modes would
                          # otherwise split between the equivalents) | false (the paper's; profile=cpu|paper keep it)
