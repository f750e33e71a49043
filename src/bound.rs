//! The production upper bound of spec section 7, solved as a linear program
//! with microlp.
//!
//! Variables: `z_l` (satisfied units of type `l`, `0 <= z_l <= D_l`) and
//! `x_jl >= z_l - I_jl`, the units of type `l` that need time on machine `j`.
//! Maximise `sum z_l` subject to, per machine,
//! `sum_l x_jl * CT_jl <= H - down_j`, and for the robots
//! `sum_l sum_{j on route l} x_jl * (T_l,j + T_u,j) <= n * H`.
//! Setting `Y_l = z_l` is no loss: producing more than is demanded adds no
//! satisfied units and only uses capacity.

use crate::error::{Error, Result};
use crate::line::Line;
use microlp::{ComparisonOp, OptimizationDirection, Problem};

/// Most routed (machine, product type) pairs the bound's LP is solved for:
/// each is a variable and a constraint, and the simplex's time grows faster
/// than linearly with them (thousands of types took minutes). Every line
/// within the validation limits of 64 machines and up to 2048 pairs solves
/// in well under a second; a larger one gets no bound
/// ([`crate::Error::Bound`], `null` in the metrics).
pub const MAX_LP_PAIRS: usize = 2048;

/// Upper bound on satisfied units `sum_l min(Y_l, D_l)` over the horizon,
/// given each machine's downtime (seconds) and the demand per type.
pub fn upper_bound(line: &Line, downtime_s: &[f64], demand: &[f64]) -> Result<f64> {
    let (m, n_l) = (line.n_machines(), line.n_products());
    if downtime_s.len() != m || demand.len() != n_l {
        return Err(Error::Bound(format!(
            "need {m} downtimes and {n_l} demands, got {} and {}",
            downtime_s.len(),
            demand.len()
        )));
    }
    let pairs: usize = line.products.iter().map(|p| p.route.len()).sum();
    if pairs > MAX_LP_PAIRS {
        return Err(Error::Bound(format!(
            "the line has {pairs} routed (machine, product type) pairs, more than the \
             {MAX_LP_PAIRS} the bound's LP is solved for (its time grows faster than \
             linearly with them); the bound is left out"
        )));
    }
    let lp = Reduced::new(line, downtime_s, demand);
    if let Some(v) = lp.solve_dense() {
        return Ok(v);
    }
    solve_general(line, downtime_s, demand)
}

/// The general LP through microlp: the bound for lines whose reduced LP is
/// too large for the dense tableau ([`MAX_DENSE_CELLS`]), and the reference
/// the dense solver is tested against.
fn solve_general(line: &Line, downtime_s: &[f64], demand: &[f64]) -> Result<f64> {
    let (m, n_l) = (line.n_machines(), line.n_products());
    let h = line.horizon_s;
    let mut p = Problem::new(OptimizationDirection::Maximize);
    let z: Vec<_> = demand
        .iter()
        .map(|&d| p.add_var(1.0, (0.0, d.max(0.0))))
        .collect();
    // x[j][l] for routed pairs.
    let mut x = vec![None; m * n_l];
    for l in 0..n_l {
        for &j in &line.products[l].route {
            let v = p.add_var(0.0, (0.0, f64::INFINITY));
            x[j * n_l + l] = Some(v);
            // z_l - x_jl <= I_jl
            p.add_constraint(
                [(z[l], 1.0), (v, -1.0)],
                ComparisonOp::Le,
                line.initial_past(j, l) as f64,
            );
        }
    }
    for j in 0..m {
        let row: Vec<_> = (0..n_l)
            .filter_map(|l| x[j * n_l + l].map(|v| (v, line.cycle_time(j, l))))
            .collect();
        let avail = (h - downtime_s[j]).max(0.0);
        p.add_constraint(row, ComparisonOp::Le, avail);
    }
    let robot_row: Vec<_> = (0..m * n_l)
        .filter_map(|k| {
            let j = k / n_l;
            x[k].map(|v| (v, line.machines[j].load_s + line.machines[j].unload_s))
        })
        .collect();
    p.add_constraint(robot_row, ComparisonOp::Le, line.n_robots() as f64 * h);
    let outcome = p.solve().map_err(|e| Error::Bound(e.to_string()))?;
    let sol = outcome
        .into_solution()
        .map_err(|_| Error::Bound("the solver was interrupted".into()))?;
    Ok(sol.objective())
}

/// Most cells (rows times columns) of the dense tableau: 2 MiB of `f64`.
/// Every line up to about 500 routed pairs with initial parts fits; a larger
/// reduced LP goes to microlp.
pub const MAX_DENSE_CELLS: usize = 1 << 18;

/// The bound's LP with the `x_jl` of pairs that have no initial parts past
/// `j` substituted: there `x_jl >= z_l` and `x_jl >= 0`, and `x_jl` only
/// takes capacity, so an optimum has `x_jl = z_l`. What is left is
/// `max c.v s.t. A v <= b, v >= 0` with `b >= 0` (every bound is a
/// capacity, a demand or a count of initial parts), so the origin is
/// feasible and the primal simplex starts from the slack basis with no
/// first phase. Rows are scaled to a largest coefficient of 1.
struct Reduced {
    /// Structural variables: the `z_l`, then one `x` per pair with initial
    /// parts past it.
    n: usize,
    /// The first `n_z` variables are the `z_l` (objective coefficient 1).
    n_z: usize,
    /// Rows of `[a_1 .. a_n, b]`.
    rows: Vec<f64>,
    r: usize,
}

impl Reduced {
    fn new(line: &Line, downtime_s: &[f64], demand: &[f64]) -> Reduced {
        let (m, n_l) = (line.n_machines(), line.n_products());
        let h = line.horizon_s;
        // Which variable carries the time of (j, l) on machine j.
        let mut var = vec![usize::MAX; m * n_l];
        let mut n = n_l;
        let mut x_rows = Vec::new();
        for l in 0..n_l {
            for &j in &line.products[l].route {
                let past = line.initial_past(j, l);
                var[j * n_l + l] = if past > 0 {
                    x_rows.push((l, n, past as f64));
                    n += 1;
                    n - 1
                } else {
                    l
                };
            }
        }
        let mut lp = Reduced {
            n,
            n_z: n_l,
            rows: Vec::new(),
            r: 0,
        };
        let mut row = vec![0.0; n + 1];
        // z_l - x_jl <= I_jl
        for &(l, x, past) in &x_rows {
            row.fill(0.0);
            row[l] = 1.0;
            row[x] = -1.0;
            row[n] = past;
            lp.push(&row);
        }
        // Machine time.
        for (j, &down) in downtime_s.iter().enumerate() {
            row.fill(0.0);
            for (l, &v) in var[j * n_l..(j + 1) * n_l].iter().enumerate() {
                if v != usize::MAX {
                    row[v] += line.cycle_time(j, l);
                }
            }
            row[n] = (h - down).max(0.0);
            lp.push(&row);
        }
        // Robot time.
        row.fill(0.0);
        for j in 0..m {
            let mc = &line.machines[j];
            for l in 0..n_l {
                let v = var[j * n_l + l];
                if v != usize::MAX {
                    row[v] += mc.load_s + mc.unload_s;
                }
            }
        }
        row[n] = line.n_robots() as f64 * h;
        lp.push(&row);
        // z_l <= D_l
        for (l, &d) in demand.iter().enumerate() {
            row.fill(0.0);
            row[l] = 1.0;
            row[n] = d.max(0.0);
            lp.push(&row);
        }
        lp
    }

    /// Append a row, scaled; a row without coefficients holds for every `v`
    /// (its bound is never negative) and is left out.
    fn push(&mut self, row: &[f64]) {
        let n = self.n;
        let scale = row[..n].iter().fold(0.0f64, |a, &c| a.max(c.abs()));
        if scale == 0.0 {
            return;
        }
        self.rows.extend(row.iter().map(|&c| c / scale));
        self.r += 1;
    }

    /// The optimum by the primal simplex on a dense tableau: Dantzig's rule
    /// (the most negative reduced cost enters) until the first degenerate
    /// pivot, Bland's rule (the lowest index enters and leaves) from then on,
    /// which cannot cycle. `None` when the tableau would exceed
    /// [`MAX_DENSE_CELLS`] or the pivots run out (neither happens on a line
    /// the validation accepts within that size; the caller then asks microlp).
    fn solve_dense(&self) -> Option<f64> {
        const EPS: f64 = 1e-11;
        let (n, r) = (self.n, self.r);
        let w = n + r + 1; // structural, slack, right-hand side
        if (r + 1).checked_mul(w)? > MAX_DENSE_CELLS {
            return None;
        }
        let mut t = vec![0.0; (r + 1) * w];
        let mut basis: Vec<usize> = (n..n + r).collect();
        for i in 0..r {
            let src = &self.rows[i * (n + 1)..(i + 1) * (n + 1)];
            let dst = &mut t[i * w..(i + 1) * w];
            dst[..n].copy_from_slice(&src[..n]);
            dst[n + i] = 1.0;
            dst[w - 1] = src[n];
        }
        // Objective row: reduced costs -c (every z_l has c = 1) and -value.
        let obj = r * w;
        for l in 0..n {
            t[obj + l] = if l < self.n_z { -1.0 } else { 0.0 };
        }
        let mut bland = false;
        for _ in 0..50 * (n + r) + 100 {
            // Entering column.
            let mut enter = None;
            let mut most = -EPS;
            for c in 0..w - 1 {
                let d = t[obj + c];
                if d < most {
                    enter = Some(c);
                    if bland {
                        break;
                    }
                    most = d;
                }
            }
            let Some(e) = enter else {
                return Some(t[obj + w - 1]);
            };
            // Leaving row: the ratio test, ties to the lowest basic index.
            let mut leave: Option<(usize, f64)> = None;
            for i in 0..r {
                let a = t[i * w + e];
                if a > EPS {
                    let ratio = t[i * w + w - 1] / a;
                    let better = match leave {
                        None => true,
                        Some((k, best)) => {
                            ratio < best - EPS * best.abs().max(1.0)
                                || (ratio <= best + EPS * best.abs().max(1.0)
                                    && basis[i] < basis[k])
                        }
                    };
                    if better {
                        leave = Some((i, ratio));
                    }
                }
            }
            // Unbounded cannot happen (every z_l is bounded and every x
            // only takes capacity); treat it as a failure.
            let (p, ratio) = leave?;
            if ratio <= EPS {
                bland = true;
            }
            pivot(&mut t, w, r + 1, p, e);
            basis[p] = e;
        }
        None
    }
}

/// Pivot the tableau `t` (`rows` rows of width `w`) on row `p`, column `e`.
fn pivot(t: &mut [f64], w: usize, rows: usize, p: usize, e: usize) {
    let inv = 1.0 / t[p * w + e];
    for c in 0..w {
        t[p * w + c] *= inv;
    }
    t[p * w + e] = 1.0;
    let (before, rest) = t.split_at_mut(p * w);
    let (prow, after) = rest.split_at_mut(w);
    for row in before.chunks_exact_mut(w).chain(after.chunks_exact_mut(w)) {
        let f = row[e];
        if f != 0.0 {
            for (x, &y) in row.iter_mut().zip(prow.iter()) {
                *x -= f * y;
            }
            row[e] = 0.0;
        }
    }
    debug_assert_eq!(rows * w, t.len());
}

/// The bound for expected downtime `(1 - e_j) H` and expected demand.
pub fn expected_upper_bound(line: &Line) -> Result<f64> {
    let h = line.horizon_s;
    let down: Vec<f64> = line
        .machines
        .iter()
        .map(|mc| (1.0 - mc.efficiency()) * h)
        .collect();
    let demand: Vec<f64> = (0..line.n_products())
        .map(|l| line.demand.expected(l, h))
        .collect();
    upper_bound(line, &down, &demand)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A line of `m` machines and `l` types, every type through every machine.
    fn wide_line(m: usize, l: usize) -> Line {
        let mut y =
            String::from("name: wide\nhorizon_h: 8\ntravel_s: 5\nrobots: {count: 2}\nmachines:\n");
        for j in 0..m {
            y += &format!(
                "  - {{name: M{j}, processing_s: {}, load_s: 5, unload_s: 5}}\n",
                60 + j
            );
        }
        y += "buffers:\n";
        for _ in 1..m {
            y += "  - {capacity: 4}\n";
        }
        y += "products:\n";
        let route: Vec<String> = (0..m).map(|j| format!("M{j}")).collect();
        for k in 0..l {
            y += &format!("  - {{name: P{k}, route: [{}]}}\n", route.join(", "));
        }
        let mix = vec!["1"; l].join(", ");
        y += &format!("demand: {{process: poisson, rate_per_h: 30, mix: [{mix}]}}\n");
        crate::config::parse_line(&y, "<wide>").unwrap()
    }

    /// The dense solver against microlp on the general LP: random lines
    /// (some with initial parts in their buffers), downtimes from none to
    /// the whole shift, demands from none to beyond capacity.
    #[test]
    fn the_dense_simplex_agrees_with_microlp() {
        use crate::config::random::{random_line, to_yaml};
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut with_initial = 0;
        for i in 0..150 {
            let mut f = random_line(11, i);
            if i % 2 == 0 {
                for (b, buf) in f.buffers.iter_mut().enumerate() {
                    // A type routed through the machine after the buffer.
                    let next = &f.machines[b + 1].name;
                    let routed: Vec<_> = f
                        .products
                        .iter()
                        .filter(|p| p.route.contains(next))
                        .collect();
                    if routed.is_empty() || rng.random_range(0..2) == 0 {
                        continue;
                    }
                    let p = routed[rng.random_range(0..routed.len())];
                    let k = rng.random_range(1..5).min(buf.capacity);
                    buf.initial = [(p.name.clone(), k)].into();
                }
            }
            // A type whose route skips the buffer's machine may not start
            // there: such a draw is left out.
            let Ok(line) = crate::config::parse_line(&to_yaml(&f).unwrap(), "random") else {
                continue;
            };
            let n_l = line.n_products();
            let zero = vec![0.0; line.n_machines()];
            with_initial += usize::from(Reduced::new(&line, &zero, &vec![1.0; n_l]).n > n_l);
            for _ in 0..10 {
                let down: Vec<f64> = (0..line.n_machines())
                    .map(|_| match rng.random_range(0..4) {
                        0 => 0.0,
                        1 => line.horizon_s,
                        _ => rng.random_range(0.0..0.5) * line.horizon_s,
                    })
                    .collect();
                let demand: Vec<f64> = (0..n_l)
                    .map(|_| match rng.random_range(0..4) {
                        0 => 0.0,
                        _ => rng.random_range(0..600) as f64,
                    })
                    .collect();
                let want = solve_general(&line, &down, &demand).unwrap();
                let got = Reduced::new(&line, &down, &demand).solve_dense().unwrap();
                assert!(
                    (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                    "line {i}: dense {got}, microlp {want}"
                );
            }
        }
        assert!(with_initial > 20, "{with_initial} lines with initial parts");
    }

    #[test]
    fn the_largest_lp_solves_and_a_larger_one_is_refused_at_once() {
        // 64 machines x 32 types: exactly the limit.
        let line = wide_line(64, 32);
        let t = std::time::Instant::now();
        let b = expected_upper_bound(&line).unwrap();
        let took = t.elapsed();
        assert!(b.is_finite() && b >= 0.0);
        eprintln!("bound LP of {MAX_LP_PAIRS} pairs: {took:?}");
        let line = wide_line(64, 33);
        let t = std::time::Instant::now();
        let e = expected_upper_bound(&line).unwrap_err().to_string();
        assert!(e.contains("2112 routed") && e.contains("2048"), "{e}");
        assert!(t.elapsed() < std::time::Duration::from_secs(1));
    }
}
