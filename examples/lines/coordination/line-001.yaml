# Random line 1 of seed 2027: fmsched gen-lines (paper's ranges, docs/model.md §8;
# demand: a fraction in [0.80, 0.95] of the capacity for the mix, robot travel included).
name: random-2027-001
horizon_h: 8.0
travel_s: 3.0
robots:
  count: 4
  start:
  - S1
  - S1
  - S1
  - S1
machines:
- name: S1
  processing_s: 79.9
  load_s: 17.6
  unload_s: 17.6
  mtbf_min: 23.6
  mttr_min: 3.8
- name: S2
  processing_s: 65.6
  load_s: 21.6
  unload_s: 18.1
  mtbf_min: 17.5
  mttr_min: 4.1
- name: S3
  processing_s: 77.3
  load_s: 20.4
  unload_s: 18.4
  mtbf_min: 14.8
  mttr_min: 3.8
- name: S4
  processing_s: 62.8
  load_s: 6.0
  unload_s: 15.6
  mtbf_min: 16.2
  mttr_min: 4.5
- name: S5
  processing_s: 52.6
  load_s: 17.9
  unload_s: 8.6
  mtbf_min: 24.1
  mttr_min: 3.6
- name: S6
  processing_s: 82.7
  load_s: 13.4
  unload_s: 19.9
  mtbf_min: 18.2
  mttr_min: 4.5
- name: S7
  processing_s: 71.8
  load_s: 22.5
  unload_s: 8.6
  mtbf_min: 23.3
  mttr_min: 5.8
- name: S8
  processing_s: 57.7
  load_s: 8.4
  unload_s: 9.0
  mtbf_min: 23.3
  mttr_min: 5.4
buffers:
- capacity: 32
  initial: {}
- capacity: 50
  initial: {}
- capacity: 46
  initial: {}
- capacity: 50
  initial: {}
- capacity: 27
  initial: {}
- capacity: 39
  initial: {}
- capacity: 30
  initial: {}
products:
- name: P1
  route:
  - S1
  - S2
  - S3
  - S4
  - S5
  - S8
- name: P2
  route:
  - S1
  - S2
  - S3
  - S4
  - S8
- name: P3
  route:
  - S1
  - S3
  - S4
  - S5
  - S6
  - S7
  - S8
- name: P4
  route:
  - S1
  - S4
  - S6
  - S8
- name: P5
  route:
  - S1
  - S2
  - S3
  - S6
  - S8
- name: P6
  route:
  - S1
  - S3
  - S5
  - S6
  - S7
  - S8
demand:
  process: poisson
  rate_per_h: 24.5
  mix:
  - 1.0
  - 3.0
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
  - 1.0
  surfeit:
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
bottleneck: null
training: null
