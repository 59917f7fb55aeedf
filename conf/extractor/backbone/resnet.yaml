# ResNet with torchvision's parameter names, from scratch or from a local torchvision file.
name: resnet
depth: 18               # 18 | 34 | 50
width: 0.5              # channel multiplier (1 = torchvision; profile=paper)
weights: null           # a local torchvision ResNet state-dict file (.pth), loaded strictly (needs width 1)
channels_last: false     # NHWC memory format (the same values)
