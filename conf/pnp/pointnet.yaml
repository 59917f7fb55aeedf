# Single-Stage's PointNet-like PnP: per-hypothesis MLP, max-pool per keypoint, FC to pose.
_target_: dgecn.pnp.PointNetPnP
num_groups: ${extractor.num_groups}
hidden: 128
num_layers: 3
fc: [512, 256]
norm: true                # LayerNorm after each hidden layer (Single-Stage has none; false = theirs)
