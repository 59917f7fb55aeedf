# @package _global_
# profile=paper: the paper's sizes and schedules, for a GPU. The values depend on the data and
# live in conf/sizing/paper_<data>.yaml: paper_sphere (Single-Stage's 20K samples, 200 epochs),
# paper_synth / paper_lmo / paper_ycbv (ResNet-50 at full width, 256-px RoIs, 64x64 grids).
