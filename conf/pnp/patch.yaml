# GDR-Net's Patch-PnP: 3 x [conv3x3 s2, GN(32), ReLU] with 128 channels, FC 1024 -> 256
# (LeakyReLU 0.1), 6D rotation + SITE. Sparse hypotheses are splatted onto a size x size grid
# over extent x the RoI: per keypoint (mass, mean confidence), 2 coordinate channels, a mask.
_target_: dgecn.pnp.PatchPnP
num_groups: ${extractor.num_groups}
in_channels: null         # null = splat the sparse hypotheses; an int = read the extractor's maps
size: 64                  # GDR-Net reads 64 x 64 maps
extent: 1.5               # the grid covers 1.5 x the RoI side
channels: 128
fc: [1024, 256]
