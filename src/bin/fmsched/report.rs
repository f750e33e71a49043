//! `fmsched report`: policies over many lines (e.g. the output of
//! `gen-lines`), the study of the paper's section 5.1: per line and policy
//! the attainment (satisfied units over the upper bound, docs/model.md §7), and over
//! all lines the mean attainment and the paired difference against the
//! first policy.

use crate::simulate::{counts, known_rules, resolve_policy, run_batch, RunArgs, MAX_EPISODES};
use fmsched::eval::{Stat, Summary};
use fmsched::{Error, Result, RuleKind};
use serde_json::json;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(clap::Args)]
#[command(
    after_help = "Every policy runs the same episodes (seeds S, S+1, ...) on every line. \
The table shows attainment = satisfied units / upper bound of docs/model.md §7, mean over the episodes \
± the 95% half-width (Student t). The summary rows take each line's mean as one observation: \
the mean over lines with its 95% interval, and the difference against the first policy paired \
by line."
)]
pub struct ReportArgs {
    /// Line files, or directories whose *.yaml files are taken (sorted by name).
    #[arg(required = true)]
    pub lines: Vec<PathBuf>,
    /// Comma-separated policies (rules, `rules` for all of them, rollout, or
    /// *.safetensors files that fit every line); the first is the reference
    /// [default: every rule, fcfs-backlog first].
    #[arg(long, short, value_delimiter = ',')]
    pub policies: Vec<String>,
    /// Episodes per line and policy.
    #[arg(long, short = 'n', default_value_t = 30,
          value_parser = clap::value_parser!(u64).range(1..=MAX_EPISODES))]
    pub episodes: u64,
    // --seed is the seed of the first episode on every line.
    #[command(flatten)]
    pub run: RunArgs,
    /// Also draw the report as a PNG: per policy the mean attainment over
    /// the lines with its 95% interval, and each line's mean as a dot.
    #[arg(long, value_name = "FILE.png")]
    pub png: Option<PathBuf>,
}

/// Refuse `--png` up front when this build cannot draw.
pub(crate) fn can_draw(png: &Option<PathBuf>) -> Result<()> {
    if cfg!(not(feature = "train")) && png.is_some() {
        return Err(Error::InvalidArgument {
            name: "--png".into(),
            message: "this fmsched was built without the default feature `train`, which brings \
                      the plotting library"
                .into(),
        });
    }
    Ok(())
}

fn io(path: &Path, e: std::io::Error) -> Error {
    Error::Io {
        path: path.display().to_string(),
        source: e,
    }
}

/// The line files named by `args`: files as given, directories expanded to
/// their `*.yaml` files in name order.
fn line_files(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in args {
        if p.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| io(p, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.is_file() && f.extension().is_some_and(|x| x == "yaml" || x == "yml"))
                .collect();
            if files.is_empty() {
                return Err(Error::InvalidArgument {
                    name: "LINES".into(),
                    message: format!("directory {} holds no *.yaml line files", p.display()),
                });
            }
            files.sort();
            out.extend(files);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

/// The policies of `--policies`, or every rule with fcfs-backlog first.
pub(crate) fn policy_names(given: &[String]) -> Result<Vec<String>> {
    if given.is_empty() {
        let mut v = vec![RuleKind::FcfsBacklog.name().to_string()];
        v.extend(
            RuleKind::ALL
                .iter()
                .filter(|k| **k != RuleKind::FcfsBacklog)
                .map(|k| k.name().to_string()),
        );
        return Ok(v);
    }
    if let Some(empty) = given.iter().position(|n| n.trim().is_empty()) {
        return Err(Error::InvalidArgument {
            name: "--policies".into(),
            message: format!(
                "entry {} is empty; give rules ({}) or policy files separated by commas",
                empty + 1,
                known_rules()
            ),
        });
    }
    // `rules` stands for every rule, in the order reports list them.
    let mut out = Vec::with_capacity(given.len());
    for n in given {
        if n == "rules" {
            out.extend(RuleKind::ALL.iter().map(|k| k.name().to_string()));
        } else {
            out.push(n.clone());
        }
    }
    Ok(out)
}

pub fn run(args: ReportArgs) -> Result<()> {
    let files = line_files(&args.lines)?;
    can_draw(&args.png)?;
    let names = policy_names(&args.policies)?;
    let (episodes, threads) = counts(args.episodes, args.run.threads)?;
    // Load and check everything before the first episode runs.
    let mut lines = Vec::with_capacity(files.len());
    for f in &files {
        let line = Arc::new(crate::load_line(f)?);
        let choices = names
            .iter()
            .map(|n| resolve_policy(n, &line, "--policies"))
            .collect::<Result<Vec<_>>>()?;
        lines.push((line, choices));
    }
    // summaries[i][k]: line i, policy k.
    let mut summaries: Vec<Vec<Summary>> = Vec::with_capacity(lines.len());
    for (i, (line, choices)) in lines.iter().enumerate() {
        let mut row = Vec::with_capacity(choices.len());
        for (k, c) in choices.iter().enumerate() {
            let b = run_batch(
                line,
                c,
                episodes,
                args.run.seed,
                threads,
                args.run.max_events,
                !args.run.no_progress,
            )?;
            row.push(
                Summary::new(line, &names[k], args.run.seed, &b.metrics)
                    .with_timing(b.wall_s, b.threads, b.times),
            );
        }
        if !args.run.no_progress && std::io::IsTerminal::is_terminal(&std::io::stderr()) {
            eprintln!(
                "line {}/{} done: {}",
                i + 1,
                lines.len(),
                files[i].display()
            );
        }
        summaries.push(row);
    }
    let over_lines: Vec<Stat> = (0..names.len())
        .map(|k| Stat::of(summaries.iter().map(|row| row[k].attainment)))
        .collect();
    let paired: Vec<Stat> = (0..names.len())
        .map(|k| {
            Stat::of(
                summaries
                    .iter()
                    .map(|row| row[k].attainment - row[0].attainment),
            )
        })
        .collect();
    // Lines on which each policy has the highest mean attainment (ties: all).
    let wins: Vec<usize> = (0..names.len())
        .map(|k| {
            summaries
                .iter()
                .filter(|row| {
                    let best = row.iter().map(|s| s.attainment).fold(f64::NAN, f64::max);
                    row[k].attainment == best
                })
                .count()
        })
        .collect();

    #[cfg(feature = "train")]
    if let Some(path) = &args.png {
        let title = format!(
            "attainment on {} line{}, {} episodes each (seeds {}..={})",
            files.len(),
            if files.len() == 1 { "" } else { "s" },
            episodes,
            args.run.seed,
            args.run.seed.wrapping_add(episodes as u64 - 1)
        );
        let per_line: Vec<Vec<f64>> = summaries
            .iter()
            .map(|row| row.iter().map(|s| s.attainment).collect())
            .collect();
        let over: Vec<(f64, Option<f64>)> = over_lines.iter().map(|s| (s.mean, s.ci95)).collect();
        fmsched::eval::plot::report_chart(path, &title, &names, &per_line, &over)?;
    }
    if args.run.json {
        let per_line: Vec<_> = files
            .iter()
            .zip(&summaries)
            .map(|(f, row)| json!({ "line_file": f.display().to_string(), "policies": row }))
            .collect();
        let v = json!({
            "policies": names,
            "reference": names[0],
            "episodes": episodes,
            "seed": args.run.seed,
            "ci": "95% half-width, Student t: t(0.975, n-1) * sd / sqrt(n)",
            "lines": per_line,
            "attainment_over_lines": over_lines,
            "attainment_paired_vs_reference": paired,
            "wins": wins,
        });
        return crate::emit(&(v.to_string() + "\n"));
    }

    let mut o = String::new();
    let _ = writeln!(
        o,
        "Attainment (satisfied units / upper bound, docs/model.md §7) on {} line{}, {} episodes each \
         (seeds {}..={}), mean ± 95% half-width (Student t).\n",
        files.len(),
        if files.len() == 1 { "" } else { "s" },
        episodes,
        args.run.seed,
        args.run.seed.wrapping_add(episodes as u64 - 1)
    );
    let _ = write!(o, "| line | M | robots | types | demand/h |");
    for n in &names {
        let _ = write!(o, " {n} |");
    }
    let _ = write!(o, "\n|---|---:|---:|---:|---:|");
    for _ in &names {
        let _ = write!(o, "---:|");
    }
    let _ = writeln!(o);
    for ((line, _), row) in lines.iter().zip(&summaries) {
        let _ = write!(
            o,
            "| {} | {} | {} | {} | {} |",
            line.name,
            line.n_machines(),
            line.n_robots(),
            line.n_products(),
            line.demand.rate_per_h
        );
        for s in row {
            let _ = write!(
                o,
                " {} |",
                crate::simulate::pm(s.attainment, s.attainment_ci95, 3)
            );
        }
        let _ = writeln!(o);
    }
    let _ = write!(o, "| **mean over lines** | | | | |");
    for s in &over_lines {
        let _ = write!(o, " **{}** |", crate::simulate::pm(s.mean, s.ci95, 3));
    }
    let _ = write!(
        o,
        "\n| paired vs {} (by line) | | | | | reference |",
        names[0]
    );
    for s in paired.iter().skip(1) {
        let cell =
            format!("{:+.3}", s.mean) + &s.ci95.map_or(String::new(), |c| format!(" ± {c:.3}"));
        let _ = write!(o, " {cell} |");
    }
    let _ = write!(o, "\n| lines with the best mean | | | | |");
    for w in &wins {
        let _ = write!(o, " {w} |");
    }
    let _ = writeln!(o);
    crate::emit(&o)
}
