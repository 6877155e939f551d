# The harmonic learner with 2 s decisions and Monte Carlo-like traces: k held for 20 control steps,
# lambda 1. Over 5 seeds and 300 trials this gained +3.0% (seeds 0-4) and +2.9% (seeds 5-9) on pure
# Dirichlet in two_room, against +0.7% and +1.3% with the defaults (docs/RESULTS.md). Use it on top of
# an environment:
#   ./hnav experiment --env two_room --trials 300 --seeds 0,1,2,3,4 --headless --params-file config/learner/long_decisions.yaml
# (the same with `hnav run` and `hnav headroom --schedules`, whose schedules then hold each k for 2 s).
mixing_policy:
  ros__parameters:
    learner.decision_steps: 20
    learner.lam: 1.0
