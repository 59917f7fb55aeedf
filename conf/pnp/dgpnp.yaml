# DG-PnP (paper section 3.3): EdgeConv on each keypoint's hypothesis graph (k-NN over the 2D
# positions, then re-built in feature space), lambda-weighted aggregation, 1x1 layer to 512,
# max + mean pool per cluster, combined with the keypoint's 3D coordinates, pooled over
# keypoints, MLP 512-256 to allocentric 6D rotation + SITE translation.
_target_: dgecn.pnp.DGPnP
k: 10                     # neighbours per hypothesis (k-NN graph)
edge_dims: [32, 64]       # EdgeConv widths (the authors' DG_PnP: 6->32, 64->64)
emb_dim: 512              # 1x1 layer before the per-cluster max + mean pool
keypoint_dim: 128         # per-cluster code combined with the keypoint's 3D coordinates
fc: [512, 256]
bandwidth: 0.05           # RoI units: lambda_j = exp(-d^2 / 2h^2) of the 2D distance
aggr: weighted            # weighted (paper eq. 2) | max (DGCNN)
dynamic: true             # rebuild the graph in feature space after the first EdgeConv
use_depth: true           # camera-frame 3D point from depth in the features (Table 4 ablation)
use_rgb: true
