# fig7.yaml reduced to fit a 2-core machine: 2 seeds, 40 episodes (20 of
# them demonstrations), 50 evaluation shifts.
name: fig7-reduced
description: fig7.yaml reduced (2 seeds, 40 episodes, 50 shifts)
lines: [../../lines/paper-case-study.yaml]
demand:
  - {name: equal, mix: [1, 1, 1]}
  - {name: type2, mix: [1, 2, 1]}
  - {name: type2-unseen, mix: [1, 2, 1], policies_from: equal}
training:
  algorithms: [modified-maddpg, maddpg, ddpg, dqn]
  seeds: [0, 1]
  episodes: 40
  options: {demo_episodes: 20, select_every: 5, select_episodes: 10}
evaluation:
  episodes: 50
  seed: 1000000
  baselines: [rules]
