# RANSAC-EPnP with OpenCV's solvePnPRansac defaults (8 px, 100 iterations, 0.99) and no
# adaptive re-selection: what an untuned "RANSAC-based PnP" baseline gives. Benchmark row only;
# use pnp=ransac_epnp (tuned, within ~5 % of the oracle on the sphere benchmark) otherwise.
defaults:
  - ransac_epnp
  - _self_
reprojection_error: 8.0
iterations: 100
confidence: 0.99
adaptive_k: 0.0
