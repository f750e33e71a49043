//! The training curve: one row per episode, written as CSV and drawn as a PNG
//! (plotters, bitmap backend). When text cannot be rendered (no fonts on the
//! machine) the plot is drawn without text rather than failing.

use super::checkpoint::write_atomic;
use crate::error::{Error, Result};
use plotters::prelude::*;
use serde_json::{json, Value};
use std::path::Path;

/// One episode of the curve.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Row {
    pub(crate) episode: usize,
    pub(crate) seed: u64,
    pub(crate) reward: f64,
    pub(crate) satisfaction: f64,
    pub(crate) produced: Vec<f64>,
    pub(crate) updates: u64,
    pub(crate) wall_s: f64,
    /// Mean satisfaction of the greedy policy on the validation seeds, when
    /// it was validated after this episode.
    pub(crate) validation: Option<f64>,
}

impl Row {
    pub(crate) fn to_json(&self) -> Value {
        json!([
            self.episode,
            self.seed.to_string(),
            self.reward,
            self.satisfaction,
            self.produced,
            self.updates,
            self.wall_s,
            self.validation
        ])
    }

    pub(crate) fn from_json(v: &Value) -> Option<Row> {
        let a = v.as_array()?;
        Some(Row {
            episode: a.first()?.as_u64()? as usize,
            seed: a.get(1)?.as_str()?.parse().ok()?,
            reward: a.get(2)?.as_f64()?,
            satisfaction: a.get(3)?.as_f64()?,
            produced: a
                .get(4)?
                .as_array()?
                .iter()
                .map(|x| x.as_f64())
                .collect::<Option<_>>()?,
            updates: a.get(5)?.as_u64()?,
            wall_s: a.get(6)?.as_f64()?,
            validation: match a.get(7) {
                None | Some(Value::Null) => None,
                Some(v) => Some(v.as_f64()?),
            },
        })
    }
}

/// Write `rows` as CSV with one production column per product.
pub(crate) fn write_csv(path: &Path, products: &[String], rows: &[Row]) -> Result<()> {
    let mut s = String::from("episode,seed,reward,satisfaction");
    for p in products {
        s.push_str(&format!(",produced_{p}"));
    }
    s.push_str(",updates,wall_s,validation_satisfaction\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{:.6},{:.6}",
            r.episode, r.seed, r.reward, r.satisfaction
        ));
        for y in &r.produced {
            s.push_str(&format!(",{y}"));
        }
        s.push_str(&format!(",{},{:.3},", r.updates, r.wall_s));
        if let Some(v) = r.validation {
            s.push_str(&format!("{v:.6}"));
        }
        s.push('\n');
    }
    write_atomic(path, s.as_bytes())
}

const W: u32 = 900;
const H: u32 = 600;

fn draw(file: &Path, rows: &[Row], title: &str, text: bool) -> std::result::Result<(), String> {
    let root = BitMapBackend::new(file, (W, H)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((2, 1));
    let n = rows.len().max(2) as f64;
    let series: [(&str, Vec<(f64, f64)>); 2] = [
        (
            "reward per episode",
            rows.iter().map(|r| (r.episode as f64, r.reward)).collect(),
        ),
        (
            "demand satisfaction",
            rows.iter()
                .map(|r| (r.episode as f64, r.satisfaction))
                .collect(),
        ),
    ];
    let val: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|r| r.validation.map(|v| (r.episode as f64, v)))
        .collect();
    for (i, (panel, (name, pts))) in panels.iter().zip(series.iter()).enumerate() {
        let extra: &[(f64, f64)] = if i == 1 { &val } else { &[] };
        let (mut lo, mut hi) = pts
            .iter()
            .chain(extra)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.1), b.max(p.1))
            });
        if !lo.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo < 1e-9 {
            (lo, hi) = (lo - 0.5, hi + 0.5);
        }
        let pad = 0.05 * (hi - lo);
        let mut b = ChartBuilder::on(panel);
        b.margin(12);
        if text {
            b.caption(format!("{title}: {name}"), ("sans-serif", 18))
                .x_label_area_size(30)
                .y_label_area_size(60);
        }
        let mut chart = b
            .build_cartesian_2d(1.0..n, (lo - pad)..(hi + pad))
            .map_err(|e| e.to_string())?;
        let mut mesh = chart.configure_mesh();
        if !text {
            mesh.disable_x_axis().disable_y_axis();
        }
        mesh.draw().map_err(|e| e.to_string())?;
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), &BLUE))
            .map_err(|e| e.to_string())?;
        if !extra.is_empty() {
            // The greedy policy on the validation seeds.
            chart
                .draw_series(LineSeries::new(extra.iter().copied(), &RED))
                .map_err(|e| e.to_string())?;
        }
    }
    root.present().map_err(|e| e.to_string())
}

/// Draw reward and satisfaction per episode into a PNG, atomically.
pub(crate) fn write_png(path: &Path, rows: &[Row], title: &str) -> Result<()> {
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    let tmp = dir.join(format!(".curve.png.tmp{}.png", std::process::id()));
    if draw(&tmp, rows, title, true).is_err() {
        draw(&tmp, rows, title, false).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::Train(format!("plotting the curve {}: {e}", path.display()))
        })?;
    }
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path.display(), e))
}
