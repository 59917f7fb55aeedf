# BPnP (Chen et al. 2020): EPnP-RANSAC initialisation and inlier gate, batched float64 LM to
# the weighted reprojection optimum, gradients by the implicit function theorem.
_target_: dgecn.pnp.BPnP
lm_iterations: 50         # the most LM iterations after the initialisation (stops when converged)
gate_k: 3.0               # inliers: residual < max(min_threshold, gate_k x sigma); 0 = all points
learn_weights: false      # true: a small network predicts per-hypothesis weights (trained by L_p)
hidden: 64
# RANSAC initialisation (see ransac_epnp.yaml for why these values)
reprojection_error: 40.0
iterations: 500
confidence: 0.999
adaptive_k: 3.0
min_threshold: 2.0
min_inliers: 6
