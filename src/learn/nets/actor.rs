//! The MADDPG actors' loss through their critics and its gradient at the
//! actors' weights, forward and backward by hand (no autograd graph): the
//! matmuls are candle's, every element-wise step is a loop here.
//!
//! For agent `k` with logits `l = mu_k(o_k)` (a stacked MLP, ReLU between
//! layers), Gumbel noise `g`, mask `m` (0 feasible, [`MASK_NEG`] not):
//! - relaxed action: the straight-through Gumbel-softmax, forward `hard(z)`,
//!   backward through `soft(z) = softmax(z)`, `z = (l + m + g) / temp`;
//! - critic: `Q_k = rest([relu(zc_k + a_k S_k), relu(zd_k)])` with every
//!   critic weight constant (`zc`: the first layer's pre-activation without
//!   robot `k`'s action, `S_k`: robot `k`'s action rows);
//! - loss: `sum_k coef_k sum_r Q_k(r)` with `coef_k = -1/n` (or `-1/(n
//!   mean|Q_k|)` while imitating, a constant), plus the policy terms of
//!   [`super::super::agent::policy_terms`]: imitation cross-entropy on the
//!   flagged rows, `actor_reg` times the squared outputs, the no-idle hinge.
//!
//! ReLU's derivative is 1 at 0, as candle's autograd takes it.

use super::{exp0, mm, mm_vec, read, write_t, CResult, SLin, SMlp};
use candle_core::{Device, Tensor};

/// What the actors' step needs besides the networks, for `c` agents and `n`
/// rows of `a` actions.
pub(crate) struct ActorBatch<'a> {
    /// `[c, n, o]`.
    pub(crate) obs: &'a Tensor,
    /// Per agent `[n, a]`, 1 = feasible.
    pub(crate) masks: &'a [Vec<f32>],
    /// Per agent, the stored actions.
    pub(crate) acts: &'a [Vec<usize>],
    /// Per agent, 1 where the row is a demonstration to imitate.
    pub(crate) demos: &'a [Vec<f32>],
    /// Gumbel noise `[c, n, a]`.
    pub(crate) noise: &'a [f32],
    /// The critics' first-layer pre-activations without the agent's own
    /// action, `[c, n, h]`.
    pub(crate) zc: Vec<f32>,
    /// The agent's own action rows of its critic's first layer, `[c, a, h]`.
    pub(crate) soft_rows: Tensor,
    /// The demand layer's pre-activations `[c, n, hd]`, if the critic has one.
    pub(crate) zd: Option<Vec<f32>>,
}

/// The terms' settings (see `HyperParams`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ActorTerms {
    pub(crate) temp: f32,
    /// Imitating: the Q term normalised per critic, the imitation term on.
    pub(crate) imitating: bool,
    pub(crate) bc_weight: f64,
    pub(crate) actor_reg: f64,
    /// The divisor of the regulariser's sum.
    pub(crate) reg_div: f64,
}

/// The actors' loss (summed over the agents) and the gradients `(w, b)` of
/// every actor layer in order, in the layers' stacked layouts. `critic_rest`
/// are the critics' layers after the first (stacked like the actors: critic
/// `k` is agent `k`'s), their first layers given by `b.zc` and
/// `b.soft_rows`.
#[allow(clippy::type_complexity)]
pub(crate) fn actor_loss_grads(
    actors: &SMlp,
    critic_rest: &[SLin],
    b: &ActorBatch,
    t: ActorTerms,
) -> CResult<(f32, Vec<(Vec<f32>, Vec<f32>)>)> {
    let (c, n, o) = b.obs.dims3()?;
    let a = actors.layers.last().expect("an actor has layers").n_out;
    let cpu = &Device::Cpu;
    // The actors' batch: `kc` networks of `rows` rows each, `(c, n)` with
    // an actor per agent, `(1, c * n)` with one actor shared by the `c`
    // agents (its gradient is then the sum of theirs). The values have the
    // same layout either way: agent k's rows follow agent k - 1's.
    let (kc, rows) = actors.batch_of(c, n)?;
    // Actor forward, keeping each layer's input and pre-activation.
    let mut inputs = vec![b.obs.reshape((kc, rows, o))?];
    let mut pres: Vec<Tensor> = Vec::with_capacity(actors.layers.len());
    for (i, l) in actors.layers.iter().enumerate() {
        let p = l.forward_plain(&inputs[i], false)?;
        if i + 1 < actors.layers.len() {
            let h: Vec<f32> = read(&p, |p| p.iter().map(|v| v.max(0.0)).collect())?;
            inputs.push(Tensor::from_vec(h, (kc, rows, l.n_out), cpu)?);
        }
        pres.push(p);
    }
    let logits = &read(pres.last().expect("an actor has layers"), <[f32]>::to_vec)?;
    let mneg = |k: usize, r: usize, j: usize| -> f32 {
        if b.masks[k][r * a + j] > 0.5 {
            0.0
        } else {
            super::MASK_NEG
        }
    };
    // The straight-through Gumbel-softmax, row by row in order (no zeroed
    // buffers first).
    let mut soft = Vec::with_capacity(c * n * a);
    let mut hard_st = Vec::with_capacity(c * n * a);
    let mut z = vec![0.0f32; a];
    let mut e = vec![0.0f32; a];
    for k in 0..c {
        for r in 0..n {
            let o = (k * n + r) * a;
            for j in 0..a {
                z[j] = (logits[o + j] + mneg(k, r, j) + b.noise[o + j]) / t.temp;
            }
            let top = super::masked_argmax(&z, |_| true);
            let mx = z[top];
            let mut sum = 0.0f32;
            for j in 0..a {
                e[j] = exp0(z[j] - mx);
                sum += e[j];
            }
            for (j, &ej) in e.iter().enumerate() {
                let s = ej / sum;
                soft.push(s);
                let hard = if j == top { 1.0 } else { 0.0 };
                // The forward value of `hard - soft.detach() + soft`.
                hard_st.push((hard - s) + s);
            }
        }
    }
    // The critics with the agent's relaxed action.
    let ak = Tensor::from_vec(hard_st, (c, n, a), cpu)?;
    let hh = b.zc.len() / (c * n);
    let hd = b.zd.as_ref().map_or(0, |v| v.len() / (c * n));
    let w0 = hh + hd;
    let mut z1 = Vec::with_capacity(c * n * hh);
    let mut h0 = Vec::with_capacity(c * n * w0);
    read(&mm(&ak, &b.soft_rows)?, |own| {
        for i in 0..c * n {
            let zc = &b.zc[i * hh..(i + 1) * hh];
            let ownr = &own[i * hh..(i + 1) * hh];
            for (&zc, &o) in zc.iter().zip(ownr) {
                let v = zc + o;
                z1.push(v);
                h0.push(v.max(0.0));
            }
            if let Some(zd) = &b.zd {
                h0.extend(zd[i * hd..(i + 1) * hd].iter().map(|v| v.max(0.0)));
            }
        }
    })?;
    let mut c_inputs = vec![Tensor::from_vec(h0, (c, n, w0), cpu)?];
    let mut c_pres: Vec<Tensor> = Vec::with_capacity(critic_rest.len());
    for (i, l) in critic_rest.iter().enumerate() {
        let p = l.forward_plain(&c_inputs[i], false)?;
        if i + 1 < critic_rest.len() {
            let h: Vec<f32> = read(&p, |p| p.iter().map(|v| v.max(0.0)).collect())?;
            c_inputs.push(Tensor::from_vec(h, (c, n, l.n_out), cpu)?);
        }
        c_pres.push(p);
    }
    let q = &read(c_pres.last().expect("a critic has layers"), <[f32]>::to_vec)?;
    // The Q term: its value and its gradient at Q.
    let coef: Vec<f32> = (0..c)
        .map(|k| {
            let qk = &q[k * n..(k + 1) * n];
            if t.imitating {
                let s = qk.iter().map(|x| x.abs()).sum::<f32>() / n as f32;
                -1.0 / (n as f32 * s.max(1e-6))
            } else {
                -1.0 / n as f32
            }
        })
        .collect();
    let mut loss = 0.0f32;
    let mut g = Vec::with_capacity(c * n);
    for k in 0..c {
        for r in 0..n {
            loss += coef[k] * q[k * n + r];
            g.push(coef[k]);
        }
    }
    // Back through the critics' later layers (weights constant); the
    // gradient stays a tensor, masked in place.
    let last = critic_rest.last().expect("a critic has layers");
    let mut gt = Tensor::from_vec(g, (c, n, last.n_out), cpu)?;
    for i in (0..critic_rest.len()).rev() {
        let l = &critic_rest[i];
        let gin = mm(&gt, &l.w.as_tensor().detach().transpose(1, 2)?)?;
        if i > 0 {
            relu_back_t(&gin, &c_pres[i - 1])?;
        }
        gt = gin;
    }
    // At the first layer's state-action branch, then at the relaxed action.
    let mut gz = Vec::with_capacity(c * n * hh);
    read(&gt, |g| {
        for (z1r, gr) in z1.chunks_exact(hh).zip(g.chunks_exact(w0)) {
            gz.extend(
                z1r.iter()
                    .zip(&gr[..hh])
                    .map(|(&zv, &gv)| if zv >= 0.0 { gv } else { 0.0 }),
            );
        }
    })?;
    let gzt = Tensor::from_vec(gz, (c, n, hh), cpu)?;
    // Through the softmax to the logits, then the policy terms' gradients.
    let mut gl = Vec::with_capacity(c * n * a);
    read(&mm(&gzt, &b.soft_rows.transpose(1, 2)?)?, |g_ak| {
        for i in 0..c * n {
            let o = i * a;
            let dot: f32 = (0..a).map(|j| g_ak[o + j] * soft[o + j]).sum();
            gl.extend((0..a).map(|j| soft[o + j] * (g_ak[o + j] - dot) / t.temp));
        }
    })?;
    loss += policy_terms_grad(logits, b, t, c, n, a, &mneg, &mut gl);
    // Back through the actor.
    let mut grads = Vec::with_capacity(actors.layers.len());
    let no = actors.layers.last().expect("an actor has layers").n_out;
    let mut gt = Tensor::from_vec(gl, (kc, rows, no), cpu)?;
    for i in (0..actors.layers.len()).rev() {
        let l = &actors.layers[i];
        let no = l.n_out;
        let gw = mm_vec(&inputs[i].transpose(1, 2)?, &gt, 0)?;
        let mut gb = vec![0.0f32; kc * no];
        read(&gt, |gv| {
            for (gbk, gk) in gb.chunks_exact_mut(no).zip(gv.chunks_exact(rows * no)) {
                for row in gk.chunks_exact(no) {
                    for (s, v) in gbk.iter_mut().zip(row) {
                        *s += v;
                    }
                }
            }
        })?;
        grads.push((gw, gb));
        if i > 0 {
            let gin = mm(&gt, &l.w.as_tensor().detach().transpose(1, 2)?)?;
            relu_back_t(&gin, &pres[i - 1])?;
            gt = gin;
        } else {
            break;
        }
    }
    grads.reverse();
    Ok((loss, grads))
}

/// The policy terms on the logits `out [c, n, a]`: adds their gradient to
/// `gl` and returns their value.
#[allow(clippy::too_many_arguments)]
fn policy_terms_grad(
    out: &[f32],
    b: &ActorBatch,
    t: ActorTerms,
    c: usize,
    n: usize,
    a: usize,
    mneg: &dyn Fn(usize, usize, usize) -> f32,
    gl: &mut [f32],
) -> f32 {
    let mut loss = 0.0f64;
    if t.imitating {
        for k in 0..c {
            let flags = &b.demos[k];
            let n_demo: f32 = flags.iter().sum();
            if n_demo < 0.5 {
                continue;
            }
            let f = (t.bc_weight / n_demo as f64) as f32;
            for (r, &flag) in flags.iter().enumerate().take(n) {
                let w = flag * f;
                if w == 0.0 {
                    continue;
                }
                let o = (k * n + r) * a;
                let zm: Vec<f32> = (0..a).map(|j| out[o + j] + mneg(k, r, j)).collect();
                let mx = zm.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                let sum: f32 = zm.iter().map(|v| exp0(v - mx)).sum();
                let lse = sum.ln() + mx;
                let act = b.acts[k][r];
                loss += (w * (lse - zm[act])) as f64;
                for j in 0..a {
                    let p = exp0(zm[j] - mx) / sum;
                    let hot = if j == act { 1.0 } else { 0.0 };
                    gl[o + j] += w * (p - hot);
                }
            }
        }
    }
    if t.actor_reg > 0.0 {
        let f = t.actor_reg / t.reg_div;
        let mut s = 0.0f64;
        for (g, &v) in gl.iter_mut().zip(out) {
            s += (v * v) as f64;
            *g += (2.0 * f) as f32 * v;
        }
        loss += f * s;
    }
    // The no-idle hinge on rows whose mask excludes wait.
    let wait = a - 1;
    for k in 0..c {
        for r in 0..n {
            let excl = 1.0 - b.masks[k][r * a + wait];
            if excl == 0.0 {
                continue;
            }
            let o = (k * n + r) * a;
            let best = (0..a)
                .map(|j| out[o + j] + mneg(k, r, j))
                .fold(f32::NEG_INFINITY, f32::max);
            let x = out[o + wait] - best + 1.0;
            if x >= 0.0 {
                loss += (x.max(0.0) * excl / n as f32) as f64;
                gl[o + wait] += excl / n as f32;
            }
        }
    }
    loss as f32
}

/// The ReLU's derivative as this module takes it (1 at 0: only negative
/// pre-activations stop the gradient), applied in place to `g`, a fresh
/// matmul output. A select, not a conditional store, so that it
/// vectorises.
fn relu_back_t(g: &Tensor, pre: &Tensor) -> CResult<()> {
    read(pre, |pre| {
        write_t(g, |g| {
            for (gv, &p) in g.iter_mut().zip(pre) {
                *gv = if p < 0.0 { 0.0 } else { *gv };
            }
        })
    })?
}
