# Random line 2 of seed 2027: fmsched gen-lines (paper's ranges, docs/model.md §8;
# demand: a fraction in [0.80, 0.95] of the capacity for the mix, robot travel included).
name: random-2027-002
horizon_h: 8.0
travel_s: 6.0
robots:
  count: 1
  start:
  - S1
machines:
- name: S1
  processing_s: 77.9
  load_s: 10.4
  unload_s: 17.0
  mtbf_min: 19.2
  mttr_min: 6.0
- name: S2
  processing_s: 82.4
  load_s: 19.7
  unload_s: 16.5
  mtbf_min: 11.7
  mttr_min: 3.7
- name: S3
  processing_s: 64.9
  load_s: 12.2
  unload_s: 15.5
  mtbf_min: 15.0
  mttr_min: 3.5
- name: S4
  processing_s: 86.7
  load_s: 8.2
  unload_s: 18.4
  mtbf_min: 17.6
  mttr_min: 4.3
- name: S5
  processing_s: 71.6
  load_s: 19.0
  unload_s: 18.8
  mtbf_min: 16.3
  mttr_min: 5.6
- name: S6
  processing_s: 73.7
  load_s: 16.1
  unload_s: 15.4
  mtbf_min: 10.1
  mttr_min: 2.5
- name: S7
  processing_s: 53.0
  load_s: 16.0
  unload_s: 15.0
  mtbf_min: 16.4
  mttr_min: 3.7
- name: S8
  processing_s: 68.1
  load_s: 23.5
  unload_s: 16.2
  mtbf_min: 16.6
  mttr_min: 4.5
- name: S9
  processing_s: 70.6
  load_s: 16.8
  unload_s: 8.8
  mtbf_min: 20.4
  mttr_min: 3.0
buffers:
- capacity: 14
  initial: {}
- capacity: 14
  initial: {}
- capacity: 42
  initial: {}
- capacity: 22
  initial: {}
- capacity: 36
  initial: {}
- capacity: 31
  initial: {}
- capacity: 28
  initial: {}
- capacity: 42
  initial: {}
products:
- name: P1
  route:
  - S1
  - S4
  - S6
  - S7
  - S9
- name: P2
  route:
  - S1
  - S2
  - S3
  - S5
  - S7
  - S8
  - S9
demand:
  process: poisson
  rate_per_h: 10.2
  mix:
  - 1.0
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
