//! Gradient updates per second of each algorithm at the default sizes (team
//! observation layout), on the paper's case study (2 robots) and on a
//! 10-machine, 6-robot random line (one update = critic and actor steps of every agent and the soft
//! updates of their targets, on one minibatch), and the critics' step alone
//! (forward, backward, Adam) on the case study, to set beside
//! `benches/critic_step_numpy.py` (`benches/critic_step_paired.py` runs
//! the two in alternating rounds of one run). `modified-maddpg-shared-critic` is
//! modified MADDPG with one critic for every robot
//! (`HyperParams::shared_critic`), `-shared-actors` with one actor for every
//! robot (`HyperParams::share_actors`), `-shared-both` with both; and the
//! minibatch gather before each update (`replay_gather`).
//! Run: `cargo bench --bench train`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fmsched::config::load_line;
use fmsched::learn::{Algo, HyperParams, UpdateBench};
use fmsched::ObsLayout;
use std::path::Path;
use std::sync::Arc;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn line(name: &str) -> Arc<fmsched::line::Line> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("examples/lines")
        .join(name);
    Arc::new(load_line(&path).expect("the line loads"))
}

fn updates(c: &mut Criterion) {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let h = HyperParams::default();
    for (group, file, samples) in [
        ("train_update", "paper-case-study.yaml", 20),
        ("train_update_6robots", "ten-machines-six-robots.yaml", 10),
    ] {
        let line = line(file);
        let mut g = c.benchmark_group(group);
        g.throughput(Throughput::Elements(1));
        g.sample_size(samples);
        let shared = HyperParams {
            shared_critic: true,
            ..h.clone()
        };
        let actors = HyperParams {
            share_actors: true,
            ..h.clone()
        };
        let both = HyperParams {
            share_actors: true,
            ..shared.clone()
        };
        let runs = Algo::ALL
            .iter()
            .map(|&a| (a, a.name().to_string(), &h))
            .chain([
                (
                    Algo::ModifiedMaddpg,
                    "modified-maddpg-shared-critic".to_string(),
                    &shared,
                ),
                (
                    Algo::ModifiedMaddpg,
                    "modified-maddpg-shared-actors".to_string(),
                    &actors,
                ),
                (
                    Algo::ModifiedMaddpg,
                    "modified-maddpg-shared-both".to_string(),
                    &both,
                ),
            ]);
        for (algo, name, hp) in runs {
            // Set up only when the benchmark runs (a filter may skip it).
            let mut b = None;
            g.bench_function(name, |bench| {
                let b = b.get_or_insert_with(|| {
                    UpdateBench::new(&line, algo, ObsLayout::Team, hp).expect("bench setup")
                });
                bench.iter(|| b.update().expect("update"))
            });
        }
        g.finish();
    }
    let line = line("paper-case-study.yaml");
    let mut g = c.benchmark_group("critic_step");
    g.sample_size(30);
    let mut b = None;
    g.bench_function("modified-maddpg-case-study-2-critics-batch-128", |bench| {
        let b = b.get_or_insert_with(|| {
            UpdateBench::new(&line, Algo::ModifiedMaddpg, ObsLayout::Team, &h).expect("bench setup")
        });
        bench.iter(|| b.critic_step().expect("critic step"))
    });
    g.finish();
}

/// The minibatch gather an update starts with (`trainer::fill_batch`: the
/// replay's rows and the demonstrations', half of them on each of the
/// learner's two threads where it has them), from a replay ring filled to
/// its default capacity (50,000 records: 395 MB on the six-robot line), as
/// after the first 30-40 shifts of a run. The demonstrations' ring holds
/// one episode.
fn gathers(c: &mut Criterion) {
    let h = HyperParams::default();
    let mut g = c.benchmark_group("replay_gather");
    g.throughput(Throughput::Elements(1));
    for (name, file) in [
        ("case-study", "paper-case-study.yaml"),
        ("6robots", "ten-machines-six-robots.yaml"),
    ] {
        let line = line(file);
        let mut b = None;
        g.bench_function(name, |bench| {
            let b = b.get_or_insert_with(|| {
                let mut b = UpdateBench::new(&line, Algo::ModifiedMaddpg, ObsLayout::Team, &h)
                    .expect("bench setup");
                b.fill_replay();
                b
            });
            bench.iter(|| b.gather())
        });
    }
    g.finish();
}

criterion_group!(benches, updates, gathers);
criterion_main!(benches);
