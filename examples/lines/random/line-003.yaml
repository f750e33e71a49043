# Random line 3 of seed 2026: fmsched gen-lines (paper's ranges, docs/model.md §8;
# demand: a fraction in [0.80, 0.95] of the capacity for the mix, robot travel included).
name: random-2026-003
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
  processing_s: 72.2
  load_s: 18.5
  unload_s: 24.9
  mtbf_min: 17.6
  mttr_min: 5.6
- name: S2
  processing_s: 80.2
  load_s: 17.8
  unload_s: 19.5
  mtbf_min: 24.0
  mttr_min: 2.1
- name: S3
  processing_s: 65.6
  load_s: 9.5
  unload_s: 13.4
  mtbf_min: 23.4
  mttr_min: 2.5
- name: S4
  processing_s: 68.2
  load_s: 16.6
  unload_s: 5.7
  mtbf_min: 13.2
  mttr_min: 2.0
- name: S5
  processing_s: 51.2
  load_s: 20.4
  unload_s: 20.8
  mtbf_min: 14.5
  mttr_min: 3.4
- name: S6
  processing_s: 77.6
  load_s: 7.6
  unload_s: 17.1
  mtbf_min: 17.5
  mttr_min: 3.3
- name: S7
  processing_s: 60.3
  load_s: 5.5
  unload_s: 11.9
  mtbf_min: 13.8
  mttr_min: 3.5
- name: S8
  processing_s: 61.1
  load_s: 20.3
  unload_s: 20.2
  mtbf_min: 15.4
  mttr_min: 2.7
- name: S9
  processing_s: 70.9
  load_s: 6.7
  unload_s: 19.8
  mtbf_min: 16.2
  mttr_min: 3.7
buffers:
- capacity: 47
  initial: {}
- capacity: 24
  initial: {}
- capacity: 49
  initial: {}
- capacity: 17
  initial: {}
- capacity: 42
  initial: {}
- capacity: 26
  initial: {}
- capacity: 28
  initial: {}
- capacity: 12
  initial: {}
products:
- name: P1
  route:
  - S1
  - S2
  - S4
  - S7
  - S9
- name: P2
  route:
  - S1
  - S3
  - S4
  - S5
  - S6
  - S8
  - S9
demand:
  process: poisson
  rate_per_h: 22.0
  mix:
  - 3.0
  - 3.0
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
