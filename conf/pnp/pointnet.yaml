# Single-Stage's PointNet-like PnP: per-hypothesis MLP, robust pool per keypoint (membership-
# scaled max + weighted mean), FC to the pose through the shared decoding.
defaults:
  - recipe@_here_: robust    # the shared learned-head options (conf/pnp/recipe/robust.yaml)
  - _self_
_target_: dgecn.pnp.PointNetPnP
num_groups: ${extractor.num_groups}
hidden: 128
num_layers: 3
fc: [512, 256]
norm: true                # LayerNorm after each hidden layer (Single-Stage has none; false = theirs)
