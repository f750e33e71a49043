# Random line 128 of seed 9 from `fmsched gen-lines -n 1000 -s 9` (paper's ranges, docs/model.md §8),
# the first of them with 10 machines, 9 buffers, 6 product types and 6 robots; renamed.
# Demand: a fraction in [0.80, 0.95] of the capacity for the mix, robot travel included.
name: random-9-128-m10-r6-p6
horizon_h: 8.0
travel_s: 6.0
robots:
  count: 6
  start:
  - S1
  - S1
  - S1
  - S1
  - S1
  - S1
machines:
- name: S1
  processing_s: 50.6
  load_s: 14.5
  unload_s: 15.8
  mtbf_min: 13.3
  mttr_min: 3.0
- name: S2
  processing_s: 85.3
  load_s: 23.8
  unload_s: 23.3
  mtbf_min: 18.6
  mttr_min: 3.0
- name: S3
  processing_s: 63.3
  load_s: 21.3
  unload_s: 15.1
  mtbf_min: 12.4
  mttr_min: 4.6
- name: S4
  processing_s: 66.0
  load_s: 5.1
  unload_s: 6.0
  mtbf_min: 10.5
  mttr_min: 2.8
- name: S5
  processing_s: 66.7
  load_s: 12.4
  unload_s: 6.2
  mtbf_min: 19.8
  mttr_min: 3.4
- name: S6
  processing_s: 77.9
  load_s: 12.8
  unload_s: 19.8
  mtbf_min: 24.1
  mttr_min: 5.8
- name: S7
  processing_s: 59.9
  load_s: 14.3
  unload_s: 15.7
  mtbf_min: 24.1
  mttr_min: 4.4
- name: S8
  processing_s: 75.9
  load_s: 23.9
  unload_s: 9.1
  mtbf_min: 21.1
  mttr_min: 3.4
- name: S9
  processing_s: 63.7
  load_s: 10.2
  unload_s: 14.2
  mtbf_min: 10.3
  mttr_min: 2.6
- name: S10
  processing_s: 74.9
  load_s: 18.1
  unload_s: 20.7
  mtbf_min: 12.4
  mttr_min: 5.6
buffers:
- capacity: 44
  initial: {}
- capacity: 42
  initial: {}
- capacity: 13
  initial: {}
- capacity: 25
  initial: {}
- capacity: 12
  initial: {}
- capacity: 23
  initial: {}
- capacity: 31
  initial: {}
- capacity: 47
  initial: {}
- capacity: 35
  initial: {}
products:
- name: P1
  route:
  - S1
  - S2
  - S4
  - S6
  - S8
  - S10
- name: P2
  route:
  - S1
  - S2
  - S5
  - S9
  - S10
- name: P3
  route:
  - S1
  - S3
  - S5
  - S6
  - S7
  - S10
- name: P4
  route:
  - S1
  - S2
  - S4
  - S5
  - S6
  - S7
  - S8
  - S10
- name: P5
  route:
  - S1
  - S3
  - S4
  - S8
  - S9
  - S10
- name: P6
  route:
  - S1
  - S3
  - S5
  - S6
  - S8
  - S9
  - S10
demand:
  process: poisson
  rate_per_h: 17.9
  mix:
  - 1.0
  - 2.0
  - 2.0
  - 3.0
  - 3.0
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
