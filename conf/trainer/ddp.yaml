# Multi-GPU / multi-node data parallel; metrics sync their states across processes.
defaults:
  - default
accelerator: gpu
devices: 2
num_nodes: 1
strategy: ddp
sync_batchnorm: true
