# LM-O (Linemod-Occluded) in BOP format: python train.py data=lmo data.root=/path/to/bop/lmo
# Expected under data.root: models_eval/, test/ (+ test_targets_bop19.json), train_pbr/.
defaults:
  - augment: default   # data/augment: training-only augmentation (conf/data/augment/default.yaml); data.augment=null = none
  - _self_

_target_: datamodules.bop.BOPDataModule
dataset: lmo
root: ???                 # the folder holding models_eval/, train_pbr/, test/
cache_dir: ${paths.data_dir}
synth: null
train_splits: [train_pbr]
val_split: holdout         # the last val_holdout_scenes scenes of train_pbr, never trained on
val_holdout_scenes: 2
test_split: test
targets: test_targets_bop19.json
keyframes: null
obj_ids: [1, 5, 6, 8, 9, 10, 11, 12]  # the 8 annotated LM-O objects
symmetric: [10, 11]       # eggbox, glue: evaluated with ADD-S
names: {1: ape, 5: can, 6: cat, 8: driller, 9: duck, 10: eggbox, 11: glue, 12: holepuncher}
num_keypoints: 8          # FPS surface keypoints (the centre is added for extractors)
num_regions: 64           # FPS surface regions (GDR-Net-style region labels)
depth_range: [0.3, 1.5]   # metres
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
