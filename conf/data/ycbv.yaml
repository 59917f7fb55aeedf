# YCB-Video in BOP format: python train.py data=ycbv data.root=/path/to/bop/ycbv
# Expected under data.root: models_eval/, train_pbr/, train_real/, test/ (+ test_targets_bop19.json).
# PoseCNN's 2949 test keyframes: data.keyframes=/path/to/keyframe.txt (lines SCENE/IMAGE).
defaults:
  - augment: default   # data/augment: training-only augmentation (conf/data/augment/default.yaml); data.augment=null = none
  - _self_

_target_: datamodules.bop.BOPDataModule
dataset: ycbv
root: ???
cache_dir: ${paths.data_dir}
synth: null
train_splits: [train_pbr, train_real]
val_split: holdout         # the last val_holdout_scenes scenes of train_pbr, never trained on
val_holdout_scenes: 2
test_split: test
targets: test_targets_bop19.json
keyframes: null           # a keyframe list (SCENE/IMAGE lines) instead of the BOP targets
obj_ids: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]
symmetric: [13, 16, 19, 20, 21]  # PoseCNN's ADD-S set; null = BOP's (models_info symmetries)
names: {1: 002_master_chef_can, 2: 003_cracker_box, 3: 004_sugar_box, 4: 005_tomato_soup_can, 5: 006_mustard_bottle, 6: 007_tuna_fish_can, 7: 008_pudding_box, 8: 009_gelatin_box, 9: 010_potted_meat_can, 10: 011_banana, 11: 019_pitcher_base, 12: 021_bleach_cleanser, 13: 024_bowl, 14: 025_mug, 15: 035_power_drill, 16: 036_wood_block, 17: 037_scissors, 18: 040_large_marker, 19: 051_large_clamp, 20: 052_extra_large_clamp, 21: 061_foam_brick}
num_keypoints: 8          # FPS surface keypoints (the centre is added for extractors)
num_regions: 64           # FPS surface regions (GDR-Net-style region labels)
depth_range: [0.3, 2.0]   # metres
crop_size: 256
out_size: 64
pad_scale: 1.5
scale_jitter: 0.25        # dynamic zoom-in (training only)
shift_jitter: 0.25
num_neighbours: 2
min_visib_fract: 0.1
xyz_maps: auto            # GDR-Net's xyz / region targets: auto (from the depth where the split has it, else rendered; none for a model that does not read them) | depth | render | off
detections: null          # a BOP detections JSON for the test split (model.test_instances=file)
batch_size: 8
num_workers: 0
seed: 0
