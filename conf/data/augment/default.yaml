# Training-only augmentation of the BOP datamodules (datamodules/augment.py: Augment); data.augment=null turns it off.
# Photometric (python train.py without it: the same val curve, test 22.3 % against 22.4 %; docs/dgecn_synth_measurements.md):
color_prob: 0.8
brightness: 0.3
contrast: 0.3
saturation: 0.3
blur_prob: 0.3
blur_sigma: 1.5
noise_prob: 0.3
noise_std: 0.03
bg_prob: 0.3
# Geometric: the camera rolled about its optical axis by U(-roll_deg, roll_deg) with this chance (datamodules/roll.py;
# image, depth, masks, poses and the neighbour views together, exact for any K; PVNet trains with such turns).
# On synth (upright cameras) roll_prob=0.5 lowered both runs measured: python train.py 17.1 % against 23.2, profile=cpu_long
# seed=3 30.5 % against 32.3 (the drill's rotation; docs/dgecn_synth_measurements.md), so it is off.
roll_prob: 0.0
roll_deg: 30.0
