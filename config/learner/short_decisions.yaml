# The harmonic learner's earlier defaults: a decision every 5 control steps (k held for 0.5 s) and
# lambda 0.7. Over 5 seeds and 300 trials they gained +0.7% (seeds 0-4) and +1.3% (seeds 5-9) on pure
# Dirichlet in two_room, against +3.0% and +2.9% with today's 2 s decisions and lambda 1
# (docs/RESULTS.md). Use it on top of an environment to reproduce those rows:
#   ./hnav experiment --env two_room --trials 300 --seeds 0,1,2,3,4 --headless --params-file config/learner/short_decisions.yaml
# (the same with `hnav run` and `hnav headroom --schedules`, whose schedules then hold each k for 0.5 s).
mixing_policy:
  ros__parameters:
    learner.decision_steps: 5
    learner.lam: 0.7
