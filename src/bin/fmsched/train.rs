//! `fmsched train`: train a policy on a line (modified MADDPG, MADDPG, DDPG
//! or DQN), with a progress bar on stderr, Ctrl-C that stops after saving,
//! `--resume` and `--init` (transfer learning).
//!
//! This module also sets mimalloc as the binary's global allocator when the
//! `train` feature is on: every candle op allocates, and mimalloc makes the
//! small training steps markedly faster and steadier than glibc malloc.

use fmsched::eval::plot;
use fmsched::learn::{self, Algo, EpisodeReport, HyperParams, TrainOptions};
use fmsched::{Error, Line, ObsLayout, Result, Rule, RuleKind};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::Value;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(clap::Args)]
#[command(
    after_help = "Hyper-parameters: the defaults (docs/learning.md), then the line \
file's `training:` section, then these flags. Training episode e runs on a seed derived from \
--seed and e (never the small consecutive seeds `simulate` uses). Same line, flags and seed \
give the same policy bytes; --resume continues an interrupted run to the same result."
)]
pub struct TrainArgs {
    /// The line file (YAML).
    pub line: PathBuf,
    /// modified-maddpg, maddpg, ddpg or dqn.
    #[arg(long, short, default_value = "modified-maddpg")]
    pub algo: String,
    /// Total episodes (shifts) of the run; a resumed run counts those done.
    #[arg(long, short = 'n', default_value_t = 150,
          value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub episodes: u64,
    /// Seed of every random stream of the run.
    #[arg(long, short, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (policy.safetensors, checkpoint.safetensors and
    /// replay/, curve.csv, curve.png).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Observation layout of the actors: paper, extended or team (extended
    /// plus where the other robots are and when they are free).
    #[arg(long, default_value = "team")]
    pub obs: String,
    /// Start from the policy in this directory (or file): transfer learning.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Continue the run saved in --out.
    #[arg(long, conflicts_with = "overwrite")]
    pub resume: bool,
    /// Replace the run already in --out (without it, or --resume, an --out
    /// that holds a run is refused).
    #[arg(long)]
    pub overwrite: bool,
    /// Never show the progress bar; print progress lines instead (as when
    /// stderr is not a terminal).
    #[arg(long)]
    pub no_progress: bool,
    /// Seconds between progress lines on stderr when there is no progress
    /// bar (stderr not a terminal, or --no-progress); 0 = one line per
    /// episode. The first and last episodes always get one.
    #[arg(long, value_name = "SECONDS", default_value_t = 30.0)]
    pub log_every: f64,
    /// Hidden layer widths, comma separated.
    #[arg(long, value_delimiter = ',')]
    pub hidden: Option<Vec<u64>>,
    /// Width of the modified critic's parallel demand layer.
    #[arg(long)]
    pub demand_hidden: Option<u64>,
    /// Discount per decision epoch.
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Actor (and DQN) learning rate.
    #[arg(long)]
    pub actor_lr: Option<f64>,
    /// Critic learning rate.
    #[arg(long)]
    pub critic_lr: Option<f64>,
    /// Soft-update rate of the target networks.
    #[arg(long)]
    pub tau: Option<f64>,
    /// Minibatch size.
    #[arg(long)]
    pub batch: Option<u64>,
    /// Replay capacity in decision epochs.
    #[arg(long)]
    pub replay: Option<u64>,
    /// Decision epochs between gradient updates.
    #[arg(long)]
    pub update_every: Option<u64>,
    /// Epochs of uniform exploration before the first update.
    #[arg(long)]
    pub warmup: Option<u64>,
    /// Epsilon (uniform feasible task) at the first episode.
    #[arg(long)]
    pub eps_start: Option<f64>,
    /// Epsilon after the decay.
    #[arg(long)]
    pub eps_end: Option<f64>,
    /// Episodes of linear epsilon decay.
    #[arg(long)]
    pub eps_episodes: Option<u64>,
    /// Gumbel-softmax temperature.
    #[arg(long)]
    pub gumbel_temp: Option<f64>,
    /// Factor on the rewards before learning.
    #[arg(long)]
    pub reward_scale: Option<f64>,
    /// Seconds per unit of the delay/surfeit cost rates; 0 = per decision
    /// epoch as the simulator's reward.
    #[arg(long)]
    pub reward_rate_s: Option<f64>,
    /// Weight of the potential-based shaping term, 0 = off.
    #[arg(long)]
    pub shaping: Option<f64>,
    /// Let the learner idle every robot that has a feasible task (true/false;
    /// with false only the last pending robot of an epoch may not wait).
    #[arg(long)]
    pub allow_idle: Option<bool>,
    /// (Modified) MADDPG: one critic for every robot instead of one per
    /// robot (true/false); the critics' cost no longer grows with the
    /// robots (docs/learning.md, "Shared critic").
    #[arg(long)]
    pub shared_critic: Option<bool>,
    /// (Modified) MADDPG: one actor for every robot instead of one per
    /// robot (true/false): parameter sharing, whose policy also seeds
    /// (`--init`) lines with another number of robots (docs/learning.md,
    /// "Shared actors").
    #[arg(long)]
    pub share_actors: Option<bool>,
    /// Gradient-norm clip per network, 0 = none.
    #[arg(long)]
    pub grad_clip: Option<f64>,
    /// Penalty on squared actor logits.
    #[arg(long)]
    pub actor_reg: Option<f64>,
    /// Episodes between checkpoints.
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    /// Demonstrator of the first episodes: rollout (the planner over the line's
    /// best rule, or that rule where the planner does not beat it),
    /// rollout:RULE, a rule, or none.
    #[arg(long)]
    pub demo: Option<String>,
    /// Episodes driven by the demonstrator.
    #[arg(long)]
    pub demo_episodes: Option<u64>,
    /// Fraction of each minibatch from the demonstrations.
    #[arg(long)]
    pub demo_frac: Option<f64>,
    /// Weight of the imitation term, 0 = off.
    #[arg(long)]
    pub bc_weight: Option<f64>,
    /// Episodes between validations of the greedy policy, 0 = never
    /// (the policy file is then the last policy).
    #[arg(long)]
    pub select_every: Option<u64>,
    /// Validation episodes.
    #[arg(long)]
    pub select_episodes: Option<u64>,
    /// Mean epochs an exploratory wait is held, 0 = single waits.
    #[arg(long)]
    pub wait_hold: Option<f64>,
    /// Steps of the critics' n-step returns.
    #[arg(long)]
    pub n_step: Option<u64>,
    /// First validation seed.
    #[arg(long)]
    pub select_seed: Option<u64>,
}

impl TrainArgs {
    fn flags(&self) -> Vec<(&'static str, Value)> {
        let mut v: Vec<(&'static str, Value)> = Vec::new();
        if let Some(b) = self.allow_idle {
            v.push(("no_idle", Value::from(!b)));
        }
        if let Some(b) = self.shared_critic {
            v.push(("shared_critic", Value::from(b)));
        }
        if let Some(b) = self.share_actors {
            v.push(("share_actors", Value::from(b)));
        }
        if let Some(d) = &self.demo {
            v.push(("demo", Value::from(d.clone())));
        }
        if let Some(h) = &self.hidden {
            v.push(("hidden", Value::from(h.clone())));
        }
        let u = [
            ("demand_hidden", self.demand_hidden),
            ("batch", self.batch),
            ("replay", self.replay),
            ("update_every", self.update_every),
            ("warmup", self.warmup),
            ("eps_episodes", self.eps_episodes),
            ("checkpoint_every", self.checkpoint_every),
            ("demo_episodes", self.demo_episodes),
            ("select_every", self.select_every),
            ("select_episodes", self.select_episodes),
            ("select_seed", self.select_seed),
            ("n_step", self.n_step),
        ];
        for (k, x) in u {
            if let Some(x) = x {
                v.push((k, Value::from(x)));
            }
        }
        let f = [
            ("gamma", self.gamma),
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("tau", self.tau),
            ("eps_start", self.eps_start),
            ("eps_end", self.eps_end),
            ("gumbel_temp", self.gumbel_temp),
            ("reward_scale", self.reward_scale),
            ("reward_rate_s", self.reward_rate_s),
            ("shaping", self.shaping),
            ("grad_clip", self.grad_clip),
            ("actor_reg", self.actor_reg),
            ("demo_frac", self.demo_frac),
            ("bc_weight", self.bc_weight),
            ("wait_hold", self.wait_hold),
        ];
        for (k, x) in f {
            if let Some(x) = x {
                if !x.is_finite() {
                    v.push((k, Value::Null));
                } else {
                    v.push((k, Value::from(x)));
                }
            }
        }
        v
    }
}

/// The default of every hyper-parameter flag, by argument id, from the one
/// place that defines them (`HyperParams::default()`).
pub fn hyper_defaults() -> Vec<(&'static str, String)> {
    let h = HyperParams::default();
    let list = |v: &[usize]| {
        v.iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(",")
    };
    vec![
        ("hidden", list(&h.hidden)),
        ("demand_hidden", h.demand_hidden.to_string()),
        ("gamma", h.gamma.to_string()),
        ("actor_lr", h.actor_lr.to_string()),
        ("critic_lr", h.critic_lr.to_string()),
        ("tau", h.tau.to_string()),
        ("batch", h.batch.to_string()),
        ("replay", h.replay.to_string()),
        ("update_every", h.update_every.to_string()),
        ("warmup", h.warmup.to_string()),
        ("eps_start", h.eps_start.to_string()),
        ("eps_end", h.eps_end.to_string()),
        ("eps_episodes", h.eps_episodes.to_string()),
        ("gumbel_temp", h.gumbel_temp.to_string()),
        ("reward_scale", h.reward_scale.to_string()),
        ("reward_rate_s", h.reward_rate_s.to_string()),
        ("shaping", h.shaping.to_string()),
        ("allow_idle", (!h.no_idle).to_string()),
        ("shared_critic", h.shared_critic.to_string()),
        ("share_actors", h.share_actors.to_string()),
        ("grad_clip", h.grad_clip.to_string()),
        ("actor_reg", h.actor_reg.to_string()),
        ("checkpoint_every", h.checkpoint_every.to_string()),
        ("demo", h.demo.clone()),
        ("demo_episodes", h.demo_episodes.to_string()),
        ("demo_frac", h.demo_frac.to_string()),
        ("bc_weight", h.bc_weight.to_string()),
        ("select_every", h.select_every.to_string()),
        ("select_episodes", h.select_episodes.to_string()),
        ("wait_hold", h.wait_hold.to_string()),
        ("n_step", h.n_step.to_string()),
        ("select_seed", h.select_seed.to_string()),
    ]
}

/// `train`'s command with every hyper-parameter's default in its help.
pub fn with_defaults(mut cmd: clap::Command) -> clap::Command {
    for (id, value) in hyper_defaults() {
        cmd = cmd.mut_arg(id, |a| {
            let help = a.get_help().map(|h| h.to_string()).unwrap_or_default();
            a.help(format!("{help} [default: {value}]"))
        });
    }
    cmd
}

/// Files that mark a directory as holding a run.
const RUN_FILES: [&str; 3] = ["checkpoint.safetensors", "policy.safetensors", "curve.csv"];

/// Refuse an --out that holds a run unless --resume or --overwrite says
/// what to do with it.
fn check_out(args: &TrainArgs) -> Result<()> {
    if args.resume || args.overwrite {
        return Ok(());
    }
    let found: Vec<&str> = RUN_FILES
        .iter()
        .copied()
        .filter(|f| args.out.join(f).exists())
        .collect();
    if found.is_empty() {
        return Ok(());
    }
    Err(Error::InvalidArgument {
        name: "--out".into(),
        message: format!(
            "{} already holds a run ({}); continue it with --resume or replace it with --overwrite",
            args.out.display(),
            found.join(", ")
        ),
    })
}

/// A duration as `1h02m`, `3m05s` or `12s`.
fn hms(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    match (s / 3600, s / 60 % 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, m, sec) => format!("{m}m{sec:02}s"),
        (h, m, _) => format!("{h}h{m:02}m"),
    }
}

/// Mean satisfaction of the best rule (random left out) on the validation
/// shifts, for the curve's reference line: (rule, satisfaction). The shifts
/// run on every core (`eval::run_episodes`: the same results, in seed
/// order, for any thread count).
fn best_rule_on_validation(line: &Arc<Line>, h: &HyperParams) -> Result<Option<(String, f64)>> {
    if h.select_every == 0 || h.select_episodes == 0 {
        return Ok(None);
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut best: Option<(String, f64)> = None;
    for kind in RuleKind::ALL.into_iter().filter(|k| *k != RuleKind::Random) {
        let ms = fmsched::eval::run_episodes(
            line,
            || Ok(Rule::new(kind)),
            h.select_episodes,
            h.select_seed,
            threads,
            &|| {},
        )?;
        let sum: f64 = ms.iter().map(|m| m.satisfaction).sum();
        let mean = sum / h.select_episodes as f64;
        if best.as_ref().is_none_or(|(_, b)| mean > *b) {
            best = Some((kind.name().to_string(), mean));
        }
    }
    Ok(best)
}

/// Redraw `curve.png` from `curve.csv` with everything the run knows: the
/// demonstrations, the selected episode and the best rule's validation.
fn redraw_curve(
    args: &TrainArgs,
    line: &Arc<Line>,
    opts: &TrainOptions,
    title: &str,
    selected: Option<usize>,
) -> Result<()> {
    let csv = args.out.join("curve.csv");
    let text = std::fs::read_to_string(&csv).map_err(|e| Error::Io {
        path: csv.display().to_string(),
        source: e,
    })?;
    let points = plot::CurvePoint::parse_csv(&text, &csv.display().to_string())?;
    let h = &opts.hyper;
    let done = points.last().map_or(0, |p| p.episode);
    let notes = plot::CurveNotes {
        demo_episodes: (h.demo != "none" && h.demo_episodes > 0)
            .then_some(h.demo_episodes.min(done)),
        selected: selected.or_else(|| plot::best_validation(&points)),
        reference: best_rule_on_validation(line, h)?.map(|(rule, v)| {
            (
                format!(
                    "best rule ({rule}) on the {} validation shifts",
                    h.select_episodes
                ),
                v,
            )
        }),
    };
    plot::training_curve(&args.out.join("curve.png"), title, &points, &notes)
}

/// Run `fmsched train`.
pub fn run(args: TrainArgs) -> Result<()> {
    if !(args.log_every.is_finite() && args.log_every >= 0.0) {
        return Err(Error::InvalidArgument {
            name: "--log-every".into(),
            message: format!("{} is not a number of seconds >= 0", args.log_every),
        });
    }
    let algo = Algo::from_name(&args.algo).ok_or_else(|| Error::InvalidArgument {
        name: "--algo".into(),
        message: format!(
            "unknown algorithm {:?}; known: modified-maddpg, maddpg, ddpg, dqn",
            args.algo
        ),
    })?;
    let obs = ObsLayout::from_name(&args.obs).ok_or_else(|| Error::InvalidArgument {
        name: "--obs".into(),
        message: format!(
            "unknown layout {:?}; known: paper, extended, team",
            args.obs
        ),
    })?;
    let line = Arc::new(crate::load_line(&args.line)?);
    check_out(&args)?;
    let mut hyper = HyperParams::from_line(&line)?;
    for (k, v) in args.flags() {
        let flag = format!("--{}", k.replace('_', "-"));
        hyper.set(&flag, k, &v)?;
        hyper.validate("training").map_err(|e| match e {
            Error::InvalidArgument { message, .. } => Error::InvalidArgument {
                name: flag.clone(),
                message,
            },
            e => e,
        })?;
    }
    let opts = TrainOptions {
        algo,
        episodes: args.episodes as usize,
        seed: args.seed,
        obs,
        init: args.init.clone(),
        resume: args.resume,
        hyper,
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        if let Err(e) = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst)) {
            eprintln!("warning: Ctrl-C will not stop the run cleanly: {e}");
        }
    }
    // A bar on a terminal; otherwise (a log file, CI, a cluster job) a line
    // at a steady interval.
    let use_bar = !args.no_progress && std::io::stderr().is_terminal();
    let bar = ProgressBar::new(opts.episodes as u64);
    if !use_bar {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    let started = Instant::now();
    let mut last_line: Option<Instant> = None;
    let mut first_episode = 0usize;
    let mut trained = 0usize;
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} {pos}/{len} episodes  {msg}  [{elapsed_precise} < ETA {eta_precise}]",
        )
        .map_err(|e| Error::Train(format!("progress bar: {e}")))?,
    );
    let mut first = true;
    let mut progress = |r: &EpisodeReport| {
        // From inside a long step (the demonstrator check, a validation):
        // say where the run is and let Ctrl-C stop it there.
        match r.phase {
            learn::TrainPhase::Episode => {}
            learn::TrainPhase::Demonstrator { done, of } => {
                bar.set_message(format!("checking the demonstrator: shift {done}/{of}"));
                return !stop.load(Ordering::SeqCst);
            }
            learn::TrainPhase::Validation { done, of } => {
                bar.set_message(format!(
                    "validating after episode {}: {done}/{of} shifts",
                    r.episode
                ));
                return !stop.load(Ordering::SeqCst);
            }
        }
        trained += 1;
        if first {
            bar.set_position(r.episode.saturating_sub(1) as u64);
            bar.reset_eta();
            first = false;
            first_episode = r.episode;
        }
        bar.set_position(r.episode as u64);
        let val = r
            .validation
            .map_or(String::new(), |v| format!("  validation {v:.4}"));
        bar.set_message(format!(
            "reward {:.0}  satisfaction {:.3}{val}  {:.0} updates/s",
            r.reward, r.satisfaction, r.updates_per_s
        ));
        let due = last_line.is_none_or(|t| t.elapsed().as_secs_f64() >= args.log_every)
            || r.episode == r.episodes;
        if !use_bar && due {
            last_line = Some(Instant::now());
            let elapsed = started.elapsed().as_secs_f64();
            let done_here = (r.episode + 1).saturating_sub(first_episode).max(1);
            let left = elapsed / done_here as f64 * r.episodes.saturating_sub(r.episode) as f64;
            eprintln!(
                "episode {}/{} ({:.0}%): reward {:.1}, satisfaction {:.4}{}, {} updates ({:.0}/s), {} elapsed, about {} left",
                r.episode,
                r.episodes,
                100.0 * r.episode as f64 / r.episodes.max(1) as f64,
                r.reward,
                r.satisfaction,
                val.replace("  ", ", "),
                r.updates,
                r.updates_per_s,
                hms(elapsed),
                hms(left)
            );
        }
        !stop.load(Ordering::SeqCst)
    };
    let result = learn::train(&line, &opts, &args.out, &mut progress);
    bar.finish_and_clear();
    let title = format!("{} on {}", algo.name(), line.name);
    match result {
        Ok(s) if trained == 0 => {
            // --resume with no episodes left: the files are as they were.
            crate::emit(&format!(
                "nothing trained: the run in {} has already done {} episodes, and --episodes {} \
                 asks for no more; give a larger --episodes to continue it\n",
                args.out.display(),
                s.episodes_done,
                opts.episodes
            ))
        }
        Ok(s) => {
            redraw_curve(&args, &line, &opts, &title, s.selected.map(|(e, _)| e))?;
            let mut text = String::new();
            if opts.init.is_some() {
                text.push_str(&format!(
                    "transferred {} tensors from {}:\n",
                    s.transferred.len(),
                    opts.init
                        .as_ref()
                        .map_or(String::new(), |p| p.display().to_string())
                ));
                for t in &s.transferred {
                    text.push_str(&format!("  {t}\n"));
                }
            }
            let from = if opts.resume {
                format!(
                    "episodes {}-{} (resumed after {})",
                    first_episode,
                    s.episodes_done,
                    first_episode.saturating_sub(1)
                )
            } else {
                format!("{} episodes", s.episodes_done)
            };
            text.push_str(&format!(
                "trained {} ({}) on {} for {from}, {} updates\npolicy: {}\ncheckpoint: {}\ncurve: {}, {}\n",
                algo.name(),
                obs.name(),
                line.name,
                s.updates,
                s.policy_path.display(),
                s.checkpoint_path.display(),
                s.curve_csv.display(),
                s.curve_png.display()
            ));
            if let Some((e, v)) = s.selected {
                text.push_str(&format!(
                    "policy selected after episode {e}: mean satisfaction {v:.4} on the {} validation shifts from seed {}\n",
                    opts.hyper.select_episodes, opts.hyper.select_seed
                ));
            }
            crate::emit(&text)
        }
        Err(Error::Cancelled) if !args.out.join("checkpoint.safetensors").exists() => {
            // Stopped in the demonstrator check, before the first episode.
            eprintln!("stopped before the first episode ended: nothing was written");
            Err(Error::Cancelled)
        }
        Err(Error::Cancelled) => {
            if let Err(e) = redraw_curve(&args, &line, &opts, &title, None) {
                eprintln!("warning: curve.png not redrawn: {e}");
            }
            eprintln!(
                "stopped: the run is saved in {}; continue it with --resume",
                args.out.display()
            );
            Err(Error::Cancelled)
        }
        Err(e) => Err(e),
    }
}
