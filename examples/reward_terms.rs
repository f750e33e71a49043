//! The size of each term of the learner's per-epoch reward (docs/learning.md:
//! Eq. 6 with cost rates, the shaping term, both scaled) along fcfs-backlog's
//! episodes: why a one-step critic hardly sees what a single decision is worth.
//!
//! ```sh
//! cargo run --release --no-default-features --example reward_terms -- \
//!     examples/lines/paper-case-study.yaml 20 500000
//! ```
//! Uses the defaults `reward_scale = 0.01`, `reward_rate_s = 600`,
//! `shaping = 10`, `gamma = 0.95` and the line's reward weights.

use fmsched::policy::rules::{Rule, RuleKind};
use fmsched::policy::Policy;
use fmsched::sim::Sim;
use std::process::ExitCode;
use std::sync::Arc;

const SCALE: f64 = 0.01;
const RATE_S: f64 = 600.0;
const SHAPING: f64 = 10.0;
const GAMMA: f64 = 0.95;

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    (m, var.sqrt())
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() != 3 {
        return Err("usage: reward_terms LINE.yaml EPISODES SEED".into());
    }
    let line = Arc::new(
        fmsched::config::load_line(std::path::Path::new(&args[0])).map_err(|e| e.to_string())?,
    );
    let n: u64 = args[1].parse().map_err(|e| format!("EPISODES: {e}"))?;
    let seed: u64 = args[2].parse().map_err(|e| format!("SEED: {e}"))?;
    let w = line.reward.clone();
    let phi = |sim: &Sim| -> f64 {
        let st = sim.plant_state();
        let mut f = 0.0;
        for l in 0..line.n_products() {
            f -= w.delay[l] * (st.demand[l] - st.produced[l] - sim.wip(l)).abs();
        }
        SHAPING * f
    };
    let mut sim = Sim::new(line.clone(), seed);
    let mut rule = Rule::new(RuleKind::FcfsBacklog);
    let mut mask = vec![false; line.n_actions()];
    let (mut ppl, mut backlog, mut shaping) = (Vec::new(), Vec::new(), Vec::new());
    for s in seed..seed + n {
        sim.reset(s);
        rule.reset(s);
        let (mut t0, mut ppl0, mut phi0) = (sim.time_s(), sim.ppl(), phi(&sim));
        while !sim.done() {
            for k in 0..sim.pending().len() {
                let r = sim.pending()[k] as usize;
                sim.action_mask(r, &mut mask);
                let a = rule.decide(&sim, r, &mask);
                sim.act(r, a).map_err(|e| e.to_string())?;
            }
            let step = sim.advance();
            let st = sim.plant_state();
            let dt = (step.time_s - t0) / RATE_S;
            let mut cost = 0.0;
            for l in 0..line.n_products() {
                let gap = st.demand[l] - st.produced[l];
                cost += w.delay[l] * gap.max(0.0) * dt - w.surfeit[l] * (-gap).max(0.0) * dt;
            }
            let p = phi(&sim);
            ppl.push(-w.ppl * (sim.ppl() - ppl0) * SCALE);
            backlog.push(-cost * SCALE);
            shaping.push((GAMMA * if step.done { 0.0 } else { p } - phi0) * SCALE);
            (t0, ppl0, phi0) = (step.time_s, sim.ppl(), p);
        }
    }
    println!(
        "{} decision epochs of fcfs-backlog, {n} shifts from seed {seed}; scaled reward per epoch:",
        ppl.len()
    );
    for (name, v) in [
        ("PPL term", &ppl),
        ("delay/surfeit cost", &backlog),
        ("shaping", &shaping),
    ] {
        let (m, sd) = mean_sd(v);
        println!("  {name:<20} mean {m:+.5}  sd {sd:.5}");
    }
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("reward_terms: {e}");
            ExitCode::FAILURE
        }
    }
}
