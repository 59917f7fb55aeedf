# DGECN_ROOT is set by train.py / eval.py to the repository root.
root_dir: ${oc.env:DGECN_ROOT,.}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/outputs
# the Hydra run directory of this job (metrics.json, checkpoints, tensorboard)
output_dir: ${hydra:runtime.output_dir}
