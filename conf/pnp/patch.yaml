# GDR-Net's Patch-PnP: 3 x [conv3x3 s2, GN(32), ReLU] with 128 channels, FC 1024 -> 256
# (LeakyReLU 0.1), then the shared decoding. Sparse hypotheses are splatted onto a size x size
# grid over extent units of the cluster frame: per keypoint (robust mass, mean confidence),
# 2 coordinate channels, a mask.
defaults:
  - recipe@_here_: robust    # the shared learned-head options (conf/pnp/recipe/robust.yaml)
  - _self_
_target_: dgecn.pnp.PatchPnP
num_groups: ${extractor.num_groups}
in_channels: null         # null = splat the sparse hypotheses; an int = read the extractor's maps
size: 64                  # GDR-Net reads 64 x 64 maps
extent: 5.0               # the grid covers +-2.5 x the RMS radius of the keypoint clusters
channels: 128
fc: [1024, 256]
