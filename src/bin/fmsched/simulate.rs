//! `fmsched simulate`: episodes of a line under a rule or a trained policy,
//! in parallel over seeds, summarised with 95% confidence intervals.

use fmsched::eval::{self, RunTimes, Summary};
use fmsched::line::Line;
use fmsched::policy::neural::NeuralPolicy;
use fmsched::policy::rollout::Rollout;
use fmsched::sim::trace::robot_name;
use fmsched::{EpisodeMetrics, Error, Result, Rule, RuleKind, Sim};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Most episodes one run may ask for: the metrics of every episode are kept
/// (about half a KiB each on the case study) so that the statistics are
/// exact and in seed order.
pub(crate) const MAX_EPISODES: u64 = 1_000_000;

#[derive(clap::Args)]
#[command(
    after_help = "Episode i runs with seed S + i (wrapping), so a policy compared with \
another on the same seeds meets the same failures and orders. Results are identical for any \
--threads. The ± figures are half-widths of 95% confidence intervals for the mean over \
episodes from Student's t distribution: t(0.975, n-1) * sd / sqrt(n)."
)]
pub struct SimulateArgs {
    /// The line file (YAML).
    pub line: PathBuf,
    /// A dispatching rule (random, fcfs-backlog, nearest, ow-priority,
    /// min-outgoing-space, nearest-robot, bottleneck-nearest-robot,
    /// shortest-task), the lookahead planner `rollout` over the line's best
    /// rule, or `rollout:RULE[:HORIZON_S[:FUTURES[:WAIT_MARGIN|nowait]]]`
    /// (slow: about a second of CPU per 8-hour shift), or a trained policy
    /// file (*.safetensors).
    #[arg(long, short)]
    pub policy: String,
    /// Number of episodes (shifts).
    #[arg(long, short = 'n', default_value_t = 100,
          value_parser = clap::value_parser!(u64).range(1..=MAX_EPISODES))]
    pub episodes: u64,
    #[command(flatten)]
    pub run: RunArgs,
    /// Write the event trace of the first episode (seed --seed) as JSON
    /// lines: a `start` object naming the line, policy, seed, machines,
    /// robots and products, then one object per event (`t` in seconds,
    /// `kind`: order, failure, repair, decision, travel_start, arrival,
    /// unload_start/end, load_start/end, processing_start/end, into_buffer,
    /// produced, task_end, status, end).
    #[arg(long, value_name = "FILE.jsonl")]
    pub trace: Option<PathBuf>,
    /// Draw the first episode as a Gantt chart (PNG): machines by status,
    /// robots travelling/serving/idle, orders and production per type.
    #[arg(long, value_name = "FILE.png")]
    pub gantt: Option<PathBuf>,
    /// Hours of the shift the Gantt chart shows, from its start [default:
    /// the whole shift].
    #[arg(long, value_name = "HOURS")]
    pub gantt_hours: Option<f64>,
    /// Write one CSV row per episode (seed, satisfaction, attainment, bound,
    /// PPL, reward, decisions, production and demand per type, time shares
    /// per machine and robot).
    #[arg(long, value_name = "FILE.csv")]
    pub episodes_csv: Option<PathBuf>,
}

/// The arguments `simulate`, `compare` and `report` share.
#[derive(clap::Args)]
pub struct RunArgs {
    /// Seed of the first episode.
    #[arg(long, short, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads [default: the available cores].
    #[arg(long, short = 't', value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub threads: Option<u64>,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Never show the progress bar.
    #[arg(long)]
    pub no_progress: bool,
    /// Stop with an error when an episode handles more events than this
    /// (orders, failures, repairs, operation ends, arrivals) before its
    /// shift ends [default: 1e8, twice the most a valid line needs].
    #[arg(long, value_name = "N", default_value_t = fmsched::sim::DEFAULT_EVENT_BUDGET,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_events: u64,
}

/// A policy named on the command line.
pub(crate) enum Choice {
    Rule(RuleKind),
    Neural(NeuralPolicy),
    /// The lookahead planner (`fmsched::policy::rollout`), as configured.
    Rollout(Box<Rollout>),
}

pub(crate) fn known_rules() -> String {
    RuleKind::ALL
        .iter()
        .map(|k| k.name())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The policy named `spec` by the argument `flag` (`--policy`, `--policies`).
pub(crate) fn resolve_policy(spec: &str, line: &Line, flag: &str) -> Result<Choice> {
    if let Some(kind) = RuleKind::from_name(spec) {
        return Ok(Choice::Rule(kind));
    }
    if spec == "rollout" || spec.starts_with("rollout:") {
        return Rollout::from_spec(spec, &Arc::new(line.clone()), flag)
            .map(|p| Choice::Rollout(Box::new(p)));
    }
    let path = Path::new(spec);
    let looks_like_file = spec.ends_with(".safetensors") || path.is_file();
    if !looks_like_file {
        return Err(Error::InvalidArgument {
            name: flag.into(),
            message: format!(
                "unknown policy {spec:?}: not a rule (known rules: {}), not the rollout \
                 planner (rollout) and not a policy file (*.safetensors)",
                known_rules()
            ),
        });
    }
    let policy = NeuralPolicy::load(path)?;
    policy.check_line(line)?;
    if !policy.same_line(line) {
        let m = policy.meta();
        eprintln!(
            "warning: policy {spec} was trained on line {:?} (fingerprint {:016x}), not on \
             this line {:?} (fingerprint {:016x}); it fits the line's dimensions and will run",
            m.line_name,
            m.line_fingerprint,
            line.name,
            line.fingerprint()
        );
    }
    Ok(Choice::Neural(policy))
}

/// A progress bar on stderr that shows itself only once the run has taken
/// more than a second, and only when stderr is a terminal.
struct Progress {
    bar: Option<ProgressBar>,
    start: Instant,
    shown: AtomicBool,
}

impl Progress {
    fn new(len: u64, enabled: bool) -> Progress {
        let bar = enabled.then(|| {
            let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::hidden());
            if let Ok(style) = ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {pos}/{len} episodes, {eta} left",
            ) {
                bar.set_style(style.progress_chars("=> "));
            }
            bar
        });
        Progress {
            bar,
            start: Instant::now(),
            shown: AtomicBool::new(false),
        }
    }
    fn tick(&self) {
        if let Some(bar) = &self.bar {
            bar.inc(1);
            if !self.shown.load(Ordering::Relaxed)
                && self.start.elapsed() > Duration::from_secs(1)
                && !self.shown.swap(true, Ordering::Relaxed)
            {
                bar.set_draw_target(ProgressDrawTarget::stderr());
            }
        }
    }
    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// A finished batch of episodes of one policy.
pub(crate) struct Batch {
    pub metrics: Vec<EpisodeMetrics>,
    pub times: RunTimes,
    pub wall_s: f64,
    pub threads: usize,
}

/// `--episodes` and `--threads` as counts for this machine; the default
/// thread count is the available cores.
pub(crate) fn counts(episodes: u64, threads: Option<u64>) -> Result<(usize, usize)> {
    let episodes = usize::try_from(episodes).map_err(|_| Error::InvalidArgument {
        name: "--episodes".into(),
        message: format!("{episodes} is too large for this machine"),
    })?;
    let threads = match threads {
        Some(t) => usize::try_from(t).unwrap_or(usize::MAX),
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    }
    .min(episodes);
    Ok((episodes, threads))
}

/// Run `episodes` episodes from `seed` of `line` under `choice`.
pub(crate) fn run_batch(
    line: &Arc<Line>,
    choice: &Choice,
    episodes: usize,
    seed: u64,
    threads: usize,
    event_budget: u64,
    show_progress: bool,
) -> Result<Batch> {
    let progress = Progress::new(
        episodes as u64,
        show_progress && std::io::stderr().is_terminal(),
    );
    let tick = || progress.tick();
    let t0 = Instant::now();
    let run = match choice {
        Choice::Rule(kind) => {
            let kind = *kind;
            eval::run_episodes_budgeted(
                line,
                move || Ok(Rule::new(kind)),
                episodes,
                seed,
                threads,
                event_budget,
                &tick,
            )
        }
        Choice::Neural(policy) => eval::run_episodes_budgeted(
            line,
            || Ok(policy.clone()),
            episodes,
            seed,
            threads,
            event_budget,
            &tick,
        ),
        Choice::Rollout(p) => eval::run_episodes_budgeted(
            line,
            || Ok(p.clone()),
            episodes,
            seed,
            threads,
            event_budget,
            &tick,
        ),
    };
    let wall_s = t0.elapsed().as_secs_f64();
    progress.finish();
    let (metrics, times) = run?;
    Ok(Batch {
        metrics,
        times,
        wall_s,
        threads,
    })
}

pub fn run(args: SimulateArgs) -> Result<()> {
    let line = Arc::new(crate::load_line(&args.line)?);
    let choice = resolve_policy(&args.policy, &line, "--policy")?;
    let (episodes, threads) = counts(args.episodes, args.run.threads)?;
    if let Some(h) = args.gantt_hours {
        if !(h.is_finite() && h > 0.0) {
            return Err(Error::InvalidArgument {
                name: "--gantt-hours".into(),
                message: format!("{h} is not a number of hours > 0"),
            });
        }
        if args.gantt.is_none() {
            return Err(Error::InvalidArgument {
                name: "--gantt-hours".into(),
                message: "needs --gantt FILE.png".into(),
            });
        }
    }
    #[cfg(not(feature = "train"))]
    if args.gantt.is_some() {
        return Err(Error::InvalidArgument {
            name: "--gantt".into(),
            message: "this fmsched was built without the default feature `train`, which \
                      brings the plotting library"
                .into(),
        });
    }
    let Batch {
        metrics,
        times,
        wall_s,
        threads,
    } = run_batch(
        &line,
        &choice,
        episodes,
        args.run.seed,
        threads,
        args.run.max_events,
        !args.run.no_progress,
    )?;
    if args.trace.is_some() || args.gantt.is_some() {
        let sim = traced_episode(
            &line,
            &choice,
            args.run.seed,
            args.run.max_events,
            &metrics[0],
        )?;
        if let Some(path) = &args.trace {
            let mut text = serde_json::json!({
                "t": 0.0,
                "kind": "start",
                "line": line.name,
                "line_file": args.line.display().to_string(),
                "policy": args.policy,
                "seed": args.run.seed,
                "horizon_s": line.horizon_s,
                "machines": line.machines.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(),
                "robots": (0..line.n_robots()).map(robot_name).collect::<Vec<_>>(),
                "products": line.products.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(),
            })
            .to_string();
            text.push('\n');
            for e in sim.trace() {
                text.push_str(&e.to_json(&line).to_string());
                text.push('\n');
            }
            eval::write_atomic(path, text.as_bytes())?;
        }
        #[cfg(feature = "train")]
        if let Some(path) = &args.gantt {
            let until = args.gantt_hours.map_or(line.horizon_s, |h| h * 3600.0);
            let title = format!(
                "{} under {}, seed {}: hours 0-{} of {}",
                line.name,
                args.policy,
                args.run.seed,
                crate::check::num(until.min(line.horizon_s) / 3600.0),
                crate::check::num(line.horizon_s / 3600.0)
            );
            fmsched::eval::plot::gantt(path, &line, sim.trace(), until, &title)?;
        }
    }
    if let Some(path) = &args.episodes_csv {
        eval::write_atomic(path, episodes_csv(&line, &metrics).as_bytes())?;
    }
    let summary = Summary::new(&line, &args.policy, args.run.seed, &metrics)
        .with_timing(wall_s, threads, times);
    if summary.bound_failures > 0 {
        eprintln!(
            "warning: the upper-bound LP failed in {} of {} episodes; bound and attainment are \
             over the others",
            summary.bound_failures, summary.episodes
        );
    }
    if args.run.json {
        crate::emit(&(json(&summary, &args.line) + "\n"))
    } else {
        crate::emit(&table(&summary, &line, times))
    }
}

/// Episode `seed` under `choice` again, recording its trace; it must be the
/// episode the batch ran (recording changes nothing), which is checked.
fn traced_episode(
    line: &Arc<Line>,
    choice: &Choice,
    seed: u64,
    event_budget: u64,
    ran: &EpisodeMetrics,
) -> Result<Sim> {
    let mut sim = Sim::new(line.clone(), seed);
    sim.record_trace(true);
    sim.set_event_budget(event_budget);
    let mut mask = Vec::new();
    match choice {
        Choice::Rule(kind) => eval::run_episode(&mut sim, &mut Rule::new(*kind), seed, &mut mask)?,
        Choice::Neural(p) => eval::run_episode(&mut sim, &mut p.clone(), seed, &mut mask)?,
        Choice::Rollout(p) => eval::run_episode(&mut sim, &mut (**p).clone(), seed, &mut mask)?,
    }
    let m = sim.metrics_without_bound();
    if (
        m.decisions,
        m.events,
        &m.produced,
        &m.demand,
        m.reward.to_bits(),
    ) != (
        ran.decisions,
        ran.events,
        &ran.produced,
        &ran.demand,
        ran.reward.to_bits(),
    ) {
        return Err(Error::InvalidArgument {
            name: "--trace".into(),
            message: format!(
                "internal error: the traced episode of seed {seed} differs from the one simulated"
            ),
        });
    }
    Ok(sim)
}

/// One CSV row per episode.
fn episodes_csv(line: &Line, metrics: &[EpisodeMetrics]) -> String {
    use std::fmt::Write as _;
    let mut o =
        String::from("episode,seed,satisfaction,attainment,bound,ppl,reward,decisions,events");
    for what in ["produced", "demand"] {
        for p in &line.products {
            let _ = write!(o, ",{what}_{}", p.name);
        }
    }
    for m in &line.machines {
        for st in [
            "busy",
            "down",
            "starved",
            "blocked",
            "waiting",
            "downtime_s",
        ] {
            let _ = write!(o, ",{}_{st}", m.name);
        }
    }
    for r in 0..line.n_robots() {
        let _ = write!(o, ",{0}_busy,{0}_travel", robot_name(r));
    }
    o.push('\n');
    for (i, m) in metrics.iter().enumerate() {
        let _ = write!(
            o,
            "{},{},{},{},{},{},{},{},{}",
            i,
            m.seed,
            m.satisfaction,
            m.attainment,
            m.bound,
            m.ppl,
            m.reward,
            m.decisions,
            m.events
        );
        for v in m.produced.iter().chain(&m.demand) {
            let _ = write!(o, ",{v}");
        }
        for (t, d) in m.machines.iter().zip(&m.downtime_s) {
            let _ = write!(
                o,
                ",{},{},{},{},{},{d}",
                t.busy, t.down, t.starved, t.blocked, t.waiting
            );
        }
        for r in &m.robots {
            let _ = write!(o, ",{},{}", r.busy, r.travel);
        }
        o.push('\n');
    }
    o
}

fn json(summary: &Summary, line_file: &Path) -> String {
    let mut v = match serde_json::to_value(summary) {
        Ok(v) => v,
        // Serialising plain numbers and strings cannot fail; say so if it did.
        Err(e) => serde_json::json!({ "error": e.to_string() }),
    };
    if let Some(obj) = v.as_object_mut() {
        obj.insert(
            "line_file".into(),
            serde_json::Value::String(line_file.display().to_string()),
        );
        obj.insert(
            "ci".into(),
            serde_json::Value::String(
                "95% half-width, Student t: t(0.975, n-1) * sd / sqrt(n)".into(),
            ),
        );
    }
    v.to_string()
}

pub(crate) fn pm(mean: f64, ci: Option<f64>, decimals: usize) -> String {
    match ci {
        Some(c) => format!("{mean:.decimals$} ± {c:.decimals$}"),
        None => format!("{mean:.decimals$}"),
    }
}

fn table(s: &Summary, line: &Line, times: RunTimes) -> String {
    use std::fmt::Write as _;
    let mut o = String::new();
    let last = s.seed.wrapping_add(s.episodes as u64 - 1);
    let _ = writeln!(
        o,
        "line {}, policy {}, {} episode{} (seeds {}..={}), {} thread{}",
        s.line,
        s.policy,
        s.episodes,
        if s.episodes == 1 { "" } else { "s" },
        s.seed,
        last,
        s.threads.unwrap_or(1),
        if s.threads == Some(1) { "" } else { "s" },
    );
    let _ = writeln!(
        o,
        "means per episode ± half-width of the 95% confidence interval (Student t)\n"
    );
    let _ = writeln!(
        o,
        "  {:<10} {:>18} {:>18} {:>18}",
        "type", "produced", "demand", "satisfied"
    );
    for (l, name) in s.products.iter().enumerate() {
        let _ = writeln!(
            o,
            "  {:<10} {:>18} {:>18} {:>18}",
            name,
            pm(s.produced[l], s.produced_ci95[l], 2),
            pm(s.demand[l], s.demand_ci95[l], 2),
            pm(s.satisfied[l], s.satisfied_ci95[l], 2),
        );
    }
    let stat = |k: &str| {
        s.stats
            .get(k)
            .map_or((f64::NAN, None), |x| (x.mean, x.ci95))
    };
    let (tp, tpc) = stat("total_produced");
    let (ts, tsc) = stat("total_satisfied");
    let (td, tdc) = stat("total_demand");
    let _ = writeln!(
        o,
        "  {:<10} {:>18} {:>18} {:>18}\n",
        "total",
        pm(tp, tpc, 2),
        pm(td, tdc, 2),
        pm(ts, tsc, 2)
    );
    let _ = writeln!(
        o,
        "  satisfaction  {}   (sum min(Y, D) / sum D)",
        pm(s.satisfaction, s.satisfaction_ci95, 4)
    );
    let _ = writeln!(
        o,
        "  bound         {}   (docs/model.md §7, realised downtime and demand)",
        pm(s.bound, s.bound_ci95, 2)
    );
    let _ = writeln!(
        o,
        "  attainment    {}   (satisfied / bound)",
        pm(s.attainment, s.attainment_ci95, 4)
    );
    let _ = writeln!(
        o,
        "  PPL           {}   (units lost at S_sc = {})",
        pm(s.ppl, s.ppl_ci95, 2),
        s.bottleneck
    );
    let _ = writeln!(
        o,
        "  reward        {}   (Eq. 6)",
        pm(s.reward, s.reward_ci95, 1)
    );
    let _ = writeln!(
        o,
        "  decisions     {:.1} per episode, {:.1} events\n",
        s.decisions, s.events
    );
    let _ = writeln!(
        o,
        "  {:<10} {:>7} {:>7} {:>7} {:>7} {:>7}   (mean fractions of time)",
        "machine", "busy", "down", "starved", "blocked", "waiting"
    );
    for (j, m) in s.machines.iter().enumerate() {
        let mark = if j == line.bottleneck { "  S_sc" } else { "" };
        let _ = writeln!(
            o,
            "  {:<10} {:>7.3} {:>7.3} {:>7.3} {:>7.3} {:>7.3}{mark}",
            m.name, m.busy, m.down, m.starved, m.blocked, m.waiting
        );
    }
    let _ = writeln!(o, "\n  {:<10} {:>7} {:>7}", "robot", "busy", "travel");
    for x in &s.robots {
        let _ = writeln!(o, "  {:<10} {:>7.3} {:>7.3}", x.name, x.busy, x.travel);
    }
    let cpu = times.episodes_s + times.metrics_s;
    let _ = writeln!(
        o,
        "\nwall {:.3} s, {} decisions, {:.0} decisions/s ({:.0} per CPU second of simulation alone); \
         CPU: {:.0}% simulating, {:.0}% in the bound LP",
        s.wall_s.unwrap_or(f64::NAN),
        s.total_decisions,
        s.decisions_per_s.unwrap_or(f64::NAN),
        s.sim_decisions_per_s.unwrap_or(f64::NAN),
        100.0 * times.episodes_s / cpu,
        100.0 * times.metrics_s / cpu,
    );
    o
}
