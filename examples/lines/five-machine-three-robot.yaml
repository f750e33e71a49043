# A line written for session 3's coordination study (docs/results.md): five
# machines, three robots, three product types whose routes skip different
# machines, so robots serve distant machines and coordination matters.
name: five-machine-three-robot
horizon_h: 8
travel_s: 6
robots: {count: 3, start: [S1, S3, S5]}
machines:
  - {name: S1, processing_s: 62, load_s: 14, unload_s: 9, mtbf_min: 18, mttr_min: 4}
  - {name: S2, processing_s: 75, load_s: 12, unload_s: 10, mtbf_min: 15, mttr_min: 3}
  - {name: S3, processing_s: 80, load_s: 16, unload_s: 11, mtbf_min: 21, mttr_min: 5}
  - {name: S4, processing_s: 70, load_s: 13, unload_s: 12, mtbf_min: 17, mttr_min: 3}
  - {name: S5, processing_s: 66, load_s: 15, unload_s: 10, mtbf_min: 24, mttr_min: 4}
buffers:
  - {capacity: 20}
  - {capacity: 15}
  - {capacity: 20}
  - {capacity: 15}
products:
  - {name: A, route: [S1, S2, S4, S5]}
  - {name: B, route: [S1, S3, S5]}
  - {name: C, route: [S1, S2, S3, S4, S5]}
demand: {process: poisson, rate_per_h: 34, mix: [1, 1, 1]}
reward: {ppl: 1.0, delay: [1, 1, 1], surfeit: [0, 0, 0]}
