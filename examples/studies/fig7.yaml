# Paper Fig. 7a/7b: production per type with 95% intervals under equal
# demand and under a mix weighted to type 2 (P2 twice as likely as P1 or
# P3, same total rate), every learner (five training seeds) and every rule,
# on 200 unseen paired shifts. The learners train with the project's
# defaults (demonstrations, validation; docs/learning.md) under each mix;
# the variant `type2-unseen` evaluates the policies trained under equal
# demand on the type-2 mix, i.e. whether a policy adapts to a mix it was
# not trained on (the modified critic's demand input is for that).
#   fmsched study examples/studies/fig7.yaml --out runs/study-fig7
name: fig7
description: production per type under equal and type-2-weighted demand (paper Fig. 7a and 7b)
lines: [../lines/paper-case-study.yaml]
demand:
  - {name: equal, mix: [1, 1, 1]}
  - {name: type2, mix: [1, 2, 1]}
  - {name: type2-unseen, mix: [1, 2, 1], policies_from: equal}
training:
  algorithms: [modified-maddpg, maddpg, ddpg, dqn]
  seeds: [0, 1, 2, 3, 4]
  episodes: 150
evaluation:
  episodes: 200
  seed: 1000000
  baselines: [rules]
