# @package _global_
# profile=smoke: every cell of a sweep in seconds on CPU, to check that it runs end to end and
# writes its table (not to measure anything). Sizes per data set in conf/sizing/smoke_<data>.yaml.
