//! Hyper-parameters: the paper's values where it gives them, documented
//! choices elsewhere (see `docs/learning.md`), overridable from the line
//! YAML's `training:` section and from the command line.

use crate::error::{Error, Result};
use crate::line::Line;
use serde_json::Value;

/// Most hidden layers a network may have: a policy file holds at most
/// `format::MAX_LAYERS` layers, the output layer included.
pub const MAX_HIDDEN_LAYERS: usize = crate::policy::neural::MAX_LAYERS - 1;
/// Most weights between consecutive hidden layers of one network (two
/// layers of 4096 are 16.8 M): beyond, a run's networks and optimiser
/// state take gigabytes and the allocation aborts the process.
pub const MAX_HIDDEN_WEIGHTS: usize = 4096 * 4096;
/// Most validation shifts per validation (`select_episodes`).
pub const MAX_SELECT_EPISODES: usize = 200;
/// Largest replay store, transitions.
pub const MAX_REPLAY: usize = 10_000_000;

/// Hyper-parameters of a training run. Every field can be set from the line
/// YAML's `training:` map under the same name.
#[derive(Debug, Clone, PartialEq)]
pub struct HyperParams {
    /// Widths of the hidden layers of every network (paper: two of 64).
    pub hidden: Vec<usize>,
    /// Width of the modified critic's parallel demand layer.
    pub demand_hidden: usize,
    /// Discount per decision epoch (paper: 0.95).
    pub gamma: f64,
    /// Actor learning rate (paper: 0.0005); also the DQN network's.
    pub actor_lr: f64,
    /// Critic learning rate (paper: 0.001).
    pub critic_lr: f64,
    /// Soft-update rate of the target networks.
    pub tau: f64,
    /// Minibatch size (decision epochs per batch).
    pub batch: usize,
    /// Replay capacity, decision epochs.
    pub replay: usize,
    /// Decision epochs between two gradient updates.
    pub update_every: usize,
    /// Epochs stored before the first update; until then behaviour is uniform
    /// over the feasible tasks.
    pub warmup: usize,
    /// Probability of a uniform feasible task instead of the policy's, at the
    /// first episode; decays linearly to `eps_end`.
    pub eps_start: f64,
    pub eps_end: f64,
    /// Episodes over which epsilon decays.
    pub eps_episodes: usize,
    /// Temperature of the Gumbel-softmax.
    pub gumbel_temp: f64,
    /// Rewards are multiplied by this before learning (Eq. 6 backlog terms
    /// are large).
    pub reward_scale: f64,
    /// Eq. 6's delay and surfeit weights are cost *rates*: the learner charges
    /// them per this many seconds of each interval between decision epochs
    /// (`w_d * backlog * dt / reward_rate_s`), so that a policy cannot lower
    /// its cost by being asked less often. 0 charges them once per epoch,
    /// exactly as the simulator's reward does. The PPL term is a difference
    /// and is charged as it is in either case.
    pub reward_rate_s: f64,
    /// The last pending robot of an epoch (in robot order) with a feasible
    /// task may not wait during training: no robot after it could take the
    /// task it leaves (every rule behaves so). The actor is also taught to
    /// keep its wait output below the best task there, so that the policy
    /// file's masked argmax does the same. Robots before it may wait, leaving
    /// a task to a robot better placed (as the workcenter-initiated rules
    /// and the planner do). `false` lets every robot idle.
    pub no_idle: bool,
    /// Weight `kappa` of the potential-based shaping term
    /// `gamma * Phi(s') - Phi(s)` added to the learner's reward (Ng, Harada
    /// and Russell 1999: it leaves the optimal policies unchanged), with
    /// `Phi(s) = -kappa * sum_l w_d[l] * |D_l - Y_l - WIP_l|`, the demand
    /// not yet covered by production or parts in the line. It credits the
    /// choice of product type at the first machine at once instead of after
    /// the part's trip through the line, far beyond a horizon of gamma =
    /// 0.95 per epoch. 0 turns it off.
    pub shaping: f64,
    /// Global gradient-norm clip per network (0 = none).
    pub grad_clip: f64,
    /// Penalty on the squared actor logits (keeps them finite).
    pub actor_reg: f64,
    /// Episodes between checkpoints (the last episode is always saved).
    pub checkpoint_every: usize,
    /// Demonstrator whose decisions drive the first `demo_episodes`
    /// episodes and are kept in a demonstration store of their own
    /// ("learning from demonstrations", as DDPGfD and DQfD do): `rollout`,
    /// the lookahead planner over the line's best rule (`policy::rollout`;
    /// the rule itself where the planner does not beat it on 8 check shifts),
    /// `rollout:RULE` over a named rule, or a dispatching rule's name.
    /// `none` turns demonstrations off.
    pub demo: String,
    /// Episodes whose behaviour is the demonstrator (with the epsilon
    /// exploration of their episode on top).
    pub demo_episodes: usize,
    /// Fraction of every minibatch drawn from the demonstration store.
    pub demo_frac: f64,
    /// Weight of the imitation term on demonstrated actions: the
    /// cross-entropy of the masked actor logits (actor-critic algorithms,
    /// with the Q term divided by its mean magnitude as in TD3+BC), or the
    /// large-margin loss of DQfD (DQN). 0 turns it off.
    pub bc_weight: f64,
    /// Episodes between two validations of the greedy policy (0 = never;
    /// then `policy.safetensors` is the last policy).
    pub select_every: usize,
    /// Validation episodes (seeds `select_seed ..`): the policy file is the
    /// policy of the best mean satisfaction over them.
    pub select_episodes: usize,
    /// Mean length, in decisions, of an exploratory wait: when exploration
    /// makes a robot wait (idling allowed), it also waits at its next
    /// `Geometric` decisions that offer it a task (mean `wait_hold`), as temporally
    /// extended epsilon-greedy does (Dabney, Ostrovski and Barreto 2021),
    /// since a single wait rarely shows what holding a robot back is worth.
    /// 0 = single waits.
    pub wait_hold: f64,
    /// Steps of the critics' returns (n-step targets
    /// `sum_{t<n} gamma^t r_t + gamma^n Q'`, as D4PG and Rainbow use), cut at
    /// the end of the shift. 1 = the one-step target.
    pub n_step: usize,
    /// First validation seed. Training episodes draw their seeds from
    /// SplitMix64 and never meet this range.
    pub select_seed: u64,
    /// (Modified) MADDPG: one centralised critic for every robot instead of
    /// one per robot. The reward is the line's, shared by all robots, so
    /// every robot's critic learns the same value `Q(x, d, a_1..a_K)`; one
    /// network learns it once, and each robot's actor takes its gradient
    /// through its own action slot of it. The critics' cost of an update
    /// then no longer grows with the number of robots
    /// (`docs/learning.md`, "Shared critic"). Off by default (the paper has
    /// a critic per robot); other algorithms refuse it.
    pub shared_critic: bool,
    /// (Modified) MADDPG: one actor for every robot (parameter sharing).
    /// Robot `k` decides by `mu(o_k)`, its own observation through the one
    /// network, and the network steps on the sum of every robot's policy
    /// gradient. The policy file still holds an actor per robot (the same
    /// tensors for each), so every reader takes it unchanged, and `--init`
    /// from it gives every robot of a line with another number of robots the
    /// same actor (`docs/learning.md`, "Shared actors"). Off by default (the
    /// paper has an actor per robot); other algorithms refuse it.
    pub share_actors: bool,
}

impl Default for HyperParams {
    fn default() -> Self {
        HyperParams {
            hidden: vec![64, 64],
            demand_hidden: 64,
            gamma: 0.95,
            actor_lr: 5e-4,
            critic_lr: 1e-3,
            tau: 0.01,
            batch: 128,
            replay: 50_000,
            update_every: 4,
            warmup: 2_000,
            eps_start: 0.3,
            eps_end: 0.02,
            eps_episodes: 30,
            gumbel_temp: 1.0,
            reward_scale: 0.01,
            reward_rate_s: 600.0,
            no_idle: true,
            shaping: 10.0,
            grad_clip: 1.0,
            actor_reg: 1e-3,
            checkpoint_every: 1,
            demo: "rollout".to_string(),
            demo_episodes: 80,
            demo_frac: 0.25,
            bc_weight: 1.0,
            select_every: 1,
            select_episodes: 40,
            select_seed: 500_000,
            wait_hold: 0.0,
            n_step: 1,
            shared_critic: false,
            share_actors: false,
        }
    }
}

/// Every key [`HyperParams::set`] accepts.
pub const KEYS: [&str; 32] = [
    "hidden",
    "demand_hidden",
    "gamma",
    "actor_lr",
    "critic_lr",
    "tau",
    "batch",
    "replay",
    "update_every",
    "warmup",
    "eps_start",
    "eps_end",
    "eps_episodes",
    "gumbel_temp",
    "reward_scale",
    "reward_rate_s",
    "no_idle",
    "shaping",
    "grad_clip",
    "actor_reg",
    "checkpoint_every",
    "demo",
    "demo_episodes",
    "demo_frac",
    "bc_weight",
    "select_every",
    "select_episodes",
    "select_seed",
    "wait_hold",
    "n_step",
    "shared_critic",
    "share_actors",
];

fn bad(name: &str, message: impl Into<String>) -> Error {
    Error::InvalidArgument {
        name: name.to_string(),
        message: message.into(),
    }
}

fn as_f64(name: &str, v: &Value) -> Result<f64> {
    v.as_f64()
        .filter(|x| x.is_finite())
        .ok_or_else(|| bad(name, format!("expected a number, found {v}")))
}

fn as_usize(name: &str, v: &Value) -> Result<usize> {
    v.as_u64()
        .map(|x| x as usize)
        .ok_or_else(|| bad(name, format!("expected a non-negative integer, found {v}")))
}

impl HyperParams {
    /// The defaults with the line's `training:` section applied. An unknown
    /// key or a bad value is an error naming `training.<key>`.
    pub fn from_line(line: &Line) -> Result<HyperParams> {
        let mut h = HyperParams::default();
        if let Some(map) = &line.training {
            for (k, v) in map {
                h.set(&format!("training.{k}"), k, v)?;
            }
        }
        h.validate("training")?;
        Ok(h)
    }

    /// Set one parameter by name; `label` names it in errors (for example
    /// `training.tau` or `--tau`).
    pub fn set(&mut self, label: &str, key: &str, v: &Value) -> Result<()> {
        match key {
            "hidden" => {
                let arr = v.as_array().ok_or_else(|| {
                    bad(label, format!("expected a list of layer widths, found {v}"))
                })?;
                let mut w = Vec::with_capacity(arr.len());
                for x in arr {
                    w.push(as_usize(label, x)?);
                }
                self.hidden = w;
            }
            "demand_hidden" => self.demand_hidden = as_usize(label, v)?,
            "gamma" => self.gamma = as_f64(label, v)?,
            "actor_lr" => self.actor_lr = as_f64(label, v)?,
            "critic_lr" => self.critic_lr = as_f64(label, v)?,
            "tau" => self.tau = as_f64(label, v)?,
            "batch" => self.batch = as_usize(label, v)?,
            "replay" => self.replay = as_usize(label, v)?,
            "update_every" => self.update_every = as_usize(label, v)?,
            "warmup" => self.warmup = as_usize(label, v)?,
            "eps_start" => self.eps_start = as_f64(label, v)?,
            "eps_end" => self.eps_end = as_f64(label, v)?,
            "eps_episodes" => self.eps_episodes = as_usize(label, v)?,
            "gumbel_temp" => self.gumbel_temp = as_f64(label, v)?,
            "reward_scale" => self.reward_scale = as_f64(label, v)?,
            "reward_rate_s" => self.reward_rate_s = as_f64(label, v)?,
            "no_idle" => {
                self.no_idle = v
                    .as_bool()
                    .ok_or_else(|| bad(label, format!("expected true or false, found {v}")))?
            }
            "shared_critic" => {
                self.shared_critic = v
                    .as_bool()
                    .ok_or_else(|| bad(label, format!("expected true or false, found {v}")))?
            }
            "share_actors" => {
                self.share_actors = v
                    .as_bool()
                    .ok_or_else(|| bad(label, format!("expected true or false, found {v}")))?
            }
            "shaping" => self.shaping = as_f64(label, v)?,
            "grad_clip" => self.grad_clip = as_f64(label, v)?,
            "actor_reg" => self.actor_reg = as_f64(label, v)?,
            "checkpoint_every" => self.checkpoint_every = as_usize(label, v)?,
            "demo" => {
                self.demo = v
                    .as_str()
                    .ok_or_else(|| bad(label, format!("expected a rule name or none, found {v}")))?
                    .to_string()
            }
            "demo_episodes" => self.demo_episodes = as_usize(label, v)?,
            "demo_frac" => self.demo_frac = as_f64(label, v)?,
            "bc_weight" => self.bc_weight = as_f64(label, v)?,
            "wait_hold" => self.wait_hold = as_f64(label, v)?,
            "n_step" => self.n_step = as_usize(label, v)?,
            "select_every" => self.select_every = as_usize(label, v)?,
            "select_episodes" => self.select_episodes = as_usize(label, v)?,
            "select_seed" => {
                self.select_seed = v
                    .as_u64()
                    .ok_or_else(|| bad(label, format!("expected a seed (u64), found {v}")))?
            }
            _ => {
                return Err(bad(
                    label,
                    format!("unknown training parameter; known: {}", KEYS.join(", ")),
                ))
            }
        }
        Ok(())
    }

    /// Check every value's range; `prefix` (e.g. `training`) names the fields.
    pub fn validate(&self, prefix: &str) -> Result<()> {
        let f = |k: &str| format!("{prefix}.{k}");
        if self.hidden.is_empty() || self.hidden.iter().any(|&w| w == 0 || w > 4096) {
            return Err(bad(
                &f("hidden"),
                format!(
                    "{:?}: need at least one hidden layer, widths in 1..=4096",
                    self.hidden
                ),
            ));
        }
        if self.hidden.len() > MAX_HIDDEN_LAYERS {
            return Err(bad(
                &f("hidden"),
                format!(
                    "{} hidden layers: at most {MAX_HIDDEN_LAYERS} (a policy file holds at most \
                     {} layers, the output layer included)",
                    self.hidden.len(),
                    crate::policy::neural::MAX_LAYERS
                ),
            ));
        }
        let between: usize = self.hidden.windows(2).map(|w| w[0] * w[1]).sum();
        if between > MAX_HIDDEN_WEIGHTS {
            return Err(bad(
                &f("hidden"),
                format!(
                    "{:?} has {between} weights between hidden layers, more than \
                     {MAX_HIDDEN_WEIGHTS} (every robot's networks, their targets and the \
                     optimiser's moments hold them several times over)",
                    self.hidden
                ),
            ));
        }
        if self.demand_hidden == 0 || self.demand_hidden > 4096 {
            return Err(bad(&f("demand_hidden"), "must be in 1..=4096"));
        }
        let unit = |k: &str, x: f64, lo_open: bool| -> Result<()> {
            let ok = if lo_open {
                x > 0.0 && x <= 1.0
            } else {
                (0.0..=1.0).contains(&x)
            };
            if ok {
                Ok(())
            } else {
                Err(bad(
                    &f(k),
                    format!("{x} is outside {}0, 1]", if lo_open { "(" } else { "[" }),
                ))
            }
        };
        unit("gamma", self.gamma, false)?;
        unit("tau", self.tau, true)?;
        unit("eps_start", self.eps_start, false)?;
        unit("eps_end", self.eps_end, false)?;
        unit("demo_frac", self.demo_frac, false)?;
        if self.demo != "none"
            && self.demo != "rollout"
            && self.demo != "random"
            && crate::policy::rollout::Teacher::from_spec(&self.demo).is_none()
        {
            return Err(bad(
                &f("demo"),
                format!(
                    "unknown demonstrator {:?}; known: none, rollout (over the line's best rule), rollout:RULE, or a rule: {}",
                    self.demo,
                    crate::policy::rules::RuleKind::ALL
                        .iter()
                        .filter(|k| **k != crate::policy::rules::RuleKind::Random)
                        .map(|k| k.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        if self.demo == "random" {
            return Err(bad(
                &f("demo"),
                "random is no demonstrator; name a rule or none",
            ));
        }
        if self.select_every > 0 && self.select_episodes == 0 {
            return Err(bad(
                &f("select_episodes"),
                "must be at least 1 when select_every is not 0",
            ));
        }
        if self.select_episodes > MAX_SELECT_EPISODES {
            return Err(bad(
                &f("select_episodes"),
                format!(
                    "{} is more than {MAX_SELECT_EPISODES}: a validation runs that many shifts \
                     between two progress reports, and a run can be cancelled only at those",
                    self.select_episodes
                ),
            ));
        }
        if self.replay > MAX_REPLAY {
            return Err(bad(
                &f("replay"),
                format!(
                    "{} transitions is more than {MAX_REPLAY} (the store is allocated up front)",
                    self.replay
                ),
            ));
        }
        for (k, x) in [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("gumbel_temp", self.gumbel_temp),
            ("reward_scale", self.reward_scale),
        ] {
            if !(x > 0.0 && x.is_finite()) {
                return Err(bad(&f(k), format!("{x} must be positive")));
            }
        }
        for (k, x) in [
            ("grad_clip", self.grad_clip),
            ("actor_reg", self.actor_reg),
            ("reward_rate_s", self.reward_rate_s),
            ("shaping", self.shaping),
            ("bc_weight", self.bc_weight),
            ("wait_hold", self.wait_hold),
        ] {
            if !(x >= 0.0 && x.is_finite()) {
                return Err(bad(&f(k), format!("{x} must be zero or positive")));
            }
        }
        for (k, x) in [
            ("batch", self.batch),
            ("update_every", self.update_every),
            ("checkpoint_every", self.checkpoint_every),
        ] {
            if x == 0 {
                return Err(bad(&f(k), "must be at least 1"));
            }
        }
        if self.n_step == 0 || self.n_step > 1000 {
            return Err(bad(
                &f("n_step"),
                format!("{} is outside 1..=1000", self.n_step),
            ));
        }
        if self.replay < self.batch + self.n_step {
            return Err(bad(
                &f("replay"),
                format!(
                    "{} must be at least the batch size {} plus n_step {}",
                    self.replay, self.batch, self.n_step
                ),
            ));
        }
        Ok(())
    }

    /// The demonstrator on `line`, if any: the rollout planner (over the
    /// line's best rule, or the one named after `rollout:`) or a rule.
    pub fn demonstrator(
        &self,
        line: &std::sync::Arc<crate::line::Line>,
    ) -> Option<Box<dyn crate::policy::Policy + Send>> {
        self.demonstrator_polled(line, &mut || true)
            .expect("never cancelled")
    }

    /// [`demonstrator`](HyperParams::demonstrator), asking `poll` before
    /// every shift the check of `rollout` simulates
    /// ([`Rollout::teacher_for_polled`](crate::policy::rollout::Rollout::teacher_for_polled));
    /// `Err(Error::Cancelled)` when it says stop.
    pub fn demonstrator_polled(
        &self,
        line: &std::sync::Arc<crate::line::Line>,
        poll: &mut dyn FnMut() -> bool,
    ) -> crate::error::Result<Option<Box<dyn crate::policy::Policy + Send>>> {
        Ok(self
            .demonstrator_choice_polled(line, poll)?
            .map(crate::policy::rollout::Teacher::build))
    }

    /// The demonstrator [`demonstrator_polled`](HyperParams::demonstrator_polled)
    /// builds, as a choice that can be stored (a checkpoint keeps its
    /// [`spec`](crate::policy::rollout::Teacher::spec)); `None` for `none`.
    pub fn demonstrator_choice_polled(
        &self,
        line: &std::sync::Arc<crate::line::Line>,
        poll: &mut dyn FnMut() -> bool,
    ) -> crate::error::Result<Option<crate::policy::rollout::Teacher>> {
        use crate::policy::rollout::{Rollout, Teacher};
        if self.demo == "rollout" {
            return Rollout::teacher_choice_polled(line, poll)
                .map(Some)
                .ok_or(crate::error::Error::Cancelled);
        }
        Ok(Teacher::from_spec(&self.demo))
    }

    /// Whether `choice` is a demonstrator this run's `demo` can give: the
    /// planner over any rule, or any rule, for `rollout`; that one
    /// demonstrator (or none) otherwise.
    pub fn gives_demonstrator(&self, choice: Option<crate::policy::rollout::Teacher>) -> bool {
        use crate::policy::rollout::Teacher;
        match (self.demo.as_str(), choice) {
            ("rollout", c) => c.is_some(),
            (demo, c) => Teacher::from_spec(demo) == c,
        }
    }

    /// Epsilon at 0-based episode `e`.
    pub fn epsilon(&self, e: usize) -> f64 {
        if self.eps_episodes == 0 || e >= self.eps_episodes {
            return self.eps_end;
        }
        let f = e as f64 / self.eps_episodes as f64;
        self.eps_start + (self.eps_end - self.eps_start) * f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_epsilon_decays() {
        let h = HyperParams::default();
        h.validate("training").unwrap();
        assert_eq!(h.epsilon(0), h.eps_start);
        assert!(h.epsilon(h.eps_episodes / 2) < h.eps_start);
        assert_eq!(h.epsilon(h.eps_episodes + 5), h.eps_end);
    }

    #[test]
    fn unknown_key_and_bad_value_name_the_field() {
        let mut h = HyperParams::default();
        let e = h
            .set("training.taux", "taux", &Value::from(0.1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("training.taux"), "{e}");
        let e = h
            .set("training.batch", "batch", &Value::from(-3))
            .unwrap_err()
            .to_string();
        assert!(e.contains("training.batch"), "{e}");
        h.set("training.tau", "tau", &Value::from(2.0)).unwrap();
        let e = h.validate("training").unwrap_err().to_string();
        assert!(e.contains("training.tau"), "{e}");
    }

    #[test]
    fn networks_and_validation_budgets_are_bounded() {
        let mut h = HyperParams {
            hidden: vec![8; MAX_HIDDEN_LAYERS + 10],
            ..HyperParams::default()
        };
        let e = h.validate("training").unwrap_err().to_string();
        assert!(
            e.contains("training.hidden") && e.contains("41 hidden layers"),
            "{e}"
        );
        h.hidden = vec![8; MAX_HIDDEN_LAYERS];
        h.validate("training").unwrap();
        h.hidden = vec![4096, 4096, 64];
        let e = h.validate("training").unwrap_err().to_string();
        assert!(e.contains("weights between hidden layers"), "{e}");
        h.hidden = vec![64, 64];
        h.select_episodes = MAX_SELECT_EPISODES + 1;
        let e = h.validate("training").unwrap_err().to_string();
        assert!(e.contains("training.select_episodes"), "{e}");
        h.select_episodes = 4;
        h.replay = MAX_REPLAY + 1;
        let e = h.validate("training").unwrap_err().to_string();
        assert!(e.contains("training.replay"), "{e}");
    }
}
