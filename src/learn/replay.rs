//! The replay: one record per decision epoch, in a ring. A record holds what
//! every algorithm needs: the global state `s`, the demand input `d`, each
//! robot's observation and mask at its turn, the joint action (a robot that
//! was busy contributes the wait action), the reward and the end-of-shift
//! flag, and per robot whether its action was a demonstration (see
//! `HyperParams::demo`). The next state of record `i` is record `i + 1`, so next-state
//! observations and masks are stored once; the newest record, whose successor
//! does not exist yet, is never sampled.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Widths of a record's fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Layout {
    /// Global state.
    pub(crate) s: usize,
    /// Demand input.
    pub(crate) d: usize,
    /// Robots.
    pub(crate) k: usize,
    /// One robot's observation.
    pub(crate) o: usize,
    /// Actions per robot.
    pub(crate) a: usize,
}

impl Layout {
    /// Floats per record: s, d, K obs, K masks, K actions, reward, done,
    /// K demonstration flags.
    pub(crate) fn stride(&self) -> usize {
        self.s + self.d + self.k * self.o + self.k * self.a + self.k + 2 + self.k
    }
    fn off_d(&self) -> usize {
        self.s
    }
    fn off_obs(&self) -> usize {
        self.s + self.d
    }
    fn off_mask(&self) -> usize {
        self.off_obs() + self.k * self.o
    }
    fn off_act(&self) -> usize {
        self.off_mask() + self.k * self.a
    }
    fn off_r(&self) -> usize {
        self.off_act() + self.k
    }
    fn off_demo(&self) -> usize {
        self.off_r() + 2
    }
}

/// A sampled minibatch, field by field, row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Batch {
    pub(crate) n: usize,
    pub(crate) s: Vec<f32>,
    pub(crate) d: Vec<f32>,
    /// Per robot `[n, o]`.
    pub(crate) obs: Vec<Vec<f32>>,
    /// Per robot `[n, a]`, 1 = feasible.
    pub(crate) mask: Vec<Vec<f32>>,
    /// Per robot, `n` action indices.
    pub(crate) act: Vec<Vec<usize>>,
    /// Per robot, `n` flags: 1 where the action is a demonstration to imitate.
    pub(crate) demo: Vec<Vec<f32>>,
    /// The `n`-step discounted reward sum from the row on (see
    /// [`Replay::n_step`]); a one-step reward when `n_step = 1`.
    pub(crate) reward: Vec<f32>,
    /// 1 when the shift ended within the `n` steps.
    pub(crate) done: Vec<f32>,
    /// The factor on the bootstrap value: `gamma^n`, or 0 when the shift ended.
    pub(crate) discount: Vec<f32>,
    pub(crate) next_s: Vec<f32>,
    pub(crate) next_d: Vec<f32>,
    pub(crate) next_obs: Vec<Vec<f32>>,
    pub(crate) next_mask: Vec<Vec<f32>>,
}

/// The ring of records.
#[derive(Debug, Clone)]
pub(crate) struct Replay {
    pub(crate) lay: Layout,
    pub(crate) cap: usize,
    pub(crate) data: Vec<f32>,
    /// Records stored (at most `cap`).
    pub(crate) len: usize,
    /// Where the next record goes.
    pub(crate) pos: usize,
    /// Records stored since the ring was made (the overwritten included):
    /// record `g` of the run sits at position `g % cap` while it is in the
    /// ring, and the checkpoint's segment files name records by `g`
    /// (`learn::segments`).
    pub(crate) pushed: u64,
    /// Steps of the returns a sampled row carries: its next state is the
    /// record `n_step` on (or the one after the end of its shift).
    pub(crate) n_step: usize,
    /// Discount per step of those returns.
    pub(crate) gamma: f32,
}

/// How much of a record and its successor [`Replay::prefetch`] asks for.
const PREFETCH_FLOATS: usize = 256;

impl Replay {
    /// A ring of `cap` records whose rows carry `n_step`-step returns
    /// discounted by `gamma`.
    pub(crate) fn new(lay: Layout, cap: usize, n_step: usize, gamma: f64) -> Replay {
        Replay {
            lay,
            cap,
            data: Vec::new(),
            len: 0,
            pos: 0,
            pushed: 0,
            n_step: n_step.max(1),
            gamma: gamma as f32,
        }
    }

    /// Records that can be sampled: all but the newest `n_step`, whose
    /// successors do not exist yet.
    pub(crate) fn sampleable(&self) -> usize {
        self.len.saturating_sub(self.n_step)
    }

    /// Store one epoch. `obs` is `k * o`, `mask` `k * a`, `act` and `demo` `k`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn push(
        &mut self,
        s: &[f32],
        d: &[f32],
        obs: &[f32],
        mask: &[bool],
        act: &[usize],
        demo: &[bool],
        reward: f32,
        done: bool,
    ) {
        let l = self.lay;
        let st = l.stride();
        if self.data.len() < (self.pos + 1) * st {
            self.data.resize((self.pos + 1) * st, 0.0);
        }
        let row = &mut self.data[self.pos * st..(self.pos + 1) * st];
        row[..l.s].copy_from_slice(s);
        row[l.off_d()..l.off_d() + l.d].copy_from_slice(d);
        row[l.off_obs()..l.off_obs() + l.k * l.o].copy_from_slice(obs);
        for (x, &m) in row[l.off_mask()..l.off_mask() + l.k * l.a]
            .iter_mut()
            .zip(mask)
        {
            *x = m as u8 as f32;
        }
        for (x, &a) in row[l.off_act()..l.off_act() + l.k].iter_mut().zip(act) {
            *x = a as f32;
        }
        row[l.off_r()] = reward;
        row[l.off_r() + 1] = done as u8 as f32;
        for (x, &f) in row[l.off_demo()..l.off_demo() + l.k].iter_mut().zip(demo) {
            *x = f as u8 as f32;
        }
        self.pos = (self.pos + 1) % self.cap;
        self.len = (self.len + 1).min(self.cap);
        self.pushed += 1;
    }

    /// Store a record given in the ring's own layout (one stride of floats,
    /// as [`Replay::record`] returns it).
    pub(crate) fn push_raw(&mut self, rec: &[f32]) {
        let st = self.lay.stride();
        debug_assert_eq!(rec.len(), st, "a record of the ring's layout");
        if self.data.len() < (self.pos + 1) * st {
            self.data.resize((self.pos + 1) * st, 0.0);
        }
        self.data[self.pos * st..(self.pos + 1) * st].copy_from_slice(rec);
        self.pos = (self.pos + 1) % self.cap;
        self.len = (self.len + 1).min(self.cap);
        self.pushed += 1;
    }

    /// The `i`-th record stored, oldest first, while the ring has not
    /// wrapped (a buffer of one episode's records).
    pub(crate) fn record(&self, i: usize) -> &[f32] {
        let st = self.lay.stride();
        &self.data[i * st..(i + 1) * st]
    }

    /// Store a copy of `other`'s newest record (same layout).
    pub(crate) fn push_newest_of(&mut self, other: &Replay) {
        let st = self.lay.stride();
        let newest = (other.pos + other.cap - 1) % other.cap;
        if self.data.len() < (self.pos + 1) * st {
            self.data.resize((self.pos + 1) * st, 0.0);
        }
        self.data[self.pos * st..(self.pos + 1) * st]
            .copy_from_slice(&other.data[newest * st..(newest + 1) * st]);
        self.pos = (self.pos + 1) % self.cap;
        self.len = (self.len + 1).min(self.cap);
        self.pushed += 1;
    }

    /// `n` records drawn uniformly (with replacement) from `rng`.
    pub(crate) fn sample(&self, n: usize, rng: &mut ChaCha8Rng) -> Batch {
        let mut b = Batch::with_capacity(self.lay, n);
        self.sample_into(n, rng, &mut b);
        b
    }

    /// [`sample`](Replay::sample), appended to `b` (of this ring's layout).
    pub(crate) fn sample_into(&self, n: usize, rng: &mut ChaCha8Rng, b: &mut Batch) {
        let idx = self.draw(n, rng);
        self.gather_into(&idx, b);
    }

    /// The ring positions of `n` records drawn uniformly (with replacement)
    /// from `rng`, as [`sample`](Replay::sample) draws them.
    pub(crate) fn draw(&self, n: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
        let m = self.sampleable();
        debug_assert!(m > 0);
        let oldest = if self.len == self.cap { self.pos } else { 0 };
        (0..n)
            .map(|_| (oldest + rng.random_range(0..m)) % self.cap)
            .collect()
    }

    /// Ask the CPU to load the first KiB ([`PREFETCH_FLOATS`]) of record
    /// `i` and of its successor into the caches (a hint only: it changes
    /// nothing that is read). The gather copies one record while the next
    /// one's first lines arrive, instead of waiting for memory at every
    /// record of a ring far larger than the caches; the CPU's own prefetch
    /// streams the rest of a long record. Asking for all of a six-robot
    /// record (2 x 7.9 KB) made its gather slower (489-492 us against
    /// 394-427, criterion `replay_gather`).
    #[inline]
    fn prefetch(&self, i: usize) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            let st = self.lay.stride();
            let p = self.data.as_ptr();
            for r in [i, (i + 1) % self.cap] {
                let from = r * st;
                let to = ((r + 1) * st)
                    .min(self.data.len())
                    .min(from + PREFETCH_FLOATS);
                for k in (from..to).step_by(16) {
                    // SAFETY: `k` is inside `data` (a prefetch never faults
                    // and reads nothing into the program anyway).
                    unsafe { _mm_prefetch::<_MM_HINT_T0>(p.add(k).cast()) };
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = i;
    }

    /// The records at ring positions `idx` with their successors.
    #[cfg(test)]
    pub(crate) fn gather(&self, idx: &[usize]) -> Batch {
        let mut b = Batch::with_capacity(self.lay, idx.len());
        self.gather_into(idx, &mut b);
        b
    }

    /// [`gather`](Replay::gather), appended to `b` (of this ring's layout).
    pub(crate) fn gather_into(&self, idx: &[usize], b: &mut Batch) {
        let n0 = b.n;
        b.set_rows(n0 + idx.len(), self.lay);
        let (_, new) = b.rows_mut(self.lay).split_at(n0);
        self.write_rows(idx, new);
    }

    /// The records at ring positions `idx` with their successors, into the
    /// rows of `out` (one row per position, in order).
    pub(crate) fn write_rows(&self, idx: &[usize], mut out: RowsMut<'_>) {
        let l = self.lay;
        let st = l.stride();
        assert_eq!(out.n, idx.len(), "one row of the batch per position");
        let at = |t: usize, w: usize| t * w..(t + 1) * w;
        for (t, &i) in idx.iter().enumerate() {
            if let Some(&ahead) = idx.get(t + 1) {
                self.prefetch(ahead);
            }
            let row = &self.data[i * st..(i + 1) * st];
            // The n-step return, stopping at the end of the shift.
            let (mut ret, mut disc, mut ended, mut j) = (0.0f32, 1.0f32, false, i);
            for _ in 0..self.n_step {
                let r = &self.data[j * st..(j + 1) * st];
                ret += disc * r[l.off_r()];
                disc *= self.gamma;
                j = (j + 1) % self.cap;
                if r[l.off_r() + 1] > 0.5 {
                    ended = true;
                    break;
                }
            }
            let next = &self.data[j * st..(j + 1) * st];
            out.s[at(t, l.s)].copy_from_slice(&row[..l.s]);
            out.d[at(t, l.d)].copy_from_slice(&row[l.off_d()..l.off_d() + l.d]);
            out.next_s[at(t, l.s)].copy_from_slice(&next[..l.s]);
            out.next_d[at(t, l.d)].copy_from_slice(&next[l.off_d()..l.off_d() + l.d]);
            for k in 0..l.k {
                let o = l.off_obs() + k * l.o;
                out.obs[k][at(t, l.o)].copy_from_slice(&row[o..o + l.o]);
                out.next_obs[k][at(t, l.o)].copy_from_slice(&next[o..o + l.o]);
                let mo = l.off_mask() + k * l.a;
                out.mask[k][at(t, l.a)].copy_from_slice(&row[mo..mo + l.a]);
                out.next_mask[k][at(t, l.a)].copy_from_slice(&next[mo..mo + l.a]);
                out.act[k][t] = row[l.off_act() + k] as usize;
                out.demo[k][t] = row[l.off_demo() + k];
            }
            out.reward[t] = ret;
            out.done[t] = ended as u8 as f32;
            out.discount[t] = if ended { 0.0 } else { disc };
        }
    }
}

/// Rows of a [`Batch`] as mutable slices, field by field, for
/// [`Replay::write_rows`]: [`split_at`](RowsMut::split_at) cuts them in
/// two, so that two threads fill one batch, each its own rows.
pub(crate) struct RowsMut<'a> {
    lay: Layout,
    /// Rows.
    n: usize,
    s: &'a mut [f32],
    d: &'a mut [f32],
    next_s: &'a mut [f32],
    next_d: &'a mut [f32],
    reward: &'a mut [f32],
    done: &'a mut [f32],
    discount: &'a mut [f32],
    obs: Vec<&'a mut [f32]>,
    next_obs: Vec<&'a mut [f32]>,
    mask: Vec<&'a mut [f32]>,
    next_mask: Vec<&'a mut [f32]>,
    demo: Vec<&'a mut [f32]>,
    act: Vec<&'a mut [usize]>,
}

impl<'a> RowsMut<'a> {
    /// The first `r` rows and the rest.
    pub(crate) fn split_at(self, r: usize) -> (RowsMut<'a>, RowsMut<'a>) {
        assert!(r <= self.n, "a split inside the rows");
        let l = self.lay;
        // The slices move into the halves (a method call on `self.s` would
        // borrow them from this function instead).
        fn cut<T>(v: &mut [T], at: usize) -> (&mut [T], &mut [T]) {
            v.split_at_mut(at)
        }
        fn cut_each<T>(vs: Vec<&mut [T]>, at: usize) -> (Vec<&mut [T]>, Vec<&mut [T]>) {
            vs.into_iter().map(|v| v.split_at_mut(at)).unzip()
        }
        let (s0, s1) = cut(self.s, r * l.s);
        let (d0, d1) = cut(self.d, r * l.d);
        let (ns0, ns1) = cut(self.next_s, r * l.s);
        let (nd0, nd1) = cut(self.next_d, r * l.d);
        let (r0, r1) = cut(self.reward, r);
        let (e0, e1) = cut(self.done, r);
        let (g0, g1) = cut(self.discount, r);
        let (o0, o1) = cut_each(self.obs, r * l.o);
        let (no0, no1) = cut_each(self.next_obs, r * l.o);
        let (m0, m1) = cut_each(self.mask, r * l.a);
        let (nm0, nm1) = cut_each(self.next_mask, r * l.a);
        let (f0, f1) = cut_each(self.demo, r);
        let (a0, a1) = cut_each(self.act, r);
        (
            RowsMut {
                lay: l,
                n: r,
                s: s0,
                d: d0,
                next_s: ns0,
                next_d: nd0,
                reward: r0,
                done: e0,
                discount: g0,
                obs: o0,
                next_obs: no0,
                mask: m0,
                next_mask: nm0,
                demo: f0,
                act: a0,
            },
            RowsMut {
                lay: l,
                n: self.n - r,
                s: s1,
                d: d1,
                next_s: ns1,
                next_d: nd1,
                reward: r1,
                done: e1,
                discount: g1,
                obs: o1,
                next_obs: no1,
                mask: m1,
                next_mask: nm1,
                demo: f1,
                act: a1,
            },
        )
    }
}

impl Batch {
    /// An empty batch with room for `n` rows of layout `l`.
    pub(crate) fn with_capacity(l: Layout, n: usize) -> Batch {
        Batch {
            n: 0,
            s: Vec::with_capacity(n * l.s),
            d: Vec::with_capacity(n * l.d),
            obs: vec![Vec::with_capacity(n * l.o); l.k],
            mask: vec![Vec::with_capacity(n * l.a); l.k],
            act: vec![Vec::with_capacity(n); l.k],
            demo: vec![Vec::with_capacity(n); l.k],
            reward: Vec::with_capacity(n),
            done: Vec::with_capacity(n),
            discount: Vec::with_capacity(n),
            next_s: Vec::with_capacity(n * l.s),
            next_d: Vec::with_capacity(n * l.d),
            next_obs: vec![Vec::with_capacity(n * l.o); l.k],
            next_mask: vec![Vec::with_capacity(n * l.a); l.k],
        }
    }

    /// `n` rows of layout `l`: rows beyond the batch's are added as zeros,
    /// rows beyond `n` dropped, the others kept as they are (a batch kept
    /// between updates of one size is never filled with zeros again).
    pub(crate) fn set_rows(&mut self, n: usize, l: Layout) {
        self.n = n;
        for (v, w) in [
            (&mut self.s, l.s),
            (&mut self.d, l.d),
            (&mut self.reward, 1),
            (&mut self.done, 1),
            (&mut self.discount, 1),
            (&mut self.next_s, l.s),
            (&mut self.next_d, l.d),
        ] {
            v.resize(n * w, 0.0);
        }
        for (per_robot, w) in [
            (&mut self.obs, l.o),
            (&mut self.mask, l.a),
            (&mut self.demo, 1),
            (&mut self.next_obs, l.o),
            (&mut self.next_mask, l.a),
        ] {
            per_robot.resize_with(l.k, Vec::new);
            per_robot.iter_mut().for_each(|v| v.resize(n * w, 0.0));
        }
        self.act.resize_with(l.k, Vec::new);
        self.act.iter_mut().for_each(|v| v.resize(n, 0));
    }

    /// Every row (of layout `l`, as [`set_rows`](Batch::set_rows) left
    /// them), to be written.
    pub(crate) fn rows_mut(&mut self, l: Layout) -> RowsMut<'_> {
        fn each(vs: &mut [Vec<f32>]) -> Vec<&mut [f32]> {
            vs.iter_mut().map(Vec::as_mut_slice).collect()
        }
        RowsMut {
            lay: l,
            n: self.n,
            s: &mut self.s,
            d: &mut self.d,
            next_s: &mut self.next_s,
            next_d: &mut self.next_d,
            reward: &mut self.reward,
            done: &mut self.done,
            discount: &mut self.discount,
            obs: each(&mut self.obs),
            next_obs: each(&mut self.next_obs),
            mask: each(&mut self.mask),
            next_mask: each(&mut self.next_mask),
            demo: each(&mut self.demo),
            act: self.act.iter_mut().map(Vec::as_mut_slice).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn n_step_returns_stop_at_the_end_of_a_shift() {
        let mut r = Replay::new(lay(), 20, 3, 0.5);
        // Rewards 1, 2, 4, 8, ...; record 4 ends its shift.
        for i in 0..10 {
            let x = (1u32 << i) as f32;
            let mask = [true; 8];
            r.push(
                &[i as f32; 2],
                &[0.0],
                &[0.0; 6],
                &mask,
                &[0, 0],
                &[false; 2],
                x,
                i == 4,
            );
        }
        assert_eq!(r.sampleable(), 7);
        let b = r.gather(&[0, 2, 3, 5]);
        // 1 + 0.5 * 2 + 0.25 * 4, bootstrapped from record 3.
        assert_eq!((b.reward[0], b.discount[0], b.next_s[0]), (3.0, 0.125, 3.0));
        // 4 + 0.5 * 8 + 0.25 * 16: ends at record 4, no bootstrap.
        assert_eq!((b.reward[1], b.discount[1], b.done[1]), (12.0, 0.0, 1.0));
        assert_eq!((b.reward[2], b.discount[2]), (16.0, 0.0));
        assert_eq!((b.reward[3], b.next_s[3 * 2]), (32.0 + 32.0 + 32.0, 8.0));
    }

    fn lay() -> Layout {
        Layout {
            s: 2,
            d: 1,
            k: 2,
            o: 3,
            a: 4,
        }
    }

    fn push(r: &mut Replay, x: f32, done: bool) {
        let mask = [true, false, true, true, false, false, false, true];
        r.push(
            &[x, x],
            &[x],
            &[x; 6],
            &mask,
            &[2, 3],
            &[x == 4.0, false],
            x,
            done,
        );
    }

    #[test]
    fn next_is_the_successor_and_the_newest_is_never_sampled() {
        let mut r = Replay::new(lay(), 5, 1, 0.5);
        for i in 0..8 {
            push(&mut r, i as f32, i == 3);
        }
        // Holds records 3..8 (positions 3,4,0,1,2), newest is 7 at position 2.
        assert_eq!(r.len, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..200 {
            let b = r.sample(1, &mut rng);
            let x = b.reward[0];
            assert!((3.0..7.0).contains(&x), "sampled {x}");
            assert_eq!(b.next_s[0], x + 1.0);
            assert_eq!(b.done[0], (x == 3.0) as u8 as f32);
            assert_eq!(b.discount[0], if x == 3.0 { 0.0 } else { 0.5 });
            assert_eq!(b.act[1][0], 3);
            assert_eq!(b.mask[1], vec![0.0, 0.0, 0.0, 1.0]);
            assert_eq!(b.demo[0][0], (x == 4.0) as u8 as f32);
            assert_eq!(b.demo[1][0], 0.0);
        }
        let mut copy = Replay::new(lay(), 3, 1, 0.5);
        copy.push_newest_of(&r);
        copy.push_newest_of(&r);
        assert_eq!(copy.len, 2);
        assert_eq!(copy.gather(&[0]).reward, vec![7.0]);
        // Position 4 holds record 4; positions 0 and 1 records 5 and 6.
        // Appended to a batch, as a minibatch takes the demonstrations
        // after the replay's rows: each field the rows of the gathers one
        // after the other; a batch set to no rows starts again.
        let parts = [r.gather(&[4]), copy.gather(&[0]), r.gather(&[0, 1])];
        let mut all = r.gather(&[2]);
        all.set_rows(0, lay());
        assert_eq!((all.n, all.reward.len(), all.obs[1].len()), (0, 0, 0));
        r.gather_into(&[4], &mut all);
        copy.gather_into(&[0], &mut all);
        r.gather_into(&[0, 1], &mut all);
        assert_eq!(all.n, 4);
        assert_eq!(all.reward, vec![4.0, 7.0, 5.0, 6.0]);
        type Field<'a> = &'a dyn Fn(&Batch) -> Vec<f32>;
        let cat = |f: Field| parts.iter().flat_map(f).collect::<Vec<f32>>();
        let fields: [Field; 9] = [
            &|b| b.s.clone(),
            &|b| b.d.clone(),
            &|b| b.discount.clone(),
            &|b| b.done.clone(),
            &|b| b.next_s.clone(),
            &|b| b.obs[1].clone(),
            &|b| b.next_mask[0].clone(),
            &|b| b.demo[0].clone(),
            &|b| b.act[1].iter().map(|&a| a as f32).collect(),
        ];
        for (i, f) in fields.iter().enumerate() {
            assert_eq!(f(&all), cat(f), "field {i}");
        }
    }

    #[test]
    fn rows_written_in_parts_are_the_rows_of_one_gather() {
        // Three-step returns on a ring that has wrapped, shifts ending here
        // and there, rewards and observations all different.
        let mut r = Replay::new(lay(), 9, 3, 0.9);
        for i in 0..23 {
            push(&mut r, i as f32 * 1.5 - 7.0, i % 5 == 2);
        }
        let idx = [3, 0, 8, 5, 5, 1, 6];
        let whole = r.gather(&idx);
        for at in 0..=idx.len() {
            // Into a batch that held other rows before: every row is
            // written again.
            let mut b = r.gather(&[2, 4, 4, 0, 1, 1, 2, 3, 6]);
            b.set_rows(idx.len(), lay());
            let (first, second) = b.rows_mut(lay()).split_at(at);
            r.write_rows(&idx[..at], first);
            r.write_rows(&idx[at..], second);
            assert_eq!(b, whole, "split after row {at}");
        }
    }
}
