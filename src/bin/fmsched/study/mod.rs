//! `fmsched study`: one YAML spec describes an experiment (lines, demand
//! variants, algorithms, training seeds, evaluation seeds, baselines); the
//! command runs it as independent runs, each written atomically when done
//! (a restart skips those and resumes a training stopped halfway), then
//! writes the tables and figures. `--shard I/N` runs one of N disjoint
//! parts, `fmsched study merge` gathers them, and the merged result is the
//! unsharded one byte for byte (docs/study.md).
//!
//! The study lives in the command line, not the library: it is an
//! orchestration of the library's training and evaluation calls plus file
//! layout, and the Python bindings reach it by running `fmsched study`.

mod aggregate;
mod result;
mod spec;

use crate::simulate::{resolve_policy, run_batch, Choice};
use fmsched::eval::write_atomic;
use fmsched::learn::{self, EpisodeReport, TrainOptions};
use fmsched::policy::neural::NeuralPolicy;
use fmsched::{Error, Result};
use result::{Eval, RunResult};
use spec::{Plan, Run};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

#[derive(clap::Args)]
#[command(
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true,
    after_help = "The spec's fields and the output's layout are in docs/study.md. Runs are \
numbered in the spec's order; shard I of N takes runs I, I+N, I+2N, ... A run already in \
OUT/runs is skipped; a training stopped halfway resumes from its checkpoint in OUT/work."
)]
pub struct StudyArgs {
    #[command(subcommand)]
    pub merge: Option<StudyCommand>,
    /// The study spec (YAML).
    #[arg(required = true)]
    pub spec: Option<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long, short, required = true)]
    pub out: Option<PathBuf>,
    /// Run only part I of N (0-based, e.g. 3/8), or `auto`: from
    /// SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT (a Slurm job array) or
    /// JOB_COMPLETION_INDEX/FMSCHED_SHARDS (a Kubernetes Indexed Job).
    #[arg(long, value_name = "I/N|auto")]
    pub shard: Option<String>,
    /// Print the runs (and which shard takes each) without running them.
    #[arg(long)]
    pub list: bool,
    /// Threads for the evaluation episodes [default: the available cores].
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1024))]
    pub threads: Option<u64>,
}

#[derive(clap::Subcommand)]
pub enum StudyCommand {
    /// Gather the outputs of the shards of one study into one directory and
    /// write its tables and figures.
    Merge(MergeArgs),
}

#[derive(clap::Args)]
pub struct MergeArgs {
    /// The shards' output directories.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// The merged study's directory.
    #[arg(long, short)]
    pub out: PathBuf,
}

pub fn run(args: StudyArgs) -> Result<()> {
    if let Some(StudyCommand::Merge(m)) = args.merge {
        return merge(&m.dirs, &m.out);
    }
    let (Some(spec_path), Some(out)) = (args.spec, args.out) else {
        return Err(arg("SPEC", "give a spec file and --out DIR"));
    };
    let (shard, shards) = match &args.shard {
        Some(s) => spec::parse_shard(s, &|k| std::env::var(k).ok())?,
        None => (0, 1),
    };
    let plan = spec::load(&spec_path)?;
    let mine: Vec<usize> = (0..plan.runs.len())
        .filter(|i| i % shards == shard)
        .collect();
    if args.list {
        let mut text = String::new();
        for (i, r) in plan.runs.iter().enumerate() {
            text.push_str(&format!("{i}\t{}\t{}\n", i % shards, r.id()));
        }
        return crate::emit(&text);
    }
    let threads = match args.threads {
        Some(t) => t as usize,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    prepare(&plan, &out)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        if let Err(e) = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst)) {
            eprintln!("warning: Ctrl-C will not stop the study cleanly: {e}");
        }
    }
    let started = Instant::now();
    let (mut done, mut skipped) = (0, 0);
    for (k, &i) in mine.iter().enumerate() {
        let r = &plan.runs[i];
        let file = out.join("runs").join(format!("{}.json", r.id()));
        if file.is_file() {
            skipped += 1;
            continue;
        }
        let t0 = Instant::now();
        eprintln!("[{}/{}] {}", k + 1, mine.len(), r.id());
        execute(&plan, r, &out, threads, &stop)?;
        done += 1;
        eprintln!(
            "[{}/{}] {} done in {:.1} s",
            k + 1,
            mine.len(),
            r.id(),
            t0.elapsed().as_secs_f64()
        );
    }
    let mut text = format!(
        "study {}: {} of {} runs in this part (shard {shard}/{shards}): {done} run, {skipped} \
         already done, {:.1} s\n",
        plan.spec.name,
        mine.len(),
        plan.runs.len(),
        started.elapsed().as_secs_f64()
    );
    if shards == 1 {
        let written = aggregate::write(&out)?;
        text.push_str(&format!("results in {}:\n", out.display()));
        for w in written {
            text.push_str(&format!("  {w}\n"));
        }
    } else {
        text.push_str(&format!(
            "gather the {shards} parts with: fmsched study merge DIR... --out MERGED\n"
        ));
    }
    crate::emit(&text)
}

fn io(path: &Path, e: std::io::Error) -> Error {
    Error::Io {
        path: path.display().to_string(),
        source: e,
    }
}

/// Invalid input named `name`.
fn arg(name: impl Into<String>, message: impl Into<String>) -> Error {
    Error::InvalidArgument {
        name: name.into(),
        message: message.into(),
    }
}

fn mkdir(p: &Path) -> Result<()> {
    std::fs::create_dir_all(p).map_err(|e| io(p, e))
}

/// Write `bytes` to `path` unless it already holds them; a different
/// content is an error (`what` says what the file is).
fn write_same(path: &Path, bytes: &[u8], what: &str) -> Result<()> {
    match std::fs::read(path) {
        Ok(old) if old == bytes => Ok(()),
        Ok(_) => Err(Error::InvalidArgument {
            name: "--out".into(),
            message: format!(
                "{} holds a different {what}: this directory belongs to another study (or the \
                 spec or a line changed); use another --out",
                path.display()
            ),
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => write_atomic(path, bytes),
        Err(e) => Err(io(path, e)),
    }
}

/// The output's fixed files: the spec, the list of runs, the lines.
fn prepare(plan: &Plan, out: &Path) -> Result<()> {
    for d in ["runs", "lines", "work"] {
        mkdir(&out.join(d))?;
    }
    write_same(&out.join("spec.yaml"), &plan.bytes, "spec.yaml")?;
    let ids: String = plan.runs.iter().map(|r| format!("{}\n", r.id())).collect();
    write_same(&out.join("runs.txt"), ids.as_bytes(), "list of runs")?;
    for l in &plan.lines {
        let p = out.join("lines").join(format!("{}.yaml", l.key));
        write_same(&p, l.yaml.as_bytes(), "line file")?;
    }
    Ok(())
}

fn evaluate(
    plan: &Plan,
    line: usize,
    label: &str,
    choice: &Choice,
    threads: usize,
) -> Result<Eval> {
    let l = &plan.lines[line];
    let ev = &plan.spec.evaluation;
    let arc = Arc::new(l.line.clone());
    let batch = run_batch(
        &arc,
        choice,
        ev.episodes as usize,
        ev.seed,
        threads.min(ev.episodes as usize),
        fmsched::sim::DEFAULT_EVENT_BUDGET,
        false,
    )?;
    Ok(Eval::new(&l.key, label, &l.line, &batch.metrics))
}

fn execute(plan: &Plan, run: &Run, out: &Path, threads: usize, stop: &AtomicBool) -> Result<()> {
    let runs = out.join("runs");
    let t0 = Instant::now();
    let result = match run {
        Run::Baseline { id, line, policy } => {
            let l = &plan.lines[*line];
            let choice = resolve_policy(policy, &l.line, "evaluation.baselines")?;
            let eval = evaluate(plan, *line, policy, &choice, threads)?;
            RunResult::baseline(id, &l.key, policy, eval)
        }
        Run::Train {
            id,
            line,
            algo,
            seed,
            init_label,
            init,
            eval_on,
        } => {
            let l = &plan.lines[*line];
            let t = plan
                .spec
                .training
                .as_ref()
                .expect("training runs need training");
            let work = out.join("work").join(id);
            mkdir(&work)?;
            let resume = work.join("checkpoint.safetensors").is_file();
            let opts = TrainOptions {
                algo: *algo,
                episodes: t.episodes as usize,
                seed: *seed,
                obs: plan.obs,
                init: if resume { None } else { init.clone() },
                resume,
                hyper: plan.hyper.apply(&l.line)?,
            };
            let arc = Arc::new(l.line.clone());
            let mut last = Instant::now();
            let mut progress = |r: &EpisodeReport| {
                // Calls from inside a step (the demonstrator check, a
                // validation) only let Ctrl-C stop the run within a shift.
                let episode_end = r.phase == learn::TrainPhase::Episode;
                if episode_end && (last.elapsed().as_secs_f64() >= 30.0 || r.episode == r.episodes)
                {
                    last = Instant::now();
                    eprintln!(
                        "  {id}: episode {}/{}, reward {:.1}, satisfaction {:.4}",
                        r.episode, r.episodes, r.reward, r.satisfaction
                    );
                }
                !stop.load(Ordering::SeqCst)
            };
            let summary = match learn::train(&arc, &opts, &work, &mut progress) {
                Err(Error::Cancelled) => {
                    eprintln!(
                        "stopped: run {id} is saved in {}; the same command resumes it",
                        work.display()
                    );
                    return Err(Error::Cancelled);
                }
                r => r?,
            };
            let train_s = t0.elapsed().as_secs_f64();
            let csv = work.join("curve.csv");
            let text = std::fs::read_to_string(&csv).map_err(|e| io(&csv, e))?;
            let curve =
                fmsched::eval::plot::CurvePoint::parse_csv(&text, &csv.display().to_string())?;
            let policy_bytes =
                std::fs::read(&summary.policy_path).map_err(|e| io(&summary.policy_path, e))?;
            let policy = NeuralPolicy::load(&summary.policy_path)?;
            let mut evals = Vec::new();
            for &j in eval_on {
                policy.check_line(&plan.lines[j].line)?;
                let choice = Choice::Neural(policy.clone());
                evals.push(evaluate(plan, j, algo.name(), &choice, threads)?);
            }
            write_atomic(
                &runs.join(format!("{id}.policy.safetensors")),
                &policy_bytes,
            )?;
            let timing = serde_json::json!({
                "train_s": train_s,
                "eval_s": t0.elapsed().as_secs_f64() - train_s,
                "updates": summary.updates,
            });
            write_atomic(
                &work.join("timing.json"),
                (timing.to_string() + "\n").as_bytes(),
            )?;
            RunResult::train(
                id,
                &l.key,
                algo.name(),
                *seed,
                init_label,
                &curve,
                summary.selected.map(|(e, _)| e),
                evals,
            )
        }
    };
    let json = serde_json::to_string_pretty(&result)
        .map_err(|e| arg("study", format!("cannot write run {}: {e}", run.id())))?;
    write_atomic(
        &runs.join(format!("{}.json", run.id())),
        (json + "\n").as_bytes(),
    )
}

/// Copy every file of `from/sub` into `to/sub`; a file already there must
/// hold the same bytes.
fn gather(from: &Path, to: &Path, sub: &str) -> Result<usize> {
    let src = from.join(sub);
    let dst = to.join(sub);
    mkdir(&dst)?;
    let mut n = 0;
    let mut entries: Vec<PathBuf> = std::fs::read_dir(&src)
        .map_err(|e| io(&src, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && !p
                    .file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    entries.sort();
    for p in entries {
        let bytes = std::fs::read(&p).map_err(|e| io(&p, e))?;
        let name = p.file_name().expect("a file name");
        write_same(
            &dst.join(name),
            &bytes,
            &format!("{sub} file (from {})", p.display()),
        )?;
        n += 1;
    }
    Ok(n)
}

/// `fmsched study merge DIR... --out OUT`.
fn merge(dirs: &[PathBuf], out: &Path) -> Result<()> {
    let mut spec: Option<(PathBuf, Vec<u8>)> = None;
    for d in dirs {
        let p = d.join("spec.yaml");
        let bytes = std::fs::read(&p).map_err(|e| Error::InvalidArgument {
            name: "DIRS".into(),
            message: format!("{} is not a study's output: {e}", p.display()),
        })?;
        match &spec {
            Some((first, b)) if *b != bytes => {
                return Err(Error::InvalidArgument {
                    name: "DIRS".into(),
                    message: format!(
                        "{} and {} hold different specs: not parts of one study",
                        first.display(),
                        p.display()
                    ),
                })
            }
            Some(_) => {}
            None => spec = Some((p, bytes)),
        }
    }
    let Some((_, bytes)) = spec else {
        return Err(arg("DIRS", "no directories given"));
    };
    mkdir(out)?;
    write_same(&out.join("spec.yaml"), &bytes, "spec.yaml")?;
    let mut runs = 0;
    for d in dirs {
        let list = std::fs::read(d.join("runs.txt")).map_err(|e| io(&d.join("runs.txt"), e))?;
        write_same(&out.join("runs.txt"), &list, "list of runs")?;
        gather(d, out, "lines")?;
        runs += gather(d, out, "runs")?;
        // Timings and checkpoints stay with the parts; the timings are
        // gathered for the record (not part of the result).
        let work = d.join("work");
        if let Ok(rd) = std::fs::read_dir(&work) {
            for e in rd.filter_map(|e| e.ok()) {
                let t = e.path().join("timing.json");
                if let Ok(b) = std::fs::read(&t) {
                    let dst = out.join("work").join(e.file_name());
                    mkdir(&dst)?;
                    write_atomic(&dst.join("timing.json"), &b)?;
                }
            }
        }
    }
    let written = aggregate::write(out)?;
    let mut text = format!(
        "merged {} parts ({runs} run files) into {}:\n",
        dirs.len(),
        out.display()
    );
    for w in written {
        text.push_str(&format!("  {w}\n"));
    }
    crate::emit(&text)
}
