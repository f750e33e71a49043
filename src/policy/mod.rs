//! Policies: anything that assigns tasks to the robots at a decision epoch.
//! [`rules`] holds the dispatching rules; [`neural`] the trained actors'
//! plain-Rust forward pass (no candle); [`rollout`] a lookahead planner over
//! a rule, the learners' demonstrator.
//!
//! # The decision protocol
//!
//! At an epoch every idle robot with a feasible task is *pending*
//! ([`Sim::pending`]). A policy answers for all of them at once through
//! [`Policy::decide_epoch`]: it assigns pending robots one at a time, in any
//! order it likes, each assignment checked against the state the earlier
//! ones left (the reservations of spec 3 are made at once), and the robots
//! it leaves unassigned wait. The joint assignment is what
//! [`Sim::epoch_actions`] holds afterwards. Vehicle-initiated rules and the
//! trained actors assign in robot order, each robot seeing what the robots
//! before it were given; workcenter-initiated rules pick a machine first and
//! then the robot to send (`docs/model.md`).
//!
//! [`Policy::decide`] is the per-robot form: the action of one robot given the
//! state the robots before it (in robot order) left. For policies that assign
//! in robot order the two forms agree by construction; for the
//! workcenter-initiated rules `decide` is the robot's entry in the joint
//! assignment of the state it is given ([`decide_from_epoch`]), or a wait
//! where that entry is feasible only after an assignment the rule made
//! before it (the tests check both).

pub mod neural;
pub mod reported;
pub mod rollout;
pub mod rules;

use crate::env::Action;
use crate::error::Result;
use crate::sim::Sim;

/// A scheduling policy.
pub trait Policy {
    /// A short name for reports.
    fn name(&self) -> String;
    /// Called at the start of every episode with its seed.
    fn reset(&mut self, _seed: u64) {}
    /// The action for `robot` now, with the robots before it in robot order
    /// already assigned. `mask` is the simulator's mask for it.
    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize;
    /// Assign the epoch's pending robots through `epoch`. The default asks
    /// [`decide`](Policy::decide) for each pending robot in robot order
    /// ([`decide_in_robot_order`]).
    fn decide_epoch(&mut self, epoch: &mut Epoch<'_>) -> Result<()> {
        decide_in_robot_order(self, epoch)
    }
}

/// The vehicle-initiated joint decision: each pending robot in robot order
/// gets `policy.decide` on the state the robots before it left.
pub fn decide_in_robot_order<P: Policy + ?Sized>(
    policy: &mut P,
    epoch: &mut Epoch<'_>,
) -> Result<()> {
    for k in 0..epoch.sim().pending().len() {
        let r = epoch.sim().pending()[k] as usize;
        let (sim, mask) = epoch.view(r);
        let a = policy.decide(sim, r, mask);
        epoch.assign(r, a)?;
    }
    Ok(())
}

impl<P: Policy + ?Sized> Policy for Box<P> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn reset(&mut self, seed: u64) {
        (**self).reset(seed)
    }
    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
        (**self).decide(sim, robot, mask)
    }
    fn decide_epoch(&mut self, epoch: &mut Epoch<'_>) -> Result<()> {
        (**self).decide_epoch(epoch)
    }
}

/// One decision epoch of a simulator, as a policy sees it: the state, each
/// robot's mask, and assignments that take effect at once.
pub struct Epoch<'a> {
    sim: &'a mut Sim,
    mask: &'a mut Vec<bool>,
    strict: bool,
}

impl<'a> Epoch<'a> {
    /// The epoch `sim` stands at. Strict: an infeasible assignment is an
    /// error and changes nothing. `mask` is scratch space (sized by the
    /// first [`view`](Epoch::view): the rules that decide on the simulator
    /// never need it).
    pub fn strict(sim: &'a mut Sim, mask: &'a mut Vec<bool>) -> Epoch<'a> {
        Epoch {
            sim,
            mask,
            strict: true,
        }
    }
    /// As [`strict`](Epoch::strict), but an infeasible assignment becomes a
    /// wait (the training rule).
    pub fn lenient(sim: &'a mut Sim, mask: &'a mut Vec<bool>) -> Epoch<'a> {
        let mut e = Epoch::strict(sim, mask);
        e.strict = false;
        e
    }
    /// The simulator, with the assignments made so far applied.
    pub fn sim(&self) -> &Sim {
        self.sim
    }
    /// The simulator and `robot`'s mask on it (wait only when the robot is
    /// not pending or has been assigned).
    pub fn view(&mut self, robot: usize) -> (&Sim, &[bool]) {
        self.mask.resize(self.sim.line().n_actions(), false);
        self.sim.action_mask(robot, self.mask);
        (self.sim, self.mask)
    }
    /// Whether `robot` is pending and not yet assigned.
    pub fn awaits(&self, robot: usize) -> bool {
        self.sim.awaits(robot)
    }
    /// Assign `action` to `robot`, an action the caller read as feasible
    /// for a robot that awaits off the state ([`Sim::task_row`]: a task on
    /// a machine with a task whose flag is set, or the wait), so that it is
    /// not checked again; `robot` awaits. For the rules that decide on the
    /// simulator.
    pub(crate) fn assign_feasible(&mut self, robot: usize, action: Action) {
        debug_assert!(self.sim.awaiting_flag(action.encode(self.sim.line())));
        self.sim.act_feasible(robot, action);
    }

    /// Assign `action` to `robot`; returns the action applied (a wait in
    /// place of an infeasible action when lenient).
    pub fn assign(&mut self, robot: usize, action: usize) -> Result<usize> {
        // For a robot that awaits, the action's flag in its mask (the same
        // for every robot that awaits) is the check, read off the state
        // for this one action.
        let flag = self
            .sim
            .awaits(robot)
            .then(|| self.sim.awaiting_flag(action));
        if self.strict {
            // A feasible action is applied; anything else goes through the
            // simulator's check, which names what is wrong.
            if flag == Some(true) {
                Ok(self.sim.act_masked(robot, action, true))
            } else {
                self.sim.act(robot, action).map(|()| action)
            }
        } else if let Some(feasible) = flag {
            Ok(self.sim.act_masked(robot, action, feasible))
        } else {
            Ok(self.sim.act_or_wait(robot, action))
        }
    }
}

/// Run `policy`'s joint decision on a copy of `sim` held in `scratch` and
/// return the action it gives `robot`: the per-robot form of a policy that
/// decides jointly. When that action is not feasible in `sim` itself (it
/// relies on an assignment the policy made before it, such as a load that
/// starts at once and frees a buffer slot), the robot waits. `mask` is
/// `robot`'s mask in `sim`. `scratch` is reused (no allocation after the
/// first call).
pub fn decide_from_epoch<P: Policy + ?Sized>(
    policy: &mut P,
    scratch: &mut Option<Box<(Sim, Vec<bool>)>>,
    sim: &Sim,
    robot: usize,
    mask: &[bool],
) -> usize {
    let wait = sim.line().n_actions() - 1;
    let (copy, copy_mask) = match scratch {
        Some(b) => {
            b.0.copy_from(sim);
            &mut **b
        }
        None => &mut **scratch.insert(Box::new((sim.clone(), Vec::new()))),
    };
    let mut epoch = Epoch::lenient(copy, copy_mask);
    if policy.decide_epoch(&mut epoch).is_err() {
        return wait;
    }
    let a = copy.epoch_actions()[robot] as usize;
    if mask.get(a).copied().unwrap_or(false) {
        a
    } else {
        wait
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::rules::{Rule, RuleKind};
    use std::sync::Arc;

    /// A case-study simulator at an epoch where both robots are pending.
    fn two_pending() -> Sim {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/lines/paper-case-study.yaml"
        );
        let line = Arc::new(crate::config::load_line(std::path::Path::new(path)).unwrap());
        let mut sim = Sim::new(line, 5);
        let mut rule = Rule::new(RuleKind::FcfsBacklog);
        let mut mask = Vec::new();
        while sim.pending().len() < 2 {
            assert!(!sim.done(), "no epoch with two pending robots");
            rule.decide_epoch(&mut Epoch::strict(&mut sim, &mut mask))
                .unwrap();
            sim.advance();
        }
        sim
    }

    /// Assign `action` to `robot` in an epoch of a copy of `sim` (strict
    /// or lenient) after `look` has viewed it, with `mask` as the scratch
    /// mask, and check the result against the simulator's own check on
    /// another copy: the same action applied (or the same error) and the
    /// same epoch.
    fn assert_checked(
        sim: &Sim,
        strict: bool,
        mask: &mut Vec<bool>,
        look: impl FnOnce(&mut Epoch<'_>),
        (robot, action): (usize, usize),
        at: &str,
    ) {
        let mut viewed = sim.clone();
        let mut epoch = if strict {
            Epoch::strict(&mut viewed, mask)
        } else {
            Epoch::lenient(&mut viewed, mask)
        };
        look(&mut epoch);
        let got = epoch.assign(robot, action).map_err(|e| e.to_string());
        let mut checked = sim.clone();
        let want = if strict {
            checked.act(robot, action).map(|()| action)
        } else {
            Ok(checked.act_or_wait(robot, action))
        }
        .map_err(|e| e.to_string());
        assert_eq!(got, want, "{at}, robot {robot}, action {action}");
        assert_eq!(viewed.epoch_actions(), checked.epoch_actions(), "{at}");
        viewed.check_invariants().unwrap();
    }

    /// An assignment after a view takes the view's mask as the check; the
    /// result is the same as the simulator's own check, for every viewed
    /// robot, robot and action, strict (the same action applied, or the
    /// same error) or lenient.
    #[test]
    fn an_assignment_after_a_view_is_the_checked_one() {
        let sim = two_pending();
        let n_a = sim.line().n_actions();
        let mut mask = Vec::new();
        for strict in [true, false] {
            for viewed in 0..2 {
                for robot in 0..3 {
                    for a in 0..n_a + 1 {
                        let look = |e: &mut Epoch<'_>| {
                            e.view(viewed);
                        };
                        let at = format!("strict {strict}, view {viewed}");
                        assert_checked(&sim, strict, &mut mask, look, (robot, a), &at);
                    }
                }
            }
        }
    }

    /// The scratch mask is never taken as the check: with every flag of it
    /// set (stale), an assignment of any action, by any robot, strict or
    /// lenient, is what the simulator's check gives.
    #[test]
    fn a_stale_mask_vouches_for_nothing() {
        let sim = two_pending();
        let n_a = sim.line().n_actions();
        for strict in [true, false] {
            for robot in 0..3 {
                for a in 0..n_a + 1 {
                    let mut mask = vec![true; n_a];
                    let at = format!("strict {strict}, stale mask");
                    assert_checked(&sim, strict, &mut mask, |_| {}, (robot, a), &at);
                }
            }
        }
    }

    /// Without a view, an assignment is what the simulator's check gives, a
    /// wait included: a robot that awaits may wait without a mask, and one
    /// that has acted, is not pending or is out of range is still refused
    /// (strict) or waits. From the epoch's start, and after one robot has
    /// waited or taken a task.
    #[test]
    fn an_assignment_without_a_view_is_the_checked_one() {
        let sim = two_pending();
        let n_a = sim.line().n_actions();
        let r0 = sim.pending()[0] as usize;
        let mut r0_mask = vec![false; n_a];
        sim.action_mask(r0, &mut r0_mask);
        let task = r0_mask.iter().position(|&ok| ok).unwrap();
        assert!(task < n_a - 1, "the epoch has a task");
        let mut mask = Vec::new();
        for first in [None, Some(n_a - 1), Some(task)] {
            let mut start = sim.clone();
            if let Some(a) = first {
                start.act(r0, a).unwrap();
            }
            for strict in [true, false] {
                for robot in 0..3 {
                    for a in 0..n_a + 1 {
                        let at = format!("strict {strict}, robot {r0} first {first:?}");
                        assert_checked(&start, strict, &mut mask, |_| {}, (robot, a), &at);
                    }
                }
            }
        }
    }

    /// The view's mask does not outlive an assignment: a second one without
    /// a new view is checked against the state the first left.
    #[test]
    fn an_assignment_without_a_new_view_is_checked_again() {
        let mut sim = two_pending();
        let wait = sim.line().n_actions() - 1;
        let (r0, r1) = (sim.pending()[0] as usize, sim.pending()[1] as usize);
        let mut mask = Vec::new();
        let mut epoch = Epoch::lenient(&mut sim, &mut mask);
        let (_, m) = epoch.view(r0);
        let a = m.iter().position(|&ok| ok).unwrap();
        assert!(a < wait, "the epoch has a task");
        assert_eq!(epoch.assign(r0, a).unwrap(), a);
        // The machine is taken now: the same task is infeasible for r1.
        assert_eq!(epoch.assign(r1, a).unwrap(), wait);
        sim.check_invariants().unwrap();
    }
}
