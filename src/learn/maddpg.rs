//! MADDPG and the paper's modified MADDPG.
//!
//! Robot `k` has an actor `mu_k(o_k)` (logits over its actions) and a
//! centralised critic `Q_k(x, d, a_1..a_K)`, where `x` is the global state of
//! Eq. 4 followed by every robot's observation and `a_j` are one-hot actions.
//! In the modified critic (paper Fig. 4) the demand input `d` passes a
//! parallel first layer joined to the state-action branch before the second
//! hidden layer; in plain MADDPG `d` is appended to `x`.
//!
//! Critic: `y = r + gamma (1 - done) Q'_k(x', d', a')` with `a'_j` the masked
//! argmax of the target actor `mu'_j(o'_j)` under the stored next-state
//! masks. Actor: `a_k` is the masked straight-through Gumbel-softmax of
//! `mu_k(o_k)`, the other robots keep their stored actions, and the loss
//! `-Q_k(x, d, a)` is back-propagated through the (updated) critic into the
//! actor; only the actor's optimizer steps.
//!
//! The K agents are batched (see `nets`): every critic steps at once, then
//! every actor. Agent `k`'s losses involve only its own networks (the other
//! robots' actions are the stored ones), so this is the per-agent sequence
//! of the paper, with the Gumbel noise drawn in the same order.

use super::agent::{
    argmax3, grads_of, imitating, mask_neg3, pick, policy_terms, q_terms, rows, scalar, stack3,
    Dims, Learner, Losses, Shape,
};
use super::hyper::HyperParams;
use super::nets::{
    draw_critic, draw_mlp, hard_update, soft_update, st_gumbel_softmax, Adam, CResult, Grad,
    SCritic, SMlp,
};
use super::replay::Batch;
use candle_core::{Device, Tensor, Var};
use rand_chacha::ChaCha8Rng;

/// The agents of (modified) MADDPG.
pub(crate) struct Maddpg {
    dims: Dims,
    modified: bool,
    h: HyperParams,
    actors: SMlp,
    target_actors: SMlp,
    critics: SCritic,
    target_critics: SCritic,
    actor_opt: Adam,
    critic_opt: Adam,
}

/// The critic step's inputs: `x`, `d` at the batch's states and next states.
pub(crate) struct Inputs {
    pub(crate) x: Tensor,
    pub(crate) d: Tensor,
    pub(crate) nx: Tensor,
    pub(crate) nd: Tensor,
}

impl Maddpg {
    pub(crate) fn new(
        dims: Dims,
        modified: bool,
        h: &HyperParams,
        rng: &mut ChaCha8Rng,
    ) -> CResult<Maddpg> {
        let n_x = dims.s + dims.k * dims.o + if modified { 0 } else { dims.d };
        let n_xa = n_x + dims.k * dims.a;
        let n_d = if modified { dims.d } else { 0 };
        // The per-agent networks' drawing order: actor k, critic k, ...
        let mut actor_draws = Vec::new();
        let mut critic_draws = Vec::new();
        for _ in 0..dims.k {
            actor_draws.push(draw_mlp(dims.o, &h.hidden, dims.a, rng));
            critic_draws.push(draw_critic(n_xa, n_d, &h.hidden, h.demand_hidden, rng));
        }
        let actors = SMlp::from_draws(&actor_draws)?;
        let critics = SCritic::from_draws(&critic_draws, n_x, dims.k, dims.a)?;
        let actor_opt = Adam::new(
            "actors",
            actors.opt_parts(),
            dims.k,
            h.actor_lr,
            h.grad_clip,
        );
        let critic_opt = Adam::new(
            "critics",
            critics.opt_parts(),
            dims.k,
            h.critic_lr,
            h.grad_clip,
        );
        Ok(Maddpg {
            dims,
            modified,
            h: h.clone(),
            target_actors: actors.deep_clone()?,
            target_critics: critics.deep_clone()?,
            actors,
            critics,
            actor_opt,
            critic_opt,
        })
    }

    /// `x = [s, o_1..o_K, (d)]` and `d` for `n` rows.
    fn x(&self, n: usize, s: &[f32], obs: &[Vec<f32>], d: &[f32]) -> CResult<(Tensor, Tensor)> {
        let dm = self.dims;
        let mut parts: Vec<(&[f32], usize)> = vec![(s, dm.s)];
        parts.extend(obs.iter().map(|o| (o.as_slice(), dm.o)));
        if !self.modified {
            parts.push((d, dm.d));
        }
        Ok((
            rows(n, &parts)?,
            Tensor::from_slice(d, (n, dm.d), &Device::Cpu)?,
        ))
    }

    pub(crate) fn inputs(&self, b: &Batch) -> CResult<Inputs> {
        let (x, d) = self.x(b.n, &b.s, &b.obs, &b.d)?;
        let (nx, nd) = self.x(b.n, &b.next_s, &b.next_obs, &b.next_d)?;
        Ok(Inputs { x, d, nx, nd })
    }

    /// The demand layer's pre-activations as a tensor (`None` without it).
    fn demand_tensor(&self, d: &Tensor) -> CResult<Option<Tensor>> {
        let n = d.dim(0)?;
        match (&self.critics.demand, self.critics.demand_pre(d)?) {
            (Some(dl), Some(v)) => Ok(Some(Tensor::from_vec(v, (dl.c, n, dl.h), &Device::Cpu)?)),
            _ => Ok(None),
        }
    }

    /// Every critic's step on `b`; returns the mean critic loss.
    pub(crate) fn critic_step_on(&mut self, b: &Batch, inp: &Inputs) -> CResult<f32> {
        let dm = self.dims;
        let n = b.n;
        let next_acts = self.target_actions(b)?;
        let q_next = self.target_critics.values(&inp.nx, &inp.nd, &next_acts)?;
        let scale = self.h.reward_scale as f32;
        let y: Vec<f32> = (0..dm.k * n)
            .map(|i| {
                let r = i % n;
                b.reward[r] * scale + q_next[i] * b.discount[r]
            })
            .collect();
        let first = &self.critics.first;
        let z = first.pre(&inp.x, &b.act, |_, _| false)?;
        let zd = self.critics.demand_pre(&inp.d)?;
        let (loss, gz, gzd, rest) = self.critics.sq_error_grads(&z, zd.as_deref(), &y, n)?;
        let (gw1, gb1) = first.grad(&inp.x, &b.act, |_, _| false, &gz)?;
        let gd = match (&self.critics.demand, &gzd) {
            (Some(dl), Some(g)) => Some(dl.grad(&inp.d, &[], |_, _| true, g)?),
            _ => None,
        };
        let mut gs = vec![Grad::S(&gw1), Grad::S(&gb1)];
        if let Some((w, b)) = &gd {
            gs.push(Grad::S(w));
            gs.push(Grad::S(b));
        }
        for (w, b) in &rest {
            gs.push(Grad::S(w));
            gs.push(Grad::S(b));
        }
        let lv = loss / dm.k as f32;
        self.critic_opt.step(&gs)?;
        Ok(lv)
    }

    /// Every actor's step through its (updated) critic; returns the mean
    /// actor loss.
    fn actor_step_on(&mut self, b: &Batch, inp: &Inputs, rng: &mut ChaCha8Rng) -> CResult<f32> {
        let dm = self.dims;
        let n = b.n;
        let obs = stack3(&b.obs, n, dm.o)?;
        let logits = self.actors.forward(&obs, false)?;
        let mneg = mask_neg3(&b.mask, n, dm.a)?;
        let ak = st_gumbel_softmax(&logits, &mneg, self.h.gumbel_temp, rng)?;
        let first = &self.critics.first;
        // Critic k sees robot k's relaxed action and the others' stored ones.
        let zc = Tensor::from_vec(
            first.pre(&inp.x, &b.act, |j, k| j == k)?,
            (dm.k, n, first.h),
            &Device::Cpu,
        )?;
        let soft = first.soft_rows(|k| vec![k])?;
        let z = zc.add(&ak.matmul(&soft)?)?;
        let zd = self.demand_tensor(&inp.d)?;
        let qa = self.critics.forward_from(&z, zd.as_ref(), true)?;
        let mut loss = q_terms(&qa, imitating(&self.h))?;
        if let Some(t) = policy_terms(
            &logits,
            &mneg,
            &b.mask,
            &b.act,
            &b.demo,
            &self.h,
            (n * dm.a) as f64,
        )? {
            loss = loss.add(&t)?;
        }
        let lv = scalar(&loss)? / dm.k as f32;
        let grads = loss.backward()?;
        let parts = self.actor_opt.vars.clone();
        self.actor_opt.step(&grads_of(&parts, &grads))?;
        Ok(lv)
    }
}

impl Learner for Maddpg {
    fn shape(&self) -> Shape {
        Shape::PerRobot
    }

    fn act(
        &self,
        robot: usize,
        obs_all: &[f32],
        mask: &[bool],
        explore: bool,
        rng: &mut ChaCha8Rng,
    ) -> CResult<usize> {
        let logits = self.actor_output(robot, obs_all)?;
        Ok(pick(&logits, mask, explore, self.h.gumbel_temp, rng))
    }

    fn actor_output(&self, robot: usize, obs_all: &[f32]) -> CResult<Vec<f32>> {
        let o = self.dims.o;
        self.actors
            .forward_one(robot, &obs_all[robot * o..(robot + 1) * o])
    }

    fn target_actions(&self, b: &Batch) -> CResult<Vec<Vec<usize>>> {
        let dm = self.dims;
        let l = self
            .target_actors
            .forward_plain(&stack3(&b.next_obs, b.n, dm.o)?)?;
        argmax3(&l, &b.next_mask, b.n, dm.a)
    }

    fn update(&mut self, b: &Batch, rng: &mut ChaCha8Rng) -> CResult<Losses> {
        let inp = self.inputs(b)?;
        let critic = self.critic_step_on(b, &inp)?;
        let actor = self.actor_step_on(b, &inp, rng)?;
        let tau = self.h.tau;
        soft_update(
            &self.actors.params("a"),
            &self.target_actors.params("a"),
            tau,
        )?;
        soft_update(
            &self.critics.params("c"),
            &self.target_critics.params("c"),
            tau,
        )?;
        Ok(Losses { critic, actor })
    }

    fn critic_step(&mut self, b: &Batch) -> CResult<f32> {
        let inp = self.inputs(b)?;
        self.critic_step_on(b, &inp)
    }

    fn actor_params(&self) -> Vec<(String, Var)> {
        (0..self.dims.k)
            .flat_map(|k| {
                self.actors
                    .export(k, &format!("actor.{k}"))
                    .expect("the actors' stacks hold every agent")
            })
            .collect()
    }

    fn set_actor_param(&mut self, name: &str, data: &[f32]) -> CResult<bool> {
        let Some((k, tail)) = name.strip_prefix("actor.").and_then(|r| r.split_once('.')) else {
            return Ok(false);
        };
        match k.parse::<usize>() {
            Ok(k) if k < self.dims.k => self.actors.import(k, tail, data),
            _ => Ok(false),
        }
    }

    fn all_params(&self) -> Vec<(String, Var)> {
        let mut out = self.actors.params("stack.actor");
        out.extend(self.target_actors.params("stack.target_actor"));
        out.extend(self.critics.params("stack.critic"));
        out.extend(self.target_critics.params("stack.target_critic"));
        out
    }

    fn optimizers(&self) -> Vec<&Adam> {
        vec![&self.actor_opt, &self.critic_opt]
    }

    fn optimizers_mut(&mut self) -> Vec<&mut Adam> {
        vec![&mut self.actor_opt, &mut self.critic_opt]
    }

    fn sync_targets(&mut self) -> CResult<()> {
        hard_update(&self.actors.params("a"), &self.target_actors.params("a"))?;
        hard_update(&self.critics.params("c"), &self.target_critics.params("c"))
    }
}
