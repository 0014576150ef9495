experiment: cpu_insertion_look
task: insertion
method: vision_only
seed: 2
train:
  n_envs: 2
  rollout: 1024
  batch_size: 128
  n_epochs: 4
  learning_rate: 0.0003
  lr_schedule: constant
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  target_kl: null
  normalize_reward: true
  mask_ratio: 0.95
  beta_tactile: 10.0
  rec_loss: all
  update: joint
  rep_steps: 16
  frame_stack: 4
  total_steps: 122880
  checkpoint_every: 20480
  micro_batch: 128
  tactile_dtype: float32
  device: auto
  amp: none
  torch_threads: 1
  update_threads: 2
model:
  dim: 64
  depth: 2
  heads: 4
  mlp_dim: 128
  decoder_dim: 64
  decoder_depth: 1
  decoder_heads: 4
  decoder_mlp_dim: 128
  policy_layers: 1
  actor_critic_layers: shared
  net_arch:
  - 64
  - 64
  log_std_init: -1.0
env:
  pad_resolution: 8
  max_episode_steps: null
  vec_env: dummy
  start_method: null
  kwargs:
    look: fast
variant: paper
config_hash: 808902b273cac9b0
devices_used:
- from_step: 0
  device: cpu
  name: null
  requested: auto
  torch: 2.13.0+cpu
  cuda_build: null
  threads: 1
  precision: fp32
