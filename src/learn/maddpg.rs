//! MADDPG and the paper's modified MADDPG.
//!
//! Robot `k` has an actor `mu_k(o_k)` (logits over its actions) and a
//! centralised critic `Q_k(x, d, a_1..a_K)`, where `x` is the global state of
//! Eq. 4 followed by every robot's observation (the features all robots see
//! alike once, see [`Maddpg::x`]) and `a_j` are one-hot actions.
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
//! The K agents are batched (see `nets`): every critic of a group steps at
//! once, then every actor. Agent `k`'s losses involve only its own networks
//! (the other robots' actions are the stored ones), so this is the
//! per-agent sequence of the paper.
//!
//! The agents are split into at most [`GROUPS`] groups of consecutive
//! robots, each with its own stacks, optimizers and stream of Gumbel noise
//! (seeded from the update's stream in group order), and the groups of an
//! update run on two threads, the caller's and a helper of the learner's
//! own ([`Pair`]), when the machine has more than one core, in turn
//! otherwise. The split depends on
//! the number of robots only, never on the machine: a run gives the same
//! bytes on one core or two.
//!
//! With `HyperParams::shared_critic` every robot's critic is one network
//! (the reward is shared, so the per-robot critics all learn the same
//! `Q(x, d, a)`): it steps once per update on every robot's next actions
//! (its target values and forward pass on the two threads), then each
//! group's actors step through it, robot `k` through its own action slot;
//! the groups then hold actors only.
//!
//! With `HyperParams::share_actors` every robot's actor is one network
//! (parameter sharing): each group holds a copy of it, stacked once, whose
//! batch is all of the group's robots' rows; an update sums the groups'
//! gradients (in group order) and every group steps its copy on that sum,
//! so the copies stay the same bits. The policy file holds the network as
//! every robot's actor.

use super::agent::{argmax3, imitating, pick, stack3, Dims, Learner, Losses, Shape};
use super::hyper::HyperParams;
use super::nets::actor::{actor_loss_grads, ActorBatch, ActorTerms};
use super::nets::{
    draw_critic, draw_mlp, gumbel_one, hard_update, soft_update, Adam, CResult, CriticDraw, Draw,
    Grad, SCritic, SLin, SMlp,
};
use super::pair::Pair;
use super::replay::Batch;
use candle_core::{Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::borrow::Cow;
use std::sync::OnceLock;

/// The most groups the agents are split into (see the module's docs).
pub(crate) const GROUPS: usize = 2;

/// The groups of `k` robots: `(first robot, robots)`, the larger first.
pub(crate) fn group_ranges(k: usize) -> Vec<(usize, usize)> {
    let g = k.clamp(1, GROUPS);
    let mut out = Vec::with_capacity(g);
    let mut k0 = 0;
    for i in 0..g {
        let c = k / g + usize::from(i < k % g);
        out.push((k0, c));
        k0 += c;
    }
    out
}

/// Threads the groups of an update may use: the machine's cores.
fn cores() -> usize {
    static CORES: OnceLock<usize> = OnceLock::new();
    *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// The threads a learner's groups run on: the caller's and a helper of its
/// own, dropped with the learner (nothing outlives a run, and concurrent
/// runs do not share threads); `None` on one core or when no thread can
/// start.
fn group_pool() -> Option<Pair> {
    if cores() < 2 {
        return None;
    }
    Pair::new("fmsched-agents")
}

/// `f` on every group (at most two), on `pool`'s threads if given;
/// results in group order.
fn each_group<R: Send>(
    groups: &mut [Group],
    pool: Option<&Pair>,
    f: impl Fn(&mut Group) -> CResult<R> + Sync,
) -> CResult<Vec<R>> {
    debug_assert!(groups.len() <= 2, "GROUPS is 2");
    match (groups, pool) {
        ([g0, g1], Some(p)) => {
            let (r0, r1) = p.join(|| f(g0), || f(g1));
            Ok(vec![r0?, r1?])
        }
        (gs, _) => gs.iter_mut().map(f).collect(),
    }
}

/// `first` on every group, then `then` on every group with all of the
/// first phase's results (in group order); each phase on `pool`'s threads
/// if given.
fn each_group2<P: Send + Sync, R: Send>(
    groups: &mut [Group],
    pool: Option<&Pair>,
    first: impl Fn(&Group) -> CResult<P> + Sync,
    then: impl Fn(&mut Group, &[P]) -> CResult<R> + Sync,
) -> CResult<Vec<R>> {
    let ps = each_group(groups, pool, |g| first(g))?;
    each_group(groups, pool, |g| then(g, &ps))
}

/// The gradients `(w, b)` of every layer of a group's actors.
type Grads = Vec<(Vec<f32>, Vec<f32>)>;

/// One actor for every robot (`HyperParams::share_actors`): the groups'
/// gradients of their copies of it (`Some` from every group) summed in
/// group order, then every group's copy and its targets stepped on the
/// sum, so the copies stay the same bits. Nothing when the groups have
/// stepped their own actors (`None`).
fn step_shared_actor(
    groups: &mut [Group],
    pool: Option<&Pair>,
    grads: impl Iterator<Item = Option<Grads>>,
    tau: f64,
) -> CResult<()> {
    let mut total: Option<Grads> = None;
    for g in grads.flatten() {
        match &mut total {
            None => total = Some(g),
            Some(t) => {
                for ((tw, tb), (w, b)) in t.iter_mut().zip(&g) {
                    tw.iter_mut().zip(w).for_each(|(s, v)| *s += v);
                    tb.iter_mut().zip(b).for_each(|(s, v)| *s += v);
                }
            }
        }
    }
    let Some(total) = total else {
        return Ok(());
    };
    each_group(groups, pool, |g| {
        g.step_actors(&total)?;
        g.soft_update(tau)
    })?;
    Ok(())
}

/// Gumbel noise `[c, n, a]` for the feasible actions of `masks` (per agent
/// `[n, a]`, 1 = feasible), in row-major order; 0 for the others, whose
/// relaxed action is 0 whatever their noise (their logits carry
/// `MASK_NEG`).
fn masked_gumbel(masks: &[Vec<f32>], n: usize, a: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let mut out = vec![0.0f32; masks.len() * n * a];
    for (k, m) in masks.iter().enumerate() {
        for (i, &f) in m.iter().enumerate().take(n * a) {
            if f > 0.5 {
                out[k * n * a + i] = gumbel_one(rng);
            }
        }
    }
    out
}

/// Stacked critics (one per agent of a group, or the one shared critic),
/// their targets and their optimizer.
struct Critics {
    net: SCritic,
    target: SCritic,
    opt: Adam,
}

impl Critics {
    fn new(
        tag: &str,
        draws: &[CriticDraw],
        n_x: usize,
        dims: Dims,
        h: &HyperParams,
    ) -> CResult<Critics> {
        let net = SCritic::from_draws(draws, n_x, dims.k, dims.a)?;
        let opt = Adam::new(
            &format!("critics{tag}"),
            net.opt_parts(),
            draws.len(),
            h.critic_lr,
            h.grad_clip,
        );
        Ok(Critics {
            target: net.deep_clone()?,
            net,
            opt,
        })
    }

    /// The critics' step towards the targets of the robots' next actions
    /// `next_acts` (every robot's); returns the sum of their losses. With
    /// `pool` the target values and the forward pass run on its two
    /// threads (the same values either way).
    fn step(
        &mut self,
        b: &Batch,
        inp: &Inputs,
        next_acts: &[Vec<usize>],
        scale: f32,
        pool: Option<&Pair>,
    ) -> CResult<f32> {
        let n = b.n;
        let c = self.net.first.c;
        let target = || self.target.values(&inp.nx, &inp.nd, next_acts);
        let online = || -> CResult<_> {
            let z = self.net.first.pre(&inp.x, &b.act, |_, _| false)?;
            Ok((z, self.net.demand_pre(&inp.d)?))
        };
        let (q_next, zs) = match pool {
            Some(p) => p.join(target, online),
            None => (target(), online()),
        };
        let (q_next, (z, zd)) = (q_next?, zs?);
        let y: Vec<f32> = (0..c * n)
            .map(|i| {
                let r = i % n;
                b.reward[r] * scale + q_next[i] * b.discount[r]
            })
            .collect();
        let first = &self.net.first;
        let (loss, gz, gzd, rest) = self.net.sq_error_grads(&z, zd.as_deref(), &y, n)?;
        let (gw1, gb1) = first.grad(&inp.x, &b.act, |_, _| false, &gz)?;
        let gd = match (&self.net.demand, &gzd) {
            (Some(dl), Some(g)) => Some(dl.grad(&inp.d, &[], |_, _| true, g)?),
            _ => None,
        };
        let mut gs = vec![Grad::S(&gw1), Grad::S(&gb1)];
        if let Some((w, b)) = &gd {
            gs.push(Grad::S(w));
            gs.push(Grad::S(b));
        }
        for (w, b) in &rest {
            gs.push(Grad::T(w));
            gs.push(Grad::S(b));
        }
        self.opt.step(&gs)?;
        Ok(loss)
    }

    /// The first layers' share of the actors' step for agents `k0 .. k0 +
    /// c`, each through its own critic (critic `k` of these stacks).
    fn own_view(&self, b: &Batch, inp: &Inputs, k0: usize) -> CResult<CriticView<'_>> {
        let first = &self.net.first;
        Ok(CriticView {
            zc: first.pre(&inp.x, &b.act, |j, k| j == k0 + k)?,
            soft_rows: first.soft_rows(|k| vec![k0 + k])?,
            zd: self.net.demand_pre(&inp.d)?,
            rest: Cow::Borrowed(&self.net.rest),
        })
    }

    /// The same for agents `k0 .. k0 + c` all through this one shared
    /// critic: `base` is its first layer without any action, `zd` its
    /// demand layer's pre-activations (both `[1, n, _]`).
    fn shared_view(
        &self,
        b: &Batch,
        base: &[f32],
        zd: Option<&[f32]>,
        k0: usize,
        c: usize,
    ) -> CResult<CriticView<'static>> {
        let first = &self.net.first;
        let slots: Vec<usize> = (k0..k0 + c).collect();
        Ok(CriticView {
            zc: first.pre_leaving_out(base, &b.act, &slots)?,
            soft_rows: first.slot_rows(&slots)?,
            zd: zd.map(|v| v.repeat(c)),
            rest: Cow::Owned(
                self.net
                    .rest
                    .iter()
                    .map(|l| l.repeat(c))
                    .collect::<CResult<_>>()?,
            ),
        })
    }

    fn soft_update(&self, tau: f64) -> CResult<()> {
        soft_update(&self.net.params("c"), &self.target.params("c"), tau)
    }

    fn sync(&self) -> CResult<()> {
        hard_update(&self.net.params("c"), &self.target.params("c"))
    }

    /// `{prefix}.critic..` and `{prefix}.target_critic..`.
    fn params(&self, prefix: &str) -> Vec<(String, Var)> {
        let mut out = self.net.params(&format!("{prefix}.critic"));
        out.extend(self.target.params(&format!("{prefix}.target_critic")));
        out
    }
}

/// What the actors' step of `c` agents takes from their critics (with the
/// critics' weights as constants): see `nets::actor::ActorBatch`.
struct CriticView<'a> {
    zc: Vec<f32>,
    soft_rows: Tensor,
    zd: Option<Vec<f32>>,
    /// The critics' later layers, stacked per agent.
    rest: Cow<'a, [SLin]>,
}

/// Agents `k0 .. k0 + c`: their stacked actors and optimizer, and their
/// critics unless the robots share one critic.
struct Group {
    k0: usize,
    c: usize,
    /// One actor for the group's robots (`HyperParams::share_actors`): a
    /// stack of one network.
    shares_actor: bool,
    actors: SMlp,
    target_actors: SMlp,
    actor_opt: Adam,
    critics: Option<Critics>,
}

/// The agents of (modified) MADDPG.
pub(crate) struct Maddpg {
    dims: Dims,
    modified: bool,
    h: HyperParams,
    groups: Vec<Group>,
    /// The one critic of every robot (`HyperParams::shared_critic`); the
    /// groups then have none.
    shared_critic: Option<Critics>,
    /// The threads the groups run on (none: in turn on the caller's); the
    /// results are the same either way.
    pool: Option<Pair>,
    /// The observation features every robot sees alike, and those that
    /// depend on the robot (see [`Maddpg::x`]).
    shared: Vec<usize>,
    own: Vec<usize>,
}

/// The critic step's inputs: `x`, `d` at the batch's states and next states.
pub(crate) struct Inputs {
    pub(crate) x: Tensor,
    pub(crate) d: Tensor,
    pub(crate) nx: Tensor,
    pub(crate) nd: Tensor,
}

impl Group {
    /// The group's actors, and its critics from `critic_draws` (none for
    /// a shared critic).
    #[allow(clippy::too_many_arguments)]
    fn new(
        tag: &str,
        k0: usize,
        actor_draws: &[Vec<Draw>],
        critic_draws: Option<&[CriticDraw]>,
        n_x: usize,
        dims: Dims,
        h: &HyperParams,
    ) -> CResult<Group> {
        let c = actor_draws.len();
        // A shared actor: the first draw, robot 0's (the others are drawn
        // all the same, so the critics start as without sharing).
        let actors = SMlp::from_draws(if h.share_actors {
            &actor_draws[..1]
        } else {
            actor_draws
        })?;
        let actor_opt = Adam::new(
            &format!("actors{tag}"),
            actors.opt_parts(),
            actors.agents(),
            h.actor_lr,
            h.grad_clip,
        );
        let critics = critic_draws
            .map(|d| Critics::new(tag, d, n_x, dims, h))
            .transpose()?;
        Ok(Group {
            k0,
            c,
            shares_actor: h.share_actors,
            target_actors: actors.deep_clone()?,
            actors,
            actor_opt,
            critics,
        })
    }

    /// The index in the actors' stack of the group's `k`-th robot.
    fn actor_index(&self, k: usize) -> usize {
        if self.shares_actor {
            0
        } else {
            k
        }
    }

    /// This group's slice of per-robot batch columns.
    fn mine<'a, T>(&self, v: &'a [T]) -> &'a [T] {
        &v[self.k0..self.k0 + self.c]
    }

    /// The target actors' actions at the batch's next states.
    fn target_actions(&self, b: &Batch, dm: Dims) -> CResult<Vec<Vec<usize>>> {
        let l = self
            .target_actors
            .forward_plain(&stack3(self.mine(&b.next_obs), b.n, dm.o)?)?;
        argmax3(&l, self.mine(&b.next_mask), b.n, dm.a)
    }

    /// The group's own critics (present unless the critic is shared).
    fn own_critics(&mut self) -> CResult<&mut Critics> {
        match self.critics.as_mut() {
            Some(c) => Ok(c),
            None => candle_core::bail!("the group has no critics of its own"),
        }
    }

    /// The group's actors' loss through their (updated) critics as `view`
    /// gives them, with the Gumbel noise `noise` (`[c, n, a]`), and its
    /// gradients (see [`Group::step_actors`]): the sum of their losses.
    /// Forward and backward by hand (see `nets::actor`).
    #[allow(clippy::type_complexity)]
    fn actor_grads(
        &self,
        b: &Batch,
        view: CriticView<'_>,
        noise: &[f32],
        dm: Dims,
        h: &HyperParams,
    ) -> CResult<(f32, Vec<(Vec<f32>, Vec<f32>)>)> {
        let n = b.n;
        // Critic k sees robot k's relaxed action and the others' stored ones.
        let batch = ActorBatch {
            obs: &stack3(self.mine(&b.obs), n, dm.o)?,
            masks: self.mine(&b.mask),
            acts: self.mine(&b.act),
            demos: self.mine(&b.demo),
            noise,
            zc: view.zc,
            soft_rows: view.soft_rows,
            zd: view.zd,
        };
        let terms = ActorTerms {
            temp: h.gumbel_temp as f32,
            imitating: imitating(h),
            bc_weight: h.bc_weight,
            actor_reg: h.actor_reg,
            reg_div: (n * dm.a) as f64,
        };
        actor_loss_grads(&self.actors, &view.rest, &batch, terms)
    }

    /// The actors' optimizer step on the gradients of
    /// [`Group::actor_grads`].
    fn step_actors(&mut self, grads: &[(Vec<f32>, Vec<f32>)]) -> CResult<()> {
        let gs: Vec<Grad> = grads
            .iter()
            .flat_map(|(w, b)| [Grad::S(w), Grad::S(b)])
            .collect();
        self.actor_opt.step(&gs)?;
        Ok(())
    }

    /// The autograd form of [`Group::actor_step`]'s loss through the
    /// group's own critics (the reference its tests compare against): the
    /// loss and the gradients `(w, b)` of every actor layer.
    #[cfg(test)]
    #[allow(clippy::type_complexity)]
    fn actor_loss_autograd(
        &self,
        b: &Batch,
        inp: &Inputs,
        noise: &[f32],
        dm: Dims,
        h: &HyperParams,
    ) -> CResult<(f32, Vec<(Vec<f32>, Vec<f32>)>)> {
        use super::agent::{mask_neg3, policy_terms, q_terms, scalar};
        use super::nets::{st_gumbel_softmax_with, values};
        let n = b.n;
        let k0 = self.k0;
        let critics = &self.critics.as_ref().expect("own critics").net;
        let obs = stack3(self.mine(&b.obs), n, dm.o)?;
        let logits = self.actors.forward(&obs, false)?;
        let masks = self.mine(&b.mask);
        let mneg = mask_neg3(masks, n, dm.a)?;
        let ak = st_gumbel_softmax_with(&logits, &mneg, h.gumbel_temp, noise.to_vec())?;
        let first = &critics.first;
        let zc = Tensor::from_vec(
            first.pre(&inp.x, &b.act, |j, k| j == k0 + k)?,
            (self.c, n, first.h),
            &Device::Cpu,
        )?;
        let soft = first.soft_rows(|k| vec![k0 + k])?;
        let z = zc.add(&ak.matmul(&soft)?)?;
        let zd = match (&critics.demand, critics.demand_pre(&inp.d)?) {
            (Some(dl), Some(v)) => Some(Tensor::from_vec(v, (dl.c, n, dl.h), &Device::Cpu)?),
            _ => None,
        };
        let qa = critics.forward_from(&z, zd.as_ref(), true)?;
        let mut loss = q_terms(&qa, imitating(h))?;
        if let Some(t) = policy_terms(
            &logits,
            &mneg,
            masks,
            self.mine(&b.act),
            self.mine(&b.demo),
            h,
            (n * dm.a) as f64,
        )? {
            loss = loss.add(&t)?;
        }
        let grads = loss.backward()?;
        let mut out = Vec::new();
        for l in &self.actors.layers {
            let g = |v: &Var| -> CResult<Vec<f32>> {
                match grads.get(v.as_tensor()) {
                    Some(t) => t.flatten_all()?.to_vec1::<f32>(),
                    None => Ok(vec![0.0; v.elem_count()]),
                }
            };
            out.push((g(&l.w)?, g(&l.b)?));
        }
        let _ = values;
        Ok((scalar(&loss)?, out))
    }

    /// The soft update of the actors' targets, and of the critics' if the
    /// group has its own.
    fn soft_update(&self, tau: f64) -> CResult<()> {
        soft_update(
            &self.actors.params("a"),
            &self.target_actors.params("a"),
            tau,
        )?;
        match &self.critics {
            Some(c) => c.soft_update(tau),
            None => Ok(()),
        }
    }
}

impl Maddpg {
    /// The agents for a problem of sizes `dims` whose observations depend
    /// on the observing robot at the indices `own` (see
    /// `ObsLayout::robot_features`).
    pub(crate) fn new(
        dims: Dims,
        own: &[usize],
        modified: bool,
        h: &HyperParams,
        rng: &mut ChaCha8Rng,
    ) -> CResult<Maddpg> {
        let own: Vec<usize> = own.iter().copied().filter(|&i| i < dims.o).collect();
        let shared: Vec<usize> = (0..dims.o).filter(|i| !own.contains(i)).collect();
        let n_x = dims.s + shared.len() + dims.k * own.len() + if modified { 0 } else { dims.d };
        let n_xa = n_x + dims.k * dims.a;
        let n_d = if modified { dims.d } else { 0 };
        // The per-agent networks' drawing order: actor k, critic k, ...
        let mut actor_draws = Vec::new();
        let mut critic_draws = Vec::new();
        for _ in 0..dims.k {
            actor_draws.push(draw_mlp(dims.o, &h.hidden, dims.a, rng));
            critic_draws.push(draw_critic(n_xa, n_d, &h.hidden, h.demand_hidden, rng));
        }
        let ranges = group_ranges(dims.k);
        // A shared critic is the first robot's critic draw (the others are
        // drawn all the same, so the actors start as without sharing).
        let shared_critic = if h.shared_critic {
            Some(Critics::new(".shared", &critic_draws[..1], n_x, dims, h)?)
        } else {
            None
        };
        let groups = ranges
            .iter()
            .enumerate()
            .map(|(g, &(k0, c))| {
                let tag = if ranges.len() == 1 {
                    String::new()
                } else {
                    format!(".g{g}")
                };
                // A shared actor starts as robot 0's in every group.
                let draws = if h.share_actors {
                    Cow::Owned(vec![actor_draws[0].clone(); c])
                } else {
                    Cow::Borrowed(&actor_draws[k0..k0 + c])
                };
                Group::new(
                    &tag,
                    k0,
                    &draws,
                    (!h.shared_critic).then(|| &critic_draws[k0..k0 + c]),
                    n_x,
                    dims,
                    h,
                )
            })
            .collect::<CResult<_>>()?;
        let groups_len = ranges.len();
        Ok(Maddpg {
            dims,
            modified,
            h: h.clone(),
            groups,
            shared_critic,
            pool: if groups_len > 1 { group_pool() } else { None },
            shared,
            own,
        })
    }

    /// The critics' input `x = [s, o_1 shared, o_1 own, .., o_K own, (d)]`
    /// and `d` for `n` rows. Every robot's observation is taken in the same
    /// plant state apart from the assignments made before its turn in the
    /// epoch, which the critics see as the other robots' actions; so the
    /// features all robots see alike enter once (from robot 1, who observes
    /// the epoch's state before any assignment) and each robot's own
    /// features (position, team features) once per robot. Nearly the
    /// information of every observation in full (a later robot's flags,
    /// e.g. `blocked` after an earlier robot claimed a slot, follow from the
    /// state and the actions, but the exact counts behind them are robot
    /// 1's), with a first layer about `K` times narrower on many-robot
    /// lines.
    fn x(&self, n: usize, s: &[f32], obs: &[Vec<f32>], d: &[f32]) -> CResult<(Tensor, Tensor)> {
        let dm = self.dims;
        let w =
            dm.s + self.shared.len() + dm.k * self.own.len() + if self.modified { 0 } else { dm.d };
        let mut v = Vec::with_capacity(n * w);
        for r in 0..n {
            v.extend_from_slice(&s[r * dm.s..(r + 1) * dm.s]);
            let o0 = &obs[0][r * dm.o..(r + 1) * dm.o];
            v.extend(self.shared.iter().map(|&i| o0[i]));
            for ok in obs {
                let o = &ok[r * dm.o..(r + 1) * dm.o];
                v.extend(self.own.iter().map(|&i| o[i]));
            }
            if !self.modified {
                v.extend_from_slice(&d[r * dm.d..(r + 1) * dm.d]);
            }
        }
        Ok((
            Tensor::from_vec(v, (n, w), &Device::Cpu)?,
            Tensor::from_slice(d, (n, dm.d), &Device::Cpu)?,
        ))
    }

    /// The critics' inputs of `b`'s states and of its next states, one on
    /// each of the pool's threads if there is one.
    pub(crate) fn inputs(&self, b: &Batch) -> CResult<Inputs> {
        let now = || self.x(b.n, &b.s, &b.obs, &b.d);
        let next = || self.x(b.n, &b.next_s, &b.next_obs, &b.next_d);
        let (now, next) = match self.pool.as_ref() {
            Some(p) => p.join(now, next),
            None => (now(), next()),
        };
        let ((x, d), (nx, nd)) = (now?, next?);
        Ok(Inputs { x, d, nx, nd })
    }

    /// The group of `robot` and the robot's index in it.
    fn group_of(&self, robot: usize) -> (&Group, usize) {
        let g = self
            .groups
            .iter()
            .find(|g| robot < g.k0 + g.c)
            .expect("robot within the line");
        (g, robot - g.k0)
    }

    /// The name prefix of group `g`'s stacked variables.
    fn stack_prefix(&self, g: usize) -> String {
        if self.groups.len() == 1 {
            "stack".into()
        } else {
            format!("stack.g{g}")
        }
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
        let (g, k) = self.group_of(robot);
        g.actors
            .forward_one(g.actor_index(k), &obs_all[robot * o..(robot + 1) * o])
    }

    fn target_actions(&self, b: &Batch) -> CResult<Vec<Vec<usize>>> {
        let mut out = Vec::with_capacity(self.dims.k);
        for g in &self.groups {
            out.extend(g.target_actions(b, self.dims)?);
        }
        Ok(out)
    }

    fn update(&mut self, b: &Batch, rng: &mut ChaCha8Rng) -> CResult<Losses> {
        let dm = self.dims;
        let inp = self.inputs(b)?;
        // Each group draws its actors' Gumbel noise from a stream of its
        // own, seeded here in group order (so on its thread, and the same
        // whatever runs it).
        let seeds: Vec<(usize, u64)> = self.groups.iter().map(|g| (g.k0, rng.random())).collect();
        let (h, scale) = (&self.h, self.h.reward_scale as f32);
        let noise_of = |g: &Group| {
            let seed = seeds.iter().find(|s| s.0 == g.k0).map_or(0, |s| s.1);
            masked_gumbel(
                g.mine(&b.mask),
                b.n,
                dm.a,
                &mut ChaCha8Rng::seed_from_u64(seed),
            )
        };
        let first = |g: &Group| g.target_actions(b, dm);
        let k = dm.k as f32;
        // A group's actors step on their gradients at once; one actor for
        // every robot steps on the groups' sum once every group has its
        // share (`step_shared_actor`).
        let step_own = |g: &mut Group, grads: Grads| -> CResult<Option<Grads>> {
            if h.share_actors {
                return Ok(Some(grads));
            }
            g.step_actors(&grads)?;
            g.soft_update(h.tau)?;
            Ok(None)
        };
        let Some(shared) = self.shared_critic.as_mut() else {
            // Every group steps its own critics, then its actors.
            let outs = each_group2(&mut self.groups, self.pool.as_ref(), first, |g, acts| {
                let next_acts: Vec<Vec<usize>> = acts.iter().flatten().cloned().collect();
                let critic = g.own_critics()?.step(b, &inp, &next_acts, scale, None)?;
                let noise = noise_of(g);
                let critics = g.critics.as_ref().expect("own critics");
                let view = critics.own_view(b, &inp, g.k0)?;
                let (actor, grads) = g.actor_grads(b, view, &noise, dm, h)?;
                Ok((critic, actor, step_own(g, grads)?))
            })?;
            let losses = Losses {
                critic: outs.iter().map(|o| o.0).sum::<f32>() / k,
                actor: outs.iter().map(|o| o.1).sum::<f32>() / k,
            };
            let grads = outs.into_iter().map(|o| o.2);
            step_shared_actor(&mut self.groups, self.pool.as_ref(), grads, h.tau)?;
            return Ok(losses);
        };
        // The shared critic steps once on every robot's next actions; then
        // every group's actors step through it.
        let acts = each_group(&mut self.groups, self.pool.as_ref(), |g| first(g))?;
        let next_acts: Vec<Vec<usize>> = acts.into_iter().flatten().collect();
        let critic = shared.step(b, &inp, &next_acts, scale, self.pool.as_ref())?;
        let base = shared.net.first.pre(&inp.x, &[], |_, _| true)?;
        let zd = shared.net.demand_pre(&inp.d)?;
        let shared = &*shared;
        let outs = each_group(&mut self.groups, self.pool.as_ref(), |g| {
            let view = shared.shared_view(b, &base, zd.as_deref(), g.k0, g.c)?;
            let noise = noise_of(g);
            let (loss, grads) = g.actor_grads(b, view, &noise, dm, h)?;
            Ok((loss, step_own(g, grads)?))
        })?;
        shared.soft_update(h.tau)?;
        let actor = outs.iter().map(|o| o.0).sum::<f32>() / k;
        let grads = outs.into_iter().map(|o| o.1);
        step_shared_actor(&mut self.groups, self.pool.as_ref(), grads, h.tau)?;
        Ok(Losses { critic, actor })
    }

    fn critic_step(&mut self, b: &Batch) -> CResult<f32> {
        let inp = self.inputs(b)?;
        let (dm, scale) = (self.dims, self.h.reward_scale as f32);
        let first = |g: &Group| g.target_actions(b, dm);
        if let Some(shared) = self.shared_critic.as_mut() {
            let acts = each_group(&mut self.groups, self.pool.as_ref(), |g| first(g))?;
            let next_acts: Vec<Vec<usize>> = acts.into_iter().flatten().collect();
            return shared.step(b, &inp, &next_acts, scale, self.pool.as_ref());
        }
        let losses = each_group2(&mut self.groups, self.pool.as_ref(), first, |g, acts| {
            let next_acts: Vec<Vec<usize>> = acts.iter().flatten().cloned().collect();
            g.own_critics()?.step(b, &inp, &next_acts, scale, None)
        })?;
        Ok(losses.iter().sum::<f32>() / self.dims.k as f32)
    }

    fn actor_params(&self) -> Vec<(String, Var)> {
        (0..self.dims.k)
            .flat_map(|k| {
                let (g, kk) = self.group_of(k);
                g.actors
                    .export(g.actor_index(kk), &format!("actor.{k}"))
                    .expect("the actors' stacks hold every agent")
            })
            .collect()
    }

    fn set_actor_param(&mut self, name: &str, data: &[f32]) -> CResult<bool> {
        let Some((k, tail)) = name.strip_prefix("actor.").and_then(|r| r.split_once('.')) else {
            return Ok(false);
        };
        match k.parse::<usize>() {
            // One actor for every robot: robot 0's tensors set it (in every
            // group's copy); the other robots' are not taken.
            Ok(0) if self.h.share_actors => {
                let mut found = true;
                for g in &self.groups {
                    found &= g.actors.import(0, tail, data)?;
                }
                Ok(found)
            }
            Ok(_) if self.h.share_actors => Ok(false),
            Ok(k) if k < self.dims.k => {
                let (g, kk) = self.group_of(k);
                g.actors.import(kk, tail, data)
            }
            _ => Ok(false),
        }
    }

    fn all_params(&self) -> Vec<(String, Var)> {
        let mut out = Vec::new();
        for (i, g) in self.groups.iter().enumerate() {
            let p = self.stack_prefix(i);
            out.extend(g.actors.params(&format!("{p}.actor")));
            out.extend(g.target_actors.params(&format!("{p}.target_actor")));
            if let Some(c) = &g.critics {
                out.extend(c.params(&p));
            }
        }
        if let Some(c) = &self.shared_critic {
            out.extend(c.params("shared"));
        }
        out
    }

    fn optimizers(&self) -> Vec<&Adam> {
        let mut out = Vec::new();
        for g in &self.groups {
            out.push(&g.actor_opt);
            if let Some(c) = &g.critics {
                out.push(&c.opt);
            }
        }
        if let Some(c) = &self.shared_critic {
            out.push(&c.opt);
        }
        out
    }

    fn optimizers_mut(&mut self) -> Vec<&mut Adam> {
        let mut out = Vec::new();
        for g in &mut self.groups {
            out.push(&mut g.actor_opt);
            if let Some(c) = &mut g.critics {
                out.push(&mut c.opt);
            }
        }
        if let Some(c) = &mut self.shared_critic {
            out.push(&mut c.opt);
        }
        out
    }

    fn pool(&self) -> Option<&Pair> {
        self.pool.as_ref()
    }

    fn sync_targets(&mut self) -> CResult<()> {
        for g in &self.groups {
            hard_update(&g.actors.params("a"), &g.target_actors.params("a"))?;
            if let Some(c) = &g.critics {
                c.sync()?;
            }
        }
        match &self.shared_critic {
            Some(c) => c.sync(),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::nets::{gumbel, set_values, values};
    use super::super::replay::{Layout, Replay};
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn groups_cover_the_robots_in_order() {
        assert_eq!(group_ranges(1), vec![(0, 1)]);
        assert_eq!(group_ranges(2), vec![(0, 1), (1, 1)]);
        assert_eq!(group_ranges(3), vec![(0, 2), (2, 1)]);
        assert_eq!(group_ranges(6), vec![(0, 3), (3, 3)]);
        for k in 1..20 {
            let r = group_ranges(k);
            assert!(r.len() <= GROUPS);
            assert_eq!(r.iter().map(|g| g.1).sum::<usize>(), k);
            assert!(r.windows(2).all(|w| w[0].0 + w[0].1 == w[1].0));
        }
    }

    /// The tests' problem: three robots (two groups), a small observation.
    const DIMS: Dims = Dims {
        k: 3,
        o: 7,
        a: 5,
        s: 6,
        d: 2,
    };

    /// A replay of random records (masks keep the wait action feasible).
    fn random_batch(dims: Dims, n: usize, rng: &mut ChaCha8Rng) -> Batch {
        let lay = Layout {
            s: dims.s,
            d: dims.d,
            k: dims.k,
            o: dims.o,
            a: dims.a,
        };
        let mut r = Replay::new(lay, 1000, 1, 0.95);
        for i in 0..n + 1 {
            let f = |len: usize, rng: &mut ChaCha8Rng| -> Vec<f32> {
                (0..len).map(|_| rng.random_range(-1.0..1.0)).collect()
            };
            let s = f(dims.s, rng);
            let d = f(dims.d, rng);
            let o = f(dims.k * dims.o, rng);
            // Wait is sometimes excluded (the no-idle hinge), never with
            // every task infeasible.
            let mut mask: Vec<bool> = (0..dims.k * dims.a).map(|_| rng.random_bool(0.5)).collect();
            for k in 0..dims.k {
                if !mask[k * dims.a..(k + 1) * dims.a - 1].iter().any(|&m| m) {
                    mask[(k + 1) * dims.a - 1] = true;
                }
            }
            let act: Vec<usize> = (0..dims.k)
                .map(|k| {
                    (0..dims.a)
                        .find(|&j| mask[k * dims.a + j])
                        .expect("an action is feasible")
                })
                .collect();
            let demo: Vec<bool> = (0..dims.k).map(|_| rng.random_bool(0.3)).collect();
            r.push(&s, &d, &o, &mask, &act, &demo, rng.random(), i == n);
        }
        r.gather(&(0..n).collect::<Vec<_>>())
    }

    /// The groups give the same weights whether they run on threads or one
    /// after the other, and every agent's weights move.
    #[test]
    fn groups_on_threads_give_the_same_weights_as_in_turn() {
        let dims = DIMS;
        for (modified, shared_critic, share_actors) in [
            (true, false, false),
            (false, false, false),
            (true, true, false),
            (true, false, true),
            (false, true, true),
        ] {
            let h = HyperParams {
                hidden: vec![16, 16],
                demand_hidden: 8,
                shared_critic,
                share_actors,
                ..HyperParams::default()
            };
            let mut data = ChaCha8Rng::seed_from_u64(9);
            let batches: Vec<Batch> = (0..3).map(|_| random_batch(dims, 32, &mut data)).collect();
            let run = |parallel: bool| {
                let mut m = Maddpg::new(
                    dims,
                    &[1, 4],
                    modified,
                    &h,
                    &mut ChaCha8Rng::seed_from_u64(4),
                )
                .unwrap();
                if parallel {
                    m.pool = Some(Pair::new("fmsched-test-agents").unwrap());
                } else {
                    m.pool = None;
                }
                m.sync_targets().unwrap();
                let before: Vec<Vec<f32>> = m
                    .all_params()
                    .iter()
                    .map(|(_, v)| values(v).unwrap())
                    .collect();
                let mut rng = ChaCha8Rng::seed_from_u64(5);
                for b in &batches {
                    m.update(b, &mut rng).unwrap();
                }
                let after: Vec<(String, Vec<f32>)> = m
                    .all_params()
                    .iter()
                    .map(|(n, v)| (n.clone(), values(v).unwrap()))
                    .collect();
                (before, after, rng.random::<u64>())
            };
            let (before, threaded, r1) = run(true);
            let (_, in_turn, r2) = run(false);
            assert_eq!(
                threaded, in_turn,
                "modified = {modified}, shared {shared_critic}, share_actors {share_actors}"
            );
            if share_actors {
                // Every group's copy of the one actor is the same bits.
                let copies = |what: &str| -> Vec<&Vec<f32>> {
                    threaded
                        .iter()
                        .filter(|(n, _)| n.contains(what))
                        .map(|(_, v)| v)
                        .collect()
                };
                for what in [".actor.l1.w", ".actor.l3.b", ".target_actor.l2.w"] {
                    let c = copies(what);
                    assert_eq!(c.len(), GROUPS, "{what}");
                    assert_eq!(c[0], c[1], "{what} differs between the groups");
                }
            }
            assert_eq!(r1, r2, "the update draws the same noise");
            let mut critics = 0;
            for ((name, a), b) in threaded.iter().zip(&before) {
                if name.contains(".actor.") || name.contains(".critic.") {
                    assert_ne!(a, b, "{name} did not move");
                }
                critics += usize::from(name.contains(".critic."));
            }
            // The first layer, the demand layer if any, two later layers: w and b each.
            let per = 2 * (3 + usize::from(modified));
            let want = if shared_critic { per } else { per * GROUPS };
            assert_eq!(critics, want, "critic tensors");
        }
    }

    /// Every gradient of `got` within `1e-5 + rel |want|` of `want`'s, and
    /// more than 100 of them nonzero.
    fn gradients_agree<'a>(
        got: impl Iterator<Item = &'a f32>,
        want: impl Iterator<Item = &'a f32>,
        rel: f32,
        what: &str,
    ) {
        let mut moved = 0;
        for (x, y) in got.zip(want) {
            assert!(
                (x - y).abs() <= 1e-5 + rel * y.abs(),
                "gradient {x} against {y} ({what})"
            );
            moved += usize::from(*y != 0.0);
        }
        assert!(moved > 100, "the gradient is mostly zero: {moved} ({what})");
    }

    /// The actors' loss and gradients by hand agree with candle's autograd
    /// of the same loss, with and without the demand layer and imitation.
    #[test]
    fn the_actor_gradient_by_hand_is_autograds() {
        let dims = DIMS;
        for (modified, demo) in [(true, "rollout"), (false, "rollout"), (true, "none")] {
            let h = HyperParams {
                hidden: vec![16, 12],
                demand_hidden: 8,
                demo: demo.into(),
                gumbel_temp: 0.7,
                ..HyperParams::default()
            };
            let mut data = ChaCha8Rng::seed_from_u64(21);
            let b = random_batch(dims, 40, &mut data);
            let m = Maddpg::new(
                dims,
                &[1, 4],
                modified,
                &h,
                &mut ChaCha8Rng::seed_from_u64(8),
            )
            .unwrap();
            let inp = m.inputs(&b).unwrap();
            let noise = gumbel(dims.k * b.n * dims.a, &mut data);
            let per = b.n * dims.a;
            for g in &m.groups {
                let nz = &noise[g.k0 * per..(g.k0 + g.c) * per];
                let critics = &g.critics.as_ref().unwrap().net;
                let first = &critics.first;
                let batch = ActorBatch {
                    obs: &stack3(g.mine(&b.obs), b.n, dims.o).unwrap(),
                    masks: g.mine(&b.mask),
                    acts: g.mine(&b.act),
                    demos: g.mine(&b.demo),
                    noise: nz,
                    zc: first.pre(&inp.x, &b.act, |j, k| j == g.k0 + k).unwrap(),
                    soft_rows: first.soft_rows(|k| vec![g.k0 + k]).unwrap(),
                    zd: critics.demand_pre(&inp.d).unwrap(),
                };
                let terms = ActorTerms {
                    temp: h.gumbel_temp as f32,
                    imitating: imitating(&h),
                    bc_weight: h.bc_weight,
                    actor_reg: h.actor_reg,
                    reg_div: (b.n * dims.a) as f64,
                };
                let (loss, grads) =
                    actor_loss_grads(&g.actors, &critics.rest, &batch, terms).unwrap();
                let (want_loss, want) = g.actor_loss_autograd(&b, &inp, nz, dims, &h).unwrap();
                assert!(
                    (loss - want_loss).abs() <= 1e-4 * want_loss.abs().max(1.0),
                    "loss {loss} against {want_loss}"
                );
                let got = grads.iter().flat_map(|(w, b)| w.iter().chain(b));
                let want = want.iter().flat_map(|(w, b)| w.iter().chain(b));
                gradients_agree(
                    got,
                    want,
                    1e-3,
                    &format!("modified {modified}, demo {demo}"),
                );
            }
        }
    }

    /// One actor shared by every robot steps on the sum of the robots'
    /// gradients: started from the same actor, the gradients of a learner
    /// with an actor per robot, summed over the robots, are the shared
    /// actor's (to rounding), with per-robot critics and a shared one.
    #[test]
    fn a_shared_actor_takes_the_sum_of_every_robots_gradient() {
        let dims = DIMS;
        for (modified, shared_critic) in [(true, false), (false, false), (true, true)] {
            let h = |share_actors| HyperParams {
                hidden: vec![16, 12],
                demand_hidden: 8,
                shared_critic,
                share_actors,
                gumbel_temp: 0.7,
                ..HyperParams::default()
            };
            let mut data = ChaCha8Rng::seed_from_u64(41);
            let b = random_batch(dims, 40, &mut data);
            let new = |share| {
                Maddpg::new(
                    dims,
                    &[1, 4],
                    modified,
                    &h(share),
                    &mut ChaCha8Rng::seed_from_u64(12),
                )
                .unwrap()
            };
            let (shared, mut per) = (new(true), new(false));
            // Every robot of `per` gets robot 0's actor, the shared one.
            let robot0: Vec<(String, Vec<f32>)> = per
                .actor_params()
                .into_iter()
                .filter(|(n, _)| n.starts_with("actor.0."))
                .map(|(n, v)| (n, values(&v).unwrap()))
                .collect();
            for k in 1..dims.k {
                for (n, v) in &robot0 {
                    let name = n.replacen("actor.0.", &format!("actor.{k}."), 1);
                    assert!(per.set_actor_param(&name, v).unwrap(), "{name}");
                }
            }
            let noise = gumbel(dims.k * b.n * dims.a, &mut data);
            let grads_of = |m: &Maddpg| -> (f32, Vec<Vec<f32>>) {
                let inp = m.inputs(&b).unwrap();
                let base = m.shared_critic.as_ref().map(|s| {
                    (
                        s.net.first.pre(&inp.x, &[], |_, _| true).unwrap(),
                        s.net.demand_pre(&inp.d).unwrap(),
                    )
                });
                let per_net = b.n * dims.a;
                let mut loss = 0.0;
                // Per layer, w then b, summed over the stacked networks
                // and the groups.
                let mut sum: Vec<Vec<f32>> = Vec::new();
                for g in &m.groups {
                    let view = match (&m.shared_critic, &base) {
                        (Some(s), Some((x0, zd))) => {
                            s.shared_view(&b, x0, zd.as_deref(), g.k0, g.c).unwrap()
                        }
                        _ => g
                            .critics
                            .as_ref()
                            .unwrap()
                            .own_view(&b, &inp, g.k0)
                            .unwrap(),
                    };
                    let nz = &noise[g.k0 * per_net..(g.k0 + g.c) * per_net];
                    let (l, grads) = g.actor_grads(&b, view, nz, dims, &h(false)).unwrap();
                    loss += l;
                    let flat: Vec<&Vec<f32>> = grads.iter().flat_map(|(w, b)| [w, b]).collect();
                    if sum.is_empty() {
                        sum = flat
                            .iter()
                            .map(|t| vec![0.0; t.len() / g.actors.agents()])
                            .collect();
                    }
                    for (s, t) in sum.iter_mut().zip(flat) {
                        for blk in t.chunks_exact(s.len()) {
                            s.iter_mut().zip(blk).for_each(|(a, v)| *a += v);
                        }
                    }
                }
                (loss, sum)
            };
            let (ls, gs) = grads_of(&shared);
            let (lp, gp) = grads_of(&per);
            assert!(
                (ls - lp).abs() <= 1e-5 * lp.abs().max(1.0),
                "loss {ls} against {lp}"
            );
            gradients_agree(
                gs.iter().flatten(),
                gp.iter().flatten(),
                1e-4,
                &format!("modified {modified}, shared critic {shared_critic}"),
            );
        }
    }

    /// A shared-actor learner writes the one actor as every robot's, and
    /// takes only robot 0's tensors (into every group's copy).
    #[test]
    fn a_shared_actor_is_every_robots_actor_in_the_policy() {
        let h = HyperParams {
            hidden: vec![16, 12],
            share_actors: true,
            ..HyperParams::default()
        };
        let mut m =
            Maddpg::new(DIMS, &[1, 4], true, &h, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        let of = |m: &Maddpg, k: usize| -> Vec<Vec<f32>> {
            m.actor_params()
                .into_iter()
                .filter(|(n, _)| n.starts_with(&format!("actor.{k}.")))
                .map(|(_, v)| values(&v).unwrap())
                .collect()
        };
        let l1 = of(&m, 0)[0].len();
        assert!(!m
            .set_actor_param("actor.2.l1.weight", &vec![0.5; l1])
            .unwrap());
        assert!(m
            .set_actor_param("actor.0.l1.weight", &vec![0.25; l1])
            .unwrap());
        let a0 = of(&m, 0);
        assert!(a0[0].iter().all(|&v| v == 0.25));
        for k in 1..DIMS.k {
            assert_eq!(of(&m, k), a0, "robot {k}'s actor");
        }
    }

    /// Every critic of a group set to one network: copies of `one`'s
    /// variables (a shared critic, `c == 1`) in the group's stacked layout.
    fn set_critics_to(dst: &SCritic, c: usize, one: &SCritic) {
        let wide = |d: &super::super::nets::Wide, o: &super::super::nets::Wide| {
            let (w, b) = (values(&o.w).unwrap(), values(&o.b).unwrap());
            let h = o.h;
            let rows = w.len() / h;
            let mut dw = Vec::with_capacity(rows * c * h);
            for r in 0..rows {
                for _ in 0..c {
                    dw.extend_from_slice(&w[r * h..(r + 1) * h]);
                }
            }
            set_values(&d.w, dw).unwrap();
            set_values(&d.b, b.repeat(c)).unwrap();
        };
        wide(&dst.first, &one.first);
        if let (Some(d), Some(o)) = (&dst.demand, &one.demand) {
            wide(d, o);
        }
        for (d, o) in dst.rest.iter().zip(&one.rest) {
            set_values(&d.w, values(&o.w).unwrap().repeat(c)).unwrap();
            set_values(&d.b, values(&o.b).unwrap().repeat(c)).unwrap();
        }
    }

    /// The shared critic is the paper's critic per robot when every
    /// robot's critic is the same network: started from one critic copied
    /// to every robot, an update moves every actor and every critic the
    /// same way in both (to rounding), with and without the demand layer.
    #[test]
    fn a_shared_critic_updates_as_identical_critics_per_robot_do() {
        let dims = DIMS;
        for modified in [true, false] {
            let h = |shared_critic| HyperParams {
                hidden: vec![16, 12],
                demand_hidden: 8,
                shared_critic,
                ..HyperParams::default()
            };
            let mut data = ChaCha8Rng::seed_from_u64(31);
            let batches: Vec<Batch> = (0..3).map(|_| random_batch(dims, 40, &mut data)).collect();
            let new = |shared| {
                Maddpg::new(
                    dims,
                    &[1, 4],
                    modified,
                    &h(shared),
                    &mut ChaCha8Rng::seed_from_u64(6),
                )
                .unwrap()
            };
            let (mut shared, mut per) = (new(true), new(false));
            let one = &shared.shared_critic.as_ref().unwrap().net;
            for g in &per.groups {
                set_critics_to(&g.critics.as_ref().unwrap().net, g.c, one);
            }
            shared.sync_targets().unwrap();
            per.sync_targets().unwrap();
            let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(2), ChaCha8Rng::seed_from_u64(2));
            for b in &batches {
                let l1 = shared.update(b, &mut r1).unwrap();
                let l2 = per.update(b, &mut r2).unwrap();
                assert!((l1.critic - l2.critic).abs() <= 1e-5 * l2.critic.abs().max(1.0));
                assert!((l1.actor - l2.actor).abs() <= 1e-4 * l2.actor.abs().max(1.0));
            }
            let close = |x: &[f32], y: &[f32], what: &str| {
                assert_eq!(x.len(), y.len(), "{what}");
                for (a, b) in x.iter().zip(y) {
                    assert!(
                        (a - b).abs() <= 1e-5 + 1e-4 * b.abs(),
                        "{what}: {a} against {b}"
                    );
                }
            };
            for k in 0..dims.k {
                let (gs, ks) = shared.group_of(k);
                let (gp, kp) = per.group_of(k);
                for (ls, lp) in gs.actors.layers.iter().zip(&gp.actors.layers) {
                    let (ws, wp) = (ls.export(ks).unwrap(), lp.export(kp).unwrap());
                    close(&ws.0, &wp.0, "actor weight");
                    close(&ws.1, &wp.1, "actor bias");
                }
            }
            // Every robot's critic moved as the shared one did.
            let mut want = per_robot_copy(&shared, &per);
            for (name, v) in per.all_params() {
                if let Some(w) = want.remove(&name) {
                    close(&values(&v).unwrap(), &w, &name);
                }
            }
            assert!(want.is_empty(), "not compared: {:?}", want.keys());
        }
    }

    /// The shared critic's variables as the per-robot learner `per` lays
    /// its critics out (by `per`'s names).
    fn per_robot_copy(
        shared: &Maddpg,
        per: &Maddpg,
    ) -> std::collections::HashMap<String, Vec<f32>> {
        let sc = shared.shared_critic.as_ref().unwrap();
        let mut out = std::collections::HashMap::new();
        for (i, g) in per.groups.iter().enumerate() {
            let own = g.critics.as_ref().unwrap();
            for (src, dst) in [(&sc.net, &own.net), (&sc.target, &own.target)] {
                let copy = dst.deep_clone().unwrap();
                set_critics_to(&copy, g.c, src);
                let tag = if std::ptr::eq(dst, &own.net) {
                    "critic"
                } else {
                    "target_critic"
                };
                for (name, v) in copy.params(&format!("{}.{tag}", per.stack_prefix(i))) {
                    out.insert(name, values(&v).unwrap());
                }
            }
        }
        out
    }
}
