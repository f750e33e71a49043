//! Running episodes: one at a time, or many in parallel over seeds with the
//! same result for any number of threads; and the statistics of a batch of
//! episodes ([`Summary`]).
//!
//! # Confidence intervals
//!
//! Every `*_ci95` figure is the half-width of a two-sided 95% confidence
//! interval for the mean over episodes, from Student's t distribution:
//! `t(0.975, n - 1) * sd / sqrt(n)` with `sd` the sample standard deviation
//! (divisor `n - 1`). The quantile is exact (to 3 decimals) from a table for
//! `n - 1 <= 30` and from the Cornish-Fisher expansion beyond (error below
//! 1e-4). With a single episode there is no interval: the half-width is
//! `None` (`null` in JSON).

#[cfg(feature = "train")]
pub mod plot;

use crate::error::{Error, Result};
use crate::line::Line;
use crate::policy::{Epoch, Policy};
use crate::sim::{EpisodeMetrics, Sim};
use serde::Serialize;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Run one episode of `sim` (reset to `seed`) under `policy`, which decides
/// each epoch jointly ([`Policy::decide_epoch`]); strict: an infeasible
/// action from the policy is an error.
pub fn run_episode(
    sim: &mut Sim,
    policy: &mut dyn Policy,
    seed: u64,
    mask: &mut Vec<bool>,
) -> Result<()> {
    sim.reset(seed);
    policy.reset(seed);
    mask.resize(sim.line().n_actions(), false);
    while !sim.done() {
        policy.decide_epoch(&mut Epoch::strict(sim, mask))?;
        sim.advance();
    }
    // An episode stopped at its event budget is an error, not a short shift.
    sim.check_events()
}

/// Write `bytes` to `path` atomically and durably: a new temporary file
/// beside it (`.NAME.tmp.PID.N`), written, fsynced, renamed over `path`,
/// then the directory fsynced, so that a crash leaves either the old file
/// or the new one. On any failure the temporary file is removed; one left
/// behind by a killed process is removed when a training run resumes.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// [`write_atomic`] for a file too large to assemble in memory first:
/// `write` streams it into the temporary file (unbuffered: write in large
/// pieces), with the same guarantees.
pub fn write_atomic_with(
    path: &std::path::Path,
    write: impl FnOnce(&mut dyn std::io::Write) -> std::io::Result<()>,
) -> Result<()> {
    write_pending(path, write)?.finish()
}

/// The first half of [`write_atomic_with`]: the temporary file written, not
/// yet flushed to the disk nor renamed. [`Pending::finish`] does the rest
/// (on another thread, if the caller does not need to wait for the disk);
/// dropped unfinished, the temporary file is removed and `path` keeps the
/// file it had.
pub fn write_pending(
    path: &std::path::Path,
    write: impl FnOnce(&mut dyn std::io::Write) -> std::io::Result<()>,
) -> Result<Pending> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(".{name}.tmp.{}.{n}", std::process::id()));
    let mut pending = Pending {
        file: None,
        tmp,
        path: path.to_path_buf(),
        dir,
    };
    let opened = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&pending.tmp);
    let mut f = opened.map_err(|e| Error::io(path.display(), e))?;
    // From here on, dropping `pending` removes the temporary file.
    let written = write(&mut f);
    pending.file = Some(f);
    written.map_err(|e| Error::io(path.display(), e))?;
    Ok(pending)
}

/// A file written by [`write_pending`], waiting to be made durable and
/// renamed into place.
#[derive(Debug)]
pub struct Pending {
    file: Option<std::fs::File>,
    tmp: std::path::PathBuf,
    path: std::path::PathBuf,
    dir: std::path::PathBuf,
}

impl Pending {
    /// The temporary file fsynced, renamed over the target, the directory
    /// fsynced: a crash before the rename leaves the old file, after it the
    /// new one.
    pub fn finish(mut self) -> Result<()> {
        let f = self
            .file
            .take()
            .expect("a pending file is open until finished");
        let result = f.sync_all().and_then(|()| {
            drop(f);
            std::fs::rename(&self.tmp, &self.path)
        });
        match result {
            Ok(()) => {
                // Renamed: nothing left to remove.
                self.tmp.clear();
                // Make the rename durable; a failure here leaves a complete file.
                if let Ok(d) = std::fs::File::open(&self.dir) {
                    let _ = d.sync_all();
                }
                Ok(())
            }
            Err(e) => Err(Error::io(self.path.display(), e)),
        }
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        self.file = None;
        if !self.tmp.as_os_str().is_empty() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Where the time of a batch of episodes went, summed over threads (CPU
/// seconds, not wall time).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RunTimes {
    /// Seconds in [`run_episode`]: the simulation and the policy's decisions.
    pub episodes_s: f64,
    /// Seconds in [`Sim::metrics`], almost all of it the upper-bound LP.
    pub metrics_s: f64,
}

/// Episodes `seed, seed+1, ...` of `line` under policies made by `make`, over
/// `threads` threads. Results come back in seed order, identical for any
/// thread count. `progress` is called after each episode (from any thread).
pub fn run_episodes<P, F>(
    line: &Arc<Line>,
    make: F,
    episodes: usize,
    seed: u64,
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<EpisodeMetrics>>
where
    P: Policy,
    F: Fn() -> Result<P> + Sync,
{
    run_episodes_timed(line, make, episodes, seed, threads, progress).map(|(m, _)| m)
}

/// [`run_episodes`], also returning where the time went.
pub fn run_episodes_timed<P, F>(
    line: &Arc<Line>,
    make: F,
    episodes: usize,
    seed: u64,
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<(Vec<EpisodeMetrics>, RunTimes)>
where
    P: Policy,
    F: Fn() -> Result<P> + Sync,
{
    run_episodes_budgeted(line, make, episodes, seed, threads, 0, progress)
}

/// [`run_episodes_timed`] with every episode's event budget
/// ([`Sim::set_event_budget`]; 0 for the default): an episode that spends
/// it fails the run with [`Error::EventBudget`].
pub fn run_episodes_budgeted<P, F>(
    line: &Arc<Line>,
    make: F,
    episodes: usize,
    seed: u64,
    threads: usize,
    event_budget: u64,
    progress: &(dyn Fn() + Sync),
) -> Result<(Vec<EpisodeMetrics>, RunTimes)>
where
    P: Policy,
    F: Fn() -> Result<P> + Sync,
{
    run_inner(
        line,
        make,
        episodes,
        seed,
        threads,
        event_budget,
        progress,
        None,
    )
}

/// [`run_episodes`] that the calling thread can stop: `poll` is called on
/// the calling thread (never on a worker) each time more episodes have
/// finished, with the count so far, while the workers go on; when it
/// returns false no further episode starts, those running finish, and the
/// run returns [`Error::Cancelled`]. So a host's callback (a training
/// progress callback, Ctrl-C) stays responsive within a long batch.
pub fn run_episodes_polled<P, F>(
    line: &Arc<Line>,
    make: F,
    episodes: usize,
    seed: u64,
    threads: usize,
    poll: &mut dyn FnMut(usize) -> bool,
) -> Result<Vec<EpisodeMetrics>>
where
    P: Policy,
    F: Fn() -> Result<P> + Sync,
{
    run_inner(
        line,
        make,
        episodes,
        seed,
        threads,
        0,
        &|| {},
        Some((poll, POLL_RECHECK)),
    )
    .map(|(m, _)| m)
}

/// How long the calling thread of a polled run sleeps before it looks
/// again without being woken. Every worker wakes it after each episode and
/// when it ends, so this is a safety net, never the pace of the run.
const POLL_RECHECK: std::time::Duration = std::time::Duration::from_millis(100);

/// Counts a worker as ended and wakes the calling thread when dropped, so
/// also when the worker unwinds: the caller waits on this count, not on
/// the threads' handles, which read "finished" only a little after the
/// worker's last wake (a caller that looked in between slept through it).
/// A worker that unwinds also raises `failed`, as one that returns an
/// error does, so that the others stop taking episodes: the panic is
/// passed on once they end.
struct Ended<'a> {
    count: &'a AtomicUsize,
    caller: &'a std::thread::Thread,
    failed: &'a std::sync::atomic::AtomicBool,
}

impl Drop for Ended<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.failed.store(true, Ordering::Relaxed);
        }
        self.count.fetch_add(1, Ordering::Release);
        self.caller.unpark();
    }
}

#[allow(clippy::too_many_arguments)]
fn run_inner<P, F>(
    line: &Arc<Line>,
    make: F,
    episodes: usize,
    seed: u64,
    threads: usize,
    event_budget: u64,
    progress: &(dyn Fn() + Sync),
    poll: Option<(&mut dyn FnMut(usize) -> bool, std::time::Duration)>,
) -> Result<(Vec<EpisodeMetrics>, RunTimes)>
where
    P: Policy,
    F: Fn() -> Result<P> + Sync,
{
    let threads = threads.clamp(1, episodes.max(1));
    let next = AtomicUsize::new(0);
    // Once one thread fails (or the poll cancels) the others stop taking
    // episodes.
    let failed = std::sync::atomic::AtomicBool::new(false);
    let finished = AtomicUsize::new(0);
    let cancelled = std::sync::atomic::AtomicBool::new(false);
    let ended = AtomicUsize::new(0);
    let caller = std::thread::current();
    type Mine = (Vec<(usize, EpisodeMetrics)>, RunTimes);
    let results: Vec<std::thread::Result<Result<Mine>>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| -> Result<Mine> {
                    let _ended = Ended {
                        count: &ended,
                        caller: &caller,
                        failed: &failed,
                    };
                    let run = || -> Result<Mine> {
                        let mut policy = make()?;
                        let mut sim = Sim::new(line.clone(), seed);
                        sim.set_event_budget(event_budget);
                        let mut mask = Vec::new();
                        let mut mine = Vec::new();
                        let mut times = RunTimes::default();
                        loop {
                            if failed.load(Ordering::Relaxed) {
                                break;
                            }
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            if i >= episodes {
                                break;
                            }
                            let s = seed.wrapping_add(i as u64);
                            let t0 = Instant::now();
                            run_episode(&mut sim, &mut policy, s, &mut mask)?;
                            let t1 = Instant::now();
                            mine.push((i, sim.metrics()));
                            times.episodes_s += (t1 - t0).as_secs_f64();
                            times.metrics_s += t1.elapsed().as_secs_f64();
                            progress();
                            finished.fetch_add(1, Ordering::Release);
                            caller.unpark();
                        }
                        Ok((mine, times))
                    };
                    let r = run();
                    if r.is_err() {
                        failed.store(true, Ordering::Relaxed);
                    }
                    r
                })
            })
            .collect();
        if let Some((poll, recheck)) = poll {
            let mut seen = 0;
            loop {
                // Read before the count of episodes, so the last ones are
                // polled before the loop ends.
                let all_ended = ended.load(Ordering::Acquire) == threads;
                let done = finished.load(Ordering::Acquire);
                if done > seen {
                    seen = done;
                    if !cancelled.load(Ordering::Relaxed) && !poll(done) {
                        cancelled.store(true, Ordering::Relaxed);
                        failed.store(true, Ordering::Relaxed);
                    }
                }
                if all_ended {
                    break;
                }
                std::thread::park_timeout(recheck);
            }
        }
        handles.into_iter().map(|h| h.join()).collect()
    });
    // A panic is passed on below; otherwise a cancellation wins.
    if cancelled.load(Ordering::Relaxed) && results.iter().all(|r| r.is_ok()) {
        return Err(Error::Cancelled);
    }
    let mut out: Vec<Option<EpisodeMetrics>> = vec![None; episodes];
    let mut times = RunTimes::default();
    let mut first_err = None;
    for r in results {
        match r {
            Ok(Ok((mine, t))) => {
                times.episodes_s += t.episodes_s;
                times.metrics_s += t.metrics_s;
                for (i, m) in mine {
                    out[i] = Some(m);
                }
            }
            Ok(Err(e)) => {
                first_err.get_or_insert(e);
            }
            // A panic in a policy or the simulator is a bug; pass it on
            // rather than hide it.
            Err(p) => std::panic::resume_unwind(p),
        }
    }
    if let Some(e) = first_err {
        return Err(e);
    }
    let out: Option<Vec<EpisodeMetrics>> = out.into_iter().collect();
    match out {
        Some(out) => Ok((out, times)),
        None => Err(Error::arg(
            "episodes",
            "an episode did not run (internal error)",
        )),
    }
}

/// Quantile `t(0.975, df)` of Student's t distribution: two-sided 95%.
pub fn t975(df: usize) -> f64 {
    // Exact values to 3 decimals for df = 1..=30.
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => TABLE[df - 1],
        _ => {
            // Cornish-Fisher expansion of t around the normal quantile.
            let z: f64 = 1.959_963_984_540_054;
            let n = df as f64;
            let (z3, z5, z7, z9) = (z.powi(3), z.powi(5), z.powi(7), z.powi(9));
            z + (z3 + z) / (4.0 * n)
                + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * n * n)
                + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * n.powi(3))
                + (79.0 * z9 + 776.0 * z7 + 1482.0 * z5 - 1920.0 * z3 - 945.0 * z)
                    / (92160.0 * n.powi(4))
        }
    }
}

/// Mean, sample standard deviation and 95% confidence half-width of a
/// metric over episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    pub mean: f64,
    /// Sample standard deviation (divisor `n - 1`); 0 for one value.
    pub sd: f64,
    /// Half-width of the Student-t 95% interval; `None` for fewer than 2 values.
    pub ci95: Option<f64>,
    /// Number of values (episodes where the metric was defined).
    pub n: usize,
}

impl Stat {
    /// Statistics of the finite values of `xs` (a failed bound LP gives NaN;
    /// such episodes are left out and `n` says how many remained).
    pub fn of(xs: impl IntoIterator<Item = f64>) -> Stat {
        let v: Vec<f64> = xs.into_iter().filter(|x| x.is_finite()).collect();
        let n = v.len();
        if n == 0 {
            return Stat {
                mean: f64::NAN,
                sd: f64::NAN,
                ci95: None,
                n,
            };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        if n == 1 {
            return Stat {
                mean,
                sd: 0.0,
                ci95: None,
                n,
            };
        }
        let ss: f64 = v.iter().map(|x| (x - mean) * (x - mean)).sum();
        let sd = (ss / (n - 1) as f64).sqrt();
        Stat {
            mean,
            sd,
            ci95: Some(t975(n - 1) * sd / (n as f64).sqrt()),
            n,
        }
    }
}

/// Mean fractions of time of one machine over the episodes (they sum to 1).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MachineSummary {
    pub name: String,
    pub busy: f64,
    pub down: f64,
    pub starved: f64,
    pub blocked: f64,
    pub waiting: f64,
    /// Mean downtime per episode, seconds.
    pub downtime_s: f64,
}

/// Mean fractions of time of one robot over the episodes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotSummary {
    /// `R1`, `R2`, ... (robot `r` is `R{r+1}`, as in traces).
    pub name: String,
    pub busy: f64,
    pub travel: f64,
}

/// Statistics of a batch of episodes of one line under one policy. Its JSON
/// form is what `fmsched simulate --json` prints: plain means at the top
/// level (`produced`, `satisfaction`, ...), the 95% half-widths beside them
/// (`*_ci95`), and the full [`Stat`]s under `stats`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// The line's name.
    pub line: String,
    /// The line's fingerprint, hex.
    pub fingerprint: String,
    pub policy: String,
    pub episodes: usize,
    /// Seed of the first episode; episode `i` ran with `seed + i`.
    pub seed: u64,
    /// Product type names, in the order of the per-type lists.
    pub products: Vec<String>,
    /// Name of the slowest critical machine `S_sc`.
    pub bottleneck: String,
    /// Mean units produced per type, `Y_l`.
    pub produced: Vec<f64>,
    pub produced_ci95: Vec<Option<f64>>,
    /// Mean units demanded per type, `D_l`.
    pub demand: Vec<f64>,
    pub demand_ci95: Vec<Option<f64>>,
    /// Mean `min(Y_l, D_l)` per type.
    pub satisfied: Vec<f64>,
    pub satisfied_ci95: Vec<Option<f64>>,
    /// Mean of the episodes' `sum min(Y, D) / sum D`.
    pub satisfaction: f64,
    pub satisfaction_ci95: Option<f64>,
    /// Mean upper bound on satisfied units (docs/model.md §7), over the episodes whose
    /// LP solved (see `bound_failures`).
    pub bound: f64,
    pub bound_ci95: Option<f64>,
    /// Mean of the episodes' satisfied units / bound (each `<= 1`).
    pub attainment: f64,
    pub attainment_ci95: Option<f64>,
    /// Episodes whose bound LP failed (left out of `bound` and `attainment`).
    pub bound_failures: usize,
    /// Mean permanent production loss (Eq. 7), units.
    pub ppl: f64,
    pub ppl_ci95: Option<f64>,
    /// Mean total reward (Eq. 6) per episode.
    pub reward: f64,
    pub reward_ci95: Option<f64>,
    /// Mean decisions per episode.
    pub decisions: f64,
    /// Decisions over all episodes.
    pub total_decisions: u64,
    /// Mean simulated events per episode.
    pub events: f64,
    pub machines: Vec<MachineSummary>,
    pub robots: Vec<RobotSummary>,
    /// Wall time of the run, seconds (set by [`Summary::with_timing`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wall_s: Option<f64>,
    /// `total_decisions / wall_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub decisions_per_s: Option<f64>,
    /// `total_decisions` over the CPU seconds spent in the episodes alone
    /// (without the bound LP), per thread: the simulator's own speed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sim_decisions_per_s: Option<f64>,
    /// Threads used and where the CPU time went.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub threads: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub times: Option<RunTimes>,
    /// Every metric's [`Stat`], by name (`produced.P1`, `satisfaction`, ...).
    pub stats: std::collections::BTreeMap<String, Stat>,
}

impl Summary {
    /// Summarise `metrics` (episodes of `line` under `policy`, first seed
    /// `seed`). An empty slice gives NaN means.
    pub fn new(line: &Line, policy: &str, seed: u64, metrics: &[EpisodeMetrics]) -> Summary {
        let n_l = line.n_products();
        let mut stats = std::collections::BTreeMap::new();
        let mut per_type = |what: &str, get: fn(&EpisodeMetrics) -> &Vec<f64>| {
            let s: Vec<Stat> = (0..n_l)
                .map(|l| {
                    Stat::of(
                        metrics
                            .iter()
                            .map(|m| get(m).get(l).copied().unwrap_or(f64::NAN)),
                    )
                })
                .collect();
            for (l, st) in s.iter().enumerate() {
                stats.insert(format!("{what}.{}", line.products[l].name), *st);
            }
            s
        };
        let produced = per_type("produced", |m| &m.produced);
        let demand = per_type("demand", |m| &m.demand);
        let satisfied = per_type("satisfied", |m| &m.satisfied);
        let mut scalar = |what: &str, get: &dyn Fn(&EpisodeMetrics) -> f64| {
            let s = Stat::of(metrics.iter().map(get));
            stats.insert(what.to_string(), s);
            s
        };
        let satisfaction = scalar("satisfaction", &|m| m.satisfaction);
        let bound = scalar("bound", &|m| m.bound);
        let attainment = scalar("attainment", &|m| m.attainment);
        let ppl = scalar("ppl", &|m| m.ppl);
        let reward = scalar("reward", &|m| m.reward);
        let decisions = scalar("decisions", &|m| m.decisions as f64);
        let events = scalar("events", &|m| m.events as f64);
        scalar("total_produced", &|m| m.produced.iter().sum());
        scalar("total_satisfied", &|m| m.satisfied.iter().sum());
        scalar("total_demand", &|m| m.demand.iter().sum());
        let n = metrics.len() as f64;
        let mean = |f: &dyn Fn(&EpisodeMetrics) -> f64| metrics.iter().map(f).sum::<f64>() / n;
        let machines = line
            .machines
            .iter()
            .enumerate()
            .map(|(j, mc)| {
                let t = |f: fn(&crate::sim::MachineTimes) -> f64| {
                    mean(&|m| m.machines.get(j).map_or(f64::NAN, f))
                };
                MachineSummary {
                    name: mc.name.clone(),
                    busy: t(|x| x.busy),
                    down: t(|x| x.down),
                    starved: t(|x| x.starved),
                    blocked: t(|x| x.blocked),
                    waiting: t(|x| x.waiting),
                    downtime_s: mean(&|m| m.downtime_s.get(j).copied().unwrap_or(f64::NAN)),
                }
            })
            .collect();
        let robots = (0..line.n_robots())
            .map(|r| RobotSummary {
                name: crate::sim::trace::robot_name(r),
                busy: mean(&|m| m.robots.get(r).map_or(f64::NAN, |x| x.busy)),
                travel: mean(&|m| m.robots.get(r).map_or(f64::NAN, |x| x.travel)),
            })
            .collect();
        let means = |s: &[Stat]| s.iter().map(|x| x.mean).collect();
        let cis = |s: &[Stat]| s.iter().map(|x| x.ci95).collect();
        Summary {
            line: line.name.clone(),
            fingerprint: format!("{:016x}", line.fingerprint()),
            policy: policy.to_string(),
            episodes: metrics.len(),
            seed,
            products: line.products.iter().map(|p| p.name.clone()).collect(),
            bottleneck: line.machines[line.bottleneck].name.clone(),
            produced: means(&produced),
            produced_ci95: cis(&produced),
            demand: means(&demand),
            demand_ci95: cis(&demand),
            satisfied: means(&satisfied),
            satisfied_ci95: cis(&satisfied),
            satisfaction: satisfaction.mean,
            satisfaction_ci95: satisfaction.ci95,
            bound: bound.mean,
            bound_ci95: bound.ci95,
            attainment: attainment.mean,
            attainment_ci95: attainment.ci95,
            bound_failures: metrics.len() - bound.n,
            ppl: ppl.mean,
            ppl_ci95: ppl.ci95,
            reward: reward.mean,
            reward_ci95: reward.ci95,
            decisions: decisions.mean,
            total_decisions: metrics.iter().map(|m| m.decisions).sum(),
            events: events.mean,
            machines,
            robots,
            wall_s: None,
            decisions_per_s: None,
            sim_decisions_per_s: None,
            threads: None,
            times: None,
            stats,
        }
    }

    /// Record how long the run took (wall seconds) on how many threads;
    /// sets `decisions_per_s = total_decisions / wall_s`.
    pub fn with_timing(mut self, wall_s: f64, threads: usize, times: RunTimes) -> Summary {
        self.wall_s = Some(wall_s);
        self.decisions_per_s = Some(if wall_s > 0.0 {
            self.total_decisions as f64 / wall_s
        } else {
            f64::NAN
        });
        self.sim_decisions_per_s = Some(if times.episodes_s > 0.0 {
            self.total_decisions as f64 / times.episodes_s
        } else {
            f64::NAN
        });
        self.threads = Some(threads);
        self.times = Some(times);
        self
    }
}

/// The paired difference `a - b` of a metric over episodes that ran with the
/// same seeds (common random numbers: the same failures and orders), so the
/// interval reflects the policies, not the luck of the draws. Errors when
/// the two runs are not over the same seeds.
pub fn paired(
    a: &[EpisodeMetrics],
    b: &[EpisodeMetrics],
    metric: impl Fn(&EpisodeMetrics) -> f64,
) -> Result<Stat> {
    if a.len() != b.len() {
        return Err(crate::error::Error::arg(
            "episodes",
            format!("paired comparison of {} and {} episodes", a.len(), b.len()),
        ));
    }
    if let Some((x, y)) = a.iter().zip(b).find(|(x, y)| x.seed != y.seed) {
        return Err(crate::error::Error::arg(
            "episodes",
            format!(
                "paired comparison needs the same seeds, got {} and {}",
                x.seed, y.seed
            ),
        ));
    }
    Ok(Stat::of(
        a.iter().zip(b).map(|(x, y)| metric(x) - metric(y)),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::rules::{Rule, RuleKind};

    /// A pending file is nowhere under its name until finished, and
    /// dropped unfinished it leaves the old file and no temporary one.
    #[test]
    fn a_pending_file_replaces_the_old_one_only_when_finished() {
        let dir = std::env::temp_dir().join(format!("fmsched-pending-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.bin");
        let entries = || std::fs::read_dir(&dir).unwrap().count();
        write_atomic(&path, b"old").unwrap();
        let p = write_pending(&path, |w| w.write_all(b"new")).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(entries(), 2, "the temporary file beside the old one");
        drop(p);
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(entries(), 1, "no temporary file left");
        let p = write_pending(&path, |w| w.write_all(b"new")).unwrap();
        std::thread::spawn(move || p.finish())
            .join()
            .unwrap()
            .unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        assert_eq!(entries(), 1);
        // A failed write leaves nothing behind either.
        let e = write_pending(&path, |_| Err(std::io::Error::other("disk full"))).unwrap_err();
        assert!(
            e.to_string().contains("f.bin") && e.to_string().contains("disk full"),
            "{e}"
        );
        assert_eq!(entries(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn t_quantiles() {
        assert_eq!(t975(1), 12.706);
        assert_eq!(t975(30), 2.042);
        // Published values: t(0.975, 40) = 2.021, 60: 2.000, 120: 1.980.
        assert!((t975(40) - 2.0211).abs() < 2e-4, "{}", t975(40));
        assert!((t975(60) - 2.0003).abs() < 2e-4, "{}", t975(60));
        assert!((t975(120) - 1.9799).abs() < 2e-4, "{}", t975(120));
        // The expansion meets the table smoothly and tends to the normal.
        assert!(t975(31) < t975(30) && t975(31) > 2.035);
        assert!((t975(1_000_000) - 1.95996).abs() < 1e-4);
        assert!(t975(0).is_nan());
    }

    #[test]
    fn stat_of_known_values() {
        let s = Stat::of([1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.mean, 2.5);
        assert!((s.sd - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let half = 3.182 * s.sd / 2.0;
        assert!((s.ci95.unwrap() - half).abs() < 1e-12);
        let one = Stat::of([7.0]);
        assert_eq!((one.mean, one.sd, one.ci95, one.n), (7.0, 0.0, None, 1));
        let nan = Stat::of([f64::NAN, 1.0, 3.0]);
        assert_eq!((nan.mean, nan.n), (2.0, 2));
        assert!(Stat::of([]).mean.is_nan());
    }

    fn case_study() -> Arc<Line> {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/lines/paper-case-study.yaml"
        );
        Arc::new(crate::config::load_line(path).unwrap())
    }

    #[test]
    fn summary_is_the_same_for_any_thread_count() {
        let line = case_study();
        let make = || Ok(Rule::new(RuleKind::FcfsBacklog));
        let a = run_episodes(&line, make, 6, 11, 1, &|| {}).unwrap();
        let b = run_episodes(&line, make, 6, 11, 3, &|| {}).unwrap();
        assert_eq!(a, b);
        assert_eq!(
            a.iter().map(|m| m.seed).collect::<Vec<_>>(),
            (11..17).collect::<Vec<_>>()
        );
        let s = Summary::new(&line, "fcfs-backlog", 11, &a);
        assert_eq!(s, Summary::new(&line, "fcfs-backlog", 11, &b));
        assert_eq!(s.episodes, 6);
        assert_eq!(s.machines.len(), 4);
        assert_eq!(s.bottleneck, "S1");
        for m in &s.machines {
            let sum = m.busy + m.down + m.starved + m.blocked + m.waiting;
            assert!((sum - 1.0).abs() < 1e-9, "{m:?}");
        }
        let mean_sat: f64 = a.iter().map(|m| m.satisfaction).sum::<f64>() / 6.0;
        assert!((s.satisfaction - mean_sat).abs() < 1e-12);
        assert!(s.satisfaction_ci95.unwrap() > 0.0);
        assert!(s.attainment <= 1.0 + 1e-9 && s.attainment > 0.0);
        let total: u64 = a.iter().map(|m| m.decisions).sum();
        assert_eq!(s.total_decisions, total);
        let t = s.with_timing(2.0, 3, RunTimes::default());
        assert_eq!(t.decisions_per_s, Some(total as f64 / 2.0));
    }

    #[test]
    fn paired_differences_are_tighter_than_unpaired() {
        let line = case_study();
        let fcfs = run_episodes(
            &line,
            || Ok(Rule::new(RuleKind::FcfsBacklog)),
            30,
            1,
            2,
            &|| {},
        )
        .unwrap();
        let random =
            run_episodes(&line, || Ok(Rule::new(RuleKind::Random)), 30, 1, 2, &|| {}).unwrap();
        let total = |m: &EpisodeMetrics| m.satisfied.iter().sum::<f64>();
        let d = paired(&fcfs, &random, total).unwrap();
        let mean_a = Stat::of(fcfs.iter().map(total)).mean;
        let mean_b = Stat::of(random.iter().map(total)).mean;
        assert!((d.mean - (mean_a - mean_b)).abs() < 1e-9);
        // Same failures and orders in each pair: the spread of the
        // difference is below that of either policy alone.
        let sd_a = Stat::of(fcfs.iter().map(total)).sd;
        assert!(d.sd < sd_a, "paired sd {} vs {}", d.sd, sd_a);
        // A policy against itself differs by exactly nothing.
        let zero = paired(&fcfs, &fcfs, total).unwrap();
        assert_eq!((zero.mean, zero.sd), (0.0, 0.0));
        // Other seeds or lengths are refused.
        let other = run_episodes(
            &line,
            || Ok(Rule::new(RuleKind::FcfsBacklog)),
            30,
            2,
            2,
            &|| {},
        )
        .unwrap();
        assert!(paired(&fcfs, &other, total).is_err());
        assert!(paired(&fcfs[..3], &fcfs, total).is_err());
    }

    #[test]
    fn a_failing_policy_is_an_error_not_a_panic() {
        let line = case_study();
        let r = run_episodes(
            &line,
            || -> Result<Rule> { Err(crate::error::Error::arg("policy", "cannot be made")) },
            4,
            0,
            2,
            &|| {},
        );
        assert!(r.is_err());
    }

    /// A polled run ends when its workers end: the calling thread is woken
    /// by the last of them, never left asleep until its recheck. (It used
    /// to wait on the threads' handles, which read "finished" a moment
    /// after the worker's last wake: a look in between slept through the
    /// wake, most validations of a training run took 100 ms longer.) The
    /// recheck here is ten seconds, so a run that sleeps through its end
    /// takes that long where a run of four short shifts takes milliseconds.
    #[test]
    fn a_polled_run_ends_when_its_workers_end() {
        let line = case_study();
        let recheck = std::time::Duration::from_secs(10);
        for threads in [1, 2, 3] {
            for _ in 0..10 {
                let mut polled = Vec::new();
                let started = std::time::Instant::now();
                let (ms, _) = run_inner(
                    &line,
                    || Ok(Rule::new(RuleKind::FcfsBacklog)),
                    4,
                    5,
                    threads,
                    0,
                    &|| {},
                    Some((
                        &mut |done| {
                            polled.push(done);
                            true
                        },
                        recheck,
                    )),
                )
                .unwrap();
                assert!(
                    started.elapsed() < recheck,
                    "{threads} threads: the caller slept through the end of the run"
                );
                assert_eq!(ms.len(), 4);
                assert_eq!(polled.last(), Some(&4), "the last episodes are polled");
                assert!(polled.windows(2).all(|w| w[0] < w[1]), "{polled:?}");
            }
        }
    }

    /// A rule that panics when it starts the shift `at`, counting the
    /// shifts it starts; it takes 5 ms to start any other, so that the
    /// panic hook's time (a backtrace, when `RUST_BACKTRACE` asks for one)
    /// is a few shifts, not the whole run.
    #[derive(Clone)]
    struct PanicsAt {
        rule: Rule,
        at: u64,
        started: Arc<AtomicUsize>,
    }

    impl Policy for PanicsAt {
        fn name(&self) -> String {
            "panics-at".into()
        }
        fn reset(&mut self, seed: u64) {
            self.started.fetch_add(1, Ordering::Relaxed);
            assert_ne!(seed, self.at, "a policy bug, on purpose");
            std::thread::sleep(std::time::Duration::from_millis(5));
            self.rule.reset(seed);
        }
        fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
            self.rule.decide(sim, robot, mask)
        }
    }

    /// A worker whose policy panics stops the others as an error does:
    /// they end after the episode they are in, and the panic reaches the
    /// caller. Before, they played every remaining episode first.
    #[test]
    fn a_panicking_worker_stops_the_others() {
        let line = case_study();
        let (episodes, seed) = (400, 9);
        // Without the stop the other worker starts all 399 others (2 s).
        let started = Arc::new(AtomicUsize::new(0));
        let make = || {
            Ok(PanicsAt {
                rule: Rule::new(RuleKind::FcfsBacklog),
                at: seed,
                started: started.clone(),
            })
        };
        let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            run_inner(&line, make, episodes, seed, 2, 0, &|| {}, None)
        }));
        assert!(run.is_err(), "the panic is passed on");
        let n = started.load(Ordering::Relaxed);
        assert!(n < episodes / 2, "{n} of {episodes} shifts started");
    }
}
