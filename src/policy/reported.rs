//! The dispatching rules on a plant state a gateway reports, rather than on
//! the simulator: what `fms_policy_rule` answers with. A rule reads, besides
//! the [`PlantState`], when each machine last became ready and how many
//! parts of each type entered the line ([`RuleExtras`]); with those it gives
//! the answers it gives inside the simulator, since the epoch's assignments
//! are applied with [`PlantBuf::assign`] exactly as the simulator applies
//! them (`fms_sim_act`), and a part loaded at the first machine is counted
//! as released at once, as the simulator counts it.

use super::rules::{workcenter_pick, Rule, RuleInput};
use crate::env::{action_mask, infeasibility, Action, PlantBuf, PlantState};
use crate::error::{Error, Result};
use crate::line::Line;

/// What a rule needs beyond the plant state.
#[derive(Debug, Clone, Copy)]
pub struct RuleExtras<'a> {
    /// Per machine: when it last became ready (up, unassigned, empty or
    /// finished), seconds on the clock of `time_s`; 0 for a machine that
    /// has not been ready since the shift began.
    pub ready_since: &'a [f64],
    /// Per product type: parts that entered the line in this shift, the
    /// initial buffer contents included (never below `produced`).
    pub released: &'a [f64],
}

impl RuleExtras<'_> {
    /// Check lengths and values against `line` and `state`.
    pub fn check(&self, line: &Line, state: &PlantState<'_>) -> Result<()> {
        let (m, l) = (line.n_machines(), line.n_products());
        if self.ready_since.len() != m {
            return Err(Error::arg(
                "state.machine_ready_s",
                format!("length {}, the line needs {m}", self.ready_since.len()),
            ));
        }
        if self.released.len() != l {
            return Err(Error::arg(
                "state.released",
                format!("length {}, the line needs {l}", self.released.len()),
            ));
        }
        for (j, &t) in self.ready_since.iter().enumerate() {
            if !t.is_finite() || t < 0.0 || t > state.time_s {
                return Err(Error::arg(
                    format!("state.machine_ready_s[{j}]"),
                    format!(
                        "must be finite, >= 0 and <= time_s ({}), got {t}",
                        state.time_s
                    ),
                ));
            }
        }
        for (k, &x) in self.released.iter().enumerate() {
            if !x.is_finite() || x < state.produced[k] {
                return Err(Error::arg(
                    format!("state.released[{k}]"),
                    format!(
                        "must be finite and >= produced[{k}] ({}), got {x}",
                        state.produced[k]
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The state an epoch is assigned on, owned and reused (no allocation after
/// the first epoch of a line).
#[derive(Debug, Clone, Default)]
pub struct ReportedEpoch {
    buf: PlantBuf,
    ready_since: Vec<f64>,
    released: Vec<f64>,
    awaiting: Vec<bool>,
    mask: Vec<bool>,
    acts: Vec<usize>,
}

/// A [`ReportedEpoch`] seen as a rule's input.
struct View<'a> {
    line: &'a Line,
    e: &'a ReportedEpoch,
}

impl RuleInput for View<'_> {
    fn line(&self) -> &Line {
        self.line
    }
    fn plant(&self) -> PlantState<'_> {
        self.e.buf.view()
    }
    fn ready_since(&self, j: usize) -> f64 {
        self.e.ready_since[j]
    }
    fn wip(&self, l: usize) -> f64 {
        self.e.released[l] - self.e.buf.produced[l]
    }
    fn awaits(&self, robot: usize) -> bool {
        self.e.awaiting[robot]
    }
}

impl ReportedEpoch {
    fn start(&mut self, line: &Line, state: &PlantState<'_>, extras: &RuleExtras<'_>) {
        self.buf.copy_from(state);
        self.ready_since.clear();
        self.ready_since.extend_from_slice(extras.ready_since);
        self.released.clear();
        self.released.extend_from_slice(extras.released);
        self.awaiting.clear();
        self.awaiting
            .extend(state.robot_busy.iter().map(|&b| b == 0));
        self.mask.resize(line.n_actions(), false);
    }

    /// Apply `robot`'s `action` as the simulator does; an infeasible one is
    /// an internal error (the rules never propose one).
    fn assign(&mut self, line: &Line, robot: usize, action: usize) -> Result<()> {
        let act = Action::decode(line, action)
            .ok_or_else(|| Error::Train(format!("rule action {action} out of range")))?;
        if let Some(reason) = infeasibility(line, &self.buf.view(), robot, act) {
            return Err(Error::Infeasible {
                robot,
                action,
                reason: format!("the rule proposed it: {reason}"),
            });
        }
        if let Action::Task {
            machine: 0,
            load: Some(l),
        } = act
        {
            self.released[l] += 1.0;
        }
        self.buf.assign(line, robot, act);
        self.awaiting[robot] = false;
        Ok(())
    }
}

/// The joint assignment `rule` makes on the reported `state`: `out[r]` gets
/// robot `r`'s action (wait for a busy robot, and for the idle robots the
/// rule leaves unassigned). Vehicle-initiated rules (and random) decide the
/// idle robots in robot order; workcenter-initiated ones pick machines
/// first, as in the simulator. Checks `state` and `extras` first; `out` is
/// written only on success.
pub fn decide_epoch(
    rule: &mut Rule,
    line: &Line,
    state: &PlantState<'_>,
    extras: &RuleExtras<'_>,
    scratch: &mut ReportedEpoch,
    out: &mut [usize],
) -> Result<()> {
    state.check(line)?;
    extras.check(line, state)?;
    let n = line.n_robots();
    if out.len() != n {
        return Err(Error::arg(
            "out",
            format!("length {}, the line has {n} robots", out.len()),
        ));
    }
    let wait = line.n_actions() - 1;
    scratch.start(line, state, extras);
    let mut acts = std::mem::take(&mut scratch.acts);
    acts.clear();
    acts.resize(n, wait);
    let r = epoch_into(rule, line, scratch, &mut acts);
    if r.is_ok() {
        out.copy_from_slice(&acts);
    }
    scratch.acts = acts;
    r
}

fn epoch_into(
    rule: &mut Rule,
    line: &Line,
    e: &mut ReportedEpoch,
    acts: &mut [usize],
) -> Result<()> {
    let n = line.n_robots();
    if !rule.kind().workcenter_initiated() {
        for (r, slot) in acts.iter_mut().enumerate().take(n) {
            if !e.awaiting[r] {
                continue;
            }
            let mut mask = std::mem::take(&mut e.mask);
            action_mask(line, &e.buf.view(), r, &mut mask);
            let a = rule.decide_vehicle(&View { line, e }, r, &mask);
            e.mask = mask;
            e.assign(line, r, a)?;
            *slot = a;
        }
        return Ok(());
    }
    loop {
        let Some(r0) = (0..n).find(|&r| e.awaiting[r]) else {
            return Ok(());
        };
        let mut mask = std::mem::take(&mut e.mask);
        action_mask(line, &e.buf.view(), r0, &mut mask);
        let pick = workcenter_pick(rule.kind(), &View { line, e }, &mask);
        e.mask = mask;
        let Some((r, a)) = pick else {
            return Ok(());
        };
        e.assign(line, r, a)?;
        acts[r] = a;
    }
}

/// `robot`'s action from `rule` on the reported `state`, the robots before
/// it (in robot order) taken to be accounted for in it: for a
/// vehicle-initiated rule (and random) its choice on `state`; for a
/// workcenter-initiated one its entry in the joint assignment of `state`,
/// or wait where that entry is feasible only after an assignment the rule
/// made before it (as [`crate::policy::decide_from_epoch`] in the
/// simulator). Wait for a busy robot. Checks `state` and `extras` first.
pub fn decide_robot(
    rule: &mut Rule,
    line: &Line,
    state: &PlantState<'_>,
    extras: &RuleExtras<'_>,
    scratch: &mut ReportedEpoch,
    robot: usize,
) -> Result<usize> {
    state.check(line)?;
    extras.check(line, state)?;
    let n = line.n_robots();
    if robot >= n {
        return Err(Error::arg(
            "robot",
            format!("{robot} is not a robot index below {n}"),
        ));
    }
    let wait = line.n_actions() - 1;
    if state.robot_busy[robot] == 1 {
        return Ok(wait);
    }
    scratch.start(line, state, extras);
    if rule.kind().workcenter_initiated() {
        let mut acts = std::mem::take(&mut scratch.acts);
        acts.clear();
        acts.resize(n, wait);
        let r = epoch_into(rule, line, scratch, &mut acts);
        let a = acts[robot];
        scratch.acts = acts;
        r?;
        let feasible = Action::decode(line, a)
            .is_some_and(|act| infeasibility(line, state, robot, act).is_none());
        return Ok(if feasible { a } else { wait });
    }
    let mut mask = std::mem::take(&mut scratch.mask);
    action_mask(line, state, robot, &mut mask);
    let a = rule.decide_vehicle(&View { line, e: scratch }, robot, &mask);
    scratch.mask = mask;
    Ok(a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::rules::RuleKind;
    use crate::policy::{Epoch, Policy};
    use crate::sim::Sim;
    use std::sync::Arc;

    /// Every rule gives the same joint assignment on the reported plant
    /// state (whose rule input reads every machine's mask rows) as inside
    /// the simulator (which reads only the machines it knows have a task),
    /// at every epoch of whole shifts on lines with one to six robots.
    #[test]
    fn every_rule_assigns_the_same_on_a_reported_state_as_in_the_simulator() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/lines");
        for file in [
            "paper-case-study.yaml",
            "ten-machines-six-robots.yaml",
            "random/line-002.yaml",
            "coordination/line-001.yaml",
        ] {
            let line = Arc::new(crate::config::load_line(dir.join(file)).unwrap());
            for kind in RuleKind::ALL {
                let (mut in_sim, mut reported) = (Rule::new(kind), Rule::new(kind));
                in_sim.reset(9);
                reported.reset(9);
                let mut sim = Sim::new(line.clone(), 9);
                let (mut mask, mut scratch) = (Vec::new(), ReportedEpoch::default());
                let mut acts = vec![0; line.n_robots()];
                let mut epochs = 0;
                while !sim.done() {
                    let ready: Vec<f64> =
                        (0..line.n_machines()).map(|j| sim.ready_since(j)).collect();
                    let released: Vec<f64> = (0..line.n_products())
                        .map(|l| sim.wip(l) + sim.plant_state().produced[l])
                        .collect();
                    let extras = RuleExtras {
                        ready_since: &ready,
                        released: &released,
                    };
                    decide_epoch(
                        &mut reported,
                        &line,
                        &sim.plant_state(),
                        &extras,
                        &mut scratch,
                        &mut acts,
                    )
                    .unwrap();
                    in_sim
                        .decide_epoch(&mut Epoch::strict(&mut sim, &mut mask))
                        .unwrap();
                    let joint: Vec<usize> =
                        sim.epoch_actions().iter().map(|&a| a as usize).collect();
                    assert_eq!(acts, joint, "{file}, {}, epoch {epochs}", kind.name());
                    sim.advance();
                    epochs += 1;
                }
                assert!(epochs > 100, "{file}: {epochs} epochs");
            }
        }
    }
}
