# Does the hand policy look, with and without the blind-feature remedy? cpu_hand.yaml's learner
# and model at three times its budget, M3L against vision-only, 3 seeds, the paper's network
# (variant "paper") against the remedy the look probes support (variant "remedy": a x20 scale on
# the early-conv outputs and running standardisation of the pooled policy features,
# docs/evidence/look_probes/). Evidence: docs/evidence/cpu_hand_look/.
#
#   python -m m3l.run experiments/cpu_hand_look.yaml --stage all
#
# Everything of cpu_hand.yaml (the paper's task, algorithm and hand schedule at CPU sizes; each
# size is explained there) except:
include: cpu_hand.yaml
experiment: cpu_hand_look
seeds: [0, 1, 2]

train:
  total_steps: 122880         # 3x cpu_hand's 40,960 (4% of the paper's 3e6): 120 rollouts
  checkpoint_every: 10240     # 12 checkpoints, the last 2 are evaluated

env:
  kwargs:
    image_mode: fast          # 64 x 64 rendered directly instead of the release's 480 x 480
                              # area-averaged: the same scene, camera and task, without the
                              # anti-aliasing of the downscale. Speed only (6x fewer CPU seconds a
                              # step on llvmpipe): 122,880 faithful frames would take ~5.5 h of one
                              # core for the env alone. The picture differs from the release's in
                              # its edges, the same for every method and variant

variants:
  paper: {}
  remedy: {model: {conv_scale: 20.0, feature_norm: running}}
