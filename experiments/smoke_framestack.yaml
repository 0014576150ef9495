# The smoke grid's frame-stack ablation (so that frame_stack.pdf is drawn from real runs):
# M3L on insertion, k in {1, 4}, one seed (the figure only needs to be drawn from real runs;
# standard errors are exercised by smoke.yaml), everything else as smoke.yaml.
include: smoke.yaml
experiment: smoke_framestack
tasks: [insertion]
methods: [m3l]
seeds: [0]
variants:
  k1: {train: {frame_stack: 1}}
  k4: {train: {frame_stack: 4}}
report:
  frame_stack_spec: null
  env_figures: []
