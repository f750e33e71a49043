//! A lookahead scheduler: the rollout algorithm (Bertsekas, Tsitsiklis and
//! Wu 1997) on top of a base dispatching rule (by default the best rule on
//! the line, [`Rollout::best_base`]). It decides the pending robots of an
//! epoch in robot order. For each task the robot could take (and waiting,
//! when waits are allowed), it copies the simulator, applies the task, lets
//! the base rule decide for the robots still unassigned in the epoch and for
//! everything after, for `horizon_s` seconds, and scores the copy by its
//! satisfied units at the end (`sum_l min(Y_l, D_l)`, minus 0.01 per unit
//! of PPL to break ties). Every candidate meets the same `futures` sampled
//! futures ([`Sim::resample_future`]), never the episode's own: the planner
//! does not know when machines will fail or orders arrive. A candidate
//! replaces the base rule's own choice only when its paired gain over it on
//! those futures, less `confidence` standard errors, is positive (the best
//! such candidate wins): a choice made on the noise of a few futures loses
//! against a strong base rule. Waits the base rule did not choose are off by
//! default; when allowed, a wait must also win by `wait_margin` satisfied
//! units (`docs/learning.md` has the measurements behind both defaults).
//!
//! It is a planner, not a dispatching rule: it needs the line's model and
//! about `candidates * futures` simulations of `horizon_s` per decision.
//! fmsched uses it as the demonstrator of the learners
//! (`training.demo: rollout`) and reports it beside the rules.

use super::rules::{Rule, RuleKind};
use super::{Epoch, Policy};
use crate::error::{Error, Result};
use crate::line::Line;
use crate::sim::Sim;
use std::sync::Arc;

/// The rollout planner over a base rule.
#[derive(Debug, Clone)]
pub struct Rollout {
    base: Rule,
    horizon_s: f64,
    futures: u32,
    waits: bool,
    wait_margin: f64,
    episode_seed: u64,
    decisions: u64,
    mask: Vec<bool>,
    candidates: Vec<usize>,
    base_scores: Vec<f64>,
    /// The other candidates' scores, `[candidate][future]` (reused).
    scores: Vec<f64>,
    confidence: f64,
    /// The copy each candidate is simulated on (reused, no allocation).
    work: Option<Box<Sim>>,
    /// Per sampled future of the decision being made: the live state with
    /// that future drawn ([`Sim::resample_future`]). Every candidate's
    /// look-ahead on the future starts from a copy of it but the last one,
    /// which plays on the future itself, so a future is drawn once per
    /// decision, not once per candidate. Reused.
    futures_at: Vec<Sim>,
}

/// Look-ahead of the default planner, seconds of simulated time.
pub const DEFAULT_HORIZON_S: f64 = 900.0;
/// Sampled futures per decision of the default planner.
pub const DEFAULT_FUTURES: u32 = 8;
/// How much (satisfied units, mean over the futures) a wait the base rule
/// did not choose must beat the best task by, by default.
pub const DEFAULT_WAIT_MARGIN: f64 = 0.5;
/// How many standard errors of the paired difference a candidate must
/// beat the base rule's choice by, by default.
pub const DEFAULT_CONFIDENCE: f64 = 1.0;
/// Shifts each rule is run on to find the best base rule of a line.
pub const BASE_SHIFTS: u64 = 16;
/// Seed of the first of those shifts (apart from the ranges reports use).
pub const BASE_SEED: u64 = 700_000;

/// Shifts the planner is checked against its base rule on before it
/// demonstrates ([`Rollout::teacher_for`]).
pub const CHECK_SHIFTS: u64 = 8;
/// Seed of the first of those shifts.
pub const CHECK_SEED: u64 = 710_000;
/// Shifts [`Rollout::teacher_for`] simulates: every rule but `random` on
/// [`BASE_SHIFTS`], then the planner and its base on [`CHECK_SHIFTS`].
pub const TEACHER_SHIFTS: u64 = (RuleKind::ALL.len() as u64 - 1) * BASE_SHIFTS + 2 * CHECK_SHIFTS;

/// The learners' default demonstrator on a line
/// ([`Rollout::teacher_choice_polled`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Teacher {
    /// The planner over this rule ([`Rollout::over`]).
    Planner(RuleKind),
    /// The rule itself: the planner did not beat it.
    Rule(RuleKind),
}

impl Teacher {
    /// As a demonstrator spec (the training key `demo`): `rollout:RULE` or
    /// `RULE`.
    pub fn spec(self) -> String {
        match self {
            Teacher::Planner(k) => format!("rollout:{}", k.name()),
            Teacher::Rule(k) => k.name().to_string(),
        }
    }

    /// From [`spec`](Teacher::spec)'s form; `None` for anything else
    /// (`random` included: it never demonstrates).
    pub fn from_spec(spec: &str) -> Option<Teacher> {
        let rule = |s: &str| RuleKind::from_name(s).filter(|k| *k != RuleKind::Random);
        match spec.strip_prefix("rollout:") {
            Some(base) => rule(base).map(Teacher::Planner),
            None => rule(spec).map(Teacher::Rule),
        }
    }

    /// The demonstrator itself.
    pub fn build(self) -> Box<dyn Policy + Send> {
        match self {
            Teacher::Planner(base) => Box::new(Rollout::over(base)),
            Teacher::Rule(base) => Box::new(Rule::new(base)),
        }
    }
}

/// Satisfaction of `policy` on the shift `seed` of `line`.
fn shift_satisfaction<P: Policy + ?Sized>(line: &Arc<Line>, policy: &mut P, seed: u64) -> f64 {
    let mut sim = Sim::new(line.clone(), seed);
    let mut mask = Vec::new();
    policy.reset(seed);
    while !sim.done() {
        // Rules and the planner never propose an infeasible action.
        let _ = policy.decide_epoch(&mut Epoch::lenient(&mut sim, &mut mask));
        sim.advance();
    }
    let demand: f64 = sim.plant_state().demand.iter().sum();
    satisfied(&sim) / demand.max(1.0)
}

/// Mean satisfaction of `policy` on `line` over `n` shifts from `seed`;
/// `None` when `poll`, asked before every shift, says stop. With two or
/// more cores the shifts run two at a time (the second on a copy of the
/// policy: a shift depends only on its seed, [`Policy::reset`]); the sum
/// is taken in shift order either way, so the mean is the same bytes.
fn mean_satisfaction<P: Policy + Clone + Send>(
    line: &Arc<Line>,
    policy: &mut P,
    seed: u64,
    n: u64,
    poll: &mut dyn FnMut() -> bool,
) -> Option<f64> {
    let pairs = std::thread::available_parallelism().map_or(1, |c| c.get()) >= 2;
    let mut total = 0.0;
    let mut i = 0;
    while i < n {
        if pairs && i + 1 < n {
            if !poll() || !poll() {
                return None;
            }
            let mut other = policy.clone();
            let (a, b) = std::thread::scope(|s| {
                let second = s.spawn(|| shift_satisfaction(line, &mut other, seed + i + 1));
                let first = shift_satisfaction(line, policy, seed + i);
                (first, second.join())
            });
            // A panic on the second thread is a bug; run that shift here
            // rather than lose the answer.
            let b = b.unwrap_or_else(|_| shift_satisfaction(line, policy, seed + i + 1));
            total += a;
            total += b;
            i += 2;
        } else {
            if !poll() {
                return None;
            }
            total += shift_satisfaction(line, policy, seed + i);
            i += 1;
        }
    }
    Some(total / n as f64)
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn satisfied(sim: &Sim) -> f64 {
    let s = sim.plant_state();
    s.demand
        .iter()
        .zip(s.produced)
        .map(|(d, y)| d.min(*y))
        .sum()
}

impl Rollout {
    /// A planner over `base` looking `horizon_s` seconds ahead on `futures`
    /// sampled futures (at least 1); it waits only where the base rule does
    /// (see [`with_waits`](Rollout::with_waits)).
    pub fn new(base: RuleKind, horizon_s: f64, futures: u32) -> Rollout {
        Rollout {
            base: Rule::new(base),
            horizon_s,
            futures: futures.max(1),
            waits: false,
            wait_margin: DEFAULT_WAIT_MARGIN,
            episode_seed: 0,
            decisions: 0,
            mask: Vec::new(),
            candidates: Vec::new(),
            base_scores: Vec::new(),
            scores: Vec::new(),
            confidence: DEFAULT_CONFIDENCE,
            work: None,
            futures_at: Vec::new(),
        }
    }

    /// The planner over `base` with the default look-ahead, futures, waits
    /// and confidence.
    pub fn over(base: RuleKind) -> Rollout {
        Rollout::new(base, DEFAULT_HORIZON_S, DEFAULT_FUTURES)
    }

    /// The default planner for `line`: [`over`](Rollout::over) its best rule.
    pub fn for_line(line: &Arc<Line>) -> Rollout {
        Rollout::over(Rollout::best_base(line))
    }

    /// Allow or forbid waits the base rule did not choose, and the margin
    /// such a wait must win by.
    pub fn with_waits(mut self, waits: bool, margin: f64) -> Rollout {
        self.waits = waits;
        self.wait_margin = margin;
        self
    }

    /// How many standard errors of its paired difference (over the
    /// futures) a candidate must beat the base rule's choice by.
    pub fn with_confidence(mut self, z: f64) -> Rollout {
        self.confidence = z;
        self
    }

    /// The planner a spec names, as `fmsched simulate --policy` and
    /// `fms_policy_rule` take it:
    /// `rollout[:RULE[:HORIZON_S[:FUTURES[:WAIT_MARGIN|nowait[:CONFIDENCE]]]]]`,
    /// the planner over RULE (default: the line's best rule, found by
    /// simulating it: [`best_base`](Rollout::best_base)) with its
    /// parameters, the rest at their defaults. An error names `arg` (the
    /// argument the spec came in) and the part that is wrong.
    pub fn from_spec(spec: &str, line: &Arc<Line>, arg: &str) -> Result<Rollout> {
        let bad = |message: String| Error::InvalidArgument {
            name: arg.into(),
            message: format!("{spec:?}: {message}"),
        };
        let mut parts = spec.split(':');
        if parts.next() != Some("rollout") {
            return Err(bad("not the rollout planner (rollout[:RULE[:...]])".into()));
        }
        let base = match parts.next() {
            None | Some("") => Rollout::best_base(line),
            Some(name) => match RuleKind::from_name(name) {
                Some(k) if k != RuleKind::Random => k,
                _ => {
                    return Err(bad(format!(
                        "the planner's base must be a rule other than random (known rules: {})",
                        RuleKind::ALL.map(RuleKind::name).join(", ")
                    )))
                }
            },
        };
        let horizon = match parts.next() {
            None => DEFAULT_HORIZON_S,
            Some(h) => h
                .parse::<f64>()
                .ok()
                .filter(|h| h.is_finite() && *h > 0.0)
                .ok_or_else(|| bad(format!("look-ahead {h:?} is not a number of seconds > 0")))?,
        };
        let futures = match parts.next() {
            None => DEFAULT_FUTURES,
            Some(f) => f
                .parse::<u32>()
                .ok()
                .filter(|f| (1..=1000).contains(f))
                .ok_or_else(|| bad(format!("futures {f:?} is not a whole number in 1..=1000")))?,
        };
        let p = Rollout::new(base, horizon, futures);
        let p = match parts.next() {
            None => p,
            Some("nowait") => p.with_waits(false, 0.0),
            Some(m) => {
                let m = m
                    .parse::<f64>()
                    .ok()
                    .filter(|m| m.is_finite() && *m >= 0.0)
                    .ok_or_else(|| {
                        bad(format!("wait margin {m:?} is not a number >= 0 or nowait"))
                    })?;
                p.with_waits(true, m)
            }
        };
        let p = match parts.next() {
            None => p,
            Some(z) => p.with_confidence(
                z.parse::<f64>()
                    .ok()
                    .filter(|z| z.is_finite() && *z >= 0.0)
                    .ok_or_else(|| bad(format!("confidence {z:?} is not a number >= 0")))?,
            ),
        };
        if let Some(extra) = parts.next() {
            return Err(bad(format!("unexpected {extra:?} after the confidence")));
        }
        Ok(p)
    }

    /// The base rule.
    pub fn base(&self) -> RuleKind {
        self.base.kind()
    }

    /// The rule (random excluded) with the highest mean satisfaction on
    /// `line` over [`BASE_SHIFTS`] shifts from [`BASE_SEED`] (paired; ties
    /// to the earlier rule of [`RuleKind::ALL`]). Deterministic.
    pub fn best_base(line: &Arc<Line>) -> RuleKind {
        Rollout::best_base_polled(line, &mut || true).unwrap_or(RuleKind::FcfsBacklog)
    }

    /// [`best_base`](Rollout::best_base), asking `poll` before every shift
    /// it simulates ([`TEACHER_SHIFTS`] in all with the check of
    /// [`teacher_for`](Rollout::teacher_for)); `None` when it says stop.
    pub fn best_base_polled(line: &Arc<Line>, poll: &mut dyn FnMut() -> bool) -> Option<RuleKind> {
        let mut best = (f64::NEG_INFINITY, RuleKind::FcfsBacklog);
        for kind in RuleKind::ALL {
            if kind == RuleKind::Random {
                continue;
            }
            let total =
                mean_satisfaction(line, &mut Rule::new(kind), BASE_SEED, BASE_SHIFTS, poll)?;
            if total > best.0 {
                best = (total, kind);
            }
        }
        Some(best.1)
    }

    /// The learners' default demonstrator on `line`: the planner over the
    /// line's best rule when it beats that rule on [`CHECK_SHIFTS`] shifts
    /// from [`CHECK_SEED`] (paired), else the rule itself. On some lines the
    /// look-ahead's end-of-horizon score misleads the planner (a single
    /// robot on a long, lightly loaded line: `docs/learning.md`), and a
    /// teacher worse than a rule would only teach the learners that.
    pub fn teacher_for(line: &Arc<Line>) -> Box<dyn Policy + Send> {
        Rollout::teacher_for_polled(line, &mut || true).expect("never stopped")
    }

    /// [`teacher_for`](Rollout::teacher_for), asking `poll` before each of
    /// the [`TEACHER_SHIFTS`] shifts it simulates (the planner's shifts take
    /// about a second each on the case study, far longer on large lines),
    /// so that a host can cancel within one shift; `None` when it says stop.
    pub fn teacher_for_polled(
        line: &Arc<Line>,
        poll: &mut dyn FnMut() -> bool,
    ) -> Option<Box<dyn Policy + Send>> {
        Rollout::teacher_choice_polled(line, poll).map(Teacher::build)
    }

    /// What [`teacher_for_polled`](Rollout::teacher_for_polled) chooses,
    /// without building it: a deterministic function of the line, which a
    /// training checkpoint stores so that a resumed run need not check
    /// again.
    pub fn teacher_choice_polled(
        line: &Arc<Line>,
        poll: &mut dyn FnMut() -> bool,
    ) -> Option<Teacher> {
        let base = Rollout::best_base_polled(line, poll)?;
        let p = mean_satisfaction(
            line,
            &mut Rollout::over(base),
            CHECK_SEED,
            CHECK_SHIFTS,
            poll,
        )?;
        let r = mean_satisfaction(line, &mut Rule::new(base), CHECK_SEED, CHECK_SHIFTS, poll)?;
        Some(if p > r {
            Teacher::Planner(base)
        } else {
            Teacher::Rule(base)
        })
    }

    /// Draw the decision's `n` futures on copies of `sim`
    /// ([`futures_at`](Rollout::futures_at)): future `f` is seeded
    /// `splitmix(key ^ f)`.
    fn draw_futures(&mut self, sim: &Sim, key: u64, n: usize) {
        self.futures_at.truncate(n);
        for c in &mut self.futures_at {
            c.copy_from(sim);
        }
        while self.futures_at.len() < n {
            self.futures_at.push(sim.clone());
        }
        for (f, c) in self.futures_at.iter_mut().enumerate() {
            c.resample_future(splitmix(key ^ f as u64));
        }
    }

    /// The score of `action` for `robot` on the decision's future `f`
    /// (drawn by [`draw_futures`](Rollout::draw_futures)), played on a copy
    /// of it.
    fn score(&mut self, robot: usize, action: usize, f: usize) -> f64 {
        let from = &self.futures_at[f];
        let c: &mut Sim = match &mut self.work {
            Some(w) => {
                w.copy_from(from);
                w
            }
            None => self.work.insert(Box::new(from.clone())),
        };
        play_out(
            c,
            &mut self.base,
            &mut self.mask,
            self.horizon_s,
            robot,
            action,
        )
    }

    /// [`score`](Rollout::score), played on future `f` itself, which is
    /// spent: the last look-ahead of the decision on it needs no copy.
    fn score_spending(&mut self, robot: usize, action: usize, f: usize) -> f64 {
        let c = &mut self.futures_at[f];
        play_out(
            c,
            &mut self.base,
            &mut self.mask,
            self.horizon_s,
            robot,
            action,
        )
    }
}

/// Apply `action` for `robot` on `c`, let `rule` decide the robots still
/// unassigned in this epoch and everything after for `horizon_s`, and score
/// the end: satisfied units less 0.01 per unit of PPL (`-inf` when the
/// action is infeasible).
fn play_out(
    c: &mut Sim,
    rule: &mut Rule,
    mask: &mut Vec<bool>,
    horizon_s: f64,
    robot: usize,
    action: usize,
) -> f64 {
    if c.act(robot, action).is_err() {
        return f64::NEG_INFINITY;
    }
    // The base rule never proposes an infeasible task.
    // Only the end state is scored: no epoch's reward is computed. The
    // result is looked at before it is dropped: the drop of an `Ok` is then
    // no call.
    let mut epoch = |c: &mut Sim| {
        if let Err(e) = rule.decide_epoch(&mut Epoch::lenient(c, mask)) {
            drop(e);
        }
    };
    epoch(c);
    c.advance_lookahead();
    let end = c.time_s() + horizon_s;
    while !c.done() && c.time_s() < end {
        epoch(c);
        c.advance_lookahead();
    }
    satisfied(c) - 0.01 * c.ppl()
}

impl Policy for Rollout {
    fn name(&self) -> String {
        "rollout".into()
    }

    fn reset(&mut self, seed: u64) {
        self.base.reset(seed);
        self.episode_seed = seed;
        self.decisions = 0;
    }

    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
        let wait = mask.len() - 1;
        let base = self.base.decide(sim, robot, mask);
        self.candidates.clear();
        self.candidates.extend((0..wait).filter(|&a| mask[a]));
        if self.candidates.is_empty() || (self.candidates.len() == 1 && !self.waits) {
            return base;
        }
        if self.waits || base == wait {
            self.candidates.push(wait);
        }
        self.decisions += 1;
        let key = splitmix(self.episode_seed ^ splitmix(self.decisions));
        let nf = self.futures as usize;
        self.draw_futures(sim, key, nf);
        // Every candidate but the base rule's own choice on copies of each
        // future, then the base's choice on the future itself; each is then
        // judged by its paired difference to the base's on the same futures.
        let mut base_scores = std::mem::take(&mut self.base_scores);
        let mut scores = std::mem::take(&mut self.scores);
        let candidates = std::mem::take(&mut self.candidates);
        base_scores.clear();
        scores.clear();
        scores.resize(candidates.len() * nf, 0.0);
        if self.base.kind() == RuleKind::Random {
            // A base that draws random numbers gives each look-ahead the
            // next draws of its one stream: they are played in the order
            // they always were, the base's choice on every future first,
            // then each candidate on every future, all on copies.
            for f in 0..nf {
                base_scores.push(self.score(robot, base, f));
            }
            for (i, &a) in candidates.iter().enumerate() {
                if a != base {
                    for f in 0..nf {
                        scores[i * nf + f] = self.score(robot, a, f);
                    }
                }
            }
        } else {
            for f in 0..nf {
                for (i, &a) in candidates.iter().enumerate() {
                    if a != base {
                        scores[i * nf + f] = self.score(robot, a, f);
                    }
                }
                base_scores.push(self.score_spending(robot, base, f));
            }
        }
        let mut best = (0.0, base);
        for (i, &a) in candidates.iter().enumerate() {
            if a == base {
                continue;
            }
            let (mut sum, mut sum2) = (0.0, 0.0);
            for (f, &b) in base_scores.iter().enumerate() {
                let d = scores[i * nf + f] - b;
                sum += d;
                sum2 += d * d;
            }
            let mean = sum / nf as f64;
            let var = if nf > 1 {
                ((sum2 - sum * mean) / (nf - 1) as f64).max(0.0)
            } else {
                0.0
            };
            // The lower end of the gain: the mean less `confidence` standard
            // errors, less the margin for a wait.
            let low = mean
                - self.confidence * (var / nf as f64).sqrt()
                - if a == wait { self.wait_margin } else { 0.0 };
            if low > best.0 {
                best = (low, a);
            }
        }
        self.base_scores = base_scores;
        self.scores = scores;
        self.candidates = candidates;
        best.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::run_episodes;
    use std::path::Path;
    use std::sync::Arc;

    fn short_case() -> Arc<crate::line::Line> {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/lines/paper-case-study.yaml"
        );
        let mut line = crate::config::load_line(Path::new(path)).unwrap();
        line.horizon_s = 2.0 * 3600.0;
        Arc::new(line)
    }

    #[test]
    fn the_planner_is_feasible_deterministic_and_never_idles() {
        let line = short_case();
        let run = || {
            run_episodes(
                &line,
                || Ok(Rollout::new(RuleKind::NearestRobot, 600.0, 2)),
                3,
                17,
                2,
                &|| {},
            )
            .unwrap()
        };
        // Strict runs: an infeasible action would be an error.
        let a = run();
        let b = run();
        assert_eq!(a, b);
        let mut p = Rollout::new(RuleKind::FcfsBacklog, 600.0, 2).with_waits(false, 0.0);
        let mut sim = Sim::new(line.clone(), 17);
        let mut mask = vec![false; line.n_actions()];
        p.reset(17);
        let wait = line.n_actions() - 1;
        while !sim.done() {
            for k in 0..sim.pending().len() {
                let r = sim.pending()[k] as usize;
                sim.action_mask(r, &mut mask);
                let x = p.decide(&sim, r, &mask);
                assert!(x != wait || !mask[..wait].iter().any(|&m| m));
                sim.act(r, x).unwrap();
            }
            sim.advance();
        }
    }

    /// The decision's drawn futures are the live state resampled: a
    /// candidate's score on future `f` is the score of a fresh copy of the
    /// live simulator resampled with the future's seed, for every task of
    /// every decision over part of a shift (a stale or missing draw, or a
    /// wrong seed, scores differently).
    #[test]
    fn drawn_futures_score_as_a_fresh_resampled_copy() {
        let line = short_case();
        let (horizon, nf) = (300.0, 3);
        let mut p = Rollout::new(RuleKind::BottleneckNearestRobot, horizon, nf as u32);
        let mut reference = Rule::new(RuleKind::BottleneckNearestRobot);
        let mut sim = Sim::new(line.clone(), 21);
        p.reset(21);
        let mut mask = vec![false; line.n_actions()];
        let mut scratch = Vec::new();
        let mut decisions = 0u64;
        while !sim.done() && decisions < 30 {
            for k in 0..sim.pending().len() {
                let r = sim.pending()[k] as usize;
                sim.action_mask(r, &mut mask);
                let key = splitmix(decisions);
                p.draw_futures(&sim, key, nf);
                for a in (0..mask.len()).filter(|&a| mask[a]) {
                    for f in 0..nf {
                        let got = p.score(r, a, f);
                        let mut c = sim.clone();
                        c.resample_future(splitmix(key ^ f as u64));
                        c.act(r, a).unwrap();
                        reference
                            .decide_epoch(&mut Epoch::lenient(&mut c, &mut scratch))
                            .unwrap();
                        c.advance();
                        let end = c.time_s() + horizon;
                        while !c.done() && c.time_s() < end {
                            reference
                                .decide_epoch(&mut Epoch::lenient(&mut c, &mut scratch))
                                .unwrap();
                            c.advance();
                        }
                        let want = satisfied(&c) - 0.01 * c.ppl();
                        assert_eq!(
                            got.to_bits(),
                            want.to_bits(),
                            "decision {decisions}, action {a}, future {f}"
                        );
                    }
                }
                decisions += 1;
                let x = p.decide(&sim, r, &mask);
                sim.act(r, x).unwrap();
            }
            sim.advance();
        }
        assert_eq!(decisions, 30, "the shift had fewer decisions than checked");
    }

    /// A base rule that draws random numbers takes its draws in the order
    /// the look-aheads have always been played in (the base's choice on
    /// every future, then each candidate on every future): the bits of a
    /// short shift as `6933ccd` gave them, before the other bases' look-
    /// aheads were reordered to spare a copy.
    #[test]
    fn a_random_base_draws_in_the_order_it_always_did() {
        let mut line = (*short_case()).clone();
        line.horizon_s = 0.3 * 3600.0;
        let line = Arc::new(line);
        let mut sim = Sim::new(line, 4);
        let mut p = Rollout::new(RuleKind::Random, 120.0, 2);
        crate::eval::run_episode(&mut sim, &mut p, 4, &mut Vec::new()).unwrap();
        assert_eq!(sim.decisions(), 63);
        assert_eq!(sim.total_reward().to_bits(), 0xc05d_8cda_a326_9e72);
    }
}
