# The extension example at smoke size: a plugin's task (tactile_press) x the paper's M3L and a
# plugin's method (m3l_contrastive), through the whole pipeline like experiments/smoke.yaml.
# Numbers are meaningless: this checks that a plugin reaches every stage.
#
#   python -m m3l.run examples/press_smoke.yaml --dry-run
#   snakemake all --cores 2 --config spec=examples/press_smoke.yaml
plugins: [tactile_press.py]     # relative to this file; an import path works too (my_project.press)
experiment: press_smoke
tasks: [tactile_press]
methods: [m3l, m3l_contrastive]
seeds: [0, 1]

train:
  n_envs: 1
  rollout: 16
  batch_size: 8
  n_epochs: 1
  total_steps: 32
  checkpoint_every: 16
  torch_threads: 1

model:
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
  pad_resolution: 8
  max_episode_steps: 12
  vec_env: dummy

eval:
  checkpoints: 2
  episodes: 1
  conditions: [test, train]

report:
  figures_dir: figures
  env_figures: [envs]
  env_pad_resolution: 8
  bootstrap_reps: 200
  curve_bins: 10
