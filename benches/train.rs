//! Gradient updates per second of each algorithm at the default sizes on the
//! paper's case study (one update = critic and actor steps of every agent
//! and the soft updates of their targets, on one minibatch).
//! Run: `cargo bench --bench train`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fmsched::config::load_line;
use fmsched::learn::{Algo, HyperParams, UpdateBench};
use fmsched::ObsLayout;
use std::path::Path;
use std::sync::Arc;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn updates(c: &mut Criterion) {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/lines/paper-case-study.yaml");
    let line = Arc::new(load_line(&path).expect("the case study loads"));
    let h = HyperParams::default();
    let mut g = c.benchmark_group("train_update");
    g.throughput(Throughput::Elements(1));
    g.sample_size(20);
    for algo in Algo::ALL {
        let mut b = UpdateBench::new(&line, algo, ObsLayout::Extended, &h).expect("bench setup");
        g.bench_function(algo.name(), |bench| {
            bench.iter(|| b.update().expect("update"))
        });
    }
    g.finish();
}

criterion_group!(benches, updates);
criterion_main!(benches);
