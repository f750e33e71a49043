# Paper section 5.1: 100 random lines from the paper's parameter sets
# (`fmsched gen-lines --seed 5100 --count 100` writes the same lines; seed
# chosen before any result was seen). Modified MADDPG with the project's
# defaults, one training seed per line, against every rule on 200 unseen
# shifts: the distribution of paired gains over the best rule (attainment,
# i.e. against the bound), the share of lines where learning wins, and what
# the lines where it loses have in common (tables/gains.md).
#   fmsched study examples/studies/lines100.yaml --out runs/study-lines100
name: lines100
description: 100 random lines of the paper's ranges, learned policy against the best rule and the bound (paper section 5.1)
generate: {seed: 5100, count: 100}
training:
  algorithms: [modified-maddpg]
  seeds: [0]
  episodes: 150
evaluation:
  episodes: 200
  seed: 1000000
  baselines: [rules]
