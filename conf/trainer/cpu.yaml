defaults:
  - default
accelerator: cpu
devices: 1
