# Does the door policy look with the remedy once its features have had the updates the hand's
# needed? cpu_door_look.yaml at 4x its budget: 120 rollouts, as the hand's 122,880 steps give,
# since the hand's features grew past 1% of their size only after 24-45 updates and
# cpu_door_look's 30 ended with the door's at 1e-3 of their size (docs/evidence/cpu_door_look/).
# Evidence: docs/evidence/cpu_door_look_long/.
#
#   python -m m3l.run experiments/cpu_door_look_long.yaml --stage all
#
# Everything of cpu_door_look.yaml (cpu_door.yaml's door, learner and model, the remedy, the
# low-poly meshes without multisampling) except:
include: cpu_door_look.yaml
experiment: cpu_door_look_long

train:
  total_steps: 144000         # 120 rollouts of 1200 (4.8% of the paper's 3e6): ~2.7 h of one
                              # core for M3L at the 14.8 steps/s cpu_door_look measured
  checkpoint_every: 24000     # 6 checkpoints, the last 2 are evaluated
