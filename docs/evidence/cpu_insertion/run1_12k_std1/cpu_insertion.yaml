# CPU-scale reproduction of insertion: the real task as the paper trains it, at a size
# that one 2-core machine finishes within one working session. Evidence: docs/evidence/cpu_insertion/.
#
#   python -m m3l.run experiments/cpu_insertion.yaml --stage all
#
# Unchanged from paper.yaml (the task and the algorithm): the 18 training pegs, the paper's start
# (U[-0.1, 0.1]) and one-sided hole (U[0, 0.05)) randomisation, 300-step episodes, the -ln(100d+1)
# reward with +1000 on success, joint MAE + PPO with one Adam step per minibatch, 95% masking,
# beta_T = 10, reconstruction over all patches, 4 stacked frames, reward normalisation,
# gamma 0.99, lambda 0.95, clip 0.2, no entropy bonus, vision + touch, 64x64 images,
# 32x32x3 tactile maps per pad.
#
# What differs, and why (every change is a size, none makes the task easier):
experiment: cpu_insertion
tasks: [insertion]
methods: [m3l]
seeds: [0]

train:
  n_envs: 2                   # paper 8: two envs in one process keep one core free on 2 cores
  rollout: 1024               # paper 32768: 32x shorter so that ~40 updates fit in the budget
  batch_size: 128             # paper 512: keeps 8 minibatches per epoch, as 32768/512 gives 64
  n_epochs: 4                 # paper 10: measured here, one sample-epoch of the update costs ~1.4x an
                              # env step (35 vs 25 ms); 4 epochs buy ~2.3x more fresh samples per hour
  learning_rate: 3.0e-4       # paper 1e-4: this budget has ~1.2k Adam steps against the paper's ~59k
  total_steps: 12288          # paper 3e6: 12 rollouts, what ~30 minutes buy on this machine
  checkpoint_every: 3072      # paper 1e5: 4 checkpoints, the last 2 are evaluated
  torch_threads: 1            # one core for the learner; the machine has two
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

env:
  pad_resolution: 8           # paper 32: 8x8 collision boxes per pad (the sensors still give 32x32
                              # maps), 2.2x cheaper contacts; the grasp and the maps' extent are the same
  vec_env: dummy              # no subprocesses: the update, not the env, dominates

eval:
  checkpoints: 2
  episodes: 10                # paper 25 x 4 checkpoints; 10 x 2 x 2 conditions fits in ~5 minutes
  conditions: [train, test]
  deterministic: true

report:
  figures_dir: figures
  env_pad_resolution: 8
  bootstrap_reps: 200
  curve_bins: 20
