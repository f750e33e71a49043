//! The event budget: the most events one episode may handle, so that no
//! call ([`Sim::advance`], a whole episode of `fmsched simulate`, a C
//! host's `fms_sim_advance`) runs for hours on a line whose events come
//! too fast for its horizon. Validation refuses lines whose estimate is
//! above `config::MAX_EPISODE_EVENTS`; the budget is the backstop should
//! the estimate be wrong, and a host's own limit on a call's work.
//!
//! When the budget is spent the episode stops where it is: the simulator
//! is [`done`](Sim::done) (so every loop over the episode ends) and
//! [`out_of_events`](Sim::out_of_events) says why; its metrics are those of
//! the stopped episode. [`check_events`](Sim::check_events) turns that into
//! an error for callers that report it. A reset starts a new episode with
//! the same budget.

use super::Sim;
use crate::error::{Error, Result};

impl Sim {
    /// Let every episode handle at most `events` events from now on (`0`
    /// restores [`DEFAULT_EVENT_BUDGET`](super::DEFAULT_EVENT_BUDGET)). It
    /// counts from the episode's start: an episode already past it stops at
    /// its next event.
    pub fn set_event_budget(&mut self, events: u64) {
        self.event_budget = if events == 0 {
            super::DEFAULT_EVENT_BUDGET
        } else {
            events
        };
    }
    /// The most events an episode may handle.
    pub fn event_budget(&self) -> u64 {
        self.event_budget
    }
    /// Whether the episode stopped because it spent its event budget.
    pub fn out_of_events(&self) -> bool {
        self.out_of_events
    }
    /// `Err(Error::EventBudget)` when the episode stopped at its event
    /// budget, naming the seed, the events and the time it reached.
    pub fn check_events(&self) -> Result<()> {
        if self.out_of_events {
            Err(Error::EventBudget {
                seed: self.seed,
                events: self.events,
                time_s: self.t,
                horizon_s: self.line.horizon_s,
            })
        } else {
            Ok(())
        }
    }

    #[cold]
    #[inline(never)]
    pub(super) fn stop_out_of_events(&mut self) {
        self.out_of_events = true;
        self.done = true;
        self.refresh();
    }
}

#[cfg(test)]
mod tests {
    use crate::Sim;
    use std::sync::Arc;

    #[test]
    fn an_episode_stops_at_its_event_budget_and_a_reset_starts_afresh() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/lines/paper-case-study.yaml"
        );
        let line = Arc::new(crate::config::load_line(path).unwrap());
        let mut free = Sim::new(line.clone(), 3);
        let mut sim = Sim::new(line.clone(), 3);
        assert_eq!(sim.event_budget(), super::super::DEFAULT_EVENT_BUDGET);
        sim.set_event_budget(200);
        let wait = line.n_actions() - 1;
        let mut steps = 0;
        while !sim.done() {
            for k in 0..sim.pending().len() {
                let r = sim.pending()[k] as usize;
                sim.act(r, wait).unwrap();
            }
            sim.advance();
            steps += 1;
            assert!(steps < 1000);
        }
        assert!(sim.out_of_events());
        assert_eq!(sim.metrics().events, 200);
        assert!(sim.time_s() < line.horizon_s);
        let e = sim.check_events().unwrap_err().to_string();
        assert!(e.contains("seed 3") && e.contains("200 events"), "{e}");
        // Done means done: advance returns at once, act refuses.
        assert!(sim.advance().done);
        assert!(sim.pending().is_empty());
        // The same budget, a new episode; 0 restores the default.
        sim.reset(3);
        assert!(!sim.out_of_events() && !sim.done());
        sim.set_event_budget(0);
        // Up to the stop, the budget changes nothing: the same state as an
        // unlimited run of the same seed and actions.
        let mut a = Sim::new(line.clone(), 3);
        a.set_event_budget(50);
        while !a.done() {
            a.advance();
            if !free.done() {
                free.advance();
            }
            if !a.done() {
                assert_eq!(a.time_s(), free.time_s());
            }
        }
        assert!(a.out_of_events());
        assert!(sim.check_events().is_ok());
    }
}
