# Synthetic sphere correspondence benchmark (Single-Stage protocol + DGECN's image), no download.
_target_: datamodules.sphere.SphereDataModule
num_train: 20000
num_val: 1000
num_test: 2000            # per test condition
train_sigma_max: 15.0     # train/val noise sigma ~ U[0, 15] px
train_outlier_max: 0.3    # train/val outlier ratio ~ U[0, 0.3]
test_sigmas: [0, 3, 6, 9, 12, 15]
test_outlier_ratio: [0.1, 0.3]   # a number or a list; test conditions = sigmas x ratios
num_hypotheses: 200       # M per keypoint
num_keypoints: 8          # the cube corners
feature_at: hypothesis    # where feat (3D point + RGB) is read: hypothesis | source (the pixel that cast it)
image_size: [640, 480]
focal: 800.0
batch_size: 64
num_workers: 0
seed: 0
