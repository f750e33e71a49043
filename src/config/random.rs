//! Random lines drawn from the ranges of the paper's study (section 5.1,
//! docs/model.md §8), each valid by construction.
//!
//! What is drawn, uniformly and independently unless said otherwise:
//! - machines `M` in `3..=10`, robots in `1..=6`, product types in `2..=6`;
//! - per machine: `T_p` in `[50, 90]` s (one time for every type), `T_l` and
//!   `T_u` in `[5, 25]` s, MTBF in `[10, 25]` min, MTTR in `[2, 6]` min, all
//!   rounded to 0.1;
//! - per buffer: capacity in `10..=50`, starting empty;
//! - routes: every type starts at `S_1` and ends at `S_M`; each machine in
//!   between is on a type's route with probability 1/2; a machine left on no
//!   route is then added to the route of one type drawn at random (so every
//!   machine is on a route and routes stay in line order);
//! - travel between adjacent machines `T_travel` in `[3, 8]` s, rounded to
//!   0.5 (the paper's case study has 5 s; the paper gives no range);
//! - demand mix: integer weights in `1..=3` per type; all robots start at `S_1`;
//! - demand: Poisson, at a fraction `f` in `[0.80, 0.95]` (rounded to 0.01) of
//!   the line's capacity for that mix, rounded to 0.1 units/h. The capacity is
//!   the largest rate of the mix that every resource can serve on average:
//!   `min_j e_j * 3600 / sum_l mix_l CT_jl` over the machines, and for the
//!   robots `n * 3600 / sum_l mix_l sum_{j on route l} (T_l,j + T_u,j + d T_travel)`,
//!   where `d` is the mean distance in machine positions between two robot
//!   tasks drawn independently from where the tasks are (one task per machine
//!   on a route per unit). Without that travel allowance, which the bound of
//!   docs/model.md §7 leaves out, lines of many machines and one robot were given demand
//!   no schedule could meet (attainment about 0.35 under every rule). The
//!   paper's case study runs at about 0.99 of this capacity; `f < 1` keeps
//!   random lines loaded but feasible before blocking, starvation and robots
//!   waiting for each other take their share;
//! - horizon 8 h; reward weights `ppl: 1`, `delay: 1` and `surfeit: 0` per type.
//!
//! The same `(seed, index)` gives the same line on every platform (ChaCha8,
//! stream `index` of `seed`).

use super::schema::{
    BufferSpec, DemandProcess, DemandSpec, LineFile, MachineSpec, ProcessingSpec, ProductSpec,
    RewardSpec, RobotsSpec,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Hours per episode of a generated line.
pub const HORIZON_H: f64 = 8.0;
/// Range of the demand rate as a fraction of capacity.
pub const LOAD_FRACTION: (f64, f64) = (0.80, 0.95);

fn round_to(x: f64, step: f64) -> f64 {
    // `(x / step).round() / (1 / step)` with an exact integer divisor gives
    // the double nearest to the decimal, so the YAML shows e.g. `63.7`.
    let inv = (1.0 / step).round();
    (x * inv).round() / inv
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64, step: f64) -> f64 {
    round_to(lo + (hi - lo) * rng.random::<f64>(), step).clamp(lo, hi)
}

/// The `index`-th random line of `seed`.
pub fn random_line(seed: u64, index: u64) -> LineFile {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index);
    let m: usize = rng.random_range(3..=10);
    let robots: u32 = rng.random_range(1..=6);
    let n_l: usize = rng.random_range(2..=6);

    let machine_names: Vec<String> = (1..=m).map(|j| format!("S{j}")).collect();
    let machines: Vec<MachineSpec> = machine_names
        .iter()
        .map(|name| MachineSpec {
            name: name.clone(),
            processing_s: ProcessingSpec::All(uniform(&mut rng, 50.0, 90.0, 0.1)),
            load_s: uniform(&mut rng, 5.0, 25.0, 0.1),
            unload_s: uniform(&mut rng, 5.0, 25.0, 0.1),
            mtbf_min: Some(uniform(&mut rng, 10.0, 25.0, 0.1)),
            mttr_min: Some(uniform(&mut rng, 2.0, 6.0, 0.1)),
        })
        .collect();
    let buffers: Vec<BufferSpec> = (1..m)
        .map(|_| BufferSpec {
            capacity: rng.random_range(10..=50),
            initial: Default::default(),
        })
        .collect();

    // on[l][j]: machine j on the route of type l.
    let mut on = vec![vec![false; m]; n_l];
    for route in on.iter_mut() {
        route[0] = true;
        route[m - 1] = true;
        for slot in route.iter_mut().take(m - 1).skip(1) {
            *slot = rng.random_bool(0.5);
        }
    }
    let covered: Vec<bool> = (0..m).map(|j| on.iter().any(|route| route[j])).collect();
    for (j, _) in covered.iter().enumerate().filter(|(_, &c)| !c) {
        let l = rng.random_range(0..n_l);
        on[l][j] = true;
    }
    let products: Vec<ProductSpec> = on
        .iter()
        .enumerate()
        .map(|(l, route)| ProductSpec {
            name: format!("P{}", l + 1),
            route: (0..m)
                .filter(|&j| route[j])
                .map(|j| machine_names[j].clone())
                .collect(),
        })
        .collect();

    let travel_s = uniform(&mut rng, 3.0, 8.0, 0.5);
    let mix: Vec<f64> = (0..n_l)
        .map(|_| rng.random_range(1..=3u32) as f64)
        .collect();
    let fraction = uniform(&mut rng, LOAD_FRACTION.0, LOAD_FRACTION.1, 0.01);

    let mix_sum: f64 = mix.iter().sum();
    let share: Vec<f64> = mix.iter().map(|x| x / mix_sum).collect();
    let capacity_per_h = capacity_per_h(&machines, &on, &share, robots, travel_s);
    let rate_per_h = round_to(fraction * capacity_per_h, 0.1).max(0.1);

    LineFile {
        name: format!("random-{seed}-{index:03}"),
        horizon_h: HORIZON_H,
        travel_s,
        robots: RobotsSpec {
            count: robots,
            start: Some(vec![machine_names[0].clone(); robots as usize]),
        },
        machines,
        buffers,
        products,
        demand: DemandSpec {
            process: DemandProcess::Poisson,
            rate_per_h,
            mix,
        },
        reward: Some(RewardSpec {
            ppl: 1.0,
            delay: Some(vec![1.0; n_l]),
            surfeit: Some(vec![0.0; n_l]),
        }),
        bottleneck: None,
        training: None,
    }
}

/// Units per hour of the mix `share` that every resource can serve on
/// average: each machine `j`, up a fraction `e_j` of the time, needs
/// `sum_l share_l CT_jl` seconds per unit; the robots need, per unit, one task
/// per machine on the route, each of `T_l + T_u` plus a travel allowance of
/// `d * T_travel`, with `d` the mean distance (in machine positions) between
/// two task locations drawn independently from the tasks' distribution over
/// the machines. The allowance is what the spec-7 bound leaves out: without it
/// a line of ten machines and one robot gets a demand it can never meet.
/// `on[l][j]`: machine `j` on the route of type `l`.
fn capacity_per_h(
    machines: &[MachineSpec],
    on: &[Vec<bool>],
    share: &[f64],
    robots: u32,
    travel_s: f64,
) -> f64 {
    let m = machines.len();
    let pt = |mc: &MachineSpec| match mc.processing_s {
        ProcessingSpec::All(t) => t,
        // Not drawn by this generator; the slowest type keeps the estimate safe.
        ProcessingSpec::PerType(ref map) => map.values().copied().fold(0.0, f64::max),
    };
    // Tasks per unit of the mix at each machine.
    let tasks: Vec<f64> = (0..m)
        .map(|j| {
            on.iter()
                .zip(share)
                .filter(|(route, _)| route[j])
                .map(|(_, s)| s)
                .sum()
        })
        .collect();
    let total: f64 = tasks.iter().sum();
    let mut distance = 0.0;
    for (i, wi) in tasks.iter().enumerate() {
        for (j, wj) in tasks.iter().enumerate() {
            distance += wi * wj * i.abs_diff(j) as f64;
        }
    }
    let distance = if total > 0.0 {
        distance / (total * total)
    } else {
        0.0
    };
    let mut capacity = f64::INFINITY;
    let mut robot_s = 0.0;
    for (j, mc) in machines.iter().enumerate() {
        let ct = pt(mc) + mc.load_s + mc.unload_s;
        let (mtbf, mttr) = (mc.mtbf_min.unwrap_or(1.0), mc.mttr_min.unwrap_or(0.0));
        let e = mtbf / (mtbf + mttr);
        if tasks[j] > 0.0 {
            capacity = capacity.min(e * 3600.0 / (tasks[j] * ct));
        }
        robot_s += tasks[j] * (mc.load_s + mc.unload_s + distance * travel_s);
    }
    if robot_s > 0.0 {
        capacity = capacity.min(robots as f64 * 3600.0 / robot_s);
    }
    capacity
}

/// The YAML text of a line file (serde-saphyr).
pub fn to_yaml(file: &LineFile) -> crate::error::Result<String> {
    serde_saphyr::to_string(file).map_err(|e| crate::error::Error::Yaml {
        input: file.name.clone(),
        message: format!("cannot serialise: {e}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{parse_file, parse_line};

    #[test]
    fn lines_are_valid_and_in_range() {
        for i in 0..200 {
            let f = random_line(7, i);
            let yaml = to_yaml(&f).unwrap();
            let line = parse_line(&yaml, "random")
                .unwrap_or_else(|e| panic!("line {i} invalid: {e}\n{yaml}"));
            assert!((3..=10).contains(&line.n_machines()));
            assert!((1..=6).contains(&line.n_robots()));
            assert!((2..=6).contains(&line.n_products()));
            assert_eq!(line.horizon_s, 8.0 * 3600.0);
            for mc in &line.machines {
                for (l, &t) in mc.processing_s.iter().enumerate() {
                    if line.routed(l, line.machine_index(&mc.name).unwrap()) {
                        assert!((50.0..=90.0).contains(&t));
                    }
                }
                assert!((5.0..=25.0).contains(&mc.load_s));
                assert!((5.0..=25.0).contains(&mc.unload_s));
                assert!((600.0..=1500.0).contains(&mc.mtbf_s.unwrap()));
                assert!((120.0..=360.0).contains(&mc.mttr_s));
            }
            for b in &line.buffers {
                assert!((10..=50).contains(&b.capacity));
            }
        }
    }

    /// The capacity of the module docs, recomputed from the validated line.
    fn capacity_of(line: &crate::line::Line) -> f64 {
        let (m, n_l) = (line.n_machines(), line.n_products());
        let mix = &line.demand.mix;
        let tasks: Vec<f64> = (0..m)
            .map(|j| {
                (0..n_l)
                    .filter(|&l| line.routed(l, j))
                    .map(|l| mix[l])
                    .sum()
            })
            .collect();
        let mut d = 0.0;
        for i in 0..m {
            for j in 0..m {
                d += tasks[i] * tasks[j] * (i as f64 - j as f64).abs();
            }
        }
        let total: f64 = tasks.iter().sum();
        d /= total * total;
        let mut cap = f64::INFINITY;
        let mut robot = 0.0;
        for (j, mc) in line.machines.iter().enumerate() {
            let work: f64 = (0..n_l)
                .filter(|&l| line.routed(l, j))
                .map(|l| mix[l] * line.cycle_time(j, l))
                .sum();
            cap = cap.min(mc.efficiency() * 3600.0 / work);
            robot += tasks[j] * (mc.load_s + mc.unload_s + d * line.travel_s);
        }
        cap.min(line.n_robots() as f64 * 3600.0 / robot)
    }

    #[test]
    fn demand_is_a_fraction_of_capacity() {
        let mut robot_bound = 0;
        for i in 0..200 {
            let f = random_line(3, i);
            let line = parse_line(&to_yaml(&f).unwrap(), "random").unwrap();
            let cap = capacity_of(&line);
            let rate = line.demand.rate_per_h;
            // f in [0.80, 0.95] (to 0.01), the rate rounded to 0.1.
            assert!(
                rate >= 0.80 * cap - 0.051 && rate <= 0.95 * cap + 0.051,
                "line {i}: rate {rate}, capacity {cap}"
            );
            // Feasible for the bound: the whole expected demand.
            let d = rate * HORIZON_H;
            let bound = crate::bound::expected_upper_bound(&line).unwrap();
            assert!(
                (bound - d).abs() < 1e-6 * d,
                "line {i}: bound {bound}, demand {d}"
            );
            // Where the robots' travel binds, the bound (no travel) would
            // still take more: the allowance is what lowered the demand.
            let mut g = f.clone();
            g.demand.rate_per_h = cap * 1.05;
            let at_cap = parse_line(&to_yaml(&g).unwrap(), "random").unwrap();
            let b = crate::bound::expected_upper_bound(&at_cap).unwrap();
            if b > cap * 1.05 * HORIZON_H - 1e-6 {
                robot_bound += 1;
            }
        }
        assert!(
            robot_bound > 10,
            "{robot_bound} lines limited by robot travel"
        );
    }

    #[test]
    fn same_seed_same_line_and_round_trip() {
        let a = to_yaml(&random_line(42, 5)).unwrap();
        assert_eq!(a, to_yaml(&random_line(42, 5)).unwrap());
        assert_ne!(a, to_yaml(&random_line(42, 6)).unwrap());
        assert_ne!(a, to_yaml(&random_line(43, 5)).unwrap());
        for i in 0..50 {
            let f = random_line(9, i);
            let yaml = to_yaml(&f).unwrap();
            let back = parse_file(&yaml, "random").unwrap();
            assert_eq!(
                serde_json::to_value(&f).unwrap(),
                serde_json::to_value(&back).unwrap()
            );
            assert_eq!(yaml, to_yaml(&back).unwrap());
        }
    }

    #[test]
    fn every_machine_is_on_a_route() {
        for i in 0..200 {
            let f = random_line(1, i);
            for mc in &f.machines {
                assert!(f.products.iter().any(|p| p.route.contains(&mc.name)));
            }
        }
    }
}
