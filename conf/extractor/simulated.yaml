# Keypoint hypotheses simulated from the GT pose (the sphere protocol on a BOP dataset's poses),
# so every PnP head trains and tests on synth / LM-O / YCB-V without an image network.
_target_: dgecn.extractors.SimulatedExtractor
num_groups: ${oc.select:data.num_keypoints,8}   # FPS keypoints used (the objects' first num_groups)
num: 64                   # hypotheses per keypoint
sigma: [0.0, 8.0]         # training: noise (px) drawn per instance from this range
outlier_ratio: [0.0, 0.2] # training: outlier ratio drawn per instance (uniform over the RoI)
test_sigma: 4.0           # validation / test: fixed
test_outlier_ratio: 0.1
site_out_res: ${oc.select:data.out_size,64}
seed: ${oc.select:data.seed,0}
