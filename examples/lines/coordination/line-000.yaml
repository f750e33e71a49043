# Random line 0 of seed 2027: fmsched gen-lines (paper's ranges, docs/model.md §8;
# demand: a fraction in [0.80, 0.95] of the capacity for the mix, robot travel included).
name: random-2027-000
horizon_h: 8.0
travel_s: 4.5
robots:
  count: 1
  start:
  - S1
machines:
- name: S1
  processing_s: 55.6
  load_s: 14.7
  unload_s: 14.3
  mtbf_min: 15.0
  mttr_min: 3.1
- name: S2
  processing_s: 74.7
  load_s: 17.0
  unload_s: 15.4
  mtbf_min: 12.1
  mttr_min: 5.9
- name: S3
  processing_s: 77.1
  load_s: 18.7
  unload_s: 10.9
  mtbf_min: 10.2
  mttr_min: 4.9
- name: S4
  processing_s: 74.9
  load_s: 10.8
  unload_s: 10.5
  mtbf_min: 11.8
  mttr_min: 3.4
buffers:
- capacity: 41
  initial: {}
- capacity: 10
  initial: {}
- capacity: 14
  initial: {}
products:
- name: P1
  route:
  - S1
  - S4
- name: P2
  route:
  - S1
  - S2
  - S3
  - S4
- name: P3
  route:
  - S1
  - S4
- name: P4
  route:
  - S1
  - S2
  - S4
- name: P5
  route:
  - S1
  - S4
- name: P6
  route:
  - S1
  - S3
  - S4
demand:
  process: poisson
  rate_per_h: 23.8
  mix:
  - 2.0
  - 1.0
  - 3.0
  - 3.0
  - 1.0
  - 2.0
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
