# fig6.yaml reduced to fit a 2-core machine: 2 seeds, 40 episodes, 50
# evaluation shifts (docs/study.md gives its measured cost).
name: fig6-reduced
description: fig6.yaml reduced (2 seeds, 40 episodes, 50 shifts)
lines: [../../lines/paper-case-study.yaml]
training:
  algorithms: [modified-maddpg, maddpg, ddpg, dqn]
  seeds: [0, 1]
  episodes: 40
  options: {demo: none, select_every: 5, select_episodes: 10}
evaluation:
  episodes: 50
  seed: 1000000
  baselines: [rules]
stable: {window: 5, tolerance: 0.05}
