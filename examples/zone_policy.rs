//! A hand-made, line-specific reference: each robot serves a fixed zone of
//! machines (fcfs-backlog inside it) and waits when its zone has no task.
//! It is *not* one of fmsched's dispatching rules (the zones are chosen by
//! hand for one line and it idles robots on purpose); docs/results.md uses it
//! to show how much a schedule that holds robots back can win on the case
//! study, which no learner has found yet.
//!
//! ```sh
//! cargo run --release --no-default-features --example zone_policy -- \
//!     examples/lines/paper-case-study.yaml 200 1000000 0,1 2,3
//! ```
//! Arguments: the line, episodes, first seed, then one comma-separated list
//! of 0-based machine indices per robot. Prints the zone policy against
//! fcfs-backlog on the same seeds (paired).

use fmsched::eval::{paired, run_episodes, Stat};
use fmsched::policy::rules::{Rule, RuleKind};
use fmsched::policy::Policy;
use fmsched::sim::Sim;
use std::process::ExitCode;
use std::sync::Arc;

/// fcfs-backlog restricted to each robot's zone; waits outside it.
struct Zones {
    inner: Rule,
    zones: Vec<Vec<usize>>,
    masked: Vec<bool>,
}

impl Policy for Zones {
    fn name(&self) -> String {
        "zones".into()
    }
    fn reset(&mut self, seed: u64) {
        self.inner.reset(seed)
    }
    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
        let lp1 = sim.line().n_products() + 1;
        self.masked.clear();
        self.masked.extend_from_slice(mask);
        let zone = &self.zones[robot % self.zones.len()];
        for (i, m) in self.masked[..mask.len() - 1].iter_mut().enumerate() {
            if !zone.contains(&(i / lp1)) {
                *m = false;
            }
        }
        self.inner.decide(sim, robot, &self.masked)
    }
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        return Err("usage: zone_policy LINE.yaml EPISODES SEED ZONE_R1 [ZONE_R2 ...]".into());
    }
    let line = Arc::new(
        fmsched::config::load_line(std::path::Path::new(&args[0])).map_err(|e| e.to_string())?,
    );
    let n: usize = args[1].parse().map_err(|e| format!("EPISODES: {e}"))?;
    let seed: u64 = args[2].parse().map_err(|e| format!("SEED: {e}"))?;
    let mut zones = Vec::new();
    for (r, z) in args[3..].iter().enumerate() {
        let zone: Vec<usize> = z
            .split(',')
            .map(|x| x.trim().parse::<usize>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("zone of robot {}: {e}", r + 1))?;
        if let Some(j) = zone.iter().find(|&&j| j >= line.n_machines()) {
            return Err(format!("zone of robot {}: no machine {j}", r + 1));
        }
        zones.push(zone);
    }
    let err = |e: fmsched::Error| e.to_string();
    let make = || {
        Ok(Zones {
            inner: Rule::new(RuleKind::FcfsBacklog),
            zones: zones.clone(),
            masked: Vec::new(),
        })
    };
    let z = run_episodes(&line, make, n, seed, 2, &|| {}).map_err(err)?;
    let f = run_episodes(
        &line,
        || Ok(Rule::new(RuleKind::FcfsBacklog)),
        n,
        seed,
        2,
        &|| {},
    )
    .map_err(err)?;
    let show = |name: &str, s: Stat| {
        println!(
            "{name:<28} {:.4} ± {:.4}",
            s.mean,
            s.ci95.unwrap_or(f64::NAN)
        )
    };
    println!("{} shifts from seed {seed}, zones {:?}", n, zones);
    show(
        "zones satisfaction",
        Stat::of(z.iter().map(|m| m.satisfaction)),
    );
    show(
        "fcfs-backlog satisfaction",
        Stat::of(f.iter().map(|m| m.satisfaction)),
    );
    show(
        "zones - fcfs-backlog (paired)",
        paired(&z, &f, |m| m.satisfaction).map_err(err)?,
    );
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("zone_policy: {e}");
            ExitCode::FAILURE
        }
    }
}
