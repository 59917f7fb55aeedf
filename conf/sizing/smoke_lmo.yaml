# @package _global_
# profile=smoke on lmo: the smoke network (smoke_images), 2 training batches; the whole data set is read.
defaults:
  - smoke_images
