//! Shared helpers of the simulator's tests: a YAML builder for lines, a
//! proptest strategy for random valid lines, owned snapshots of the plant
//! state, and small policies written against the public API only.
//!
//! Every test binary includes this module with `mod support;` and uses only
//! part of it.
#![allow(dead_code)]

use fmsched::config;
use fmsched::env::MachineState;
use fmsched::{Line, Policy, Sim};
use proptest::prelude::*;
use std::fmt::Write as _;
use std::sync::Arc;

/// Path of the paper's case study, relative to the crate root (the working
/// directory of integration tests).
pub const CASE_STUDY: &str = "examples/lines/paper-case-study.yaml";

/// The case-study YAML text.
pub fn case_study_yaml() -> String {
    std::fs::read_to_string(CASE_STUDY).expect("the case-study YAML is in the repository")
}

/// The case study, validated.
pub fn case_study() -> Arc<Line> {
    Arc::new(config::load_line(CASE_STUDY).expect("the case study is valid"))
}

/// Parse YAML that the test knows to be valid; on failure show the YAML.
pub fn line(yaml: &str) -> Arc<Line> {
    match config::parse_line(yaml, "<test>") {
        Ok(l) => Arc::new(l),
        Err(e) => panic!("expected a valid line, got {e}\n--- yaml ---\n{yaml}"),
    }
}

// ----- YAML builder -----

/// A processing time: one for every type, or per product name.
#[derive(Debug, Clone)]
pub enum Proc {
    All(f64),
    PerType(Vec<(String, f64)>),
}

#[derive(Debug, Clone)]
pub struct MachineDef {
    pub name: String,
    pub processing: Proc,
    pub load_s: f64,
    pub unload_s: f64,
    /// `(mtbf_min, mttr_min)`; `None`: never fails.
    pub fail: Option<(f64, f64)>,
}

#[derive(Debug, Clone)]
pub struct BufferDef {
    pub capacity: u32,
    pub initial: Vec<(String, u32)>,
}

#[derive(Debug, Clone)]
pub struct LineDef {
    pub name: String,
    pub horizon_h: f64,
    pub travel_s: f64,
    pub robots: u32,
    pub start: Option<Vec<String>>,
    pub machines: Vec<MachineDef>,
    pub buffers: Vec<BufferDef>,
    /// `(name, route of machine names)`.
    pub products: Vec<(String, Vec<String>)>,
    /// `"poisson"` or `"deterministic"`.
    pub process: String,
    pub rate_per_h: f64,
    pub mix: Vec<f64>,
    /// `(ppl, delay, surfeit)`; `None`: the section is left out.
    pub reward: Option<(f64, Vec<f64>, Vec<f64>)>,
    pub bottleneck: Option<String>,
}

/// A number as YAML: `Debug` of f64 round-trips exactly (`60.0`, `1e-7`,
/// `NaN` and `inf` are mapped to YAML's spellings).
pub fn num(x: f64) -> String {
    if x.is_nan() {
        ".nan".into()
    } else if x == f64::INFINITY {
        ".inf".into()
    } else if x == f64::NEG_INFINITY {
        "-.inf".into()
    } else {
        format!("{x:?}")
    }
}

fn list(xs: &[f64]) -> String {
    xs.iter().map(|&x| num(x)).collect::<Vec<_>>().join(", ")
}

impl LineDef {
    /// A serial line `S1 .. SM` with one product type `P1` visiting every
    /// machine, given `(load_s, processing_s, unload_s)` per machine, no
    /// failures, buffers of `capacity`, deterministic demand of 60/h.
    pub fn serial(times: &[(f64, f64, f64)], capacity: u32, robots: u32) -> LineDef {
        let m = times.len();
        let names: Vec<String> = (1..=m).map(|j| format!("S{j}")).collect();
        LineDef {
            name: "serial".into(),
            horizon_h: 1.0,
            travel_s: 0.0,
            robots,
            start: None,
            machines: times
                .iter()
                .zip(&names)
                .map(|(&(l, p, u), n)| MachineDef {
                    name: n.clone(),
                    processing: Proc::All(p),
                    load_s: l,
                    unload_s: u,
                    fail: None,
                })
                .collect(),
            buffers: (1..m)
                .map(|_| BufferDef {
                    capacity,
                    initial: vec![],
                })
                .collect(),
            products: vec![("P1".into(), names)],
            process: "deterministic".into(),
            rate_per_h: 60.0,
            mix: vec![1.0],
            reward: None,
            bottleneck: None,
        }
    }

    pub fn to_yaml(&self) -> String {
        let mut y = String::new();
        let _ = writeln!(y, "name: {}", self.name);
        let _ = writeln!(y, "horizon_h: {}", num(self.horizon_h));
        let _ = writeln!(y, "travel_s: {}", num(self.travel_s));
        match &self.start {
            None => {
                let _ = writeln!(y, "robots: {{count: {}}}", self.robots);
            }
            Some(s) => {
                let _ = writeln!(
                    y,
                    "robots: {{count: {}, start: [{}]}}",
                    self.robots,
                    s.join(", ")
                );
            }
        }
        let _ = writeln!(y, "machines:");
        for m in &self.machines {
            let p = match &m.processing {
                Proc::All(t) => num(*t),
                Proc::PerType(v) => format!(
                    "{{{}}}",
                    v.iter()
                        .map(|(n, t)| format!("{n}: {}", num(*t)))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            };
            let f = match m.fail {
                None => String::new(),
                Some((b, r)) => format!(", mtbf_min: {}, mttr_min: {}", num(b), num(r)),
            };
            let _ = writeln!(
                y,
                "  - {{name: {}, processing_s: {p}, load_s: {}, unload_s: {}{f}}}",
                m.name,
                num(m.load_s),
                num(m.unload_s)
            );
        }
        if self.buffers.is_empty() {
            let _ = writeln!(y, "buffers: []");
        } else {
            let _ = writeln!(y, "buffers:");
        }
        for b in &self.buffers {
            if b.initial.is_empty() {
                let _ = writeln!(y, "  - {{capacity: {}}}", b.capacity);
            } else {
                let init = b
                    .initial
                    .iter()
                    .map(|(n, k)| format!("{n}: {k}"))
                    .collect::<Vec<_>>()
                    .join(", ");
                let _ = writeln!(y, "  - {{capacity: {}, initial: {{{init}}}}}", b.capacity);
            }
        }
        let _ = writeln!(y, "products:");
        for (n, r) in &self.products {
            let _ = writeln!(y, "  - {{name: {n}, route: [{}]}}", r.join(", "));
        }
        let _ = writeln!(
            y,
            "demand: {{process: {}, rate_per_h: {}, mix: [{}]}}",
            self.process,
            num(self.rate_per_h),
            list(&self.mix)
        );
        if let Some((ppl, d, s)) = &self.reward {
            let _ = writeln!(
                y,
                "reward: {{ppl: {}, delay: [{}], surfeit: [{}]}}",
                num(*ppl),
                list(d),
                list(s)
            );
        }
        if let Some(b) = &self.bottleneck {
            let _ = writeln!(y, "bottleneck: {b}");
        }
        y
    }

    pub fn build(&self) -> Arc<Line> {
        line(&self.to_yaml())
    }
}

// ----- random valid lines -----

/// Small random valid lines in (and around) the paper's ranges: 1-5
/// machines, 1-3 types on random routes that skip machines, small buffers
/// (so blocking happens), optional failures with short MTBF (so short
/// horizons still see some), per-type times, initial parts, named
/// bottlenecks, both demand processes, travel 0-10 s, horizons of 0.1-0.6 h.
pub fn arb_line_def() -> impl Strategy<Value = LineDef> {
    (1usize..=5, 1usize..=3, 1u32..=4, any::<u64>()).prop_map(|(m, n_l, robots, seed)| {
        use rand::{Rng, SeedableRng};
        let mut g = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mnames: Vec<String> = (1..=m).map(|j| format!("S{j}")).collect();
        let pnames: Vec<String> = (1..=n_l).map(|l| format!("P{l}")).collect();
        // Routes: first and last machine always, middle ones at random, and
        // each middle machine on at least one route.
        let mut on = vec![vec![false; m]; n_l];
        for r in on.iter_mut() {
            r[0] = true;
            r[m - 1] = true;
            for x in r.iter_mut().take(m - 1).skip(1) {
                *x = g.random_bool(0.6);
            }
        }
        for j in 1..m.saturating_sub(1) {
            if !on.iter().any(|r| r[j]) {
                on[g.random_range(0..n_l)][j] = true;
            }
        }
        let machines = (0..m)
            .map(|j| {
                let processing = if n_l > 1 && g.random_bool(0.3) {
                    Proc::PerType(
                        (0..n_l)
                            .filter(|&l| on[l][j])
                            .map(|l| (pnames[l].clone(), g.random_range(10..=90) as f64))
                            .collect(),
                    )
                } else {
                    Proc::All(g.random_range(10..=90) as f64)
                };
                let fail = g.random_bool(0.6).then(|| {
                    (
                        g.random_range(2..=25) as f64,
                        g.random_range(1..=12) as f64 / 2.0,
                    )
                });
                MachineDef {
                    name: mnames[j].clone(),
                    processing,
                    load_s: g.random_range(1..=25) as f64,
                    unload_s: g.random_range(1..=25) as f64,
                    fail,
                }
            })
            .collect();
        let buffers = (0..m.saturating_sub(1))
            .map(|b| {
                let capacity = g.random_range(1..=6);
                let mut left = capacity;
                let mut initial = vec![];
                for l in 0..n_l {
                    if on[l][b + 1] && left > 0 && g.random_bool(0.3) {
                        let k = g.random_range(1..=left.min(3));
                        left -= k;
                        initial.push((pnames[l].clone(), k));
                    }
                }
                BufferDef { capacity, initial }
            })
            .collect();
        let products = (0..n_l)
            .map(|l| {
                let route = (0..m)
                    .filter(|&j| on[l][j])
                    .map(|j| mnames[j].clone())
                    .collect();
                (pnames[l].clone(), route)
            })
            .collect();
        let start = g.random_bool(0.5).then(|| {
            (0..robots)
                .map(|_| mnames[g.random_range(0..m)].clone())
                .collect()
        });
        let mut mix: Vec<f64> = (0..n_l).map(|_| g.random_range(0..=3) as f64).collect();
        if mix.iter().all(|&x| x == 0.0) {
            mix[0] = 1.0;
        }
        let reward = g.random_bool(0.5).then(|| {
            (
                g.random_range(0..=2) as f64,
                (0..n_l).map(|_| g.random_range(0..=2) as f64).collect(),
                (0..n_l).map(|_| g.random_range(0..=1) as f64).collect(),
            )
        });
        LineDef {
            name: format!("random-{seed:x}"),
            horizon_h: g.random_range(1..=6) as f64 / 10.0,
            travel_s: g.random_range(0..=10) as f64,
            robots,
            start,
            machines,
            buffers,
            products,
            process: if g.random_bool(0.7) {
                "poisson".into()
            } else {
                "deterministic".into()
            },
            rate_per_h: g.random_range(10..=120) as f64,
            mix,
            reward,
            bottleneck: g
                .random_bool(0.3)
                .then(|| mnames[g.random_range(0..m)].clone()),
        }
    })
}

// ----- snapshots -----

/// An owned copy of everything observable about the simulator's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub time_s: f64,
    pub machines: Vec<MachineState>,
    pub buffer_parts: Vec<u32>,
    pub buffer_free: Vec<u32>,
    pub buffer_contents: Vec<Vec<u32>>,
    pub robot_machine: Vec<u32>,
    pub robot_busy: Vec<u8>,
    pub demand: Vec<f64>,
    pub produced: Vec<f64>,
    pub pending: Vec<u32>,
    pub decisions: u64,
    pub done: bool,
    pub ready_since: Vec<f64>,
    pub wip: Vec<f64>,
    pub ppl: f64,
}

pub fn snapshot(sim: &Sim) -> Snapshot {
    let ps = sim.plant_state();
    let line = sim.line();
    Snapshot {
        time_s: ps.time_s,
        machines: ps.machines.to_vec(),
        buffer_parts: ps.buffer_parts.to_vec(),
        buffer_free: ps.buffer_free.to_vec(),
        buffer_contents: (0..line.n_buffers())
            .map(|b| sim.buffer_contents(b).to_vec())
            .collect(),
        robot_machine: ps.robot_machine.to_vec(),
        robot_busy: ps.robot_busy.to_vec(),
        demand: ps.demand.to_vec(),
        produced: ps.produced.to_vec(),
        pending: sim.pending().to_vec(),
        decisions: sim.decisions(),
        done: sim.done(),
        ready_since: (0..line.n_machines()).map(|j| sim.ready_since(j)).collect(),
        wip: (0..line.n_products()).map(|l| sim.wip(l)).collect(),
        ppl: sim.ppl(),
    }
}

// ----- policies written against the public API -----

/// Robot `r` serves only machine `r` (there must be as many robots as
/// machines, each starting at its own machine, so no robot ever travels):
/// unload and load the lowest-index loadable type, else unload only.
/// Optionally leaves machine `hold.0` alone until time `hold.1`.
pub struct Dedicated {
    pub hold: Option<(usize, f64)>,
}

impl Policy for Dedicated {
    fn name(&self) -> String {
        "dedicated".into()
    }
    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
        let line = sim.line();
        let lp1 = line.n_products() + 1;
        let wait = line.n_actions() - 1;
        let j = robot;
        if let Some((hj, until)) = self.hold {
            if hj == j && sim.time_s() < until {
                return wait;
            }
        }
        (j * lp1..(j + 1) * lp1).find(|&a| mask[a]).unwrap_or(wait)
    }
}

/// Run one episode of `sim` (reset to `seed`) under `policy`, calling
/// `check` after every act and every advance.
pub fn run_checked(sim: &mut Sim, policy: &mut dyn Policy, seed: u64, mut check: impl FnMut(&Sim)) {
    sim.reset(seed);
    policy.reset(seed);
    let mut mask = vec![false; sim.line().n_actions()];
    check(sim);
    while !sim.done() {
        for k in 0..sim.pending().len() {
            let r = sim.pending()[k] as usize;
            sim.action_mask(r, &mut mask);
            let a = policy.decide(sim, r, &mask);
            sim.act(r, a).expect("the policy chose a feasible action");
            check(sim);
        }
        sim.advance();
        check(sim);
    }
}

/// The names of the entries of `dir`, sorted.
pub fn entries(dir: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("list {}: {e}", dir.display()))
        .map(|e| {
            e.expect("a directory entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    v.sort();
    v
}

/// A scratch directory of one test under the system's temporary directory
/// (`fmsched-{kind}-{pid}-{name}`), emptied when made and removed when the
/// test passes; a failing test keeps it (and says where) to be looked at.
/// It reads as the `Path` it names.
pub struct Scratch(std::path::PathBuf);

impl Scratch {
    /// The directory, made (`create`) or left for the code under test to
    /// make.
    pub fn new(kind: &str, name: &str, create: bool) -> Scratch {
        let dir =
            std::env::temp_dir().join(format!("fmsched-{kind}-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        if create {
            std::fs::create_dir_all(&dir).expect("create a scratch directory");
        }
        Scratch(dir)
    }
}

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept for a look: {}", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}
