_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
min_epochs: 1
max_epochs: 6             # python train.py (synth: 96 steps an epoch) in < 30 min on 2 CPU cores: 17.8-25.5 min on AMD EPYC (docs/dgecn_defaults.md)
accelerator: auto
devices: 1
check_val_every_n_epoch: 1
log_every_n_steps: 20
gradient_clip_val: 5.0
deterministic: false
