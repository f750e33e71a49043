//! What one run of a study writes (`runs/ID.json`): its training curve and
//! its evaluation episodes, nothing that depends on the machine or the
//! clock, so that the same run gives the same bytes anywhere.

use fmsched::eval::plot::CurvePoint;
use fmsched::{EpisodeMetrics, Line};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunResult {
    pub id: String,
    /// `train` or `baseline`.
    pub kind: String,
    /// The key of the line it was trained (or evaluated) on.
    pub line: String,
    /// The algorithm or the baseline's name.
    pub policy: String,
    #[serde(default)]
    pub seed: Option<u64>,
    #[serde(default)]
    pub init: Option<String>,
    #[serde(default)]
    pub curve: Vec<CurveRow>,
    /// The episode after which the kept policy was validated best.
    #[serde(default)]
    pub selected: Option<usize>,
    pub evals: Vec<Eval>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CurveRow {
    pub episode: usize,
    pub reward: f64,
    pub satisfaction: f64,
    #[serde(default)]
    pub validation: Option<f64>,
}

/// A policy's evaluation episodes on one line.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Eval {
    pub line: String,
    pub fingerprint: String,
    pub policy: String,
    pub episodes: Vec<Episode>,
}

/// What is kept of an episode's metrics.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Episode {
    pub seed: u64,
    pub produced: Vec<f64>,
    pub demand: Vec<f64>,
    pub satisfied: Vec<f64>,
    pub satisfaction: f64,
    pub ppl: f64,
    pub reward: f64,
    /// None where the bound's LP failed.
    pub bound: Option<f64>,
    pub attainment: Option<f64>,
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

impl Episode {
    /// Back to the library's metrics (machine and robot times are not kept).
    pub fn metrics(&self) -> EpisodeMetrics {
        EpisodeMetrics {
            seed: self.seed,
            elapsed_s: f64::NAN,
            produced: self.produced.clone(),
            demand: self.demand.clone(),
            satisfied: self.satisfied.clone(),
            satisfaction: self.satisfaction,
            ppl: self.ppl,
            reward: self.reward,
            machines: Vec::new(),
            robots: Vec::new(),
            decisions: 0,
            events: 0,
            downtime_s: Vec::new(),
            bound: self.bound.unwrap_or(f64::NAN),
            attainment: self.attainment.unwrap_or(f64::NAN),
        }
    }
}

impl Eval {
    pub fn new(key: &str, policy: &str, line: &Line, metrics: &[EpisodeMetrics]) -> Eval {
        Eval {
            line: key.to_string(),
            fingerprint: format!("{:016x}", line.fingerprint()),
            policy: policy.to_string(),
            episodes: metrics
                .iter()
                .map(|m| Episode {
                    seed: m.seed,
                    produced: m.produced.clone(),
                    demand: m.demand.clone(),
                    satisfied: m.satisfied.clone(),
                    satisfaction: m.satisfaction,
                    ppl: m.ppl,
                    reward: m.reward,
                    bound: finite(m.bound),
                    attainment: finite(m.attainment),
                })
                .collect(),
        }
    }
}

impl RunResult {
    pub fn baseline(id: &str, line: &str, policy: &str, eval: Eval) -> RunResult {
        RunResult {
            id: id.into(),
            kind: "baseline".into(),
            line: line.into(),
            policy: policy.into(),
            seed: None,
            init: None,
            curve: Vec::new(),
            selected: None,
            evals: vec![eval],
        }
    }

    #[allow(clippy::too_many_arguments)]
    pub fn train(
        id: &str,
        line: &str,
        algo: &str,
        seed: u64,
        init: &str,
        curve: &[CurvePoint],
        selected: Option<usize>,
        evals: Vec<Eval>,
    ) -> RunResult {
        RunResult {
            id: id.into(),
            kind: "train".into(),
            line: line.into(),
            policy: algo.into(),
            seed: Some(seed),
            init: Some(init.into()),
            curve: curve
                .iter()
                .map(|p| CurveRow {
                    episode: p.episode,
                    reward: p.reward,
                    satisfaction: p.satisfaction,
                    validation: p.validation,
                })
                .collect(),
            selected,
            evals,
        }
    }
}
