# Random line 1 of seed 2026: fmsched gen-lines (paper's ranges, docs/model.md §8;
# demand: a fraction in [0.80, 0.95] of the capacity for the mix, robot travel included).
name: random-2026-001
horizon_h: 8.0
travel_s: 6.5
robots:
  count: 2
  start:
  - S1
  - S1
machines:
- name: S1
  processing_s: 82.0
  load_s: 22.8
  unload_s: 10.2
  mtbf_min: 11.8
  mttr_min: 3.2
- name: S2
  processing_s: 69.9
  load_s: 5.4
  unload_s: 16.9
  mtbf_min: 23.5
  mttr_min: 2.0
- name: S3
  processing_s: 75.7
  load_s: 10.7
  unload_s: 21.5
  mtbf_min: 19.9
  mttr_min: 2.7
buffers:
- capacity: 48
  initial: {}
- capacity: 37
  initial: {}
products:
- name: P1
  route:
  - S1
  - S2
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
- name: P4
  route:
  - S1
  - S3
- name: P5
  route:
  - S1
  - S2
  - S3
demand:
  process: poisson
  rate_per_h: 21.7
  mix:
  - 1.0
  - 1.0
  - 3.0
  - 2.0
  - 1.0
reward:
  ppl: 1.0
  delay:
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  surfeit:
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
bottleneck: null
training: null
