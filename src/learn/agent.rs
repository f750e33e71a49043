//! What every algorithm provides to the trainer, and helpers shared by them.

use super::nets::{masked_argmax, one_hot_shaped, read, Adam, CResult, MASK_NEG};
use super::pair::Pair;
use super::replay::Batch;
use candle_core::{Device, Tensor, Var};
use rand_chacha::ChaCha8Rng;

/// Sizes of one line's learning problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Dims {
    /// Robots.
    pub(crate) k: usize,
    /// One robot's observation.
    pub(crate) o: usize,
    /// Actions per robot.
    pub(crate) a: usize,
    /// Global state.
    pub(crate) s: usize,
    /// Demand input.
    pub(crate) d: usize,
}

/// The layout of the actor in the policy file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Shape {
    /// `actor.{k}`: robot k's observation -> its logits.
    PerRobot,
    /// `actor.0`: all observations -> one head of logits per robot.
    Joint,
    /// `actor.0`: `[one-hot robot, observation]` -> Q values.
    QShared,
}

/// Losses of one update, for tests and logs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Losses {
    pub(crate) critic: f32,
    pub(crate) actor: f32,
}

/// A learning algorithm's networks and update rule.
pub(crate) trait Learner: Send {
    /// The actor layout it writes.
    fn shape(&self) -> Shape;
    /// The policy's action for `robot` at its turn, with exploration when
    /// `explore`: `obs_all` holds every robot's current observation in robot
    /// order, `mask` the robot's feasible actions.
    fn act(
        &self,
        robot: usize,
        obs_all: &[f32],
        mask: &[bool],
        explore: bool,
        rng: &mut ChaCha8Rng,
    ) -> CResult<usize>;
    /// The actor's raw output for `robot` (its logits, or Q values), as the
    /// policy file's light path computes them.
    fn actor_output(&self, robot: usize, obs_all: &[f32]) -> CResult<Vec<f32>>;
    /// The actions the targets take at the batch's next states, per robot
    /// (the masked argmax under the stored next-state masks; for DQN the
    /// online network's double-DQN choice).
    fn target_actions(&self, batch: &Batch) -> CResult<Vec<Vec<usize>>>;
    /// One gradient update on `batch`.
    fn update(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> CResult<Losses>;
    /// The critics' part of [`Learner::update`] alone (the benchmark's
    /// critic step); returns the critic loss. DQN has one network: its
    /// whole update.
    fn critic_step(&mut self, batch: &Batch) -> CResult<f32>;
    /// The actor parameters written to the policy file (`actor.*`), in the
    /// policy file's layout (copies of the stacked weights).
    fn actor_params(&self) -> Vec<(String, Var)>;
    /// Set the actor tensor `name` (a name of [`Learner::actor_params`])
    /// from data in the policy file's layout; false when no tensor has that
    /// name. (Transfer learning: `actor_params` returns copies.)
    fn set_actor_param(&mut self, name: &str, data: &[f32]) -> CResult<bool>;
    /// Every network parameter, online and target, by unique name.
    fn all_params(&self) -> Vec<(String, Var)>;
    /// The optimizers.
    fn optimizers(&self) -> Vec<&Adam>;
    fn optimizers_mut(&mut self) -> Vec<&mut Adam>;
    /// Copy every online network into its target.
    fn sync_targets(&mut self) -> CResult<()>;
    /// The threads its updates run on, if it has a pair of its own: the
    /// minibatch gather before an update uses them too.
    fn pool(&self) -> Option<&Pair> {
        None
    }
}

/// A `[n, w]` tensor from row-major data.
pub(crate) fn t2(v: &[f32], n: usize, w: usize) -> CResult<Tensor> {
    Tensor::from_slice(v, (n, w), &Device::Cpu)
}

/// 0 for feasible, [`MASK_NEG`] for infeasible, from a 0/1 mask.
pub(crate) fn mask_neg(mask01: &[f32], n: usize, a: usize) -> CResult<Tensor> {
    let v: Vec<f32> = mask01
        .iter()
        .map(|&m| if m > 0.5 { 0.0 } else { MASK_NEG })
        .collect();
    Tensor::from_vec(v, (n, a), &Device::Cpu)
}

/// Masked argmax of each row of `values [n, a]` under a 0/1 mask.
pub(crate) fn masked_argmax_rows(values: &Tensor, mask01: &[f32], a: usize) -> CResult<Vec<usize>> {
    let v = values.to_vec2::<f32>()?;
    Ok(v.iter()
        .enumerate()
        .map(|(r, row)| masked_argmax(row, |i| mask01[r * a + i] > 0.5))
        .collect())
}

/// Sample from `softmax(logits / temp)` over the feasible actions (the
/// Gumbel-max trick), or the masked argmax without exploration.
pub(crate) fn pick(
    logits: &[f32],
    mask: &[bool],
    explore: bool,
    temp: f64,
    rng: &mut ChaCha8Rng,
) -> usize {
    if !explore {
        return masked_argmax(logits, |i| mask[i]);
    }
    let g = super::nets::gumbel(logits.len(), rng);
    let z: Vec<f32> = logits
        .iter()
        .zip(&g)
        .map(|(&l, &g)| l / temp as f32 + g)
        .collect();
    masked_argmax(&z, |i| mask[i])
}

/// The scaled (n-step) reward and the bootstrap discount as `[n, 1]` tensors:
/// the critic's target is `r + discount * Q'(next)`.
pub(crate) fn reward_discount(b: &Batch, scale: f64) -> CResult<(Tensor, Tensor)> {
    let r: Vec<f32> = b.reward.iter().map(|&r| r * scale as f32).collect();
    Ok((t2(&r, b.n, 1)?, t2(&b.discount, b.n, 1)?))
}

/// A scalar tensor's value.
pub(crate) fn scalar(t: &Tensor) -> CResult<f32> {
    t.to_scalar::<f32>()
}

/// The no-idle constraint on the actor's outputs `out [n, a]`: in rows whose
/// stored mask excludes wait (a task was feasible, see
/// `HyperParams::no_idle`), `relu(out_wait - max_task + 1)`, averaged over
/// all rows. It keeps the wait output below the best feasible task where
/// training never lets the robot idle, so that the policy file's masked
/// argmax (whose mask allows wait) behaves as it did in training. Zero
/// when no row excludes wait.
pub(crate) fn wait_hinge(
    out: &Tensor,
    mask01: &[f32],
    n: usize,
    a: usize,
) -> CResult<Option<Tensor>> {
    let excl: Vec<f32> = (0..n).map(|r| 1.0 - mask01[r * a + a - 1]).collect();
    if excl.iter().all(|&x| x == 0.0) {
        return Ok(None);
    }
    let best = out.add(&mask_neg(mask01, n, a)?)?.max_keepdim(1)?.detach();
    let w = out.narrow(1, a - 1, 1)?;
    let h = w
        .sub(&best)?
        .affine(1.0, 1.0)?
        .relu()?
        .mul(&t2(&excl, n, 1)?)?;
    Ok(Some(h.mean_all()?))
}

/// Whether the imitation term is on: a demonstrator and a positive weight.
pub(crate) fn imitating(h: &super::hyper::HyperParams) -> bool {
    h.bc_weight > 0.0 && h.demo != "none"
}

/// `weight` times the mean of the per-row losses `[n, 1]` over the rows whose
/// flag is 1; `None` (and `per_row` is not computed) when no row is flagged.
fn flagged_mean(
    flags: &[f32],
    weight: f64,
    per_row: impl FnOnce() -> CResult<Tensor>,
) -> CResult<Option<Tensor>> {
    let n_demo: f32 = flags.iter().sum();
    if n_demo < 0.5 {
        return Ok(None);
    }
    let l = per_row()?.mul(&t2(flags, flags.len(), 1)?)?;
    Ok(Some(l.sum_all()?.affine(weight / n_demo as f64, 0.0)?))
}

/// DQfD's large-margin loss on the demonstrated rows of `q [n, a]`:
/// `max_a (Q(s, a) + margin [a != a_E]) - Q(s, a_E)` over the feasible
/// actions, averaged over the flagged rows and multiplied by `weight`.
pub(crate) fn imitation_margin(
    q: &Tensor,
    mneg: &Tensor,
    act: &[usize],
    flags: &[f32],
    margin: f32,
    weight: f64,
) -> CResult<Option<Tensor>> {
    flagged_mean(flags, weight, || {
        let (n, a) = (act.len(), q.dim(1)?);
        let mut l = vec![margin; n * a];
        for (r, &x) in act.iter().enumerate() {
            l[r * a + x] = 0.0;
        }
        let best = q.add(mneg)?.add(&t2(&l, n, a)?)?.max_keepdim(1)?;
        let qe = q.mul(&super::nets::one_hot(act, a)?)?.sum_keepdim(1)?;
        best.sub(&qe)
    })
}

/// `[n, w]` rows of the concatenated fields: row `r` is `parts[0][r], parts[1][r], ..`
/// where part `i` has `widths[i]` values per row.
pub(crate) fn rows(n: usize, parts: &[(&[f32], usize)]) -> CResult<Tensor> {
    let w: usize = parts.iter().map(|p| p.1).sum();
    let mut v = Vec::with_capacity(n * w);
    for r in 0..n {
        for &(p, pw) in parts {
            v.extend_from_slice(&p[r * pw..(r + 1) * pw]);
        }
    }
    Tensor::from_vec(v, (n, w), &Device::Cpu)
}

/// Per-agent `[n, w]` blocks stacked as `[c, n, w]`.
pub(crate) fn stack3(blocks: &[Vec<f32>], n: usize, w: usize) -> CResult<Tensor> {
    Tensor::from_vec(blocks.concat(), (blocks.len(), n, w), &Device::Cpu)
}

/// 0 for feasible, [`MASK_NEG`] for infeasible, `[c, n, a]` from per-agent
/// 0/1 masks.
pub(crate) fn mask_neg3(masks: &[Vec<f32>], n: usize, a: usize) -> CResult<Tensor> {
    let v: Vec<f32> = masks
        .iter()
        .flatten()
        .map(|&m| if m > 0.5 { 0.0 } else { MASK_NEG })
        .collect();
    Tensor::from_vec(v, (masks.len(), n, a), &Device::Cpu)
}

/// The masked argmax of every row of agent `k`'s block of `values [c, n, a]`
/// under `masks[k]`.
pub(crate) fn argmax3(
    values: &Tensor,
    masks: &[Vec<f32>],
    n: usize,
    a: usize,
) -> CResult<Vec<Vec<usize>>> {
    read(&values.contiguous()?, |v| {
        masks
            .iter()
            .enumerate()
            .map(|(k, m)| {
                (0..n)
                    .map(|r| {
                        let o = (k * n + r) * a;
                        masked_argmax(&v[o..o + a], |i| m[r * a + i] > 0.5)
                    })
                    .collect()
            })
            .collect()
    })
}

/// The sum over the `c` critics of the actor's Q term `-mean(Q_k)` of `qa
/// [c, n, 1]`; while imitating each divided by its `mean |Q_k|` (a constant),
/// as TD3+BC does, so that the imitation weight means the same whatever the
/// scale of the returns.
pub(crate) fn q_terms(qa: &Tensor, normalise: bool) -> CResult<Tensor> {
    let (c, n, _) = qa.dims3()?;
    let coef: Vec<f32> = if normalise {
        read(qa, |q| {
            q.chunks(n)
                .map(|qk| {
                    let s = qk.iter().map(|x| x.abs()).sum::<f32>() / n as f32;
                    -1.0 / (n as f32 * s.max(1e-6))
                })
                .collect()
        })?
    } else {
        vec![-1.0 / n as f32; c]
    };
    qa.broadcast_mul(&Tensor::from_vec(coef, (c, 1, 1), &Device::Cpu)?)?
        .sum_all()
}

/// The sum over agents (heads) `k` of the actor's terms on its outputs `out
/// [c, n, a]`: the imitation cross-entropy at the stored actions over the
/// rows flagged as demonstrations (mean over them, times `bc_weight`, while
/// imitating), `actor_reg` times the sum of squared outputs over `reg_div`,
/// and the no-idle hinge ([`wait_hinge`]). `None` when no term applies.
#[allow(clippy::too_many_arguments)]
pub(crate) fn policy_terms(
    out: &Tensor,
    mneg: &Tensor,
    masks: &[Vec<f32>],
    acts: &[Vec<usize>],
    demos: &[Vec<f32>],
    h: &super::hyper::HyperParams,
    reg_div: f64,
) -> CResult<Option<Tensor>> {
    let (c, n, a) = out.dims3()?;
    let mut terms: Vec<Tensor> = Vec::new();
    if imitating(h) {
        let mut w = vec![0.0f32; c * n];
        let mut any = false;
        for (k, flags) in demos.iter().enumerate() {
            let n_demo: f32 = flags.iter().sum();
            if n_demo >= 0.5 {
                any = true;
                let f = (h.bc_weight / n_demo as f64) as f32;
                for (wr, &fl) in w[k * n..(k + 1) * n].iter_mut().zip(flags) {
                    *wr = fl * f;
                }
            }
        }
        if any {
            let z = out.add(mneg)?;
            let m = z.max_keepdim(2)?.detach();
            let lse = z.broadcast_sub(&m)?.exp()?.sum_keepdim(2)?.log()?.add(&m)?;
            let idx: Vec<usize> = acts.concat();
            let picked = z
                .mul(&one_hot_shaped(&idx, a, &[c, n, a])?)?
                .sum_keepdim(2)?;
            let wt = Tensor::from_vec(w, (c, n, 1), &Device::Cpu)?;
            terms.push(lse.sub(&picked)?.mul(&wt)?.sum_all()?);
        }
    }
    if h.actor_reg > 0.0 {
        terms.push(out.sqr()?.sum_all()?.affine(h.actor_reg / reg_div, 0.0)?);
    }
    let excl: Vec<f32> = masks
        .iter()
        .flat_map(|m| (0..n).map(move |r| 1.0 - m[r * a + a - 1]))
        .collect();
    if excl.iter().any(|&x| x != 0.0) {
        let best = out.add(mneg)?.max_keepdim(2)?.detach();
        let wv = out.narrow(2, a - 1, 1)?;
        let hh = wv
            .sub(&best)?
            .affine(1.0, 1.0)?
            .relu()?
            .mul(&Tensor::from_vec(excl, (c, n, 1), &Device::Cpu)?)?;
        terms.push(hh.sum_all()?.affine(1.0 / n as f64, 0.0)?);
    }
    let mut it = terms.into_iter();
    let Some(first) = it.next() else {
        return Ok(None);
    };
    it.try_fold(first, |acc, t| acc.add(&t)).map(Some)
}

/// The gradients of `vars` in `grads`, zero where missing.
pub(crate) fn grads_of<'a>(
    vars: &[(Var, super::nets::Seg)],
    grads: &'a candle_core::backprop::GradStore,
) -> Vec<super::nets::Grad<'a>> {
    vars.iter()
        .map(|(v, _)| match grads.get(v.as_tensor()) {
            Some(g) => super::nets::Grad::T(g),
            None => super::nets::Grad::Zero,
        })
        .collect()
}
