//! Latency of one decision of a trained actor on the paper's case study:
//! a per-robot policy on the extended layout with hidden layers [64, 64]
//! (the paper's size), random weights.
//!
//! - `decide_plant`: check the plant state, check the policy fits, build the
//!   observation, mask, forward pass, masked argmax (what a gateway calls).
//! - `forward`: the forward pass alone on a prepared input.
//! - `decide_input`: forward pass and masked argmax on a prepared input.
//! - `state_check`: `PlantState::check` alone, the part of `decide_plant`
//!   that is not the policy's.
//!
//! Run with `cargo bench --no-default-features --bench decide`.

use criterion::{criterion_group, criterion_main, Criterion};
use fmsched::config::load_line;
use fmsched::env::PlantBuf;
use fmsched::policy::neural::{policy_bytes, random_policy, ActorKind, NeuralPolicy};
use fmsched::{ObsLayout, Policy, Rule, RuleKind, Sim};
use std::hint::black_box;
use std::sync::Arc;

fn bench(c: &mut Criterion) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/lines/paper-case-study.yaml"
    );
    let line = Arc::new(load_line(path).expect("the case study loads"));
    let (meta, tensors) = random_policy(
        &line,
        "modified-maddpg",
        ActorKind::PerRobot,
        ObsLayout::Extended,
        &[64, 64],
        1,
    );
    let bytes = policy_bytes(&meta, &tensors).expect("a valid policy");
    let policy = NeuralPolicy::from_bytes(&bytes, "bench").expect("loads");

    // The decision states of one shift under fcfs-backlog.
    let mut sim = Sim::new(line.clone(), 42);
    let mut rule = Rule::new(RuleKind::FcfsBacklog);
    rule.reset(42);
    let mut mask = vec![false; line.n_actions()];
    let mut states: Vec<(PlantBuf, usize)> = Vec::new();
    while !sim.done() {
        for k in 0..sim.pending().len() {
            let r = sim.pending()[k] as usize;
            states.push((PlantBuf::of(&sim.plant_state()), r));
            sim.action_mask(r, &mut mask);
            let a = rule.decide(&sim, r, &mask);
            sim.act(r, a).expect("the rule is feasible");
        }
        sim.advance();
    }
    let mut inputs = Vec::with_capacity(states.len());
    for (s, r) in &states {
        let mut x = vec![0.0f32; policy.input_len()];
        policy.build_input(&line, &s.view(), *r, &mut x);
        inputs.push(x);
    }
    let all = vec![true; line.n_actions()];
    let mut out = vec![0.0f32; line.n_actions()];

    let mut g = c.benchmark_group("case-study per-robot extended [64,64]");
    let mut i = 0usize;
    g.bench_function("decide_plant", |b| {
        b.iter(|| {
            let (s, r) = &states[i % states.len()];
            i += 1;
            black_box(policy.decide_plant(&line, &s.view(), *r).expect("decides"))
        })
    });
    let mut i = 0usize;
    g.bench_function("forward", |b| {
        b.iter(|| {
            let x = &inputs[i % inputs.len()];
            let r = states[i % states.len()].1;
            i += 1;
            policy.forward(r, black_box(x), &mut out).expect("forward");
            black_box(out[0])
        })
    });
    let mut i = 0usize;
    g.bench_function("decide_input", |b| {
        b.iter(|| {
            let x = &inputs[i % inputs.len()];
            let r = states[i % states.len()].1;
            i += 1;
            black_box(policy.decide_input(r, black_box(x), &all).expect("decides"))
        })
    });
    let mut i = 0usize;
    g.bench_function("state_check", |b| {
        b.iter(|| {
            let (s, _) = &states[i % states.len()];
            i += 1;
            black_box(s.view().check(&line).is_ok())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
