# Training-only augmentation of the BOP datamodules (datamodules/augment.py: Augment); data.augment=null turns it off.
# Why these: docs/dgecn_defaults.md. Photometric:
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
# Off: on synth (upright cameras) roll_prob=0.5 lowered both runs measured.
roll_prob: 0.0
roll_deg: 30.0
