# OpenCV solvePnPRansac (EPnP) + LM refinement on the inliers; not differentiable, no weights.
# OpenCV's defaults (8 px, 100 iterations, 0.99) drop most true inliers at sigma >= 5 px and
# give up early at 30 % outliers; an inlier set cut by a tight threshold is also biased toward
# the (wrong) minimal-sample model. Outliers here are uniform over the image, so a 40 px
# threshold admits few of them (~1.6 % chance per outlier) while keeping ~97 % of inliers at
# sigma = 15 px. The adaptive re-selection after LM (3 x the inlier noise estimated from the
# median residual, at least 2 px) removes the outliers the wide threshold admitted at low noise.
# Measured on 200 sphere samples (seed 5), mean ADD in m at sigma=15 / 30 % outliers:
# 20 px: 0.086, 40 px: 0.028, 40 px without re-selection: 0.055; at sigma=0 all are < 1e-5
# with re-selection and 0.003 without. OpenCV's defaults give 0.077 at sigma=6 (these
# settings: 0.0096) and 0.26 at sigma=15 (these settings: 0.025).
_target_: dgecn.pnp.RansacEPnP
reprojection_error: 40.0  # px, RANSAC inlier threshold
iterations: 500           # cap; OpenCV stops earlier once `confidence` is reached
confidence: 0.999
refine: true              # LM on the inliers
adaptive_k: 3.0           # re-select inliers at k x estimated sigma and refine again (0 = off)
min_threshold: 2.0        # px, floor of the adaptive threshold
min_inliers: 6
min_weight: 0.0           # hypotheses with weight <= this are ignored
