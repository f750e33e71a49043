//! The line YAML as written by a process engineer: plain serde structs, no
//! semantics. Unknown fields are rejected here; everything else is checked in
//! [`super::validate`], which reports every problem at once.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The whole line file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LineFile {
    pub name: String,
    /// Length of one episode (a shift), hours.
    pub horizon_h: f64,
    /// Travel time between adjacent machines, seconds.
    pub travel_s: f64,
    pub robots: RobotsSpec,
    pub machines: Vec<MachineSpec>,
    #[serde(default)]
    pub buffers: Vec<BufferSpec>,
    pub products: Vec<ProductSpec>,
    pub demand: DemandSpec,
    #[serde(default)]
    pub reward: Option<RewardSpec>,
    /// Name of the slowest critical machine `S_sc`; derived when absent.
    #[serde(default)]
    pub bottleneck: Option<String>,
    /// Training hyper-parameters; read by the `train` feature only, kept as
    /// an opaque map here so a line file is valid with or without it.
    #[serde(default)]
    pub training: Option<BTreeMap<String, serde_json::Value>>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RobotsSpec {
    pub count: u32,
    #[serde(default)]
    pub start: Option<Vec<String>>,
}

/// A processing time: one value for every type, or one per product name.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(untagged)]
pub enum ProcessingSpec {
    All(f64),
    PerType(BTreeMap<String, f64>),
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MachineSpec {
    pub name: String,
    pub processing_s: ProcessingSpec,
    pub load_s: f64,
    pub unload_s: f64,
    #[serde(default)]
    pub mtbf_min: Option<f64>,
    #[serde(default)]
    pub mttr_min: Option<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BufferSpec {
    pub capacity: u32,
    #[serde(default)]
    pub initial: BTreeMap<String, u32>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ProductSpec {
    pub name: String,
    pub route: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DemandProcess {
    Poisson,
    Deterministic,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DemandSpec {
    pub process: DemandProcess,
    pub rate_per_h: f64,
    pub mix: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RewardSpec {
    #[serde(default = "one")]
    pub ppl: f64,
    #[serde(default)]
    pub delay: Option<Vec<f64>>,
    #[serde(default)]
    pub surfeit: Option<Vec<f64>>,
}

fn one() -> f64 {
    1.0
}
