//! System properties of the paper: opportunity windows and the PPL unit.
//! PPL itself is accumulated by the simulator (it needs the bottleneck's
//! history); see [`crate::sim`].

use crate::env::PlantState;
use crate::line::Line;

/// Opportunity window of every machine, seconds (Chang et al.; spec 4):
/// upstream of `S_sc` the unclaimed parts between `S_i` and `S_sc` that still
/// have to pass `S_sc`, times `CT_sc`; downstream the unclaimed free slots
/// between `S_sc` and `S_i`, times `CT_sc`; `OW_sc = 0`.
pub fn opportunity_windows(line: &Line, state: &PlantState<'_>, out: &mut [f64]) {
    let sc = line.bottleneck;
    let ct = line.ct_sc();
    let n_l = line.n_products();
    let m = line.n_machines();
    // Cumulative counts outward from sc, so each machine costs O(1) more.
    out[sc] = 0.0;
    let mut parts = 0u64;
    for i in (0..sc).rev() {
        // Buffer i stands between S_i and S_{i+1}.
        for l in 0..n_l {
            if line.routed(l, sc) {
                parts += state.buffer_parts[i * n_l + l] as u64;
            }
        }
        out[i] = parts as f64 * ct;
    }
    let mut free = 0u64;
    for (o, &f) in out[sc + 1..m].iter_mut().zip(&state.buffer_free[sc..]) {
        free += f as u64;
        *o = free as f64 * ct;
    }
}
