//! Dispatching rules, the baselines every learned policy is compared with.
//!
//! All but `random` share one scheme: among the machines with a feasible task
//! for this robot, take the first in the rule's order; on it, load the type
//! the backlog asks for most (at the first machine the largest
//! `D_l - Y_l - WIP_l`, elsewhere the largest `D_l - Y_l`, ties to the lower
//! index), and unload only when nothing can be loaded. Robots act in index
//! order on the state the robots before them left, so each takes the first
//! task no robot before it took in this epoch.

use super::Policy;
use crate::line::Dest;
use crate::props;
use crate::sim::rng::{Stream, POLICY_STREAM};
use crate::sim::Sim;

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
}

impl RuleKind {
    /// Every rule, in the order reports list them.
    pub const ALL: [RuleKind; 5] = [
        RuleKind::Random,
        RuleKind::FcfsBacklog,
        RuleKind::Nearest,
        RuleKind::OwPriority,
        RuleKind::MinOutgoingSpace,
    ];
    /// The rule's command-line name.
    pub fn name(self) -> &'static str {
        match self {
            RuleKind::Random => "random",
            RuleKind::FcfsBacklog => "fcfs-backlog",
            RuleKind::Nearest => "nearest",
            RuleKind::OwPriority => "ow-priority",
            RuleKind::MinOutgoingSpace => "min-outgoing-space",
        }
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
}

impl Rule {
    pub fn new(kind: RuleKind) -> Rule {
        Rule {
            kind,
            rng: Stream::new(0, POLICY_STREAM),
            ow: Vec::new(),
        }
    }
    pub fn kind(&self) -> RuleKind {
        self.kind
    }
}

/// Best task on machine `j` under the backlog rule, if any is feasible.
fn best_on_machine(sim: &Sim, j: usize, mask: &[bool]) -> Option<usize> {
    let line = sim.line();
    let n_l = line.n_products();
    let base = j * (n_l + 1);
    let ps = sim.plant_state();
    let mut best: Option<(f64, usize)> = None;
    for l in 0..n_l {
        if !mask[base + l] {
            continue;
        }
        let mut key = ps.demand[l] - ps.produced[l];
        if j == 0 {
            key -= sim.wip(l);
        }
        if best.is_none_or(|(k, _)| key > k) {
            best = Some((key, base + l));
        }
    }
    best.map(|(_, a)| a)
        .or(mask[base + n_l].then_some(base + n_l))
}

impl Policy for Rule {
    fn name(&self) -> String {
        self.kind.name().to_string()
    }

    fn reset(&mut self, seed: u64) {
        self.rng = Stream::new(seed, POLICY_STREAM);
    }

    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
        let line = &**sim.line();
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
        let lp1 = line.n_products() + 1;
        if self.kind == RuleKind::OwPriority {
            self.ow.resize(line.n_machines(), 0.0);
            props::opportunity_windows(line, &sim.plant_state(), &mut self.ow);
        }
        let ps = sim.plant_state();
        let pos = ps.robot_machine[robot] as f64;
        let mut best: Option<((f64, f64, f64), usize)> = None;
        for j in 0..line.n_machines() {
            if !mask[j * lp1..(j + 1) * lp1].iter().any(|&ok| ok) {
                continue;
            }
            let ready = sim.ready_since(j);
            let key = match self.kind {
                RuleKind::FcfsBacklog => (ready, 0.0, 0.0),
                RuleKind::Nearest => ((pos - j as f64).abs(), ready, 0.0),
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
                RuleKind::Random => unreachable!(),
            };
            // Strictly smaller keys win, so ties go to the lower index.
            if best.is_none_or(|(k, _)| key < k) {
                best = Some((key, j));
            }
        }
        best.and_then(|(_, j)| best_on_machine(sim, j, mask))
            .unwrap_or(wait)
    }
}
