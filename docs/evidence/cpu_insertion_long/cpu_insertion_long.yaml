# cpu_insertion.yaml with three times its budget, for one run alone on a 2-core machine.
# Evidence: docs/evidence/cpu_insertion_long/.
#
#   python -m m3l.run experiments/cpu_insertion_long.yaml --stage all
#
# Everything of cpu_insertion.yaml (the paper's task and algorithm at CPU sizes; each size is
# explained there) except:
include: cpu_insertion.yaml
experiment: cpu_insertion_long
methods: [m3l]

train:
  total_steps: 122880         # 3x cpu_insertion's 40,960 (4% of the paper's 3e6): 120 rollouts
  checkpoint_every: 20480     # 6 checkpoints, the last 2 are evaluated
  update_threads: 2           # the update on both cores (the env waits during it); the rollout
                              # keeps torch_threads 1. Speed only: the algorithm is the same
