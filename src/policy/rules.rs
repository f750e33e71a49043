//! Dispatching rules, the baselines every learned policy is compared with.
//!
//! *Vehicle-initiated* rules (all but `random` share one scheme): among the
//! machines with a feasible task for this robot, take the first in the
//! rule's order; on it, load the type the backlog asks for most (at the
//! first machine the largest `D_l - Y_l - WIP_l`, elsewhere the largest
//! `D_l - Y_l`, ties to the lower index), and unload only when nothing can
//! be loaded. Robots act in index order on the state the robots before them
//! left, so each takes the first task no robot before it took in this epoch.
//!
//! *Workcenter-initiated* rules pick the machine first and then the robot
//! to send, repeatedly, on the state the epoch's earlier assignments left,
//! until no pending robot or no feasible task is left (the rest wait):
//! `nearest-robot` takes the machines in fcfs-backlog's order and sends the
//! nearest unassigned pending robot; `bottleneck-nearest-robot` does the
//! same with the bottleneck ahead of the other machines; `shortest-task`
//! takes the (machine, robot) pair whose travel plus service time is the
//! shortest. The task on the machine is chosen as above.

use super::{decide_from_epoch, decide_in_robot_order, Epoch, Policy};
use crate::env::{Action, PlantState};
use crate::error::Result;
use crate::line::{Dest, Line};
use crate::props;
use crate::sim::rng::{Stream, POLICY_STREAM};
use crate::sim::Sim;

/// What a rule reads besides a robot's mask: the plant state, when each
/// machine last became ready, the parts of each type in the line, and which
/// robots still wait for a decision in this epoch. The simulator provides
/// it, and so does a plant state a gateway reports
/// ([`crate::policy::reported`]), so both get one rule's answers.
pub trait RuleInput {
    /// The line.
    fn line(&self) -> &Line;
    /// The plant state, with the epoch's assignments so far applied.
    fn plant(&self) -> PlantState<'_>;
    /// When machine `j` last became ready (spec 2), seconds.
    fn ready_since(&self, j: usize) -> f64;
    /// Parts of type `l` in the line: released (initial parts included),
    /// not yet finished.
    fn wip(&self, l: usize) -> f64;
    /// Whether `robot` is idle at this epoch and has not been assigned yet.
    fn awaits(&self, robot: usize) -> bool;
    /// Bit `j` set for every machine that may have a feasible task (a
    /// superset: the rules read the mask for those and skip the others),
    /// and no bit at or above the number of machines. Every machine unless
    /// the input knows better.
    fn task_machines(&self) -> u64 {
        crate::sim::bits_below(self.line().n_machines())
    }
}

impl RuleInput for Sim {
    fn line(&self) -> &Line {
        Sim::line(self)
    }
    fn plant(&self) -> PlantState<'_> {
        self.plant_state()
    }
    fn ready_since(&self, j: usize) -> f64 {
        Sim::ready_since(self, j)
    }
    fn wip(&self, l: usize) -> f64 {
        Sim::wip(self, l)
    }
    fn awaits(&self, robot: usize) -> bool {
        Sim::awaits(self, robot)
    }
    fn task_machines(&self) -> u64 {
        Sim::task_machines(self)
    }
}

/// The rules fmsched knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RuleKind {
    /// Uniform over the feasible non-wait actions.
    Random,
    /// Ready machines in the order they became ready.
    FcfsBacklog,
    /// The feasible task nearest to the robot (ties: ready order).
    Nearest,
    /// The bottleneck first, then the smallest opportunity window, then ready order.
    OwPriority,
    /// The machine whose finished part's destination buffer has the least
    /// free space first (clears the way before the line blocks), then ready
    /// order.
    MinOutgoingSpace,
    /// Workcenter-initiated: the machine ready longest (fcfs-backlog's
    /// order) calls the nearest pending robot (ties: the lower index).
    NearestRobot,
    /// As `NearestRobot`, with the bottleneck machine ahead of the others.
    BottleneckNearestRobot,
    /// Workcenter-initiated: the (machine, pending robot) pair with the
    /// shortest travel plus service (unload, load) time; ties: ready order,
    /// machine index, robot index.
    ShortestTask,
}

impl RuleKind {
    /// Every rule, in the order reports list them.
    pub const ALL: [RuleKind; 8] = [
        RuleKind::Random,
        RuleKind::FcfsBacklog,
        RuleKind::Nearest,
        RuleKind::OwPriority,
        RuleKind::MinOutgoingSpace,
        RuleKind::NearestRobot,
        RuleKind::BottleneckNearestRobot,
        RuleKind::ShortestTask,
    ];
    /// The rule's command-line name.
    pub fn name(self) -> &'static str {
        match self {
            RuleKind::Random => "random",
            RuleKind::FcfsBacklog => "fcfs-backlog",
            RuleKind::Nearest => "nearest",
            RuleKind::OwPriority => "ow-priority",
            RuleKind::MinOutgoingSpace => "min-outgoing-space",
            RuleKind::NearestRobot => "nearest-robot",
            RuleKind::BottleneckNearestRobot => "bottleneck-nearest-robot",
            RuleKind::ShortestTask => "shortest-task",
        }
    }
    /// Whether the rule picks machines first and then the robot to send.
    pub fn workcenter_initiated(self) -> bool {
        matches!(
            self,
            RuleKind::NearestRobot | RuleKind::BottleneckNearestRobot | RuleKind::ShortestTask
        )
    }
    /// Parse a rule name.
    pub fn from_name(s: &str) -> Option<RuleKind> {
        RuleKind::ALL.into_iter().find(|k| k.name() == s)
    }
}

/// A dispatching rule, ready to decide.
#[derive(Debug, Clone)]
pub struct Rule {
    kind: RuleKind,
    rng: Stream,
    ow: Vec<f64>,
    /// A copy of the simulator for the per-robot form of the
    /// workcenter-initiated rules.
    scratch: Option<Box<(Sim, Vec<bool>)>>,
}

impl Rule {
    pub fn new(kind: RuleKind) -> Rule {
        Rule {
            kind,
            rng: Stream::new(0, POLICY_STREAM),
            ow: Vec::new(),
            scratch: None,
        }
    }
    pub fn kind(&self) -> RuleKind {
        self.kind
    }
}

/// Whether any flag of `mask` is set. An OR over all of them rather than a
/// search that stops at the first: a machine's few actions are read with
/// no branch per flag (the early exit mispredicted in the planner's
/// look-ahead, where the rules run most).
#[inline]
fn any_allowed(mask: &[bool]) -> bool {
    mask.iter().fold(false, |any, &ok| any | ok)
}

/// The machines a rule reads the mask rows of, as bits in ascending order:
/// the input's [`RuleInput::task_machines`] (among the line's machines).
#[inline]
fn candidate_machines<S: RuleInput + ?Sized>(sim: &S) -> u64 {
    let bits = sim.task_machines();
    debug_assert_eq!(bits & !crate::sim::bits_below(sim.line().n_machines()), 0);
    bits
}

/// Best task on machine `j` under the backlog rule, if any is feasible.
fn best_on_machine<S: RuleInput + ?Sized>(sim: &S, j: usize, mask: &[bool]) -> Option<usize> {
    let line = sim.line();
    let n_l = line.n_products();
    let base = j * (n_l + 1);
    let ps = sim.plant();
    // The row and the per-type arrays as slices of `n_l`: one bounds check
    // each, not one per type.
    let row = &mask[base..base + n_l + 1];
    let (demand, produced) = (&ps.demand[..n_l], &ps.produced[..n_l]);
    let mut best: Option<(f64, usize)> = None;
    for l in 0..n_l {
        if !row[l] {
            continue;
        }
        let mut key = demand[l] - produced[l];
        if j == 0 {
            key -= sim.wip(l);
        }
        if best.is_none_or(|(k, _)| key > k) {
            best = Some((key, base + l));
        }
    }
    best.map(|(_, a)| a).or(row[n_l].then_some(base + n_l))
}

/// [`best_on_machine`] for a machine with a task on the simulator, as an
/// [`Action`]: its row of the mask of a robot that awaits read off the
/// state ([`Sim::task_row`]) instead of a mask.
fn best_task_on(sim: &Sim, j: usize) -> Option<Action> {
    debug_assert_eq!(sim.task_machines() >> j & 1, 1);
    let (routes, parts, unload) = sim.task_row(j);
    let n_l = routes.len();
    // `best_on_machine`'s loop on the simulator's own arrays (the same keys
    // in the same order: `wip(l)` is `released[l] - produced[l]`), each a
    // slice of `L`: one bounds check each, not one per type.
    let (demand, produced, released) = sim.type_counts();
    let (demand, produced, released) = (&demand[..n_l], &produced[..n_l], &released[..n_l]);
    let mut best: Option<(f64, usize)> = None;
    for l in 0..n_l {
        if !(routes[l] && (j == 0 || parts[l] > 0)) {
            continue;
        }
        let mut key = demand[l] - produced[l];
        if j == 0 {
            key -= released[l] - produced[l];
        }
        if best.is_none_or(|(k, _)| key > k) {
            best = Some((key, l));
        }
    }
    match best {
        Some((_, l)) => Some(Action::Task {
            machine: j,
            load: Some(l),
        }),
        None => unload.then_some(Action::Task {
            machine: j,
            load: None,
        }),
    }
}

/// The next assignment of a workcenter-initiated rule on the state `sim`
/// is in, given `mask`, the mask any unassigned pending robot has (for an
/// idle robot the mask does not depend on the robot): (robot, action).
pub(crate) fn workcenter_pick<S: RuleInput + ?Sized>(
    kind: RuleKind,
    sim: &S,
    mask: &[bool],
) -> Option<(usize, usize)> {
    let line = sim.line();
    let ps = sim.plant();
    let lp1 = line.n_products() + 1;
    // The unassigned pending robots, in robot order (the simulator's
    // pending list is in robot order and holds every idle robot).
    let robots = || (0..line.n_robots()).filter(|&r| sim.awaits(r));
    let dist = |r: usize, j: usize| (ps.robot_machine[r] as i64 - j as i64).unsigned_abs();
    // (key, robot, action), or (key, machine, _) for the nearest-robot
    // rules; machines and robots are visited in index order and strictly
    // smaller keys win, so ties go to the lower machine, then the lower
    // robot. A machine with any flag set has a best task
    // (`best_on_machine` is `Some`).
    let mut best: Option<((f64, f64, f64), usize, usize)> = None;
    let mut tasks = candidate_machines(sim);
    while tasks != 0 {
        let j = tasks.trailing_zeros() as usize;
        tasks &= tasks - 1;
        if !any_allowed(&mask[j * lp1..(j + 1) * lp1]) {
            continue;
        }
        let ready = sim.ready_since(j);
        match kind {
            RuleKind::NearestRobot | RuleKind::BottleneckNearestRobot => {
                let first = if kind == RuleKind::BottleneckNearestRobot {
                    (j != line.bottleneck) as u8 as f64
                } else {
                    0.0
                };
                let key = (first, ready, 0.0);
                // The task and the robot are chosen once the machine is
                // (below): the key depends on neither.
                if best.is_none_or(|(k, ..)| key < k) {
                    best = Some((key, j, 0));
                }
            }
            RuleKind::ShortestTask => {
                let Some(a) = best_on_machine(sim, j, mask) else {
                    continue;
                };
                let mc = &line.machines[j];
                let service = if ps.machines[j].finished == 1 {
                    mc.unload_s
                } else {
                    0.0
                } + if a % lp1 < line.n_products() {
                    mc.load_s
                } else {
                    0.0
                };
                for r in robots() {
                    let key = (dist(r, j) as f64 * line.travel_s + service, ready, 0.0);
                    if best.is_none_or(|(k, ..)| key < k) {
                        best = Some((key, r, a));
                    }
                }
            }
            _ => unreachable!("not a workcenter-initiated rule"),
        }
    }
    match kind {
        // `best` holds the machine: send the nearest unassigned pending
        // robot, ties to the lower index.
        RuleKind::NearestRobot | RuleKind::BottleneckNearestRobot => best.and_then(|(_, j, _)| {
            let a = best_on_machine(sim, j, mask)?;
            robots().min_by_key(|&r| (dist(r, j), r)).map(|r| (r, a))
        }),
        _ => best.map(|(_, r, a)| (r, a)),
    }
}

impl Policy for Rule {
    fn name(&self) -> String {
        self.kind.name().to_string()
    }

    fn reset(&mut self, seed: u64) {
        self.rng = Stream::new(seed, POLICY_STREAM);
    }

    fn decide_epoch(&mut self, epoch: &mut Epoch<'_>) -> Result<()> {
        if self.kind == RuleKind::Random {
            return decide_in_robot_order(self, epoch);
        }
        if !self.kind.workcenter_initiated() {
            return self.vehicle_epoch(epoch);
        }
        if self.kind != RuleKind::ShortestTask {
            return nearest_robot_epoch(self.kind, epoch);
        }
        loop {
            // No machine with a task: the pick would find none (the
            // robots left wait, as they do when it finds none).
            if epoch.sim().task_machines() == 0 {
                return Ok(());
            }
            let Some(r0) = (0..epoch.sim().pending().len())
                .map(|k| epoch.sim().pending()[k] as usize)
                .find(|&r| epoch.awaits(r))
            else {
                return Ok(());
            };
            let (sim, mask) = epoch.view(r0);
            let Some((r, a)) = workcenter_pick(self.kind, sim, mask) else {
                return Ok(());
            };
            epoch.assign(r, a)?;
        }
    }

    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
        if self.kind.workcenter_initiated() {
            let mut scratch = self.scratch.take();
            let a = decide_from_epoch(self, &mut scratch, sim, robot, mask);
            self.scratch = scratch;
            return a;
        }
        self.decide_vehicle(sim, robot, mask)
    }
}

/// The epoch of a nearest-robot rule on the simulator: what
/// [`workcenter_pick`] assigns, one assignment after another, without
/// building a mask: every machine with a task has a flag set in its row
/// (`Sim::task_flag`), so the machine is the first by the rule's key among
/// [`RuleInput::task_machines`], and only its row's flags are read, off the
/// state.
fn nearest_robot_epoch(kind: RuleKind, epoch: &mut Epoch<'_>) -> Result<()> {
    let bottleneck_first = kind == RuleKind::BottleneckNearestRobot;
    loop {
        let sim = epoch.sim();
        let line = sim.line();
        let mut tasks = sim.task_machines();
        let mut best: Option<((f64, f64), usize)> = None;
        while tasks != 0 {
            let j = tasks.trailing_zeros() as usize;
            tasks &= tasks - 1;
            let first = if bottleneck_first {
                (j != line.bottleneck) as u8 as f64
            } else {
                0.0
            };
            let key = (first, sim.ready_since(j));
            // Strictly smaller keys win: ties to the lower machine.
            if best.is_none_or(|(k, _)| key < k) {
                best = Some((key, j));
            }
        }
        // No machine with a task, or no robot left: the rest wait.
        let Some((_, j)) = best else {
            return Ok(());
        };
        if sim.waiting_robots() == 0 {
            return Ok(());
        }
        let Some(a) = best_task_on(sim, j) else {
            debug_assert!(false, "a machine with a task has a flag set");
            return Ok(());
        };
        // The nearest robot that awaits, ties to the lower index.
        let at = sim.plant_state().robot_machine;
        let mut waiting = sim.waiting_robots();
        let mut nearest: Option<(u64, usize)> = None;
        while waiting != 0 {
            let r = waiting.trailing_zeros() as usize;
            waiting &= waiting - 1;
            let d = (at[r] as i64 - j as i64).unsigned_abs();
            if nearest.is_none_or(|(dn, _)| d < dn) {
                nearest = Some((d, r));
            }
        }
        let Some((_, r)) = nearest else {
            return Ok(());
        };
        // Read off the state as feasible (`best_task_on`), for a robot that
        // awaits.
        epoch.assign_feasible(r, a);
    }
}

impl Rule {
    /// The epoch of a vehicle-initiated rule (not random) on the simulator:
    /// what [`decide_in_robot_order`] assigns, each pending robot in robot
    /// order on the state the robots before it left, without building the
    /// whole mask for each. The machine is chosen among the task machines
    /// (each has a flag set in its row) and only its row's flags are read,
    /// off the state (`Sim::task_flag`).
    fn vehicle_epoch(&mut self, epoch: &mut Epoch<'_>) -> Result<()> {
        for k in 0..epoch.sim().pending().len() {
            let r = epoch.sim().pending()[k] as usize;
            if !epoch.awaits(r) {
                // Assigned before this call: its mask holds only the wait.
                let (sim, mask) = epoch.view(r);
                let a = self.decide_vehicle(sim, r, mask);
                epoch.assign(r, a)?;
                continue;
            }
            let a = match self.vehicle_machine(epoch.sim(), r, None) {
                Some(j) => best_task_on(epoch.sim(), j).unwrap_or_else(|| {
                    debug_assert!(false, "a machine with a task has a flag set");
                    Action::Wait
                }),
                None => Action::Wait,
            };
            // Read off the state as feasible (`best_task_on`; the wait
            // always is), for a robot that awaits.
            epoch.assign_feasible(r, a);
        }
        Ok(())
    }

    /// A vehicle-initiated rule's (or random's) action for `robot` given
    /// its `mask` on `sim`, a simulator or a reported plant state.
    /// Workcenter-initiated rules decide through [`workcenter_pick`].
    pub(crate) fn decide_vehicle<S: RuleInput + ?Sized>(
        &mut self,
        sim: &S,
        robot: usize,
        mask: &[bool],
    ) -> usize {
        let line = sim.line();
        let wait = line.n_actions() - 1;
        if self.kind == RuleKind::Random {
            let n = mask[..wait].iter().filter(|&&ok| ok).count();
            if n == 0 {
                return wait;
            }
            let k = self.rng.below(n);
            return mask[..wait]
                .iter()
                .enumerate()
                .filter(|(_, &ok)| ok)
                .nth(k)
                .map_or(wait, |(i, _)| i);
        }
        self.vehicle_machine(sim, robot, Some(mask))
            .and_then(|j| best_on_machine(sim, j, mask))
            .unwrap_or(wait)
    }

    /// The machine a vehicle-initiated rule (not random) sends `robot` to:
    /// the first by the rule's key among the candidate machines whose row
    /// of `mask` has a flag set. With no mask, every candidate counts: the
    /// simulator's task machines, each of which has a flag set in its row
    /// (`Sim::task_flag`), so no row need be read.
    fn vehicle_machine<S: RuleInput + ?Sized>(
        &mut self,
        sim: &S,
        robot: usize,
        mask: Option<&[bool]>,
    ) -> Option<usize> {
        let line = sim.line();
        let lp1 = line.n_products() + 1;
        if self.kind == RuleKind::OwPriority {
            self.ow.resize(line.n_machines(), 0.0);
            props::opportunity_windows(line, &sim.plant(), &mut self.ow);
        }
        // The candidates whose row has a flag set.
        let candidates = || {
            let mut tasks = candidate_machines(sim);
            std::iter::from_fn(move || {
                while tasks != 0 {
                    let j = tasks.trailing_zeros() as usize;
                    tasks &= tasks - 1;
                    if mask.is_none_or(|m| any_allowed(&m[j * lp1..(j + 1) * lp1])) {
                        return Some(j);
                    }
                }
                None
            })
        };
        if self.kind == RuleKind::FcfsBacklog {
            // Its key is the ready time alone (the tuple below with two
            // zeros): the first least one, without the tuple's compares.
            let mut best: Option<(f64, usize)> = None;
            for j in candidates() {
                let ready = sim.ready_since(j);
                if best.is_none_or(|(k, _)| ready < k) {
                    best = Some((ready, j));
                }
            }
            return best.map(|(_, j)| j);
        }
        let ps = sim.plant();
        let mut best: Option<((f64, f64, f64), usize)> = None;
        for j in candidates() {
            let ready = sim.ready_since(j);
            let key = match self.kind {
                RuleKind::Nearest => {
                    let pos = ps.robot_machine[robot] as f64;
                    ((pos - j as f64).abs(), ready, 0.0)
                }
                RuleKind::OwPriority => ((j != line.bottleneck) as u8 as f64, self.ow[j], ready),
                RuleKind::MinOutgoingSpace => {
                    // The buffer the finished part on `j` goes to (its route
                    // may skip machines); an empty machine, or one whose part
                    // leaves the line, has no outgoing queue to protect.
                    let ms = &ps.machines[j];
                    let space = match (ms.finished == 1).then(|| line.dest(ms.product as usize, j))
                    {
                        Some(Dest::Buffer(b)) => ps.buffer_free[b] as f64,
                        _ => f64::INFINITY,
                    };
                    (space, ready, 0.0)
                }
                RuleKind::FcfsBacklog
                | RuleKind::Random
                | RuleKind::NearestRobot
                | RuleKind::BottleneckNearestRobot
                | RuleKind::ShortestTask => unreachable!(),
            };
            // Strictly smaller keys win, so ties go to the lower index.
            if best.is_none_or(|(k, _)| key < k) {
                best = Some((key, j));
            }
        }
        best.map(|(_, j)| j)
    }
}
