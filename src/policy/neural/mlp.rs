//! The plain-Rust multilayer perceptron: Linear layers with ReLU between
//! them, weights stored transposed (`[in][out]`) so that one layer is a sum
//! of scaled weight rows (axpy form), which the compiler vectorises and which
//! skips the many zero inputs (one-hot features, ReLU outputs) for free.

/// One Linear layer, `y = W x + b`, with `W` kept transposed.
#[derive(Debug, Clone)]
pub(crate) struct Layer {
    pub(crate) n_in: usize,
    pub(crate) n_out: usize,
    /// `n_out` rounded up to a multiple of [`LANES`]: the row length of
    /// `wt` and the length of `bias`, zero past `n_out`.
    stride: usize,
    /// `wt[i * stride + o] = W[o][i]`.
    wt: Vec<f32>,
    bias: Vec<f32>,
}

/// Outputs of the smallest register block: 8 (one AVX register, two SSE).
const LANES: usize = 8;

impl Layer {
    /// Build from a weight in the PyTorch/candle layout `[out, in]`
    /// (row-major) and a bias `[out]`. Lengths are the caller's to check.
    pub(crate) fn from_out_in(n_out: usize, n_in: usize, weight: &[f32], bias: Vec<f32>) -> Layer {
        debug_assert_eq!(weight.len(), n_out * n_in);
        debug_assert_eq!(bias.len(), n_out);
        let stride = n_out.next_multiple_of(LANES);
        let mut wt = vec![0.0f32; n_in * stride];
        for o in 0..n_out {
            for i in 0..n_in {
                wt[i * stride + o] = weight[o * n_in + i];
            }
        }
        let mut bias = bias;
        bias.resize(stride, 0.0);
        Layer {
            n_in,
            n_out,
            stride,
            wt,
            bias,
        }
    }

    /// `y = W x + b` (`x.len() == n_in`, `y.len() == n_out`, `nz` at least
    /// `n_in` long, scratch). The nonzero inputs are listed first, without
    /// a branch per input (a branch on each one mispredicted about half the
    /// time on ReLU outputs); then the outputs go in blocks of `B`, and the
    /// rest in one block of a multiple of 8, each block held in registers
    /// across the listed inputs. Each output is `b + x_i w_i + ...` over the
    /// nonzero inputs in input order, whatever the blocks: zeros are
    /// skipped, not added.
    #[inline(always)]
    fn apply<const B: usize>(&self, x: &[f32], nz: &mut [u32], y: &mut [f32]) {
        let nz = nonzero(x, nz);
        let full = self.stride - self.stride % B;
        let mut o = 0;
        while o < full {
            self.block::<B>(x, nz, o, y);
            o += B;
        }
        // The rest, a multiple of LANES below B (B <= 64).
        match self.stride - full {
            0 => {}
            8 => self.block::<8>(x, nz, o, y),
            16 => self.block::<16>(x, nz, o, y),
            24 => self.block::<24>(x, nz, o, y),
            32 => self.block::<32>(x, nz, o, y),
            40 => self.block::<40>(x, nz, o, y),
            48 => self.block::<48>(x, nz, o, y),
            56 => self.block::<56>(x, nz, o, y),
            _ => {
                while o < self.stride {
                    self.block::<LANES>(x, nz, o, y);
                    o += LANES;
                }
            }
        }
    }

    /// Outputs `o .. o + N` (those below `n_out` stored into `y`) over the
    /// listed inputs `nz`, in registers.
    #[inline(always)]
    fn block<const N: usize>(&self, x: &[f32], nz: &[u32], o: usize, y: &mut [f32]) {
        let s = self.stride;
        let mut acc = [0.0f32; N];
        acc.copy_from_slice(&self.bias[o..o + N]);
        for &i in nz {
            let i = i as usize;
            let xi = x[i];
            let row = &self.wt[i * s + o..i * s + o + N];
            for (a, &w) in acc.iter_mut().zip(row) {
                *a += xi * w;
            }
        }
        let end = (o + N).min(self.n_out);
        y[o..end].copy_from_slice(&acc[..end - o]);
    }
}

/// The indices of `x`'s nonzero entries, in order, written into `out` (at
/// least `x.len()` long): every index is written, the count moves only past
/// a nonzero one.
#[inline(always)]
fn nonzero<'a>(x: &[f32], out: &'a mut [u32]) -> &'a [u32] {
    let out = &mut out[..x.len()];
    let mut n = 0;
    for (i, &xi) in x.iter().enumerate() {
        debug_assert!(n <= i);
        // SAFETY: n <= i (n grows by at most one an entry) and i <
        // x.len() == out.len(), so the slot is in bounds.
        unsafe { *out.get_unchecked_mut(n) = i as u32 };
        n += usize::from(xi != 0.0);
    }
    &out[..n]
}

/// Outputs per register block of [`Layer::apply`] in the portable path
/// (8 SSE registers).
const BLOCK: usize = 32;
/// The same with AVX: 8 registers of 8 lanes, i.e. 8 independent chains
/// of additions (with 4, the adds' latency, not their throughput, bounded
/// a hidden layer of 64).
const BLOCK_AVX: usize = 64;

#[inline(always)]
fn relu(v: &mut [f32]) {
    for x in v {
        *x = x.max(0.0);
    }
}

/// A chain of layers whose widths have been checked to chain.
#[derive(Debug, Clone)]
pub(crate) struct Mlp {
    pub(crate) layers: Vec<Layer>,
    /// The widest hidden layer (0 with a single layer).
    pub(crate) max_hidden: usize,
}

impl Mlp {
    pub(crate) fn new(layers: Vec<Layer>) -> Mlp {
        let n = layers.len();
        let max_hidden = layers[..n.saturating_sub(1)]
            .iter()
            .map(|l| l.n_out)
            .max()
            .unwrap_or(0);
        Mlp { layers, max_hidden }
    }

    #[cfg(test)]
    fn n_out(&self) -> usize {
        self.layers[self.layers.len() - 1].n_out
    }

    /// Scratch floats [`forward`](Mlp::forward) needs.
    pub(crate) fn scratch_len(&self) -> usize {
        2 * self.max_hidden
    }

    /// Scratch indices [`forward`](Mlp::forward) needs: the widest input.
    pub(crate) fn index_len(&self) -> usize {
        self.layers.iter().map(|l| l.n_in).max().unwrap_or(0)
    }

    /// Forward pass of `input` into `out` (`n_out`), ReLU between layers and
    /// none after the last. `tmp` holds at least `scratch_len()` floats and
    /// `nz` at least `index_len()` indices. Allocates nothing.
    ///
    /// On x86-64 CPUs with AVX the same code runs compiled for AVX (8 lanes
    /// instead of SSE2's 4). Every output element is the same sequence of
    /// separate multiplies and adds either way (no fused multiply-add, no
    /// reassociation), so both give bit-identical results.
    pub(crate) fn forward(&self, input: &[f32], out: &mut [f32], tmp: &mut [f32], nz: &mut [u32]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU supports AVX (checked just above).
            unsafe { self.forward_avx(input, out, tmp, nz) };
            return;
        }
        self.forward_portable(input, out, tmp, nz);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn forward_avx(&self, input: &[f32], out: &mut [f32], tmp: &mut [f32], nz: &mut [u32]) {
        self.forward_blocks::<BLOCK_AVX>(input, out, tmp, nz);
    }

    /// The forward pass for the baseline target features.
    fn forward_portable(&self, input: &[f32], out: &mut [f32], tmp: &mut [f32], nz: &mut [u32]) {
        self.forward_blocks::<BLOCK>(input, out, tmp, nz);
    }

    /// The forward pass, outputs in blocks of `B`.
    #[inline(always)]
    fn forward_blocks<const B: usize>(
        &self,
        input: &[f32],
        out: &mut [f32],
        tmp: &mut [f32],
        nz: &mut [u32],
    ) {
        let n = self.layers.len();
        if n == 1 {
            self.layers[0].apply::<B>(input, nz, out);
            return;
        }
        let (a, b) = tmp[..2 * self.max_hidden].split_at_mut(self.max_hidden);
        let first = &self.layers[0];
        first.apply::<B>(input, nz, &mut a[..first.n_out]);
        relu(&mut a[..first.n_out]);
        // After layer i (0-based) the activation is in `a` for even i, `b` for odd.
        for i in 1..n - 1 {
            let layer = &self.layers[i];
            if i % 2 == 1 {
                layer.apply::<B>(&a[..layer.n_in], nz, &mut b[..layer.n_out]);
                relu(&mut b[..layer.n_out]);
            } else {
                layer.apply::<B>(&b[..layer.n_in], nz, &mut a[..layer.n_out]);
                relu(&mut a[..layer.n_out]);
            }
        }
        let last = &self.layers[n - 1];
        let x = if (n - 2).is_multiple_of(2) {
            &a[..last.n_in]
        } else {
            &b[..last.n_in]
        };
        last.apply::<B>(x, nz, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The network of `(n_out, n_in, weight [out, in], bias)` layers.
    fn mlp_of(layers: &[(usize, usize, Vec<f32>, Vec<f32>)]) -> Mlp {
        Mlp::new(
            layers
                .iter()
                .map(|(o, i, w, b)| Layer::from_out_in(*o, *i, w, b.clone()))
                .collect(),
        )
    }

    /// The textbook matrix-vector product, for comparison.
    fn naive(weights: &[(usize, usize, Vec<f32>, Vec<f32>)], x: &[f32]) -> Vec<f32> {
        let mut v = x.to_vec();
        for (k, (o, i, w, b)) in weights.iter().enumerate() {
            let mut y = vec![0.0f32; *o];
            for r in 0..*o {
                let mut s = b[r];
                for c in 0..*i {
                    s += w[r * i + c] * v[c];
                }
                y[r] = if k + 1 < weights.len() { s.max(0.0) } else { s };
            }
            v = y;
        }
        v
    }

    fn case(sizes: &[usize]) {
        let mut weights = Vec::new();
        let mut t = 0.37f32;
        let mut next = || {
            t = (t * 7.31 + 0.113).fract();
            t - 0.5
        };
        for w in sizes.windows(2) {
            let (i, o) = (w[0], w[1]);
            let wt: Vec<f32> = (0..o * i).map(|_| next()).collect();
            let b: Vec<f32> = (0..o).map(|_| next()).collect();
            weights.push((o, i, wt, b));
        }
        let mlp = mlp_of(&weights);
        let x: Vec<f32> = (0..sizes[0])
            .map(|k| if k % 3 == 0 { 0.0 } else { next() })
            .collect();
        let want = naive(&weights, &x);
        let mut out = vec![0.0f32; mlp.n_out()];
        let mut tmp = vec![0.0f32; mlp.scratch_len()];
        let mut nz = vec![0u32; mlp.index_len()];
        mlp.forward(&x, &mut out, &mut tmp, &mut nz);
        for (a, b) in out.iter().zip(&want) {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "{out:?} vs {want:?}"
            );
        }
    }

    #[test]
    fn the_avx_path_is_bit_identical_to_the_portable_one() {
        let sizes = [57usize, 64, 64, 17];
        let mut t = 0.61f32;
        let mut next = || {
            t = (t * 5.17 + 0.291).fract();
            t - 0.5
        };
        let layers: Vec<Layer> = sizes
            .windows(2)
            .map(|w| {
                let wt: Vec<f32> = (0..w[0] * w[1]).map(|_| next()).collect();
                let b: Vec<f32> = (0..w[1]).map(|_| next()).collect();
                Layer::from_out_in(w[1], w[0], &wt, b)
            })
            .collect();
        let mlp = Mlp::new(layers);
        let x: Vec<f32> = (0..57).map(|_| next() * 3.0).collect();
        let mut a = vec![0.0f32; 17];
        let mut b = vec![0.0f32; 17];
        let mut tmp = vec![0.0f32; mlp.scratch_len()];
        let mut nz = vec![0u32; mlp.index_len()];
        mlp.forward(&x, &mut a, &mut tmp, &mut nz);
        mlp.forward_portable(&x, &mut b, &mut tmp, &mut nz);
        assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }

    /// The documented order, in scalar code: each output is its bias plus
    /// `x_i * w_i` over the nonzero inputs, in input order.
    fn in_input_order(layers: &[(usize, usize, Vec<f32>, Vec<f32>)], x: &[f32]) -> Vec<f32> {
        let mut v = x.to_vec();
        for (k, (o, i, w, b)) in layers.iter().enumerate() {
            let mut y = b.clone();
            for (r, yr) in y.iter_mut().enumerate() {
                for c in 0..*i {
                    if v[c] != 0.0 {
                        *yr += v[c] * w[r * i + c];
                    }
                }
            }
            if k + 1 < layers.len() {
                y.iter_mut().for_each(|a| *a = a.max(0.0));
            }
            debug_assert_eq!(y.len(), *o);
            v = y;
        }
        v
    }

    /// Bit for bit, on widths that fill the blocks of both paths and leave
    /// every kind of rest (8 to 56 outputs past the full blocks of 32 and
    /// of 64, and widths that are no multiple of 8), with weights of magnitudes from 1e-3 to 1e3 (so that any
    /// other order of the sums would show in the last bits) and inputs with
    /// zeros of both signs.
    #[test]
    fn every_output_is_summed_in_input_order_to_the_bit() {
        for sizes in [
            &[57usize, 64, 64, 17][..],
            &[130, 71, 64, 17],
            &[9, 200, 33, 5],
            &[300, 7],
            &[12, 16, 30, 47, 56, 120, 100, 1],
        ] {
            let mut t = 0.29f32;
            let mut next = || {
                t = (t * 9.13 + 0.377).fract();
                t
            };
            let layers: Vec<(usize, usize, Vec<f32>, Vec<f32>)> = sizes
                .windows(2)
                .map(|w| {
                    let (i, o) = (w[0], w[1]);
                    let mut draw = || (next() - 0.5) * 10f32.powf(6.0 * next() - 3.0);
                    let wt: Vec<f32> = (0..o * i).map(|_| draw()).collect();
                    let b: Vec<f32> = (0..o).map(|_| draw()).collect();
                    (o, i, wt, b)
                })
                .collect();
            let mlp = mlp_of(&layers);
            let x: Vec<f32> = (0..sizes[0])
                .map(|k| match k % 4 {
                    0 => 0.0,
                    1 => -0.0,
                    _ => next() * 4.0 - 2.0,
                })
                .collect();
            let want: Vec<u32> = in_input_order(&layers, &x)
                .iter()
                .map(|v| v.to_bits())
                .collect();
            let n_out = *sizes.last().unwrap();
            let mut tmp = vec![0.0f32; mlp.scratch_len()];
            let mut nz = vec![0u32; mlp.index_len()];
            let mut a = vec![0.0f32; n_out];
            let mut b = vec![0.0f32; n_out];
            mlp.forward(&x, &mut a, &mut tmp, &mut nz);
            mlp.forward_portable(&x, &mut b, &mut tmp, &mut nz);
            assert_eq!(
                a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want,
                "{sizes:?}"
            );
            assert_eq!(
                b.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want,
                "{sizes:?}"
            );
        }
    }

    #[test]
    fn forward_matches_the_naive_product_for_every_depth() {
        case(&[5, 3]);
        case(&[5, 7, 3]);
        case(&[20, 64, 64, 12]);
        case(&[9, 4, 11, 6, 2]);
        case(&[3, 8, 2, 8, 2, 5]);
    }
}
