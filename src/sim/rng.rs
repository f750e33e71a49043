//! Common random numbers: every machine's failures and the demand stream draw
//! from streams of their own, derived from `(episode seed, stream id)`, so two
//! policies run with one seed meet the same failures and the same orders.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Stream id of the demand process.
pub const DEMAND_STREAM: u64 = 0;
/// Stream id of machine `j`'s failures.
pub fn machine_stream(j: usize) -> u64 {
    1 + j as u64
}
/// Stream id reserved for policies that randomise (e.g. `random`).
pub const POLICY_STREAM: u64 = 1 << 32;

/// A portable, seedable random stream (ChaCha8: same numbers on every platform
/// and every version of this crate).
#[derive(Debug, Clone)]
pub struct Stream(ChaCha8Rng);

impl Stream {
    /// The stream `id` of episode `seed`.
    pub fn new(seed: u64, id: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(id);
        Stream(rng)
    }
    /// Uniform in `[0, 1)`.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        self.0.random::<f64>()
    }
    /// Exponential with the given mean.
    #[inline]
    pub fn exponential(&mut self, mean: f64) -> f64 {
        -mean * (1.0 - self.uniform()).ln()
    }
    /// Uniform integer in `0..n` (`n > 0`).
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        self.0.random_range(0..n)
    }
    /// Index drawn with probabilities `weights` (summing to 1).
    pub fn categorical(&mut self, weights: &[f64]) -> usize {
        let u = self.uniform();
        let mut acc = 0.0;
        let mut last = 0;
        for (i, &w) in weights.iter().enumerate() {
            if w > 0.0 {
                acc += w;
                last = i;
                if u < acc {
                    return i;
                }
            }
        }
        last
    }
}
