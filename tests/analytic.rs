//! Cases whose answer follows from the spec by hand: throughput of
//! failure-free serial lines, a single failing machine over many seeds, the
//! deterministic demand process, Poisson demand, PPL (Eq. 7) and the reward
//! (Eq. 6), and the failure process replayed from its own random stream.

mod support;

use fmsched::eval::run_episode;
use fmsched::sim::rng::{machine_stream, Stream};
use fmsched::{EpisodeMetrics, Line, Policy, Rule, RuleKind, Sim};
use std::sync::Arc;
use support::*;

fn episode(line: &Arc<Line>, policy: &mut dyn Policy, seed: u64) -> EpisodeMetrics {
    let mut sim = Sim::new(line.clone(), seed);
    run_episode(&mut sim, policy, seed, &mut Vec::new()).unwrap();
    sim.metrics()
}

fn produced(m: &EpisodeMetrics) -> f64 {
    m.produced.iter().sum()
}

/// Cycle times `T_l + T_p + T_u`.
fn cts(times: &[(f64, f64, f64)]) -> Vec<f64> {
    times.iter().map(|&(l, p, u)| l + p + u).collect()
}

/// Output of a failure-free serial line whose machines are served the
/// moment they can work.
///
/// Derivation (spec 1-3). Unit `k` leaves `S_j` (its unload ends) at
/// `D_j(k)`. `S_j` can start loading unit `k` once it has unloaded unit
/// `k-1` and unit `k` is in `B_{j-1}`, i.e. at `max(D_j(k-1), D_{j-1}(k))`
/// (with `D_0(k) = 0`: the source is unlimited, `D_j(0) = 0`); with a robot
/// already there (no travel) and room downstream (buffers that never fill),
/// loading, processing and unloading follow back to back:
/// `D_j(k) = max(D_j(k-1), D_{j-1}(k)) + CT_j`. (If unit `k` arrives while
/// `S_j` is still unloading `k-1`, the task was "unload only" and the load
/// is a new task at `D_j(k-1)`; if it is there already, the task was
/// "unload, then load": the same time either way.) This is the tandem
/// recursion whose solution is the heaviest lattice path:
/// `D_M(k) = sum_j CT_j + (k-1) max_j CT_j`. A unit whose unload ends at
/// exactly `H` counts (the end of the shift comes after the events at `H`).
/// So `Y(H) = floor((H - sum CT) / CT_max) + 1` when `H >= sum CT`: the
/// horizon over the largest cycle time, less the first part's ramp-up
/// `(sum CT - CT_max) / CT_max`, which is under one part when the other
/// machines' cycle times add up to less than `CT_max`.
fn serial_output(times: &[(f64, f64, f64)], horizon_s: f64) -> f64 {
    let ct = cts(times);
    let sum: f64 = ct.iter().sum();
    let max = ct.iter().cloned().fold(0.0, f64::max);
    if horizon_s < sum {
        0.0
    } else {
        ((horizon_s - sum) / max).floor() + 1.0
    }
}

/// Integer times, so every sum above is exact in f64.
const SERIAL_LINES: &[&[(f64, f64, f64)]] = &[
    &[(15.0, 60.0, 10.0)],
    &[(5.0, 30.0, 5.0), (15.0, 60.0, 10.0), (4.0, 20.0, 3.0)],
    &[(15.0, 70.0, 10.0), (5.0, 30.0, 5.0), (5.0, 50.0, 5.0)],
    &[
        (2.0, 10.0, 3.0),
        (5.0, 30.0, 5.0),
        (7.0, 11.0, 2.0),
        (9.0, 81.0, 7.0),
    ],
    &[
        (5.0, 40.0, 5.0),
        (5.0, 60.0, 5.0),
        (5.0, 30.0, 5.0),
        (5.0, 50.0, 5.0),
        (3.0, 17.0, 1.0),
    ],
];

/// (a) No failures, one type, robots never the constraint: `n = M` robots
/// and no travel time, so whenever machines can work there are at least as
/// many idle robots as such machines and every one is served at once, by
/// every deterministic rule (each takes some feasible machine and there,
/// loads when it can). Buffers of 10,000 never fill in a shift.
#[test]
fn failure_free_serial_line_runs_at_the_bottleneck_rate() {
    for times in SERIAL_LINES {
        for horizon_h in [0.5, 8.0] {
            let mut d = LineDef::serial(times, 10_000, times.len() as u32);
            d.horizon_h = horizon_h;
            let line = d.build();
            let want = serial_output(times, line.horizon_s);
            for kind in [
                RuleKind::FcfsBacklog,
                RuleKind::Nearest,
                RuleKind::OwPriority,
                RuleKind::MinOutgoingSpace,
            ] {
                let m = episode(&line, &mut Rule::new(kind), 1);
                assert_eq!(produced(&m), want, "{times:?} H {horizon_h} h {kind:?}");
                // Nothing waits for a robot that is not there.
                assert!(m.robots.iter().all(|r| r.travel == 0.0));
            }
        }
    }
}

/// (a) The same with travel time: each robot starts at its own machine and
/// serves only it, so no robot ever moves and travel costs nothing.
#[test]
fn dedicated_robots_do_not_travel() {
    for times in SERIAL_LINES {
        let mut d = LineDef::serial(times, 10_000, times.len() as u32);
        d.travel_s = 5.0;
        d.horizon_h = 8.0;
        d.start = Some((1..=times.len()).map(|j| format!("S{j}")).collect());
        let line = d.build();
        let m = episode(&line, &mut Dedicated { hold: None }, 1);
        assert_eq!(
            produced(&m),
            serial_output(times, line.horizon_s),
            "{times:?}"
        );
        assert!(m.robots.iter().all(|r| r.travel == 0.0));
    }
}

/// (a) The output is within one part of the horizon over the largest cycle
/// time once the first part's ramp-up (the other machines' cycle times) is
/// taken off the horizon; and a unit finished at exactly the horizon counts.
#[test]
fn output_is_horizon_over_largest_cycle_time_within_a_part() {
    // CT = 20, 85, 20, 30: ramp-up 70 < 85.
    let times = [
        (5.0, 10.0, 5.0),
        (15.0, 60.0, 10.0),
        (5.0, 10.0, 5.0),
        (5.0, 20.0, 5.0),
    ];
    for horizon_h in [1.0, 3.0, 8.0, 10.5] {
        let mut d = LineDef::serial(&times, 10_000, 4);
        d.horizon_h = horizon_h;
        let line = d.build();
        let y = produced(&episode(&line, &mut Rule::new(RuleKind::FcfsBacklog), 0));
        // Y = floor((H - 70) / 85 - 1) + 1: within one part of the horizon
        // over the largest cycle time less the ramp-up of 70 / 85 parts.
        let rate = (line.horizon_s - 70.0) / 85.0;
        assert!(
            (y - rate).abs() <= 1.0,
            "H {horizon_h} h: {y} vs (H - ramp) / CT {rate}"
        );
        assert_eq!(y, serial_output(&times, line.horizon_s));
    }
    // 8 h: (28800 - 155) / 85 = 337 exactly: the 338th unit leaves at H.
    let mut d = LineDef::serial(&times, 10_000, 4);
    d.horizon_h = 8.0;
    let y = produced(&episode(
        &d.build(),
        &mut Rule::new(RuleKind::FcfsBacklog),
        0,
    ));
    assert_eq!(y, 338.0);
}

/// One robot, two machines, long processing, travel 5 s: every move of
/// the robot follows from the spec (traced by hand, see below).
#[test]
fn one_robot_two_machines_trace() {
    // T_l = T_u = 10, T_p = 1000 on both; the robot starts at S1.
    //   0- 10 load S1; S1 processes 10-1010.
    //   1010-1020 unload S1 (part into B1), 1020-1030 load S1 (proc to 2030).
    //   1030-1035 travel to S2, 1035-1045 load S2 (proc to 2045).
    //   2030: S1 done; robot at S2 travels 2030-2035, unloads 2035-2045,
    //         loads 2045-2055 (proc to 3055).
    //   2055: S2 (done at 2045) is the only task: travel 2055-2060, unload
    //         2060-2070 (unit 1 out at 2070), load 2070-2080 (proc to 3080).
    //   3055: S1 done: travel, unload, load: 3055-3080 (proc to 4080).
    //   3080: S2 done: travel, unload (unit 2 at 3095), load: 3080-3105.
    // From then on each machine completes a cycle every
    // T_travel + T_u + T_l + T_p = 1025 s, and unit k leaves at
    // 2070 + (k - 1) * 1025.
    // Units leave only inside tasks, so check by horizons just before and
    // just after each predicted exit: Y(t_k - 0.5) = k - 1, Y(t_k + 0.5) = k.
    let times = [(10.0, 1000.0, 10.0), (10.0, 1000.0, 10.0)];
    for k in 1..=27u32 {
        let t_k = 2070.0 + (k - 1) as f64 * 1025.0;
        for (dt, want) in [(-0.5, k - 1), (0.5, k)] {
            let mut d = LineDef::serial(&times, 5, 1);
            d.travel_s = 5.0;
            d.horizon_h = (t_k + dt) / 3600.0;
            let line = d.build();
            let m = episode(&line, &mut Rule::new(RuleKind::FcfsBacklog), 0);
            assert_eq!(produced(&m), want as f64, "horizon {} s", t_k + dt);
            if k > 1 {
                // The robot travels between the machines for every task.
                assert!(m.robots[0].travel > 0.0);
            }
        }
    }
}

/// Expected up time of a machine over `[0, h]` that starts up, with
/// exponential up (`mtbf`) and down (`mttr`) periods: with `a = 1/mtbf +
/// 1/mttr`, `P(up at t) = e + (1 - e) exp(-a t)`, so
/// `E[U] = e h + (1 - e) (1 - exp(-a h)) / a`.
fn expected_uptime(mtbf: f64, mttr: f64, h: f64) -> f64 {
    let e = mtbf / (mtbf + mttr);
    let a = 1.0 / mtbf + 1.0 / mttr;
    e * h + (1.0 - e) * (1.0 - (-a * h).exp()) / a
}

fn mean_sd(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

/// (b) A single failing machine, fast ones around it, large buffers, and
/// robots never the constraint (n = M, no travel).
///
/// S1 (CT 20) feeds S2 (CT 85, MTBF 16 min, MTTR 5 min) feeds S3 (CT 20).
/// From `CT_1` on, `B_1` always holds a part when S2 wants one, and S3 is
/// always free when a part leaves S2, so S2 works whenever it is up in
/// `[CT_1, H - CT_3]` (operations are suspended while down and resume) and
/// `Y = floor(U_2[CT_1, H - CT_3] / CT_2)`. Per episode this gives
/// `floor((H - down - CT_1 - CT_3) / CT_2) <= Y <= floor((H - down) / CT_2)`
/// with `down` the realised downtime over the shift. Over seeds, the mean
/// is near `E[U] / CT_2`, i.e. the long-run `e / CT` per second plus the
/// transient of starting up.
#[test]
fn single_failing_machine_long_run_output() {
    let times = [(5.0, 10.0, 5.0), (15.0, 60.0, 10.0), (5.0, 10.0, 5.0)];
    let mut d = LineDef::serial(&times, 10_000, 3);
    d.machines[1].fail = Some((16.0, 5.0));
    d.horizon_h = 8.0;
    let line = d.build();
    let h = line.horizon_s;
    let (ct1, ct2, ct3) = (20.0, 85.0, 20.0);
    let n = 200;
    let mut ys = vec![];
    let mut downs = vec![];
    let mut rule = Rule::new(RuleKind::FcfsBacklog);
    let mut sim = Sim::new(line.clone(), 0);
    let mut mask = vec![];
    for seed in 0..n {
        run_episode(&mut sim, &mut rule, seed, &mut mask).unwrap();
        let m = sim.metrics();
        let y = produced(&m);
        // The downtime as the spec defines it (replayed, so that this test
        // checks the dynamics, not the metrics' bookkeeping).
        let down = replayed_downtime(&line, seed, 1);
        let lo = ((h - down - ct1 - ct3) / ct2).floor();
        let hi = ((h - down) / ct2).floor();
        assert!(
            lo <= y && y <= hi,
            "seed {seed}: Y {y} not in [{lo}, {hi}] (down {down})"
        );
        ys.push(y);
        downs.push(down);
    }
    // Downtime: mean over seeds within 4 standard errors of its expectation
    // H - E[U] (CLT over 200 independent episodes; a false alarm has odds
    // below 1e-4).
    let (mtbf, mttr) = (960.0, 300.0);
    let eu = expected_uptime(mtbf, mttr, h);
    let (md, sd_d) = mean_sd(&downs);
    let se_d = sd_d / (n as f64).sqrt();
    assert!(
        (md - (h - eu)).abs() <= 4.0 * se_d,
        "mean downtime {md} vs expected {} (se {se_d})",
        h - eu
    );
    // Output: E[Y] lies within the per-episode bracket's expectation,
    // [E[U] - CT_1 - CT_3 - CT_2, E[U]] / CT_2 (the floor costs less than
    // one part); the sample mean within 4 standard errors of that range.
    let (my, sd_y) = mean_sd(&ys);
    let se_y = sd_y / (n as f64).sqrt();
    eprintln!(
        "single failing machine, {n} seeds: mean Y {my:.2} (sd {sd_y:.2}), E[U]/CT {:.2}, e H/CT {:.2}; mean downtime {md:.0} s (sd {sd_d:.0}), expected {:.0}",
        eu / ct2,
        mtbf / (mtbf + mttr) * h / ct2,
        h - eu
    );
    let lo = (eu - ct1 - ct3 - ct2) / ct2 - 4.0 * se_y;
    let hi = eu / ct2 + 4.0 * se_y;
    assert!(lo <= my && my <= hi, "mean output {my} not in [{lo}, {hi}]");
    // Which is the long-run e / CT per second up to the transient of
    // starting up (E[U] - e H), the bracket, and the sampling error.
    let e = mtbf / (mtbf + mttr);
    let long_run = e * h / ct2;
    let slack = (eu - e * h) / ct2 + (ct1 + ct2 + ct3) / ct2 + 4.0 * se_y;
    assert!(
        (my - long_run).abs() <= slack,
        "{my} vs e H / CT = {long_run}"
    );
    // The sample spread is what the alternating renewal process implies:
    // Var U(H) ~ 2 H / (a^3 mtbf mttr) with a = 1/mtbf + 1/mttr, i.e. an sd
    // of about 1560 s here; allow a factor 1.5 either way (the sample sd of
    // 200 draws is within 15% with overwhelming probability).
    let a = 1.0 / mtbf + 1.0 / mttr;
    let sd_theory = (2.0 * h / (a.powi(3) * mtbf * mttr)).sqrt();
    assert!(
        sd_d > sd_theory / 1.5 && sd_d < sd_theory * 1.5,
        "downtime sd {sd_d} vs {sd_theory}"
    );
}

/// The realised downtime in the metrics is exactly the machine's own
/// failure stream replayed (see [`replayed_downtime`]), whatever the
/// schedule, including a down period still open at the end of the shift.
#[test]
fn downtime_is_the_failure_stream_replayed() {
    let line = case_study();
    for seed in 0..30u64 {
        let m = episode(&line, &mut Rule::new(RuleKind::FcfsBacklog), seed);
        for j in 0..line.n_machines() {
            let down = replayed_downtime(&line, seed, j);
            // Sums of at most ~40 periods: 1e-9 s covers the rounding.
            assert!(
                (m.downtime_s[j] - down).abs() < 1e-9,
                "seed {seed} machine {j}: downtime {} vs replayed {down}",
                m.downtime_s[j]
            );
        }
    }
}

/// Downtime of machine `j` over the shift of episode `seed`, replayed from
/// the machine's own random stream (spec 2 and 6), independently of the
/// simulator: up ~ Exp(MTBF), down ~ Exp(MTTR), alternating from up at 0,
/// clipped at the horizon.
fn replayed_downtime(line: &Line, seed: u64, j: usize) -> f64 {
    let mc = &line.machines[j];
    let Some(mtbf) = mc.mtbf_s else {
        return 0.0;
    };
    let h = line.horizon_s;
    let mut s = Stream::new(seed, machine_stream(j));
    let mut t = s.exponential(mtbf);
    let mut down = 0.0;
    while t < h {
        let repair = t + s.exponential(mc.mttr_s);
        down += repair.min(h) - t;
        t = repair + s.exponential(mtbf);
    }
    down
}

/// Waits whatever happens; the simulator then runs from order to order.
struct Idle;
impl Policy for Idle {
    fn name(&self) -> String {
        "idle".into()
    }
    fn decide(&mut self, sim: &Sim, _: usize, _: &[bool]) -> usize {
        sim.line().n_actions() - 1
    }
}

/// (c) Deterministic demand: `D_l(t) = floor(t * rate * mix_l / 3600)`,
/// orders at `t` included, at every epoch and at the end of the shift.
#[test]
fn deterministic_demand_is_the_floor_of_rate_times_time() {
    // 48/h with mix 1:3 -> 12/h and 36/h, one order every 300 s and 100 s
    // (exact in binary, so `floor` is not at the mercy of rounding).
    let mut d = LineDef::serial(&[(5.0, 50.0, 5.0), (5.0, 40.0, 5.0)], 10, 2);
    d.products
        .push(("P2".into(), vec!["S1".into(), "S2".into()]));
    d.rate_per_h = 48.0;
    d.mix = vec![1.0, 3.0];
    d.horizon_h = 2.5;
    let line = d.build();
    let rates = [12.0, 36.0];
    for policy in [
        &mut Idle as &mut dyn Policy,
        &mut Rule::new(RuleKind::FcfsBacklog),
    ] {
        let mut sim = Sim::new(line.clone(), 0);
        let mut mask = vec![false; line.n_actions()];
        let mut epochs = 0;
        loop {
            let t = sim.time_s();
            for (l, &rate) in rates.iter().enumerate() {
                let want = (t * rate / 3600.0).floor();
                assert_eq!(sim.plant_state().demand[l], want, "type {l} at {t} s");
            }
            if sim.done() {
                break;
            }
            epochs += 1;
            for k in 0..sim.pending().len() {
                let r = sim.pending()[k] as usize;
                sim.action_mask(r, &mut mask);
                let a = policy.decide(&sim, r, &mask);
                sim.act(r, a).unwrap();
            }
            sim.advance();
        }
        // At least one epoch per order of the faster type under Idle; the
        // rule's line has some too.
        assert!(epochs > 20, "{epochs} epochs");
        // 2.5 h: 30 and 90 orders, the last of each at exactly H.
        assert_eq!(sim.metrics().demand, vec![30.0, 90.0]);
    }
}

/// Poisson demand: per type, the count over a shift is Poisson with mean
/// `rate * mix_l * H / 3600`; the mean over 400 seeds lies within 4
/// standard errors `sqrt(mean / 400)` of it.
#[test]
fn poisson_demand_has_the_configured_rate_and_mix() {
    let mut d = LineDef::serial(&[(5.0, 50.0, 5.0)], 1, 1);
    d.buffers.clear();
    d.products.push(("P2".into(), vec!["S1".into()]));
    d.products.push(("P3".into(), vec!["S1".into()]));
    d.process = "poisson".into();
    d.rate_per_h = 32.0;
    d.mix = vec![1.0, 2.0, 5.0];
    d.horizon_h = 8.0;
    let line = d.build();
    let n = 400;
    let mut sums = [0.0; 3];
    for seed in 0..n {
        let m = episode(&line, &mut Idle, seed);
        for (sum, d) in sums.iter_mut().zip(&m.demand) {
            *sum += d;
        }
    }
    for (l, w) in [1.0, 2.0, 5.0].iter().enumerate() {
        let mean = 32.0 * 8.0 * w / 8.0;
        let got = sums[l] / n as f64;
        let se = (mean / n as f64).sqrt();
        assert!(
            (got - mean).abs() <= 4.0 * se,
            "type {l}: {got} vs {mean} (se {se})"
        );
    }
}

/// (d) PPL with no failures and a bottleneck that is never starved (S1,
/// the slowest) and always served at once (its own robot, standing at it):
/// it never stands still, so PPL is zero.
#[test]
fn ppl_is_zero_when_the_bottleneck_never_stops() {
    let times = [(15.0, 70.0, 10.0), (5.0, 40.0, 5.0), (5.0, 60.0, 5.0)];
    let mut d = LineDef::serial(&times, 3, 3);
    d.travel_s = 5.0;
    d.horizon_h = 8.0;
    d.start = Some(vec!["S1".into(), "S2".into(), "S3".into()]);
    let line = d.build();
    assert_eq!(line.bottleneck, 0);
    let m = episode(&line, &mut Dedicated { hold: None }, 0);
    assert!(m.ppl.abs() < 1e-9, "PPL {}", m.ppl);
    assert_eq!(m.machines[0].busy, 1.0);
    assert_eq!(produced(&m), serial_output(&times, line.horizon_s));
    // The same under fcfs-backlog with robots never the constraint.
    let mut d = LineDef::serial(&times, 10_000, 3);
    d.horizon_h = 8.0;
    let m = episode(&d.build(), &mut Rule::new(RuleKind::FcfsBacklog), 0);
    assert!(m.ppl.abs() < 1e-9, "PPL {}", m.ppl);
}

/// Records when the held machine is first served.
struct Recording {
    inner: Dedicated,
    first_on_held: Option<f64>,
}
impl Policy for Recording {
    fn name(&self) -> String {
        "recording".into()
    }
    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
        let a = self.inner.decide(sim, robot, mask);
        let (hj, _) = self.inner.hold.unwrap();
        let lp1 = sim.line().n_products() + 1;
        if a < sim.line().n_actions() - 1 && a / lp1 == hj && self.first_on_held.is_none() {
            self.first_on_held = Some(sim.time_s());
        }
        a
    }
}

/// (d) A forced stoppage of the bottleneck yields
/// `PPL = D_sc / (CT_sc + T_travel)`: the bottleneck (S1) is left idle
/// until the first epoch after 1000 s, otherwise it never stops; and with
/// reward weights (ppl 1, delay 0, surfeit 0) the episode's reward is
/// exactly -PPL (Eq. 6).
#[test]
fn ppl_of_a_forced_stoppage() {
    let times = [(15.0, 70.0, 10.0), (5.0, 40.0, 5.0), (5.0, 60.0, 5.0)];
    let mut d = LineDef::serial(&times, 3, 3);
    d.travel_s = 5.0;
    d.horizon_h = 8.0;
    d.start = Some(vec!["S1".into(), "S2".into(), "S3".into()]);
    d.reward = Some((1.0, vec![0.0], vec![0.0]));
    let line = d.build();
    let mut p = Recording {
        inner: Dedicated {
            hold: Some((0, 1000.0)),
        },
        first_on_held: None,
    };
    let m = episode(&line, &mut p, 0);
    // Orders (60/h, deterministic) make an epoch every 60 s: 1020 s.
    let stop = p.first_on_held.unwrap();
    assert_eq!(stop, 1020.0);
    let unit = 95.0 + 5.0;
    assert!(
        (m.ppl - stop / unit).abs() < 1e-9,
        "PPL {} vs {}",
        m.ppl,
        stop / unit
    );
    assert!(
        (m.reward + m.ppl).abs() < 1e-9,
        "reward {} vs -PPL {}",
        m.reward,
        m.ppl
    );
    // And the line then runs at the bottleneck's rate from 1020 s.
    assert_eq!(produced(&m), serial_output(&times, line.horizon_s - stop));
}

/// (d) A failing bottleneck that is otherwise never idle: its PPL is its
/// downtime over `CT_sc + T_travel`, seed by seed.
#[test]
fn ppl_of_a_failing_bottleneck_is_its_downtime() {
    let times = [(15.0, 70.0, 10.0), (5.0, 40.0, 5.0), (5.0, 60.0, 5.0)];
    let mut d = LineDef::serial(&times, 3, 3);
    d.travel_s = 5.0;
    d.horizon_h = 8.0;
    d.start = Some(vec!["S1".into(), "S2".into(), "S3".into()]);
    d.machines[0].fail = Some((16.0, 5.0));
    let line = d.build();
    assert_eq!(line.bottleneck, 0);
    for seed in 0..20 {
        let m = episode(&line, &mut Dedicated { hold: None }, seed);
        let down = replayed_downtime(&line, seed, 0);
        let want = down / 100.0;
        assert!(down > 0.0);
        assert!(
            (m.ppl - want).abs() < 1e-9,
            "seed {seed}: PPL {} vs {want}",
            m.ppl
        );
    }
}

/// Eq. 6, step by step, on the case study and a line with surfeit weights:
/// `r = -w_ppl dPPL - sum w_d max(0, D - Y) + sum w_s max(0, Y - D)`, with
/// `D`, `Y` at the end of the interval.
#[test]
fn reward_follows_eq_6() {
    let mut d = LineDef::serial(&[(5.0, 20.0, 5.0), (5.0, 30.0, 5.0)], 4, 2);
    d.products
        .push(("P2".into(), vec!["S1".into(), "S2".into()]));
    d.mix = vec![1.0, 1.0];
    d.rate_per_h = 20.0;
    d.reward = Some((2.0, vec![0.5, 1.5], vec![0.25, 3.0]));
    d.machines[0].fail = Some((10.0, 3.0));
    d.travel_s = 3.0;
    for line in [case_study(), d.build()] {
        let w = &line.reward;
        let mut sim = Sim::new(line.clone(), 11);
        let mut rule = Rule::new(RuleKind::FcfsBacklog);
        let mut mask = vec![false; line.n_actions()];
        let mut total = 0.0;
        let mut surfeit_seen = false;
        while !sim.done() {
            for k in 0..sim.pending().len() {
                let r = sim.pending()[k] as usize;
                sim.action_mask(r, &mut mask);
                let a = rule.decide(&sim, r, &mask);
                sim.act(r, a).unwrap();
            }
            let ppl0 = sim.ppl();
            let step = sim.advance();
            let ps = sim.plant_state();
            let mut want = -w.ppl * (sim.ppl() - ppl0);
            for l in 0..line.n_products() {
                let gap = ps.demand[l] - ps.produced[l];
                want -= w.delay[l] * gap.max(0.0);
                want += w.surfeit[l] * (-gap).max(0.0);
                surfeit_seen |= gap < 0.0;
            }
            assert!(
                (step.reward - want).abs() < 1e-9,
                "at {}: {} vs {want}",
                step.time_s,
                step.reward
            );
            total += step.reward;
        }
        assert!((sim.metrics().reward - total).abs() < 1e-6 * (1.0 + total.abs()));
        if line.name == "serial" {
            assert!(surfeit_seen, "the test line should overproduce some time");
        }
    }
}

/// The LP bound of docs/model.md §7 on cases solvable by hand.
#[test]
fn upper_bound_by_hand() {
    use fmsched::bound::{expected_upper_bound, upper_bound};
    let close = |a: f64, b: f64| (a - b).abs() < 1e-6 * (1.0 + b.abs());
    // One machine, CT 85, no failures: min(D, H / CT).
    let mut d = LineDef::serial(&[(15.0, 60.0, 10.0)], 1, 1);
    d.buffers.clear();
    d.horizon_h = 8.0;
    let line = d.build();
    assert!(close(
        upper_bound(&line, &[0.0], &[1000.0]).unwrap(),
        28800.0 / 85.0
    ));
    assert!(close(upper_bound(&line, &[0.0], &[100.0]).unwrap(), 100.0));
    // Downtime takes machine time away: (H - down) / CT.
    assert!(close(
        upper_bound(&line, &[8800.0], &[1000.0]).unwrap(),
        20000.0 / 85.0
    ));
    // Two machines of CT 30 (T_l + T_u = 25 each), one robot: the robot
    // needs 50 s per unit, so H / 50 = 576 < H / 30 = 960.
    let mut d = LineDef::serial(&[(15.0, 5.0, 10.0), (15.0, 5.0, 10.0)], 5, 1);
    d.horizon_h = 8.0;
    let line = d.build();
    assert!(close(
        upper_bound(&line, &[0.0, 0.0], &[5000.0]).unwrap(),
        576.0
    ));
    // Two robots: the machines bind again, 960.
    d.robots = 2;
    let line2 = d.build();
    assert!(close(
        upper_bound(&line2, &[0.0, 0.0], &[5000.0]).unwrap(),
        960.0
    ));
    // Initial parts past S1 need no time on S1: with 4 parts in B1 and S1
    // down all shift, exactly those 4 can still come out.
    d.buffers[0].initial = vec![("P1".into(), 4)];
    let line3 = d.build();
    assert!(close(
        upper_bound(&line3, &[28800.0, 0.0], &[5000.0]).unwrap(),
        4.0
    ));
    // The case study with expected downtime and demand: S1 carries every
    // unit at CT 85 in e_1 H = 16/21 * 28800 s, i.e. 258.1 units; S3
    // carries P1 and P3 at 95 s in 22/26 H (256.5); expected demand is
    // 3 * 85.33 = 256, which binds.
    let cs = case_study();
    assert!(close(expected_upper_bound(&cs).unwrap(), 256.0));
    // P1 only: 200 demanded is within every machine's capacity; with 300
    // demanded, S3 (P1 at 95 s in 22/26 H: 256.5) binds before S1 (258.1).
    let down: Vec<f64> = cs
        .machines
        .iter()
        .map(|m| (1.0 - m.efficiency()) * cs.horizon_s)
        .collect();
    assert!(close(
        upper_bound(&cs, &down, &[200.0, 0.0, 0.0]).unwrap(),
        200.0
    ));
    let s3 = 22.0 / 26.0 * 28800.0 / 95.0;
    assert!(close(
        upper_bound(&cs, &down, &[300.0, 0.0, 0.0]).unwrap(),
        s3
    ));
}
