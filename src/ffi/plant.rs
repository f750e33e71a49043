//! `FmsPlantState` and `FmsAssignment`: the plant as a gateway knows it, and
//! the answer it gets. `FmsMachineState` is [`crate::env::MachineState`]
//! itself (renamed by cbindgen), so a sim's arrays are handed out as they are.

use super::{slice, FfiError, FfiResult};
use crate::env::{Action, MachineState, PlantState};
use crate::error::Result;
use crate::line::Line;

/// The plant in plain terms, as a gateway knows it: the library derives the
/// observation and the mask from it, so a gateway never builds feature
/// vectors. Every pointer is borrowed for the duration of one call only and
/// must point to at least its count of elements (NULL is accepted only for a
/// count of 0). Every count must match the line; every value is checked.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct FmsPlantState {
    /// Seconds since the shift began (finite, >= 0).
    pub time_s: f64,
    /// Per machine, in line order.
    pub machines: *const MachineState,
    /// Number of machines (`FmsLineInfo.n_machines`).
    pub n_machines: usize,
    /// `(M-1) * L` counts, `[b * L + l]`: parts of type `l` in buffer `b`
    /// that no task in progress has claimed.
    pub buffer_parts: *const u32,
    /// `(M-1) * L` (`FmsLineInfo.n_buffer_parts`).
    pub n_buffer_parts: usize,
    /// Per buffer: free slots that no task in progress has claimed.
    pub buffer_free: *const u32,
    /// Number of buffers, `M - 1`.
    pub n_buffers: usize,
    /// Per robot: the machine index it stands at (while travelling, the one
    /// it left).
    pub robot_machine: *const u32,
    /// Per robot: 1 while it carries out a task, 0 when idle.
    pub robot_busy: *const u8,
    /// Number of robots (length of `robot_machine` and of `robot_busy`).
    pub n_robots: usize,
    /// Per product type: cumulative demand in this shift (units, >= 0).
    pub demand: *const f64,
    /// Per product type: cumulative production in this shift (units, >= 0).
    pub produced: *const f64,
    /// Number of product types (length of `demand` and of `produced`).
    pub n_products: usize,
}

/// The task a policy assigns to a robot.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FmsAssignment {
    /// The action index (`FmsLineInfo.n_actions - 1` is wait).
    pub action: u32,
    /// The machine to serve; -1 for wait.
    pub machine: i32,
    /// The product type to load after unloading any finished part; -1 for
    /// unload only, or wait.
    pub product: i32,
}

impl FmsAssignment {
    pub(crate) fn from_action(line: &Line, action: usize) -> FmsAssignment {
        let (machine, product) = match Action::decode(line, action) {
            Some(Action::Task { machine, load }) => (machine as i32, load.map_or(-1, |l| l as i32)),
            Some(Action::Wait) | None => (-1, -1),
        };
        FmsAssignment {
            action: action as u32,
            machine,
            product,
        }
    }
}

impl FmsPlantState {
    /// The same arrays seen as C pointers (no copy).
    pub(crate) fn from_plant(s: &PlantState<'_>) -> FmsPlantState {
        FmsPlantState {
            time_s: s.time_s,
            machines: s.machines.as_ptr(),
            n_machines: s.machines.len(),
            buffer_parts: s.buffer_parts.as_ptr(),
            n_buffer_parts: s.buffer_parts.len(),
            buffer_free: s.buffer_free.as_ptr(),
            n_buffers: s.buffer_free.len(),
            robot_machine: s.robot_machine.as_ptr(),
            robot_busy: s.robot_busy.as_ptr(),
            n_robots: s.robot_machine.len(),
            demand: s.demand.as_ptr(),
            produced: s.produced.as_ptr(),
            n_products: s.demand.len(),
        }
    }

    /// Borrow the caller's arrays as a [`PlantState`] after checking every
    /// count against `line` (before any slice is made). The values are
    /// checked by [`PlantState::check`], which the decision calls run.
    ///
    /// # Safety
    /// Each non-NULL pointer points to its count of initialised elements that
    /// nobody writes during the call.
    pub(crate) unsafe fn borrow<'a>(&'a self, line: &Line) -> FfiResult<PlantState<'a>> {
        let (m, l, nb, n) = (
            line.n_machines(),
            line.n_products(),
            line.n_buffers(),
            line.n_robots(),
        );
        for (name, got, want) in [
            ("state.n_machines", self.n_machines, m),
            ("state.n_buffer_parts", self.n_buffer_parts, nb * l),
            ("state.n_buffers", self.n_buffers, nb),
            ("state.n_robots", self.n_robots, n),
            ("state.n_products", self.n_products, l),
        ] {
            if got != want {
                return Err(FfiError::arg(name, format!("{got}, the line needs {want}")));
            }
        }
        let state = PlantState {
            time_s: self.time_s,
            machines: slice(self.machines, m, "state.machines")?,
            buffer_parts: slice(self.buffer_parts, nb * l, "state.buffer_parts")?,
            buffer_free: slice(self.buffer_free, nb, "state.buffer_free")?,
            robot_machine: slice(self.robot_machine, n, "state.robot_machine")?,
            robot_busy: slice(self.robot_busy, n, "state.robot_busy")?,
            demand: slice(self.demand, l, "state.demand")?,
            produced: slice(self.produced, l, "state.produced")?,
        };
        Ok(state)
    }
}

/// Check `state` against `line` as [`PlantState::check`] does, without
/// allocating when it is valid (that check formats a field name per machine
/// even on success). Only a state this function cannot vouch for goes
/// through [`PlantState::check`], for its message; the fast path is sound:
/// it accepts nothing that `check` refuses.
pub(crate) fn check_state(line: &Line, state: &PlantState<'_>) -> Result<()> {
    if valid_without_alloc(line, state) {
        Ok(())
    } else {
        state.check(line)
    }
}

fn valid_without_alloc(line: &Line, s: &PlantState<'_>) -> bool {
    let (m, l, nb, n) = (
        line.n_machines(),
        line.n_products(),
        line.n_buffers(),
        line.n_robots(),
    );
    if s.machines.len() != m
        || s.buffer_parts.len() != nb * l
        || s.buffer_free.len() != nb
        || s.robot_machine.len() != n
        || s.robot_busy.len() != n
        || s.demand.len() != l
        || s.produced.len() != l
        || !s.time_s.is_finite()
        || s.time_s < 0.0
    {
        return false;
    }
    for (j, ms) in s.machines.iter().enumerate() {
        if ms.up > 1 || ms.assigned > 1 || ms.finished > 1 {
            return false;
        }
        if ms.product < -1 || ms.product >= l as i32 {
            return false;
        }
        if ms.product >= 0 && !line.routed(ms.product as usize, j) {
            return false;
        }
        if ms.finished == 1 && ms.product < 0 {
            return false;
        }
    }
    for b in 0..nb {
        let mut sum = s.buffer_free[b] as u64;
        for k in 0..l {
            let parts = s.buffer_parts[b * l + k];
            if parts > 0 && !line.routed(k, b + 1) {
                return false;
            }
            sum += parts as u64;
        }
        if sum > line.buffers[b].capacity as u64 {
            return false;
        }
    }
    if s.robot_machine.iter().any(|&r| r as usize >= m) || s.robot_busy.iter().any(|&b| b > 1) {
        return false;
    }
    s.demand
        .iter()
        .chain(s.produced)
        .all(|v| v.is_finite() && *v >= 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::MachineState;
    use crate::sim::rng::Stream;
    use crate::sim::Sim;
    use std::sync::Arc;

    /// The fast check agrees with `PlantState::check` on sim states and on
    /// every kind of corruption of them.
    #[test]
    fn fast_check_agrees_with_the_full_check() {
        let line = Arc::new(
            crate::config::load_line(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/examples/lines/paper-case-study.yaml"
            ))
            .unwrap(),
        );
        let mut sim = Sim::new(line.clone(), 3);
        let mut rng = Stream::new(5, 99);
        let mut mask = vec![false; line.n_actions()];
        let (mut valid, mut invalid) = (0, 0);
        while !sim.done() {
            let ps = sim.plant_state();
            for _ in 0..20 {
                let mut machines: Vec<MachineState> = ps.machines.to_vec();
                let mut parts = ps.buffer_parts.to_vec();
                let mut free = ps.buffer_free.to_vec();
                let mut rm = ps.robot_machine.to_vec();
                let mut busy = ps.robot_busy.to_vec();
                let mut demand = ps.demand.to_vec();
                let mut produced = ps.produced.to_vec();
                let mut time_s = ps.time_s;
                let j = rng.below(machines.len());
                match rng.below(12) {
                    0 => machines[j].up = rng.below(3) as u8,
                    1 => machines[j].assigned = rng.below(3) as u8,
                    2 => machines[j].finished = rng.below(3) as u8,
                    3 => machines[j].product = rng.below(5) as i32 - 2,
                    4 => {
                        let k = rng.below(parts.len());
                        parts[k] = rng.below(30) as u32;
                    }
                    5 => {
                        let b = rng.below(free.len());
                        free[b] = rng.below(30) as u32;
                    }
                    6 => {
                        let i = rng.below(rm.len());
                        rm[i] = rng.below(6) as u32;
                    }
                    7 => {
                        let i = rng.below(busy.len());
                        busy[i] = rng.below(3) as u8;
                    }
                    8 => {
                        let i = rng.below(demand.len());
                        demand[i] = [-1.0, f64::NAN, 3.0][rng.below(3)];
                    }
                    9 => {
                        let i = rng.below(produced.len());
                        produced[i] = [-0.5, f64::INFINITY, 7.0][rng.below(3)];
                    }
                    10 => time_s = [-1.0, f64::NAN, 100.0][rng.below(3)],
                    _ => {}
                }
                let short = rng.below(40) == 0;
                let s = PlantState {
                    time_s,
                    machines: if short { &machines[1..] } else { &machines },
                    buffer_parts: &parts,
                    buffer_free: &free,
                    robot_machine: &rm,
                    robot_busy: &busy,
                    demand: &demand,
                    produced: &produced,
                };
                let fast = valid_without_alloc(&line, &s);
                assert_eq!(fast, s.check(&line).is_ok(), "{s:?}");
                assert_eq!(check_state(&line, &s).is_ok(), fast);
                if fast {
                    valid += 1;
                } else {
                    invalid += 1;
                }
            }
            for k in 0..sim.pending().len() {
                let r = sim.pending()[k] as usize;
                sim.action_mask(r, &mut mask);
                let a = mask.iter().position(|&ok| ok).unwrap();
                sim.act(r, a).unwrap();
            }
            sim.advance();
        }
        assert!(
            valid > 1000 && invalid > 1000,
            "{valid} valid, {invalid} invalid"
        );
    }
}
