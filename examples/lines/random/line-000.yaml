# Random line 0 of seed 2026: fmsched gen-lines (paper's ranges, docs/model.md §8;
# demand: a fraction in [0.80, 0.95] of the capacity for the mix, robot travel included).
name: random-2026-000
horizon_h: 8.0
travel_s: 4.0
robots:
  count: 4
  start:
  - S1
  - S1
  - S1
  - S1
machines:
- name: S1
  processing_s: 79.4
  load_s: 14.9
  unload_s: 22.9
  mtbf_min: 18.2
  mttr_min: 4.5
- name: S2
  processing_s: 55.3
  load_s: 5.0
  unload_s: 14.5
  mtbf_min: 18.5
  mttr_min: 3.6
- name: S3
  processing_s: 65.7
  load_s: 20.4
  unload_s: 20.1
  mtbf_min: 10.8
  mttr_min: 4.1
buffers:
- capacity: 26
  initial: {}
- capacity: 46
  initial: {}
products:
- name: P1
  route:
  - S1
  - S3
- name: P2
  route:
  - S1
  - S2
  - S3
- name: P3
  route:
  - S1
  - S3
demand:
  process: poisson
  rate_per_h: 21.4
  mix:
  - 2.0
  - 1.0
  - 1.0
reward:
  ppl: 1.0
  delay:
  - 1.0
  - 1.0
  - 1.0
  surfeit:
  - 0.0
  - 0.0
  - 0.0
bottleneck: null
training: null
