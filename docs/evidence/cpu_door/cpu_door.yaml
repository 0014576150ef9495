# CPU-scale reproduction of the door: the paper's task and algorithm at a size that one core of a
# 2-core machine trains in about 90 minutes, so that two runs go side by side. Evidence:
# docs/evidence/cpu_door/.
#
#   python -m m3l.run experiments/cpu_door.yaml --stage all
#
# Unchanged from paper.yaml (the task and the algorithm): the training door at (0.07, 0) with the
# release's yaw randomisation, the held-handle start, the release's shaped reward with 300 on
# success, 300-step episodes (truncated, not terminated), joint MAE + PPO with one Adam step per
# minibatch, 95% masking, beta_T = 10, reconstruction over all patches, 4 stacked frames, reward
# normalisation, gamma 0.99, lambda 0.95, clip 0.2, no entropy bonus, vision + touch, 64x64
# images, 32x32x3 tactile maps per pad. The test condition is the paper's (moved door, 10x hinge
# and latch damping and friction).
#
# What differs, and why (every change is a size, none makes the task easier):
experiment: cpu_door
tasks: [door]
methods: [m3l, vision_only]   # the same budget for both
seeds: [0]

train:
  n_envs: 2                   # paper 8: one process per run, one core per run
  rollout: 1200               # paper 4800 for the door: 4x shorter, so that ~20 updates fit
  batch_size: 120             # paper 512: 10 minibatches per epoch, as 4800/512 gives ~9
  n_epochs: 4                 # paper 10: more fresh samples per CPU-hour (as cpu_insertion.yaml)
  learning_rate: 3.0e-4       # paper 1e-4: this budget has ~800 Adam steps against the paper's ~62k
  total_steps: 36000          # paper 3e6: 30 rollouts of 1200, ~45 minutes of one core (measured)
  checkpoint_every: 6000      # paper 1e5: 6 checkpoints, the last 2 are evaluated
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
  log_std_init: -1.0          # release 0 (std 1 = one full unit of the delta action, 5 cm per
                              # step). Adam moves log_std by about lr per step, so ~800 steps
                              # cannot shrink it from 1 (a probe at std 1 ended at std 1.0);
                              # starting at 0.37 moves the start, not the task

env:
  pad_resolution: 8           # paper 32: 8x8 collision boxes per pad (the sensors still give 32x32
                              # maps), cheaper contacts; the grasp and the maps' extent are the same
  vec_env: dummy              # no subprocesses: one core per run

eval:
  checkpoints: 2
  episodes: 10                # paper 25 x 4 checkpoints
  conditions: [train, test]
  deterministic: true

report:
  figures_dir: figures
  env_pad_resolution: 8
  bootstrap_reps: 200
  curve_bins: 20
