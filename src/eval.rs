//! Running episodes: one at a time, or many in parallel over seeds with the
//! same result for any number of threads.

use crate::error::Result;
use crate::line::Line;
use crate::policy::Policy;
use crate::sim::{EpisodeMetrics, Sim};
use std::sync::Arc;

/// Run one episode of `sim` (reset to `seed`) under `policy`; strict: an
/// infeasible action from the policy is an error.
pub fn run_episode(
    sim: &mut Sim,
    policy: &mut dyn Policy,
    seed: u64,
    mask: &mut Vec<bool>,
) -> Result<()> {
    sim.reset(seed);
    policy.reset(seed);
    mask.resize(sim.line().n_actions(), false);
    while !sim.done() {
        for k in 0..sim.pending().len() {
            let r = sim.pending()[k] as usize;
            sim.action_mask(r, mask);
            let a = policy.decide(sim, r, mask);
            sim.act(r, a)?;
        }
        sim.advance();
    }
    Ok(())
}

/// Episodes `seed, seed+1, ...` of `line` under policies made by `make`, over
/// `threads` threads. Results come back in seed order, identical for any
/// thread count. `progress` is called after each episode (from any thread).
pub fn run_episodes<P, F>(
    line: &Arc<Line>,
    make: F,
    episodes: usize,
    seed: u64,
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<EpisodeMetrics>>
where
    P: Policy,
    F: Fn() -> Result<P> + Sync,
{
    let threads = threads.clamp(1, episodes.max(1));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut out: Vec<Option<EpisodeMetrics>> = vec![None; episodes];
    let results = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| -> Result<Vec<(usize, EpisodeMetrics)>> {
                    let mut policy = make()?;
                    let mut sim = Sim::new(line.clone(), seed);
                    let mut mask = Vec::new();
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if i >= episodes {
                            break;
                        }
                        let s = seed.wrapping_add(i as u64);
                        run_episode(&mut sim, &mut policy, s, &mut mask)?;
                        mine.push((i, sim.metrics()));
                        progress();
                    }
                    Ok(mine)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("episode thread panicked"))
            .collect::<Vec<_>>()
    });
    for r in results {
        for (i, m) in r? {
            out[i] = Some(m);
        }
    }
    Ok(out
        .into_iter()
        .map(|m| m.expect("every episode ran"))
        .collect())
}
