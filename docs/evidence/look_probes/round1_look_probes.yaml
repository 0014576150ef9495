# Short probes of the model block's remedies for blind policy features (m3l/models/remedies.py):
# cpu_insertion.yaml's learner and model on the paper's insertion task, 1 seed, a fixed small
# budget, each remedy as a variant against the paper's network (baseline). What is read is not
# success (none is expected at 512 steps) but the look diagnostics of the evaluation
# (eval.json's look, look.csv): do the features and the deterministic action vary across states?
# Evidence: docs/evidence/look_probes/.
#
#   python -m m3l.run experiments/look_probes.yaml --stage all --yes
#   python -m m3l.report experiments/look_probes.yaml --stage aggregate
#
# Sizes, not the task, differ from cpu_insertion.yaml: 512 env steps (2 updates of 256), and
# 100-step episodes so that two evaluation episodes fit a 2-minute probe.
include: cpu_insertion.yaml
experiment: look_probes
methods: [m3l]
seeds: [0]

train:
  rollout: 256
  batch_size: 64
  n_epochs: 2
  total_steps: 512
  checkpoint_every: 256

env:
  max_episode_steps: 100

eval:
  checkpoints: 2
  episodes: 2
  conditions: [train]

variants:
  baseline: {}
  feature_norm: {model: {feature_norm: running}}
  modality_small: {model: {modality_init_std: 0.02}}
  conv_scale: {model: {conv_scale: 20.0}}
  attention_pool: {model: {pooling: attention}}
