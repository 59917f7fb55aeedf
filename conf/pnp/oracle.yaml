# Benchmark reference, not a paper head: EPnP + LM on the ground-truth inliers only
# (needs the inlier mask that only synthetic data gives, data=sphere).
_target_: dgecn.pnp.OraclePnP
