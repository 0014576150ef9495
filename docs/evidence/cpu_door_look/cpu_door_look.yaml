# Does the door policy look with the blind-feature remedy? cpu_door.yaml's learner, model and
# budget, M3L against vision-only, seed 0, with the remedy the look probes support (a x20 scale on
# the early-conv outputs and running standardisation of the pooled policy features,
# docs/evidence/look_probes/); the paper's network at this budget is docs/evidence/cpu_door/ (on
# the earlier env). Evidence: docs/evidence/cpu_door_look/.
#
#   python -m m3l.run experiments/cpu_door_look.yaml --stage all
#
# Everything of cpu_door.yaml (the paper's door and algorithm at CPU sizes; each size is
# explained there) except:
include: cpu_door.yaml
experiment: cpu_door_look

env:
  kwargs:
    meshes: low_poly          # the robot, gripper and mount drawn with 16x fewer triangles (their
                              # vertices clustered to 2 cm cells, about a pixel) and no 4x
    antialias: false          # multisampling: the same scene, camera, physics and touch (tested
                              # bit-identical), a picture 7 grey levels off per pixel on average.
                              # Speed only: 0.36x the CPU time of a default step on llvmpipe

variants:
  remedy: {model: {conv_scale: 20.0, feature_norm: running}}
  # The same with the statistics of 32 reference states from the first rollout, measured through
  # the current weights at every minibatch: with the running norm the door's features drifted
  # between updates by far more than they vary across states, and that drift became the norm's
  # variance (std 120-240x the spread); the drift is common to all states (the same states'
  # features moved by 110-200x their spread between checkpoints, their differences by <1x), so
  # it cancels here, within an update too.
  reference: {model: {conv_scale: 20.0, feature_norm: reference}}
  # The same with the gradient through the reference statistics (batch normalisation's rule):
  # held out of the gradient, they let the policy gradient shrink the features' spread across
  # states, which the next measurement rescales to 1; the door's M3L run with `reference` ended
  # with its features at 4e-5 of their size, and insertion's collapsed to 2e-6 - 7e-6, which
  # this variant prevented there (docs/evidence/cpu_insertion_look/).
  reference_grad: {model: {conv_scale: 20.0, feature_norm: reference_grad}}
