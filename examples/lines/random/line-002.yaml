# Random line 2 of seed 2026: fmsched gen-lines (paper's ranges, docs/model.md §8;
# demand: a fraction in [0.80, 0.95] of the capacity for the mix, robot travel included).
name: random-2026-002
horizon_h: 8.0
travel_s: 7.0
robots:
  count: 5
  start:
  - S1
  - S1
  - S1
  - S1
  - S1
machines:
- name: S1
  processing_s: 54.2
  load_s: 6.9
  unload_s: 21.3
  mtbf_min: 15.8
  mttr_min: 3.9
- name: S2
  processing_s: 50.6
  load_s: 24.9
  unload_s: 17.5
  mtbf_min: 16.0
  mttr_min: 5.5
- name: S3
  processing_s: 62.8
  load_s: 6.5
  unload_s: 14.2
  mtbf_min: 10.5
  mttr_min: 5.2
- name: S4
  processing_s: 77.6
  load_s: 17.0
  unload_s: 15.4
  mtbf_min: 20.6
  mttr_min: 4.2
- name: S5
  processing_s: 67.0
  load_s: 22.7
  unload_s: 10.3
  mtbf_min: 20.4
  mttr_min: 3.8
buffers:
- capacity: 31
  initial: {}
- capacity: 13
  initial: {}
- capacity: 32
  initial: {}
- capacity: 44
  initial: {}
products:
- name: P1
  route:
  - S1
  - S2
  - S3
  - S4
  - S5
- name: P2
  route:
  - S1
  - S2
  - S4
  - S5
- name: P3
  route:
  - S1
  - S2
  - S5
- name: P4
  route:
  - S1
  - S4
  - S5
- name: P5
  route:
  - S1
  - S2
  - S4
  - S5
demand:
  process: poisson
  rate_per_h: 24.3
  mix:
  - 2.0
  - 1.0
  - 2.0
  - 1.0
  - 3.0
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
