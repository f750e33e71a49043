# Paper Fig. 8 (section 7): transfer to a line of 8 machines, 7 buffers,
# 3 types and 4 robots (examples/lines/eight-machines-four-robots.yaml):
# modified MADDPG trained from scratch and from the case study's shipped
# policy (`--init`: every actor layer of the same shape is copied), five
# seeds each; curves, episodes to a stable reward, and the paired
# difference by seed. Learning from scratch otherwise (`demo: none`), so
# that the curves show what the start is worth.
#   fmsched study examples/studies/fig8.yaml --out runs/study-fig8
name: fig8
description: transfer to eight machines and four robots with and without the case study's layers (paper Fig. 8)
lines: [../lines/eight-machines-four-robots.yaml]
training:
  algorithms: [modified-maddpg]
  seeds: [0, 1, 2, 3, 4]
  episodes: 150
  init: [none, ../policies/paper-case-study.safetensors]
  options: {demo: none}
evaluation:
  episodes: 200
  seed: 1000000
  baselines: [rules]
stable: {window: 10, tolerance: 0.05}
