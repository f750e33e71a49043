//! Observation layouts (spec section 5), the global state of the critics and
//! the demand input of the modified critic. Every function writes into a
//! caller-owned slice and allocates nothing.

use super::plant::PlantState;
use crate::line::Line;
use crate::props;

/// Which observation a robot's actor sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObsLayout {
    /// Eq. 2: `[g (M), P (M x L one-hot)]`.
    Paper,
    /// The paper's plus machine flags, buffers, backlog, own position,
    /// opportunity windows and time of shift, all scaled to about [-1, 1].
    Extended,
    /// The extended layout plus what coordination needs: per machine, the
    /// robot's own distance to it, how much nearer the nearest other idle
    /// robot stands, and how much sooner any other robot could be there
    /// (a busy one once its task ends, from its task's machine); and the
    /// share of the other robots that are idle.
    Team,
}

impl ObsLayout {
    /// The layout's name as written in policy files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ObsLayout::Paper => "paper",
            ObsLayout::Extended => "extended",
            ObsLayout::Team => "team",
        }
    }
    /// Parse a layout name.
    pub fn from_name(s: &str) -> Option<ObsLayout> {
        match s {
            "paper" => Some(ObsLayout::Paper),
            "extended" => Some(ObsLayout::Extended),
            "team" => Some(ObsLayout::Team),
            _ => None,
        }
    }
    /// Length of one robot's observation on `line`.
    pub fn len(self, line: &Line) -> usize {
        let (m, l) = (line.n_machines(), line.n_products());
        match self {
            ObsLayout::Paper => m + m * l,
            ObsLayout::Extended => 8 * m + 2 * m * l + 1,
            ObsLayout::Team => 11 * m + 2 * m * l + 2,
        }
    }
}

impl ObsLayout {
    /// The indices of a robot's observation that depend on which robot
    /// observes (its position and, in the team layout, the team features);
    /// every other feature is the same for every robot observing one plant
    /// state. Ascending.
    pub fn robot_features(self, line: &Line) -> Vec<usize> {
        let (m, l) = (line.n_machines(), line.n_products());
        // Extended: [g, P (m + ml), flags (5m), buffers ((m-1) l),
        // backlog (l), position (m), windows (m), time (1)].
        let position = 6 * m + 2 * m * l;
        match self {
            ObsLayout::Paper => Vec::new(),
            ObsLayout::Extended => (position..position + m).collect(),
            ObsLayout::Team => (position..position + m)
                .chain(8 * m + 2 * m * l + 1..self.len(line))
                .collect(),
        }
    }
}

/// Length of the global state of Eq. 4: `[b ((M-1) x L), theta (M), g (M), P (M x L)]`.
pub fn state_len(line: &Line) -> usize {
    let (m, l) = (line.n_machines(), line.n_products());
    (m - 1) * l + 2 * m + m * l
}

/// Length of the demand input of the modified critic (one backlog per type).
pub fn demand_len(line: &Line) -> usize {
    line.n_products()
}

/// Scale of the backlog features: one hour of the type's expected demand.
#[inline]
fn backlog_scale(line: &Line, l: usize) -> f64 {
    line.demand.expected(l, 3600.0).max(1.0)
}

/// Backlog `D_l - Y_l` scaled by an hour of expected demand, clipped to [-3, 3].
#[inline]
pub fn scaled_backlog(line: &Line, state: &PlantState<'_>, l: usize) -> f32 {
    (((state.demand[l] - state.produced[l]) / backlog_scale(line, l)).clamp(-3.0, 3.0)) as f32
}

fn write_g_p(line: &Line, state: &PlantState<'_>, out: &mut [f32]) -> usize {
    let (m, l) = (line.n_machines(), line.n_products());
    for (o, ms) in out[..m].iter_mut().zip(state.machines) {
        *o = ms.assigned as f32;
    }
    let p = &mut out[m..m + m * l];
    p.fill(0.0);
    for j in 0..m {
        let k = state.machines[j].product;
        if k >= 0 {
            p[j * l + k as usize] = 1.0;
        }
    }
    m + m * l
}

/// Write robot `robot`'s observation in `layout` into `out`
/// (`out.len() == layout.len(line)`).
pub fn observe(
    line: &Line,
    state: &PlantState<'_>,
    robot: usize,
    layout: ObsLayout,
    out: &mut [f32],
) {
    debug_assert_eq!(out.len(), layout.len(line));
    let mut k = write_g_p(line, state, out);
    if layout == ObsLayout::Paper {
        return;
    }
    let (m, l) = (line.n_machines(), line.n_products());
    for j in 0..m {
        out[k + j] = state.machines[j].up as f32;
        out[k + m + j] = state.ready(j) as u8 as f32;
        out[k + 2 * m + j] = state.machines[j].finished as f32;
        out[k + 3 * m + j] = state.blocked(line, j) as u8 as f32;
        out[k + 4 * m + j] = state.starved(line, j) as u8 as f32;
    }
    k += 5 * m;
    for b in 0..line.n_buffers() {
        let cap = line.buffers[b].capacity as f32;
        for t in 0..l {
            out[k + b * l + t] = state.buffer_parts[b * l + t] as f32 / cap;
        }
    }
    k += (m - 1) * l;
    for t in 0..l {
        out[k + t] = scaled_backlog(line, state, t);
    }
    k += l;
    out[k..k + m].fill(0.0);
    out[k + state.robot_machine[robot] as usize] = 1.0;
    k += m;
    // Opportunity windows, in units of (CT_sc x all buffer slots): [0, 1].
    let mut ow = [0.0f64; crate::line::MAX_MACHINES];
    let ow = &mut ow[..m];
    props::opportunity_windows(line, state, ow);
    let total_cap: f64 = line
        .buffers
        .iter()
        .map(|b| b.capacity as f64)
        .sum::<f64>()
        .max(1.0);
    let unit = line.ct_sc() * total_cap;
    for j in 0..m {
        out[k + j] = (ow[j] / unit) as f32;
    }
    k += m;
    out[k] = (state.time_s / line.horizon_s).min(1.0) as f32;
    k += 1;
    if layout == ObsLayout::Team {
        k += write_team(line, state, robot, &mut out[k..]);
    }
    debug_assert_eq!(k, out.len());
}

/// The team features of [`ObsLayout::Team`] for `robot`; returns their count
/// (`3 M + 1`).
fn write_team(line: &Line, state: &PlantState<'_>, robot: usize, out: &mut [f32]) -> usize {
    let m = line.n_machines();
    let n = state.robot_machine.len();
    let span = (m.max(2) - 1) as f64;
    let unit_s = line.ct_sc().max(1.0);
    let me = state.robot_machine[robot] as i64;
    let mut idle_others = 0usize;
    for r in 0..n {
        idle_others += (r != robot && state.robot_busy[r] == 0) as usize;
    }
    for j in 0..m {
        let own = (me - j as i64).unsigned_abs() as f64;
        // Nearest other idle robot, and the earliest any other robot could
        // stand at j.
        let mut other_idle = f64::INFINITY;
        let mut other_arrival = f64::INFINITY;
        for r in 0..n {
            if r == robot {
                continue;
            }
            let from = state.robot_destination(r) as i64;
            let d = (from - j as i64).unsigned_abs() as f64;
            if state.robot_busy[r] == 0 {
                other_idle = other_idle.min(d);
            }
            other_arrival = other_arrival.min(state.robot_free_in(r) + d * line.travel_s);
        }
        out[j] = (own / span) as f32;
        out[m + j] = ((other_idle - own) / span).clamp(-1.0, 1.0) as f32;
        out[2 * m + j] = ((other_arrival - own * line.travel_s) / unit_s).clamp(-1.0, 1.0) as f32;
    }
    out[3 * m] = if n > 1 {
        idle_others as f32 / (n - 1) as f32
    } else {
        0.0
    };
    3 * m + 1
}

/// Write the global state of Eq. 4 into `out` (`state_len(line)`).
pub fn global_state(line: &Line, state: &PlantState<'_>, out: &mut [f32]) {
    let (m, l) = (line.n_machines(), line.n_products());
    let nb = line.n_buffers();
    for b in 0..nb {
        let cap = line.buffers[b].capacity as f32;
        for t in 0..l {
            out[b * l + t] = state.buffer_parts[b * l + t] as f32 / cap;
        }
    }
    let k = nb * l;
    for j in 0..m {
        out[k + j] = state.machines[j].up as f32;
    }
    write_g_p(line, state, &mut out[k + m..]);
}

/// Write the demand input of the modified critic: scaled backlog per type.
pub fn demand_input(line: &Line, state: &PlantState<'_>, out: &mut [f32]) {
    for (t, o) in out.iter_mut().enumerate().take(line.n_products()) {
        *o = scaled_backlog(line, state, t);
    }
}

/// Reward of Eq. 6 for an interval whose PPL grew by `d_ppl`, with demand and
/// production at the interval's end.
pub fn reward(line: &Line, d_ppl: f64, demand: &[f64], produced: &[f64]) -> f64 {
    let w = &line.reward;
    let mut r = -w.ppl * d_ppl;
    // Per type in index order, as written: the same sums to the bit.
    let types = demand.iter().zip(produced).take(line.n_products());
    for ((d, y), (delay, surfeit)) in types.zip(w.delay.iter().zip(&w.surfeit)) {
        let gap = d - y;
        r -= delay * gap.max(0.0);
        r += surfeit * (-gap).max(0.0);
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config;
    use crate::policy::rules::{Rule, RuleKind};
    use crate::policy::{Epoch, Policy};
    use crate::sim::Sim;
    use std::sync::Arc;

    /// At one plant state the robots' observations differ only at
    /// `robot_features`, and they do differ there.
    #[test]
    fn only_the_robot_features_depend_on_the_robot() {
        for file in ["paper-case-study.yaml", "ten-machines-six-robots.yaml"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("examples/lines")
                .join(file);
            let line = Arc::new(config::load_line(&path).unwrap());
            for layout in [ObsLayout::Paper, ObsLayout::Extended, ObsLayout::Team] {
                let own = layout.robot_features(&line);
                assert!(own.windows(2).all(|w| w[0] < w[1]));
                assert!(own.iter().all(|&i| i < layout.len(&line)));
                let mut sim = Sim::new(line.clone(), 3);
                let mut rule = Rule::new(RuleKind::NearestRobot);
                rule.reset(3);
                sim.reset(3);
                let mut mask = vec![false; line.n_actions()];
                let n = layout.len(&line);
                let mut o = vec![vec![0.0f32; n]; line.n_robots()];
                let mut differ = vec![false; n];
                let mut epochs = 0;
                while !sim.done() && epochs < 300 {
                    let st = sim.plant_state();
                    for (k, ok) in o.iter_mut().enumerate() {
                        observe(&line, &st, k, layout, ok);
                    }
                    for i in 0..n {
                        let same = o.iter().all(|ok| ok[i] == o[0][i]);
                        assert!(
                            same || own.contains(&i),
                            "{file}, {}: feature {i} differs between robots",
                            layout.name()
                        );
                        differ[i] |= !same;
                    }
                    rule.decide_epoch(&mut Epoch::strict(&mut sim, &mut mask))
                        .unwrap();
                    sim.advance();
                    epochs += 1;
                }
                if layout != ObsLayout::Paper {
                    assert!(
                        own.iter().any(|&i| differ[i]),
                        "{file}, {}: the robot features never differ",
                        layout.name()
                    );
                }
            }
        }
    }
}
