# lines100.yaml reduced to fit a 2-core machine: the first 10 of its 100
# lines, 40 episodes (20 of them demonstrations), 50 evaluation shifts.
name: lines100-reduced
description: lines100.yaml reduced (10 lines, 40 episodes, 50 shifts)
generate: {seed: 5100, count: 10}
training:
  algorithms: [modified-maddpg]
  seeds: [0]
  episodes: 40
  options: {demo_episodes: 20, select_every: 5, select_episodes: 10}
evaluation:
  episodes: 50
  seed: 1000000
  baselines: [rules]
