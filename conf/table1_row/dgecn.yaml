# @package _global_
# Table 1, DGECN row: every cell trains DGECN end to end with its head (the composite loss).
defaults:
  - override /extractor: dgecn
