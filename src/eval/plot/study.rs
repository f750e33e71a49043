//! The figures of `fmsched study` (docs/study.md): training curves of
//! several seeds as a mean with a band, production per type with 95%
//! intervals per policy, and histograms of paired gains over lines.

use super::{colour, png, product_axis, s, series_box, span, tick, SANS};
use crate::error::Result;
use plotters::prelude::*;
use std::path::Path;

/// One series of a curves figure: the per-seed curves (already smoothed)
/// of one algorithm (and start), and the mean episode at which they became
/// stable, if known.
#[derive(Debug, Clone, PartialEq)]
pub struct CurveBand {
    pub label: String,
    /// `curves[seed][episode - 1]`.
    pub curves: Vec<Vec<f64>>,
    pub stable: Option<f64>,
}

/// Mean and min..max over seeds at every episode that all seeds reached.
fn band(curves: &[Vec<f64>]) -> Vec<(f64, f64, f64)> {
    let n = curves.iter().map(|c| c.len()).min().unwrap_or(0);
    (0..n)
        .map(|e| {
            let xs = curves.iter().map(|c| c[e]);
            let mean = xs.clone().sum::<f64>() / curves.len() as f64;
            let lo = xs.clone().fold(f64::INFINITY, f64::min);
            let hi = xs.fold(f64::NEG_INFINITY, f64::max);
            (mean, lo, hi)
        })
        .collect()
}

/// Training curves: per series the mean over seeds (line) and the range
/// over seeds (band), with a dashed mark at the mean stable episode.
pub fn curve_bands(path: &Path, title: &str, y_desc: &str, series: &[CurveBand]) -> Result<()> {
    let bands: Vec<Vec<(f64, f64, f64)>> = series.iter().map(|b| band(&b.curves)).collect();
    let n = bands.iter().map(|b| b.len()).max().unwrap_or(2).max(2) as f64;
    let (lo, hi) = span(bands.iter().flatten().flat_map(|&(_, a, b)| [a, b]));
    png(path, (1100, 640), |root| {
        let root = root.titled(title, (SANS, 18)).map_err(s)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .x_label_area_size(38)
            .y_label_area_size(70)
            .build_cartesian_2d(0.5..n + 0.5, lo..hi)
            .map_err(s)?;
        chart
            .configure_mesh()
            .x_desc("episode")
            .y_desc(y_desc)
            .y_label_formatter(&|v| tick(*v))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .label_style((SANS, 13))
            .axis_desc_style((SANS, 14))
            .light_line_style(RGBColor(246, 246, 246))
            .draw()
            .map_err(s)?;
        for (i, (b, pts)) in series.iter().zip(&bands).enumerate() {
            let c = colour(i);
            if b.curves.len() > 1 && !pts.is_empty() {
                let mut poly: Vec<(f64, f64)> = pts
                    .iter()
                    .enumerate()
                    .map(|(e, p)| (e as f64 + 1.0, p.2))
                    .collect();
                poly.extend(
                    pts.iter()
                        .enumerate()
                        .rev()
                        .map(|(e, p)| (e as f64 + 1.0, p.1)),
                );
                chart
                    .draw_series([Polygon::new(poly, c.mix(0.18).filled())])
                    .map_err(s)?;
            }
            let label = match b.stable {
                Some(e) => format!("{} (stable from episode {e:.1})", b.label),
                None => b.label.clone(),
            };
            chart
                .draw_series(LineSeries::new(
                    pts.iter().enumerate().map(|(e, p)| (e as f64 + 1.0, p.0)),
                    c.stroke_width(2),
                ))
                .map_err(s)?
                .label(label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], c.stroke_width(2)));
            if let Some(e) = b.stable {
                chart
                    .draw_series(DashedLineSeries::new(
                        [(e, lo), (e, hi)],
                        5,
                        4,
                        c.stroke_width(1),
                    ))
                    .map_err(s)?;
            }
        }
        series_box(&mut chart, SeriesLabelPosition::LowerRight, 12)?;
        Ok(())
    })
}

/// One policy of a production chart: mean units per type and the 95%
/// half-widths (None: no interval).
#[derive(Debug, Clone, PartialEq)]
pub struct Production {
    pub label: String,
    pub produced: Vec<f64>,
    pub ci95: Vec<Option<f64>>,
}

/// Production per type: one bar per policy in each type's group, with its
/// 95% interval as a whisker, and the mean demand per type as a black line.
pub fn production_chart(
    path: &Path,
    title: &str,
    products: &[String],
    demand: &[f64],
    policies: &[Production],
) -> Result<()> {
    let k = policies.len().max(1);
    let n_l = products.len().max(1);
    let ymax = policies
        .iter()
        .flat_map(|p| {
            p.produced
                .iter()
                .zip(&p.ci95)
                .map(|(y, c)| y + c.unwrap_or(0.0))
        })
        .chain(demand.iter().copied())
        .fold(1.0, f64::max)
        * (1.12 + 0.045 * k as f64);
    png(path, (1200, 640), |root| {
        let root = root.titled(title, (SANS, 18)).map_err(s)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..n_l as f64, 0.0..ymax)
            .map_err(s)?;
        product_axis(&mut chart, products, "units per shift (mean, 95% interval)")?;
        let w = 0.8 / k as f64;
        for l in 0..n_l {
            for (i, p) in policies.iter().enumerate() {
                let x0 = l as f64 + 0.1 + w * i as f64;
                let y = p.produced.get(l).copied().unwrap_or(0.0);
                let c = colour(i);
                let bar = chart
                    .draw_series([Rectangle::new(
                        [(x0, 0.0), (x0 + w * 0.9, y)],
                        c.mix(0.7).filled(),
                    )])
                    .map_err(s)?;
                if l == 0 {
                    bar.label(p.label.clone()).legend(move |(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 14, y + 5)], c.mix(0.7).filled())
                    });
                }
                if let Some(Some(h)) = p.ci95.get(l) {
                    let xm = x0 + w * 0.45;
                    chart
                        .draw_series([PathElement::new(
                            vec![(xm, y - h), (xm, y + h)],
                            BLACK.stroke_width(1),
                        )])
                        .map_err(s)?;
                }
            }
            let d = demand.get(l).copied().unwrap_or(0.0);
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

/// Histograms of values (e.g. paired gains per line), one panel per group,
/// on a common axis; a vertical line marks zero.
pub fn histograms(
    path: &Path,
    title: &str,
    x_desc: &str,
    groups: &[(String, Vec<f64>)],
) -> Result<()> {
    let all = groups.iter().flat_map(|g| g.1.iter().copied());
    let (lo, hi) = span(all.chain([0.0]));
    let total = groups.iter().map(|g| g.1.len()).max().unwrap_or(1);
    let bins = ((total as f64).sqrt().ceil() as usize).clamp(5, 30);
    let width = (hi - lo) / bins as f64;
    let rows = groups.len().max(1);
    png(path, (1000, 120 + 260 * rows as u32), |root| {
        let root = root.titled(title, (SANS, 18)).map_err(s)?;
        let panels = root.split_evenly((rows, 1));
        for (i, ((label, xs), panel)) in groups.iter().zip(panels.iter()).enumerate() {
            let mut counts = vec![0usize; bins];
            for &x in xs.iter().filter(|x| x.is_finite()) {
                let b = (((x - lo) / width).floor() as isize).clamp(0, bins as isize - 1);
                counts[b as usize] += 1;
            }
            let cmax = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
            let mut chart = ChartBuilder::on(panel)
                .margin(10)
                .caption(format!("{label}: {} values", xs.len()), (SANS, 14))
                .x_label_area_size(36)
                .y_label_area_size(50)
                .build_cartesian_2d(lo..hi, 0.0..cmax * 1.15)
                .map_err(s)?;
            chart
                .configure_mesh()
                .x_desc(x_desc)
                .y_desc("count")
                .x_label_formatter(&|v| tick(*v))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .label_style((SANS, 12))
                .axis_desc_style((SANS, 13))
                .light_line_style(RGBColor(246, 246, 246))
                .draw()
                .map_err(s)?;
            let c = colour(i);
            chart
                .draw_series(counts.iter().enumerate().map(|(b, &n)| {
                    let x0 = lo + width * b as f64;
                    Rectangle::new(
                        [(x0, 0.0), (x0 + width * 0.95, n as f64)],
                        c.mix(0.7).filled(),
                    )
                }))
                .map_err(s)?;
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.0, 0.0), (0.0, cmax * 1.15)],
                    6,
                    4,
                    BLACK.stroke_width(1),
                ))
                .map_err(s)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_is_mean_and_range_over_the_common_episodes() {
        let b = band(&[vec![1.0, 2.0, 9.0], vec![3.0, 6.0]]);
        assert_eq!(b, vec![(2.0, 1.0, 3.0), (4.0, 2.0, 6.0)]);
    }

    #[test]
    fn the_figures_draw() {
        let dir = std::env::temp_dir().join(format!("fmsched-study-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let c = CurveBand {
            label: "a".into(),
            curves: vec![vec![1.0, 2.0, 3.0], vec![2.0, 2.5, 2.0]],
            stable: Some(2.0),
        };
        curve_bands(&dir.join("c.png"), "t", "reward", &[c]).unwrap();
        let p = Production {
            label: "p".into(),
            produced: vec![1.0, 2.0],
            ci95: vec![Some(0.5), None],
        };
        production_chart(
            &dir.join("p.png"),
            "t",
            &["A".into(), "B".into()],
            &[1.5, 1.5],
            &[p],
        )
        .unwrap();
        histograms(
            &dir.join("h.png"),
            "t",
            "gain",
            &[("x".into(), vec![-1.0, 0.5, 2.0])],
        )
        .unwrap();
        for f in ["c.png", "p.png", "h.png"] {
            let bytes = std::fs::read(dir.join(f)).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{f}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
