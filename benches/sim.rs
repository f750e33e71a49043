//! Simulator throughput on the paper's case study under `fcfs-backlog`, one
//! thread, one whole episode (an 8-hour shift) per iteration:
//!
//! - `episode_without_bound`: reset, every decision (mask + rule + act),
//!   every advance, and `metrics_without_bound()`;
//! - `episode_with_bound`: the same with `metrics()`, which also solves the
//!   episode's upper-bound LP (spec 7);
//! - `lp_bound_alone`: `bound::upper_bound` for one episode's downtimes and
//!   demand.
//!
//! The episode benches report throughput in decisions: each iteration runs
//! the next seed of a fixed cycle of 100 seeds, and the element count is the
//! mean number of decisions per episode over that cycle, so criterion's
//! "elem/s" is decisions per second. A direct figure (total decisions of
//! 2000 episodes over their wall time, from each episode's own count) is
//! printed first.
//!
//! Run with `cargo bench --no-default-features --bench sim`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fmsched::bound::upper_bound;
use fmsched::config::load_line;
use fmsched::eval::run_episode;
use fmsched::{Rule, RuleKind, Sim};
use std::hint::black_box;
use std::sync::Arc;
use std::time::Instant;

const SEEDS: u64 = 100;

/// This thread's CPU time in seconds (Linux `schedstat`, nanoseconds), so
/// the direct figure can also be given per CPU second on a shared machine;
/// `None` elsewhere.
fn thread_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

fn bench(c: &mut Criterion) {
    let line = Arc::new(load_line("examples/lines/paper-case-study.yaml").unwrap());
    let mut sim = Sim::new(line.clone(), 0);
    let mut rule = Rule::new(RuleKind::FcfsBacklog);
    let mut mask = Vec::new();

    // Calibration: decisions per episode over the seed cycle, and one
    // episode's downtimes and demand for the LP alone.
    let mut decisions = 0u64;
    for seed in 0..SEEDS {
        run_episode(&mut sim, &mut rule, seed, &mut mask).unwrap();
        decisions += sim.decisions();
    }
    let per_episode = decisions as f64 / SEEDS as f64;
    run_episode(&mut sim, &mut rule, 0, &mut mask).unwrap();
    let m0 = sim.metrics();
    let (down, demand) = (m0.downtime_s.clone(), m0.demand.clone());

    // Direct measurement, for the record.
    for (label, with_bound) in [("without bound", false), ("with bound", true)] {
        let (mut dec, mut events) = (0u64, 0u64);
        let t0 = Instant::now();
        let c0 = thread_cpu_s();
        for i in 0..2000u64 {
            run_episode(&mut sim, &mut rule, i % SEEDS, &mut mask).unwrap();
            let m = if with_bound {
                sim.metrics()
            } else {
                sim.metrics_without_bound()
            };
            dec += m.decisions;
            events += m.events;
            black_box(m);
        }
        let wall = t0.elapsed().as_secs_f64();
        let cpu = thread_cpu_s().zip(c0).map(|(c1, c0)| c1 - c0);
        println!(
            "direct, {label}: {:.0} decisions/s, {:.0} events/s, {:.1} us/episode, {:.0} decisions/episode; per CPU second: {}",
            dec as f64 / wall,
            events as f64 / wall,
            wall / 2000.0 * 1e6,
            dec as f64 / 2000.0,
            cpu.map_or("n/a".to_string(), |c| format!("{:.0} decisions/s", dec as f64 / c))
        );
    }

    let mut g = c.benchmark_group("case_study_fcfs_backlog");
    g.throughput(Throughput::Elements(per_episode.round() as u64));
    let mut seed = 0;
    g.bench_function("episode_without_bound", |b| {
        b.iter(|| {
            run_episode(&mut sim, &mut rule, seed, &mut mask).unwrap();
            seed = (seed + 1) % SEEDS;
            black_box(sim.metrics_without_bound())
        })
    });
    let mut seed = 0;
    g.bench_function("episode_with_bound", |b| {
        b.iter(|| {
            run_episode(&mut sim, &mut rule, seed, &mut mask).unwrap();
            seed = (seed + 1) % SEEDS;
            black_box(sim.metrics())
        })
    });
    g.finish();

    c.bench_function("lp_bound_alone", |b| {
        b.iter(|| upper_bound(&line, black_box(&down), black_box(&demand)).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
