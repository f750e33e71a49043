//! DDPG: one agent for all robots. Its actor maps every robot's observation
//! (concatenated in robot order) to one head of logits per robot; each head
//! is masked with its robot's mask. The critic is `Q(x, a_1..a_K)` with `x`
//! the global state, every observation and the demand input. Target actions
//! are the masked argmax of every head of the target actor; the actor's
//! loss passes every head through the straight-through Gumbel-softmax and
//! the critic. The networks are the batched ones of `nets` with one agent.

use super::agent::{
    argmax3, grads_of, imitating, mask_neg3, pick, policy_terms, q_terms, rows, scalar, Dims,
    Learner, Losses, Shape,
};
use super::hyper::HyperParams;
use super::nets::{
    draw_critic, draw_mlp, hard_update, soft_update, st_gumbel_softmax, Adam, CResult, Grad,
    SCritic, SMlp,
};
use super::replay::Batch;
use candle_core::{Device, Tensor, Var};
use rand_chacha::ChaCha8Rng;

pub(crate) struct Ddpg {
    dims: Dims,
    h: HyperParams,
    actor: SMlp,
    target_actor: SMlp,
    critic: SCritic,
    target_critic: SCritic,
    actor_opt: Adam,
    critic_opt: Adam,
}

impl Ddpg {
    pub(crate) fn new(dims: Dims, h: &HyperParams, rng: &mut ChaCha8Rng) -> CResult<Ddpg> {
        let actor =
            SMlp::from_draws(&[draw_mlp(dims.k * dims.o, &h.hidden, dims.k * dims.a, rng)])?;
        let n_x = dims.s + dims.k * dims.o + dims.d;
        let n_xa = n_x + dims.k * dims.a;
        let critic = SCritic::from_draws(
            &[draw_critic(n_xa, 0, &h.hidden, h.demand_hidden, rng)],
            n_x,
            dims.k,
            dims.a,
        )?;
        Ok(Ddpg {
            dims,
            h: h.clone(),
            target_actor: actor.deep_clone()?,
            target_critic: critic.deep_clone()?,
            actor_opt: Adam::new("stack.actor", actor.opt_parts(), 1, h.actor_lr, h.grad_clip),
            critic_opt: Adam::new(
                "stack.critic",
                critic.opt_parts(),
                1,
                h.critic_lr,
                h.grad_clip,
            ),
            actor,
            critic,
        })
    }

    /// `x = [s, o_1..o_K, d] [n, ..]` and the joint observation `[1, n, K*o]`.
    fn x(&self, n: usize, s: &[f32], obs: &[Vec<f32>], d: &[f32]) -> CResult<(Tensor, Tensor)> {
        let dm = self.dims;
        let mut parts: Vec<(&[f32], usize)> = vec![(s, dm.s)];
        parts.extend(obs.iter().map(|o| (o.as_slice(), dm.o)));
        let oparts = parts[1..].to_vec();
        parts.push((d, dm.d));
        Ok((rows(n, &parts)?, rows(n, &oparts)?.unsqueeze(0)?))
    }

    /// The heads of a joint output `[1, n, K*a]` as `[K, n, a]`.
    fn heads(&self, out: &Tensor) -> CResult<Tensor> {
        let (_, n, _) = out.dims3()?;
        out.reshape((n, self.dims.k, self.dims.a))?
            .transpose(0, 1)?
            .contiguous()
    }

    fn critic_step_inner(&mut self, b: &Batch, x: &Tensor) -> CResult<f32> {
        let n = b.n;
        let (nx, _) = self.x(n, &b.next_s, &b.next_obs, &b.next_d)?;
        let next_acts = self.target_actions(b)?;
        let q_next = self.target_critic.values(&nx, &nx, &next_acts)?;
        let scale = self.h.reward_scale as f32;
        let y: Vec<f32> = (0..n)
            .map(|r| b.reward[r] * scale + q_next[r] * b.discount[r])
            .collect();
        let first = &self.critic.first;
        let z = first.pre(x, &b.act, |_, _| false)?;
        let (lv, gz, _, rest) = self.critic.sq_error_grads(&z, None, &y, n)?;
        let (gw1, gb1) = first.grad(x, &b.act, |_, _| false, &gz)?;
        let mut gs = vec![Grad::S(&gw1), Grad::S(&gb1)];
        for (w, b) in &rest {
            gs.push(Grad::T(w));
            gs.push(Grad::S(b));
        }
        self.critic_opt.step(&gs)?;
        Ok(lv)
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
        let y = self.actor.forward_one(0, &obs_all[..dm.k * dm.o])?;
        Ok(y[robot * dm.a..(robot + 1) * dm.a].to_vec())
    }

    fn target_actions(&self, b: &Batch) -> CResult<Vec<Vec<usize>>> {
        let (_, nobs) = self.x(b.n, &b.next_s, &b.next_obs, &b.next_d)?;
        let tl = self.heads(&self.target_actor.forward_plain(&nobs)?)?;
        argmax3(&tl, &b.next_mask, b.n, self.dims.a)
    }

    fn update(&mut self, b: &Batch, rng: &mut ChaCha8Rng) -> CResult<Losses> {
        let dm = self.dims;
        let n = b.n;
        let (x, obs) = self.x(n, &b.s, &b.obs, &b.d)?;
        let critic = self.critic_step_inner(b, &x)?;
        let logits = self.heads(&self.actor.forward(&obs, false)?)?;
        let mneg = mask_neg3(&b.mask, n, dm.a)?;
        let ak = st_gumbel_softmax(&logits, &mneg, self.h.gumbel_temp, rng)?;
        let soft_in = ak.transpose(0, 1)?.reshape((1, n, dm.k * dm.a))?;
        let first = &self.critic.first;
        let zc = Tensor::from_vec(
            first.pre(&x, &b.act, |_, _| true)?,
            (1, n, first.h),
            &Device::Cpu,
        )?;
        let z = zc.add(&soft_in.matmul(&first.soft_rows(|_| (0..dm.k).collect())?)?)?;
        let qa = self.critic.forward_from(&z, None, true)?;
        let mut aloss = q_terms(&qa, imitating(&self.h))?;
        if let Some(t) = policy_terms(
            &logits,
            &mneg,
            &b.mask,
            &b.act,
            &b.demo,
            &self.h,
            (n * dm.k * dm.a) as f64,
        )? {
            aloss = aloss.add(&t)?;
        }
        let actor = scalar(&aloss)?;
        let grads = aloss.backward()?;
        let parts = self.actor_opt.vars.clone();
        self.actor_opt.step(&grads_of(&parts, &grads))?;
        let tau = self.h.tau;
        soft_update(&self.actor.params("a"), &self.target_actor.params("a"), tau)?;
        soft_update(
            &self.critic.params("c"),
            &self.target_critic.params("c"),
            tau,
        )?;
        Ok(Losses { critic, actor })
    }

    fn critic_step(&mut self, b: &Batch) -> CResult<f32> {
        let (x, _) = self.x(b.n, &b.s, &b.obs, &b.d)?;
        self.critic_step_inner(b, &x)
    }

    fn actor_params(&self) -> Vec<(String, Var)> {
        self.actor
            .export(0, "actor.0")
            .expect("the actor's stack holds its agent")
    }

    fn set_actor_param(&mut self, name: &str, data: &[f32]) -> CResult<bool> {
        match name.strip_prefix("actor.0.") {
            Some(tail) => self.actor.import(0, tail, data),
            None => Ok(false),
        }
    }

    fn all_params(&self) -> Vec<(String, Var)> {
        let mut out = self.actor.params("stack.actor");
        out.extend(self.target_actor.params("stack.target_actor"));
        out.extend(self.critic.params("stack.critic"));
        out.extend(self.target_critic.params("stack.target_critic"));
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
