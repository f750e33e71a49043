//! The training loop: episodes of the simulator under the learner's
//! behaviour policy, one replay record per decision epoch, a gradient update
//! every `update_every` epochs, and the files of a run.

use super::agent::{Dims, Learner, Shape};
use super::checkpoint::{rng_from, rng_state, Loaded, TensorSet};
use super::curve::{self, Phases, Row};
use super::ddpg::Ddpg;
use super::dqn::Dqn;
use super::hyper::HyperParams;
use super::maddpg::Maddpg;
use super::nets::{values, CResult};
use super::pair::Pair;
use super::replay::{Layout, Replay, RowsMut};
use super::segments::{self, RingFiles};
use super::Algo;
use crate::env::{self, ObsLayout};
use crate::error::{Error, Result};
use crate::line::Line;
use crate::policy::neural::{
    policy_bytes, write_policy, ActorKind, NeuralPolicy, PolicyMeta, PolicyTensors,
};
use crate::policy::rollout::Teacher;
use crate::policy::Policy;
use crate::sim::Sim;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Metadata key of checkpoints.
pub(crate) const CHECKPOINT_KEY: &str = "fmsched.checkpoint";

/// Random stream ids under the run's seed.
const STREAM_INIT: u64 = 1;
const STREAM_EXPLORE: u64 = 2;
const STREAM_SAMPLE: u64 = 3;
const STREAM_UPDATE: u64 = 4;

/// The seed of training episode `e` (0-based) of a run seeded `seed`:
/// SplitMix64 of the pair, so training episodes do not run on small
/// consecutive seeds (the range evaluations use).
pub fn episode_seed(seed: u64, e: usize) -> u64 {
    let mut z = seed.wrapping_mul(0xD1B5_4A32_D192_ED03).wrapping_add(
        (e as u64)
            .wrapping_add(1)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn stream(seed: u64, id: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(id);
    r
}

fn ce(e: candle_core::Error) -> Error {
    Error::Train(e.to_string())
}

/// A run in progress.
pub(crate) struct Trainer {
    pub(crate) line: Arc<Line>,
    pub(crate) algo: Algo,
    pub(crate) obs: ObsLayout,
    pub(crate) h: HyperParams,
    pub(crate) dims: Dims,
    pub(crate) seed: u64,
    pub(crate) learner: Box<dyn Learner>,
    pub(crate) replay: Replay,
    /// The demonstrator's records (see `HyperParams::demo`), never
    /// overwritten by the learner's own.
    pub(crate) demos: Replay,
    demo_rule: Option<Box<dyn Policy + Send>>,
    /// What `demo_rule` is, as the checkpoint stores it.
    demo_choice: Option<Teacher>,
    /// The policy of the best validation so far: (mean satisfaction, the
    /// episode after which it was validated, its actor tensors).
    best: Option<(f64, usize, Vec<PolicyTensors>)>,
    rng_explore: ChaCha8Rng,
    rng_sample: ChaCha8Rng,
    rng_update: ChaCha8Rng,
    /// The minibatch of each update, its room kept from one to the next.
    pub(crate) batch: super::replay::Batch,
    /// Episodes done.
    pub(crate) episode: usize,
    pub(crate) updates: u64,
    epochs: u64,
    pub(crate) curve: Vec<Row>,
    /// Wall seconds of earlier sessions of the run.
    wall_before: f64,
    started: Instant,
    sim: Sim,
    /// The demonstrator's simulator (with the demonstrator, on the
    /// demonstration thread while an episode is played ahead).
    demo_sim: Option<Sim>,
    /// The demonstration episode being played ahead.
    pending_demo: Option<PendingDemo>,
    /// Episodes the run will train in all (no episode at or past it is
    /// played ahead); unlimited unless told.
    pub(crate) planned: usize,
    /// The phases of the episode being played, so far.
    phases: Phases,
    /// The last checkpoint's flush to the disk and rename, going on beside
    /// the next episode (see [`Trainer::save`]).
    pub(crate) finishing: Option<std::thread::JoinHandle<Result<()>>>,
    /// The segment files that hold each ring's records (`replay`, then
    /// `demos`) as of the last save or restore (see [`super::segments`]).
    ring_files: [RingFiles; 2],
    /// The tag in the names of the run's segment files
    /// ([`segments::run_tag`], kept by its checkpoint); `None` for a run
    /// resumed from a checkpoint written before runs had tags.
    pub(crate) segment_tag: Option<String>,
}

impl Drop for Trainer {
    fn drop(&mut self) {
        if let Some(p) = self.pending_demo.take() {
            // Stopped at its next epoch; nothing it played is kept.
            p.cancel();
        }
        // The files of a run that ends with an error are in place, or the
        // old ones are, when the trainer is gone.
        let _ = self.wait_saved();
    }
}

/// Who decides an epoch's actions.
enum Behaviour<'a> {
    /// The learner's actors, with exploration.
    Learner(&'a dyn Learner),
    /// The demonstrator (see `HyperParams::demo`).
    Demo(&'a mut (dyn Policy + Send)),
}

/// One episode's per-epoch buffers and the running terms of its rewards.
struct Play {
    dims: Dims,
    obs: ObsLayout,
    all_obs: bool,
    demo_flags: Vec<bool>,
    /// Epochs each robot still holds an exploratory wait.
    hold: Vec<u32>,
    s: Vec<f32>,
    d: Vec<f32>,
    obs_now: Vec<f32>,
    obs_rec: Vec<f32>,
    mask_rec: Vec<bool>,
    mask: Vec<bool>,
    act: Vec<usize>,
    feasible: Vec<usize>,
    /// The simulator's reward summed over the episode.
    total: f64,
    t_prev: f64,
    ppl_prev: f64,
    phi_prev: f64,
}

impl Play {
    /// For an episode of `sim`, which has just been reset.
    fn new(
        dims: Dims,
        obs: ObsLayout,
        all_obs: bool,
        sim: &Sim,
        line: &Line,
        h: &HyperParams,
    ) -> Play {
        let (k_n, o_n, a_n) = (dims.k, dims.o, dims.a);
        Play {
            dims,
            obs,
            all_obs,
            demo_flags: vec![false; k_n],
            hold: vec![0; k_n],
            s: vec![0.0; dims.s],
            d: vec![0.0; dims.d],
            obs_now: vec![0.0; k_n * o_n],
            obs_rec: vec![0.0; k_n * o_n],
            mask_rec: vec![false; k_n * a_n],
            mask: vec![false; a_n],
            act: vec![a_n - 1; k_n],
            feasible: Vec::with_capacity(a_n),
            total: 0.0,
            t_prev: sim.time_s(),
            ppl_prev: sim.ppl(),
            phi_prev: potential(sim, line, h),
        }
    }

    /// One decision epoch of `sim` under `who` (exploring with probability
    /// `eps`), then the advance to the next; returns the learning reward of
    /// the epoch and whether the shift ended.
    fn epoch(
        &mut self,
        sim: &mut Sim,
        line: &Line,
        h: &HyperParams,
        who: &mut Behaviour,
        eps: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<(f32, bool)> {
        let (k_n, o_n, a_n) = (self.dims.k, self.dims.o, self.dims.a);
        let wait = a_n - 1;
        sim.global_state(&mut self.s);
        sim.demand_input(&mut self.d);
        for k in 0..k_n {
            if self.all_obs {
                for j in 0..k_n {
                    sim.observe(j, self.obs, &mut self.obs_now[j * o_n..(j + 1) * o_n]);
                }
            } else {
                sim.observe(k, self.obs, &mut self.obs_now[k * o_n..(k + 1) * o_n]);
            }
            let mask = &mut self.mask;
            sim.action_mask(k, mask);
            // Robots decide in index order: one that waits leaves its
            // task to the pending robots after it, so only the last of
            // them is kept from idling.
            let others_after = (k + 1..k_n).any(|r| sim.awaits(r));
            if h.no_idle && !others_after && mask[..wait].iter().any(|&m| m) {
                mask[wait] = false;
            }
            self.obs_rec[k * o_n..(k + 1) * o_n]
                .copy_from_slice(&self.obs_now[k * o_n..(k + 1) * o_n]);
            self.mask_rec[k * a_n..(k + 1) * a_n].copy_from_slice(mask);
            self.act[k] = wait;
            self.demo_flags[k] = false;
            if !sim.awaits(k) {
                continue;
            }
            let feasible = &mut self.feasible;
            feasible.clear();
            feasible.extend((0..wait).filter(|&i| mask[i]));
            let any_task = !feasible.is_empty();
            if mask[wait] {
                // Only when idling is allowed: exploration may wait too.
                feasible.push(wait);
            }
            let a = if !any_task {
                wait
            } else if self.hold[k] > 0 && mask[wait] {
                self.hold[k] -= 1;
                wait
            } else if rng.random::<f64>() < eps {
                let a = feasible[rng.random_range(0..feasible.len())];
                if a == wait && h.wait_hold > 0.0 {
                    // 1 + Geometric(p) extra epochs, mean wait_hold.
                    let p = 1.0 / (1.0 + h.wait_hold);
                    let u: f64 = rng.random::<f64>().max(1e-12);
                    self.hold[k] = (u.ln() / (1.0 - p).ln()).floor().min(1e6) as u32;
                }
                a
            } else {
                match who {
                    Behaviour::Demo(rule) => {
                        // The rule decides on the simulator's own mask; it
                        // never waits while a task is feasible.
                        let mut sim_mask = mask.clone();
                        sim_mask[wait] = true;
                        let a = rule.decide(sim, k, &sim_mask);
                        self.demo_flags[k] = mask[a];
                        a
                    }
                    Behaviour::Learner(l) => {
                        l.act(k, &self.obs_now, mask, true, rng).map_err(ce)?
                    }
                }
            };
            debug_assert!(self.mask[a], "behaviour picked a masked action");
            self.act[k] = sim.act_or_wait(k, a);
        }
        let step = sim.advance();
        self.total += step.reward;
        let r = if h.reward_rate_s > 0.0 {
            let st = sim.plant_state();
            let dt = (step.time_s - self.t_prev) / h.reward_rate_s;
            let w = &line.reward;
            let mut r = -w.ppl * (sim.ppl() - self.ppl_prev);
            for l in 0..line.n_products() {
                let gap = st.demand[l] - st.produced[l];
                r -= w.delay[l] * gap.max(0.0) * dt;
                r += w.surfeit[l] * (-gap).max(0.0) * dt;
            }
            r
        } else {
            step.reward
        };
        let phi = potential(sim, line, h);
        let r = r + h.gamma * if step.done { 0.0 } else { phi } - self.phi_prev;
        self.phi_prev = phi;
        self.t_prev = step.time_s;
        self.ppl_prev = sim.ppl();
        Ok((r as f32, step.done))
    }

    /// Store the epoch just played.
    fn push(&self, replay: &mut Replay, r: f32, done: bool) {
        replay.push(
            &self.s,
            &self.d,
            &self.obs_rec,
            &self.mask_rec,
            &self.act,
            &self.demo_flags,
            r,
            done,
        );
    }
}

/// The shaping potential of `sim`'s current state (see `HyperParams::shaping`).
fn potential(sim: &Sim, line: &Line, h: &HyperParams) -> f64 {
    if h.shaping == 0.0 {
        return 0.0;
    }
    let st = sim.plant_state();
    let mut phi = 0.0;
    for (l, wl) in line.reward.delay.iter().enumerate() {
        let gap = st.demand[l] - st.produced[l] - sim.wip(l);
        phi -= wl * gap.abs();
    }
    h.shaping * phi
}

/// A demonstration episode to play: everything it needs, owned.
struct DemoJob {
    line: Arc<Line>,
    h: HyperParams,
    dims: Dims,
    obs: ObsLayout,
    all_obs: bool,
    seed: u64,
    eps: f64,
    rng: ChaCha8Rng,
    rule: Box<dyn Policy + Send>,
    sim: Sim,
    cancel: Arc<AtomicBool>,
}

/// A demonstration episode played: its records in order.
struct DemoRun {
    records: Replay,
    total: f64,
    satisfaction: f64,
    produced: Vec<f64>,
    /// The exploration stream after the episode.
    rng_after: ChaCha8Rng,
    /// Wall seconds the demonstration thread took to play it.
    play_s: f64,
}

/// What the demonstration thread hands back: the demonstrator and its
/// simulator always (also when the episode failed or was cancelled), and
/// the episode.
struct DemoDone {
    rule: Box<dyn Policy + Send>,
    sim: Sim,
    run: Result<DemoRun>,
}

/// A demonstration episode being played on its thread.
struct PendingDemo {
    episode: usize,
    cancel: Arc<AtomicBool>,
    handle: Ahead,
}

/// Where an episode played ahead is.
enum Ahead {
    Thread(std::thread::JoinHandle<DemoDone>),
    /// Played on the calling thread (no thread could start).
    Done(Box<DemoDone>),
}

impl PendingDemo {
    fn join(self) -> DemoDone {
        match self.handle {
            Ahead::Thread(h) => h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)),
            Ahead::Done(d) => *d,
        }
    }

    /// Stop it at its next epoch and wait; returns the demonstrator.
    fn cancel(self) -> (Box<dyn Policy + Send>, Sim) {
        self.cancel.store(true, Ordering::Relaxed);
        let done = self.join();
        (done.rule, done.sim)
    }
}

impl DemoJob {
    fn play(self) -> DemoDone {
        let DemoJob {
            line,
            h,
            dims,
            obs,
            all_obs,
            seed,
            eps,
            mut rng,
            mut rule,
            mut sim,
            cancel,
        } = self;
        let mut play_it = || -> Result<DemoRun> {
            let started = Instant::now();
            rule.reset(seed);
            sim.reset(seed);
            let lay = replay_layout(dims);
            // One episode's records, in order (the ring never wraps).
            let mut records = Replay::new(lay, usize::MAX, 1, h.gamma);
            let mut play = Play::new(dims, obs, all_obs, &sim, &line, &h);
            while !sim.done() {
                if cancel.load(Ordering::Relaxed) {
                    return Err(Error::Cancelled);
                }
                let mut who = Behaviour::Demo(rule.as_mut());
                let (r, done) = play.epoch(&mut sim, &line, &h, &mut who, eps, &mut rng)?;
                play.push(&mut records, r, done);
            }
            sim.check_events()?;
            let m = sim.metrics_without_bound();
            Ok(DemoRun {
                records,
                total: play.total,
                satisfaction: m.satisfaction,
                produced: m.produced.clone(),
                rng_after: rng.clone(),
                play_s: started.elapsed().as_secs_f64(),
            })
        };
        let run = play_it();
        DemoDone { rule, sim, run }
    }
}

/// The minibatch of an update, into `b` (of `h.batch` rows after it):
/// `demo_frac` of it from the demonstrations (while there are any), the
/// rest from the replay, the replay's rows first. With `pool` the rows are
/// copied on its two threads, half each (the same rows either way: the
/// positions are drawn first, in the same order).
pub(crate) fn fill_batch(
    replay: &Replay,
    demos: &Replay,
    h: &HyperParams,
    rng: &mut ChaCha8Rng,
    b: &mut super::replay::Batch,
    pool: Option<&Pair>,
) {
    let n_demo = if demos.sampleable() > 0 {
        ((h.batch as f64 * h.demo_frac).round() as usize).min(h.batch - 1)
    } else {
        0
    };
    let from_replay = replay.draw(h.batch - n_demo, rng);
    let from_demos = if n_demo > 0 {
        demos.draw(n_demo, rng)
    } else {
        Vec::new()
    };
    b.set_rows(h.batch, replay.lay);
    let rows = b.rows_mut(replay.lay);
    let parts = [(replay, &from_replay[..]), (demos, &from_demos[..])];
    match pool {
        Some(p) if h.batch >= 2 => {
            let half = h.batch / 2;
            let (first, second) = rows.split_at(half);
            let (pa, pb) = split_parts(&parts, half);
            p.join(|| write_parts(&pa, first), || write_parts(&pb, second));
        }
        _ => write_parts(&parts, rows),
    }
}

/// Rows drawn from a ring: the ring and its positions.
type Part<'a> = (&'a Replay, &'a [usize]);

/// `parts`' rows in order into `rows` (as many as there are positions).
fn write_parts(parts: &[Part<'_>], mut rows: RowsMut<'_>) {
    for &(ring, idx) in parts {
        let (these, rest) = rows.split_at(idx.len());
        ring.write_rows(idx, these);
        rows = rest;
    }
}

/// `parts` cut after their first `at` positions: the parts of the first
/// `at` rows and of the rest.
fn split_parts<'a>(parts: &[Part<'a>], at: usize) -> (Vec<Part<'a>>, Vec<Part<'a>>) {
    let (mut first, mut rest) = (Vec::new(), Vec::new());
    let mut left = at;
    for &(ring, idx) in parts {
        let cut = left.min(idx.len());
        first.push((ring, &idx[..cut]));
        rest.push((ring, &idx[cut..]));
        left -= cut;
    }
    (first, rest)
}

/// The replay layout of a learning problem of sizes `dims`.
fn replay_layout(dims: Dims) -> Layout {
    Layout {
        s: dims.s,
        d: dims.d,
        k: dims.k,
        o: dims.o,
        a: dims.a,
    }
}

/// The sizes of `line` under `obs`.
pub(crate) fn dims(line: &Line, obs: ObsLayout) -> Dims {
    Dims {
        k: line.n_robots(),
        o: obs.len(line),
        a: line.n_actions(),
        s: env::state_len(line),
        d: env::demand_len(line),
    }
}

/// Build the learner of `algo` with weights from `rng`.
pub(crate) fn make_learner(
    algo: Algo,
    dims: Dims,
    own: &[usize],
    h: &HyperParams,
    rng: &mut ChaCha8Rng,
) -> CResult<Box<dyn Learner>> {
    Ok(match algo {
        Algo::ModifiedMaddpg => Box::new(Maddpg::new(dims, own, true, h, rng)?),
        Algo::Maddpg => Box::new(Maddpg::new(dims, own, false, h, rng)?),
        Algo::Ddpg => Box::new(Ddpg::new(dims, h, rng)?),
        Algo::Dqn => Box::new(Dqn::new(dims, h, rng)?),
    })
}

impl Trainer {
    /// A fresh run.
    pub(crate) fn new(
        line: &Arc<Line>,
        algo: Algo,
        obs: ObsLayout,
        h: &HyperParams,
        seed: u64,
    ) -> Result<Trainer> {
        Trainer::new_polled(line, algo, obs, h, seed, DemoChoice::Check, &mut |_| true)
    }

    /// [`new`](Trainer::new) with the demonstrator `demo`, asking `poll`
    /// before every shift of the demonstrator check
    /// (`TrainPhase::Demonstrator`) if there is one; `Err(Cancelled)` when
    /// it says stop.
    pub(crate) fn new_polled(
        line: &Arc<Line>,
        algo: Algo,
        obs: ObsLayout,
        h: &HyperParams,
        seed: u64,
        demo: DemoChoice,
        poll: &mut dyn FnMut(super::TrainPhase) -> bool,
    ) -> Result<Trainer> {
        h.validate("hyper-parameters")?;
        if h.shared_critic && !matches!(algo, Algo::Maddpg | Algo::ModifiedMaddpg) {
            return Err(Error::InvalidArgument {
                name: "shared_critic".into(),
                message: format!(
                    "applies to maddpg and modified-maddpg (a critic per robot), not to {}",
                    algo.name()
                ),
            });
        }
        if h.share_actors && !matches!(algo, Algo::Maddpg | Algo::ModifiedMaddpg) {
            return Err(Error::InvalidArgument {
                name: "share_actors".into(),
                message: format!(
                    "applies to maddpg and modified-maddpg (an actor per robot), not to {}",
                    algo.name()
                ),
            });
        }
        let of = if h.demo == "rollout" {
            crate::policy::rollout::TEACHER_SHIFTS as usize
        } else {
            0
        };
        let demo_choice = match demo {
            DemoChoice::Stored(c) => c,
            DemoChoice::Check => {
                let mut done = 0;
                h.demonstrator_choice_polled(line, &mut || {
                    let go = poll(super::TrainPhase::Demonstrator { done, of });
                    done += 1;
                    go
                })?
            }
        };
        let dims = dims(line, obs);
        let mut rng_init = stream(seed, STREAM_INIT);
        let own = obs.robot_features(line);
        let mut learner = make_learner(algo, dims, &own, h, &mut rng_init).map_err(ce)?;
        learner.sync_targets().map_err(ce)?;
        let lay = replay_layout(dims);
        let mut t = Trainer {
            line: line.clone(),
            algo,
            obs,
            h: h.clone(),
            dims,
            seed,
            learner,
            replay: Replay::new(lay, h.replay, h.n_step, h.gamma),
            demos: Replay::new(lay, h.replay, h.n_step, h.gamma),
            demo_rule: demo_choice.map(Teacher::build),
            demo_choice,
            best: None,
            rng_explore: stream(seed, STREAM_EXPLORE),
            rng_sample: stream(seed, STREAM_SAMPLE),
            rng_update: stream(seed, STREAM_UPDATE),
            batch: super::replay::Batch::with_capacity(lay, h.batch),
            episode: 0,
            updates: 0,
            epochs: 0,
            curve: Vec::new(),
            wall_before: 0.0,
            started: Instant::now(),
            sim: Sim::new(line.clone(), 0),
            demo_sim: Some(Sim::new(line.clone(), 0)),
            pending_demo: None,
            planned: usize::MAX,
            phases: Phases::default(),
            finishing: None,
            ring_files: Default::default(),
            segment_tag: None,
        };
        t.tag_fresh_run(None)?;
        Ok(t)
    }

    /// Name the run's segment files after what it is and its weights now
    /// ([`segments::run_tag`]), but never with `avoid`: the tag of the
    /// checkpoint already in the run's folder (`--overwrite`), whose files
    /// must stay as they are until this run's first checkpoint replaces it.
    /// Called when a fresh run has its starting weights ([`Trainer::new`],
    /// and again after `--init` copied some in).
    pub(crate) fn tag_fresh_run(&mut self, avoid: Option<&str>) -> Result<()> {
        let identity = json!({
            "fmsched_version": crate::VERSION,
            "algo": self.algo.name(),
            "obs_layout": self.obs.name(),
            "line_fingerprint": self.line.fingerprint().to_string(),
            "seed": self.seed.to_string(),
            "hyper": hyper_json(&self.h),
            "demonstrator": self.demo_choice.map(Teacher::spec),
        });
        let params = self
            .learner
            .all_params()
            .iter()
            .map(|(_, v)| values(v))
            .collect::<CResult<Vec<_>>>()
            .map_err(ce)?;
        let mut tag = segments::run_tag(&identity.to_string(), params.iter().map(Vec::as_slice));
        // The same run again over itself: the tag is the same, but not the
        // names' contents (another `checkpoint_every` or `--episodes` cuts
        // the records into other segments; another build may differ in
        // the last bits).
        while Some(tag.as_str()) == avoid {
            tag = segments::run_tag(&tag, []);
        }
        self.segment_tag = Some(tag);
        Ok(())
    }

    pub(crate) fn wall_s(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    /// One training episode and the validation due after it; returns its
    /// row of the curve.
    pub(crate) fn run_episode(&mut self) -> Result<Row> {
        let mut row = self.play_episode()?;
        if self.validation_due() {
            let started = Instant::now();
            row.validation = Some(self.validate(&mut |_| true)?);
            row.set_validation_s(started.elapsed().as_secs_f64());
        }
        Ok(row)
    }

    /// Whether the greedy policy is validated after the episodes done.
    pub(crate) fn validation_due(&self) -> bool {
        self.h.select_every > 0 && self.episode.is_multiple_of(self.h.select_every)
    }

    /// One training episode, without the validation after it.
    pub(crate) fn play_episode(&mut self) -> Result<Row> {
        let started = Instant::now();
        self.phases = Phases {
            save_s: Some(0.0),
            ..Phases::default()
        };
        let e = self.episode;
        let seed = episode_seed(self.seed, e);
        let (total, satisfaction, produced) = if self.is_demo_episode(e) {
            self.replay_demo_episode(e)?
        } else {
            self.learner_episode(seed)?
        };
        self.episode += 1;
        let p = &mut self.phases;
        p.env_s = (started.elapsed().as_secs_f64() - p.update_s - p.demo_wait_s).max(0.0);
        Ok(Row {
            episode: self.episode,
            seed,
            reward: total,
            satisfaction,
            produced,
            updates: self.updates,
            wall_s: self.wall_s(),
            validation: None,
            phases: Some(self.phases),
        })
    }

    /// Whether episode `e` (0-based) is played by the demonstrator.
    fn is_demo_episode(&self, e: usize) -> bool {
        e < self.h.demo_episodes && (self.demo_rule.is_some() || self.pending_demo.is_some())
    }

    /// After a record has been stored: the demonstration copy and the
    /// gradient update every `update_every` epochs.
    fn after_push(&mut self, demo_ep: bool) -> Result<()> {
        if demo_ep {
            self.demos.push_newest_of(&self.replay);
        }
        self.epochs += 1;
        if self.replay.sampleable() >= self.h.warmup.max(self.h.batch)
            && self.epochs.is_multiple_of(self.h.update_every as u64)
        {
            let started = Instant::now();
            fill_batch(
                &self.replay,
                &self.demos,
                &self.h,
                &mut self.rng_sample,
                &mut self.batch,
                self.learner.pool(),
            );
            self.learner
                .update(&self.batch, &mut self.rng_update)
                .map_err(ce)?;
            self.updates += 1;
            self.phases.update_s += started.elapsed().as_secs_f64();
        }
        Ok(())
    }

    /// An episode under the learner's behaviour policy.
    fn learner_episode(&mut self, seed: u64) -> Result<(f64, f64, Vec<f64>)> {
        let eps_ep = self.h.epsilon(self.episode);
        let all_obs = self.learner.shape() == Shape::Joint;
        let line = self.line.clone();
        let h = self.h.clone();
        self.sim.reset(seed);
        let mut play = Play::new(self.dims, self.obs, all_obs, &self.sim, &line, &h);
        while !self.sim.done() {
            let eps = if self.replay.len < self.h.warmup {
                1.0
            } else {
                eps_ep
            };
            let mut who = Behaviour::Learner(self.learner.as_ref());
            let (r, done) = play.epoch(
                &mut self.sim,
                &line,
                &h,
                &mut who,
                eps,
                &mut self.rng_explore,
            )?;
            play.push(&mut self.replay, r, done);
            self.after_push(false)?;
        }
        self.sim.check_events()?;
        let m = self.sim.metrics_without_bound();
        Ok((play.total, m.satisfaction, m.produced.clone()))
    }

    /// Demonstration episode `e`: played ahead on a thread of its own (its
    /// behaviour never depends on the learner), then stored and learnt from
    /// epoch by epoch exactly as if it were played here. The next
    /// demonstration episode starts on that thread meanwhile.
    fn replay_demo_episode(&mut self, e: usize) -> Result<(f64, f64, Vec<f64>)> {
        let pending = match self.pending_demo.take() {
            Some(p) if p.episode == e => p,
            other => {
                // Played ahead for another episode (a run that goes forward
                // never does): take the demonstrator back, play this one.
                if let Some(p) = other {
                    let (rule, sim) = p.cancel();
                    self.demo_rule = Some(rule);
                    self.demo_sim = Some(sim);
                }
                self.spawn_demo(e, self.rng_explore.clone())?
            }
        };
        let waited = Instant::now();
        let DemoDone { rule, sim, run } = pending.join();
        self.phases.demo_wait_s += waited.elapsed().as_secs_f64();
        self.demo_rule = Some(rule);
        self.demo_sim = Some(sim);
        let run = run?;
        self.phases.demo_s = Some(run.play_s);
        self.rng_explore = run.rng_after.clone();
        if e + 1 < self.h.demo_episodes.min(self.planned) {
            self.pending_demo = Some(self.spawn_demo(e + 1, run.rng_after.clone())?);
        }
        for i in 0..run.records.len {
            self.replay.push_raw(run.records.record(i));
            self.after_push(true)?;
        }
        Ok((run.total, run.satisfaction, run.produced))
    }

    /// Stop and forget an episode played ahead (its exploration stream is
    /// not the run's any more, e.g. after a restore).
    fn drop_pending_demo(&mut self) {
        if let Some(p) = self.pending_demo.take() {
            let (rule, sim) = p.cancel();
            self.demo_rule = Some(rule);
            self.demo_sim = Some(sim);
        }
    }

    /// Start playing demonstration episode `e` from the exploration stream
    /// `rng` on a thread.
    fn spawn_demo(&mut self, e: usize, rng: ChaCha8Rng) -> Result<PendingDemo> {
        let (Some(rule), Some(sim)) = (self.demo_rule.take(), self.demo_sim.take()) else {
            return Err(Error::Train("the demonstrator is missing".into()));
        };
        let cancel = Arc::new(AtomicBool::new(false));
        let job = DemoJob {
            line: self.line.clone(),
            h: self.h.clone(),
            dims: self.dims,
            obs: self.obs,
            all_obs: self.learner.shape() == Shape::Joint,
            seed: episode_seed(self.seed, e),
            eps: self.h.epsilon(e),
            rng,
            rule,
            sim,
            cancel: cancel.clone(),
        };
        // When no thread can start, the episode is played here instead.
        let slot = Arc::new(std::sync::Mutex::new(Some(job)));
        let theirs = slot.clone();
        let spawned = std::thread::Builder::new()
            .name("fmsched-demo".into())
            .spawn(move || {
                let job = theirs.lock().expect("taken once").take();
                job.expect("the job is there until the thread takes it")
                    .play()
            });
        let handle = match spawned {
            Ok(h) => Ahead::Thread(h),
            Err(_) => {
                let job = slot.lock().expect("taken once").take();
                Ahead::Done(Box::new(job.expect("the thread never started").play()))
            }
        };
        Ok(PendingDemo {
            episode: e,
            cancel,
            handle,
        })
    }

    /// The best validation so far: (episode, mean satisfaction).
    pub(crate) fn selected(&self) -> Option<(usize, f64)> {
        self.best.as_ref().map(|(score, e, _)| (*e, *score))
    }

    /// Mean satisfaction of the current greedy policy (through the policy
    /// file's light path, exactly as `simulate --policy` runs it) on the
    /// validation seeds; keeps it as the best policy when it beats every
    /// earlier validation. `poll` is asked on this thread whenever more
    /// validation shifts have finished (`TrainPhase::Validation`); when it
    /// says stop the validation ends with `Err(Cancelled)`, its score
    /// unused.
    pub(crate) fn validate(
        &mut self,
        poll: &mut dyn FnMut(super::TrainPhase) -> bool,
    ) -> Result<f64> {
        let (meta, tensors) = self.current_policy()?;
        let bytes = policy_bytes(&meta, &tensors)?;
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let of = self.h.select_episodes;
        let ms = crate::eval::run_episodes_polled(
            &self.line,
            || NeuralPolicy::from_bytes(&bytes, "validation"),
            of,
            self.h.select_seed,
            threads,
            &mut |done| poll(super::TrainPhase::Validation { done, of }),
        )?;
        let score = ms.iter().map(|m| m.satisfaction).sum::<f64>() / ms.len() as f64;
        if self.best.as_ref().is_none_or(|(b, _, _)| score > *b) {
            self.best = Some((score, self.episode, tensors));
        }
        Ok(score)
    }

    /// The actor kind of the policy file.
    pub(crate) fn actor_kind(&self) -> ActorKind {
        match self.learner.shape() {
            Shape::PerRobot => ActorKind::PerRobot,
            Shape::Joint => ActorKind::Joint,
            Shape::QShared => ActorKind::QShared,
        }
    }

    /// The policy file: the best validated policy when validation is on,
    /// the current actors otherwise.
    pub(crate) fn policy(&self) -> Result<(PolicyMeta, Vec<PolicyTensors>)> {
        let (mut meta, tensors) = self.current_policy()?;
        match &self.best {
            Some((score, episode, best)) => {
                meta.extra
                    .insert("selected_episode".into(), episode.to_string());
                meta.extra
                    .insert("validation_satisfaction".into(), format!("{score:.6}"));
                meta.extra.insert(
                    "validation_seeds".into(),
                    format!(
                        "{}..{}",
                        self.h.select_seed,
                        self.h
                            .select_seed
                            .wrapping_add(self.h.select_episodes as u64)
                    ),
                );
                Ok((meta, best.clone()))
            }
            None => Ok((meta, tensors)),
        }
    }

    /// The current actors' metadata and tensors.
    fn current_policy(&self) -> Result<(PolicyMeta, Vec<PolicyTensors>)> {
        let mut meta = PolicyMeta::for_line(
            &self.line,
            self.algo.name(),
            self.actor_kind(),
            self.obs,
            self.h.hidden.len() + 1,
        );
        meta.extra
            .insert("trained_episodes".into(), self.episode.to_string());
        meta.extra.insert("seed".into(), self.seed.to_string());
        let mut tensors = Vec::new();
        for (name, v) in self.learner.actor_params() {
            tensors.push(PolicyTensors {
                name,
                shape: v.dims().to_vec(),
                data: values(&v).map_err(ce)?,
            });
        }
        Ok((meta, tensors))
    }

    /// Everything needed to continue the run, as one file in memory (what
    /// [`save`](Trainer::save) streams into its file).
    #[cfg(test)]
    pub(crate) fn checkpoint_bytes(&self) -> Result<Vec<u8>> {
        let (ts, meta) = self.checkpoint_parts()?;
        ts.serialize(CHECKPOINT_KEY, &meta)
    }

    /// The checkpoint as fmsched wrote it before the rings went into
    /// segment files: both rings inside, in ring order (`replay.data`,
    /// `demos.data`), no segment list and no record count.
    #[cfg(test)]
    pub(crate) fn checkpoint_bytes_rings_inside(&self) -> Result<Vec<u8>> {
        let (mut ts, mut meta) = self.checkpoint_parts()?;
        for (name, ring) in segments::RINGS.into_iter().zip([&self.replay, &self.demos]) {
            ts.put(format!("{name}.data"), vec![ring.data.len()], &ring.data);
            let m = meta.as_object_mut().expect("an object");
            m.remove(&format!("{name}_pushed"));
            m.remove(&format!("{name}_segments"));
        }
        meta.as_object_mut()
            .expect("an object")
            .remove("segment_tag");
        ts.serialize(CHECKPOINT_KEY, &meta)
    }

    /// The checkpoint's tensors and its metadata, which names the segment
    /// files of the rings as [`ring_files`](Trainer::ring_files) lists them.
    fn checkpoint_parts(&self) -> Result<(TensorSet<'_>, Value)> {
        let mut ts = TensorSet::default();
        for (name, v) in self.learner.all_params() {
            ts.put_var(&name, &v).map_err(ce)?;
        }
        let mut opt_t = serde_json::Map::new();
        for opt in self.learner.optimizers() {
            ts.put_adam(opt);
            opt_t.insert(opt.name.clone(), Value::from(opt.t.to_string()));
        }
        if let Some((_, _, best)) = &self.best {
            for t in best {
                ts.put(format!("best.{}", t.name), t.shape.clone(), &t.data);
            }
        }
        let meta = json!({
            "format": "fmsched-checkpoint",
            "fmsched_version": crate::VERSION,
            "algo": self.algo.name(),
            "obs_layout": self.obs.name(),
            "line_name": self.line.name,
            "line_fingerprint": self.line.fingerprint().to_string(),
            "seed": self.seed.to_string(),
            "hyper": hyper_json(&self.h),
            "episode": self.episode.to_string(),
            "updates": self.updates.to_string(),
            "epochs": self.epochs.to_string(),
            "wall_s": self.wall_s(),
            "replay_len": self.replay.len.to_string(),
            "replay_pos": self.replay.pos.to_string(),
            "replay_pushed": self.replay.pushed.to_string(),
            "replay_segments": self.ring_files[0].to_json(),
            "demos_len": self.demos.len.to_string(),
            "demos_pos": self.demos.pos.to_string(),
            "demos_pushed": self.demos.pushed.to_string(),
            "demos_segments": self.ring_files[1].to_json(),
            "segment_tag": self.segment_tag,
            "best": self.best.as_ref().map(|(score, episode, _)| json!([score, episode])),
            "demonstrator": self.demo_choice.map(Teacher::spec),
            "opt_t": opt_t,
            "rng_explore": rng_state(&self.rng_explore),
            "rng_sample": rng_state(&self.rng_sample),
            "rng_update": rng_state(&self.rng_update),
            "curve": self.curve.iter().map(Row::to_json).collect::<Vec<_>>(),
        });
        Ok((ts, meta))
    }

    /// Continue the run saved at `path`; it must be the same run (algorithm,
    /// line, layout, seed, hyper-parameters).
    pub(crate) fn restore(&mut self, path: &Path) -> Result<()> {
        self.drop_pending_demo();
        let mut c = Loaded::read(path, CHECKPOINT_KEY)?;
        check_same_run(&c, &self.line, self.algo, self.obs, self.seed, &self.h)?;
        if let DemoChoice::Stored(d) = stored_demonstrator(&c, &self.h)? {
            if d != self.demo_choice {
                return Err(c.err(format!(
                    "names the demonstrator {}, this run chose {}; --resume must continue the same run",
                    d.map_or("none".into(), Teacher::spec),
                    self.demo_choice.map_or("none".into(), Teacher::spec)
                )));
            }
        }
        let params = self.learner.all_params();
        if let Some((first, _)) = params.first() {
            if first.starts_with("stack.g")
                && !c.tensors.contains_key(first)
                && c.tensors.contains_key("stack.actor.l1.w")
            {
                return Err(c.err(format!(
                    "holds every agent in one stack (tensor stack.actor.l1.w), as fmsched wrote \
                     checkpoints before the agents were updated in groups; this version keeps \
                     one stack per group (tensor {first}) and cannot continue that run. Start it \
                     afresh; its policy.safetensors still loads and can seed a new run with --init"
                )));
            }
        }
        for (name, v) in params {
            c.load_var(&name, &v)?;
        }
        let opt_t = c.meta.get("opt_t").cloned().unwrap_or(Value::Null);
        for opt in self.learner.optimizers_mut() {
            let t = opt_t
                .get(&opt.name)
                .and_then(|v| v.as_str())
                .and_then(|s| s.parse().ok())
                .ok_or_else(|| c.err(format!("optimizer {} step count missing", opt.name)))?;
            c.load_adam(opt, t)?;
        }
        // The run's tag goes on (a checkpoint written before runs had tags
        // has none: its run keeps the names without one).
        self.segment_tag = match c.meta.get("segment_tag") {
            None | Some(Value::Null) => None,
            Some(v) => Some(
                v.as_str()
                    .filter(|t| segments::is_tag(t))
                    .ok_or_else(|| c.err(format!("segment_tag {v} is malformed")))?
                    .to_string(),
            ),
        };
        let dir = path.parent().unwrap_or(Path::new("."));
        let rings = [&mut self.replay, &mut self.demos];
        for (k, (name, ring)) in segments::RINGS.into_iter().zip(rings).enumerate() {
            let len = c.u64(&format!("{name}_len"))? as usize;
            let pos = c.u64(&format!("{name}_pos"))? as usize;
            let key = format!("{name}.data");
            self.ring_files[k] = match c.meta.get(&format!("{name}_segments")).cloned() {
                Some(list) => {
                    let pushed = c.u64(&format!("{name}_pushed"))?;
                    if pos as u64 != pushed % ring.cap as u64 {
                        return Err(c.err(format!("{name} contents do not fit the replay size")));
                    }
                    RingFiles::load(&c, name, &list, ring, dir, (pushed, len))?
                }
                // Written before the rings went into segment files: the
                // ring in the checkpoint itself, in ring order. Record `g`
                // sits at `g % cap`, so a full ring has stored `cap + pos`
                // records as far as the numbering goes; the next save
                // writes all of them as segments.
                None => {
                    let stride = ring.lay.stride();
                    let n = c
                        .tensors
                        .get(&key)
                        .map(|(s, _)| s.iter().product::<usize>())
                        .unwrap_or(0);
                    let data = c.take(&key, &[n])?;
                    if len > ring.cap || pos >= ring.cap || data.len() != len * stride {
                        return Err(c.err(format!("{name} contents do not fit the replay size")));
                    }
                    ring.data = data;
                    ring.len = len;
                    ring.pos = pos;
                    ring.pushed = if len == ring.cap {
                        (ring.cap + pos) as u64
                    } else {
                        len as u64
                    };
                    RingFiles::default()
                }
            };
        }
        self.best = match c.meta.get("best").cloned() {
            None | Some(Value::Null) => None,
            Some(v) => {
                let (score, episode) = v
                    .as_array()
                    .and_then(|a| Some((a.first()?.as_f64()?, a.get(1)?.as_u64()? as usize)))
                    .ok_or_else(|| c.err("best is malformed"))?;
                let (_, current) = self.current_policy()?;
                let mut best = Vec::with_capacity(current.len());
                for t in current {
                    let data = c.take(&format!("best.{}", t.name), &t.shape)?;
                    best.push(PolicyTensors { data, ..t });
                }
                Some((score, episode, best))
            }
        };
        self.episode = c.u64("episode")? as usize;
        self.updates = c.u64("updates")?;
        self.epochs = c.u64("epochs")?;
        self.wall_before = c.meta.get("wall_s").and_then(Value::as_f64).unwrap_or(0.0);
        self.started = Instant::now();
        for (key, r) in [
            ("rng_explore", &mut self.rng_explore),
            ("rng_sample", &mut self.rng_sample),
            ("rng_update", &mut self.rng_update),
        ] {
            let v = c.meta.get(key).cloned().unwrap_or(Value::Null);
            *r = rng_from(&v, key).map_err(|m| c.err(m))?;
        }
        let rows = c
            .meta
            .get("curve")
            .and_then(Value::as_array)
            .ok_or_else(|| c.err("curve is missing"))?;
        self.curve = rows
            .iter()
            .map(Row::from_json)
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| c.err("curve is malformed"))?;
        Ok(())
    }

    /// Write the policy, the checkpoint and the curve into `dir`, each
    /// atomically; the time it takes (but the CSV's own) becomes the last
    /// row's `save_s`. The replay rings' records stored since the last save
    /// go into new segment files under `dir/replay` ([`super::segments`]),
    /// which the checkpoint names. Their flush to the disk and renames into
    /// place, then the checkpoint's, then the removal of the segments it no
    /// longer names, then the drawing of `curve.png`, go on on a thread of
    /// their own beside the next episode; [`wait_saved`](Trainer::wait_saved)
    /// waits for them, as the next save and the end of a run do. A run
    /// stopped before they are done resumes from the checkpoint before, to
    /// the same result.
    pub(crate) fn save(&mut self, dir: &Path) -> Result<()> {
        let started = Instant::now();
        self.wait_saved()?;
        // Not known yet where the checkpoint holds the row.
        let last = self.curve.len().checked_sub(1);
        if let Some(p) = last.and_then(|i| self.curve[i].phases.as_mut()) {
            p.save_s = None;
        }
        let (meta, tensors) = self.policy()?;
        write_policy(&dir.join("policy.safetensors"), &meta, &tensors)?;
        // The rings' records stored since the last save, as new segment
        // files; the checkpoint names them and the older ones still live.
        let mut files = Vec::new();
        let mut pending = Vec::new();
        for (k, (name, ring)) in segments::RINGS
            .into_iter()
            .zip([&self.replay, &self.demos])
            .enumerate()
        {
            let tag = self.segment_tag.as_deref();
            let (list, p) = self.ring_files[k].write_new(name, tag, ring, dir)?;
            files.push(list);
            pending.extend(p);
        }
        self.ring_files = [files.remove(0), files.remove(0)];
        let keep: Vec<String> = self
            .ring_files
            .iter()
            .flat_map(|r| r.files().map(str::to_string))
            .collect();
        let (ts, meta) = self.checkpoint_parts()?;
        pending.push(ts.write_pending(
            &dir.join("checkpoint.safetensors"),
            CHECKPOINT_KEY,
            &meta,
        )?);
        drop(ts);
        // The segments first, then the checkpoint that names them; the
        // files it no longer names go once it is in place. Then the curve's
        // picture, drawn there too (a few milliseconds of plotting a save,
        // off the thread that trains).
        let run_dir = dir.to_path_buf();
        let rows = self.curve.clone();
        let title = format!("{} on {}", self.algo.name(), self.line.name);
        let finish = move |pending: Vec<crate::eval::Pending>| -> Result<()> {
            for p in pending {
                p.finish()?;
            }
            segments::remove_unlisted(&run_dir, keep.iter().map(String::as_str));
            curve::write_png(&run_dir.join("curve.png"), &rows, &title)
        };
        let (tx, rx) = std::sync::mpsc::channel::<Vec<crate::eval::Pending>>();
        let finish_there = finish.clone();
        let spawned = std::thread::Builder::new()
            .name("fmsched-save".into())
            .spawn(move || match rx.recv() {
                Ok(p) => finish_there(p),
                Err(_) => Ok(()),
            });
        match spawned {
            Ok(h) => {
                tx.send(pending)
                    .expect("the save thread waits for its files");
                self.finishing = Some(h);
            }
            // No thread to spare: finish them here.
            Err(_) => finish(pending)?,
        }
        if let Some(p) = last.and_then(|i| self.curve[i].phases.as_mut()) {
            p.save_s = Some(started.elapsed().as_secs_f64());
        }
        let names: Vec<String> = self.line.products.iter().map(|p| p.name.clone()).collect();
        curve::write_csv(&dir.join("curve.csv"), &names, &self.curve)
    }

    /// Wait for the last checkpoint to be in place (see
    /// [`save`](Trainer::save)); its error, if writing it failed.
    pub(crate) fn wait_saved(&mut self) -> Result<()> {
        match self.finishing.take() {
            Some(h) => h
                .join()
                .unwrap_or_else(|_| Err(Error::Train("the checkpoint's writer panicked".into()))),
            None => Ok(()),
        }
    }
}

/// Where a run's demonstrator comes from.
pub(crate) enum DemoChoice {
    /// Chosen now ([`HyperParams::demonstrator_choice_polled`]): for
    /// `rollout`, the check on the line.
    Check,
    /// The one a resumed run's checkpoint names.
    Stored(Option<Teacher>),
}

/// That checkpoint `c` is of the run of `line`, `algo`, `obs`, `seed` and
/// `h`: otherwise an error naming what differs.
pub(crate) fn check_same_run(
    c: &Loaded,
    line: &Line,
    algo: Algo,
    obs: ObsLayout,
    seed: u64,
    h: &HyperParams,
) -> Result<()> {
    let same = |key: &str, want: &str| -> Result<()> {
        let got = c.str(key)?;
        if got != want {
            return Err(c.err(format!(
                "was made with {key} = {got}, this run has {want}; --resume must continue the same run"
            )));
        }
        Ok(())
    };
    same("algo", algo.name())?;
    same("obs_layout", obs.name())?;
    same("line_fingerprint", &line.fingerprint().to_string())?;
    same("seed", &seed.to_string())?;
    let want = hyper_json(h);
    if c.meta.get("hyper") != Some(&want) {
        return Err(c.err(format!(
            "was made with other hyper-parameters ({}), this run has {want}",
            c.meta.get("hyper").map_or("none".into(), |v| v.to_string())
        )));
    }
    Ok(())
}

/// The demonstrator checkpoint `c` (of a run with `h`) names: `Check` when
/// it names none (written before checkpoints kept it), an error when the
/// name is no demonstrator `h.demo` gives.
pub(crate) fn stored_demonstrator(c: &Loaded, h: &HyperParams) -> Result<DemoChoice> {
    let choice = match c.meta.get("demonstrator") {
        None => return Ok(DemoChoice::Check),
        Some(Value::Null) => None,
        Some(v) => Some(
            v.as_str()
                .and_then(Teacher::from_spec)
                .ok_or_else(|| c.err(format!("demonstrator {v} is no demonstrator")))?,
        ),
    };
    if !h.gives_demonstrator(choice) {
        return Err(c.err(format!(
            "names the demonstrator {}, which demo = {} does not give",
            choice.map_or("none".into(), Teacher::spec),
            h.demo
        )));
    }
    Ok(DemoChoice::Stored(choice))
}

/// The hyper-parameters as a checkpoint records them.
fn hyper_json(h: &HyperParams) -> Value {
    let mut v = json!({
        "hidden": h.hidden, "demand_hidden": h.demand_hidden, "gamma": h.gamma,
        "actor_lr": h.actor_lr, "critic_lr": h.critic_lr, "tau": h.tau, "batch": h.batch,
        "replay": h.replay, "update_every": h.update_every, "warmup": h.warmup,
        "eps_start": h.eps_start, "eps_end": h.eps_end, "eps_episodes": h.eps_episodes,
        "gumbel_temp": h.gumbel_temp, "reward_scale": h.reward_scale,
        "reward_rate_s": h.reward_rate_s, "no_idle": h.no_idle, "shaping": h.shaping,
        "grad_clip": h.grad_clip, "actor_reg": h.actor_reg,
        "demo": h.demo, "demo_episodes": h.demo_episodes, "demo_frac": h.demo_frac,
        "bc_weight": h.bc_weight, "select_every": h.select_every,
        "select_episodes": h.select_episodes, "select_seed": h.select_seed.to_string(),
        "wait_hold": h.wait_hold, "n_step": h.n_step,
    });
    // Only when on, so that the checkpoints of runs made before the key
    // existed still resume.
    if h.shared_critic {
        v["shared_critic"] = Value::from(true);
    }
    if h.share_actors {
        v["share_actors"] = Value::from(true);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::replay::Batch;

    /// A ring of `cap` records of layout `lay` with `n` different records.
    fn ring(lay: Layout, cap: usize, n: usize, salt: f32) -> Replay {
        let mut r = Replay::new(lay, cap, 2, 0.9);
        let mut rng = ChaCha8Rng::seed_from_u64(salt as u64);
        for i in 0..n {
            let v = |len: usize, rng: &mut ChaCha8Rng| -> Vec<f32> {
                (0..len).map(|_| rng.random::<f32>() + salt).collect()
            };
            let mask: Vec<bool> = (0..lay.k * lay.a).map(|_| rng.random()).collect();
            let act: Vec<usize> = (0..lay.k).map(|_| rng.random_range(0..lay.a)).collect();
            let demo: Vec<bool> = (0..lay.k).map(|_| rng.random()).collect();
            r.push(
                &v(lay.s, &mut rng),
                &v(lay.d, &mut rng),
                &v(lay.k * lay.o, &mut rng),
                &mask,
                &act,
                &demo,
                rng.random(),
                i % 7 == 3,
            );
        }
        r
    }

    #[test]
    fn a_minibatch_gathered_on_two_threads_is_the_one_gathered_on_one() {
        let lay = Layout {
            s: 5,
            d: 2,
            k: 3,
            o: 4,
            a: 3,
        };
        // The replay wrapped, the demonstrations not.
        let replay = ring(lay, 40, 95, 10.0);
        let demos = ring(lay, 40, 17, 20.0);
        let no_demos = Replay::new(lay, 40, 2, 0.9);
        let pair = Pair::new("fmsched-test-pair").expect("a helper thread");
        for (batch, demo_frac) in [
            (1, 0.25),
            (2, 0.25),
            (7, 0.25),
            (64, 0.25),
            (9, 0.8),
            (33, 0.0),
        ] {
            for demos in [&demos, &no_demos] {
                let h = HyperParams {
                    batch,
                    demo_frac,
                    ..HyperParams::default()
                };
                let mut rng1 = ChaCha8Rng::seed_from_u64(batch as u64);
                let mut rng2 = rng1.clone();
                let mut one = Batch::default();
                // The kept batch of a run, sized for another batch before.
                let mut two = replay.sample(5, &mut ChaCha8Rng::seed_from_u64(1));
                fill_batch(&replay, demos, &h, &mut rng1, &mut one, None);
                fill_batch(&replay, demos, &h, &mut rng2, &mut two, Some(&pair));
                let case = format!("batch {batch}, demo_frac {demo_frac}, {} demos", demos.len);
                assert_eq!(one, two, "{case}");
                assert_eq!(one.n, batch, "{case}");
                assert_eq!(rng1.random::<u64>(), rng2.random::<u64>(), "{case}");
                // The demonstrations' rows come last (their states are
                // above 20, the replay's below 12).
                let n_demo = if demos.len > 2 {
                    ((batch as f64 * demo_frac).round() as usize).min(batch - 1)
                } else {
                    0
                };
                let from_demos = (0..batch).filter(|&r| one.s[r * lay.s] > 15.0);
                assert!(from_demos.eq(batch - n_demo..batch), "{case}");
            }
        }
    }
}
