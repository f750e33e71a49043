//! Pictures of results (feature `train`, which brings plotters): the
//! training curve, the Gantt chart of a traced episode, and the charts of
//! `fmsched compare` and `fmsched report`. Every PNG is written atomically
//! (a temporary file beside it, then a rename).
//!
//! Text is drawn with DejaVu Sans, embedded in the library
//! (`assets/fonts/DejaVuSans.ttf`, Bitstream Vera licence with DejaVu's
//! changes in the public domain, `assets/fonts/LICENSE-DejaVu`), so drawing
//! needs no font library or font files on the machine.

use crate::error::{Error, Result};
use crate::eval::Summary;
use crate::line::Line;
use crate::sim::{MachineStatus, TraceEvent, TraceKind};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

pub mod study;

const FONT: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/assets/fonts/DejaVuSans.ttf"
));
const SANS: &str = "sans-serif";

/// Register the embedded font under the family plotters asks for.
fn fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType file (checked by the tests); if
        // registration failed, text would fail to draw with an error.
        let _ = plotters::style::register_font(SANS, FontStyle::Normal, FONT);
    });
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::io(
        path.display(),
        std::io::Error::other(format!("drawing the chart: {e}")),
    )
}

/// Draw with `f` into a temporary PNG beside `path`, then rename it there.
fn png(
    path: &Path,
    size: (u32, u32),
    f: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> std::result::Result<(), String>,
) -> Result<()> {
    fonts();
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(Error::io(
            path.display(),
            std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("directory {} does not exist", dir.display()),
            ),
        ));
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "chart".into());
    let tmp = dir.join(format!(".{name}.tmp{}.png", std::process::id()));
    let drawn = {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| e.to_string())
            .and_then(|()| f(&root))
            .and_then(|()| root.present().map_err(|e| e.to_string()))
    };
    if let Err(e) = drawn {
        let _ = std::fs::remove_file(&tmp);
        return Err(plot_err(path, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path.display(), e)
    })
}

fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Colours of the product types, the policies and the series: twelve, so
/// that a study's four learners and eight rules each have their own.
const PALETTE: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(188, 189, 34),
    RGBColor(127, 127, 127),
    RGBColor(57, 59, 121),
    RGBColor(123, 65, 115),
];

fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// A number for an axis: no spurious decimals, thousands as `k`.
pub fn tick(v: f64) -> String {
    let a = v.abs();
    if a >= 10_000.0 {
        format!("{:.0}k", v / 1000.0)
    } else if a >= 100.0 || v == v.round() {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

// ----- the training curve -----

/// One episode of a training curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// 1-based episode number.
    pub episode: usize,
    /// Sum of the episode's rewards (Eq. 6).
    pub reward: f64,
    pub satisfaction: f64,
    /// Mean satisfaction of the greedy policy on the validation shifts, if
    /// it was validated after this episode.
    pub validation: Option<f64>,
}

/// What a curve marks beyond the episodes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CurveNotes {
    /// Episodes `1..=n` were driven by the demonstrator.
    pub demo_episodes: Option<usize>,
    /// The episode whose policy is in the policy file.
    pub selected: Option<usize>,
    /// A reference satisfaction on the validation shifts (the best rule's)
    /// and its label.
    pub reference: Option<(String, f64)>,
}

impl CurvePoint {
    /// The episodes of a `curve.csv` as `fmsched train` writes it (columns
    /// `episode`, `reward`, `satisfaction`, `validation_satisfaction` found
    /// by name).
    pub fn parse_csv(text: &str, source: &str) -> Result<Vec<CurvePoint>> {
        let bad = |line: usize, what: String| {
            Error::io(
                source,
                std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("line {line}: {what}"),
                ),
            )
        };
        let mut lines = text.lines();
        let header: Vec<&str> = lines
            .next()
            .ok_or_else(|| bad(1, "empty file".into()))?
            .split(',')
            .collect();
        let col = |name: &str| {
            header
                .iter()
                .position(|h| *h == name)
                .ok_or_else(|| bad(1, format!("no column {name}")))
        };
        let (ce, cr, cs, cv) = (
            col("episode")?,
            col("reward")?,
            col("satisfaction")?,
            col("validation_satisfaction")?,
        );
        let mut out = Vec::new();
        for (i, l) in lines.enumerate() {
            let f: Vec<&str> = l.split(',').collect();
            let get = |c: usize| f.get(c).copied().unwrap_or("");
            let num = |c: usize| {
                get(c)
                    .parse::<f64>()
                    .map_err(|_| bad(i + 2, format!("{:?} is not a number", get(c))))
            };
            out.push(CurvePoint {
                episode: get(ce)
                    .parse()
                    .map_err(|_| bad(i + 2, format!("episode {:?}", get(ce))))?,
                reward: num(cr)?,
                satisfaction: num(cs)?,
                validation: if get(cv).is_empty() {
                    None
                } else {
                    Some(num(cv)?)
                },
            });
        }
        Ok(out)
    }
}

/// The episode whose validation is the best, the first of equals (the
/// trainer keeps a policy only when it beats every earlier validation).
pub fn best_validation(points: &[CurvePoint]) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for p in points {
        if let Some(v) = p.validation {
            if best.is_none_or(|(_, b)| v > b) {
                best = Some((p.episode, v));
            }
        }
    }
    best.map(|(e, _)| e)
}

/// Trailing moving average over `w` episodes (fewer at the start).
pub fn moving_average(xs: &[f64], w: usize) -> Vec<f64> {
    let w = w.max(1);
    let mut out = Vec::with_capacity(xs.len());
    let mut sum = 0.0;
    for (i, &x) in xs.iter().enumerate() {
        sum += x;
        if i >= w {
            sum -= xs[i - w];
        }
        out.push(sum / (i + 1).min(w) as f64);
    }
    out
}

fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        (lo, hi) = (lo - 0.5, hi + 0.5);
    }
    let pad = 0.06 * (hi - lo);
    (lo - pad, hi + pad)
}

/// Draw a training curve: reward (top) and satisfaction (bottom) per
/// episode with their moving averages, the validations, the reference,
/// the selected episode and the end of the demonstrations.
pub fn training_curve(
    path: &Path,
    title: &str,
    points: &[CurvePoint],
    notes: &CurveNotes,
) -> Result<()> {
    png(path, (1000, 720), |root| {
        let root = root.titled(title, (SANS, 20)).map_err(s)?;
        let panels = root.split_evenly((2, 1));
        let n = points.last().map_or(2, |p| p.episode.max(2)) as f64;
        let window = (points.len() / 10).clamp(1, 20);
        let x = |p: &CurvePoint| p.episode as f64;
        let rewards: Vec<f64> = points.iter().map(|p| p.reward).collect();
        let sats: Vec<f64> = points.iter().map(|p| p.satisfaction).collect();
        let val: Vec<(f64, f64)> = points
            .iter()
            .filter_map(|p| p.validation.map(|v| (x(p), v)))
            .collect();
        for (i, panel) in panels.iter().enumerate() {
            let (ys, name, axis) = if i == 0 {
                (&rewards, "reward per episode", "reward (Eq. 6)")
            } else {
                (&sats, "satisfaction per episode", "demand satisfaction")
            };
            let avg = moving_average(ys, window);
            let extra: Vec<f64> = if i == 1 {
                val.iter()
                    .map(|v| v.1)
                    .chain(notes.reference.iter().map(|r| r.1))
                    .collect()
            } else {
                Vec::new()
            };
            let (lo, hi) = span(ys.iter().copied().chain(extra));
            let mut chart = ChartBuilder::on(panel)
                .margin(10)
                .x_label_area_size(36)
                .y_label_area_size(64)
                .build_cartesian_2d(0.5..n + 0.5, lo..hi)
                .map_err(s)?;
            chart
                .configure_mesh()
                .x_desc("episode")
                .y_desc(axis)
                .y_label_formatter(&|v| tick(*v))
                .x_label_formatter(&|v| format!("{v:.0}"))
                .label_style((SANS, 13))
                .axis_desc_style((SANS, 14))
                .light_line_style(RGBColor(246, 246, 246))
                .draw()
                .map_err(s)?;
            if let Some(d) = notes.demo_episodes.filter(|&d| d > 0) {
                let end = (d as f64).min(n) + 0.5;
                chart
                    .draw_series([Rectangle::new(
                        [(0.5, lo), (end, hi)],
                        RGBColor(255, 243, 205).filled(),
                    )])
                    .map_err(s)?
                    .label(format!("demonstrations (episodes 1-{d})"))
                    .legend(|(x, y)| {
                        Rectangle::new(
                            [(x, y - 5), (x + 16, y + 5)],
                            RGBColor(255, 225, 140).filled(),
                        )
                    });
            }
            let light = colour(0).mix(0.35);
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(x).zip(ys.iter().copied()),
                    light.stroke_width(1),
                ))
                .map_err(s)?
                .label(name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], light));
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(x).zip(avg),
                    colour(0).stroke_width(2),
                ))
                .map_err(s)?
                .label(format!("moving average over {window} episodes"))
                .legend(|(x, y)| {
                    PathElement::new([(x, y), (x + 16, y)], colour(0).stroke_width(2))
                });
            if i == 1 {
                if !val.is_empty() {
                    chart
                        .draw_series(LineSeries::new(
                            val.iter().copied(),
                            colour(3).stroke_width(2),
                        ))
                        .map_err(s)?
                        .label("validation (greedy policy, validation shifts)")
                        .legend(|(x, y)| {
                            PathElement::new([(x, y), (x + 16, y)], colour(3).stroke_width(2))
                        });
                    chart
                        .draw_series(val.iter().map(|&p| Circle::new(p, 2, colour(3).filled())))
                        .map_err(s)?;
                }
                if let Some((label, v)) = &notes.reference {
                    let v = *v;
                    chart
                        .draw_series(DashedLineSeries::new(
                            [(0.5, v), (n + 0.5, v)],
                            8,
                            5,
                            BLACK.stroke_width(1),
                        ))
                        .map_err(s)?
                        .label(format!("{label}: {v:.3}"))
                        .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK));
                }
            }
            if let Some(e) = notes.selected {
                let e = e as f64;
                chart
                    .draw_series(DashedLineSeries::new(
                        [(e, lo), (e, hi)],
                        4,
                        4,
                        colour(2).stroke_width(2),
                    ))
                    .map_err(s)?
                    .label(format!("selected policy (episode {e:.0})"))
                    .legend(|(x, y)| {
                        PathElement::new([(x, y), (x + 16, y)], colour(2).stroke_width(2))
                    });
            }
            series_box(&mut chart, SeriesLabelPosition::LowerRight, 12)?;
        }
        Ok(())
    })
}

// ----- the Gantt chart of a trace -----

/// What a robot is doing, for the Gantt chart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotActivity {
    Idle,
    Travelling,
    /// At its task's machine: unloading, loading, or waiting for a repair.
    Serving,
}

/// A row's intervals: (start s, end s, state).
pub type Intervals<T> = Vec<(f64, f64, T)>;

/// Per machine, the intervals of its status, from a trace's status events.
pub fn machine_intervals(line: &Line, trace: &[TraceEvent]) -> Vec<Intervals<MachineStatus>> {
    let m = line.n_machines();
    let end = trace.last().map_or(0.0, |e| e.time_s);
    let mut out = vec![Vec::new(); m];
    let mut open: Vec<Option<(f64, MachineStatus)>> = vec![None; m];
    for e in trace {
        if let TraceKind::Status { machine, status } = e.kind {
            if let Some((t0, st)) = open[machine] {
                if e.time_s > t0 {
                    out[machine].push((t0, e.time_s, st));
                }
            }
            open[machine] = Some((e.time_s, status));
        }
    }
    for (j, o) in open.into_iter().enumerate() {
        if let Some((t0, st)) = o {
            if end > t0 {
                out[j].push((t0, end, st));
            }
        }
    }
    out
}

/// Per robot, the intervals of travelling and serving (idle elsewhere).
pub fn robot_intervals(line: &Line, trace: &[TraceEvent]) -> Vec<Intervals<RobotActivity>> {
    let n = line.n_robots();
    let end = trace.last().map_or(0.0, |e| e.time_s);
    let mut out = vec![Vec::new(); n];
    let mut open: Vec<(f64, RobotActivity)> = vec![(0.0, RobotActivity::Idle); n];
    let mut switch =
        |r: usize, t: f64, to: RobotActivity, out: &mut Vec<Intervals<RobotActivity>>| {
            let (t0, st) = open[r];
            if t > t0 && st != RobotActivity::Idle {
                out[r].push((t0, t, st));
            }
            open[r] = (t, to);
        };
    for e in trace {
        let t = e.time_s;
        match e.kind {
            TraceKind::Decision {
                robot,
                machine: Some(_),
                ..
            } => switch(robot, t, RobotActivity::Serving, &mut out),
            TraceKind::TravelStart { robot, .. } => {
                switch(robot, t, RobotActivity::Travelling, &mut out)
            }
            TraceKind::Arrival { robot, .. } => switch(robot, t, RobotActivity::Serving, &mut out),
            TraceKind::TaskEnd { robot, .. } => switch(robot, t, RobotActivity::Idle, &mut out),
            _ => {}
        }
    }
    for r in 0..n {
        switch(r, end, RobotActivity::Idle, &mut out);
    }
    out
}

fn status_colour(s: MachineStatus) -> RGBColor {
    match s {
        MachineStatus::Busy => RGBColor(44, 160, 44),
        MachineStatus::Down => RGBColor(214, 39, 40),
        MachineStatus::Starved => RGBColor(255, 187, 120),
        MachineStatus::Blocked => RGBColor(148, 103, 189),
        MachineStatus::Waiting => RGBColor(255, 230, 90),
    }
}

fn activity_colour(a: RobotActivity) -> RGBColor {
    match a {
        RobotActivity::Travelling => RGBColor(31, 119, 180),
        RobotActivity::Serving => RGBColor(23, 190, 207),
        RobotActivity::Idle => RGBColor(225, 225, 225),
    }
}

/// Draw the Gantt chart of a traced episode of `line` from 0 to `until_s`:
/// a row per machine coloured by status (busy, down, starved, blocked,
/// waiting) and a row per robot (travelling, serving, idle); below it the
/// cumulative orders and production per product type.
pub fn gantt(
    path: &Path,
    line: &Line,
    trace: &[TraceEvent],
    until_s: f64,
    title: &str,
) -> Result<()> {
    let end = trace.last().map_or(0.0, |e| e.time_s);
    let until = until_s.min(end).max(1.0);
    let (m, n) = (line.n_machines(), line.n_robots());
    let rows = m + n;
    let (unit, unit_name) = if until <= 3.0 * 3600.0 {
        (60.0, "minutes")
    } else {
        (3600.0, "hours")
    };
    let xmax = until / unit;
    let machines = machine_intervals(line, trace);
    let robots = robot_intervals(line, trace);
    let names: Vec<String> = line
        .machines
        .iter()
        .map(|mc| mc.name.clone())
        .chain((0..n).map(crate::sim::trace::robot_name))
        .collect();
    let height = 150 + 30 * rows as u32 + 300;
    png(path, (1400, height), |root| {
        let root = root.titled(title, (SANS, 20)).map_err(s)?;
        // The legend strip.
        let (legend, rest) = root.split_vertically(34);
        let mut x = 80;
        let items: Vec<(String, RGBColor)> = [
            MachineStatus::Busy,
            MachineStatus::Down,
            MachineStatus::Starved,
            MachineStatus::Blocked,
            MachineStatus::Waiting,
        ]
        .into_iter()
        .map(|st| (format!("machine {}", st.name()), status_colour(st)))
        .chain(
            [
                (RobotActivity::Travelling, "robot travelling"),
                (RobotActivity::Serving, "robot serving"),
                (RobotActivity::Idle, "robot idle"),
            ]
            .into_iter()
            .map(|(a, l)| (l.to_string(), activity_colour(a))),
        )
        .collect();
        for (label, c) in items {
            legend
                .draw(&Rectangle::new([(x, 10), (x + 18, 26)], c.filled()))
                .map_err(s)?;
            legend
                .draw(&Text::new(label.clone(), (x + 24, 11), (SANS, 14)))
                .map_err(s)?;
            x += 34 + 8 * label.len() as i32;
        }
        let (top, bottom) = rest.split_vertically(40 + 30 * rows as u32 + 40);
        let mut chart = ChartBuilder::on(&top)
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..xmax, (0..rows as i32 - 1).into_segmented())
            .map_err(s)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .x_desc(format!("time ({unit_name})"))
            .x_label_formatter(&|v| tick(*v))
            .y_labels(rows)
            .y_label_formatter(&|v| match v {
                SegmentValue::CenterOf(i) | SegmentValue::Exact(i) => {
                    // Machines on top, in line order; robots below.
                    let k = rows as i32 - 1 - *i;
                    names.get(k as usize).cloned().unwrap_or_default()
                }
                SegmentValue::Last => String::new(),
            })
            .label_style((SANS, 14))
            .axis_desc_style((SANS, 14))
            .draw()
            .map_err(s)?;
        let row = |k: usize| rows as i32 - 1 - k as i32;
        let bar = |k: usize, t0: f64, t1: f64, c: RGBColor| {
            let y = row(k);
            Rectangle::new(
                [
                    (t0.min(until) / unit, SegmentValue::Exact(y)),
                    (t1.min(until) / unit, SegmentValue::Exact(y + 1)),
                ],
                c.filled(),
            )
        };
        for (j, iv) in machines.iter().enumerate() {
            chart
                .draw_series(
                    iv.iter()
                        .filter(|(t0, _, _)| *t0 < until)
                        .map(|&(t0, t1, st)| bar(j, t0, t1, status_colour(st))),
                )
                .map_err(s)?;
        }
        for (r, iv) in robots.iter().enumerate() {
            chart
                .draw_series([bar(m + r, 0.0, until, activity_colour(RobotActivity::Idle))])
                .map_err(s)?;
            chart
                .draw_series(
                    iv.iter()
                        .filter(|(t0, _, _)| *t0 < until)
                        .map(|&(t0, t1, a)| bar(m + r, t0, t1, activity_colour(a))),
                )
                .map_err(s)?;
        }
        // White lines between the rows, a wider one between machines and robots.
        for k in 1..rows {
            let y = SegmentValue::Exact(row(k) + 1);
            let w = if k == m { 5 } else { 2 };
            chart
                .draw_series([PathElement::new(
                    vec![(0.0, y.clone()), (xmax, y)],
                    WHITE.stroke_width(w),
                )])
                .map_err(s)?;
        }
        // Orders and production per type, cumulative.
        let n_l = line.n_products();
        let mut ordered: Vec<Vec<(f64, f64)>> = vec![vec![(0.0, 0.0)]; n_l];
        let mut made: Vec<Vec<(f64, f64)>> = vec![vec![(0.0, 0.0)]; n_l];
        for e in trace.iter().filter(|e| e.time_s <= until) {
            let (series, l) = match e.kind {
                TraceKind::Order { product } => (&mut ordered, product),
                TraceKind::Produced { product, .. } => (&mut made, product),
                _ => continue,
            };
            let x = e.time_s / unit;
            let last = series[l].last().map_or(0.0, |p| p.1);
            series[l].push((x, last));
            series[l].push((x, last + 1.0));
        }
        for v in ordered.iter_mut().chain(made.iter_mut()) {
            let last = v.last().map_or(0.0, |p| p.1);
            v.push((xmax, last));
        }
        let ymax = ordered
            .iter()
            .chain(&made)
            .filter_map(|v| v.last().map(|p| p.1))
            .fold(1.0, f64::max);
        let mut chart = ChartBuilder::on(&bottom)
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..xmax, 0.0..ymax * 1.08)
            .map_err(s)?;
        chart
            .configure_mesh()
            .x_desc(format!("time ({unit_name})"))
            .y_desc("units since the start")
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .label_style((SANS, 13))
            .axis_desc_style((SANS, 14))
            .light_line_style(RGBColor(246, 246, 246))
            .draw()
            .map_err(s)?;
        for l in 0..n_l {
            let c = colour(l);
            let name = &line.products[l].name;
            chart
                .draw_series(DashedLineSeries::new(
                    ordered[l].iter().copied(),
                    6,
                    4,
                    c.stroke_width(2),
                ))
                .map_err(s)?
                .label(format!("{name} ordered"))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 6, y)], c.stroke_width(2)));
            chart
                .draw_series(LineSeries::new(made[l].iter().copied(), c.stroke_width(2)))
                .map_err(s)?
                .label(format!("{name} produced"))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], c.stroke_width(2)));
        }
        series_box(&mut chart, SeriesLabelPosition::UpperLeft, 13)?;
        Ok(())
    })
}

// ----- compare and report -----

/// Horizontal bars, one per label from the top: the mean, its 95%
/// interval as a whisker, and optional dots (e.g. one per line).
fn hbars(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    caption: &str,
    x_desc: &str,
    labels: &[String],
    means: &[(f64, Option<f64>)],
    dots: &[Vec<f64>],
) -> std::result::Result<(), String> {
    let k = labels.len();
    let ends = means
        .iter()
        .flat_map(|&(m, c)| [m - c.unwrap_or(0.0), m + c.unwrap_or(0.0)])
        .chain(dots.iter().flatten().copied());
    let (lo, hi) = span(ends);
    let lo = lo.max(0.0);
    let hi = hi.max(lo + 0.01);
    let widest = labels.iter().map(|l| l.chars().count()).max().unwrap_or(4) as u32;
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .caption(caption, (SANS, 15))
        .x_label_area_size(40)
        .y_label_area_size(20 + 8 * widest)
        .build_cartesian_2d(lo..hi, (0..k as i32 - 1).into_segmented())
        .map_err(s)?;
    // Bar i is row k-1-i: the first label on top.
    let row = |i: usize| k as i32 - 1 - i as i32;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(k)
        .y_label_formatter(&|v| match v {
            SegmentValue::CenterOf(r) => labels
                .get((k as i32 - 1 - *r) as usize)
                .cloned()
                .unwrap_or_default(),
            _ => String::new(),
        })
        .x_desc(x_desc)
        .x_label_formatter(&|v| format!("{v:.3}"))
        .label_style((SANS, 13))
        .axis_desc_style((SANS, 13))
        .light_line_style(WHITE)
        .draw()
        .map_err(s)?;
    for (i, &(mean, ci)) in means.iter().enumerate() {
        let r = row(i);
        chart
            .draw_series([Rectangle::new(
                [
                    (lo, SegmentValue::Exact(r)),
                    (mean, SegmentValue::Exact(r + 1)),
                ],
                colour(i).mix(0.7).filled(),
            )])
            .map_err(s)?;
        for y in [r, r + 1] {
            chart
                .draw_series([PathElement::new(
                    vec![(lo, SegmentValue::Exact(y)), (hi, SegmentValue::Exact(y))],
                    WHITE.stroke_width(8),
                )])
                .map_err(s)?;
        }
        if let Some(c) = ci {
            let y = || SegmentValue::CenterOf(r);
            chart
                .draw_series([PathElement::new(
                    vec![(mean - c, y()), (mean + c, y())],
                    BLACK.stroke_width(2),
                )])
                .map_err(s)?;
            for x in [mean - c, mean + c] {
                chart
                    .draw_series([PathElement::new(
                        vec![(x, SegmentValue::Exact(r)), (x, SegmentValue::Exact(r + 1))],
                        BLACK.stroke_width(1),
                    )])
                    .map_err(s)?;
            }
        }
        chart
            .draw_series(dots.iter().filter_map(|d| {
                d.get(i)
                    .map(|&v| Circle::new((v, SegmentValue::CenterOf(r)), 3, BLACK.filled()))
            }))
            .map_err(s)?;
    }
    Ok(())
}

/// The series' labels in a box at `pos`, in the charts' one style.
fn series_box<'a, 'b: 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, CT>,
    pos: SeriesLabelPosition,
    size: u32,
) -> std::result::Result<(), String> {
    chart
        .configure_series_labels()
        .position(pos)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(200, 200, 200))
        .label_font((SANS, size))
        .draw()
        .map_err(s)
}

/// The mesh of a chart with one group of bars per product type on
/// `0..products.len()`: each type's name under the middle of its group, no
/// vertical grid lines.
fn product_axis(
    chart: &mut ChartContext<'_, BitMapBackend<'_>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    products: &[String],
    y_desc: &str,
) -> std::result::Result<(), String> {
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(products.len() * 2 + 1)
        .x_label_formatter(&|v| {
            let c = v - v.floor();
            if (c - 0.5).abs() < 1e-6 {
                products
                    .get(v.floor() as usize)
                    .cloned()
                    .unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_desc(y_desc)
        .y_label_formatter(&|v| tick(*v))
        .label_style((SANS, 13))
        .axis_desc_style((SANS, 13))
        .light_line_style(WHITE)
        .draw()
        .map_err(s)
}

/// Draw what `fmsched compare` prints: mean satisfaction per policy with
/// its 95% interval (left), and mean production per type against the mean
/// demand (right).
pub fn compare_chart(path: &Path, title: &str, summaries: &[Summary]) -> Result<()> {
    let k = summaries.len();
    if k == 0 {
        return Err(Error::arg("policies", "nothing to draw"));
    }
    let labels: Vec<String> = summaries.iter().map(|s| short(&s.policy)).collect();
    let height = 620.max(160 + 40 * k as u32);
    png(path, (1400, height), |root| {
        let root = root.titled(title, (SANS, 20)).map_err(s)?;
        let (left, right) = root.split_horizontally(620);
        let means: Vec<(f64, Option<f64>)> = summaries
            .iter()
            .map(|s| (s.satisfaction, s.satisfaction_ci95))
            .collect();
        hbars(
            &left,
            "satisfaction per policy (mean, 95% interval)",
            "satisfaction: sum min(Y, D) / sum D",
            &labels,
            &means,
            &[],
        )?;
        // Production per type against demand.
        let n_l = summaries[0].products.len();
        let ymax = summaries
            .iter()
            .flat_map(|s| s.produced.iter().chain(&s.demand).copied())
            .fold(1.0, f64::max)
            * (1.15 + 0.06 * k as f64);
        let mut chart = ChartBuilder::on(&right)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .caption(
                "production per type (bars) against demand (black line)",
                (SANS, 15),
            )
            .build_cartesian_2d(0.0..n_l as f64, 0.0..ymax)
            .map_err(s)?;
        let products = &summaries[0].products;
        product_axis(&mut chart, products, "units per shift (mean)")?;
        let w = 0.8 / k as f64;
        for l in 0..n_l {
            for (i, sm) in summaries.iter().enumerate() {
                let x0 = l as f64 + 0.1 + w * i as f64;
                let y = sm.produced.get(l).copied().unwrap_or(0.0);
                let bar = chart
                    .draw_series([Rectangle::new(
                        [(x0, 0.0), (x0 + w * 0.9, y)],
                        colour(i).mix(0.7).filled(),
                    )])
                    .map_err(s)?;
                if l == 0 {
                    let c = colour(i);
                    bar.label(labels[i].clone()).legend(move |(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 14, y + 5)], c.mix(0.7).filled())
                    });
                }
            }
            let d = summaries[0].demand.get(l).copied().unwrap_or(0.0);
            chart
                .draw_series([PathElement::new(
                    vec![(l as f64 + 0.05, d), (l as f64 + 0.95, d)],
                    BLACK.stroke_width(2),
                )])
                .map_err(s)?;
        }
        series_box(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
        Ok(())
    })
}

/// A policy's label on an axis: a file's name without its directories.
fn short(policy: &str) -> String {
    Path::new(policy)
        .file_name()
        .map_or(policy.to_string(), |n| n.to_string_lossy().into_owned())
}

/// Draw what `fmsched report` prints: per policy, the mean attainment over
/// the lines with its 95% interval (bar and whisker), and every line's mean
/// as a dot.
pub fn report_chart(
    path: &Path,
    title: &str,
    policies: &[String],
    per_line: &[Vec<f64>],
    over_lines: &[(f64, Option<f64>)],
) -> Result<()> {
    let k = policies.len();
    if k == 0 {
        return Err(Error::arg("policies", "nothing to draw"));
    }
    let labels: Vec<String> = policies.iter().map(|p| short(p)).collect();
    png(path, (1000, 200 + 44 * k as u32), |root| {
        let root = root.titled(title, (SANS, 20)).map_err(s)?;
        hbars(
            &root,
            "mean over the lines (bar, 95% interval) and each line's mean (dots)",
            "attainment: satisfied units / upper bound",
            &labels,
            over_lines,
            per_line,
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_font_is_a_font() {
        assert!(plotters::style::register_font("fmsched-test", FontStyle::Normal, FONT).is_ok());
    }

    #[test]
    fn moving_average_and_selection() {
        assert_eq!(
            moving_average(&[1.0, 3.0, 5.0, 7.0], 2),
            [1.0, 2.0, 4.0, 6.0]
        );
        let p = |episode, validation| CurvePoint {
            episode,
            reward: 0.0,
            satisfaction: 0.0,
            validation,
        };
        let pts = [
            p(1, Some(0.5)),
            p(2, None),
            p(3, Some(0.7)),
            p(4, Some(0.7)),
        ];
        assert_eq!(best_validation(&pts), Some(3));
        assert_eq!(best_validation(&pts[..2]), Some(1));
        assert_eq!(best_validation(&[p(1, None)]), None);
        assert_eq!(tick(-70000.0), "-70k");
        assert_eq!(tick(0.25), "0.25");
        assert_eq!(tick(12.0), "12");
    }

    #[test]
    fn curve_csv_round_trip() {
        let text =
            "episode,seed,reward,satisfaction,produced_P1,updates,wall_s,validation_satisfaction\n\
                    1,9,-10.5,0.5,3,0,0.100,\n2,10,-8,0.75,4,5,0.200,0.800000\n";
        let pts = CurvePoint::parse_csv(text, "curve.csv").unwrap();
        assert_eq!(pts.len(), 2);
        assert_eq!(pts[1].validation, Some(0.8));
        assert_eq!(pts[0].reward, -10.5);
        let e = CurvePoint::parse_csv("episode,reward\n", "x.csv").unwrap_err();
        assert!(e.to_string().contains("satisfaction"), "{e}");
    }
}
