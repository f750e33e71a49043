//! The training loop: episodes of the simulator under the learner's
//! behaviour policy, one replay record per decision epoch, a gradient update
//! every `update_every` epochs, and the files of a run.

use super::agent::{Dims, Learner, Shape};
use super::checkpoint::{rng_from, rng_state, write_atomic, Loaded, TensorSet};
use super::curve::{self, Row};
use super::ddpg::Ddpg;
use super::dqn::Dqn;
use super::hyper::HyperParams;
use super::maddpg::Maddpg;
use super::nets::{values, CResult};
use super::replay::{Layout, Replay};
use super::Algo;
use crate::env::{self, ObsLayout};
use crate::error::{Error, Result};
use crate::line::Line;
use crate::policy::neural::{
    policy_bytes, write_policy, ActorKind, NeuralPolicy, PolicyMeta, PolicyTensors,
};
use crate::policy::Policy;
use crate::sim::Sim;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use std::path::Path;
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
    /// The policy of the best validation so far: (mean satisfaction, the
    /// episode after which it was validated, its actor tensors).
    best: Option<(f64, usize, Vec<PolicyTensors>)>,
    rng_explore: ChaCha8Rng,
    rng_sample: ChaCha8Rng,
    rng_update: ChaCha8Rng,
    /// Episodes done.
    pub(crate) episode: usize,
    pub(crate) updates: u64,
    epochs: u64,
    pub(crate) curve: Vec<Row>,
    /// Wall seconds of earlier sessions of the run.
    wall_before: f64,
    started: Instant,
    sim: Sim,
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
    h: &HyperParams,
    rng: &mut ChaCha8Rng,
) -> CResult<Box<dyn Learner>> {
    Ok(match algo {
        Algo::ModifiedMaddpg => Box::new(Maddpg::new(dims, true, h, rng)?),
        Algo::Maddpg => Box::new(Maddpg::new(dims, false, h, rng)?),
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
        h.validate("hyper-parameters")?;
        let dims = dims(line, obs);
        let mut rng_init = stream(seed, STREAM_INIT);
        let mut learner = make_learner(algo, dims, h, &mut rng_init).map_err(ce)?;
        learner.sync_targets().map_err(ce)?;
        let lay = Layout {
            s: dims.s,
            d: dims.d,
            k: dims.k,
            o: dims.o,
            a: dims.a,
        };
        Ok(Trainer {
            line: line.clone(),
            algo,
            obs,
            h: h.clone(),
            dims,
            seed,
            learner,
            replay: Replay::new(lay, h.replay, h.n_step, h.gamma),
            demos: Replay::new(lay, h.replay, h.n_step, h.gamma),
            demo_rule: h.demonstrator(line),
            best: None,
            rng_explore: stream(seed, STREAM_EXPLORE),
            rng_sample: stream(seed, STREAM_SAMPLE),
            rng_update: stream(seed, STREAM_UPDATE),
            episode: 0,
            updates: 0,
            epochs: 0,
            curve: Vec::new(),
            wall_before: 0.0,
            started: Instant::now(),
            sim: Sim::new(line.clone(), 0),
        })
    }

    pub(crate) fn wall_s(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    /// One training episode; returns its row of the curve.
    pub(crate) fn run_episode(&mut self) -> Result<Row> {
        let dm = self.dims;
        let (k_n, o_n, a_n) = (dm.k, dm.o, dm.a);
        let wait = a_n - 1;
        let seed = episode_seed(self.seed, self.episode);
        let eps_ep = self.h.epsilon(self.episode);
        let demo_ep = self.episode < self.h.demo_episodes && self.demo_rule.is_some();
        if let (true, Some(rule)) = (demo_ep, self.demo_rule.as_mut()) {
            rule.reset(seed);
        }
        let mut demo_flags = vec![false; k_n];
        // Epochs each robot still holds an exploratory wait.
        let mut hold = vec![0u32; k_n];
        self.sim.reset(seed);
        let mut s = vec![0.0f32; dm.s];
        let mut d = vec![0.0f32; dm.d];
        let mut obs_now = vec![0.0f32; k_n * o_n];
        let mut obs_rec = vec![0.0f32; k_n * o_n];
        let mut mask_rec = vec![false; k_n * a_n];
        let mut mask = vec![false; a_n];
        let mut act = vec![wait; k_n];
        let mut feasible = Vec::with_capacity(a_n);
        let mut total = 0.0f64;
        let all_obs = self.learner.shape() == Shape::Joint;
        let line = self.line.clone();
        let mut t_prev = self.sim.time_s();
        let mut ppl_prev = self.sim.ppl();
        let mut phi_prev = self.potential();
        while !self.sim.done() {
            self.sim.global_state(&mut s);
            self.sim.demand_input(&mut d);
            for k in 0..k_n {
                if all_obs {
                    for j in 0..k_n {
                        self.sim
                            .observe(j, self.obs, &mut obs_now[j * o_n..(j + 1) * o_n]);
                    }
                } else {
                    self.sim
                        .observe(k, self.obs, &mut obs_now[k * o_n..(k + 1) * o_n]);
                }
                self.sim.action_mask(k, &mut mask);
                // Robots decide in index order: one that waits leaves its
                // task to the pending robots after it, so only the last of
                // them is kept from idling.
                let others_after = (k + 1..k_n).any(|r| self.sim.awaits(r));
                if self.h.no_idle && !others_after && mask[..wait].iter().any(|&m| m) {
                    mask[wait] = false;
                }
                obs_rec[k * o_n..(k + 1) * o_n].copy_from_slice(&obs_now[k * o_n..(k + 1) * o_n]);
                mask_rec[k * a_n..(k + 1) * a_n].copy_from_slice(&mask);
                act[k] = wait;
                demo_flags[k] = false;
                if !self.sim.awaits(k) {
                    continue;
                }
                feasible.clear();
                feasible.extend((0..wait).filter(|&i| mask[i]));
                let any_task = !feasible.is_empty();
                if mask[wait] {
                    // Only when idling is allowed: exploration may wait too.
                    feasible.push(wait);
                }
                let eps = if self.replay.len < self.h.warmup && !demo_ep {
                    1.0
                } else {
                    eps_ep
                };
                let a = if !any_task {
                    wait
                } else if hold[k] > 0 && mask[wait] {
                    hold[k] -= 1;
                    wait
                } else if self.rng_explore.random::<f64>() < eps {
                    let a = feasible[self.rng_explore.random_range(0..feasible.len())];
                    if a == wait && self.h.wait_hold > 0.0 {
                        // 1 + Geometric(p) extra epochs, mean wait_hold.
                        let p = 1.0 / (1.0 + self.h.wait_hold);
                        let u: f64 = self.rng_explore.random::<f64>().max(1e-12);
                        hold[k] = (u.ln() / (1.0 - p).ln()).floor().min(1e6) as u32;
                    }
                    a
                } else if let (true, Some(rule)) = (demo_ep, self.demo_rule.as_mut()) {
                    // The rule decides on the simulator's own mask; it never
                    // waits while a task is feasible.
                    let mut sim_mask = mask.clone();
                    sim_mask[wait] = true;
                    let a = rule.decide(&self.sim, k, &sim_mask);
                    demo_flags[k] = mask[a];
                    a
                } else {
                    self.learner
                        .act(k, &obs_now, &mask, true, &mut self.rng_explore)
                        .map_err(ce)?
                };
                debug_assert!(mask[a], "behaviour picked a masked action");
                act[k] = self.sim.act_or_wait(k, a);
            }
            let step = self.sim.advance();
            total += step.reward;
            let r = if self.h.reward_rate_s > 0.0 {
                let st = self.sim.plant_state();
                let dt = (step.time_s - t_prev) / self.h.reward_rate_s;
                let w = &line.reward;
                let mut r = -w.ppl * (self.sim.ppl() - ppl_prev);
                for l in 0..line.n_products() {
                    let gap = st.demand[l] - st.produced[l];
                    r -= w.delay[l] * gap.max(0.0) * dt;
                    r += w.surfeit[l] * (-gap).max(0.0) * dt;
                }
                r
            } else {
                step.reward
            };
            let phi = self.potential();
            let r = r + self.h.gamma * if step.done { 0.0 } else { phi } - phi_prev;
            phi_prev = phi;
            t_prev = step.time_s;
            ppl_prev = self.sim.ppl();
            self.replay.push(
                &s,
                &d,
                &obs_rec,
                &mask_rec,
                &act,
                &demo_flags,
                r as f32,
                step.done,
            );
            if demo_ep {
                self.demos.push_newest_of(&self.replay);
            }
            self.epochs += 1;
            if self.replay.sampleable() >= self.h.warmup.max(self.h.batch)
                && self.epochs % self.h.update_every as u64 == 0
            {
                let batch = self.sample_batch();
                self.learner
                    .update(&batch, &mut self.rng_update)
                    .map_err(ce)?;
                self.updates += 1;
            }
        }
        let m = self.sim.metrics_without_bound();
        self.episode += 1;
        let validation = if self.h.select_every > 0 && self.episode % self.h.select_every == 0 {
            Some(self.validate()?)
        } else {
            None
        };
        Ok(Row {
            episode: self.episode,
            seed,
            reward: total,
            satisfaction: m.satisfaction,
            produced: m.produced.clone(),
            updates: self.updates,
            wall_s: self.wall_s(),
            validation,
        })
    }

    /// The best validation so far: (episode, mean satisfaction).
    pub(crate) fn selected(&self) -> Option<(usize, f64)> {
        self.best.as_ref().map(|(score, e, _)| (*e, *score))
    }

    /// A minibatch: `demo_frac` of it from the demonstrations (while there
    /// are any), the rest from the replay.
    fn sample_batch(&mut self) -> super::replay::Batch {
        let n_demo = if self.demos.sampleable() > 0 {
            ((self.h.batch as f64 * self.h.demo_frac).round() as usize).min(self.h.batch - 1)
        } else {
            0
        };
        let mut b = self
            .replay
            .sample(self.h.batch - n_demo, &mut self.rng_sample);
        if n_demo > 0 {
            b.extend(self.demos.sample(n_demo, &mut self.rng_sample));
        }
        b
    }

    /// Mean satisfaction of the current greedy policy (through the policy
    /// file's light path, exactly as `simulate --policy` runs it) on the
    /// validation seeds; keeps it as the best policy when it beats every
    /// earlier validation.
    fn validate(&mut self) -> Result<f64> {
        let (meta, tensors) = self.current_policy()?;
        let bytes = policy_bytes(&meta, &tensors)?;
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let ms = crate::eval::run_episodes(
            &self.line,
            || NeuralPolicy::from_bytes(&bytes, "validation"),
            self.h.select_episodes,
            self.h.select_seed,
            threads,
            &|| {},
        )?;
        let score = ms.iter().map(|m| m.satisfaction).sum::<f64>() / ms.len() as f64;
        if self.best.as_ref().is_none_or(|(b, _, _)| score > *b) {
            self.best = Some((score, self.episode, tensors));
        }
        Ok(score)
    }

    /// The shaping potential of the current state (see `HyperParams::shaping`).
    fn potential(&self) -> f64 {
        if self.h.shaping == 0.0 {
            return 0.0;
        }
        let st = self.sim.plant_state();
        let w = &self.line.reward.delay;
        let mut phi = 0.0;
        for (l, wl) in w.iter().enumerate() {
            let gap = st.demand[l] - st.produced[l] - self.sim.wip(l);
            phi -= wl * gap.abs();
        }
        self.h.shaping * phi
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

    fn hyper_json(&self) -> Value {
        let h = &self.h;
        json!({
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
        })
    }

    /// Everything needed to continue the run.
    pub(crate) fn checkpoint_bytes(&self) -> Result<Vec<u8>> {
        let mut ts = TensorSet::default();
        for (name, v) in self.learner.all_params() {
            ts.put_var(&name, &v).map_err(ce)?;
        }
        let mut opt_t = serde_json::Map::new();
        for opt in self.learner.optimizers() {
            ts.put_adam(opt);
            opt_t.insert(opt.name.clone(), Value::from(opt.t.to_string()));
        }
        ts.put(
            "replay.data".into(),
            vec![self.replay.data.len()],
            &self.replay.data,
        );
        ts.put(
            "demos.data".into(),
            vec![self.demos.data.len()],
            &self.demos.data,
        );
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
            "hyper": self.hyper_json(),
            "episode": self.episode.to_string(),
            "updates": self.updates.to_string(),
            "epochs": self.epochs.to_string(),
            "wall_s": self.wall_s(),
            "replay_len": self.replay.len.to_string(),
            "replay_pos": self.replay.pos.to_string(),
            "demos_len": self.demos.len.to_string(),
            "demos_pos": self.demos.pos.to_string(),
            "best": self.best.as_ref().map(|(score, episode, _)| json!([score, episode])),
            "opt_t": opt_t,
            "rng_explore": rng_state(&self.rng_explore),
            "rng_sample": rng_state(&self.rng_sample),
            "rng_update": rng_state(&self.rng_update),
            "curve": self.curve.iter().map(Row::to_json).collect::<Vec<_>>(),
        });
        ts.serialize(CHECKPOINT_KEY, &meta)
    }

    /// Continue the run saved at `path`; it must be the same run (algorithm,
    /// line, layout, seed, hyper-parameters).
    pub(crate) fn restore(&mut self, path: &Path) -> Result<()> {
        let mut c = Loaded::read(path, CHECKPOINT_KEY)?;
        let same = |c: &Loaded, key: &str, want: &str| -> Result<()> {
            let got = c.str(key)?;
            if got != want {
                return Err(c.err(format!(
                    "was made with {key} = {got}, this run has {want}; --resume must continue the same run"
                )));
            }
            Ok(())
        };
        same(&c, "algo", self.algo.name())?;
        same(&c, "obs_layout", self.obs.name())?;
        same(&c, "line_fingerprint", &self.line.fingerprint().to_string())?;
        same(&c, "seed", &self.seed.to_string())?;
        let want = self.hyper_json();
        if c.meta.get("hyper") != Some(&want) {
            return Err(c.err(format!(
                "was made with other hyper-parameters ({}), this run has {want}",
                c.meta.get("hyper").map_or("none".into(), |v| v.to_string())
            )));
        }
        for (name, v) in self.learner.all_params() {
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
        for (name, ring) in [("replay", &mut self.replay), ("demos", &mut self.demos)] {
            let len = c.u64(&format!("{name}_len"))? as usize;
            let pos = c.u64(&format!("{name}_pos"))? as usize;
            let stride = ring.lay.stride();
            let key = format!("{name}.data");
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

    /// Write the policy, the checkpoint and the curve into `dir`.
    pub(crate) fn save(&self, dir: &Path) -> Result<()> {
        let (meta, tensors) = self.policy()?;
        write_policy(&dir.join("policy.safetensors"), &meta, &tensors)?;
        write_atomic(
            &dir.join("checkpoint.safetensors"),
            &self.checkpoint_bytes()?,
        )?;
        self.save_curve(dir)
    }

    /// Write only the curve files.
    pub(crate) fn save_curve(&self, dir: &Path) -> Result<()> {
        let names: Vec<String> = self.line.products.iter().map(|p| p.name.clone()).collect();
        curve::write_csv(&dir.join("curve.csv"), &names, &self.curve)?;
        let title = format!("{} on {}", self.algo.name(), self.line.name);
        curve::write_png(&dir.join("curve.png"), &self.curve, &title)
    }
}
