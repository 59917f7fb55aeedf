# DGECN's extractor (paper 3.1-3.3): shared ResNet, FCN segmentation -> instances, depth net with
# the DRN, KFA, dense fusion, per-cell keypoint offsets + confidences -> top-M hypotheses.
# A partial: the model builds it for the dataset's objects.
defaults:
  - backbone: efficientnet_lite0   # extractor/backbone=efficientnet_lite0|efficientnet_lite1|efficientnet_lite2|resnet: ImageNet-pretrained Lite0 (its weights are in
                                   # a PyPI wheel, a core dependency): python train.py scored 8.3 % ADD(-S)@0.1d on synth in 25 min (pnp.translation=lsq),
                                   # the from-scratch ResNet-18 at width 0.5 2.9 % in 20 min on the same test split (docs/dgecn_synth_measurements.md).
                                   # Lite2 (the extra .[lite]) at the default of 2026-12-24 (conf_scale 1): 18.2 / 22.3 % (seeds 42 / 1) against Lite0's 23.2 / 21.0 on the same host, a step 1.03 x.
  - _self_

_target_: dgecn.extractors.DGECNExtractor
_partial_: true
num_groups: 9             # the FPS keypoints + the centre (data.num_keypoints + 1)
num_hypotheses: 64        # per keypoint, handed to the PnP head
fpn_channels: 64
roi_size: 128             # zoom-in crop (pixels) ...
out_size: 32              # ... and its correspondence grid (roi_size / 4)
roi_features: align       # align: the full image's FPN features resampled on the RoI grid (RoIAlign, one backbone pass) | crop: the
                          # backbone + FPN again on each RoI's zoom-in crop (the paper's sizes, profile=paper). On 2 CPU cores align
                          # halves the RoIs' cost (a step 3.6 -> 2.6 s before L_p): python train.py 31.2 % ADD(-S)@0.1d in 25.5 min against
                          # crop's 18.4 % in 28 (one run each; eight runs of align in all: 18.0-31.2 %, mean 23.5, the log); profile=cpu|cpu_long on synth keep crop
roi_depth: drn            # drn: the hypotheses' 3D points from the DRN depth (the paper) | refine: that depth x exp(r), r per cell from
                          # a head on the fused RoI features + log(DRN median / (diameter x f / roi_scale)), trained on the GT depth (model.lambdas.roi_depth)
                          # (ours). Measured: it lowers the hypotheses' depth error on the objects 0.047 -> 0.042, python train.py 22.5 % (the log)
roi_context: 0            # levels of a RoI-wide encoder-decoder between the fusion and the heads (2: 32 -> 16 -> 8 cells and back; a cell
                          # sees about 20 of the 32 cells, not 5); 0 = none, the paper's head (ours; docs/dgecn_synth_measurements.md).
                          # 2 with profile=cpu_long: rotation alone 75.8 / 66.3 % (seeds 5 / 3; five runs without: 56.8-69.5, seed 3's 63.0),
                          # on seed 3's GT RoIs 64.8 % against 64.6 % without: the seed, not the option; with python train.py (576 steps)
                          # 24.6 % (the default's spread: 18.0-31.2 %)
xyz_aux: false            # true: an auxiliary head regresses each cell's model coordinates (GDR-Net's xyz map, L1 in the visible mask,
                          # model.lambdas.xyz) from the fused features the keypoint head reads; the hypotheses stay the keypoints (ours)
use_depth: true           # Table 4: the depth features G_d and G_l in the extractor
depth_net: null           # run the depth net (L_d; the hypotheses' 3D points for DG-PnP) without G_d/G_l too; null = use_depth
depth:
  min_depth: ${oc.select:data.depth_range.0,0.1}
  max_depth: ${oc.select:data.depth_range.1,3.0}
  tau: 0.1                # DRN: |D_A - D_B| > tau x mean -> uncertain
  drn: remove             # remove (paper) | mean | off
  loss: photometric       # photometric (self-supervised, neighbour views; the paper) | supervised (GT depth; python train.py at object_weight 10 with
                          # data.num_neighbours=0: 28.5 / 19.9 % at two seeds, the default 23.2 / 21.0 % beside them) | both (profile=cpu_long: 39.3 % against 40.3 %, 40.7 % at object_weight 10; the log)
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
conf_scale: 4.0           # confidence target exp(-error / conf_scale), grid cells (ours; the paper gives none). At 1 (SegDriven's exp(-error))
                          # the hypotheses' ~5-cell errors at 576 steps make nearly every target exp(-5) = 0.007; python train.py at 4
                          # against 1, the same seeds: 24.6 / 26.4 / 23.9 % against 21.0 / 23.2 / 21.9 (seeds 1 / 42 / 3), at 8 21.5 % (seed 42)
                          # profile=cpu|cpu_long on synth keep 1 (conf/sizing/: measured at 1; at cpu_long 4 scored 28.6 % against 32.3 %)
seg_gamma: 2.0            # focal loss
min_area: 4               # smallest instance, stride-4 cells
pad_scale: ${oc.select:data.pad_scale,1.5}
mask_threshold: 0.5
symmetry_aware: false     # true: keypoint targets of symmetric objects from their canonical equivalent pose (closest to the
                          # camera frame), so a flipped brick or a turned cone has one target. Off: python train.py 20.5 % (seed 42,
                          # rotation alone 45.6 %, the asymmetric objects' not faster), inside the default's spread (docs/dgecn_synth_measurements.md)
