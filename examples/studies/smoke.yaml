# A tiny study that exercises everything `fmsched study` does (training
# curves, two demand variants, transfer with and without --init, baselines,
# every table and figure) in well under two minutes on a 2-core machine.
# Its numbers mean nothing: 4 training episodes of small networks.
# CI runs it unsharded and as a 3-task Slurm job array, and checks that the
# merged result is byte-identical (scripts/slurm/ci-cluster.sh).
name: smoke
lines: [../lines/paper-case-study.yaml]
demand:
  - {name: equal, mix: [1, 1, 1]}
  - {name: type2, mix: [1, 2, 1], policies_from: equal}
training:
  algorithms: [modified-maddpg, dqn]
  seeds: [0, 1]
  episodes: 4
  init: [none, ../policies/paper-case-study.safetensors]
  options:
    hidden: [64, 64]
    demand_hidden: 16
    batch: 32
    warmup: 200
    demo: nearest-robot
    demo_episodes: 1
    select_every: 2
    select_episodes: 2
evaluation:
  episodes: 8
  seed: 1000000
  baselines: [fcfs-backlog, nearest-robot, bottleneck-nearest-robot]
stable:
  window: 2
  tolerance: 0.05
