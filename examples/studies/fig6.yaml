# Paper Fig. 6: training curves (reward per episode) of modified MADDPG,
# MADDPG, DDPG and DQN on the case study, five training seeds each, with a
# band across seeds and the episodes to a stable reward per algorithm
# (docs/study.md). Learning from scratch (`demo: none`): with the default
# demonstrations the first 80 episodes of every curve would be the
# demonstrator's, the same for every algorithm. Everything else is the
# project's defaults (docs/learning.md). Every policy is also evaluated on
# 200 unseen shifts beside every rule.
#   fmsched study examples/studies/fig6.yaml --out runs/study-fig6
name: fig6
description: training curves of the four learners on the case study (paper Fig. 6), learning from scratch
lines: [../lines/paper-case-study.yaml]
training:
  algorithms: [modified-maddpg, maddpg, ddpg, dqn]
  seeds: [0, 1, 2, 3, 4]
  episodes: 150
  options: {demo: none}
evaluation:
  episodes: 200
  seed: 1000000
  baselines: [rules]
stable: {window: 10, tolerance: 0.05}
