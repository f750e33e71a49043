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
//! `-Q_k(x, d, a)` is back-propagated through the critic into the actor;
//! only the actor's optimizer steps.

use super::agent::{
    imitating, imitation_ce, mask_neg, masked_argmax_rows, pick, q_term, reward_discount, scalar,
    t2, wait_hinge, Dims, Learner, Losses, Shape,
};
use super::hyper::HyperParams;
use super::nets::{
    hard_update, one_hot, soft_update, st_gumbel_softmax, Adam, CResult, Critic, Mlp,
};
use super::replay::Batch;
use candle_core::{Tensor, Var};
use rand_chacha::ChaCha8Rng;

/// The agents of (modified) MADDPG.
pub(crate) struct Maddpg {
    dims: Dims,
    modified: bool,
    h: HyperParams,
    actors: Vec<Mlp>,
    target_actors: Vec<Mlp>,
    critics: Vec<Critic>,
    target_critics: Vec<Critic>,
    actor_opt: Vec<Adam>,
    critic_opt: Vec<Adam>,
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
        let mut actors = Vec::new();
        let mut critics = Vec::new();
        for _ in 0..dims.k {
            actors.push(Mlp::new(dims.o, &h.hidden, dims.a, rng)?);
            critics.push(Critic::new(n_xa, n_d, &h.hidden, h.demand_hidden, rng)?);
        }
        let target_actors = actors.iter().map(Mlp::deep_clone).collect::<CResult<_>>()?;
        let target_critics = critics
            .iter()
            .map(Critic::deep_clone)
            .collect::<CResult<_>>()?;
        let actor_opt = actors
            .iter()
            .enumerate()
            .map(|(k, a)| {
                Adam::new(
                    &format!("actor.{k}"),
                    a.params(&format!("actor.{k}")),
                    h.actor_lr,
                    h.grad_clip,
                )
            })
            .collect();
        let critic_opt = critics
            .iter()
            .enumerate()
            .map(|(k, c)| {
                Adam::new(
                    &format!("critic.{k}"),
                    c.params(&format!("critic.{k}")),
                    h.critic_lr,
                    h.grad_clip,
                )
            })
            .collect();
        Ok(Maddpg {
            dims,
            modified,
            h: h.clone(),
            actors,
            target_actors,
            critics,
            target_critics,
            actor_opt,
            critic_opt,
        })
    }

    /// `x = [s, o_1..o_K, (d)]` for `n` rows.
    fn x(&self, n: usize, s: &[f32], obs: &[Vec<f32>], d: &[f32]) -> CResult<(Tensor, Tensor)> {
        let dm = self.dims;
        let mut parts = vec![t2(s, n, dm.s)?];
        for o in obs {
            parts.push(t2(o, n, dm.o)?);
        }
        let dt = t2(d, n, dm.d)?;
        if !self.modified {
            parts.push(dt.clone());
        }
        Ok((Tensor::cat(&parts, 1)?, dt))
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
        let x = t2(&obs_all[robot * o..(robot + 1) * o], 1, o)?;
        self.actors[robot]
            .forward(&x)?
            .flatten_all()?
            .to_vec1::<f32>()
    }

    fn target_actions(&self, b: &Batch) -> CResult<Vec<Vec<usize>>> {
        let dm = self.dims;
        (0..dm.k)
            .map(|j| {
                let l = self.target_actors[j].forward(&t2(&b.next_obs[j], b.n, dm.o)?)?;
                masked_argmax_rows(&l, &b.next_mask[j], dm.a)
            })
            .collect()
    }

    fn update(&mut self, b: &Batch, rng: &mut ChaCha8Rng) -> CResult<Losses> {
        let dm = self.dims;
        let n = b.n;
        let (x, d) = self.x(n, &b.s, &b.obs, &b.d)?;
        let (nx, nd) = self.x(n, &b.next_s, &b.next_obs, &b.next_d)?;
        let (r, disc) = reward_discount(b, self.h.reward_scale)?;
        let acts: Vec<Tensor> = b
            .act
            .iter()
            .map(|a| one_hot(a, dm.a))
            .collect::<CResult<_>>()?;
        let next_acts: Vec<Tensor> = self
            .target_actions(b)?
            .iter()
            .map(|idx| one_hot(idx, dm.a))
            .collect::<CResult<_>>()?;
        let mut nxa_parts = vec![nx];
        nxa_parts.extend(next_acts);
        let nxa = Tensor::cat(&nxa_parts, 1)?;
        let mut xa_parts = vec![x.clone()];
        xa_parts.extend(acts.iter().cloned());
        let xa = Tensor::cat(&xa_parts, 1)?;
        let mut losses = Losses::default();
        for k in 0..dm.k {
            // Critic.
            let q_next = self.target_critics[k].forward(&nxa, &nd)?.detach();
            let y = r.add(&q_next.mul(&disc)?)?.detach();
            let q = self.critics[k].forward(&xa, &d)?;
            let loss = q.sub(&y)?.sqr()?.mean_all()?;
            losses.critic += scalar(&loss)? / dm.k as f32;
            self.critic_opt[k].step(&loss.backward()?)?;
            // Actor, through the (updated) critic.
            let obs_k = t2(&b.obs[k], n, dm.o)?;
            let logits = self.actors[k].forward(&obs_k)?;
            let mneg = mask_neg(&b.mask[k], n, dm.a)?;
            let ak = st_gumbel_softmax(&logits, &mneg, self.h.gumbel_temp, rng)?;
            let mut parts = vec![x.clone()];
            for (j, a) in acts.iter().enumerate() {
                parts.push(if j == k { ak.clone() } else { a.clone() });
            }
            let xa_pi = Tensor::cat(&parts, 1)?;
            let qa = self.critics[k].forward(&xa_pi, &d)?;
            let mut aloss = q_term(&qa, imitating(&self.h))?;
            if imitating(&self.h) {
                if let Some(bc) =
                    imitation_ce(&logits, &mneg, &b.act[k], &b.demo[k], self.h.bc_weight)?
                {
                    aloss = aloss.add(&bc)?;
                }
            }
            if self.h.actor_reg > 0.0 {
                aloss = aloss.add(&logits.sqr()?.mean_all()?.affine(self.h.actor_reg, 0.0)?)?;
            }
            if let Some(h) = wait_hinge(&logits, &b.mask[k], n, dm.a)? {
                aloss = aloss.add(&h)?;
            }
            losses.actor += scalar(&aloss)? / dm.k as f32;
            self.actor_opt[k].step(&aloss.backward()?)?;
        }
        for k in 0..dm.k {
            let p = format!("actor.{k}");
            soft_update(
                &self.actors[k].params(&p),
                &self.target_actors[k].params(&p),
                self.h.tau,
            )?;
            let p = format!("critic.{k}");
            soft_update(
                &self.critics[k].params(&p),
                &self.target_critics[k].params(&p),
                self.h.tau,
            )?;
        }
        Ok(losses)
    }

    fn actor_params(&self) -> Vec<(String, Var)> {
        self.actors
            .iter()
            .enumerate()
            .flat_map(|(k, a)| a.params(&format!("actor.{k}")))
            .collect()
    }

    fn all_params(&self) -> Vec<(String, Var)> {
        let mut out = Vec::new();
        for k in 0..self.dims.k {
            out.extend(self.actors[k].params(&format!("actor.{k}")));
            out.extend(self.target_actors[k].params(&format!("target_actor.{k}")));
            out.extend(self.critics[k].params(&format!("critic.{k}")));
            out.extend(self.target_critics[k].params(&format!("target_critic.{k}")));
        }
        out
    }

    fn optimizers(&self) -> Vec<&Adam> {
        self.actor_opt
            .iter()
            .chain(self.critic_opt.iter())
            .collect()
    }

    fn optimizers_mut(&mut self) -> Vec<&mut Adam> {
        self.actor_opt
            .iter_mut()
            .chain(self.critic_opt.iter_mut())
            .collect()
    }

    fn sync_targets(&mut self) -> CResult<()> {
        for k in 0..self.dims.k {
            let p = format!("actor.{k}");
            hard_update(
                &self.actors[k].params(&p),
                &self.target_actors[k].params(&p),
            )?;
            let p = format!("critic.{k}");
            hard_update(
                &self.critics[k].params(&p),
                &self.target_critics[k].params(&p),
            )?;
        }
        Ok(())
    }
}
