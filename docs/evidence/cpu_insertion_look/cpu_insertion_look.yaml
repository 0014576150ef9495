# Does the insertion policy look, with and without the blind-feature remedy? cpu_insertion_long's
# learner, model and budget (122,880 steps), M3L against vision-only, 3 seeds, the paper's network
# (variant "paper") against the remedy the look probes support (variant "remedy": a x20 scale on
# the early-conv outputs and running standardisation of the pooled policy features,
# docs/evidence/look_probes/). Evidence: docs/evidence/cpu_insertion_look/.
#
#   python -m m3l.run experiments/cpu_insertion_look.yaml --stage all
#
# Everything of cpu_insertion_long.yaml (the paper's task and algorithm at CPU sizes; each size is
# explained in cpu_insertion.yaml) except:
include: cpu_insertion_long.yaml
experiment: cpu_insertion_look
methods: [m3l, vision_only]
seeds: [0, 1, 2]

env:
  kwargs:
    look: fast                # the release's scene without its shadow pass, floor reflection and
                              # multisampling: the same camera, objects, colours and task. Speed
                              # only: the release's look costs ~34x a frame on llvmpipe (about 3
                              # against 20-30 env steps/s), 122,880 faithful steps would be ~11 h
                              # of env time per run. The picture lacks the peg's shadow, a depth
                              # cue, the same for every method and variant

variants:
  paper: {}
  remedy: {model: {conv_scale: 20.0, feature_norm: running}}
  # The same with the statistics of 32 reference states from the first rollout, measured through
  # the current weights at every minibatch (cpu_door_look.yaml's reference variant). The remedy's
  # first insertion run drifted as the door's did: its norm's std was 115-163x the features'
  # spread across the oracle's states, and it stayed open-loop (docs/evidence/cpu_insertion_look/).
  reference: {model: {conv_scale: 20.0, feature_norm: reference}}
  # The same with the gradient through the reference statistics (batch normalisation's rule):
  # with "reference" the features' spread across states fell from 6e-3 of their size to 2-7e-6
  # and the probe of the hole lost it; through the statistics, shrinking it gains nothing.
  reference_grad: {model: {conv_scale: 20.0, feature_norm: reference_grad}}
