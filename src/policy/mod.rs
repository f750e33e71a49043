//! Policies: anything that picks an action for a robot at a decision epoch.
//! [`rules`] holds the dispatching rules; [`neural`] the trained actors'
//! plain-Rust forward pass (no candle); [`rollout`] a lookahead planner over
//! a rule, the learners' demonstrator.

pub mod neural;
pub mod rollout;
pub mod rules;

use crate::sim::Sim;

/// A scheduling policy. It sees the simulator (plant state, ready times, the
/// line) and the robot's mask, and returns an action index the mask allows.
pub trait Policy {
    /// A short name for reports.
    fn name(&self) -> String;
    /// Called at the start of every episode with its seed.
    fn reset(&mut self, _seed: u64) {}
    /// The action for `robot` now. `mask` is the simulator's mask for it.
    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize;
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
}
