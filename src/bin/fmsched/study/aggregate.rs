//! The tables and figures of a study, from its directory alone (the spec
//! copy, `runs.txt`, `runs/*.json`, `lines/*.yaml`), so that an unsharded
//! run and a merge of shards write the same bytes.

use super::result::{Eval, RunResult};
use super::spec::{self, Stable};
use fmsched::eval::plot::moving_average;
use fmsched::eval::plot::study::{self as fig, CurveBand, Production};
use fmsched::eval::{write_atomic, Stat, Summary};
use fmsched::{EpisodeMetrics, Error, Line, Result, RuleKind};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// Figures per line (curves, production) are drawn for at most this many
/// lines (a study of 100 random lines gets its tables and the gains figure).
const MAX_FIGURES: usize = 8;

/// "Episodes to stable reward" (docs/study.md): with `m_e` the trailing
/// mean of the rewards of episodes `e-w+1..=e` (defined for `e >= w`),
/// `F = m_E` its value at the last episode `E`, and the band
/// `b = max(tol * |F|, 2 * s / sqrt(w))` where `s` is the sample standard
/// deviation of the last `w` rewards (so that shift-to-shift noise alone
/// does not count as instability), the first episode `e >= w` such that
/// `|m_k - F| <= b` for every `k` in `e..=E` (`tol` absolute when `F = 0`).
/// `None` with fewer than `w` episodes.
pub fn episodes_to_stable(rewards: &[f64], w: usize, tol: f64) -> Option<usize> {
    let e_last = rewards.len();
    if w == 0 || e_last < w {
        return None;
    }
    let mut m = Vec::with_capacity(e_last - w + 1);
    let mut sum: f64 = rewards[..w].iter().sum();
    m.push(sum / w as f64);
    for e in w..e_last {
        sum += rewards[e] - rewards[e - w];
        m.push(sum / w as f64);
    }
    let f = *m.last().expect("at least one window");
    let last = &rewards[e_last - w..];
    let noise = if w > 1 {
        let ss: f64 = last.iter().map(|x| (x - f) * (x - f)).sum();
        2.0 * (ss / (w - 1) as f64).sqrt() / (w as f64).sqrt()
    } else {
        0.0
    };
    let band = if f == 0.0 { tol } else { tol * f.abs() }.max(noise);
    // Walk back from the end while the trailing mean stays in the band.
    let mut first = m.len() - 1;
    while first > 0 && (m[first - 1] - f).abs() <= band {
        first -= 1;
    }
    Some(first + w)
}

use super::{arg, io};

/// "Episodes to stable validation" (docs/study.md): the greedy policy's
/// mean satisfaction on the fixed validation shifts, `(episode, value)` in
/// order; the first validated episode from which every validation stays
/// within `tol` (absolute) of the last one. `None` without validations.
pub fn validations_to_stable(vals: &[(usize, f64)], tol: f64) -> Option<usize> {
    let &(_, f) = vals.last()?;
    let mut first = vals.len() - 1;
    while first > 0 && (vals[first - 1].1 - f).abs() <= tol {
        first -= 1;
    }
    Some(vals[first].0)
}

fn pm(s: &Stat, d: usize) -> String {
    match s.ci95 {
        Some(c) => format!("{:.d$} ± {c:.d$}", s.mean),
        None => format!("{:.d$}", s.mean),
    }
}

fn csv_num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.6}")
    } else {
        String::new()
    }
}

fn csv_ci(s: &Stat) -> String {
    s.ci95.map_or(String::new(), csv_num)
}

/// A policy's label in tables: the algorithm, with its start when the
/// study has several.
fn label(r: &RunResult, several_inits: bool) -> String {
    match (&r.init, several_inits) {
        (Some(i), true) => format!("{} ({i})", r.policy),
        _ => r.policy.clone(),
    }
}

struct Study {
    spec: spec::Spec,
    runs: Vec<RunResult>,
    lines: BTreeMap<String, Line>,
    several_inits: bool,
}

fn load(dir: &Path) -> Result<Study> {
    let sp = dir.join("spec.yaml");
    let text = std::fs::read_to_string(&sp).map_err(|e| io(&sp, e))?;
    let spec = spec::parse(&text, &sp)?;
    let list = dir.join("runs.txt");
    let ids = std::fs::read_to_string(&list).map_err(|e| io(&list, e))?;
    let mut runs = Vec::new();
    let mut missing = Vec::new();
    for id in ids.lines().filter(|l| !l.is_empty()) {
        let p = dir.join("runs").join(format!("{id}.json"));
        match std::fs::read_to_string(&p) {
            Ok(t) => runs.push(serde_json::from_str::<RunResult>(&t).map_err(|e| {
                arg(
                    p.display().to_string(),
                    format!("not a study run result: {e}"),
                )
            })?),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => missing.push(id.to_string()),
            Err(e) => return Err(io(&p, e)),
        }
    }
    if !missing.is_empty() {
        let shown: Vec<&str> = missing.iter().take(5).map(String::as_str).collect();
        return Err(Error::InvalidArgument {
            name: dir.display().to_string(),
            message: format!(
                "{} of the study's runs are missing ({}{}): run the missing shards (or merge \
                 every shard's directory) first",
                missing.len(),
                shown.join(", "),
                if missing.len() > 5 { ", ..." } else { "" }
            ),
        });
    }
    let mut lines = BTreeMap::new();
    let mut fingerprints: BTreeMap<String, String> = BTreeMap::new();
    for r in &runs {
        for e in &r.evals {
            if let Some(f) = fingerprints.insert(e.line.clone(), e.fingerprint.clone()) {
                if f != e.fingerprint {
                    return Err(arg(
                        dir.display().to_string(),
                        format!(
                            "runs disagree on line {}: fingerprints {f} and {} (a line file \
                             changed between shards)",
                            e.line, e.fingerprint
                        ),
                    ));
                }
            }
            if !lines.contains_key(&e.line) {
                let p = dir.join("lines").join(format!("{}.yaml", e.line));
                let t = std::fs::read_to_string(&p).map_err(|e| io(&p, e))?;
                let line = fmsched::config::parse_line(&t, &p.display().to_string())?;
                lines.insert(e.line.clone(), line);
            }
        }
    }
    let several_inits = spec.training.as_ref().is_some_and(|t| t.init.len() > 1);
    Ok(Study {
        spec,
        runs,
        lines,
        several_inits,
    })
}

/// Write the tables and figures into `dir/tables` and `dir/figures`;
/// returns the files written, relative to `dir`.
pub fn write(dir: &Path) -> Result<Vec<String>> {
    let st = load(dir)?;
    for d in ["tables", "figures"] {
        std::fs::create_dir_all(dir.join(d)).map_err(|e| io(&dir.join(d), e))?;
    }
    let mut out = Vec::new();
    let mut put = |name: String, bytes: &[u8]| -> Result<()> {
        write_atomic(&dir.join(&name), bytes)?;
        out.push(name);
        Ok(())
    };
    let (csv, md, figs) = curves(&st, dir)?;
    if !csv.is_empty() {
        put("tables/curves.csv".into(), csv.as_bytes())?;
        put("tables/curves.md".into(), md.as_bytes())?;
    }
    let mut fig_names = figs;
    if st.several_inits {
        let (csv, md) = transfer(&st)?;
        put("tables/transfer.csv".into(), csv.as_bytes())?;
        put("tables/transfer.md".into(), md.as_bytes())?;
    }
    let (pcsv, scsv, md, figs) = production(&st, dir)?;
    put("tables/production.csv".into(), pcsv.as_bytes())?;
    put("tables/policies.csv".into(), scsv.as_bytes())?;
    put("tables/production.md".into(), md.as_bytes())?;
    fig_names.extend(figs);
    if let Some((csv, md, fcsv, figs)) = gains(&st, dir)? {
        put("tables/gains.csv".into(), csv.as_bytes())?;
        put("tables/gain-lines.csv".into(), fcsv.as_bytes())?;
        put("tables/gains.md".into(), md.as_bytes())?;
        fig_names.extend(figs);
    }
    out.extend(fig_names);
    Ok(out)
}

/// Training runs grouped by line, then by series (algorithm and start), in
/// the spec's order.
/// A line's training series: (label, the runs of its seeds).
type Series<'a> = Vec<(String, Vec<&'a RunResult>)>;

fn train_groups(st: &Study) -> Vec<(String, Series<'_>)> {
    let mut groups: Vec<(String, Series<'_>)> = Vec::new();
    for r in st.runs.iter().filter(|r| r.kind == "train") {
        let g = match groups.iter().position(|g| g.0 == r.line) {
            Some(i) => i,
            None => {
                groups.push((r.line.clone(), Vec::new()));
                groups.len() - 1
            }
        };
        let l = label(r, st.several_inits);
        let series = &mut groups[g].1;
        match series.iter().position(|s| s.0 == l) {
            Some(i) => series[i].1.push(r),
            None => series.push((l, vec![r])),
        }
    }
    groups
}

fn stable_of(r: &RunResult, s: &Stable) -> Option<usize> {
    let rewards: Vec<f64> = r.curve.iter().map(|c| c.reward).collect();
    episodes_to_stable(&rewards, s.window, s.tolerance)
}

fn final_level(r: &RunResult, w: usize) -> f64 {
    let n = r.curve.len();
    let k = w.min(n).max(1);
    r.curve[n.saturating_sub(k)..]
        .iter()
        .map(|c| c.reward)
        .sum::<f64>()
        / k as f64
}

fn curves(st: &Study, dir: &Path) -> Result<(String, String, Vec<String>)> {
    let s = &st.spec.stable;
    let groups = train_groups(st);
    if groups.is_empty() {
        return Ok((String::new(), String::new(), Vec::new()));
    }
    let mut csv = String::from(
        "line,policy,seeds,episodes,final_reward,final_reward_ci95,stable_episode,stable_episode_ci95,stable_per_seed,final_validation,final_validation_ci95,stable_validation_episode,stable_validation_episode_ci95,stable_validation_per_seed\n",
    );
    let mut md = format!(
        "# Training curves\n\nReward (Eq. 6) per episode; final level = mean reward of the last \
         {w} episodes; stable = episodes to stable reward (from then on the trailing mean over {w} \
         episodes stays within {tol}% of its final value, or within two standard errors of the \
         last {w} rewards if wider; docs/study.md). Validation = the greedy policy's mean \
         satisfaction on the fixed validation shifts (the same shifts at every validation); \
         stable validation = the first validated episode from which every validation stays \
         within {vt} of the last. Mean ± 95% half-width over training seeds (Student t).\n",
        w = s.window,
        tol = s.tolerance * 100.0,
        vt = s.validation_tolerance
    );
    let mut figs = Vec::new();
    for (line, series) in &groups {
        let _ = writeln!(
            md,
            "\n## {line}\n\n| policy | seeds | episodes | final reward | episodes to stable reward | per seed | final validation | episodes to stable validation | per seed |\n|---|---|---|---|---|---|---|---|---|"
        );
        // `s0:12 s1:-`: each seed's stable episode, `-` where it has none.
        let by_seed = |runs: &[&RunResult], es: &[Option<usize>]| -> Vec<String> {
            runs.iter()
                .zip(es)
                .map(|(r, e)| {
                    format!(
                        "s{}:{}",
                        r.seed.unwrap_or(0),
                        e.map_or("-".to_string(), |e| e.to_string())
                    )
                })
                .collect()
        };
        let mut bands = Vec::new();
        for (lab, runs) in series {
            let stable: Vec<Option<usize>> = runs.iter().map(|r| stable_of(r, s)).collect();
            let st_stat = Stat::of(stable.iter().flatten().map(|&e| e as f64));
            let fin = Stat::of(runs.iter().map(|r| final_level(r, s.window)));
            let per_seed = by_seed(runs, &stable);
            let episodes = runs.iter().map(|r| r.curve.len()).max().unwrap_or(0);
            let vals: Vec<Vec<(usize, f64)>> = runs
                .iter()
                .map(|r| {
                    r.curve
                        .iter()
                        .filter_map(|c| c.validation.map(|v| (c.episode, v)))
                        .collect()
                })
                .collect();
            let vstable: Vec<Option<usize>> = vals
                .iter()
                .map(|v| validations_to_stable(v, s.validation_tolerance))
                .collect();
            let vs_stat = Stat::of(vstable.iter().flatten().map(|&e| e as f64));
            let vfin = Stat::of(vals.iter().filter_map(|v| v.last().map(|x| x.1)));
            let vper_seed = by_seed(runs, &vstable);
            let opt = |st: &Stat, d: usize| {
                if st.n > 0 {
                    pm(st, d)
                } else {
                    "-".to_string()
                }
            };
            let _ = writeln!(
                csv,
                "{line},{lab},{},{episodes},{},{},{},{},{},{},{},{},{},{}",
                runs.len(),
                csv_num(fin.mean),
                csv_ci(&fin),
                csv_num(st_stat.mean),
                csv_ci(&st_stat),
                per_seed.join(" "),
                csv_num(vfin.mean),
                csv_ci(&vfin),
                csv_num(vs_stat.mean),
                csv_ci(&vs_stat),
                vper_seed.join(" ")
            );
            let _ = writeln!(
                md,
                "| {lab} | {} | {episodes} | {} | {} | {} | {} | {} | {} |",
                runs.len(),
                pm(&fin, 1),
                opt(&st_stat, 1),
                per_seed.join(" "),
                opt(&vfin, 4),
                opt(&vs_stat, 1),
                if vs_stat.n > 0 {
                    vper_seed.join(" ")
                } else {
                    "-".into()
                }
            );
            bands.push(CurveBand {
                label: lab.clone(),
                curves: runs
                    .iter()
                    .map(|r| {
                        let xs: Vec<f64> = r.curve.iter().map(|c| c.reward).collect();
                        moving_average(&xs, s.window)
                    })
                    .collect(),
                stable: (st_stat.n > 0).then_some(st_stat.mean),
            });
        }
        if groups.len() > MAX_FIGURES {
            continue;
        }
        let name = format!("figures/curves-{line}.png");
        fig::curve_bands(
            &dir.join(&name),
            &format!(
                "{line}: reward per episode, trailing mean over {} episodes; line = mean over seeds, band = range over seeds",
                s.window
            ),
            "reward (Eq. 6)",
            &bands,
        )?;
        figs.push(name);
    }
    Ok((csv, md, figs))
}

fn transfer(st: &Study) -> Result<(String, String)> {
    let s = &st.spec.stable;
    let inits = st.spec.training.as_ref().map(|t| t.init.len()).unwrap_or(0);
    let mut csv = String::from(
        "line,algorithm,start,seeds,stable_episode,stable_episode_ci95,final_reward,final_reward_ci95,stable_difference_vs_scratch,stable_difference_ci95\n",
    );
    let mut md = format!(
        "# Transfer: training with and without `--init` ({inits} starts)\n\nEpisodes to stable \
         reward (docs/study.md) and final reward, mean ± 95% half-width over training seeds; the \
         difference against training from scratch is paired by training seed.\n"
    );
    let mut keys: Vec<(String, String)> = Vec::new();
    for r in st.runs.iter().filter(|r| r.kind == "train") {
        let k = (r.line.clone(), r.policy.clone());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    for (line, algo) in keys {
        let _ = writeln!(
            md,
            "\n## {line}, {algo}\n\n| start | seeds | episodes to stable | final reward | stable: start − scratch |\n|---|---|---|---|---|"
        );
        let runs: Vec<&RunResult> = st
            .runs
            .iter()
            .filter(|r| r.kind == "train" && r.line == line && r.policy == algo)
            .collect();
        let mut starts: Vec<String> = Vec::new();
        for r in &runs {
            let i = r.init.clone().unwrap_or_default();
            if !starts.contains(&i) {
                starts.push(i);
            }
        }
        let by_seed = |start: &str| -> BTreeMap<u64, Option<usize>> {
            runs.iter()
                .filter(|r| r.init.as_deref() == Some(start))
                .map(|r| (r.seed.unwrap_or(0), stable_of(r, s)))
                .collect()
        };
        let scratch = by_seed("scratch");
        for start in &starts {
            let mine: Vec<&&RunResult> = runs
                .iter()
                .filter(|r| r.init.as_deref() == Some(start.as_str()))
                .collect();
            let stable = Stat::of(
                mine.iter()
                    .filter_map(|r| stable_of(r, s))
                    .map(|e| e as f64),
            );
            let fin = Stat::of(mine.iter().map(|r| final_level(r, s.window)));
            let diff = if start == "scratch" || scratch.is_empty() {
                None
            } else {
                let b = by_seed(start);
                Some(Stat::of(b.iter().filter_map(|(seed, e)| {
                    let base = scratch.get(seed).copied().flatten()?;
                    Some(e.as_ref()?.to_owned() as f64 - base as f64)
                })))
            };
            let _ = writeln!(
                csv,
                "{line},{algo},{start},{},{},{},{},{},{},{}",
                mine.len(),
                csv_num(stable.mean),
                csv_ci(&stable),
                csv_num(fin.mean),
                csv_ci(&fin),
                diff.map_or(String::new(), |d| csv_num(d.mean)),
                diff.map_or(String::new(), |d| csv_ci(&d)),
            );
            let _ = writeln!(
                md,
                "| {start} | {} | {} | {} | {} |",
                mine.len(),
                pm(&stable, 1),
                pm(&fin, 1),
                diff.map_or("-".into(), |d| if d.n > 0 {
                    format!(
                        "{:+.1}{}",
                        d.mean,
                        d.ci95.map_or(String::new(), |c| format!(" ± {c:.1}"))
                    )
                } else {
                    "-".into()
                })
            );
        }
    }
    Ok((csv, md))
}

/// The evaluations of one line, by policy label in the spec's order: the
/// trained policies (one per training seed) first, then the baselines.
fn evals_of<'a>(st: &'a Study, line: &str) -> Vec<(String, bool, Vec<&'a Eval>)> {
    let mut out: Vec<(String, bool, Vec<&Eval>)> = Vec::new();
    for trained in [true, false] {
        for r in st.runs.iter().filter(|r| (r.kind == "train") == trained) {
            for e in r.evals.iter().filter(|e| e.line == line) {
                let l = label(r, st.several_inits);
                match out.iter().position(|o| o.0 == l) {
                    Some(i) => out[i].2.push(e),
                    None => out.push((l, trained, vec![e])),
                }
            }
        }
    }
    out
}

/// Episode by episode, the mean over the evaluations (training seeds) of a
/// policy: the metrics of the policy "averaged over its seeds", paired with
/// the other policies' by episode seed.
fn seed_mean(evals: &[&Eval]) -> Vec<EpisodeMetrics> {
    let n = evals.iter().map(|e| e.episodes.len()).min().unwrap_or(0);
    let k = evals.len() as f64;
    (0..n)
        .map(|i| {
            let mut m = evals[0].episodes[i].metrics();
            if evals.len() > 1 {
                let avg = |f: &dyn Fn(&EpisodeMetrics) -> f64| {
                    evals
                        .iter()
                        .map(|e| f(&e.episodes[i].metrics()))
                        .sum::<f64>()
                        / k
                };
                let vec_avg = |f: &dyn Fn(&EpisodeMetrics) -> &Vec<f64>| -> Vec<f64> {
                    let first = evals[0].episodes[i].metrics();
                    (0..f(&first).len())
                        .map(|l| {
                            evals
                                .iter()
                                .map(|e| {
                                    f(&e.episodes[i].metrics())
                                        .get(l)
                                        .copied()
                                        .unwrap_or(f64::NAN)
                                })
                                .sum::<f64>()
                                / k
                        })
                        .collect()
                };
                m.produced = vec_avg(&|m| &m.produced);
                m.satisfied = vec_avg(&|m| &m.satisfied);
                m.satisfaction = avg(&|m| m.satisfaction);
                m.attainment = avg(&|m| m.attainment);
                m.ppl = avg(&|m| m.ppl);
                m.reward = avg(&|m| m.reward);
            }
            m
        })
        .collect()
}

fn eval_lines(st: &Study) -> Vec<String> {
    let mut keys: Vec<String> = Vec::new();
    for r in &st.runs {
        for e in &r.evals {
            if !keys.contains(&e.line) {
                keys.push(e.line.clone());
            }
        }
    }
    keys
}

type ProductionOut = (String, String, String, Vec<String>);

fn production(st: &Study, dir: &Path) -> Result<ProductionOut> {
    let ev = &st.spec.evaluation;
    let keys = eval_lines(st);
    let mut pcsv = String::from("line,policy,seeds,product,produced,produced_ci95,demand\n");
    let mut scsv = String::from(
        "line,policy,seeds,episodes,satisfaction,satisfaction_ci95,attainment,attainment_ci95,satisfied,satisfied_ci95,satisfaction_sd_over_seeds\n",
    );
    let mut md = format!(
        "# Production per type and demand satisfaction\n\n{} evaluation shifts per policy (seeds \
         {}..={}), the same for every policy. A trained algorithm's figures are, shift by shift, \
         the mean over its training seeds; ± is the 95% half-width over the shifts (Student t); \
         `sd seeds` is the standard deviation of the seeds' own mean satisfaction.\n",
        ev.episodes,
        ev.seed,
        ev.seed.wrapping_add(ev.episodes - 1)
    );
    if let Some(d) = &st.spec.description {
        let _ = writeln!(md, "\nStudy {}: {}", st.spec.name, d.trim());
    }
    let mut figs = Vec::new();
    for key in &keys {
        let line = &st.lines[key];
        let products: Vec<String> = line.products.iter().map(|p| p.name.clone()).collect();
        let _ = writeln!(
            md,
            "\n## {key}\n\n| policy | seeds | {} | satisfaction | attainment | sd seeds |\n|---|---|{}---|---|---|",
            products.join(" | "),
            "---|".repeat(products.len())
        );
        let mut bars = Vec::new();
        let mut demand = Vec::new();
        for (lab, _, evals) in evals_of(st, key) {
            let metrics = seed_mean(&evals);
            let sm = Summary::new(line, &lab, ev.seed, &metrics);
            let seed_sd = if evals.len() > 1 {
                let st = Stat::of(evals.iter().map(|e| {
                    e.episodes.iter().map(|x| x.satisfaction).sum::<f64>()
                        / e.episodes.len().max(1) as f64
                }));
                csv_num(st.sd)
            } else {
                String::new()
            };
            let stat = |k: &str| sm.stats.get(k).copied().unwrap_or(Stat::of([]));
            let mut cells = Vec::new();
            for (l, p) in products.iter().enumerate() {
                let s = stat(&format!("produced.{p}"));
                let _ = writeln!(
                    pcsv,
                    "{key},{lab},{},{p},{},{},{}",
                    evals.len(),
                    csv_num(s.mean),
                    csv_ci(&s),
                    csv_num(sm.demand[l])
                );
                cells.push(pm(&s, 1));
            }
            let (sat, att, tot) = (
                stat("satisfaction"),
                stat("attainment"),
                stat("total_satisfied"),
            );
            let _ = writeln!(
                scsv,
                "{key},{lab},{},{},{},{},{},{},{},{},{seed_sd}",
                evals.len(),
                metrics.len(),
                csv_num(sat.mean),
                csv_ci(&sat),
                csv_num(att.mean),
                csv_ci(&att),
                csv_num(tot.mean),
                csv_ci(&tot)
            );
            let _ = writeln!(
                md,
                "| {lab} | {} | {} | {} | {} | {} |",
                evals.len(),
                cells.join(" | "),
                pm(&sat, 4),
                pm(&att, 4),
                if seed_sd.is_empty() {
                    "-".into()
                } else {
                    format!("{:.4}", seed_sd.parse::<f64>().unwrap_or(f64::NAN))
                }
            );
            demand = sm.demand.clone();
            bars.push(Production {
                label: lab.clone(),
                produced: sm.produced.clone(),
                ci95: sm.produced_ci95.clone(),
            });
        }
        if keys.len() <= MAX_FIGURES {
            let name = format!("figures/production-{key}.png");
            fig::production_chart(
                &dir.join(&name),
                &format!(
                    "{key}: production per type, {} shifts (mean, 95% interval); black: demand",
                    ev.episodes
                ),
                &products,
                &demand,
                &bars,
            )?;
            figs.push(name);
        }
    }
    Ok((pcsv, scsv, md, figs))
}

type GainsOut = (String, String, String, Vec<String>);

fn gains(st: &Study, dir: &Path) -> Result<Option<GainsOut>> {
    let ev = &st.spec.evaluation;
    let keys = eval_lines(st);
    let mut csv = String::from(
        "line,policy,best_rule,policy_attainment,rule_attainment,gain,gain_ci95,verdict\n",
    );
    let mut fcsv = String::from(
        "line,policy,gain,machines,robots,types,buffer_capacity_mean,demand_per_h,robots_per_machine\n",
    );
    // Per policy: (line, gain stat).
    let mut per_policy: Vec<(String, Vec<(String, Stat)>)> = Vec::new();
    for key in &keys {
        let evals = evals_of(st, key);
        // The best rule: the highest mean attainment among the rules.
        let mut best: Option<(String, Vec<EpisodeMetrics>, f64)> = None;
        for (lab, trained, e) in &evals {
            if *trained || RuleKind::from_name(lab).is_none() {
                continue;
            }
            let m = seed_mean(e);
            let a = Stat::of(m.iter().map(|x| x.attainment)).mean;
            if best.as_ref().is_none_or(|b| a > b.2) {
                best = Some((lab.clone(), m, a));
            }
        }
        let Some((rule, rm, ra)) = best else { continue };
        let line = &st.lines[key];
        for (lab, trained, e) in &evals {
            if !*trained {
                continue;
            }
            let pmx = seed_mean(e);
            let pa = Stat::of(pmx.iter().map(|x| x.attainment)).mean;
            let g = Stat::of(
                pmx.iter()
                    .zip(&rm)
                    .map(|(a, b)| 100.0 * (a.attainment - b.attainment)),
            );
            let verdict = match g.ci95 {
                Some(c) if g.mean - c > 0.0 => "win",
                Some(c) if g.mean + c < 0.0 => "loss",
                _ => "tie",
            };
            let _ = writeln!(
                csv,
                "{key},{lab},{rule},{},{},{},{},{verdict}",
                csv_num(pa),
                csv_num(ra),
                csv_num(g.mean),
                csv_ci(&g)
            );
            let cap = line.buffers.iter().map(|b| b.capacity as f64).sum::<f64>()
                / line.buffers.len().max(1) as f64;
            let _ = writeln!(
                fcsv,
                "{key},{lab},{},{},{},{},{},{},{}",
                csv_num(g.mean),
                line.n_machines(),
                line.n_robots(),
                line.n_products(),
                csv_num(cap),
                csv_num(line.demand.rate_per_h),
                csv_num(line.n_robots() as f64 / line.n_machines() as f64)
            );
            match per_policy.iter().position(|p| p.0 == *lab) {
                Some(i) => per_policy[i].1.push((key.clone(), g)),
                None => per_policy.push((lab.clone(), vec![(key.clone(), g)])),
            }
        }
    }
    if per_policy.is_empty() {
        return Ok(None);
    }
    let mut md = format!(
        "# Paired gains over the best rule\n\nGain = attainment (satisfied units / upper bound, \
         docs/model.md §7) of the trained policy minus that of the line's best rule (the rule of \
         highest mean attainment on the same {} shifts), in points; per line the mean ± 95% \
         half-width over the shifts. A line is a win (loss) when the interval lies above \
         (below) zero. The summary takes each line's mean gain as one observation.\n\n\
         | policy | lines | mean gain over lines | median | wins | ties | losses | share with gain > 0 |\n|---|---|---|---|---|---|---|---|\n",
        ev.episodes
    );
    let mut hist = Vec::new();
    for (lab, rows) in &per_policy {
        let g: Vec<f64> = rows.iter().map(|r| r.1.mean).collect();
        let s = Stat::of(g.iter().copied());
        let mut sorted = g.clone();
        sorted.sort_by(f64::total_cmp);
        let median = if sorted.is_empty() {
            f64::NAN
        } else if sorted.len() % 2 == 1 {
            sorted[sorted.len() / 2]
        } else {
            (sorted[sorted.len() / 2 - 1] + sorted[sorted.len() / 2]) / 2.0
        };
        let count = |v: &str| {
            rows.iter()
                .filter(|r| match r.1.ci95 {
                    Some(c) => match v {
                        "win" => r.1.mean - c > 0.0,
                        "loss" => r.1.mean + c < 0.0,
                        _ => r.1.mean - c <= 0.0 && r.1.mean + c >= 0.0,
                    },
                    None => v == "tie",
                })
                .count()
        };
        let positive = g.iter().filter(|&&x| x > 0.0).count();
        let _ = writeln!(
            md,
            "| {lab} | {} | {} | {median:+.2} | {} | {} | {} | {:.0}% ({positive}/{}) |",
            rows.len(),
            pm(&s, 2),
            count("win"),
            count("tie"),
            count("loss"),
            100.0 * positive as f64 / rows.len().max(1) as f64,
            rows.len()
        );
        hist.push((lab.clone(), g));
    }
    // What the lines where learning loses have in common.
    let _ = writeln!(
        md,
        "\n## Lines where the policy loses (gain < 0) against those where it does not\n\n\
         | policy | group | lines | machines | robots | types | robots per machine | demand /h |\n|---|---|---|---|---|---|---|---|"
    );
    for (lab, rows) in &per_policy {
        for (group, lose) in [("gain < 0", true), ("gain >= 0", false)] {
            let ls: Vec<&Line> = rows
                .iter()
                .filter(|r| (r.1.mean < 0.0) == lose)
                .map(|r| &st.lines[&r.0])
                .collect();
            if ls.is_empty() {
                let _ = writeln!(md, "| {lab} | {group} | 0 | - | - | - | - | - |");
                continue;
            }
            let mean = |f: &dyn Fn(&Line) -> f64| Stat::of(ls.iter().map(|l| f(l)));
            let _ = writeln!(
                md,
                "| {lab} | {group} | {} | {} | {} | {} | {} | {} |",
                ls.len(),
                pm(&mean(&|l| l.n_machines() as f64), 2),
                pm(&mean(&|l| l.n_robots() as f64), 2),
                pm(&mean(&|l| l.n_products() as f64), 2),
                pm(&mean(&|l| l.n_robots() as f64 / l.n_machines() as f64), 2),
                pm(&mean(&|l| l.demand.rate_per_h), 1)
            );
        }
    }
    let _ = writeln!(
        md,
        "\nPer line: tables/gains.csv; line features: tables/gain-lines.csv."
    );
    let name = "figures/gains.png".to_string();
    fig::histograms(
        &dir.join(&name),
        "paired gain over the best rule per line (attainment points; dashed: 0)",
        "gain in attainment points (policy − best rule)",
        &hist,
    )?;
    Ok(Some((csv, md, fcsv, vec![name])))
}

#[cfg(test)]
mod tests {
    use super::{episodes_to_stable, validations_to_stable};

    #[test]
    fn stable_validation_is_the_first_from_which_all_stay_near_the_last() {
        let v = [
            (1, 0.80),
            (3, 0.86),
            (5, 0.87),
            (7, 0.90),
            (9, 0.872),
            (11, 0.87),
        ];
        assert_eq!(validations_to_stable(&v, 0.005), Some(9));
        assert_eq!(validations_to_stable(&v, 0.05), Some(3));
        assert_eq!(validations_to_stable(&[], 0.05), None);
    }

    #[test]
    fn stable_is_the_first_episode_after_which_the_mean_stays_in_the_band() {
        // Rises then stays at 100: with w = 2 the trailing means at
        // episodes 2..=7 are 15, 35, 75, 100, 100, 100; final 100, band 5:
        // in the band from episode 5 (mean of episodes 4-5) on.
        let r = [10.0, 20.0, 50.0, 100.0, 100.0, 100.0, 100.0];
        assert_eq!(episodes_to_stable(&r, 2, 0.05), Some(5));
        // Within 5% counts: 96 is in the band of 100.
        let r = [10.0, 96.0, 100.0, 100.0];
        assert_eq!(episodes_to_stable(&r, 1, 0.05), Some(2));
        // A dip late in the run moves it past the dip.
        let r = [100.0, 100.0, 100.0, 50.0, 100.0, 100.0, 100.0];
        assert_eq!(episodes_to_stable(&r, 1, 0.05), Some(5));
        // Negative rewards: the band is relative to |F|.
        let r = [-200.0, -110.0, -104.0, -100.0];
        assert_eq!(episodes_to_stable(&r, 1, 0.05), Some(3));
        assert_eq!(episodes_to_stable(&r, 5, 0.05), None);
        // Noise around the final level widens the band to two standard
        // errors of the last window: trailing means (w = 4) at episodes
        // 4..=9 are -122.5, -77.5, -72.5, -82.5, -100, -100; s = 23.09, so
        // the band is 23.09 rather than 5: episode 7 (-82.5) is in it,
        // episode 6 (-72.5) is not.
        let r = [
            -300.0, -100.0, -80.0, -10.0, -120.0, -80.0, -120.0, -80.0, -120.0,
        ];
        assert_eq!(episodes_to_stable(&r, 4, 0.05), Some(7));
        assert_eq!(episodes_to_stable(&r, 4, 0.5), Some(4));
        // Flat from the start: stable at the first full window.
        assert_eq!(episodes_to_stable(&[3.0; 6], 3, 0.01), Some(3));
    }
}
