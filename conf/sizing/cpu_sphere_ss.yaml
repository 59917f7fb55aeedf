# @package _global_
# data=sphere_ss is the sphere with a wider test range: the same CPU sizes.
defaults:
  - cpu_sphere
