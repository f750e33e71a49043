//! A lookahead scheduler: the rollout algorithm (Bertsekas, Tsitsiklis and
//! Wu 1997) on top of `fcfs-backlog`. For each task the asking robot could
//! take, it copies the simulator, applies the task, lets the rule decide for
//! the robots still to act in the epoch and for everything after, for
//! `horizon_s` seconds, and scores the copy by its satisfied units at the end
//! (`sum_l min(Y_l, D_l)`, minus 0.01 per unit of PPL to break ties). Every
//! candidate meets the same `futures` sampled futures
//! ([`Sim::resample_future`]), never the episode's own: the planner does not
//! know when machines will fail or orders arrive. It takes the best-scoring
//! task, the rule's own on ties, and never idles a robot that has a task.
//!
//! It is a planner, not a dispatching rule: it needs the line's model and
//! about `candidates * futures` simulations of `horizon_s` per decision
//! (about 160 microseconds on the case study, against about one for an
//! actor). fmsched uses it as the demonstrator of
//! the learners (`training.demo: rollout`) and reports it beside the rules.

use super::rules::{Rule, RuleKind};
use super::Policy;
use crate::sim::Sim;

/// The rollout planner over `fcfs-backlog`.
#[derive(Debug, Clone)]
pub struct Rollout {
    base: Rule,
    horizon_s: f64,
    futures: u32,
    episode_seed: u64,
    decisions: u64,
    mask: Vec<bool>,
    candidates: Vec<usize>,
}

/// Look-ahead of the default planner, seconds of simulated time.
pub const DEFAULT_HORIZON_S: f64 = 900.0;
/// Sampled futures per decision of the default planner.
pub const DEFAULT_FUTURES: u32 = 8;

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn satisfied(sim: &Sim) -> f64 {
    let s = sim.plant_state();
    s.demand
        .iter()
        .zip(s.produced)
        .map(|(d, y)| d.min(*y))
        .sum()
}

impl Rollout {
    /// A planner looking `horizon_s` seconds ahead on `futures` sampled
    /// futures (at least 1).
    pub fn new(horizon_s: f64, futures: u32) -> Rollout {
        Rollout {
            base: Rule::new(RuleKind::FcfsBacklog),
            horizon_s,
            futures: futures.max(1),
            episode_seed: 0,
            decisions: 0,
            mask: Vec::new(),
            candidates: Vec::new(),
        }
    }

    /// The score of `action` for `robot` on the future seeded `future`.
    fn score(&mut self, sim: &Sim, robot: usize, action: usize, future: u64) -> f64 {
        let mut c = sim.clone();
        c.resample_future(future);
        self.mask.resize(sim.line().n_actions(), false);
        let mut rule = self.base.clone();
        if c.act(robot, action).is_err() {
            return f64::NEG_INFINITY;
        }
        // The robots after `robot` in this epoch decide by the rule.
        let mut after = false;
        for k in 0..c.pending().len() {
            let r = c.pending()[k] as usize;
            if r == robot {
                after = true;
                continue;
            }
            if after {
                c.action_mask(r, &mut self.mask);
                let a = rule.decide(&c, r, &self.mask);
                c.act_or_wait(r, a);
            }
        }
        c.advance();
        let end = c.time_s() + self.horizon_s;
        while !c.done() && c.time_s() < end {
            for k in 0..c.pending().len() {
                let r = c.pending()[k] as usize;
                c.action_mask(r, &mut self.mask);
                let a = rule.decide(&c, r, &self.mask);
                c.act_or_wait(r, a);
            }
            c.advance();
        }
        satisfied(&c) - 0.01 * c.ppl()
    }
}

impl Default for Rollout {
    fn default() -> Self {
        Rollout::new(DEFAULT_HORIZON_S, DEFAULT_FUTURES)
    }
}

impl Policy for Rollout {
    fn name(&self) -> String {
        "rollout".into()
    }

    fn reset(&mut self, seed: u64) {
        self.base.reset(seed);
        self.episode_seed = seed;
        self.decisions = 0;
    }

    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
        let wait = mask.len() - 1;
        let base = self.base.decide(sim, robot, mask);
        self.candidates.clear();
        self.candidates.extend((0..wait).filter(|&a| mask[a]));
        if self.candidates.len() <= 1 {
            return base;
        }
        self.decisions += 1;
        let key = splitmix(self.episode_seed ^ splitmix(self.decisions));
        let mut best = (f64::NEG_INFINITY, base);
        let candidates = std::mem::take(&mut self.candidates);
        for &a in &candidates {
            let mut total = 0.0;
            for f in 0..self.futures as u64 {
                total += self.score(sim, robot, a, splitmix(key ^ f));
            }
            // The rule's own choice wins ties.
            let s = total + if a == base { 1e-9 } else { 0.0 };
            if s > best.0 {
                best = (s, a);
            }
        }
        self.candidates = candidates;
        best.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::run_episodes;
    use std::path::Path;
    use std::sync::Arc;

    fn short_case() -> Arc<crate::line::Line> {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/lines/paper-case-study.yaml"
        );
        let mut line = crate::config::load_line(Path::new(path)).unwrap();
        line.horizon_s = 2.0 * 3600.0;
        Arc::new(line)
    }

    #[test]
    fn the_planner_is_feasible_deterministic_and_never_idles() {
        let line = short_case();
        let run = || run_episodes(&line, || Ok(Rollout::new(600.0, 2)), 3, 17, 2, &|| {}).unwrap();
        // Strict runs: an infeasible action would be an error.
        let a = run();
        let b = run();
        assert_eq!(a, b);
        let mut p = Rollout::new(600.0, 2);
        let mut sim = Sim::new(line.clone(), 17);
        let mut mask = vec![false; line.n_actions()];
        p.reset(17);
        let wait = line.n_actions() - 1;
        while !sim.done() {
            for k in 0..sim.pending().len() {
                let r = sim.pending()[k] as usize;
                sim.action_mask(r, &mut mask);
                let x = p.decide(&sim, r, &mask);
                assert!(x != wait || !mask[..wait].iter().any(|&m| m));
                sim.act(r, x).unwrap();
            }
            sim.advance();
        }
    }
}
