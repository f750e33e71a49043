//! Determinism and common random numbers (docs/model.md §6): one seed gives one
//! episode, bit for bit; two policies with one seed meet the same failures
//! and the same orders; parallel runs agree with serial ones; reset equals
//! a fresh simulator.

mod support;

use fmsched::eval::{run_episode, run_episodes};
use fmsched::sim::MachineStatus;
use fmsched::{EpisodeMetrics, Line, Policy, Rule, RuleKind, Sim};
use std::sync::Arc;
use support::*;

fn episode(line: &Arc<Line>, policy: &mut dyn Policy, seed: u64) -> EpisodeMetrics {
    let mut sim = Sim::new(line.clone(), seed);
    run_episode(&mut sim, policy, seed, &mut Vec::new()).unwrap();
    sim.metrics()
}

fn json(m: &EpisodeMetrics) -> String {
    serde_json::to_string(m).unwrap()
}

/// A few lines beyond the case study: per-type times, initial parts,
/// deterministic demand, three robots starting apart.
fn lines() -> Vec<Arc<Line>> {
    let mut d = LineDef::serial(
        &[(5.0, 40.0, 5.0), (8.0, 60.0, 4.0), (3.0, 30.0, 3.0)],
        3,
        2,
    );
    d.machines[1].fail = Some((9.0, 2.5));
    d.machines[2].fail = Some((20.0, 4.0));
    d.process = "poisson".into();
    d.travel_s = 4.0;
    d.start = Some(vec!["S1".into(), "S3".into()]);
    vec![case_study(), d.build()]
}

#[test]
fn same_seed_same_metrics_bit_for_bit() {
    for line in lines() {
        for kind in RuleKind::ALL {
            for seed in [0u64, 1, 12345, u64::MAX] {
                let a = episode(&line, &mut Rule::new(kind), seed);
                let b = episode(&line, &mut Rule::new(kind), seed);
                assert_eq!(json(&a), json(&b), "{} {kind:?} seed {seed}", line.name);
                assert_eq!(a.seed, seed);
            }
        }
    }
    // Different seeds give different episodes (the seed is used at all).
    let line = case_study();
    let a = episode(&line, &mut Rule::new(RuleKind::FcfsBacklog), 1);
    let b = episode(&line, &mut Rule::new(RuleKind::FcfsBacklog), 2);
    assert_ne!(a.downtime_s, b.downtime_s);
    assert_ne!(a.demand, b.demand);
}

/// Records, at every decision epoch, the time and which machines are up,
/// so that two policies' views of the failure process can be compared.
struct UpLog<P> {
    inner: P,
    log: Vec<(u64, Vec<u8>)>,
}

impl<P: Policy> Policy for UpLog<P> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn reset(&mut self, seed: u64) {
        self.inner.reset(seed)
    }
    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
        let ps = sim.plant_state();
        self.log.push((
            sim.time_s().to_bits(),
            ps.machines.iter().map(|m| m.up).collect(),
        ));
        self.inner.decide(sim, robot, mask)
    }
}

#[test]
fn two_policies_one_seed_meet_the_same_downtimes_and_orders() {
    for line in lines() {
        for seed in 0..20u64 {
            let runs: Vec<(RuleKind, EpisodeMetrics)> = RuleKind::ALL
                .iter()
                .map(|&k| (k, episode(&line, &mut Rule::new(k), seed)))
                .collect();
            let (k0, m0) = &runs[0];
            for (k, m) in &runs[1..] {
                // Orders are integer counts: identical.
                assert_eq!(
                    m.demand, m0.demand,
                    "{} seed {seed}: {k:?} vs {k0:?}",
                    line.name
                );
                // Downtime: the same down periods. The simulator sums them
                // over each policy's own event intervals; `t' - t` of two
                // event times within a factor 2 is exact (Sterbenz) and the
                // sums stay on the grid of the episode's times, so they are
                // bit-identical in practice, which is what is required.
                assert_eq!(
                    m.downtime_s, m0.downtime_s,
                    "{} seed {seed}: {k:?} vs {k0:?}",
                    line.name
                );
            }
        }
    }
    // Seen from inside: at every time both policies decide at, each
    // machine is up in one exactly when it is up in the other.
    let line = case_study();
    for seed in 0..10u64 {
        let mut a = UpLog {
            inner: Rule::new(RuleKind::FcfsBacklog),
            log: vec![],
        };
        let mut b = UpLog {
            inner: Rule::new(RuleKind::Random),
            log: vec![],
        };
        episode(&line, &mut a, seed);
        episode(&line, &mut b, seed);
        let mut common = 0;
        let mut i = 0;
        for (t, up) in &a.log {
            while i < b.log.len() && b.log[i].0 < *t {
                i += 1;
            }
            if i < b.log.len() && b.log[i].0 == *t {
                assert_eq!(&b.log[i].1, up, "seed {seed} t {}", f64::from_bits(*t));
                common += 1;
            }
        }
        // Both decide at t = 0 at least; usually at many common times.
        assert!(common >= 1);
    }
}

/// The downtime of machines that fail does not depend on the policy at all,
/// not even when the policy leaves the line idle.
#[test]
fn an_idle_line_fails_like_a_busy_one() {
    struct Idle;
    impl Policy for Idle {
        fn name(&self) -> String {
            "idle".into()
        }
        fn decide(&mut self, sim: &Sim, _: usize, _: &[bool]) -> usize {
            sim.line().n_actions() - 1
        }
    }
    let line = case_study();
    for seed in 0..10 {
        let busy = episode(&line, &mut Rule::new(RuleKind::FcfsBacklog), seed);
        let idle = episode(&line, &mut Idle, seed);
        assert_eq!(idle.demand, busy.demand);
        assert_eq!(idle.produced, vec![0.0; 3]);
        assert_eq!(idle.downtime_s, busy.downtime_s, "seed {seed}");
        assert!(busy.downtime_s.iter().all(|&d| d > 0.0));
    }
}

#[test]
fn run_episodes_agrees_for_one_and_two_threads() {
    for line in lines() {
        for kind in [
            RuleKind::FcfsBacklog,
            RuleKind::Random,
            RuleKind::OwPriority,
        ] {
            let make = || Ok(Rule::new(kind));
            let one = run_episodes(&line, make, 12, 100, 1, &|| {}).unwrap();
            let two = run_episodes(&line, make, 12, 100, 2, &|| {}).unwrap();
            let three = run_episodes(&line, make, 12, 100, 3, &|| {}).unwrap();
            assert_eq!(one.len(), 12);
            for i in 0..12 {
                assert_eq!(one[i].seed, 100 + i as u64);
                assert_eq!(json(&one[i]), json(&two[i]), "{kind:?} episode {i}");
                assert_eq!(json(&one[i]), json(&three[i]), "{kind:?} episode {i}");
                // And each equals a stand-alone episode of its seed.
                let alone = episode(&line, &mut Rule::new(kind), 100 + i as u64);
                assert_eq!(json(&one[i]), json(&alone), "{kind:?} episode {i}");
            }
        }
    }
}

#[test]
fn reset_after_an_episode_equals_a_fresh_sim() {
    for line in lines() {
        let mut sim = Sim::new(line.clone(), 5);
        let mut rule = Rule::new(RuleKind::FcfsBacklog);
        run_episode(&mut sim, &mut rule, 5, &mut Vec::new()).unwrap();
        // Half an episode more with another seed, then reset mid-shift.
        sim.reset(6);
        run_until(&mut sim, &mut rule, line.horizon_s / 2.0, false);
        let mut mask = vec![false; line.n_actions()];
        for seed in [7u64, 5] {
            sim.reset(seed);
            let fresh = Sim::new(line.clone(), seed);
            assert_eq!(
                snapshot(&sim),
                snapshot(&fresh),
                "seed {seed} at the first epoch"
            );
            assert_eq!(json(&sim.metrics()), json(&fresh.metrics()));
            for j in 0..line.n_machines() {
                assert_eq!(sim.machine_status(j), fresh.machine_status(j));
            }
            // And the whole episodes agree, step by step.
            let mut fresh = fresh;
            let (mut r1, mut r2) = (Rule::new(RuleKind::Random), Rule::new(RuleKind::Random));
            r1.reset(seed);
            r2.reset(seed);
            let mut steps = 0;
            while !sim.done() {
                assert_eq!(snapshot(&sim), snapshot(&fresh));
                for k in 0..sim.pending().len() {
                    let r = sim.pending()[k] as usize;
                    sim.action_mask(r, &mut mask);
                    let a = r1.decide(&sim, r, &mask);
                    fresh.action_mask(r, &mut mask);
                    assert_eq!(r2.decide(&fresh, r, &mask), a);
                    sim.act(r, a).unwrap();
                    fresh.act(r, a).unwrap();
                }
                let (s1, s2) = (sim.advance(), fresh.advance());
                assert_eq!(s1, s2);
                steps += 1;
            }
            assert!(fresh.done());
            assert!(steps > 10);
            assert_eq!(json(&sim.metrics()), json(&fresh.metrics()));
        }
    }
}

/// Machine status at the first epoch of the case study: all machines up
/// (failures are at least a few seconds away with probability ~1), S1
/// served, the others starved.
#[test]
fn first_epoch_of_the_case_study() {
    let line = case_study();
    let sim = Sim::new(line, 3);
    assert_eq!(sim.time_s(), 0.0);
    assert_eq!(sim.pending(), &[0, 1]);
    for j in 1..4 {
        assert_eq!(sim.machine_status(j), MachineStatus::Starved);
    }
    assert_eq!(sim.machine_status(0), MachineStatus::Waiting);
}

/// Queries do not change the episode, and `act_or_wait` with feasible
/// actions is `act`: an episode driven with observations, global states,
/// masks and metrics asked at every decision, through `act_or_wait`, is
/// bit-identical to one driven plainly through `act`.
#[test]
fn queries_and_act_or_wait_do_not_change_the_episode() {
    use fmsched::env::{demand_len, state_len};
    use fmsched::ObsLayout;
    for line in lines() {
        for seed in [3u64, 4] {
            let plain = episode(&line, &mut Rule::new(RuleKind::FcfsBacklog), seed);
            let mut sim = Sim::new(line.clone(), seed);
            let mut rule = Rule::new(RuleKind::FcfsBacklog);
            rule.reset(seed);
            let mut mask = vec![false; line.n_actions()];
            let mut obs = vec![0f32; ObsLayout::Extended.len(&line)];
            let mut paper = vec![0f32; ObsLayout::Paper.len(&line)];
            let mut state = vec![0f32; state_len(&line)];
            let mut dem = vec![0f32; demand_len(&line)];
            while !sim.done() {
                for k in 0..sim.pending().len() {
                    let r = sim.pending()[k] as usize;
                    for q in 0..line.n_robots() {
                        sim.observe(q, ObsLayout::Extended, &mut obs);
                        sim.observe(q, ObsLayout::Paper, &mut paper);
                        sim.action_mask(q, &mut mask);
                    }
                    sim.global_state(&mut state);
                    sim.demand_input(&mut dem);
                    let _ = sim.metrics();
                    sim.action_mask(r, &mut mask);
                    let a = rule.decide(&sim, r, &mask);
                    assert_eq!(sim.act_or_wait(r, a), a);
                }
                sim.advance();
            }
            assert_eq!(
                json(&sim.metrics()),
                json(&plain),
                "{} seed {seed}",
                line.name
            );
        }
    }
}

/// Run `sim` under `rule` until `until_s` or the end of the shift,
/// checking the invariants after every epoch when `check`.
fn run_until(sim: &mut Sim, rule: &mut Rule, until_s: f64, check: bool) {
    let mut mask = vec![false; sim.line().n_actions()];
    while !sim.done() && sim.time_s() < until_s {
        for k in 0..sim.pending().len() {
            let r = sim.pending()[k] as usize;
            sim.action_mask(r, &mut mask);
            let a = rule.decide(sim, r, &mask);
            sim.act(r, a).unwrap();
        }
        sim.advance();
        if check {
            sim.check_invariants().unwrap();
        }
    }
}

/// Run `sim` to the end of its episode under fcfs-backlog, checking the
/// invariants after every epoch.
fn finish(sim: &mut Sim) -> EpisodeMetrics {
    run_until(
        sim,
        &mut Rule::new(RuleKind::FcfsBacklog),
        f64::INFINITY,
        true,
    );
    sim.metrics_without_bound()
}

#[test]
fn a_clone_replays_the_future_and_a_resampled_clone_draws_a_new_one() {
    for line in lines() {
        let mut sim = Sim::new(line.clone(), 31);
        // A third of the shift in.
        let third = line.horizon_s / 3.0;
        run_until(
            &mut sim,
            &mut Rule::new(RuleKind::FcfsBacklog),
            third,
            false,
        );
        let (mut same, mut new_a, mut new_b, mut other) =
            (sim.clone(), sim.clone(), sim.clone(), sim.clone());
        new_a.resample_future(9);
        new_b.resample_future(9);
        other.resample_future(10);
        let orig = finish(&mut sim);
        assert_eq!(json(&finish(&mut same)), json(&orig), "{}", line.name);
        let a = finish(&mut new_a);
        assert_eq!(json(&a), json(&finish(&mut new_b)), "{}", line.name);
        let o = finish(&mut other);
        // The past is kept; the future differs (downtimes or orders).
        assert_ne!(json(&a), json(&orig), "{}", line.name);
        assert_ne!(json(&a), json(&o), "{}", line.name);
        for m in [&a, &o] {
            for (x, y) in m.demand.iter().zip(&orig.demand) {
                assert!(*x >= 0.0 && (*y > 0.0) == (*x > 0.0), "{}", line.name);
            }
        }
    }
}
