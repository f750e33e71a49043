# Random line 4 of seed 2026: fmsched gen-lines (paper's ranges, docs/model.md §8;
# demand: a fraction in [0.80, 0.95] of the capacity for the mix, robot travel included).
name: random-2026-004
horizon_h: 8.0
travel_s: 4.5
robots:
  count: 1
  start:
  - S1
machines:
- name: S1
  processing_s: 51.8
  load_s: 7.2
  unload_s: 24.7
  mtbf_min: 24.5
  mttr_min: 5.5
- name: S2
  processing_s: 81.5
  load_s: 24.7
  unload_s: 14.9
  mtbf_min: 20.5
  mttr_min: 6.0
- name: S3
  processing_s: 83.0
  load_s: 13.2
  unload_s: 19.5
  mtbf_min: 18.9
  mttr_min: 3.3
buffers:
- capacity: 48
  initial: {}
- capacity: 24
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
demand:
  process: poisson
  rate_per_h: 24.1
  mix:
  - 2.0
  - 2.0
reward:
  ppl: 1.0
  delay:
  - 1.0
  - 1.0
  surfeit:
  - 0.0
  - 0.0
bottleneck: null
training: null
