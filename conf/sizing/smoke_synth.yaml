# @package _global_
# profile=smoke on synth: the smoke network (smoke_images) on a tiny generated set (2 train
# scenes x 3 views at 160 x 120).
defaults:
  - smoke_images

data:
  synth:
    scenes: 2
    test_scenes: 1
    val_scenes: 1
    views: 3
    width: 160
    height: 120
    focal: 180.0
