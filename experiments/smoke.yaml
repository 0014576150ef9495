# CI-scale smoke grid: the paper's grid shape (every task x every method, 2 seeds so standard
# errors are real) at a size that finishes on 2 CPU cores, so that every rule of the DAG runs for
# real: train -> evaluate -> aggregate -> claims -> every figure. Numbers are meaningless.
#
#   snakemake all --cores 2 --config spec=experiments/smoke.yaml     (scripts/smoke_dag.sh)
#
# Figures land under figures/smoke/ (report.figures_dir/<experiment>); results under
# results/smoke/ and results/smoke_framestack/.
# Cost: 30 runs x 64 env steps (+ 2 frame-stack runs), 2 checkpoints each (steps 32 and 64),
# evaluation 32 runs x 2 checkpoints x 1 episode x 2 conditions = 128 episodes of <= 16 steps.
# Most of its time is process start-up and env construction, not learning (README, Benchmarks).
# Every task renders on its named fast path (task_overrides below): the same scenes, cameras and
# physics, pictures without the release's shadow pass or multisampling, which on a CPU rasteriser
# cost 5-30x per frame and nothing that a plumbing check needs. experiments/paper.yaml and the
# evidence specs keep the release's looks.
experiment: smoke
tasks: [insertion, door, hand]
methods: [m3l, m3l_vision_policy, sequential, vision_only, end_to_end]
seeds: [0, 1]

train:
  n_envs: 1                     # one env to build per run: env construction dominates at this size
  rollout: 32
  batch_size: 16
  n_epochs: 1
  total_steps: 64
  checkpoint_every: 32
  torch_threads: 1

model:                          # tiny: a smoke test of the code paths, not of learning
  dim: 16
  depth: 1
  heads: 2
  mlp_dim: 32
  decoder_dim: 16
  decoder_depth: 1
  decoder_heads: 2
  decoder_mlp_dim: 32
  net_arch: [16, 16]

env:
  pad_resolution: 8             # 8x8 pad grids: far cheaper contacts than 32x32
  max_episode_steps: 16
  vec_env: dummy                # no subprocesses on 2 shared cores

task_overrides:
  insertion:
    env: {kwargs: {look: fast}}               # no shadow pass, no multisampling
  door:
    env: {kwargs: {antialias: false}}         # no multisampling
  hand:
    train: {update: separate, rep_steps: 4}   # keep the hand's separate-optimizer path exercised
    env: {kwargs: {image_mode: fast}}         # 64 x 64 directly, not 480 x 480 area-averaged

eval:
  checkpoints: 2
  episodes: 1                   # x 2 checkpoints x 2 seeds: per-seed means over 2 episodes, s.e. over 2 seeds
  conditions: [test, train]
  deterministic: true

report:
  figures_dir: figures
  frame_stack_spec: smoke_framestack.yaml
  env_pad_resolution: 8
  bootstrap_reps: 200
  curve_bins: 20
