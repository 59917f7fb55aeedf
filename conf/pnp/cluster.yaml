# Non-learned reference of the learned heads (dgecn/pnp/cluster.py): mean-shift centre per
# keypoint cluster, weak-perspective rotation fitted to the centres, least-squares translation,
# then LM on the centres. A learned head with the robust recipe starts from this pose.
defaults:
  - recipe@_here_: robust
  - _self_
_target_: dgecn.pnp.ClusterPnP
refine: gn
