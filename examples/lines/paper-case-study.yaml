# The paper's case study (Waseem & Chang, Tables 2 and 3; docs/model.md).
name: paper-case-study
horizon_h: 8                 # one episode = one shift
travel_s: 5                  # T_travel between adjacent machines
robots: {count: 2, start: [S1, S1]}
machines:
  - {name: S1, processing_s: 60, load_s: 15, unload_s: 10, mtbf_min: 16, mttr_min: 5}
  - {name: S2, processing_s: 55, load_s: 15, unload_s: 10, mtbf_min: 14, mttr_min: 3}
  - {name: S3, processing_s: 70, load_s: 15, unload_s: 10, mtbf_min: 22, mttr_min: 4}
  - {name: S4, processing_s: 65, load_s: 15, unload_s: 10, mtbf_min: 20, mttr_min: 4}
buffers:                     # M-1 of them; B_i stands in front of machine i+1
  - {capacity: 25}
  - {capacity: 25}
  - {capacity: 25}
products:
  - {name: P1, route: [S1, S3, S4]}
  - {name: P2, route: [S1, S2, S4]}
  - {name: P3, route: [S1, S2, S3, S4]}
demand: {process: poisson, rate_per_h: 32, mix: [1, 1, 1]}
reward: {ppl: 1.0, delay: [1, 1, 1], surfeit: [0, 0, 0]}     # Eq. 6 weights
