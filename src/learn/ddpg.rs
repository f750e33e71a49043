//! DDPG: one agent for all robots. Its actor maps every robot's observation
//! (concatenated in robot order) to one head of logits per robot; each head
//! is masked with its robot's mask. The critic is `Q(x, a_1..a_K)` with `x`
//! the global state, every observation and the demand input. Target actions
//! are the masked argmax of every head of the target actor; the actor's
//! loss passes every head through the straight-through Gumbel-softmax and
//! the critic.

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

pub(crate) struct Ddpg {
    dims: Dims,
    h: HyperParams,
    actor: Mlp,
    target_actor: Mlp,
    critic: Critic,
    target_critic: Critic,
    actor_opt: Adam,
    critic_opt: Adam,
}

impl Ddpg {
    pub(crate) fn new(dims: Dims, h: &HyperParams, rng: &mut ChaCha8Rng) -> CResult<Ddpg> {
        let actor = Mlp::new(dims.k * dims.o, &h.hidden, dims.k * dims.a, rng)?;
        let n_xa = dims.s + dims.k * dims.o + dims.d + dims.k * dims.a;
        let critic = Critic::new(n_xa, 0, &h.hidden, h.demand_hidden, rng)?;
        Ok(Ddpg {
            dims,
            h: h.clone(),
            target_actor: actor.deep_clone()?,
            target_critic: critic.deep_clone()?,
            actor_opt: Adam::new("actor.0", actor.params("actor.0"), h.actor_lr, h.grad_clip),
            critic_opt: Adam::new(
                "critic.0",
                critic.params("critic.0"),
                h.critic_lr,
                h.grad_clip,
            ),
            actor,
            critic,
        })
    }

    fn x(&self, n: usize, s: &[f32], obs: &[Vec<f32>], d: &[f32]) -> CResult<(Tensor, Tensor)> {
        let dm = self.dims;
        let mut parts = vec![t2(s, n, dm.s)?];
        let mut os = Vec::new();
        for o in obs {
            let t = t2(o, n, dm.o)?;
            parts.push(t.clone());
            os.push(t);
        }
        parts.push(t2(d, n, dm.d)?);
        Ok((Tensor::cat(&parts, 1)?, Tensor::cat(&os, 1)?))
    }
}

impl Learner for Ddpg {
    fn shape(&self) -> Shape {
        Shape::Joint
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
        let dm = self.dims;
        let x = t2(obs_all, 1, dm.k * dm.o)?;
        let y = self.actor.forward(&x)?.flatten_all()?.to_vec1::<f32>()?;
        Ok(y[robot * dm.a..(robot + 1) * dm.a].to_vec())
    }

    fn target_actions(&self, b: &Batch) -> CResult<Vec<Vec<usize>>> {
        let dm = self.dims;
        let (_, nobs) = self.x(b.n, &b.next_s, &b.next_obs, &b.next_d)?;
        let tl = self.target_actor.forward(&nobs)?;
        (0..dm.k)
            .map(|j| masked_argmax_rows(&tl.narrow(1, j * dm.a, dm.a)?, &b.next_mask[j], dm.a))
            .collect()
    }

    fn update(&mut self, b: &Batch, rng: &mut ChaCha8Rng) -> CResult<Losses> {
        let dm = self.dims;
        let n = b.n;
        let (x, obs) = self.x(n, &b.s, &b.obs, &b.d)?;
        let (nx, _) = self.x(n, &b.next_s, &b.next_obs, &b.next_d)?;
        let (r, disc) = reward_discount(b, self.h.reward_scale)?;
        let none = Tensor::zeros((n, 1), candle_core::DType::F32, &candle_core::Device::Cpu)?;
        let mut nparts = vec![nx];
        for idx in self.target_actions(b)? {
            nparts.push(one_hot(&idx, dm.a)?);
        }
        let nxa = Tensor::cat(&nparts, 1)?;
        let mut parts = vec![x.clone()];
        for j in 0..dm.k {
            parts.push(one_hot(&b.act[j], dm.a)?);
        }
        let xa = Tensor::cat(&parts, 1)?;
        let q_next = self.target_critic.forward(&nxa, &none)?.detach();
        let y = r.add(&q_next.mul(&disc)?)?.detach();
        let q = self.critic.forward(&xa, &none)?;
        let loss = q.sub(&y)?.sqr()?.mean_all()?;
        let mut losses = Losses {
            critic: scalar(&loss)?,
            actor: 0.0,
        };
        self.critic_opt.step(&loss.backward()?)?;
        let logits = self.actor.forward(&obs)?;
        let mut parts = vec![x];
        let mut hinge: Option<Tensor> = None;
        let mut bc: Option<Tensor> = None;
        for j in 0..dm.k {
            let head = logits.narrow(1, j * dm.a, dm.a)?;
            let mneg = mask_neg(&b.mask[j], n, dm.a)?;
            parts.push(st_gumbel_softmax(&head, &mneg, self.h.gumbel_temp, rng)?);
            if imitating(&self.h) {
                if let Some(c) =
                    imitation_ce(&head, &mneg, &b.act[j], &b.demo[j], self.h.bc_weight)?
                {
                    bc = Some(match bc {
                        Some(x) => c.add(&x)?,
                        None => c,
                    });
                }
            }
            if let Some(h) = wait_hinge(&head, &b.mask[j], n, dm.a)? {
                hinge = Some(match hinge {
                    Some(x) => h.add(&x)?,
                    None => h,
                });
            }
        }
        let qa = self.critic.forward(&Tensor::cat(&parts, 1)?, &none)?;
        let mut aloss = q_term(&qa, imitating(&self.h))?;
        if let Some(c) = bc {
            aloss = aloss.add(&c)?;
        }
        if self.h.actor_reg > 0.0 {
            aloss = aloss.add(&logits.sqr()?.mean_all()?.affine(self.h.actor_reg, 0.0)?)?;
        }
        if let Some(h) = hinge {
            aloss = aloss.add(&h)?;
        }
        losses.actor = scalar(&aloss)?;
        self.actor_opt.step(&aloss.backward()?)?;
        soft_update(
            &self.actor.params("a"),
            &self.target_actor.params("a"),
            self.h.tau,
        )?;
        soft_update(
            &self.critic.params("c"),
            &self.target_critic.params("c"),
            self.h.tau,
        )?;
        Ok(losses)
    }

    fn actor_params(&self) -> Vec<(String, Var)> {
        self.actor.params("actor.0")
    }

    fn all_params(&self) -> Vec<(String, Var)> {
        let mut out = self.actor.params("actor.0");
        out.extend(self.target_actor.params("target_actor.0"));
        out.extend(self.critic.params("critic.0"));
        out.extend(self.target_critic.params("target_critic.0"));
        out
    }

    fn optimizers(&self) -> Vec<&Adam> {
        vec![&self.actor_opt, &self.critic_opt]
    }

    fn optimizers_mut(&mut self) -> Vec<&mut Adam> {
        vec![&mut self.actor_opt, &mut self.critic_opt]
    }

    fn sync_targets(&mut self) -> CResult<()> {
        hard_update(&self.actor.params("a"), &self.target_actor.params("a"))?;
        hard_update(&self.critic.params("c"), &self.target_critic.params("c"))
    }
}
