//! Networks on candle, batched over agents, with weights drawn from our own
//! seeded streams (candle's CPU generator cannot be seeded), a fused Adam
//! whose moments we own (for checkpoints) with per-agent gradient-norm
//! clipping, in-place soft updates, and the masked straight-through
//! Gumbel-softmax.
//!
//! Why this layout (docs/performance.md, Training): at these sizes the time of
//! an update went to candle's per-op overhead on many small tensors (one
//! network per agent), to gradients nobody uses (candle's matmul backward
//! computes the input's gradient too, and the actor's loss back-propagated
//! into every critic weight), and to the critics' wide first layer
//! (`[state, every observation, every one-hot action]`). So:
//!
//! - [`SLin`]/[`SMlp`]: the `C` agents' layers are stacked, `w [C, in, out]`,
//!   `b [C, 1, out]`, and one batched matmul runs a layer for every agent.
//! - [`Wide`]: the critics' first layer takes the input every critic shares
//!   (`x`, or the demand input) as one wide matmul `x [n, in] @ w [in, C*H]`;
//!   action inputs are rows of `w` added by index (no one-hot matmul); its
//!   backward is written by hand (`x^T g` and a scatter-add), so candle never
//!   computes the constant input's gradient.
//! - [`Adam`]: one optimizer per network group, its moments in one
//!   contiguous buffer, updating the parameters in place from the gradients'
//!   storage (no `Vec` round trip), clipping each agent's gradient norm
//!   separately as the per-agent optimizers did.
//!
//! The policy file keeps the PyTorch layout per agent (`actor.{k}.l{i}.weight
//! [out, in]`): [`SMlp::export`] slices and transposes the stacks.

use candle_core::{bail, CpuStorage, DType, Device, InplaceOp1, Layout, Storage, Tensor, Var};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::cell::RefCell;

/// candle's result type, used inside the learning code.
pub(crate) type CResult<T> = candle_core::Result<T>;

/// Added to the logits of infeasible actions.
pub(crate) const MASK_NEG: f32 = -1e9;

/// Call `f` on the values of a contiguous F32 CPU tensor, without copying.
pub(crate) fn read<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> CResult<R> {
    let (st, l) = t.storage_and_layout();
    let Some((a, b)) = l.contiguous_offsets() else {
        bail!("read: the tensor is not contiguous")
    };
    match &*st {
        Storage::Cpu(CpuStorage::F32(v)) => Ok(f(&v[a..b])),
        _ => bail!("read: not an F32 CPU tensor"),
    }
}

/// `a.matmul(b)`, bit for bit: the gemm call candle's CPU backend makes
/// (same strides, same parallelism, same kernels), into an output that is
/// not zeroed first, since gemm writes every element of it without reading
/// (candle's zeroed output was ~5% of an update). Tensors autograd tracks,
/// and shapes, types or strides the direct call does not take, go through
/// candle's matmul, so the result is candle's in every case.
pub(crate) fn mm(a: &Tensor, b: &Tensor) -> CResult<Tensor> {
    match mm_direct(a, b, 0) {
        Some((v, shape)) => Tensor::from_vec(v, shape, &Device::Cpu),
        None => a.matmul(b),
    }
}

/// [`mm`]'s product, row-major, as a `Vec` with room for `reserve` more
/// values after it: a product read once into a longer buffer (a weight
/// gradient and the rows that follow it) is then not copied out of a
/// tensor.
pub(crate) fn mm_vec(a: &Tensor, b: &Tensor, reserve: usize) -> CResult<Vec<f32>> {
    match mm_direct(a, b, reserve) {
        Some((v, _)) => Ok(v),
        None => {
            let t = a.matmul(b)?;
            let mut v = Vec::with_capacity(t.elem_count() + reserve);
            read(&t, |p| v.extend_from_slice(p))?;
            Ok(v)
        }
    }
}

/// The direct gemm call of [`mm`] and the product's shape; `None` where
/// candle's matmul must answer (tracked tensors, other types or layouts).
fn mm_direct(a: &Tensor, b: &Tensor, reserve: usize) -> Option<(Vec<f32>, Vec<usize>)> {
    if a.track_op() || b.track_op() {
        return None;
    }
    let (ad, bd) = (a.dims(), b.dims());
    let dim = ad.len();
    if dim < 2 || bd.len() != dim {
        return None;
    }
    let (m, k, n) = (ad[dim - 2], ad[dim - 1], bd[dim - 1]);
    let batch: usize = ad[..dim - 2].iter().product();
    if bd[dim - 2] != k
        || bd[..dim - 2].iter().product::<usize>() != batch
        || batch * m * n == 0
        || k == 0
    {
        return None;
    }
    let out = {
        let (sa, la) = a.storage_and_layout();
        let (sb, lb) = b.storage_and_layout();
        match (&*sa, &*sb) {
            (Storage::Cpu(CpuStorage::F32(va)), Storage::Cpu(CpuStorage::F32(vb))) => {
                gemm_into((batch, m, n, k), va, la, vb, lb, reserve)
            }
            _ => None,
        }
    }?;
    let mut shape = ad[..dim - 2].to_vec();
    shape.extend([m, n]);
    Some((out, shape))
}

/// The batch strides of candle's `MatMul::ab_skip`; `None` where candle
/// refuses the layout.
fn ab_skip(l: &Layout, rows: usize, cols: usize) -> Option<usize> {
    let stride = l.stride();
    let rank = stride.len();
    match stride[..rank - 2] {
        [s1, s] if s1 == s * l.dims()[1] => Some(s),
        [_, s] if l.dims()[0] == 1 => Some(s),
        [s, _] if l.dims()[1] == 1 => Some(s),
        [s] => Some(s),
        [] => Some(rows * cols),
        _ => None,
    }
}

/// candle 0.11's `MatMul::f` for f32 (`(b, m, n, k)` as it takes them),
/// writing into a fresh uninitialised buffer; `None` where candle would
/// refuse the layouts (the caller then lets candle say why).
fn gemm_into(
    (b, m, n, k): (usize, usize, usize, usize),
    lhs: &[f32],
    lhs_l: &Layout,
    rhs: &[f32],
    rhs_l: &Layout,
    reserve: usize,
) -> Option<Vec<f32>> {
    let a_skip = ab_skip(lhs_l, m, k)?;
    let b_skip = ab_skip(rhs_l, k, n)?;
    let lhs = &lhs[lhs_l.start_offset()..];
    let rhs = &rhs[rhs_l.start_offset()..];
    let (ls, rs) = (lhs_l.stride(), rhs_l.stride());
    let rank = ls.len();
    let (lhs_cs, lhs_rs) = (ls[rank - 1] as isize, ls[rank - 2] as isize);
    let (rhs_cs, rhs_rs) = (rs[rank - 1] as isize, rs[rank - 2] as isize);
    // The last element each operand's gemm calls read lies inside its
    // buffer (candle reads the same elements; this keeps it a check).
    let last = |skip: usize, steps: usize, rs: isize, cs: isize, r: usize, c: usize| {
        (steps - 1) * skip + (r - 1) * rs as usize + (c - 1) * cs as usize
    };
    let c_skip = m * n;
    let num_threads = candle_core::utils::get_num_threads();
    let parallelism = if num_threads > 1 {
        gemm::Parallelism::Rayon(num_threads)
    } else {
        gemm::Parallelism::None
    };
    let (b, m) = if b_skip == 0 && a_skip == m * k {
        (1, b * m)
    } else {
        (b, m)
    };
    if last(a_skip, b, lhs_rs, lhs_cs, m, k) >= lhs.len()
        || last(b_skip, b, rhs_rs, rhs_cs, k, n) >= rhs.len()
    {
        return None;
    }
    let len = b * m * n;
    // gemm's matrix-vector paths (an output of one row or one column) take
    // the output as a `&mut [f32]`, which must then hold initialised
    // values; every other path writes through the pointer only.
    let mut dst: Vec<f32> = Vec::with_capacity(len + reserve);
    if m == 1 || n == 1 {
        dst.resize(len, 0.0);
    }
    for step in 0..b {
        // SAFETY: the operands' elements read are in bounds (checked above),
        // and gemm writes the `m x n` row-major block at `step * c_skip`,
        // inside the buffer's capacity, without reading it (`read_dst`
        // false, alpha zero).
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                dst.as_mut_ptr().add(step * c_skip),
                1,
                n as isize,
                false,
                lhs.as_ptr().add(step * a_skip),
                lhs_cs,
                lhs_rs,
                rhs.as_ptr().add(step * b_skip),
                rhs_cs,
                rhs_rs,
                0.0,
                1.0,
                false,
                false,
                false,
                parallelism,
            );
        }
    }
    // SAFETY: the calls above wrote all `len` elements.
    unsafe { dst.set_len(len) };
    debug_assert_eq!(dst.len(), len);
    Some(dst)
}

/// `x.exp()`, bit for bit, with the arguments whose exponential is +0 in
/// f32 (below about -103.97; the masked actions' logits are far below)
/// answered here: glibc's `expf` takes a slow underflow path for them
/// (~1% of an update's samples, for a result of zero).
#[inline]
pub(crate) fn exp0(x: f32) -> f32 {
    if x < -104.0 {
        0.0
    } else {
        x.exp()
    }
}

type WriteFn<'a> = &'a mut dyn FnMut(&mut [f32]);

struct Write<'a>(RefCell<WriteFn<'a>>);

impl InplaceOp1 for Write<'_> {
    fn name(&self) -> &'static str {
        "fmsched-write"
    }
    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> CResult<()> {
        let Some((a, b)) = l.contiguous_offsets() else {
            bail!("write: the variable is not contiguous")
        };
        match s {
            CpuStorage::F32(v) => {
                (self.0.borrow_mut())(&mut v[a..b]);
                Ok(())
            }
            _ => bail!("write: not an F32 variable"),
        }
    }
}

/// Change a variable's values in place. `f` must not touch `v` itself.
pub(crate) fn write(v: &Var, f: impl FnMut(&mut [f32])) -> CResult<()> {
    write_t(v.as_tensor(), f)
}

/// Change a tensor's values in place (a fresh result that nothing else
/// reads, such as a matmul's output): no copy into a `Vec` and back.
pub(crate) fn write_t(t: &Tensor, mut f: impl FnMut(&mut [f32])) -> CResult<()> {
    let op = Write(RefCell::new(&mut f));
    t.inplace_op1(&op)
}

/// The values of a variable, flattened.
pub(crate) fn values(v: &Var) -> CResult<Vec<f32>> {
    read(v.as_tensor(), <[f32]>::to_vec)
}

/// Overwrite a variable with `data` (its own length).
pub(crate) fn set_values(v: &Var, data: Vec<f32>) -> CResult<()> {
    if data.len() != v.elem_count() {
        bail!(
            "set_values: {} values for a variable of {}",
            data.len(),
            v.elem_count()
        )
    }
    write(v, |w| w.copy_from_slice(&data))
}

/// One layer's initial weights in the PyTorch layout, `w [out, in]` and `b
/// [out]`, from PyTorch's default `U(-1/sqrt(in), 1/sqrt(in))`, drawn from
/// `rng` in the order the per-agent networks drew them.
pub(crate) type Draw = (Vec<f32>, Vec<f32>);

pub(crate) fn draw_linear(n_in: usize, n_out: usize, rng: &mut ChaCha8Rng) -> Draw {
    let bound = 1.0 / (n_in as f32).sqrt();
    let w = (0..n_in * n_out)
        .map(|_| rng.random_range(-bound..bound))
        .collect();
    let b = (0..n_out)
        .map(|_| rng.random_range(-bound..bound))
        .collect();
    (w, b)
}

/// The layers of an MLP `n_in -> hidden.. -> n_out`, drawn in order.
pub(crate) fn draw_mlp(
    n_in: usize,
    hidden: &[usize],
    n_out: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<Draw> {
    mlp_sizes(n_in, hidden, n_out)
        .windows(2)
        .map(|w| draw_linear(w[0], w[1], rng))
        .collect()
}

fn mlp_sizes(n_in: usize, hidden: &[usize], n_out: usize) -> Vec<usize> {
    let mut sizes = vec![n_in];
    sizes.extend_from_slice(hidden);
    sizes.push(n_out);
    sizes
}

/// A critic's initial layers: `l1` on `[x, a]`, the demand layer (when
/// `n_d > 0`), then the rest, in the per-agent critics' drawing order.
pub(crate) struct CriticDraw {
    pub(crate) first: Draw,
    pub(crate) demand: Option<Draw>,
    pub(crate) rest: Vec<Draw>,
}

pub(crate) fn draw_critic(
    n_xa: usize,
    n_d: usize,
    hidden: &[usize],
    demand_hidden: usize,
    rng: &mut ChaCha8Rng,
) -> CriticDraw {
    let first = draw_linear(n_xa, hidden[0], rng);
    let demand = (n_d > 0).then(|| draw_linear(n_d, demand_hidden, rng));
    let mut sizes = vec![hidden[0] + if n_d > 0 { demand_hidden } else { 0 }];
    sizes.extend_from_slice(&hidden[1..]);
    sizes.push(1);
    let rest = sizes
        .windows(2)
        .map(|w| draw_linear(w[0], w[1], rng))
        .collect();
    CriticDraw {
        first,
        demand,
        rest,
    }
}

/// A copy of a variable (a target network's).
fn clone_var(v: &Var) -> CResult<Var> {
    Var::from_tensor(&v.as_tensor().copy()?)
}

/// One fully connected layer for each of `c` agents: `w [c, in, out]`, `b
/// [c, 1, out]`.
#[derive(Debug, Clone)]
pub(crate) struct SLin {
    pub(crate) w: Var,
    pub(crate) b: Var,
    pub(crate) n_in: usize,
    pub(crate) n_out: usize,
}

impl SLin {
    /// Stack per-agent layers given in the PyTorch layout.
    pub(crate) fn from_draws(per_agent: &[&Draw], n_in: usize, n_out: usize) -> CResult<SLin> {
        let c = per_agent.len();
        let mut w = vec![0.0f32; c * n_in * n_out];
        let mut b = Vec::with_capacity(c * n_out);
        for (k, (wk, bk)) in per_agent.iter().enumerate() {
            let blk = &mut w[k * n_in * n_out..(k + 1) * n_in * n_out];
            for o in 0..n_out {
                for i in 0..n_in {
                    blk[i * n_out + o] = wk[o * n_in + i];
                }
            }
            b.extend_from_slice(bk);
        }
        Ok(SLin {
            w: Var::from_vec(w, (c, n_in, n_out), &Device::Cpu)?,
            b: Var::from_vec(b, (c, 1, n_out), &Device::Cpu)?,
            n_in,
            n_out,
        })
    }

    /// `h [c, n, in] -> [c, n, out]`; with `detach` the weights are
    /// constants (no gradient reaches them).
    pub(crate) fn forward(&self, h: &Tensor, detach: bool) -> CResult<Tensor> {
        let (c, n, _) = h.dims3()?;
        let (w, b) = if detach {
            (self.w.as_tensor().detach(), self.b.as_tensor().detach())
        } else {
            (self.w.as_tensor().clone(), self.b.as_tensor().clone())
        };
        // The bias through a matmul with a column of ones: its backward is a
        // matmul too, much cheaper on this CPU than `broadcast_add`'s sum.
        let ones = Tensor::ones((c, n, 1), DType::F32, h.device())?;
        h.matmul(&w)?.add(&ones.matmul(&b)?)
    }

    /// `h [c, n, in] -> [c, n, out]`, no autograd (the bias added in Rust,
    /// in place on the matmul's output; `relu` applied when asked).
    pub(crate) fn forward_plain(&self, h: &Tensor, relu: bool) -> CResult<Tensor> {
        let (_, n, _) = h.dims3()?;
        let no = self.n_out;
        let y = mm(h, &self.w.as_tensor().detach())?;
        read(self.b.as_tensor(), |b| {
            write_t(&y, |out| {
                for (i, row) in out.chunks_mut(no).enumerate() {
                    let k = i / n;
                    for (v, bv) in row.iter_mut().zip(&b[k * no..(k + 1) * no]) {
                        *v += bv;
                        if relu {
                            *v = v.max(0.0);
                        }
                    }
                }
            })
        })??;
        Ok(y)
    }

    /// Agent `k`'s layer in the PyTorch layout: `w [out, in]`, `b [out]`.
    pub(crate) fn export(&self, k: usize) -> CResult<Draw> {
        let (ni, no) = (self.n_in, self.n_out);
        let w = read(self.w.as_tensor(), |w| {
            let blk = &w[k * ni * no..(k + 1) * ni * no];
            let mut t = vec![0.0f32; ni * no];
            for i in 0..ni {
                for o in 0..no {
                    t[o * ni + i] = blk[i * no + o];
                }
            }
            t
        })?;
        let b = read(self.b.as_tensor(), |b| b[k * no..(k + 1) * no].to_vec())?;
        Ok((w, b))
    }

    /// Set agent `k`'s weight (`[out, in]`) or bias.
    pub(crate) fn import(&self, k: usize, bias: bool, data: &[f32]) -> CResult<()> {
        let (ni, no) = (self.n_in, self.n_out);
        if bias {
            if data.len() != no {
                bail!("bias of {} values, expected {no}", data.len())
            }
            return write(&self.b, |b| b[k * no..(k + 1) * no].copy_from_slice(data));
        }
        if data.len() != ni * no {
            bail!("weight of {} values, expected {}", data.len(), ni * no)
        }
        write(&self.w, |w| {
            let blk = &mut w[k * ni * no..(k + 1) * ni * no];
            for o in 0..no {
                for i in 0..ni {
                    blk[i * no + o] = data[o * ni + i];
                }
            }
        })
    }

    fn params(&self, prefix: &str, out: &mut Vec<(String, Var)>) {
        out.push((format!("{prefix}.w"), self.w.clone()));
        out.push((format!("{prefix}.b"), self.b.clone()));
    }

    fn opt_parts(&self, out: &mut Vec<(Var, Seg)>) {
        out.push((self.w.clone(), Seg::Blocks));
        out.push((self.b.clone(), Seg::Blocks));
    }

    pub(crate) fn deep_clone(&self) -> CResult<SLin> {
        Ok(SLin {
            w: clone_var(&self.w)?,
            b: clone_var(&self.b)?,
            ..*self
        })
    }

    /// A constant layer of `c` agents that are each a copy of this
    /// one-agent layer (the shared critic seen by `c` actors at once).
    pub(crate) fn repeat(&self, c: usize) -> CResult<SLin> {
        let rep = |v: &Var, shape: (usize, usize, usize)| -> CResult<Var> {
            let one = values(v)?;
            let mut all = Vec::with_capacity(c * one.len());
            for _ in 0..c {
                all.extend_from_slice(&one);
            }
            Var::from_vec(all, shape, &Device::Cpu)
        };
        Ok(SLin {
            w: rep(&self.w, (c, self.n_in, self.n_out))?,
            b: rep(&self.b, (c, 1, self.n_out))?,
            ..*self
        })
    }
}

/// A multilayer perceptron for each of `c` agents: ReLU between layers, none
/// after the last. Layers are `l1 .. lN`.
#[derive(Debug, Clone)]
pub(crate) struct SMlp {
    pub(crate) layers: Vec<SLin>,
}

impl SMlp {
    /// Stack per-agent MLPs (each from [`draw_mlp`]).
    pub(crate) fn from_draws(per_agent: &[Vec<Draw>]) -> CResult<SMlp> {
        let n_layers = per_agent[0].len();
        let layers = (0..n_layers)
            .map(|i| {
                let ds: Vec<&Draw> = per_agent.iter().map(|a| &a[i]).collect();
                let n_out = ds[0].1.len();
                let n_in = ds[0].0.len() / n_out;
                SLin::from_draws(&ds, n_in, n_out)
            })
            .collect::<CResult<_>>()?;
        Ok(SMlp { layers })
    }

    /// `x [c, n, in] -> [c, n, out]`.
    pub(crate) fn forward(&self, x: &Tensor, detach: bool) -> CResult<Tensor> {
        let mut h = x.clone();
        let n = self.layers.len();
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h, detach)?;
            if i + 1 < n {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// How many agents' networks the stack holds.
    pub(crate) fn agents(&self) -> usize {
        self.layers[0].w.dims()[0]
    }

    /// `x [c, n, in] -> [c, n, out]` with every weight constant and no
    /// autograd (targets). A stack of one network applied to `c > 1`
    /// agents (shared actors) takes their rows as one batch of `c * n`.
    pub(crate) fn forward_plain(&self, x: &Tensor) -> CResult<Tensor> {
        let (c, n, i0) = x.dims3()?;
        let (kc, rows) = self.batch_of(c, n)?;
        let mut h = x.reshape((kc, rows, i0))?;
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward_plain(&h, i < last)?;
        }
        h.reshape((c, n, self.layers[last].n_out))
    }

    /// `(stacked networks, rows each)` for the rows of `c` agents of `n`
    /// rows: `(c, n)` for a network per agent, `(1, c * n)` for one
    /// network shared by them.
    pub(crate) fn batch_of(&self, c: usize, n: usize) -> CResult<(usize, usize)> {
        match self.agents() {
            k if k == c => Ok((c, n)),
            1 => Ok((1, c * n)),
            k => bail!("a stack of {k} networks applied to {c} agents"),
        }
    }

    /// Agent `k`'s output for one input, in plain Rust (the decision path of
    /// training: no candle op, no tensor).
    pub(crate) fn forward_one(&self, k: usize, x: &[f32]) -> CResult<Vec<f32>> {
        let mut h = x.to_vec();
        let n = self.layers.len();
        for (li, l) in self.layers.iter().enumerate() {
            let (ni, no) = (l.n_in, l.n_out);
            let mut y = read(l.b.as_tensor(), |b| b[k * no..(k + 1) * no].to_vec())?;
            read(l.w.as_tensor(), |w| {
                let blk = &w[k * ni * no..(k + 1) * ni * no];
                for (i, &xi) in h.iter().enumerate() {
                    if xi != 0.0 {
                        for (yo, wo) in y.iter_mut().zip(&blk[i * no..(i + 1) * no]) {
                            *yo += xi * wo;
                        }
                    }
                }
            })?;
            if li + 1 < n {
                for v in &mut y {
                    *v = v.max(0.0);
                }
            }
            h = y;
        }
        Ok(h)
    }

    /// Agent `k`'s layers as `({prefix}.l{i}.weight [out, in], .bias [out])`
    /// variables (copies).
    pub(crate) fn export(&self, k: usize, prefix: &str) -> CResult<Vec<(String, Var)>> {
        let mut out = Vec::new();
        for (i, l) in self.layers.iter().enumerate() {
            let (w, b) = l.export(k)?;
            out.push((
                format!("{prefix}.l{}.weight", i + 1),
                Var::from_vec(w, (l.n_out, l.n_in), &Device::Cpu)?,
            ));
            out.push((
                format!("{prefix}.l{}.bias", i + 1),
                Var::from_vec(b, l.n_out, &Device::Cpu)?,
            ));
        }
        Ok(out)
    }

    /// Set agent `k`'s tensor `l{i}.weight` / `l{i}.bias` from PyTorch-layout
    /// data; false when `tail` names no such tensor.
    pub(crate) fn import(&self, k: usize, tail: &str, data: &[f32]) -> CResult<bool> {
        let Some((l, what)) = tail.strip_prefix('l').and_then(|t| t.split_once('.')) else {
            return Ok(false);
        };
        let Some(layer) = l
            .parse::<usize>()
            .ok()
            .and_then(|i| self.layers.get(i.wrapping_sub(1)))
        else {
            return Ok(false);
        };
        match what {
            "weight" => layer.import(k, false, data)?,
            "bias" => layer.import(k, true, data)?,
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// The stacked variables, `{prefix}.l{i}.w` / `.b`.
    pub(crate) fn params(&self, prefix: &str) -> Vec<(String, Var)> {
        let mut out = Vec::new();
        for (i, l) in self.layers.iter().enumerate() {
            l.params(&format!("{prefix}.l{}", i + 1), &mut out);
        }
        out
    }

    pub(crate) fn opt_parts(&self) -> Vec<(Var, Seg)> {
        let mut out = Vec::new();
        for l in &self.layers {
            l.opt_parts(&mut out);
        }
        out
    }

    pub(crate) fn deep_clone(&self) -> CResult<SMlp> {
        Ok(SMlp {
            layers: self
                .layers
                .iter()
                .map(SLin::deep_clone)
                .collect::<CResult<_>>()?,
        })
    }
}

/// The first layer of `c` critics that share their input: `w [n_in, c*h]`
/// (critic `k` owns columns `k*h .. (k+1)*h`), `b [c*h]`. Rows `0..n_cont`
/// take a dense input; row `n_cont + j*a + i` is action `i` of slot `j`
/// (the one-hot input of the per-agent critics, added by index here).
#[derive(Debug, Clone)]
pub(crate) struct Wide {
    pub(crate) w: Var,
    pub(crate) b: Var,
    pub(crate) c: usize,
    pub(crate) h: usize,
    pub(crate) n_cont: usize,
    pub(crate) slots: usize,
    pub(crate) a: usize,
}

impl Wide {
    /// From per-critic layers in the PyTorch layout (`[h, n_cont + slots*a]`).
    pub(crate) fn from_draws(
        per_critic: &[&Draw],
        n_cont: usize,
        slots: usize,
        a: usize,
    ) -> CResult<Wide> {
        let c = per_critic.len();
        let h = per_critic[0].1.len();
        let n_in = n_cont + slots * a;
        let ch = c * h;
        let mut w = vec![0.0f32; n_in * ch];
        let mut b = vec![0.0f32; ch];
        for (k, (wk, bk)) in per_critic.iter().enumerate() {
            for j in 0..h {
                for i in 0..n_in {
                    w[i * ch + k * h + j] = wk[j * n_in + i];
                }
            }
            b[k * h..(k + 1) * h].copy_from_slice(bk);
        }
        Ok(Wide {
            w: Var::from_vec(w, (n_in, ch), &Device::Cpu)?,
            b: Var::from_vec(b, ch, &Device::Cpu)?,
            c,
            h,
            n_cont,
            slots,
            a,
        })
    }

    /// The pre-activations `[c, n, h]` (row-major) of `x [n, n_cont]` and
    /// the slots' actions `acts[j][r]`, leaving out slot `j` of critic `k`
    /// where `skip(j, k)`.
    pub(crate) fn pre(
        &self,
        x: &Tensor,
        acts: &[Vec<usize>],
        skip: impl Fn(usize, usize) -> bool,
    ) -> CResult<Vec<f32>> {
        let n = x.dim(0)?;
        let (c, h, ch) = (self.c, self.h, self.c * self.h);
        let xw = mm(x, &self.w.as_tensor().detach().narrow(0, 0, self.n_cont)?)?;
        // Critic by critic, row by row: each row appended, then its action
        // rows added (no zeroed buffer first).
        let mut out = Vec::with_capacity(c * n * h);
        read(&xw, |xw| {
            read(self.b.as_tensor(), |b| {
                read(self.w.as_tensor(), |w| {
                    for k in 0..c {
                        for r in 0..n {
                            let cols = k * h..(k + 1) * h;
                            let at = out.len();
                            out.extend(
                                xw[r * ch + k * h..r * ch + (k + 1) * h]
                                    .iter()
                                    .zip(&b[cols.clone()])
                                    .map(|(xv, bv)| xv + bv),
                            );
                            let o = &mut out[at..];
                            for (j, aj) in acts.iter().enumerate().take(self.slots) {
                                if skip(j, k) {
                                    continue;
                                }
                                let row = self.n_cont + j * self.a + aj[r];
                                for (y, wv) in o
                                    .iter_mut()
                                    .zip(&w[row * ch + cols.start..row * ch + cols.end])
                                {
                                    *y += wv;
                                }
                            }
                        }
                    }
                })
            })
        })???;
        Ok(out)
    }

    /// The gradients `(w, b)` of a loss whose gradient at the
    /// pre-activations of [`Wide::pre`] (same `x`, `acts`, `skip`) is `gz
    /// [c, n, h]`.
    pub(crate) fn grad(
        &self,
        x: &Tensor,
        acts: &[Vec<usize>],
        skip: impl Fn(usize, usize) -> bool,
        gz: &[f32],
    ) -> CResult<(Vec<f32>, Vec<f32>)> {
        let n = x.dim(0)?;
        let (c, h, ch) = (self.c, self.h, self.c * self.h);
        // `gz` with rows and critics swapped: `[n, c * h]`.
        let mut g2 = Vec::with_capacity(n * ch);
        for r in 0..n {
            for k in 0..c {
                g2.extend_from_slice(&gz[(k * n + r) * h..(k * n + r + 1) * h]);
            }
        }
        // The bias's and the action rows' gradients (by index) first, so
        // that `g2` then moves into the matmul's input without a copy.
        let mut ga = vec![0.0f32; self.slots * self.a * ch];
        let mut gb = vec![0.0f32; ch];
        for r in 0..n {
            let g = &g2[r * ch..(r + 1) * ch];
            for (s, v) in gb.iter_mut().zip(g) {
                *s += v;
            }
            for k in 0..c {
                for (j, aj) in acts.iter().enumerate().take(self.slots) {
                    if skip(j, k) {
                        continue;
                    }
                    let row = j * self.a + aj[r];
                    for (s, v) in ga[row * ch + k * h..row * ch + (k + 1) * h]
                        .iter_mut()
                        .zip(&g[k * h..(k + 1) * h])
                    {
                        *s += v;
                    }
                }
            }
        }
        let gt = Tensor::from_vec(g2, (n, ch), &Device::Cpu)?;
        // The dense rows' gradient, then the action rows'.
        let mut gw = mm_vec(&x.t()?, &gt, ga.len())?;
        gw.extend_from_slice(&ga);
        Ok((gw, gb))
    }

    /// The rows of the soft action slots `slots_of(k)` for each critic `k`,
    /// as a constant `[c, s*a, h]` (`s` slots per critic): a relaxed action
    /// `[c, n, s*a]` times it is its contribution to the pre-activations.
    pub(crate) fn soft_rows(&self, slots_of: impl Fn(usize) -> Vec<usize>) -> CResult<Tensor> {
        let (c, h, ch, a) = (self.c, self.h, self.c * self.h, self.a);
        let s = slots_of(0).len();
        let mut out = vec![0.0f32; c * s * a * h];
        read(self.w.as_tensor(), |w| {
            for k in 0..c {
                for (si, j) in slots_of(k).into_iter().enumerate() {
                    for i in 0..a {
                        let row = self.n_cont + j * a + i;
                        let o = ((k * s + si) * a + i) * h;
                        out[o..o + h].copy_from_slice(&w[row * ch + k * h..row * ch + (k + 1) * h]);
                    }
                }
            }
        })?;
        Tensor::from_vec(out, (c, s * a, h), &Device::Cpu)
    }

    /// For one critic (`c == 1`) seen by several actors: the
    /// pre-activations `[views.len(), n, h]` where view `v` leaves out the
    /// action of slot `views[v]` and takes every other slot's `acts[j][r]`;
    /// `base [n, h]` is the pre-activation without any action
    /// (`pre(x, &[], ..)`).
    pub(crate) fn pre_leaving_out(
        &self,
        base: &[f32],
        acts: &[Vec<usize>],
        views: &[usize],
    ) -> CResult<Vec<f32>> {
        if self.c != 1 {
            bail!("pre_leaving_out on {} critics, expected one", self.c)
        }
        let h = self.h;
        let n = base.len() / h;
        let mut out = Vec::with_capacity(views.len() * n * h);
        for _ in views {
            out.extend_from_slice(base);
        }
        read(self.w.as_tensor(), |w| {
            for (v, &skip) in views.iter().enumerate() {
                let ov = &mut out[v * n * h..(v + 1) * n * h];
                for (j, aj) in acts.iter().enumerate().take(self.slots) {
                    if j == skip {
                        continue;
                    }
                    for (r, o) in ov.chunks_exact_mut(h).enumerate() {
                        let row = (self.n_cont + j * self.a + aj[r]) * h;
                        for (y, wv) in o.iter_mut().zip(&w[row..row + h]) {
                            *y += wv;
                        }
                    }
                }
            }
        })?;
        Ok(out)
    }

    /// For one critic (`c == 1`): the rows of the action slots `slots`,
    /// `[slots.len(), a, h]` (what [`Wide::soft_rows`] gives for critics of
    /// their own).
    pub(crate) fn slot_rows(&self, slots: &[usize]) -> CResult<Tensor> {
        if self.c != 1 {
            bail!("slot_rows on {} critics, expected one", self.c)
        }
        let (h, a) = (self.h, self.a);
        let mut out = Vec::with_capacity(slots.len() * a * h);
        read(self.w.as_tensor(), |w| {
            for &j in slots {
                let row = (self.n_cont + j * a) * h;
                out.extend_from_slice(&w[row..row + a * h]);
            }
        })?;
        Tensor::from_vec(out, (slots.len(), a, h), &Device::Cpu)
    }

    fn params(&self, prefix: &str, out: &mut Vec<(String, Var)>) {
        out.push((format!("{prefix}.w"), self.w.clone()));
        out.push((format!("{prefix}.b"), self.b.clone()));
    }

    pub(crate) fn deep_clone(&self) -> CResult<Wide> {
        Ok(Wide {
            w: clone_var(&self.w)?,
            b: clone_var(&self.b)?,
            ..*self
        })
    }
}

/// `c` critics `Q(x, [d], a) -> [c, n, 1]`. With a demand layer (the
/// modified critic of the paper's Fig. 4) the demand input `d` passes a
/// parallel first layer whose output joins the state-action branch's before
/// the second hidden layer; without it `d` is expected inside `x`.
#[derive(Debug, Clone)]
pub(crate) struct SCritic {
    /// `l1` on `[x, a]`.
    pub(crate) first: Wide,
    /// The parallel demand layer on `d`.
    pub(crate) demand: Option<Wide>,
    /// `l2 ..`: the first of them takes `[h1, hd]`.
    pub(crate) rest: Vec<SLin>,
}

impl SCritic {
    /// From per-critic draws; `n_x` dense inputs, `slots` one-hot action inputs
    /// of `a` actions each.
    pub(crate) fn from_draws(
        per_critic: &[CriticDraw],
        n_x: usize,
        slots: usize,
        a: usize,
    ) -> CResult<SCritic> {
        let firsts: Vec<&Draw> = per_critic.iter().map(|c| &c.first).collect();
        let first = Wide::from_draws(&firsts, n_x, slots, a)?;
        let demand = match per_critic[0].demand {
            Some((ref w, ref b)) => {
                let ds: Vec<&Draw> = per_critic
                    .iter()
                    .filter_map(|c| c.demand.as_ref())
                    .collect();
                Some(Wide::from_draws(&ds, w.len() / b.len(), 0, a)?)
            }
            None => None,
        };
        let rest = (0..per_critic[0].rest.len())
            .map(|i| {
                let ds: Vec<&Draw> = per_critic.iter().map(|c| &c.rest[i]).collect();
                let n_out = ds[0].1.len();
                SLin::from_draws(&ds, ds[0].0.len() / n_out, n_out)
            })
            .collect::<CResult<_>>()?;
        Ok(SCritic {
            first,
            demand,
            rest,
        })
    }

    /// The values `[c, n, 1]` from the first layers' pre-activations `z [c,
    /// n, h]` and `zd [c, n, hd]` (ignored without a demand layer).
    pub(crate) fn forward_from(
        &self,
        z: &Tensor,
        zd: Option<&Tensor>,
        detach: bool,
    ) -> CResult<Tensor> {
        let mut h = z.relu()?;
        if let (Some(_), Some(zd)) = (&self.demand, zd) {
            h = Tensor::cat(&[&h, &zd.relu()?], 2)?;
        }
        let n = self.rest.len();
        for (i, l) in self.rest.iter().enumerate() {
            h = l.forward(&h, detach)?;
            if i + 1 < n {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// The demand layer's pre-activations `[c, n, hd]` as a tensor, or
    /// `None` without the layer.
    pub(crate) fn demand_pre(&self, d: &Tensor) -> CResult<Option<Vec<f32>>> {
        match &self.demand {
            Some(dl) => Ok(Some(dl.pre(d, &[], |_, _| true)?)),
            None => Ok(None),
        }
    }

    /// Values `[c, n]` with every weight constant (target values), no autograd.
    pub(crate) fn values(&self, x: &Tensor, d: &Tensor, acts: &[Vec<usize>]) -> CResult<Vec<f32>> {
        let n = x.dim(0)?;
        let z = self.first.pre(x, acts, |_, _| false)?;
        let zd = self.demand_pre(d)?;
        let (_, pres) = self.forward_keep(&z, zd.as_deref(), n)?;
        read(pres.last().expect("a critic has layers"), <[f32]>::to_vec)
    }

    /// The forward pass after the first layers, by hand: every layer's
    /// input (`[c, n, in]`, after the ReLU) and pre-activation.
    fn forward_keep(
        &self,
        z: &[f32],
        zd: Option<&[f32]>,
        n: usize,
    ) -> CResult<(Vec<Tensor>, Vec<Tensor>)> {
        let (c, h) = (self.first.c, self.first.h);
        let hd = match (&self.demand, zd) {
            (Some(dl), Some(_)) => dl.h,
            _ => 0,
        };
        let w0 = h + hd;
        // Every value written in order (no zeroed buffer first).
        let mut h0 = Vec::with_capacity(c * n * w0);
        for i in 0..c * n {
            h0.extend(z[i * h..(i + 1) * h].iter().map(|v| v.max(0.0)));
            if let (Some(zd), true) = (zd, hd > 0) {
                h0.extend(zd[i * hd..(i + 1) * hd].iter().map(|v| v.max(0.0)));
            }
        }
        let mut inputs = vec![Tensor::from_vec(h0, (c, n, w0), &Device::Cpu)?];
        let mut pres = Vec::with_capacity(self.rest.len());
        for (i, l) in self.rest.iter().enumerate() {
            let p = l.forward_plain(&inputs[i], false)?;
            if i + 1 < self.rest.len() {
                let a: Vec<f32> = read(&p, |p| p.iter().map(|v| v.max(0.0)).collect())?;
                inputs.push(Tensor::from_vec(a, (c, n, l.n_out), &Device::Cpu)?);
            }
            pres.push(p);
        }
        Ok((inputs, pres))
    }

    /// The squared error `sum_k mean_r (Q_k(r) - y_k(r))^2` of the critics
    /// on the first layers' pre-activations `z`, `zd` and its gradients,
    /// forward and backward by hand (no autograd): returns the loss, the
    /// gradients at `z` and `zd` (for [`Wide::grad`]), and every later
    /// layer's `(w, b)` gradients in order.
    #[allow(clippy::type_complexity)]
    pub(crate) fn sq_error_grads(
        &self,
        z: &[f32],
        zd: Option<&[f32]>,
        y: &[f32],
        n: usize,
    ) -> CResult<(f32, Vec<f32>, Option<Vec<f32>>, Vec<(Tensor, Vec<f32>)>)> {
        let (c, h) = (self.first.c, self.first.h);
        let (inputs, pres) = self.forward_keep(z, zd, n)?;
        let q = pres.last().expect("a critic has layers");
        let mut loss = 0.0f32;
        let g: Vec<f32> = read(q, |q| {
            q.iter()
                .zip(y)
                .map(|(q, y)| {
                    let e = q - y;
                    loss += e * e;
                    2.0 * e / n as f32
                })
                .collect()
        })?;
        let loss = loss / n as f32;
        // The gradient stays a tensor from layer to layer: the matmuls'
        // outputs are masked in place, never copied out and back.
        let mut g = Tensor::from_vec(g, q.shape(), &Device::Cpu)?;
        let mut out = Vec::with_capacity(self.rest.len());
        let mut g0 = None;
        for i in (0..self.rest.len()).rev() {
            let l = &self.rest[i];
            let no = l.n_out;
            let gw = mm(&inputs[i].transpose(1, 2)?, &g)?;
            let mut gb = vec![0.0f32; c * no];
            read(&g, |g| {
                for (gbk, gk) in gb.chunks_exact_mut(no).zip(g.chunks_exact(n * no)) {
                    for row in gk.chunks_exact(no) {
                        for (s, v) in gbk.iter_mut().zip(row) {
                            *s += v;
                        }
                    }
                }
            })?;
            out.push((gw, gb));
            let gin = mm(&g, &l.w.as_tensor().detach().transpose(1, 2)?)?;
            if i > 0 {
                read(&pres[i - 1], |pre| {
                    write_t(&gin, |gin| {
                        for (gv, &p) in gin.iter_mut().zip(pre) {
                            *gv = if p <= 0.0 { 0.0 } else { *gv };
                        }
                    })
                })??;
                g = gin;
            } else {
                g0 = Some(gin);
            }
        }
        out.reverse();
        let g0 = g0.expect("a critic has layers");
        let (_, _, w0) = g0.dims3()?;
        let hd = w0 - h;
        let mut gz = Vec::with_capacity(c * n * h);
        let mut gzd = zd.map(|_| Vec::with_capacity(c * n * hd));
        // The ReLU's derivative (0 at 0) on each first layer's share,
        // appended in order.
        let relu_back = |out: &mut Vec<f32>, pre: &[f32], g: &[f32]| {
            out.extend(
                pre.iter()
                    .zip(g)
                    .map(|(&p, &g)| if p > 0.0 { g } else { 0.0 }),
            );
        };
        read(&g0, |g0| {
            for (i, row) in g0.chunks_exact(w0).enumerate() {
                relu_back(&mut gz, &z[i * h..(i + 1) * h], &row[..h]);
                if let (Some(gzd), Some(zd)) = (gzd.as_mut(), zd) {
                    relu_back(gzd, &zd[i * hd..(i + 1) * hd], &row[h..]);
                }
            }
        })?;
        Ok((loss, gz, gzd, out))
    }

    /// The stacked variables: `{prefix}.l1`, `.demand`, `.l2 ..`.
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

    /// The optimizer's parts, in [`SCritic::params`] order.
    pub(crate) fn opt_parts(&self) -> Vec<(Var, Seg)> {
        let mut out = vec![
            (self.first.w.clone(), Seg::Cols(self.first.h)),
            (self.first.b.clone(), Seg::Cols(self.first.h)),
        ];
        if let Some(dl) = &self.demand {
            out.push((dl.w.clone(), Seg::Cols(dl.h)));
            out.push((dl.b.clone(), Seg::Cols(dl.h)));
        }
        for l in &self.rest {
            l.opt_parts(&mut out);
        }
        out
    }

    pub(crate) fn deep_clone(&self) -> CResult<SCritic> {
        Ok(SCritic {
            first: self.first.deep_clone()?,
            demand: self.demand.as_ref().map(Wide::deep_clone).transpose()?,
            rest: self
                .rest
                .iter()
                .map(SLin::deep_clone)
                .collect::<CResult<_>>()?,
        })
    }
}

/// `target <- tau * online + (1 - tau) * target`, pairwise, in place.
pub(crate) fn soft_update(
    online: &[(String, Var)],
    target: &[(String, Var)],
    tau: f64,
) -> CResult<()> {
    let tau = tau as f32;
    let kernel = soft_kernel();
    for ((_, o), (_, t)) in online.iter().zip(target) {
        read(o.as_tensor(), |ov| write(t, |tv| kernel(tv, ov, tau)))??;
    }
    Ok(())
}

type SoftKernel = fn(&mut [f32], &[f32], f32);

/// `t <- tau * o + (1 - tau) * t` element by element for this CPU (the same
/// two products and one sum per element at any vector width: no fused
/// multiply-add).
fn soft_kernel() -> SoftKernel {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked just above).
            return |t, o, tau| unsafe { soft_avx512(t, o, tau) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return |t, o, tau| unsafe { soft_avx2(t, o, tau) };
        }
    }
    soft_plain
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn soft_avx512(t: &mut [f32], o: &[f32], tau: f32) {
    soft_plain(t, o, tau)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn soft_avx2(t: &mut [f32], o: &[f32], tau: f32) {
    soft_plain(t, o, tau)
}

#[inline(always)]
fn soft_plain(t: &mut [f32], o: &[f32], tau: f32) {
    for (x, y) in t.iter_mut().zip(o) {
        *x = tau * y + (1.0 - tau) * *x;
    }
}

/// `target <- online`, pairwise.
pub(crate) fn hard_update(online: &[(String, Var)], target: &[(String, Var)]) -> CResult<()> {
    for ((_, o), (_, t)) in online.iter().zip(target) {
        t.set(o.as_tensor())?;
    }
    Ok(())
}

/// How a parameter's elements belong to the group's agents.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Seg {
    /// Agent `k` owns the `k`-th of `c` equal contiguous blocks.
    Blocks,
    /// Rows of `c*h` columns; agent `k` owns columns `k*h .. (k+1)*h`.
    Cols(usize),
}

/// A parameter's gradient for [`Adam::step`].
pub(crate) enum Grad<'a> {
    /// A tensor (from a `GradStore`).
    T(&'a Tensor),
    /// Values computed by hand.
    S(&'a [f32]),
    /// No gradient: zero.
    Zero,
}

/// Adam (weight decay 0) over a fixed, ordered list of parameters shared by
/// `agents` agents, each agent's gradient norm clipped separately (as one
/// optimizer per agent did). The moments sit in one buffer (`m`, `v`,
/// parameter `i` at `offs[i]`) so that checkpoints hold them exactly; the
/// step reads the gradients' storage and updates the parameters in place.
#[derive(Debug, Clone)]
pub(crate) struct Adam {
    pub(crate) name: String,
    pub(crate) vars: Vec<(Var, Seg)>,
    pub(crate) offs: Vec<usize>,
    pub(crate) agents: usize,
    pub(crate) m: Vec<f32>,
    pub(crate) v: Vec<f32>,
    pub(crate) t: u64,
    pub(crate) lr: f64,
    pub(crate) clip: f64,
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const EPS: f32 = 1e-8;

impl Adam {
    pub(crate) fn new(
        name: &str,
        vars: Vec<(Var, Seg)>,
        agents: usize,
        lr: f64,
        clip: f64,
    ) -> Adam {
        let mut offs = Vec::with_capacity(vars.len());
        let mut total = 0;
        for (v, _) in &vars {
            offs.push(total);
            total += v.elem_count();
        }
        Adam {
            name: name.to_string(),
            vars,
            offs,
            agents,
            m: vec![0.0; total],
            v: vec![0.0; total],
            t: 0,
            lr,
            clip,
        }
    }

    /// One step on `grads` (one per parameter, in order). Returns each
    /// agent's gradient norm before clipping.
    pub(crate) fn step(&mut self, grads: &[Grad]) -> CResult<Vec<f32>> {
        if grads.len() != self.vars.len() {
            bail!(
                "adam {}: {} gradients for {} parameters",
                self.name,
                grads.len(),
                self.vars.len()
            )
        }
        let c = self.agents;
        let with = |g: &Grad, f: &mut dyn FnMut(Option<&[f32]>)| -> CResult<()> {
            match g {
                Grad::T(t) => read(t, |s| f(Some(s))),
                Grad::S(s) => {
                    f(Some(s));
                    Ok(())
                }
                Grad::Zero => {
                    f(None);
                    Ok(())
                }
            }
        };
        let mut sq = vec![0.0f64; c];
        let mut local = vec![0.0f64; c];
        for (i, g) in grads.iter().enumerate() {
            let (var, seg) = &self.vars[i];
            let len = var.elem_count();
            local.iter_mut().for_each(|l| *l = 0.0);
            let mut bad = false;
            with(g, &mut |s| {
                if let Some(s) = s {
                    if s.len() != len {
                        bad = true;
                        return;
                    }
                    add_sq_norms(*seg, s, &mut local);
                }
            })?;
            if bad {
                bail!("adam {}: gradient {i} has the wrong size", self.name)
            }
            for (t, l) in sq.iter_mut().zip(&local) {
                *t += l;
            }
        }
        let norms: Vec<f64> = sq.iter().map(|s| s.sqrt()).collect();
        let scale: Vec<f32> = norms
            .iter()
            .map(|&n| {
                if self.clip > 0.0 && n > self.clip {
                    (self.clip / n) as f32
                } else {
                    1.0
                }
            })
            .collect();
        // Every agent's gradient scaled alike (one agent, or no clipping):
        // a parameter is then one run, whatever its segments (the update
        // is element by element).
        let uniform = scale.iter().all(|s| s.to_bits() == scale[0].to_bits());
        self.t += 1;
        let bc1 = 1.0 - BETA1.powi(self.t.min(i32::MAX as u64) as i32);
        let bc2 = 1.0 - BETA2.powi(self.t.min(i32::MAX as u64) as i32);
        let lr = self.lr as f32;
        // `lr * (m / bc1) / (sqrt(v / bc2) + eps)` with the bias corrections
        // folded into two constants (as PyTorch's Adam does): one square root
        // and one division per element.
        let k = AdamConsts {
            step: lr / bc1,
            inv_sqrt_bc2: 1.0 / bc2.sqrt(),
        };
        let kernel = adam_kernel();
        for (i, g) in grads.iter().enumerate() {
            let (var, seg) = &self.vars[i];
            let len = var.elem_count();
            let off = self.offs[i];
            let (m, v) = (&mut self.m[off..off + len], &mut self.v[off..off + len]);
            let mut res = Ok(());
            with(g, &mut |s| {
                res = write(var, |w| {
                    if uniform {
                        return kernel(&k, w, m, v, s, scale[0]);
                    }
                    for_runs(*seg, c, len, |ag, a, b| {
                        kernel(
                            &k,
                            &mut w[a..b],
                            &mut m[a..b],
                            &mut v[a..b],
                            s.map(|s| &s[a..b]),
                            scale[ag],
                        )
                    });
                });
            })?;
            res?;
        }
        Ok(norms.iter().map(|&n| n as f32).collect())
    }
}

/// `f(agent, start, end)` on each agent's run of a parameter of `len`
/// elements, in order.
fn for_runs(seg: Seg, c: usize, len: usize, mut f: impl FnMut(usize, usize, usize)) {
    match seg {
        Seg::Blocks => {
            let l = len / c;
            for k in 0..c {
                f(k, k * l, (k + 1) * l)
            }
        }
        Seg::Cols(h) => {
            for row in 0..len / (c * h) {
                for k in 0..c {
                    f(k, row * c * h + k * h, row * c * h + (k + 1) * h)
                }
            }
        }
    }
}

/// The sum of the squares (in `f64`) of a run, element by element in order.
#[inline(always)]
fn sq_sum(s: &[f32]) -> f64 {
    s.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>()
}

/// Adds to `local[k]` the sum of the squares of agent `k`'s runs of the
/// gradient `s`, each run summed in order from zero and the runs added in
/// order (the per-agent optimizers' sums, bit for bit). Each run's sum is
/// one chain of dependent additions, so runs are summed several at once
/// (independent chains side by side) where there are several: the
/// agents' blocks together, and the columns' runs eight at a time.
fn add_sq_norms(seg: Seg, s: &[f32], local: &mut [f64]) {
    let c = local.len();
    match seg {
        Seg::Blocks => {
            let l = s.len() / c;
            if c == 1 {
                local[0] += sq_sum(s);
                return;
            }
            let mut k0 = 0;
            while k0 < c {
                let w = (c - k0).min(4);
                let mut acc = [0.0f64; 4];
                for j in 0..l {
                    for (q, a) in acc.iter_mut().enumerate().take(w) {
                        let x = s[(k0 + q) * l + j] as f64;
                        *a += x * x;
                    }
                }
                for (q, a) in acc.iter().enumerate().take(w) {
                    local[k0 + q] += a;
                }
                k0 += w;
            }
        }
        Seg::Cols(h) => {
            const W: usize = 8;
            let runs = s.len() / h;
            let mut q = 0;
            while q + W <= runs {
                let blk = &s[q * h..(q + W) * h];
                let mut acc = [0.0f64; W];
                for j in 0..h {
                    for (l, a) in acc.iter_mut().enumerate() {
                        let x = blk[l * h + j] as f64;
                        *a += x * x;
                    }
                }
                for (l, a) in acc.iter().enumerate() {
                    local[(q + l) % c] += a;
                }
                q += W;
            }
            for q in q..runs {
                local[q % c] += sq_sum(&s[q * h..(q + 1) * h]);
            }
        }
    }
}

struct AdamConsts {
    /// `lr / bc1`.
    step: f32,
    /// `1 / sqrt(bc2)`.
    inv_sqrt_bc2: f32,
}

type AdamKernel = fn(&AdamConsts, &mut [f32], &mut [f32], &mut [f32], Option<&[f32]>, f32);

/// The Adam update of one run of parameters (`g = None` is a zero
/// gradient) for this CPU, chosen once a step. The arithmetic is the
/// per-tensor Adam's, element for element (no fused multiply-add), so
/// results are the same whatever the vector width.
fn adam_kernel() -> AdamKernel {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked just above).
            return |k, w, m, v, g, sc| unsafe { adam_avx512(k, w, m, v, g, sc) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return |k, w, m, v, g, sc| unsafe { adam_avx2(k, w, m, v, g, sc) };
        }
    }
    adam_plain
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn adam_avx512(
    k: &AdamConsts,
    w: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    g: Option<&[f32]>,
    sc: f32,
) {
    adam_plain(k, w, m, v, g, sc)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn adam_avx2(
    k: &AdamConsts,
    w: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    g: Option<&[f32]>,
    sc: f32,
) {
    adam_plain(k, w, m, v, g, sc)
}

#[inline(always)]
fn adam_plain(
    k: &AdamConsts,
    w: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    g: Option<&[f32]>,
    sc: f32,
) {
    let (step, inv_sqrt_bc2) = (k.step, k.inv_sqrt_bc2);
    // Moments below the smallest normal f32 are set to zero: a moment of a
    // parameter whose gradient stays zero decays (by 0.9 a step for `m`)
    // through the subnormal range, and arithmetic on subnormals costs the
    // CPU a microcode assist of about a hundred cycles each (it made Adam a
    // fifth of a critic step). The step such a moment gives, `lr * m /
    // (sqrt(v) + eps)` with `m < 1.2e-38`, is below 1e-33 and changes no
    // weight that is not itself that small.
    let flush = |x: f32| if x.abs() < f32::MIN_POSITIVE { 0.0 } else { x };
    let one = |w: &mut f32, m: &mut f32, v: &mut f32, g: f32| {
        let g = g * sc;
        *m = flush(BETA1 * *m + (1.0 - BETA1) * g);
        *v = flush(BETA2 * *v + (1.0 - BETA2) * g * g);
        *w -= step * *m / (v.sqrt() * inv_sqrt_bc2 + EPS);
    };
    match g {
        Some(g) => {
            for (((w, m), v), &g) in w.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                one(w, m, v, g)
            }
        }
        None => {
            for ((w, m), v) in w.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()) {
                one(w, m, v, 0.0)
            }
        }
    }
}

/// Standard Gumbel noise `-ln(-ln u)`, `n` values.
pub(crate) fn gumbel(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| gumbel_one(rng)).collect()
}

/// One standard Gumbel value.
pub(crate) fn gumbel_one(rng: &mut ChaCha8Rng) -> f32 {
    let u: f64 = rng.random_range(1e-12..1.0);
    (-(-u.ln()).ln()) as f32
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

/// One-hot rows from indices, in `shape` (whose last dimension is `a`).
pub(crate) fn one_hot_shaped(idx: &[usize], a: usize, shape: &[usize]) -> CResult<Tensor> {
    let mut v = vec![0.0f32; idx.len() * a];
    for (r, &i) in idx.iter().enumerate() {
        v[r * a + i] = 1.0;
    }
    Tensor::from_vec(v, shape, &Device::Cpu)
}

/// One-hot rows `[n, a]` from indices.
pub(crate) fn one_hot(idx: &[usize], a: usize) -> CResult<Tensor> {
    one_hot_shaped(idx, a, &[idx.len(), a])
}

/// The masked straight-through Gumbel-softmax of `logits [.., a]` (any
/// rank, rows in row-major order draw their noise in that order):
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
    st_gumbel_softmax_with(logits, mask_neg, temp, gumbel(logits.elem_count(), rng))
}

/// [`st_gumbel_softmax`] with the noise given (one value per logit, in
/// row-major order), for callers that draw it ahead.
pub(crate) fn st_gumbel_softmax_with(
    logits: &Tensor,
    mask_neg: &Tensor,
    temp: f64,
    noise: Vec<f32>,
) -> CResult<Tensor> {
    let dims = logits.dims().to_vec();
    let a = *dims.last().expect("logits have a last dimension");
    if noise.len() != logits.elem_count() {
        bail!(
            "gumbel noise of {} values for {} logits",
            noise.len(),
            logits.elem_count()
        )
    }
    let g = Tensor::from_vec(noise, dims.as_slice(), &Device::Cpu)?;
    let z = ((logits.add(mask_neg)?.add(&g))? / temp)?;
    // `softmax_last_dim` has no backward pass in candle-nn 0.11; this one does.
    let soft = candle_nn::ops::softmax(&z, dims.len() - 1)?;
    let idx: Vec<usize> = read(&z.contiguous()?, |zv| {
        zv.chunks(a)
            .map(|row| masked_argmax(row, |_| true))
            .collect()
    })?;
    let hard = one_hot_shaped(&idx, a, &dims)?;
    hard.sub(&soft.detach())?.add(&soft)
}

pub(crate) mod actor;

#[cfg(test)]
mod tests;
