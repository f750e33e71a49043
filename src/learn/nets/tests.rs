//! The batched networks against per-agent references: forward, backward,
//! the first layer's hand-written backward, and the fused Adam against the
//! per-tensor Adam it replaced.

use super::*;
use rand::SeedableRng;

fn randv(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

fn close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + y.abs()),
            "{what}[{i}]: {x} vs {y}"
        );
    }
}

/// Agent `k`'s per-agent reference on candle: `relu(x W^T + b)` layers, the
/// PyTorch layout the per-agent networks used.
fn reference_mlp(draws: &[Draw], x: &Tensor) -> (Tensor, Vec<Var>) {
    let mut vars = Vec::new();
    let mut h = x.clone();
    for (i, (w, b)) in draws.iter().enumerate() {
        let n_out = b.len();
        let n_in = w.len() / n_out;
        let wv = Var::from_vec(w.clone(), (n_out, n_in), &Device::Cpu).unwrap();
        let bv = Var::from_vec(b.clone(), n_out, &Device::Cpu).unwrap();
        h = h
            .matmul(&wv.as_tensor().t().unwrap())
            .unwrap()
            .broadcast_add(bv.as_tensor())
            .unwrap();
        if i + 1 < draws.len() {
            h = h.relu().unwrap();
        }
        vars.push(wv);
        vars.push(bv);
    }
    (h, vars)
}

#[test]
fn stacked_mlp_forward_and_backward_equal_per_agent_networks() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (c, n, ni, no) = (3, 7, 6, 4);
    let draws: Vec<Vec<Draw>> = (0..c)
        .map(|_| draw_mlp(ni, &[8, 5], no, &mut rng))
        .collect();
    let m = SMlp::from_draws(&draws).unwrap();
    let xs: Vec<Vec<f32>> = (0..c).map(|_| randv(n * ni, &mut rng)).collect();
    let coef: Vec<f32> = randv(c * n * no, &mut rng);
    let x3 = Tensor::from_vec(xs.concat(), (c, n, ni), &Device::Cpu).unwrap();
    let y = m.forward(&x3, false).unwrap();
    let ct = Tensor::from_vec(coef.clone(), (c, n, no), &Device::Cpu).unwrap();
    let grads = y.mul(&ct).unwrap().sum_all().unwrap().backward().unwrap();
    let yv = values(&Var::from_tensor(&y).unwrap()).unwrap();
    for k in 0..c {
        let xk = Tensor::from_vec(xs[k].clone(), (n, ni), &Device::Cpu).unwrap();
        let (yr, vars) = reference_mlp(&draws[k], &xk);
        let yr_v = yr.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        close(&yv[k * n * no..(k + 1) * n * no], &yr_v, 1e-5, "forward");
        // The light path agrees row by row.
        for r in 0..n {
            let one = m.forward_one(k, &xs[k][r * ni..(r + 1) * ni]).unwrap();
            close(&one, &yr_v[r * no..(r + 1) * no], 1e-5, "forward_one");
        }
        let ck = Tensor::from_vec(
            coef[k * n * no..(k + 1) * n * no].to_vec(),
            (n, no),
            &Device::Cpu,
        )
        .unwrap();
        let gr = yr.mul(&ck).unwrap().sum_all().unwrap().backward().unwrap();
        // Export gives back the draws; gradients of the stacks, sliced and
        // transposed, equal the reference's.
        let exported = m.export(k, "p").unwrap();
        for (li, l) in m.layers.iter().enumerate() {
            let (w, b) = l.export(k).unwrap();
            assert_eq!((w.clone(), b.clone()), draws[k][li].clone());
            assert_eq!(values(&exported[2 * li].1).unwrap(), w);
            let gw = grads.get(l.w.as_tensor()).unwrap();
            let gw = gw
                .get(k)
                .unwrap()
                .t()
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let gwr = gr
                .get(vars[2 * li].as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            close(&gw, &gwr, 1e-4, "weight gradient");
            let gb = grads
                .get(l.b.as_tensor())
                .unwrap()
                .get(k)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let gbr = gr
                .get(vars[2 * li + 1].as_tensor())
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            close(&gb, &gbr, 1e-4, "bias gradient");
        }
    }
    // Import is export's inverse.
    let (w, _) = m.layers[1].export(2).unwrap();
    let w2: Vec<f32> = w.iter().map(|x| x + 1.0).collect();
    assert!(m.import(2, "l2.weight", &w2).unwrap());
    assert_eq!(m.layers[1].export(2).unwrap().0, w2);
    assert!(!m.import(2, "l9.weight", &w2).unwrap());
}

#[test]
fn wide_first_layer_equals_the_one_hot_matmul_and_its_gradient() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (c, n, n_cont, slots, a, h) = (2, 9, 5, 2, 3, 4);
    let n_in = n_cont + slots * a;
    let draws: Vec<Draw> = (0..c).map(|_| draw_linear(n_in, h, &mut rng)).collect();
    let refs: Vec<&Draw> = draws.iter().collect();
    let wide = Wide::from_draws(&refs, n_cont, slots, a).unwrap();
    let x = randv(n * n_cont, &mut rng);
    let xt = Tensor::from_vec(x.clone(), (n, n_cont), &Device::Cpu).unwrap();
    let acts: Vec<Vec<usize>> = (0..slots)
        .map(|_| (0..n).map(|_| rng.random_range(0..a)).collect())
        .collect();
    let gz = randv(c * n * h, &mut rng);
    let pre = wide.pre(&xt, &acts, |_, _| false).unwrap();
    let (gw, gb) = wide.grad(&xt, &acts, |_, _| false, &gz).unwrap();
    // The per-critic reference: [x, one-hot a_0, one-hot a_1] W_k^T + b_k.
    let mut xa = Vec::new();
    for r in 0..n {
        xa.extend_from_slice(&x[r * n_cont..(r + 1) * n_cont]);
        for aj in &acts {
            let mut oh = vec![0.0f32; a];
            oh[aj[r]] = 1.0;
            xa.extend(oh);
        }
    }
    let xat = Tensor::from_vec(xa, (n, n_in), &Device::Cpu).unwrap();
    for k in 0..c {
        let w = Var::from_vec(draws[k].0.clone(), (h, n_in), &Device::Cpu).unwrap();
        let b = Var::from_vec(draws[k].1.clone(), h, &Device::Cpu).unwrap();
        let z = xat
            .matmul(&w.as_tensor().t().unwrap())
            .unwrap()
            .broadcast_add(b.as_tensor())
            .unwrap();
        let zr = z.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        close(
            &pre[k * n * h..(k + 1) * n * h],
            &zr,
            1e-5,
            "pre-activations",
        );
        let g = Tensor::from_vec(
            gz[k * n * h..(k + 1) * n * h].to_vec(),
            (n, h),
            &Device::Cpu,
        )
        .unwrap();
        let grads = z.mul(&g).unwrap().sum_all().unwrap().backward().unwrap();
        let gwr = grads.get(w.as_tensor()).unwrap().to_vec2::<f32>().unwrap();
        for (j, row) in gwr.iter().enumerate() {
            for (i, &v) in row.iter().enumerate() {
                let mine = gw[i * c * h + k * h + j];
                assert!(
                    (mine - v).abs() < 1e-4,
                    "weight gradient ({k}, {j}, {i}): {mine} vs {v}"
                );
            }
        }
        let gbr = grads.get(b.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
        close(&gb[k * h..(k + 1) * h], &gbr, 1e-4, "bias gradient");
    }
    // Leaving out critic k's own slot and adding it back through the soft
    // rows (the actor's path) gives the same pre-activations.
    let part = wide.pre(&xt, &acts, |j, k| j == k).unwrap();
    let soft = wide.soft_rows(|k| vec![k]).unwrap();
    let own: Vec<usize> = (0..c).flat_map(|k| acts[k].clone()).collect();
    let oh = one_hot_shaped(&own, a, &[c, n, a]).unwrap();
    let z = Tensor::from_vec(part, (c, n, h), &Device::Cpu)
        .unwrap()
        .add(&oh.matmul(&soft).unwrap())
        .unwrap();
    close(
        &z.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        &pre,
        1e-5,
        "soft slots",
    );
}

/// The per-tensor Adam the fused one replaced (one per agent), on plain
/// values, in the textbook form.
struct OldAdam {
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    t: u64,
    lr: f64,
    clip: f64,
}

impl OldAdam {
    fn step(&mut self, w: &mut [Vec<f32>], gs: &[Vec<f32>]) {
        let mut sq = 0.0f64;
        for g in gs {
            sq += g.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>();
        }
        let norm = sq.sqrt();
        let scale = if self.clip > 0.0 && norm > self.clip {
            (self.clip / norm) as f32
        } else {
            1.0
        };
        self.t += 1;
        let bc1 = 1.0 - BETA1.powi(self.t as i32);
        let bc2 = 1.0 - BETA2.powi(self.t as i32);
        let lr = self.lr as f32;
        // The textbook form (the fused one folds the bias corrections into
        // two constants: equal up to rounding).
        for (i, wi) in w.iter_mut().enumerate() {
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            for (k, wk) in wi.iter_mut().enumerate() {
                let g = gs[i][k] * scale;
                m[k] = BETA1 * m[k] + (1.0 - BETA1) * g;
                v[k] = BETA2 * v[k] + (1.0 - BETA2) * g * g;
                let mh = m[k] / bc1;
                let vh = v[k] / bc2;
                *wk -= lr * mh / (vh.sqrt() + EPS);
            }
        }
    }
}

#[test]
fn fused_adam_equals_one_per_tensor_adam_per_agent() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (c, h, n_in) = (2usize, 3usize, 4usize);
    // A wide layer (columns per agent) and a stacked one (blocks per agent).
    let wd: Vec<Draw> = (0..c).map(|_| draw_linear(n_in, h, &mut rng)).collect();
    let wide = Wide::from_draws(&wd.iter().collect::<Vec<_>>(), n_in, 0, 1).unwrap();
    let sd: Vec<Draw> = (0..c).map(|_| draw_linear(h, 2, &mut rng)).collect();
    let lin = SLin::from_draws(&sd.iter().collect::<Vec<_>>(), h, 2).unwrap();
    let parts = vec![
        (wide.w.clone(), Seg::Cols(h)),
        (wide.b.clone(), Seg::Cols(h)),
        (lin.w.clone(), Seg::Blocks),
        (lin.b.clone(), Seg::Blocks),
    ];
    let mut fused = Adam::new("t", parts, c, 0.01, 0.8);
    // Agent k's tensors in the fused layout's element order.
    let agent_slices = |vals: &[Vec<f32>], k: usize| -> Vec<Vec<f32>> {
        let cols = |v: &[f32]| -> Vec<f32> {
            v.chunks(c * h)
                .flat_map(|row| row[k * h..(k + 1) * h].to_vec())
                .collect()
        };
        let blk = |v: &[f32]| -> Vec<f32> {
            let l = v.len() / c;
            v[k * l..(k + 1) * l].to_vec()
        };
        vec![cols(&vals[0]), cols(&vals[1]), blk(&vals[2]), blk(&vals[3])]
    };
    let now =
        |f: &Adam| -> Vec<Vec<f32>> { f.vars.iter().map(|(v, _)| values(v).unwrap()).collect() };
    let start = now(&fused);
    let mut old: Vec<(OldAdam, Vec<Vec<f32>>)> = (0..c)
        .map(|k| {
            let w = agent_slices(&start, k);
            let z = w.iter().map(|t| vec![0.0; t.len()]).collect::<Vec<_>>();
            (
                OldAdam {
                    m: z.clone(),
                    v: z,
                    t: 0,
                    lr: 0.01,
                    clip: 0.8,
                },
                w,
            )
        })
        .collect();
    for step in 0..4 {
        // Agent 1's gradients are large (clipped), agent 0's small.
        let gs: Vec<Vec<f32>> = fused
            .vars
            .iter()
            .map(|(v, _)| randv(v.elem_count(), &mut rng))
            .map(|g| g.iter().map(|x| x * 0.1).collect())
            .collect();
        let mut gs_scaled = gs.clone();
        for (i, g) in gs_scaled.iter_mut().enumerate() {
            let seg = fused.vars[i].1;
            let len = g.len();
            for (e, x) in g.iter_mut().enumerate() {
                let k = match seg {
                    Seg::Blocks => e / (len / c),
                    Seg::Cols(h) => (e % (c * h)) / h,
                };
                if k == 1 {
                    *x *= 40.0;
                }
            }
        }
        if step == 2 {
            // A parameter without a gradient counts as zero.
            gs_scaled[3].iter_mut().for_each(|x| *x = 0.0);
        }
        let mut grads: Vec<Grad> = gs_scaled.iter().map(|g| Grad::S(g)).collect();
        if step == 2 {
            grads[3] = Grad::Zero;
        }
        let norms = fused.step(&grads).unwrap();
        assert!(
            norms[1] > 0.8 && norms[0] < 0.8,
            "one agent clipped: {norms:?}"
        );
        for (k, (opt, w)) in old.iter_mut().enumerate() {
            opt.step(w, &agent_slices(&gs_scaled, k));
        }
        let got = now(&fused);
        for (k, (_, w)) in old.iter().enumerate() {
            for (gt, wt) in agent_slices(&got, k).iter().zip(w) {
                for (x, y) in gt.iter().zip(wt) {
                    assert!(
                        (x - y).abs() <= 1e-6 * (1.0 + y.abs()),
                        "agent {k} after step {step}: {x} against {y}"
                    );
                }
            }
        }
    }
}

#[test]
fn gumbel_softmax_never_picks_a_masked_action_and_passes_gradient() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (c, n, a) = (2, 10, 5);
    let draws: Vec<Vec<Draw>> = (0..c).map(|_| draw_mlp(4, &[8], a, &mut rng)).collect();
    let mlp = SMlp::from_draws(&draws).unwrap();
    let x = Tensor::from_vec(
        (0..c * n * 4)
            .map(|i| (i as f32 * 0.37).sin())
            .collect::<Vec<_>>(),
        (c, n, 4),
        &Device::Cpu,
    )
    .unwrap();
    let mut mneg = vec![0.0f32; c * n * a];
    for r in 0..c * n {
        for j in 0..a {
            if (r + j) % 3 == 0 && j != a - 1 {
                mneg[r * a + j] = MASK_NEG;
            }
        }
    }
    let mt = Tensor::from_vec(mneg.clone(), (c, n, a), &Device::Cpu).unwrap();
    for _ in 0..50 {
        let y = st_gumbel_softmax(&mlp.forward(&x, false).unwrap(), &mt, 1.0, &mut rng).unwrap();
        let yv = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (r, row) in yv.chunks(a).enumerate() {
            let i = masked_argmax(row, |_| true);
            assert_eq!(mneg[r * a + i], 0.0, "row {r} picked masked {i}");
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-4);
        }
    }
    let y = st_gumbel_softmax(&mlp.forward(&x, false).unwrap(), &mt, 1.0, &mut rng).unwrap();
    let w = Tensor::from_vec(
        (0..c * n * a).map(|i| i as f32).collect::<Vec<_>>(),
        (c, n, a),
        &Device::Cpu,
    )
    .unwrap();
    let grads = y.mul(&w).unwrap().sum_all().unwrap().backward().unwrap();
    let g = grads.get(mlp.layers[0].w.as_tensor()).unwrap();
    for k in 0..c {
        let gn: f32 = g
            .get(k)
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(gn > 0.0, "no gradient reached agent {k}'s first layer");
    }
}

#[test]
fn adam_reduces_a_quadratic_and_soft_updates_move_targets() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let l = SLin::from_draws(&[&draw_linear(3, 1, &mut rng)], 3, 1).unwrap();
    let x = Tensor::from_vec(
        vec![1.0f32, 2.0, -1.0, 0.5, 0.0, 1.0],
        (1, 2, 3),
        &Device::Cpu,
    )
    .unwrap();
    let y = Tensor::from_vec(vec![3.0f32, -1.0], (1, 2, 1), &Device::Cpu).unwrap();
    let mut parts = Vec::new();
    l.opt_parts(&mut parts);
    let mut opt = Adam::new("t", parts.clone(), 1, 0.05, 0.5);
    let loss = |l: &SLin| {
        l.forward(&x, false)
            .unwrap()
            .sub(&y)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap()
    };
    let loss0: f32 = loss(&l).to_scalar().unwrap();
    let target = l.deep_clone().unwrap();
    for _ in 0..200 {
        let g = loss(&l).backward().unwrap();
        let gs: Vec<Grad> = parts
            .iter()
            .map(|(v, _)| g.get(v.as_tensor()).map_or(Grad::Zero, Grad::T))
            .collect();
        opt.step(&gs).unwrap();
    }
    let loss1: f32 = loss(&l).to_scalar().unwrap();
    assert!(loss1 < 0.01 * loss0, "{loss0} -> {loss1}");
    let (mut on, mut tg) = (Vec::new(), Vec::new());
    l.params("o", &mut on);
    target.params("t", &mut tg);
    let before = values(&tg[0].1).unwrap();
    soft_update(&on, &tg, 0.25).unwrap();
    let (o, t) = (values(&on[0].1).unwrap(), values(&tg[0].1).unwrap());
    for i in 0..3 {
        assert!((t[i] - (0.25 * o[i] + 0.75 * before[i])).abs() < 1e-6);
    }
    hard_update(&on, &tg).unwrap();
    assert_eq!(values(&tg[1].1).unwrap(), values(&on[1].1).unwrap());
}

/// `mm` gives candle's `matmul` bit for bit on every layout the update
/// hands it: plain and batched, transposed views, narrowed views (an
/// offset into the buffer), a batch-invariant right side (the folded call),
/// inner sizes across gemm's depth blocks; and goes through candle's matmul
/// (keeping the gradient) for tensors autograd tracks.
#[test]
fn mm_is_candles_matmul_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let cpu = &Device::Cpu;
    let bits = |t: &Tensor| read(t, |v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>()).unwrap();
    let same = |a: &Tensor, b: &Tensor, what: &str| {
        let want = a.matmul(b).unwrap();
        let got = mm(a, b).unwrap();
        assert_eq!(got.dims(), want.dims(), "{what}: shape");
        let want = want.contiguous().unwrap();
        assert_eq!(bits(&got), bits(&want), "{what}");
        assert!(
            !got.track_op(),
            "{what}: untracked inputs, untracked result"
        );
        // The same product as a `Vec`, with the room asked for after it.
        let v = mm_vec(a, b, 5).unwrap();
        let v_bits: Vec<u32> = v.iter().map(|x| x.to_bits()).collect();
        assert_eq!(v_bits, bits(&want), "{what}: mm_vec");
        assert!(v.capacity() >= v.len() + 5, "{what}: mm_vec's reserve");
    };
    for &(m, k, n) in &[
        (1, 1, 1),
        (128, 64, 1),
        (1, 64, 64),
        (128, 116, 192),
        (128, 64, 64),
        (7, 300, 13),
        (128, 571, 192),
        (3, 1500, 5),
    ] {
        let a = Tensor::from_vec(randv(m * k, &mut rng), (m, k), cpu).unwrap();
        let b = Tensor::from_vec(randv(k * n, &mut rng), (k, n), cpu).unwrap();
        same(&a, &b, &format!("{m}x{k} @ {k}x{n}"));
        let at = Tensor::from_vec(randv(m * k, &mut rng), (k, m), cpu).unwrap();
        same(&at.t().unwrap(), &b, "transposed lhs");
        let bt = Tensor::from_vec(randv(k * n, &mut rng), (n, k), cpu).unwrap();
        same(&a, &bt.t().unwrap(), "transposed rhs");
        let wide = Tensor::from_vec(randv((k + 3) * n, &mut rng), (k + 3, n), cpu).unwrap();
        same(
            &a,
            &wide.narrow(0, 2, k).unwrap(),
            "narrowed rhs (an offset)",
        );
        for c in [1, 2, 3] {
            let a3 = Tensor::from_vec(randv(c * m * k, &mut rng), (c, m, k), cpu).unwrap();
            let b3 = Tensor::from_vec(randv(c * k * n, &mut rng), (c, k, n), cpu).unwrap();
            same(&a3, &b3, &format!("batched {c}"));
            same(
                &a3,
                &b3.transpose(1, 2)
                    .unwrap()
                    .contiguous()
                    .unwrap()
                    .transpose(1, 2)
                    .unwrap(),
                "batched, transposed rhs",
            );
            let at3 = Tensor::from_vec(randv(c * m * k, &mut rng), (c, k, m), cpu).unwrap();
            same(
                &at3.transpose(1, 2).unwrap(),
                &b3,
                "batched, transposed lhs",
            );
            same(
                &a3,
                &b.unsqueeze(0).unwrap().broadcast_as((c, k, n)).unwrap(),
                "batch-invariant rhs",
            );
        }
    }
    // Tracked: candle's own matmul, whose gradient reaches the variable.
    let w = Var::from_vec(randv(12, &mut rng), (3, 4), cpu).unwrap();
    let x = Tensor::from_vec(randv(6, &mut rng), (2, 3), cpu).unwrap();
    let y = mm(&x, w.as_tensor()).unwrap();
    assert!(y.track_op());
    let g = y.sum_all().unwrap().backward().unwrap();
    assert!(g.get(w.as_tensor()).is_some());
    // `mm_vec` on tracked inputs: candle's product, read out with its
    // reserve.
    let v = mm_vec(&x, w.as_tensor(), 3).unwrap();
    let v_bits: Vec<u32> = v.iter().map(|x| x.to_bits()).collect();
    assert_eq!(v_bits, bits(&y), "tracked: mm_vec");
    assert!(v.capacity() >= v.len() + 3, "tracked: mm_vec's reserve");
}

/// `exp0` is `exp`, bit for bit, around and below the underflow to zero,
/// at the infinities and on NaN.
#[test]
fn exp0_is_exp() {
    // Every 97th f32 from -120 up to -0, then from +0 up to 5.
    let negative = ((-0.0f32).to_bits()..=(-120.0f32).to_bits()).step_by(97);
    let positive = (0..=5.0f32.to_bits()).step_by(97);
    for x in negative.chain(positive).map(f32::from_bits) {
        assert_eq!(exp0(x).to_bits(), x.exp().to_bits(), "{x}");
    }
    for x in [
        f32::NEG_INFINITY,
        -1e9,
        -1e30,
        f32::MIN,
        -104.0,
        -103.97,
        f32::INFINITY,
    ] {
        assert_eq!(exp0(x).to_bits(), x.exp().to_bits(), "{x}");
    }
    assert!(exp0(f32::NAN).is_nan());
}
