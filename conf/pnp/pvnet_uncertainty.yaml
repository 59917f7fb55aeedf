# PVNet's uncertainty-driven PnP: per keypoint the weighted mean and 2x2 covariance of its
# hypotheses (extractor=pvnet: the voting hypotheses and their inlier ratios), EPnP on the means,
# then LM on the Mahalanobis reprojection error. Not differentiable, no weights. It trusts every
# weighted hypothesis (PVNet's inlier ratios carry the robustness): on the sphere benchmark at
# sigma 6 px it equals the oracle with no outliers (mean ADD 9 mm, RANSAC-EPnP 10 mm) and fails
# at 30 % uniform outliers of weight 1 (2.5 m), where RANSAC-EPnP keeps 13 mm.
_target_: dgecn.pnp.UncertaintyPnP
min_weight: 0.0           # hypotheses with weight <= this are ignored
ridge: 1.0                # px^2 added to each covariance's diagonal (a tight cluster is not singular)
