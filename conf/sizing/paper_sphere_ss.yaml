# @package _global_
# data=sphere_ss is the sphere with a wider test range: the same paper sizes.
defaults:
  - paper_sphere
