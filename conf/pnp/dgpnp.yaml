# DG-PnP (paper section 3.3) on the shared robust front end: EdgeConv on each keypoint's
# hypothesis graph (k-NN over the 2D positions, then re-built in feature space), lambda-weighted
# aggregation, per-hypothesis embedding pooled per cluster, the wide layer on the cluster codes,
# combined with the keypoint's 3D coordinates, pooled over keypoints, MLP 512-256.
# pnp=dgpnp_paper keeps the paper's input/output choices (SITE, 6D columns, no robust centres).
defaults:
  - recipe@_here_: robust    # the shared learned-head options (conf/pnp/recipe/robust.yaml)
  - _self_
_target_: dgecn.pnp.DGPnP
k: 10                     # neighbours per hypothesis (k-NN graph)
edge_dims: [32, 64]       # EdgeConv widths (the authors' DG_PnP: 6->32, 64->64)
point_dim: 128            # per-hypothesis embedding pooled per cluster
emb_dim: 512              # the wide layer, on the pooled cluster codes
keypoint_dim: 128         # per-cluster code combined with the keypoint's 3D coordinates
fc: [512, 256]
bandwidth: 0.1            # cluster-frame units: lambda_j = exp(-d^2 / 2h^2) of the 2D distance
graph_points: 64          # the graph runs on each cluster's 64 strongest members (null = all)
aggr: weighted            # weighted (paper eq. 2) | max (DGCNN)
dynamic: true             # rebuild the graph in feature space after the first EdgeConv
use_depth: true           # depth of the hypothesis' 3D point in the features (Table 4 ablation)
use_rgb: true
