# @package _global_
# experiment=table1 profile=cpu data=synth: every cell trains 4 epochs (64 steps) from its row's
# stage-1 extractor: the DGECN row end to end, the others' heads on the frozen extractor.
trainer:
  max_epochs: 4
