# CPU-scale reproduction of in-hand rotation: the paper's task and algorithm, its representation
# schedule included, at a size that one core of a 2-core machine trains in about 90 minutes, so
# that two runs go side by side. Evidence: docs/evidence/cpu_hand/.
#
#   python -m m3l.run experiments/cpu_hand.yaml --stage all
#
# Unchanged from paper.yaml (the task and the algorithm): the stock random start about z, the one
# fixed goal orientation, the dense -d_rot reward with +100 inside 0.1 rad, 100-step episodes,
# the paper's hand schedule (update: separate, n = 16 MAE steps per minibatch, then one PPO step),
# 95% masking, beta_T = 10, reconstruction over all patches, 4 stacked frames, reward
# normalisation, gamma 0.99, lambda 0.95, clip 0.2, no entropy bonus, vision + touch (17 sensors
# packed into one 32x32 map), 64x64 images. The test condition is the paper's (moved camera).
#
# What differs, and why (every change is a size, none makes the task easier):
experiment: cpu_hand
tasks: [hand]
methods: [m3l, vision_only]   # the same budget for both
seeds: [0]

train:
  n_envs: 2                   # paper 8: one process per run, one core per run
  rollout: 1024               # paper 32768: 32x shorter, so that ~40 updates fit
  batch_size: 128             # paper 512: 8 minibatches per epoch (the paper has 64)
  n_epochs: 4                 # paper 10: more fresh samples per CPU-hour (as cpu_insertion.yaml)
  learning_rate: 3.0e-4       # paper 1e-4: this budget has ~1.3k PPO steps against the paper's ~59k
  update: separate            # the paper's hand schedule, unchanged (paper.yaml's task override)
  rep_steps: 16
  total_steps: 40960          # paper 3e6: 40 rollouts, ~25 minutes of one core (measured)
  checkpoint_every: 5120      # paper 1e5: 8 checkpoints, the last 2 are evaluated
  torch_threads: 1            # one core per run
  frame_stack: 4

model:                        # paper: dim 256, depth 4, decoder 256 x 3; ~25x fewer FLOPs here
  dim: 64
  depth: 2
  heads: 4
  mlp_dim: 128
  decoder_dim: 64
  decoder_depth: 1
  decoder_heads: 4
  decoder_mlp_dim: 128
  net_arch: [64, 64]
  log_std_init: -1.0          # release 0. Actions are absolute joint targets in [-1, 1]; Adam moves
                              # log_std by about lr per step, and ~1.3k steps cannot shrink std 1
                              # (as cpu_insertion.yaml); starting at 0.37 moves the start, not the task

env:
  vec_env: dummy              # no subprocesses: one core per run

eval:
  checkpoints: 2
  episodes: 10                # paper 25 x 4 checkpoints
  conditions: [train, test]
  deterministic: true

report:
  figures_dir: figures
  bootstrap_reps: 200
  curve_bins: 20
