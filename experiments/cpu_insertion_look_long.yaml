# Does a closed-loop insertion policy go on improving with twice the budget? cpu_insertion_look.yaml
# at 245,760 steps (240 rollouts, 8% of the paper's 3e6). At 122,880 the one closed-loop policy
# that inserted at evaluation (M3L with reference_grad, seed 1) had its first training insertions
# after 101,376 steps and its best return in its last rollouts, and the open-loop paper network's
# return was still rising (docs/evidence/cpu_insertion_look/). The learning rate is constant (the
# release's), so a run's first 122,880 steps are trained as cpu_insertion_look's are; only the
# budget differs. About 2.4 h alone on a 2-core machine for M3L, 1.3 h for vision-only: one run fits
# a session, and a cut run resumes from its newest checkpoint (every 20,480 steps). The comparison
# the question needs: reference_grad against paper, M3L against vision-only, e.g.
#
#   python -m m3l.run experiments/cpu_insertion_look_long.yaml --run insertion/m3l/reference_grad/seed1 --stage all
#
# Everything of cpu_insertion_look.yaml (its task, learner, model, look and four variants) except:
include: cpu_insertion_look.yaml
experiment: cpu_insertion_look_long

train:
  total_steps: 245760         # 2x cpu_insertion_look's 122,880; checkpoint_every stays 20,480
                              # (12 checkpoints, the last 2 are evaluated)
