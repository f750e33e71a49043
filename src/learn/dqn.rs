//! DQN: one Q network answers for whichever robot is asked; its input is the
//! robot's one-hot identity followed by its observation, its output one Q
//! value per action. Behaviour is masked epsilon-greedy (the trainer draws
//! the uniform feasible task); targets are double-DQN: the online network
//! picks the masked argmax at the next state, the target network values it.
//! Every sampled epoch contributes one row per robot.

use super::agent::{
    imitating, imitation_margin, mask_neg, masked_argmax_rows, pick, reward_discount, scalar, t2,
    wait_hinge, Dims, Learner, Losses, Shape,
};

/// DQfD's margin between a demonstrated action and the others, in units of
/// the scaled return.
const DQFD_MARGIN: f32 = 0.1;
use super::agent::grads_of;
use super::hyper::HyperParams;
use super::nets::{draw_mlp, hard_update, one_hot, soft_update, Adam, CResult, SMlp};
use super::replay::Batch;
use candle_core::{Tensor, Var};
use rand_chacha::ChaCha8Rng;

pub(crate) struct Dqn {
    dims: Dims,
    h: HyperParams,
    net: SMlp,
    target: SMlp,
    opt: Adam,
}

impl Dqn {
    pub(crate) fn new(dims: Dims, h: &HyperParams, rng: &mut ChaCha8Rng) -> CResult<Dqn> {
        let net = SMlp::from_draws(&[draw_mlp(dims.k + dims.o, &h.hidden, dims.a, rng)])?;
        Ok(Dqn {
            dims,
            h: h.clone(),
            target: net.deep_clone()?,
            opt: Adam::new("stack.actor", net.opt_parts(), 1, h.actor_lr, h.grad_clip),
            net,
        })
    }

    /// Q values `[rows, a]` of `net` on rows `[rows, k + o]`.
    fn q(net: &SMlp, rows: &Tensor, detach: bool) -> CResult<Tensor> {
        net.forward(&rows.unsqueeze(0)?, detach)?.squeeze(0)
    }

    /// Rows `[one-hot k, o_k]` for every robot k, robot-major: `[k * n, k + o]`.
    fn rows(&self, n: usize, obs: &[Vec<f32>]) -> CResult<Tensor> {
        let dm = self.dims;
        let mut parts = Vec::with_capacity(dm.k);
        for (k, o) in obs.iter().enumerate() {
            let id = one_hot(&vec![k; n], dm.k)?;
            parts.push(Tensor::cat(&[id, t2(o, n, dm.o)?], 1)?);
        }
        Tensor::cat(&parts, 0)
    }
}

impl Learner for Dqn {
    fn shape(&self) -> Shape {
        Shape::QShared
    }

    fn act(
        &self,
        robot: usize,
        obs_all: &[f32],
        mask: &[bool],
        _explore: bool,
        rng: &mut ChaCha8Rng,
    ) -> CResult<usize> {
        let q = self.actor_output(robot, obs_all)?;
        Ok(pick(&q, mask, false, 1.0, rng))
    }

    fn actor_output(&self, robot: usize, obs_all: &[f32]) -> CResult<Vec<f32>> {
        let dm = self.dims;
        let mut x = vec![0.0f32; dm.k + dm.o];
        x[robot] = 1.0;
        x[dm.k..].copy_from_slice(&obs_all[robot * dm.o..(robot + 1) * dm.o]);
        self.net.forward_one(0, &x)
    }

    fn target_actions(&self, b: &Batch) -> CResult<Vec<Vec<usize>>> {
        let dm = self.dims;
        let nx = self.rows(b.n, &b.next_obs)?;
        let next_mask: Vec<f32> = b.next_mask.concat();
        let best = masked_argmax_rows(&Self::q(&self.net, &nx, true)?, &next_mask, dm.a)?;
        Ok(best.chunks(b.n).map(<[usize]>::to_vec).collect())
    }

    fn update(&mut self, b: &Batch, _rng: &mut ChaCha8Rng) -> CResult<Losses> {
        let dm = self.dims;
        let n = b.n;
        let x = self.rows(n, &b.obs)?;
        let nx = self.rows(n, &b.next_obs)?;
        let (r, disc) = reward_discount(b, self.h.reward_scale)?;
        let r = Tensor::cat(&vec![r; dm.k], 0)?;
        let disc = Tensor::cat(&vec![disc; dm.k], 0)?;
        let best: Vec<usize> = self.target_actions(b)?.concat();
        let q_next = Self::q(&self.target, &nx, true)?
            .mul(&one_hot(&best, dm.a)?)?
            .sum_keepdim(1)?
            .detach();
        let y = r.add(&q_next.mul(&disc)?)?.detach();
        let acts: Vec<usize> = b.act.concat();
        let q_all = Self::q(&self.net, &x, false)?;
        let q = q_all.mul(&one_hot(&acts, dm.a)?)?.sum_keepdim(1)?;
        let mut loss = q.sub(&y)?.sqr()?.mean_all()?;
        let l = scalar(&loss)?;
        let mask: Vec<f32> = b.mask.concat();
        if let Some(h) = wait_hinge(&q_all, &mask, dm.k * n, dm.a)? {
            loss = loss.add(&h)?;
        }
        if imitating(&self.h) {
            let flags: Vec<f32> = b.demo.concat();
            let mneg = mask_neg(&mask, dm.k * n, dm.a)?;
            if let Some(j) =
                imitation_margin(&q_all, &mneg, &acts, &flags, DQFD_MARGIN, self.h.bc_weight)?
            {
                loss = loss.add(&j)?;
            }
        }
        let grads = loss.backward()?;
        let parts = self.opt.vars.clone();
        self.opt.step(&grads_of(&parts, &grads))?;
        soft_update(&self.net.params("q"), &self.target.params("q"), self.h.tau)?;
        Ok(Losses {
            critic: l,
            actor: l,
        })
    }

    fn critic_step(&mut self, b: &Batch) -> CResult<f32> {
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
        Ok(self.update(b, &mut rng)?.critic)
    }

    fn actor_params(&self) -> Vec<(String, Var)> {
        self.net
            .export(0, "actor.0")
            .expect("the network's stack holds its agent")
    }

    fn set_actor_param(&mut self, name: &str, data: &[f32]) -> CResult<bool> {
        match name.strip_prefix("actor.0.") {
            Some(tail) => self.net.import(0, tail, data),
            None => Ok(false),
        }
    }

    fn all_params(&self) -> Vec<(String, Var)> {
        let mut out = self.net.params("stack.actor");
        out.extend(self.target.params("stack.target_actor"));
        out
    }

    fn optimizers(&self) -> Vec<&Adam> {
        vec![&self.opt]
    }

    fn optimizers_mut(&mut self) -> Vec<&mut Adam> {
        vec![&mut self.opt]
    }

    fn sync_targets(&mut self) -> CResult<()> {
        hard_update(&self.net.params("q"), &self.target.params("q"))
    }
}
