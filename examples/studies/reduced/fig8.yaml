# fig8.yaml reduced to fit a 2-core machine: 2 seeds, 40 episodes, 50
# evaluation shifts.
name: fig8-reduced
description: fig8.yaml reduced (2 seeds, 40 episodes, 50 shifts)
lines: [../../lines/eight-machines-four-robots.yaml]
training:
  algorithms: [modified-maddpg]
  seeds: [0, 1]
  episodes: 40
  init: [none, ../../policies/paper-case-study.safetensors]
  options: {demo: none, select_every: 5, select_episodes: 10}
evaluation:
  episodes: 50
  seed: 1000000
  baselines: [rules]
stable: {window: 5, tolerance: 0.05}
