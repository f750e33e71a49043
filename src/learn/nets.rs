//! Networks on candle with weights drawn from our own seeded streams (candle's
//! CPU generator cannot be seeded), a plain Adam whose moments we own (for
//! checkpoints), gradient-norm clipping, soft updates, and the masked
//! straight-through Gumbel-softmax.
//!
//! A Linear layer keeps the PyTorch layout (`weight [out, in]`, `bias [out]`)
//! so that `actor.{k}.l{i}.weight` is what `policy::neural` reads. The bias is
//! added through a matmul with a column of ones: its backward is a matmul too,
//! much cheaper on this CPU than the reduction behind `broadcast_add`.

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// candle's result type, used inside the learning code.
pub(crate) type CResult<T> = candle_core::Result<T>;

/// Added to the logits of infeasible actions.
pub(crate) const MASK_NEG: f32 = -1e9;

/// One fully connected layer.
#[derive(Debug, Clone)]
pub(crate) struct Linear {
    pub(crate) w: Var,
    pub(crate) b: Var,
    pub(crate) n_in: usize,
    pub(crate) n_out: usize,
}

impl Linear {
    /// PyTorch's default initialisation, `U(-1/sqrt(in), 1/sqrt(in))` for
    /// weight and bias, drawn from `rng`.
    pub(crate) fn new(n_in: usize, n_out: usize, rng: &mut ChaCha8Rng) -> CResult<Linear> {
        let bound = 1.0 / (n_in as f32).sqrt();
        let w: Vec<f32> = (0..n_in * n_out)
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        let b: Vec<f32> = (0..n_out)
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        Ok(Linear {
            w: Var::from_vec(w, (n_out, n_in), &Device::Cpu)?,
            b: Var::from_vec(b, n_out, &Device::Cpu)?,
            n_in,
            n_out,
        })
    }

    /// `x W^T + b` for `x [batch, in]`.
    pub(crate) fn forward(&self, x: &Tensor) -> CResult<Tensor> {
        let n = x.dim(0)?;
        let ones = Tensor::ones((n, 1), DType::F32, x.device())?;
        let y = x.matmul(&self.w.as_tensor().t()?)?;
        let b = ones.matmul(&self.b.as_tensor().reshape((1, self.n_out))?)?;
        y.add(&b)
    }

    fn params(&self, prefix: &str, out: &mut Vec<(String, Var)>) {
        out.push((format!("{prefix}.weight"), self.w.clone()));
        out.push((format!("{prefix}.bias"), self.b.clone()));
    }

    /// A layer of the same shape with copied weights (a target network).
    pub(crate) fn deep_clone(&self) -> CResult<Linear> {
        Ok(Linear {
            w: Var::from_tensor(&self.w.as_tensor().copy()?)?,
            b: Var::from_tensor(&self.b.as_tensor().copy()?)?,
            n_in: self.n_in,
            n_out: self.n_out,
        })
    }
}

/// A multilayer perceptron: ReLU between layers, none after the last.
/// Layers are named `l1 .. lN`.
#[derive(Debug, Clone)]
pub(crate) struct Mlp {
    pub(crate) layers: Vec<Linear>,
}

impl Mlp {
    /// `n_in -> hidden.. -> n_out`.
    pub(crate) fn new(
        n_in: usize,
        hidden: &[usize],
        n_out: usize,
        rng: &mut ChaCha8Rng,
    ) -> CResult<Mlp> {
        let mut sizes = vec![n_in];
        sizes.extend_from_slice(hidden);
        sizes.push(n_out);
        let layers = sizes
            .windows(2)
            .map(|w| Linear::new(w[0], w[1], rng))
            .collect::<CResult<Vec<_>>>()?;
        Ok(Mlp { layers })
    }

    pub(crate) fn forward(&self, x: &Tensor) -> CResult<Tensor> {
        let mut h = x.clone();
        let n = self.layers.len();
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h)?;
            if i + 1 < n {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// Parameters named `{prefix}.l{i}.weight` / `.bias`.
    pub(crate) fn params(&self, prefix: &str) -> Vec<(String, Var)> {
        let mut out = Vec::new();
        for (i, l) in self.layers.iter().enumerate() {
            l.params(&format!("{prefix}.l{}", i + 1), &mut out);
        }
        out
    }

    pub(crate) fn deep_clone(&self) -> CResult<Mlp> {
        Ok(Mlp {
            layers: self
                .layers
                .iter()
                .map(Linear::deep_clone)
                .collect::<CResult<_>>()?,
        })
    }
}

/// A critic `Q(x, [d], a) -> [batch, 1]`. With a demand layer (the modified
/// critic of the paper's Fig. 4) the demand input `d` passes a parallel first
/// layer whose output joins the state-action branch's before the second
/// hidden layer; without it `d` is expected inside `x`.
#[derive(Debug, Clone)]
pub(crate) struct Critic {
    /// `l1` on `[x, a]`.
    pub(crate) first: Linear,
    /// The parallel demand layer, `demand` on `d`.
    pub(crate) demand: Option<Linear>,
    /// `l2 ..`: the first of them takes `[h1, hd]`.
    pub(crate) rest: Vec<Linear>,
}

impl Critic {
    /// A critic of `[x (n_x), a (n_a)]` and, when `n_d > 0`, a parallel
    /// demand layer of width `demand_hidden` on `d (n_d)`.
    pub(crate) fn new(
        n_xa: usize,
        n_d: usize,
        hidden: &[usize],
        demand_hidden: usize,
        rng: &mut ChaCha8Rng,
    ) -> CResult<Critic> {
        let first = Linear::new(n_xa, hidden[0], rng)?;
        let demand = if n_d > 0 {
            Some(Linear::new(n_d, demand_hidden, rng)?)
        } else {
            None
        };
        let mut sizes = vec![hidden[0] + if n_d > 0 { demand_hidden } else { 0 }];
        sizes.extend_from_slice(&hidden[1..]);
        sizes.push(1);
        let rest = sizes
            .windows(2)
            .map(|w| Linear::new(w[0], w[1], rng))
            .collect::<CResult<Vec<_>>>()?;
        Ok(Critic {
            first,
            demand,
            rest,
        })
    }

    /// `xa = [x, a]` (already concatenated), `d` the demand input (ignored
    /// without a demand layer).
    pub(crate) fn forward(&self, xa: &Tensor, d: &Tensor) -> CResult<Tensor> {
        let mut h = self.first.forward(xa)?.relu()?;
        if let Some(dl) = &self.demand {
            let hd = dl.forward(d)?.relu()?;
            h = Tensor::cat(&[&h, &hd], 1)?;
        }
        let n = self.rest.len();
        for (i, l) in self.rest.iter().enumerate() {
            h = l.forward(&h)?;
            if i + 1 < n {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    pub(crate) fn params(&self, prefix: &str) -> Vec<(String, Var)> {
        let mut out = Vec::new();
        self.first.params(&format!("{prefix}.l1"), &mut out);
        if let Some(dl) = &self.demand {
            dl.params(&format!("{prefix}.demand"), &mut out);
        }
        for (i, l) in self.rest.iter().enumerate() {
            l.params(&format!("{prefix}.l{}", i + 2), &mut out);
        }
        out
    }

    pub(crate) fn deep_clone(&self) -> CResult<Critic> {
        Ok(Critic {
            first: self.first.deep_clone()?,
            demand: self.demand.as_ref().map(Linear::deep_clone).transpose()?,
            rest: self
                .rest
                .iter()
                .map(Linear::deep_clone)
                .collect::<CResult<_>>()?,
        })
    }
}

/// The values of a variable, flattened.
pub(crate) fn values(v: &Var) -> CResult<Vec<f32>> {
    v.as_tensor().flatten_all()?.to_vec1::<f32>()
}

/// Overwrite a variable with `data` (its own length).
pub(crate) fn set_values(v: &Var, data: Vec<f32>) -> CResult<()> {
    let t = Tensor::from_vec(data, v.shape(), &Device::Cpu)?;
    v.set(&t)
}

/// `target <- tau * online + (1 - tau) * target`, pairwise.
pub(crate) fn soft_update(
    online: &[(String, Var)],
    target: &[(String, Var)],
    tau: f64,
) -> CResult<()> {
    let tau = tau as f32;
    for ((_, o), (_, t)) in online.iter().zip(target) {
        let ov = values(o)?;
        let mut tv = values(t)?;
        for (x, y) in tv.iter_mut().zip(&ov) {
            *x = tau * y + (1.0 - tau) * *x;
        }
        set_values(t, tv)?;
    }
    Ok(())
}

/// `target <- online`, pairwise.
pub(crate) fn hard_update(online: &[(String, Var)], target: &[(String, Var)]) -> CResult<()> {
    for ((_, o), (_, t)) in online.iter().zip(target) {
        t.set(&o.as_tensor().copy()?)?;
    }
    Ok(())
}

/// Adam (weight decay 0) over a fixed, ordered list of variables, with a
/// global gradient-norm clip. Its moments are plain vectors so that
/// checkpoints can hold them exactly.
#[derive(Debug, Clone)]
pub(crate) struct Adam {
    pub(crate) name: String,
    pub(crate) vars: Vec<(String, Var)>,
    pub(crate) m: Vec<Vec<f32>>,
    pub(crate) v: Vec<Vec<f32>>,
    pub(crate) t: u64,
    pub(crate) lr: f64,
    pub(crate) clip: f64,
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const EPS: f32 = 1e-8;

impl Adam {
    pub(crate) fn new(name: &str, vars: Vec<(String, Var)>, lr: f64, clip: f64) -> Adam {
        let m = vars
            .iter()
            .map(|(_, v)| vec![0.0; v.elem_count()])
            .collect();
        let v2 = vars
            .iter()
            .map(|(_, v)| vec![0.0; v.elem_count()])
            .collect();
        Adam {
            name: name.to_string(),
            vars,
            m,
            v: v2,
            t: 0,
            lr,
            clip,
        }
    }

    /// One step on the gradients of `grads` (variables without a gradient
    /// count as zero). Returns the gradient norm before clipping.
    pub(crate) fn step(&mut self, grads: &GradStore) -> CResult<f32> {
        let mut gs = Vec::with_capacity(self.vars.len());
        let mut sq = 0.0f64;
        for (_, v) in &self.vars {
            let g = match grads.get(v.as_tensor()) {
                Some(g) => g.flatten_all()?.to_vec1::<f32>()?,
                None => vec![0.0; v.elem_count()],
            };
            sq += g.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>();
            gs.push(g);
        }
        let norm = sq.sqrt();
        let scale = if self.clip > 0.0 && norm > self.clip {
            (self.clip / norm) as f32
        } else {
            1.0
        };
        self.t += 1;
        let bc1 = 1.0 - BETA1.powi(self.t.min(i32::MAX as u64) as i32);
        let bc2 = 1.0 - BETA2.powi(self.t.min(i32::MAX as u64) as i32);
        let lr = self.lr as f32;
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let mut w = values(var)?;
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            for (k, wk) in w.iter_mut().enumerate() {
                let g = gs[i][k] * scale;
                m[k] = BETA1 * m[k] + (1.0 - BETA1) * g;
                v[k] = BETA2 * v[k] + (1.0 - BETA2) * g * g;
                let mh = m[k] / bc1;
                let vh = v[k] / bc2;
                *wk -= lr * mh / (vh.sqrt() + EPS);
            }
            set_values(var, w)?;
        }
        Ok(norm as f32)
    }
}

/// Standard Gumbel noise `-ln(-ln u)`, `n` values.
pub(crate) fn gumbel(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let u: f64 = rng.random_range(1e-12..1.0);
            (-(-u.ln()).ln()) as f32
        })
        .collect()
}

/// Index of the largest value among `v[i]` with `ok(i)`; the last index
/// (wait) when none qualifies. Ties go to the lower index.
pub(crate) fn masked_argmax(v: &[f32], ok: impl Fn(usize) -> bool) -> usize {
    let mut best = None;
    for (i, &x) in v.iter().enumerate() {
        if ok(i) && best.is_none_or(|(_, b)| x > b) {
            best = Some((i, x));
        }
    }
    best.map_or(v.len() - 1, |(i, _)| i)
}

/// One-hot rows `[n, a]` from indices.
pub(crate) fn one_hot(idx: &[usize], a: usize) -> CResult<Tensor> {
    let mut v = vec![0.0f32; idx.len() * a];
    for (r, &i) in idx.iter().enumerate() {
        v[r * a + i] = 1.0;
    }
    Tensor::from_vec(v, (idx.len(), a), &Device::Cpu)
}

/// The masked straight-through Gumbel-softmax of `logits [n, a]`:
/// forward the one-hot of `argmax(logits + mask_neg + g)`, backward the
/// gradient of `softmax((logits + mask_neg + g) / temp)`. `mask_neg` holds 0
/// for feasible actions and [`MASK_NEG`] for the others, so an infeasible
/// action gets exactly zero probability and is never the forward value.
pub(crate) fn st_gumbel_softmax(
    logits: &Tensor,
    mask_neg: &Tensor,
    temp: f64,
    rng: &mut ChaCha8Rng,
) -> CResult<Tensor> {
    let (n, a) = logits.dims2()?;
    let g = Tensor::from_vec(gumbel(n * a, rng), (n, a), &Device::Cpu)?;
    let z = ((logits.add(mask_neg)?.add(&g))? / temp)?;
    // `softmax_last_dim` has no backward pass in candle-nn 0.11; this one does.
    let soft = candle_nn::ops::softmax(&z, 1)?;
    let zv = z.to_vec2::<f32>()?;
    let idx: Vec<usize> = zv.iter().map(|row| masked_argmax(row, |_| true)).collect();
    let hard = one_hot(&idx, a)?;
    hard.sub(&soft.detach())?.add(&soft)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn gumbel_softmax_never_picks_a_masked_action_and_passes_gradient() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mlp = Mlp::new(4, &[8], 5, &mut rng).unwrap();
        let x = Tensor::from_vec(
            (0..40).map(|i| (i as f32 * 0.37).sin()).collect::<Vec<_>>(),
            (10, 4),
            &Device::Cpu,
        )
        .unwrap();
        let mut mneg = vec![0.0f32; 50];
        for r in 0..10 {
            for a in 0..5 {
                if (r + a) % 3 == 0 && a != 4 {
                    mneg[r * 5 + a] = MASK_NEG;
                }
            }
        }
        let mt = Tensor::from_vec(mneg.clone(), (10, 5), &Device::Cpu).unwrap();
        for _ in 0..50 {
            let y = st_gumbel_softmax(&mlp.forward(&x).unwrap(), &mt, 1.0, &mut rng).unwrap();
            let yv = y.to_vec2::<f32>().unwrap();
            for r in 0..10 {
                let i = masked_argmax(&yv[r], |_| true);
                assert_eq!(mneg[r * 5 + i], 0.0, "row {r} picked masked {i}");
                assert!((yv[r].iter().sum::<f32>() - 1.0).abs() < 1e-4);
            }
        }
        let y = st_gumbel_softmax(&mlp.forward(&x).unwrap(), &mt, 1.0, &mut rng).unwrap();
        let w = Tensor::from_vec(
            (0..50).map(|i| i as f32).collect::<Vec<_>>(),
            (10, 5),
            &Device::Cpu,
        )
        .unwrap();
        let loss = y.mul(&w).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let g = grads.get(mlp.layers[0].w.as_tensor()).unwrap();
        let gn: f32 = g.sqr().unwrap().sum_all().unwrap().to_scalar().unwrap();
        assert!(gn > 0.0, "no gradient reached the first layer");
    }

    #[test]
    fn adam_reduces_a_quadratic_and_clips() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let l = Linear::new(3, 1, &mut rng).unwrap();
        let x =
            Tensor::from_vec(vec![1.0f32, 2.0, -1.0, 0.5, 0.0, 1.0], (2, 3), &Device::Cpu).unwrap();
        let y = Tensor::from_vec(vec![3.0f32, -1.0], (2, 1), &Device::Cpu).unwrap();
        let mut opt = Adam::new("t", l.params_vec("l"), 0.05, 0.5);
        let loss0: f32 = l
            .forward(&x)
            .unwrap()
            .sub(&y)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        for _ in 0..200 {
            let loss = l
                .forward(&x)
                .unwrap()
                .sub(&y)
                .unwrap()
                .sqr()
                .unwrap()
                .mean_all()
                .unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
        }
        let loss1: f32 = l
            .forward(&x)
            .unwrap()
            .sub(&y)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(loss1 < 0.01 * loss0, "{loss0} -> {loss1}");
    }

    impl Linear {
        fn params_vec(&self, p: &str) -> Vec<(String, Var)> {
            let mut out = Vec::new();
            self.params(p, &mut out);
            out
        }
    }
}
