# Short probes of the model block's remedies for blind policy features (m3l/models/remedies.py):
# cpu_insertion.yaml's learner and model on the paper's insertion task, 1 seed, a fixed small
# budget, each remedy as a variant against the paper's network (baseline). What is read is not
# success (none is expected at 512 steps) but the look diagnostics of the evaluation
# (eval.json's look, look.csv): do the features and the deterministic action vary across states?
# Evidence: docs/evidence/look_probes/. The first round also had modality_small
# (model.modality_init_std: 0.02) and attention_pool (model.pooling: attention), options that
# the probes did not support and that were removed after it (commit d326d00 has them).
#
#   python -m m3l.run experiments/look_probes.yaml --stage all --yes
#   python -m m3l.report experiments/look_probes.yaml --stage aggregate
#
# The second round, 4x the budget for the candidates the first one left (README there):
#
#   python -m m3l.run experiments/look_probes.yaml experiment=look_probes_2k train.total_steps=2048 \
#       train.checkpoint_every=1024 eval.episodes=4 --run insertion/m3l/baseline/seed0 \
#       --run insertion/m3l/conv_scale/seed0 --run insertion/m3l/feature_norm/seed0 \
#       --run insertion/m3l/conv_scale_feature_norm/seed0 --stage all --yes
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
  conv_scale: {model: {conv_scale: 20.0}}
  conv_scale_feature_norm: {model: {conv_scale: 20.0, feature_norm: running}}
