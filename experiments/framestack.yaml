# Frame-stack ablation (paper Fig. 7): M3L on insertion with k stacked frames, 5 seeds each.
#
# The paper does not list the k values it tried (docs/fidelity.md#frame-stack). We use k in
# {1, 2, 4}: 1 is the case the paper discusses (a single frame "only signals current contact
# information"), 4 is the value used for every other experiment, and 2 sits between them. k = 8 is
# left out: it doubles the CNN input channels and the rollout buffer beyond the paper's setting
# for no claim in the text.
#
# Cost: 3 values x 5 seeds = 15 runs x 3e6 env steps = 4.5e7 env steps; ~30 checkpoints per run;
# evaluation 15 x 4 x 25 x 2 = 3,000 episodes.
include: paper.yaml
experiment: framestack
tasks: [insertion]
methods: [m3l]
variants:                      # one run directory per value: results/framestack/insertion/m3l/k<k>/seed<s>
  k1: {train: {frame_stack: 1}}
  k2: {train: {frame_stack: 2}}
  k4: {train: {frame_stack: 4}}
report:
  frame_stack_spec: null
  env_figures: []
