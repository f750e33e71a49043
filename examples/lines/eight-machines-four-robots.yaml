# The larger line of the paper's section 7 (Fig. 8): 8 machines, 7 buffers,
# 3 product types, 4 mobile robots. The paper gives its size only; the
# parameters here extend the case study (examples/lines/paper-case-study.yaml):
# S1-S4 are its machines, S5-S8 have times and failures in the same ranges,
# and the routes keep the case study's pattern (every type starts at S1 and
# ends at S8, each skips some machines). Demand is set, as in the case study,
# close to what the busiest machine (S1, on every route) can deliver.
name: eight-machines-four-robots
horizon_h: 8
travel_s: 5
robots: {count: 4, start: [S1, S1, S1, S1]}
machines:
  - {name: S1, processing_s: 60, load_s: 15, unload_s: 10, mtbf_min: 16, mttr_min: 5}
  - {name: S2, processing_s: 55, load_s: 15, unload_s: 10, mtbf_min: 14, mttr_min: 3}
  - {name: S3, processing_s: 70, load_s: 15, unload_s: 10, mtbf_min: 22, mttr_min: 4}
  - {name: S4, processing_s: 65, load_s: 15, unload_s: 10, mtbf_min: 20, mttr_min: 4}
  - {name: S5, processing_s: 58, load_s: 15, unload_s: 10, mtbf_min: 18, mttr_min: 4}
  - {name: S6, processing_s: 62, load_s: 15, unload_s: 10, mtbf_min: 15, mttr_min: 3}
  - {name: S7, processing_s: 68, load_s: 15, unload_s: 10, mtbf_min: 21, mttr_min: 5}
  - {name: S8, processing_s: 50, load_s: 15, unload_s: 10, mtbf_min: 24, mttr_min: 4}
buffers:
  - {capacity: 25}
  - {capacity: 25}
  - {capacity: 25}
  - {capacity: 25}
  - {capacity: 25}
  - {capacity: 25}
  - {capacity: 25}
products:
  - {name: P1, route: [S1, S3, S4, S6, S8]}
  - {name: P2, route: [S1, S2, S4, S5, S7, S8]}
  - {name: P3, route: [S1, S2, S3, S5, S6, S7, S8]}
demand: {process: poisson, rate_per_h: 31, mix: [1, 1, 1]}
reward: {ppl: 1.0, delay: [1, 1, 1], surfeit: [0, 0, 0]}
