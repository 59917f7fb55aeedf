# The learned heads' shared recipe (dgecn/pnp/learned.py), the best set measured on the sphere
# benchmark (README "Learned PnP heads"): robust centres, rows-6D with the weak-perspective
# prior, closed-form translation. Every key is a command-line ablation, e.g. pnp.rot6d=cols.
robust_init: meanshift     # meanshift | none: robust cluster centres and memberships, or plain means
meanshift_iterations: 4
meanshift_h_max: 0.3       # largest mean-shift bandwidth (RoI units); 2.5 x the cluster's spread below it
rot6d: rows                # rows | cols: the 6D rotation read as the first two rows or columns
rot_init: affine           # affine | none: add the weak-perspective rotation fitted to the centres
translation: lsq           # lsq | cluster | site | depth: least squares given R, the cluster frame, SITE, or lsq's ray at the depth map's depth + a regressed offset
refine: none               # none | gn: LM on the robust centres at test time (with translation=depth: LM's rotation and ray, the depth map's range)
refine_iterations: 10
refine_differentiable: true   # the refined pose carries implicit-function gradients
