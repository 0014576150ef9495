# The placement ladder: the CPU-scale insertion spec on placements between the CI
# learning test's (hole under the gripper's start) and the paper's, to show where learning stops
# at CPU scale. EXTRA EVIDENCE ONLY: every rung but `paper` is an easier task than the paper's,
# and no rung's number is ever the headline (that is experiments/cpu_insertion.yaml).
#
#   python -m m3l.run experiments/cpu_insertion_ladder.yaml --stage all
#
# Rungs (start: gripper x, y ~ U[-s, s]; hole: x, y ~ U[lo, hi)), all with the 18 training pegs:
#   under_start   s = 0,     hole [0, 0]        the CI test's placement, with every peg
#   near          s = 0.01,  hole [0, 0.005]    1 cm of start noise, 5 mm of hole noise
#   mid           s = 0.05,  hole [0, 0.025]    half the paper's ranges
#   paper         s = 0.1,   hole [0, 0.05]     the paper's (== cpu_insertion.yaml's task)
# and one variant of the algorithm on the `near` rung:
#   near_separate the `near` placement with the paper's hand schedule (update: separate,
#                 n = 16 MAE steps per minibatch, then one PPO step): does the representation
#                 see the state sooner when the MAE gets 16x more steps?
#
# Half of cpu_insertion.yaml's budget (20,480 env steps per run), so that a rung costs about
# 20 minutes of one core and three rungs fit beside the door and hand runs of one session.
include: cpu_insertion.yaml
experiment: cpu_insertion_ladder
methods: [m3l]                # the ladder locates where M3L stops; vision_only is in cpu_insertion.yaml

train:
  total_steps: 20480          # cpu_insertion.yaml: 40960
  checkpoint_every: 5120      # 4 checkpoints, the last 2 are evaluated

variants:
  under_start: {env: {kwargs: {start_range: 0.0, hole_offset_range: [0.0, 0.0]}}}
  near: {env: {kwargs: {start_range: 0.01, hole_offset_range: [0.0, 0.005]}}}
  mid: {env: {kwargs: {start_range: 0.05, hole_offset_range: [0.0, 0.025]}}}
  paper: {env: {kwargs: {start_range: 0.1, hole_offset_range: [0.0, 0.05]}}}
  near_separate: {env: {kwargs: {start_range: 0.01, hole_offset_range: [0.0, 0.005]}},
                  train: {update: separate, rep_steps: 16}}
