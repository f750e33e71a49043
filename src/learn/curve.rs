//! The training curve: one row per episode, written as CSV and drawn as a PNG
//! (`crate::eval::plot`, with its embedded font: no font library needed).

use super::checkpoint::write_atomic;
use crate::error::Result;
use crate::eval::plot;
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
    /// Where the episode's wall time went; `None` in the rows of runs
    /// written before it was recorded (their checkpoints still resume).
    pub(crate) phases: Option<Phases>,
}

/// Wall seconds of one episode's phases on the training thread (the thread
/// that calls `train`), measured around each step; recording them changes
/// no result. `env_s + update_s + demo_wait_s` is the episode's play, from
/// its start to its `wall_s`; validation and saving follow it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Phases {
    /// Playing the episode outside the updates and the waits: the
    /// simulator, observations, the actors' decisions, the replay (in a
    /// demonstration episode, storing the records played ahead).
    pub(crate) env_s: f64,
    /// Gradient updates, minibatch sampling included.
    pub(crate) update_s: f64,
    /// Waiting for the demonstration thread to finish this episode.
    pub(crate) demo_wait_s: f64,
    /// The demonstration thread's wall time playing this episode (ahead,
    /// beside the episode before it); `None` outside demonstration
    /// episodes.
    pub(crate) demo_s: Option<f64>,
    /// The validation after the episode (0 when none was due).
    pub(crate) validation_s: f64,
    /// Writing the policy, the checkpoint and the curve's plot after the
    /// episode (0 when no save followed it); `None` while not known: in
    /// the checkpoint's own copy of the row it describes the writing of.
    pub(crate) save_s: Option<f64>,
}

impl Phases {
    fn to_json(self) -> Value {
        json!([
            self.env_s,
            self.update_s,
            self.demo_wait_s,
            self.demo_s,
            self.validation_s,
            self.save_s
        ])
    }

    fn from_json(v: &Value) -> Option<Phases> {
        let a = v.as_array()?;
        let opt = |i: usize| -> Option<Option<f64>> {
            match a.get(i) {
                None | Some(Value::Null) => Some(None),
                Some(v) => Some(Some(v.as_f64()?)),
            }
        };
        Some(Phases {
            env_s: a.first()?.as_f64()?,
            update_s: a.get(1)?.as_f64()?,
            demo_wait_s: a.get(2)?.as_f64()?,
            demo_s: opt(3)?,
            validation_s: a.get(4)?.as_f64()?,
            save_s: opt(5)?,
        })
    }
}

impl Row {
    /// Record the wall time of the validation after the episode.
    pub(crate) fn set_validation_s(&mut self, seconds: f64) {
        if let Some(p) = self.phases.as_mut() {
            p.validation_s = seconds;
        }
    }

    pub(crate) fn to_json(&self) -> Value {
        json!([
            self.episode,
            self.seed.to_string(),
            self.reward,
            self.satisfaction,
            self.produced,
            self.updates,
            self.wall_s,
            self.validation,
            self.phases.map(Phases::to_json)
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
            // Absent from the rows of checkpoints written before it.
            phases: match a.get(8) {
                None | Some(Value::Null) => None,
                Some(v) => Some(Phases::from_json(v)?),
            },
        })
    }
}

/// The columns after `validation_satisfaction`: [`Phases`], seconds.
pub(crate) const PHASE_COLUMNS: [&str; 6] = [
    "env_s",
    "update_s",
    "demo_wait_s",
    "demo_s",
    "validation_s",
    "save_s",
];

/// Write `rows` as CSV with one production column per product, then the
/// phases of each episode (empty where not known).
pub(crate) fn write_csv(path: &Path, products: &[String], rows: &[Row]) -> Result<()> {
    let mut s = String::from("episode,seed,reward,satisfaction");
    for p in products {
        s.push_str(&format!(",produced_{p}"));
    }
    s.push_str(",updates,wall_s,validation_satisfaction");
    for c in PHASE_COLUMNS {
        s.push_str(&format!(",{c}"));
    }
    s.push('\n');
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
        let p = r.phases.unwrap_or_default();
        let cells = [
            Some(p.env_s),
            Some(p.update_s),
            Some(p.demo_wait_s),
            p.demo_s,
            Some(p.validation_s),
            p.save_s,
        ];
        for c in cells {
            s.push(',');
            if let (Some(x), Some(_)) = (c, r.phases) {
                s.push_str(&format!("{x:.3}"));
            }
        }
        s.push('\n');
    }
    write_atomic(path, s.as_bytes())
}

/// Draw reward and satisfaction per episode into a PNG, atomically, with
/// their moving averages, the validations and the selected episode
/// ([`crate::eval::plot::training_curve`]; `fmsched train` redraws it at the
/// end with the demonstrations and the best rule's validation as well).
pub(crate) fn write_png(path: &Path, rows: &[Row], title: &str) -> Result<()> {
    let points = points(rows);
    let notes = plot::CurveNotes {
        selected: plot::best_validation(&points),
        ..Default::default()
    };
    plot::training_curve(path, title, &points, &notes)
}

/// The plotted part of the rows.
fn points(rows: &[Row]) -> Vec<plot::CurvePoint> {
    rows.iter()
        .map(|r| plot::CurvePoint {
            episode: r.episode,
            reward: r.reward,
            satisfaction: r.satisfaction,
            validation: r.validation,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_csv_reads_back_as_the_plotted_points() {
        let row = |episode, validation, phases| Row {
            episode,
            seed: 7,
            reward: -1234.5,
            satisfaction: 0.625,
            produced: vec![3.0, 4.0],
            updates: 9,
            wall_s: 1.5,
            validation,
            phases,
        };
        let timed = Phases {
            env_s: 0.25,
            update_s: 1.125,
            demo_wait_s: 0.5,
            demo_s: Some(2.0),
            validation_s: 0.75,
            save_s: None,
        };
        let rows = [row(1, None, None), row(2, Some(0.75), Some(timed))];
        let dir = std::env::temp_dir().join(format!("fmsched-curve-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("curve.csv");
        write_csv(&csv, &["P1".into(), "P2".into()], &rows).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        let back = plot::CurvePoint::parse_csv(&text, "curve.csv").unwrap();
        assert_eq!(back, points(&rows));
        // The phases after the columns of before, empty where not known.
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "episode,seed,reward,satisfaction,produced_P1,produced_P2,updates,wall_s,\
             validation_satisfaction,env_s,update_s,demo_wait_s,demo_s,validation_s,save_s"
        );
        assert!(lines[1].ends_with(",1.500,,,,,,,"), "{}", lines[1]);
        assert!(
            lines[2].ends_with(",1.500,0.750000,0.250,1.125,0.500,2.000,0.750,"),
            "{}",
            lines[2]
        );
        let png = dir.join("curve.png");
        write_png(&png, &rows, "test").unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn rows_go_through_the_checkpoint_json_with_and_without_phases() {
        let mut r = Row {
            episode: 3,
            seed: u64::MAX,
            reward: -5.5,
            satisfaction: 0.5,
            produced: vec![1.0],
            updates: 12,
            wall_s: 9.25,
            validation: Some(0.5),
            phases: Some(Phases {
                env_s: 1.0,
                update_s: 2.0,
                demo_wait_s: 0.0,
                demo_s: None,
                validation_s: 0.5,
                save_s: Some(0.125),
            }),
        };
        assert_eq!(Row::from_json(&r.to_json()), Some(r.clone()));
        // A row of a checkpoint written before the phases were recorded:
        // eight entries, read without phases.
        let mut old = r.to_json();
        old.as_array_mut().unwrap().truncate(8);
        r.phases = None;
        assert_eq!(Row::from_json(&old), Some(r.clone()));
        assert_eq!(Row::from_json(&r.to_json()), Some(r));
        // Malformed phases are refused, not read as none.
        let mut bad = old;
        bad.as_array_mut().unwrap().push(json!(["x"]));
        assert_eq!(Row::from_json(&bad), None);
    }
}
