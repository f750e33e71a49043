//! The plant as a gateway knows it: machines, unclaimed buffer contents,
//! robots, demand and production. The simulator exposes its own state in
//! exactly these terms, and every observation and mask is derived from it, so
//! a gateway's answer and the simulator's agree by construction.

use crate::error::{Error, Result};
use crate::line::{Dest, Line};

/// One machine as seen from outside. `#[repr(C)]`: the C ABI shares it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MachineState {
    /// 1 up, 0 down.
    pub up: u8,
    /// 1 while a robot's task on it is in progress (from the decision on).
    pub assigned: u8,
    /// 1 when the part on it is done and waits for unloading.
    pub finished: u8,
    /// Index of the product type on it, -1 when empty.
    pub product: i32,
}

/// A borrowed view of the plant. Buffer arrays count only what no task in
/// progress has claimed.
#[derive(Debug, Clone, Copy)]
pub struct PlantState<'a> {
    pub time_s: f64,
    pub machines: &'a [MachineState],
    /// `(M-1) * L`, `[b * L + l]`: unclaimed parts of type `l` in buffer `b`.
    pub buffer_parts: &'a [u32],
    /// `M-1`: unclaimed free slots per buffer.
    pub buffer_free: &'a [u32],
    /// Per robot: the machine it stands at (while travelling, the one it left).
    pub robot_machine: &'a [u32],
    /// Per robot: 1 while it carries out a task.
    pub robot_busy: &'a [u8],
    /// Per robot: the machine of its current task (a busy robot), or the one
    /// it stands at (an idle robot). Empty when the caller does not report
    /// it: busy robots are then taken to stay where `robot_machine` says.
    pub robot_dest: &'a [u32],
    /// Per robot: when its current task is expected to end, seconds on the
    /// clock of `time_s` (an idle robot: any value at or before `time_s`).
    /// Empty when not reported: busy robots are then taken to be free now.
    pub robot_free_at: &'a [f64],
    /// Cumulative demand per type in this shift.
    pub demand: &'a [f64],
    /// Cumulative production per type in this shift.
    pub produced: &'a [f64],
}

impl PlantState<'_> {
    /// Check every length, index and value against `line`. A state that
    /// passes can be observed and masked without further checks.
    pub fn check(&self, line: &Line) -> Result<()> {
        let (m, l, nb, n) = (
            line.n_machines(),
            line.n_products(),
            line.n_buffers(),
            line.n_robots(),
        );
        let len = |name: &str, got: usize, want: usize| -> Result<()> {
            if got != want {
                Err(Error::arg(
                    format!("state.{name}"),
                    format!("length {got}, the line needs {want}"),
                ))
            } else {
                Ok(())
            }
        };
        len("machines", self.machines.len(), m)?;
        len("buffer_parts", self.buffer_parts.len(), nb * l)?;
        len("buffer_free", self.buffer_free.len(), nb)?;
        len("robot_machine", self.robot_machine.len(), n)?;
        len("robot_busy", self.robot_busy.len(), n)?;
        if !self.robot_dest.is_empty() {
            len("robot_dest", self.robot_dest.len(), n)?;
        }
        if !self.robot_free_at.is_empty() {
            len("robot_free_at", self.robot_free_at.len(), n)?;
        }
        len("demand", self.demand.len(), l)?;
        len("produced", self.produced.len(), l)?;
        if !self.time_s.is_finite() || self.time_s < 0.0 {
            return Err(Error::arg(
                "state.time_s",
                format!("must be finite and >= 0, got {}", self.time_s),
            ));
        }
        for (j, ms) in self.machines.iter().enumerate() {
            // The path is built only on the error path: no allocation per call.
            let p = || format!("state.machines[{j}]");
            if ms.up > 1 || ms.assigned > 1 || ms.finished > 1 {
                return Err(Error::arg(p(), "up, assigned and finished must be 0 or 1"));
            }
            if ms.product < -1 || ms.product >= l as i32 {
                return Err(Error::arg(
                    format!("{}.product", p()),
                    format!("{} is not -1 or a product index below {l}", ms.product),
                ));
            }
            if ms.product >= 0 && !line.routed(ms.product as usize, j) {
                return Err(Error::arg(
                    format!("{}.product", p()),
                    format!("product {} is not routed through machine {j}", ms.product),
                ));
            }
            if ms.finished == 1 && ms.product < 0 {
                return Err(Error::arg(p(), "finished is 1 but the machine is empty"));
            }
        }
        for b in 0..nb {
            let mut sum: u64 = self.buffer_free[b] as u64;
            for k in 0..l {
                let parts = self.buffer_parts[b * l + k];
                if parts > 0 && !line.routed(k, b + 1) {
                    return Err(Error::arg(
                        format!("state.buffer_parts[{}]", b * l + k),
                        format!(
                            "buffer {b} cannot hold product {k}: machine {} is not on its route",
                            b + 1
                        ),
                    ));
                }
                sum += parts as u64;
            }
            if sum > line.buffers[b].capacity as u64 {
                return Err(Error::arg(
                    format!("state.buffer_free[{b}]"),
                    format!(
                        "parts plus free slots ({sum}) exceed the capacity {}",
                        line.buffers[b].capacity
                    ),
                ));
            }
        }
        for r in 0..n {
            if self.robot_machine[r] as usize >= m {
                return Err(Error::arg(
                    format!("state.robot_machine[{r}]"),
                    format!("{} is not a machine index below {m}", self.robot_machine[r]),
                ));
            }
            if self.robot_dest.get(r).is_some_and(|&d| d as usize >= m) {
                return Err(Error::arg(
                    format!("state.robot_dest[{r}]"),
                    format!("{} is not a machine index below {m}", self.robot_dest[r]),
                ));
            }
            if self.robot_free_at.get(r).is_some_and(|t| !t.is_finite()) {
                return Err(Error::arg(
                    format!("state.robot_free_at[{r}]"),
                    format!("must be finite, got {}", self.robot_free_at[r]),
                ));
            }
            if self.robot_busy[r] > 1 {
                return Err(Error::arg(
                    format!("state.robot_busy[{r}]"),
                    "must be 0 or 1",
                ));
            }
        }
        for k in 0..l {
            for (name, v) in [("demand", self.demand[k]), ("produced", self.produced[k])] {
                if !v.is_finite() || v < 0.0 {
                    return Err(Error::arg(
                        format!("state.{name}[{k}]"),
                        format!("must be finite and >= 0, got {v}"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Where robot `r` will stand when it is free (its task's machine).
    #[inline]
    pub fn robot_destination(&self, r: usize) -> usize {
        self.robot_dest
            .get(r)
            .copied()
            .unwrap_or(self.robot_machine[r]) as usize
    }

    /// Seconds until robot `r` is free (0 for an idle robot or when not reported).
    #[inline]
    pub fn robot_free_in(&self, r: usize) -> f64 {
        if self.robot_busy[r] == 0 {
            return 0.0;
        }
        self.robot_free_at
            .get(r)
            .map_or(0.0, |&t| (t - self.time_s).max(0.0))
    }

    /// Machine `j` is ready: up, no robot assigned, empty or finished.
    #[inline]
    pub fn ready(&self, j: usize) -> bool {
        let ms = &self.machines[j];
        ms.up == 1 && ms.assigned == 0 && (ms.product < 0 || ms.finished == 1)
    }

    /// Machine `j` holds a finished part whose destination has no unclaimed slot.
    #[inline]
    pub fn blocked(&self, line: &Line, j: usize) -> bool {
        let ms = &self.machines[j];
        ms.finished == 1 && !self.can_unload(line, j)
    }

    /// The finished part on `j` has somewhere to go.
    #[inline]
    pub fn can_unload(&self, line: &Line, j: usize) -> bool {
        let ms = &self.machines[j];
        ms.product >= 0
            && match line.dest(ms.product as usize, j) {
                Dest::Sink => true,
                Dest::Buffer(b) => self.buffer_free[b] > 0,
            }
    }

    /// Unclaimed parts of type `l` available to load on `j` (unlimited at the first machine).
    #[inline]
    pub fn can_load(&self, line: &Line, j: usize, l: usize) -> bool {
        line.routed(l, j) && (j == 0 || self.buffer_parts[(j - 1) * line.n_products() + l] > 0)
    }

    /// Machine `j` is empty and its upstream buffer holds no unclaimed part for it.
    #[inline]
    pub fn starved(&self, line: &Line, j: usize) -> bool {
        let ms = &self.machines[j];
        if ms.product >= 0 || j == 0 {
            return false;
        }
        let l = line.n_products();
        self.buffer_parts[(j - 1) * l..j * l]
            .iter()
            .all(|&x| x == 0)
    }

    /// Whether some task on machine `j` is feasible now.
    #[inline]
    pub fn machine_has_task(&self, line: &Line, j: usize) -> bool {
        if !self.ready(j) {
            return false;
        }
        if self.machines[j].finished == 1 {
            self.can_unload(line, j)
        } else {
            (0..line.n_products()).any(|l| self.can_load(line, j, l))
        }
    }
}

/// An owned plant state that assignments can be made on: what a joint
/// decision over a reported state needs, since every robot after the first
/// must see the reservations of the robots before it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlantBuf {
    pub time_s: f64,
    pub machines: Vec<MachineState>,
    pub buffer_parts: Vec<u32>,
    pub buffer_free: Vec<u32>,
    pub robot_machine: Vec<u32>,
    pub robot_busy: Vec<u8>,
    pub robot_dest: Vec<u32>,
    pub robot_free_at: Vec<f64>,
    pub demand: Vec<f64>,
    pub produced: Vec<f64>,
}

impl PlantBuf {
    /// An owned copy of `state` (see [`copy_from`](PlantBuf::copy_from)).
    pub fn of(state: &PlantState<'_>) -> PlantBuf {
        let mut b = PlantBuf::default();
        b.copy_from(state);
        b
    }

    /// Make this a copy of `state`, reusing memory. Arrays `state` does not
    /// report (`robot_dest`, `robot_free_at`) are filled in: every robot at
    /// its `robot_machine`, free now; an idle robot's `robot_free_at` is
    /// `time_s`, a busy one's never earlier.
    pub fn copy_from(&mut self, state: &PlantState<'_>) {
        self.time_s = state.time_s;
        set(&mut self.machines, state.machines);
        set(&mut self.buffer_parts, state.buffer_parts);
        set(&mut self.buffer_free, state.buffer_free);
        set(&mut self.robot_machine, state.robot_machine);
        set(&mut self.robot_busy, state.robot_busy);
        set(&mut self.demand, state.demand);
        set(&mut self.produced, state.produced);
        let n = state.robot_machine.len();
        self.robot_dest.clear();
        self.robot_free_at.clear();
        for r in 0..n {
            self.robot_dest.push(state.robot_destination(r) as u32);
            let free_at = match state.robot_free_at.get(r) {
                Some(&t) if state.robot_busy[r] == 1 => t.max(state.time_s),
                _ => state.time_s,
            };
            self.robot_free_at.push(free_at);
        }
    }

    /// The state as a [`PlantState`].
    pub fn view(&self) -> PlantState<'_> {
        PlantState {
            time_s: self.time_s,
            machines: &self.machines,
            buffer_parts: &self.buffer_parts,
            buffer_free: &self.buffer_free,
            robot_machine: &self.robot_machine,
            robot_busy: &self.robot_busy,
            robot_dest: &self.robot_dest,
            robot_free_at: &self.robot_free_at,
            demand: &self.demand,
            produced: &self.produced,
        }
    }

    /// Apply `robot`'s assignment of `action` as the simulator does at
    /// decision time (spec 3): the machine is assigned, the destination slot
    /// of a finished part and the part to load are reserved, the robot is
    /// busy; a robot already at an up machine starts at once, so a load
    /// takes its part out of the buffer (its slot frees up) and the machine
    /// holds it. The action must be feasible (see
    /// [`infeasibility`](super::infeasibility)); wait changes nothing.
    pub fn assign(&mut self, line: &Line, robot: usize, action: super::Action) {
        let super::Action::Task { machine: j, load } = action else {
            return;
        };
        let n_l = line.n_products();
        let ms = self.machines[j];
        let finished = ms.finished == 1;
        if finished {
            if let Dest::Buffer(b) = line.dest(ms.product as usize, j) {
                self.buffer_free[b] -= 1;
            }
        }
        if let (Some(l), true) = (load, j > 0) {
            self.buffer_parts[(j - 1) * n_l + l] -= 1;
        }
        let from = self.robot_machine[robot] as usize;
        let dist = from.abs_diff(j) as f64 * line.travel_s;
        let mc = &line.machines[j];
        self.robot_busy[robot] = 1;
        self.robot_dest[robot] = j as u32;
        self.robot_free_at[robot] = self.time_s
            + dist
            + if finished { mc.unload_s } else { 0.0 }
            + if load.is_some() { mc.load_s } else { 0.0 };
        self.machines[j].assigned = 1;
        if dist == 0.0 && !finished {
            if let Some(l) = load {
                // The load starts now: the part leaves the buffer.
                if j > 0 {
                    self.buffer_free[j - 1] += 1;
                }
                self.machines[j].product = l as i32;
                self.machines[j].finished = 0;
            }
        }
    }
}

/// Make `v` a copy of `src`, reusing its allocation.
fn set<T: Clone>(v: &mut Vec<T>, src: &[T]) {
    v.clear();
    v.extend_from_slice(src);
}
