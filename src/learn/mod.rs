//! Learning (feature `train`): the paper's modified MADDPG and its baselines
//! (MADDPG, DDPG, DQN) on candle, CPU only, deterministic for a seed.
//!
//! [`train`] runs episodes of the simulator, stores transitions in a replay,
//! updates the networks, and writes `policy.safetensors` (the actors, read by
//! [`crate::policy::neural`]), `checkpoint.safetensors` (everything needed to
//! resume), `curve.csv` and `curve.png` into an output directory, every file
//! atomically. See `docs/learning.md` for the algorithms and the defaults.

mod agent;
mod checkpoint;
mod curve;
mod ddpg;
mod dqn;
mod hyper;
mod maddpg;
mod nets;
mod pair;
mod replay;
mod segments;
mod trainer;
mod transfer;

pub use hyper::{HyperParams, KEYS as HYPER_KEYS};
pub use trainer::episode_seed;

use crate::env::ObsLayout;
use crate::error::{Error, Result};
use crate::line::Line;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The learning algorithms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Algo {
    /// The paper's: per-robot actors, centralised critics with a parallel
    /// first layer for the demand input (Fig. 4).
    ModifiedMaddpg,
    /// MADDPG: the same without the parallel layer (demand is part of the input).
    Maddpg,
    /// One agent whose actor has one masked head per robot; critic `Q(s, a)`.
    Ddpg,
    /// One Q network for whichever robot is asked (robot one-hot + observation),
    /// double-DQN targets.
    Dqn,
}

impl Algo {
    /// Every algorithm, in the order reports list them.
    pub const ALL: [Algo; 4] = [Algo::ModifiedMaddpg, Algo::Maddpg, Algo::Ddpg, Algo::Dqn];

    /// The algorithm's command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Algo::ModifiedMaddpg => "modified-maddpg",
            Algo::Maddpg => "maddpg",
            Algo::Ddpg => "ddpg",
            Algo::Dqn => "dqn",
        }
    }

    /// Parse an algorithm name.
    pub fn from_name(s: &str) -> Option<Algo> {
        Algo::ALL.into_iter().find(|a| a.name() == s)
    }
}

/// What a training run does.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub algo: Algo,
    /// Total episodes of the run (a resumed run counts the ones already done).
    pub episodes: usize,
    /// Seed of every random stream of the run (weights, exploration, replay
    /// sampling, and the episodes' seeds).
    pub seed: u64,
    /// Observation layout of the actors.
    pub obs: ObsLayout,
    /// Start from the policy in this directory (transfer learning).
    pub init: Option<PathBuf>,
    /// Continue the run whose checkpoint is in the output directory.
    pub resume: bool,
    pub hyper: HyperParams,
}

/// The files a run writes into its output directory.
pub(crate) const OUTPUT_FILES: [&str; 4] = [
    "policy.safetensors",
    "checkpoint.safetensors",
    "curve.csv",
    "curve.png",
];

/// What [`train`] reports after every episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeReport {
    /// 1-based episode number.
    pub episode: usize,
    pub episodes: usize,
    /// Sum of the episode's rewards (Eq. 6, unscaled).
    pub reward: f64,
    pub satisfaction: f64,
    /// Production per product type.
    pub produced: Vec<f64>,
    /// Gradient updates so far in the run.
    pub updates: u64,
    /// Gradient updates per second during this episode.
    pub updates_per_s: f64,
    /// Wall seconds of the run so far.
    pub wall_s: f64,
    /// Mean satisfaction of the greedy policy on the validation seeds, when
    /// it was validated after this episode (`HyperParams::select_every`).
    pub validation: Option<f64>,
    /// Where the run is: an episode has just ended (the figures above are
    /// its own), or the call comes from inside a long step, so that the
    /// callback can cancel there (the figures are then those of the last
    /// episode ended, zero before the first).
    pub phase: TrainPhase,
}

/// What a progress call reports ([`EpisodeReport::phase`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TrainPhase {
    /// An episode has ended (and its validation, if one was due).
    #[default]
    Episode,
    /// Before the first episode, checking the `rollout` demonstrator
    /// against its base rule: `done` of `of` shifts simulated (called
    /// before each).
    Demonstrator { done: usize, of: usize },
    /// Validating the greedy policy after the episode: `done` of `of`
    /// validation shifts finished.
    Validation { done: usize, of: usize },
}

/// The result of a finished run.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    pub episodes_done: usize,
    pub policy_path: PathBuf,
    pub checkpoint_path: PathBuf,
    pub curve_csv: PathBuf,
    pub curve_png: PathBuf,
    /// Tensors copied from `--init` (empty without it).
    pub transferred: Vec<String>,
    /// Gradient updates of the whole run.
    pub updates: u64,
    /// The episode after which the policy in the file was validated best,
    /// and its mean validation satisfaction (`None` without validation).
    pub selected: Option<(usize, f64)>,
}

/// Train, writing `out_dir/{policy.safetensors, checkpoint.safetensors,
/// curve.csv, curve.png}` atomically. `progress` is called after every
/// episode ([`TrainPhase::Episode`]), and from inside every long step: before
/// each shift of the demonstrator check and after each validation shift
/// ([`TrainPhase::Demonstrator`], [`TrainPhase::Validation`]), so that no
/// more than about one shift passes between two calls. Returning false
/// cancels: the files of the episodes done are saved first (nothing is
/// written when no episode has ended), then `Err(Error::Cancelled)` is
/// returned; a validation cut short is not recorded.
pub fn train(
    line: &Arc<Line>,
    opts: &TrainOptions,
    out_dir: &Path,
    progress: &mut dyn FnMut(&EpisodeReport) -> bool,
) -> Result<TrainSummary> {
    // The library never writes the process environment: a host (fms_train
    // from C) may run other threads that read it, and setenv beside them is
    // undefined behaviour on POSIX. candle reads RAYON_NUM_THREADS (and
    // CANDLE_NUM_THREADS) at every matmul, and at these sizes one thread per
    // network is faster (docs/learning.md): the `fmsched` binary sets it in
    // `main` before any thread exists; an embedding host sets it itself.
    if opts.episodes == 0 {
        return Err(Error::arg("episodes", "must be at least 1"));
    }
    if opts.resume && opts.init.is_some() {
        return Err(Error::arg(
            "init",
            "--init starts a new run; it cannot be combined with --resume",
        ));
    }
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir.display(), e))?;
    // Temporary files a killed run left behind (a resumed run is the usual
    // case, but any run writing here may clean them).
    checkpoint::remove_stale_temps(out_dir, &OUTPUT_FILES);
    segments::remove_stale_temps(out_dir);
    // What a call from the demonstrator check reports beside its phase.
    let before_first = EpisodeReport {
        episode: 0,
        episodes: opts.episodes,
        reward: 0.0,
        satisfaction: 0.0,
        produced: Vec::new(),
        updates: 0,
        updates_per_s: 0.0,
        wall_s: 0.0,
        validation: None,
        phase: TrainPhase::Episode,
    };
    let ckpt = out_dir.join("checkpoint.safetensors");
    // A resumed run takes the demonstrator its checkpoint names (no check
    // again), once the header says it is the same run.
    let demo = if opts.resume {
        if !ckpt.exists() {
            return Err(Error::arg(
                "resume",
                format!("{} does not exist: nothing to resume", ckpt.display()),
            ));
        }
        let head = checkpoint::Loaded::read_head(&ckpt, trainer::CHECKPOINT_KEY)?;
        trainer::check_same_run(&head, line, opts.algo, opts.obs, opts.seed, &opts.hyper)?;
        trainer::stored_demonstrator(&head, &opts.hyper)?
    } else {
        trainer::DemoChoice::Check
    };
    let mut t = trainer::Trainer::new_polled(
        line,
        opts.algo,
        opts.obs,
        &opts.hyper,
        opts.seed,
        demo,
        &mut |phase| {
            progress(&EpisodeReport {
                phase,
                ..before_first.clone()
            })
        },
    )?;
    // No demonstration episode is played ahead past the run's end.
    t.planned = opts.episodes;
    let mut transferred = Vec::new();
    if opts.resume {
        t.restore(&ckpt)?;
    } else {
        if let Some(init) = &opts.init {
            transferred = transfer::transfer(t.learner.as_mut(), init)?;
        }
        // A fresh run's segment files are named after it and its starting
        // weights (`--init` changes them), never as those of the checkpoint
        // already in the folder (`--overwrite`): that checkpoint, and the
        // files it names, stay intact until this run's first checkpoint
        // replaces it, so a run stopped before then leaves the old one
        // resumable.
        let old_tag = checkpoint::Loaded::read_head(&ckpt, trainer::CHECKPOINT_KEY)
            .ok()
            .and_then(|c| Some(c.meta.get("segment_tag")?.as_str()?.to_string()));
        t.tag_fresh_run(old_tag.as_deref())?;
    }
    let summary = |t: &trainer::Trainer, transferred: Vec<String>| TrainSummary {
        episodes_done: t.episode,
        policy_path: out_dir.join("policy.safetensors"),
        checkpoint_path: ckpt.clone(),
        curve_csv: out_dir.join("curve.csv"),
        curve_png: out_dir.join("curve.png"),
        transferred,
        updates: t.updates,
        selected: t.selected(),
    };
    // A resumed run's files hold the state it resumes from: a resume with
    // no episode left to train writes nothing (its curve keeps the save
    // times it has).
    let mut saved_at = if opts.resume { t.episode } else { usize::MAX };
    while t.episode < opts.episodes {
        let u0 = t.updates;
        let w0 = t.wall_s();
        let mut row = t.play_episode()?;
        let dt = (row.wall_s - w0).max(1e-9);
        let mut report = EpisodeReport {
            episode: row.episode,
            episodes: opts.episodes,
            reward: row.reward,
            satisfaction: row.satisfaction,
            produced: row.produced.clone(),
            updates: row.updates,
            updates_per_s: (row.updates - u0) as f64 / dt,
            wall_s: row.wall_s,
            validation: None,
            phase: TrainPhase::Episode,
        };
        if t.validation_due() {
            let during = report.clone();
            let started = std::time::Instant::now();
            match t.validate(&mut |phase| {
                progress(&EpisodeReport {
                    phase,
                    ..during.clone()
                })
            }) {
                Ok(v) => {
                    row.set_validation_s(started.elapsed().as_secs_f64());
                    row.validation = Some(v);
                    report.validation = Some(v);
                }
                Err(Error::Cancelled) => {
                    // The episode counts; its validation does not.
                    t.curve.push(row);
                    t.save(out_dir)?;
                    t.wait_saved()?;
                    return Err(Error::Cancelled);
                }
                Err(e) => return Err(e),
            }
        }
        t.curve.push(row);
        if t.episode % opts.hyper.checkpoint_every == 0 || t.episode == opts.episodes {
            t.save(out_dir)?;
            saved_at = t.episode;
        }
        if !progress(&report) {
            if saved_at != t.episode {
                t.save(out_dir)?;
            }
            t.wait_saved()?;
            return Err(Error::Cancelled);
        }
    }
    if saved_at != t.episode {
        t.save(out_dir)?;
    }
    t.wait_saved()?;
    Ok(summary(&t, transferred))
}

#[cfg(test)]
mod tests;

/// Gradient updates in isolation, for the benchmark (`benches/train.rs`):
/// a learner whose replay holds one episode of uniform exploration.
#[doc(hidden)]
pub struct UpdateBench {
    t: trainer::Trainer,
    rng: rand_chacha::ChaCha8Rng,
}

impl UpdateBench {
    /// `algo` on `line` with `hyper`, the replay filled by one episode.
    pub fn new(line: &Arc<Line>, algo: Algo, obs: ObsLayout, hyper: &HyperParams) -> Result<Self> {
        // One demonstration episode at most (none is played ahead beside
        // the measured updates).
        let h = HyperParams {
            warmup: usize::MAX,
            demo_episodes: hyper.demo_episodes.min(1),
            ..hyper.clone()
        };
        let mut t = trainer::Trainer::new(line, algo, obs, &h, 0)?;
        t.run_episode()?;
        Ok(UpdateBench {
            t,
            rng: <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1),
        })
    }

    /// The critics' step alone (forward, backward, Adam) on a freshly
    /// sampled minibatch.
    pub fn critic_step(&mut self) -> Result<()> {
        let b = self.t.replay.sample(self.t.h.batch, &mut self.rng);
        self.t
            .learner
            .critic_step(&b)
            .map(|_| ())
            .map_err(|e| Error::Train(e.to_string()))
    }

    /// Fill the replay ring to its capacity (`replay` records) with copies
    /// of the episode's records, as a long run's ring is: the minibatch
    /// gather then reads rows spread over all of it.
    pub fn fill_replay(&mut self) {
        let r = &mut self.t.replay;
        let have = r.len;
        if have == 0 {
            return;
        }
        let mut rec = Vec::new();
        for i in have..r.cap {
            rec.clear();
            rec.extend_from_slice(r.record(i % have));
            r.push_raw(&rec);
        }
    }

    /// The minibatch gather alone, as the training loop makes it before
    /// every update (into the batch it keeps between updates).
    pub fn gather(&mut self) {
        let t = &mut self.t;
        trainer::fill_batch(
            &t.replay,
            &t.demos,
            &t.h,
            &mut self.rng,
            &mut t.batch,
            t.learner.pool(),
        );
    }

    /// One gradient update on a freshly sampled minibatch.
    pub fn update(&mut self) -> Result<()> {
        let b = self.t.replay.sample(self.t.h.batch, &mut self.rng);
        self.t
            .learner
            .update(&b, &mut self.rng)
            .map(|_| ())
            .map_err(|e| Error::Train(e.to_string()))
    }
}
