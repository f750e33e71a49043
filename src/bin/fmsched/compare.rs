//! `fmsched compare`: several policies on the same seeds (common random
//! numbers), with paired differences against the first.

use crate::simulate::{counts, pm, resolve_policy, run_batch, RunArgs, MAX_EPISODES};
use fmsched::eval::{self, Stat, Summary};
use fmsched::{EpisodeMetrics, Result};
use serde_json::{json, Value};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args)]
#[command(
    after_help = "Every policy runs the same episodes (seeds S, S+1, ...), so each meets \
the same failures and orders; the differences are paired per episode and their 95% intervals \
(Student t) are much tighter than the policies' own."
)]
pub struct CompareArgs {
    /// The line file (YAML).
    pub line: PathBuf,
    /// Comma-separated policies: rules (`rules` for all of them), rollout, or
    /// *.safetensors files; the first is the reference [default: every rule,
    /// fcfs-backlog first].
    #[arg(long, short, value_delimiter = ',')]
    pub policies: Vec<String>,
    /// Number of episodes (shifts) per policy.
    #[arg(long, short = 'n', default_value_t = 100,
          value_parser = clap::value_parser!(u64).range(1..=MAX_EPISODES))]
    pub episodes: u64,
    #[command(flatten)]
    pub run: RunArgs,
    /// Also draw the comparison as a PNG: satisfaction with its 95% interval
    /// per policy, and production per type against demand.
    #[arg(long, value_name = "FILE.png")]
    pub png: Option<PathBuf>,
}

fn total_satisfied(m: &EpisodeMetrics) -> f64 {
    m.satisfied.iter().sum()
}

/// The paired metrics: name, accessor, decimals in the table.
type Metric = (&'static str, fn(&EpisodeMetrics) -> f64, usize);
const METRICS: [Metric; 4] = [
    ("satisfied", total_satisfied, 2),
    ("satisfaction", |m| m.satisfaction, 4),
    ("attainment", |m| m.attainment, 4),
    ("ppl", |m| m.ppl, 2),
];

pub fn run(args: CompareArgs) -> Result<()> {
    let line = Arc::new(crate::load_line(&args.line)?);
    crate::report::can_draw(&args.png)?;
    let names = crate::report::policy_names(&args.policies)?;
    let choices = names
        .iter()
        .map(|n| resolve_policy(n, &line, "--policies"))
        .collect::<Result<Vec<_>>>()?;
    let (episodes, threads) = counts(args.episodes, args.run.threads)?;
    let mut runs = Vec::with_capacity(choices.len());
    for c in &choices {
        runs.push(run_batch(
            &line,
            c,
            episodes,
            args.run.seed,
            threads,
            args.run.max_events,
            !args.run.no_progress,
        )?);
    }
    let summaries: Vec<Summary> = names
        .iter()
        .zip(&runs)
        .map(|(n, b)| {
            Summary::new(&line, n, args.run.seed, &b.metrics)
                .with_timing(b.wall_s, b.threads, b.times)
        })
        .collect();
    let mut paired: Vec<Vec<Stat>> = Vec::new();
    for b in &runs {
        paired.push(
            METRICS
                .iter()
                .map(|(_, f, _)| eval::paired(&b.metrics, &runs[0].metrics, f))
                .collect::<Result<Vec<_>>>()?,
        );
    }

    #[cfg(feature = "train")]
    if let Some(path) = &args.png {
        let title = format!(
            "{}: {} episodes per policy (seeds {}..={}), the same for every policy",
            line.name,
            episodes,
            args.run.seed,
            args.run.seed.wrapping_add(episodes as u64 - 1)
        );
        fmsched::eval::plot::compare_chart(path, &title, &summaries)?;
    }
    if args.run.json {
        let diffs: Vec<Value> = names
            .iter()
            .zip(&paired)
            .skip(1)
            .map(|(n, stats)| {
                let mut o = serde_json::Map::new();
                o.insert("policy".into(), json!(n));
                o.insert("reference".into(), json!(names[0]));
                for ((k, _, _), s) in METRICS.iter().zip(stats) {
                    o.insert((*k).into(), json!(s));
                }
                Value::Object(o)
            })
            .collect();
        let v = json!({
            "line": line.name,
            "line_file": args.line.display().to_string(),
            "episodes": episodes,
            "seed": args.run.seed,
            "reference": names[0],
            "ci": "95% half-width, Student t: t(0.975, n-1) * sd / sqrt(n)",
            "policies": summaries,
            "paired": diffs,
        });
        return crate::emit(&(v.to_string() + "\n"));
    }

    let mut o = String::new();
    let _ = writeln!(
        o,
        "line {}, {} episodes per policy (seeds {}..={}), same seeds for every policy",
        line.name,
        episodes,
        args.run.seed,
        args.run.seed.wrapping_add(episodes as u64 - 1)
    );
    let _ = writeln!(
        o,
        "means per episode ± half-width of the 95% confidence interval (Student t)\n"
    );
    let width = names.iter().map(|n| n.len()).max().unwrap_or(6).max(6);
    let _ = write!(o, "  {:<width$}", "policy");
    for (k, _, _) in METRICS {
        let _ = write!(o, " {k:>20}");
    }
    let _ = writeln!(o);
    for (n, s) in names.iter().zip(&summaries) {
        let _ = write!(o, "  {n:<width$}");
        for (k, _, d) in METRICS {
            let st = s.stats.get(if k == "satisfied" {
                "total_satisfied"
            } else {
                k
            });
            let cell = st.map_or("-".into(), |x| pm(x.mean, x.ci95, d));
            let _ = write!(o, " {cell:>20}");
        }
        let _ = writeln!(o);
    }
    if names.len() > 1 {
        let _ = writeln!(
            o,
            "\n  paired difference against {} (same episodes):",
            names[0]
        );
        for (n, stats) in names.iter().zip(&paired).skip(1) {
            let _ = write!(o, "  {n:<width$}");
            for ((_, _, d), s) in METRICS.iter().zip(stats) {
                let cell = format!("{:+.d$}", s.mean, d = *d)
                    + &s.ci95
                        .map_or(String::new(), |c| format!(" ± {c:.d$}", d = *d));
                let _ = write!(o, " {cell:>20}");
            }
            let _ = writeln!(o);
        }
    }
    crate::emit(&o)
}
