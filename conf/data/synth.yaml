# Our built-in synthetic BOP dataset, rendered on first use into ${paths.data_dir}/synth_<key>
# (key = hash of the `synth` parameters) and reused afterwards. Set `root` to use a dataset
# written with `python -m datamodules.synth --out DIR`.
defaults:
  - augment: default   # data/augment: training-only augmentation (conf/data/augment/default.yaml); data.augment=null = none
  - _self_

_target_: datamodules.bop.BOPDataModule
dataset: synth
root: null
cache_dir: ${paths.data_dir}
synth:                    # SynthParams (datamodules/synth/generate.py); ~100 s on 2 CPU cores with EGL (105 s for 113 scenes, 2026-12-25)
  scenes: 96              # train_pbr scenes (768 images): python train.py's 6 epochs of them fit in 30 min (docs/dgecn_defaults.md)
  test_scenes: 3
  val_scenes: 10          # the val split, read at val_image_stride 2 (40 images, ~170 instances; docs/dgecn_defaults.md)
  views: 8                # static-scene camera views (neighbour views for the photometric loss) ...
  clip_views: 2           # ... in short camera paths of this many views, 4-8 deg apart: each view has a close neighbour
  width: 320
  height: 240
  focal: 360.0
  num_objects: 5          # drill, bracket, brick (discrete sym.), cone (continuous sym.), mug
  seed: 0
  version: 2              # scene seeds: 2 = (seed, split, scene): the test/val scenes are the same whatever `scenes` is; 1 = the old (seed, index over the splits), for runs measured before
  gt_info: full           # scene_gt_info of a truncated object: full = its whole silhouette (BOP's calc_gt_info: visib_fract falls with truncation); in_image = the pixels inside the image (the data before 2026-12-25, for runs measured on it)
train_splits: [train_pbr]
val_split: val             # its own scenes (synth.val_scenes): model selection never sees the test split
val_image_stride: 2        # one view of each camera path's pair (the pair's views are 4-8 deg apart)
test_split: test
targets: test_targets_bop19.json
keyframes: null
obj_ids: null             # every object in models_info.json
symmetric: null           # null = the objects with symmetries in models_info.json (3, 4)
names: {1: drill, 2: bracket, 3: brick, 4: cone, 5: mug, 6: duck}
num_keypoints: 8          # FPS surface keypoints (the centre is added for extractors)
num_regions: 64           # FPS surface regions (GDR-Net-style region labels)
depth_range: [0.2, 1.2]   # metres
crop_size: 256
out_size: 64
pad_scale: 1.5
scale_jitter: 0.25        # dynamic zoom-in (training only)
shift_jitter: 0.25
num_neighbours: 2
neighbour_order: pose      # the views least rotated from each view (random viewpoints, not a video: im_id order means nothing)
min_visib_fract: 0.1
xyz_maps: auto            # GDR-Net's xyz / region targets: auto (from the depth where the split has it, else rendered; none for a model that does not read them) | depth | render | off
detections: null          # a BOP detections JSON for the test split (model.test_instances=file)
batch_size: 8             # 4 (twice the steps in the same 30 min) did not pay (docs/dgecn_defaults.md)
num_workers: 0
seed: 0
