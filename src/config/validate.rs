//! Semantic checks of a parsed [`LineFile`]: every problem is collected, each
//! with its field path and value, and only a fully valid file becomes a
//! [`Line`].

use super::schema::{LineFile, ProcessingSpec};
use crate::error::Issue;
use crate::line::{Buffer, Demand, Line, Machine, Product, RewardWeights};
use std::collections::HashMap;

/// Longest episode accepted, hours (about eleven years): longer ones are
/// almost certainly a unit mistake, and would make an episode run for ever.
pub const MAX_HORIZON_H: f64 = 100_000.0;

/// Longest operation, travel, MTBF or MTTR accepted, seconds (about 31
/// years, far beyond any horizon): the observations divide and subtract
/// times, and values near `f64::MAX` would make them infinite or NaN.
pub const MAX_TIME_S: f64 = 1e9;

/// Most events one episode may need, by the estimate of [`episode_events`]:
/// at the simulator's roughly 10 million events per second on one core (the
/// case study: 3,500 events in 0.4 ms) a whole shift then takes seconds, not
/// hours, which bounds any one call (`fms_sim_advance`, `fmsched simulate`
/// per episode). The lines fmsched ships need below 10,000. Lines above it are
/// refused at validation (orders far faster than the line can serve, failures
/// every few seconds over years, sub-second operations over a long horizon).
pub const MAX_EPISODE_EVENTS: f64 = 50e6;

/// Most product types a line may have: the bound's LP and the observation
/// grow with them (the LP took minutes with thousands).
pub const MAX_PRODUCTS: usize = 256;

struct Issues(Vec<Issue>);

impl Issues {
    fn push(&mut self, path: impl Into<String>, message: impl Into<String>) {
        self.0.push(Issue {
            path: path.into(),
            message: message.into(),
        });
    }
    /// A time or rate that must be finite and > 0.
    fn positive(&mut self, path: impl Into<String>, v: f64) -> bool {
        if !v.is_finite() || v <= 0.0 {
            self.push(path, format!("must be a finite number > 0, got {v}"));
            false
        } else {
            true
        }
    }
    /// A time in seconds: finite, > 0 (or >= 0 with `zero_ok`), at most
    /// [`MAX_TIME_S`].
    fn time(&mut self, path: impl Into<String>, v: f64, zero_ok: bool) -> bool {
        let path = path.into();
        let ok = if zero_ok {
            self.non_negative(path.clone(), v)
        } else {
            self.positive(path.clone(), v)
        };
        if ok && v > MAX_TIME_S {
            self.push(
                path,
                format!("at most {MAX_TIME_S:e} seconds (about 31 years), got {v}"),
            );
            return false;
        }
        ok
    }
    fn non_negative(&mut self, path: impl Into<String>, v: f64) -> bool {
        if !v.is_finite() || v < 0.0 {
            self.push(path, format!("must be a finite number >= 0, got {v}"));
            false
        } else {
            true
        }
    }
}

fn names_index<'a>(
    issues: &mut Issues,
    what: &str,
    names: impl Iterator<Item = &'a str>,
) -> HashMap<&'a str, usize> {
    let mut index = HashMap::new();
    for (i, n) in names.enumerate() {
        if n.trim().is_empty() {
            issues.push(format!("{what}[{i}].name"), "must not be empty");
        } else if let Some(first) = index.insert(n, i) {
            index.insert(n, first);
            issues.push(
                format!("{what}[{i}].name"),
                format!("duplicate name {n:?} (also {what}[{first}])"),
            );
        }
    }
    index
}

/// Check `file` and build the [`Line`], or return every problem found.
pub fn validate(file: LineFile) -> Result<Line, Vec<Issue>> {
    let mut is = Issues(Vec::new());
    if file.name.trim().is_empty() {
        is.push("name", "must not be empty");
    }
    if is.positive("horizon_h", file.horizon_h) && file.horizon_h > MAX_HORIZON_H {
        is.push(
            "horizon_h",
            format!(
                "at most {MAX_HORIZON_H} hours (an episode is one shift or run), got {}",
                file.horizon_h
            ),
        );
    }
    is.time("travel_s", file.travel_s, true);

    let m = file.machines.len();
    if m == 0 {
        is.push("machines", "the line needs at least one machine");
    } else if m > crate::line::MAX_MACHINES {
        is.push(
            "machines",
            format!(
                "at most {} machines are supported, got {m}",
                crate::line::MAX_MACHINES
            ),
        );
    }
    let l_count = file.products.len();
    if l_count > MAX_PRODUCTS {
        is.push(
            "products",
            format!("at most {MAX_PRODUCTS} product types are supported, got {l_count}"),
        );
        return Err(is.0);
    }
    if l_count == 0 {
        is.push("products", "the line needs at least one product type");
    }
    let machine_ix = names_index(
        &mut is,
        "machines",
        file.machines.iter().map(|m| m.name.as_str()),
    );
    let product_ix = names_index(
        &mut is,
        "products",
        file.products.iter().map(|p| p.name.as_str()),
    );

    // Routes.
    let mut products = Vec::with_capacity(l_count);
    for (l, p) in file.products.iter().enumerate() {
        let path = format!("products[{l}].route");
        let mut route = Vec::with_capacity(p.route.len());
        let mut ok = true;
        for (k, name) in p.route.iter().enumerate() {
            match machine_ix.get(name.as_str()) {
                Some(&j) => route.push(j),
                None => {
                    is.push(format!("{path}[{k}]"), format!("unknown machine {name:?}"));
                    ok = false;
                }
            }
        }
        if p.route.is_empty() {
            is.push(&path, "must not be empty");
        } else if ok && m > 0 {
            if route[0] != 0 {
                is.push(
                    &path,
                    format!(
                        "must start at the first machine {:?}, starts at {:?}",
                        file.machines[0].name, p.route[0]
                    ),
                );
            }
            if *route.last().unwrap_or(&0) != m - 1 {
                is.push(
                    &path,
                    format!(
                        "must end at the last machine {:?}, ends at {:?}",
                        file.machines[m - 1].name,
                        p.route.last().map(String::as_str).unwrap_or("")
                    ),
                );
            }
            for k in 1..route.len() {
                if route[k] <= route[k - 1] {
                    is.push(
                        format!("{path}[{k}]"),
                        format!(
                            "machines must be in line order: {:?} does not come after {:?}",
                            p.route[k],
                            p.route[k - 1]
                        ),
                    );
                }
            }
        }
        products.push(Product {
            name: p.name.clone(),
            route,
        });
    }
    let routed = |l: usize, j: usize| products[l].route.contains(&j);
    for (j, mc) in file.machines.iter().enumerate() {
        if l_count > 0 && !(0..l_count).any(|l| routed(l, j)) {
            is.push(
                format!("machines[{j}]"),
                format!("machine {:?} is on no product's route", mc.name),
            );
        }
    }

    // Machines.
    let mut machines = Vec::with_capacity(m);
    for (j, mc) in file.machines.iter().enumerate() {
        let path = format!("machines[{j}]");
        let first_issue = is.0.len();
        let mut processing_s = vec![0.0; l_count];
        match &mc.processing_s {
            ProcessingSpec::All(t) => {
                if is.time(format!("{path}.processing_s"), *t, false) {
                    for (l, p) in processing_s.iter_mut().enumerate() {
                        if routed(l, j) {
                            *p = *t;
                        }
                    }
                }
            }
            ProcessingSpec::PerType(map) => {
                for (name, &t) in map {
                    let fpath = format!("{path}.processing_s.{name}");
                    match product_ix.get(name.as_str()) {
                        None => is.push(fpath, format!("unknown product type {name:?}")),
                        Some(&l) if !routed(l, j) => is.push(
                            fpath,
                            format!(
                                "product {name:?} is not routed through machine {:?}",
                                mc.name
                            ),
                        ),
                        Some(&l) => {
                            if is.time(fpath, t, false) {
                                processing_s[l] = t;
                            }
                        }
                    }
                }
                for (l, p) in file.products.iter().enumerate() {
                    if routed(l, j) && !map.contains_key(&p.name) {
                        is.push(
                            format!("{path}.processing_s"),
                            format!(
                                "missing a time for product {:?}, which is routed through {:?}",
                                p.name, mc.name
                            ),
                        );
                    }
                }
            }
        }
        is.time(format!("{path}.load_s"), mc.load_s, false);
        is.time(format!("{path}.unload_s"), mc.unload_s, false);
        let (mtbf_s, mttr_s) = match (mc.mtbf_min, mc.mttr_min) {
            (None, None) => (None, 0.0),
            (Some(b), Some(r)) => {
                let okb = is.positive(format!("{path}.mtbf_min"), b)
                    && is.time(format!("{path}.mtbf_min (in seconds)"), b * 60.0, false);
                let okr = is.positive(format!("{path}.mttr_min"), r)
                    && is.time(format!("{path}.mttr_min (in seconds)"), r * 60.0, false);
                if okb && okr {
                    (Some(b * 60.0), r * 60.0)
                } else {
                    (None, 0.0)
                }
            }
            (Some(_), None) => {
                is.push(
                    format!("{path}.mttr_min"),
                    "missing: a machine with mtbf_min needs mttr_min too",
                );
                (None, 0.0)
            }
            (None, Some(_)) => {
                is.push(
                    format!("{path}.mtbf_min"),
                    "missing: a machine with mttr_min needs mtbf_min too",
                );
                (None, 0.0)
            }
        };
        // The index alone makes the reader count machines: name it too.
        let quoted = format!("{:?}", mc.name);
        for issue in &mut is.0[first_issue..] {
            if !issue.message.contains(&quoted) {
                issue.message.push_str(&format!(" (machine {quoted})"));
            }
        }
        machines.push(Machine {
            name: mc.name.clone(),
            processing_s,
            load_s: mc.load_s,
            unload_s: mc.unload_s,
            mtbf_s,
            mttr_s,
        });
    }

    // Buffers.
    let nb = m.saturating_sub(1);
    if file.buffers.len() != nb {
        is.push(
            "buffers",
            format!(
                "a line of {m} machines needs {nb} buffers (B_i in front of machine i+1), got {}",
                file.buffers.len()
            ),
        );
    }
    let mut buffers = Vec::with_capacity(nb);
    for (b, bs) in file.buffers.iter().enumerate() {
        let path = format!("buffers[{b}]");
        if bs.capacity == 0 {
            is.push(format!("{path}.capacity"), "must be at least 1, got 0");
        }
        let mut initial = vec![0u32; l_count];
        let mut total: u64 = 0;
        for (name, &n) in &bs.initial {
            let fpath = format!("{path}.initial.{name}");
            match product_ix.get(name.as_str()) {
                None => is.push(fpath, format!("unknown product type {name:?}")),
                Some(&l) => {
                    if b + 1 < m && !routed(l, b + 1) {
                        is.push(
                            fpath,
                            format!(
                                "buffer {b} holds parts for machine {:?}, which is not on the route of {name:?}",
                                file.machines[b + 1].name
                            ),
                        );
                    } else if b + 1 < m {
                        initial[l] = n;
                        total += n as u64;
                    }
                }
            }
        }
        if total > bs.capacity as u64 {
            is.push(
                format!("{path}.initial"),
                format!("{total} initial parts exceed the capacity {}", bs.capacity),
            );
        }
        buffers.push(Buffer {
            capacity: bs.capacity,
            initial,
        });
    }

    // Robots.
    if file.robots.count == 0 {
        is.push("robots.count", "must be at least 1, got 0");
    } else if file.robots.count > 64 {
        is.push(
            "robots.count",
            format!("at most 64 robots are supported, got {}", file.robots.count),
        );
    }
    let n = file.robots.count as usize;
    let robot_start = match &file.robots.start {
        None => vec![0; n.min(64)],
        Some(start) => {
            if start.len() != n {
                is.push(
                    "robots.start",
                    format!("needs one machine per robot ({n}), got {}", start.len()),
                );
            }
            start
                .iter()
                .enumerate()
                .map(|(r, name)| match machine_ix.get(name.as_str()) {
                    Some(&j) => j,
                    None => {
                        is.push(
                            format!("robots.start[{r}]"),
                            format!("unknown machine {name:?}"),
                        );
                        0
                    }
                })
                .collect()
        }
    };

    // Demand.
    is.positive("demand.rate_per_h", file.demand.rate_per_h);
    if file.demand.mix.len() != l_count {
        is.push(
            "demand.mix",
            format!(
                "needs one share per product type ({l_count}), got {}",
                file.demand.mix.len()
            ),
        );
    }
    let mut mix_ok = true;
    for (l, &x) in file.demand.mix.iter().enumerate() {
        mix_ok &= is.non_negative(format!("demand.mix[{l}]"), x);
    }
    let mix_sum: f64 = file.demand.mix.iter().sum();
    if mix_ok && mix_sum <= 0.0 {
        is.push("demand.mix", "at least one share must be > 0");
    }
    let mix: Vec<f64> = file.demand.mix.iter().map(|x| x / mix_sum).collect();

    // Reward.
    let reward = match &file.reward {
        None => RewardWeights {
            ppl: 1.0,
            delay: vec![1.0; l_count],
            surfeit: vec![0.0; l_count],
        },
        Some(r) => {
            if !r.ppl.is_finite() {
                is.push("reward.ppl", format!("must be finite, got {}", r.ppl));
            }
            let mut weights = |field: &str, v: &Option<Vec<f64>>, default: f64| -> Vec<f64> {
                match v {
                    None => vec![default; l_count],
                    Some(v) => {
                        if v.len() != l_count {
                            is.push(
                                format!("reward.{field}"),
                                format!(
                                    "needs one weight per product type ({l_count}), got {}",
                                    v.len()
                                ),
                            );
                        }
                        for (l, x) in v.iter().enumerate() {
                            if !x.is_finite() {
                                is.push(
                                    format!("reward.{field}[{l}]"),
                                    format!("must be finite, got {x}"),
                                );
                            }
                        }
                        v.clone()
                    }
                }
            };
            let delay = weights("delay", &r.delay, 1.0);
            let surfeit = weights("surfeit", &r.surfeit, 0.0);
            RewardWeights {
                ppl: r.ppl,
                delay,
                surfeit,
            }
        }
    };

    let bottleneck = match &file.bottleneck {
        None => None,
        Some(name) => match machine_ix.get(name.as_str()) {
            Some(&j) => Some(j),
            None => {
                is.push("bottleneck", format!("unknown machine {name:?}"));
                None
            }
        },
    };

    if !is.0.is_empty() {
        return Err(is.0);
    }
    let line = Line::assemble(
        file.name,
        file.horizon_h * 3600.0,
        file.travel_s,
        machines,
        buffers,
        products,
        robot_start,
        Demand {
            process: file.demand.process,
            rate_per_h: file.demand.rate_per_h,
            mix,
        },
        reward,
        bottleneck,
        file.training,
    );
    let events = episode_events(&line);
    if events > MAX_EPISODE_EVENTS {
        is.push(
            "horizon_h",
            format!(
                "an episode of this line needs about {events:.3e} events (orders, failures and \
                 repairs, operations over {} h), more than {MAX_EPISODE_EVENTS:e}: shorten the \
                 horizon, or check demand.rate_per_h, mtbf_min/mttr_min and the operation times",
                line.horizon_s / 3600.0
            ),
        );
        return Err(is.0);
    }
    Ok(line)
}

/// An estimate of the events one episode of `line` needs: the expected
/// orders (`rate_per_h` over the horizon), the expected failures and repairs
/// (two per `mtbf + mttr`), and for every machine at most one operation
/// cycle per its shortest cycle (load, processing, unload: three operation
/// ends and a robot's arrival each). It is an upper estimate of the work
/// the simulator can be asked for, not of what a policy achieves.
pub fn episode_events(line: &Line) -> f64 {
    let h = line.horizon_s;
    let orders = line.demand.rate_per_h * h / 3600.0;
    let mut toggles = 0.0;
    let mut ops = 0.0;
    for (j, mc) in line.machines.iter().enumerate() {
        if let Some(mtbf) = mc.mtbf_s {
            toggles += 2.0 * h / (mtbf + mc.mttr_s);
        }
        let shortest = (0..line.n_products())
            .filter(|&l| line.routed(l, j))
            .map(|l| line.cycle_time(j, l))
            .fold(f64::INFINITY, f64::min);
        if shortest.is_finite() && shortest > 0.0 {
            ops += 4.0 * h / shortest;
        }
    }
    orders + toggles + ops
}
