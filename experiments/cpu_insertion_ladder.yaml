# The placement ladder (issue 10): the CPU-scale insertion spec on placements between the CI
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
include: cpu_insertion.yaml
experiment: cpu_insertion_ladder
methods: [m3l]                # the ladder locates where M3L stops; vision_only is in cpu_insertion.yaml

variants:
  under_start: {env: {kwargs: {start_range: 0.0, hole_offset_range: [0.0, 0.0]}}}
  near: {env: {kwargs: {start_range: 0.01, hole_offset_range: [0.0, 0.005]}}}
  mid: {env: {kwargs: {start_range: 0.05, hole_offset_range: [0.0, 0.025]}}}
  paper: {env: {kwargs: {start_range: 0.1, hole_offset_range: [0.0, 0.05]}}}
