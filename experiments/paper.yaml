# The paper's main grid (Figs. 5 and 6): 3 tasks x 5 methods x 5 seeds = 75 runs.
#
# Hyper-parameters are Table 1 of the paper, completed by the authors' release where the paper is
# silent (docs/fidelity.md#hyper-parameters). They equal the schema defaults of m3l/spec/load.py and
# are written out here so that this file alone documents the experiment.
#
# Cost: 75 runs x 3e6 env steps = 2.25e8 env steps (+ 15 frame-stack runs, framestack.yaml:
# 4.5e7); ~30 checkpoints per run (every 1e5 env steps, plus the last); evaluation =
# 75 runs x 4 checkpoints x 25 episodes x 2 conditions = 15,000 episodes.
# This needs GPUs: at this model size a CPU updates only a few samples per second
# (benchmarks/update_throughput.py; README, Benchmarks).
experiment: paper
tasks: [insertion, door, hand]
methods: [m3l, m3l_vision_policy, sequential, vision_only, end_to_end]
n_seeds: 5                    # seeds 0..4; "mean and standard error on 5 seeds"

train:
  n_envs: 8                   # number of parallel PPO envs
  rollout: 32768              # N_PPO for insertion and hand (door: 4800, below)
  batch_size: 512             # B
  n_epochs: 10                # M
  learning_rate: 1.0e-4       # learning rate PPO (one Adam over MAE + policy, eps 1e-5)
  mask_ratio: 0.95            # masking ratio
  beta_tactile: 10.0          # beta_T, tactile reconstruction weight
  frame_stack: 4              # "4 frames are used as input to all the baselines"
  # not in Table 1; the release's values (docs/fidelity.md#hyper-parameters)
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize_reward: true
  # budgets
  total_steps: 3.0e6          # the release's default; 92 rollouts of 32768 (door: 625 of 4800)
  checkpoint_every: 1.0e5     # the release's CheckpointCallback spacing

env:
  pad_resolution: 32          # 32x32 pad collision grids (the paper's, insertion's release); door: 31 below

task_overrides:
  door:
    train: {rollout: 4800}                           # Table 1: N_PPO = 4800 for door
    env: {pad_resolution: 31}                        # the release's door pads: 31 x 31 boxes
  hand:
    train: {update: separate, rep_steps: 16}         # Table 1: n = 16 representation steps (hand)

eval:                          # section 6.2: "25 episodes ... for the 4 last checkpoints on each seed"
  checkpoints: 4
  episodes: 25
  conditions: [test, train]    # test = the generalization setting of Fig. 5
  deterministic: true          # the paper does not say; recorded in every row

report:
  figures_dir: figures
  frame_stack_spec: framestack.yaml   # Fig. 7 and claim (e) come from that experiment's runs
  env_pad_resolution: 32
  bootstrap_reps: 2000
  curve_bins: 100
