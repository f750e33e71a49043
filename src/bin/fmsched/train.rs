//! `fmsched train`: train a policy on a line (modified MADDPG, MADDPG, DDPG
//! or DQN), with a progress bar on stderr, Ctrl-C that stops after saving,
//! `--resume` and `--init` (transfer learning).
//!
//! This module also sets mimalloc as the binary's global allocator when the
//! `train` feature is on: every candle op allocates, and mimalloc makes the
//! small training steps markedly faster and steadier than glibc malloc.

use fmsched::learn::{self, Algo, EpisodeReport, HyperParams, TrainOptions};
use fmsched::{config, Error, ObsLayout, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::Value;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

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
    /// Output directory (policy.safetensors, checkpoint.safetensors,
    /// curve.csv, curve.png).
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
    #[arg(long)]
    pub resume: bool,
    /// Never show the progress bar.
    #[arg(long)]
    pub no_progress: bool,
    /// Hidden layer widths, comma separated [default: 64,64].
    #[arg(long, value_delimiter = ',')]
    pub hidden: Option<Vec<u64>>,
    /// Width of the modified critic's parallel demand layer [default: 64].
    #[arg(long)]
    pub demand_hidden: Option<u64>,
    /// Discount per decision epoch [default: 0.95].
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Actor (and DQN) learning rate [default: 0.0005].
    #[arg(long)]
    pub actor_lr: Option<f64>,
    /// Critic learning rate [default: 0.001].
    #[arg(long)]
    pub critic_lr: Option<f64>,
    /// Soft-update rate of the target networks [default: 0.01].
    #[arg(long)]
    pub tau: Option<f64>,
    /// Minibatch size [default: 128].
    #[arg(long)]
    pub batch: Option<u64>,
    /// Replay capacity in decision epochs [default: 50000].
    #[arg(long)]
    pub replay: Option<u64>,
    /// Decision epochs between gradient updates [default: 4].
    #[arg(long)]
    pub update_every: Option<u64>,
    /// Epochs of uniform exploration before the first update [default: 2000].
    #[arg(long)]
    pub warmup: Option<u64>,
    /// Epsilon (uniform feasible task) at the first episode [default: 0.3].
    #[arg(long)]
    pub eps_start: Option<f64>,
    /// Epsilon after the decay [default: 0.02].
    #[arg(long)]
    pub eps_end: Option<f64>,
    /// Episodes of linear epsilon decay [default: 30].
    #[arg(long)]
    pub eps_episodes: Option<u64>,
    /// Gumbel-softmax temperature [default: 1].
    #[arg(long)]
    pub gumbel_temp: Option<f64>,
    /// Factor on the rewards before learning [default: 0.01].
    #[arg(long)]
    pub reward_scale: Option<f64>,
    /// Seconds per unit of the delay/surfeit cost rates; 0 = per decision
    /// epoch as the simulator's reward [default: 600].
    #[arg(long)]
    pub reward_rate_s: Option<f64>,
    /// Weight of the potential-based shaping term, 0 = off [default: 10].
    #[arg(long)]
    pub shaping: Option<f64>,
    /// Let the learner idle every robot that has a feasible task (true/false)
    /// [default: false: only the last pending robot of an epoch may not wait].
    #[arg(long)]
    pub allow_idle: Option<bool>,
    /// Gradient-norm clip per network, 0 = none [default: 1].
    #[arg(long)]
    pub grad_clip: Option<f64>,
    /// Penalty on squared actor logits [default: 0.001].
    #[arg(long)]
    pub actor_reg: Option<f64>,
    /// Episodes between checkpoints [default: 1].
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    /// Demonstrator of the first episodes: rollout (the planner over the line's
    /// best rule, or that rule where the planner does not beat it),
    /// rollout:RULE, a rule, or none [default: rollout].
    #[arg(long)]
    pub demo: Option<String>,
    /// Episodes driven by the demonstrator [default: 80].
    #[arg(long)]
    pub demo_episodes: Option<u64>,
    /// Fraction of each minibatch from the demonstrations [default: 0.25].
    #[arg(long)]
    pub demo_frac: Option<f64>,
    /// Weight of the imitation term, 0 = off [default: 1].
    #[arg(long)]
    pub bc_weight: Option<f64>,
    /// Episodes between validations of the greedy policy, 0 = never
    /// (the policy file is then the last policy) [default: 1].
    #[arg(long)]
    pub select_every: Option<u64>,
    /// Validation episodes [default: 40].
    #[arg(long)]
    pub select_episodes: Option<u64>,
    /// Mean epochs an exploratory wait is held, 0 = single waits [default: 0].
    #[arg(long)]
    pub wait_hold: Option<f64>,
    /// Steps of the critics' n-step returns [default: 1].
    #[arg(long)]
    pub n_step: Option<u64>,
    /// First validation seed [default: 500000].
    #[arg(long)]
    pub select_seed: Option<u64>,
}

impl TrainArgs {
    fn flags(&self) -> Vec<(&'static str, Value)> {
        let mut v: Vec<(&'static str, Value)> = Vec::new();
        if let Some(b) = self.allow_idle {
            v.push(("no_idle", Value::from(!b)));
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

/// Run `fmsched train`.
pub fn run(args: TrainArgs) -> Result<()> {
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
    let line = Arc::new(config::load_line(&args.line)?);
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
    let bar = ProgressBar::new(opts.episodes as u64);
    if args.no_progress {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} {pos}/{len} episodes  {msg}  [{elapsed_precise} < ETA {eta_precise}]",
        )
        .map_err(|e| Error::Train(format!("progress bar: {e}")))?,
    );
    let mut first = true;
    let mut progress = |r: &EpisodeReport| {
        if first {
            bar.set_position(r.episode.saturating_sub(1) as u64);
            bar.reset_eta();
            first = false;
        }
        bar.set_position(r.episode as u64);
        let val = r
            .validation
            .map_or(String::new(), |v| format!("  validation {v:.4}"));
        bar.set_message(format!(
            "reward {:.0}  satisfaction {:.3}{val}  {:.0} updates/s",
            r.reward, r.satisfaction, r.updates_per_s
        ));
        if args.no_progress {
            eprintln!(
                "episode {}/{}: reward {:.1}, satisfaction {:.4}{}, produced {:?}, {} updates ({:.0}/s), {:.1} s",
                r.episode, r.episodes, r.reward, r.satisfaction, val.replace("  ", ", "), r.produced, r.updates, r.updates_per_s, r.wall_s
            );
        }
        !stop.load(Ordering::SeqCst)
    };
    let result = learn::train(&line, &opts, &args.out, &mut progress);
    bar.finish_and_clear();
    match result {
        Ok(s) => {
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
            text.push_str(&format!(
                "trained {} ({}) on {} for {} episodes, {} updates\npolicy: {}\ncheckpoint: {}\ncurve: {}, {}\n",
                algo.name(),
                obs.name(),
                line.name,
                s.episodes_done,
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
        Err(Error::Cancelled) => {
            eprintln!(
                "stopped: the run is saved in {}; continue it with --resume",
                args.out.display()
            );
            Err(Error::Cancelled)
        }
        Err(e) => Err(e),
    }
}
