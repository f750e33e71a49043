//! # fmsched
//!
//! Schedules mobile robots in multiproduct flexible manufacturing lines.
//! A line is described in YAML ([`config`]), validated into a [`Line`],
//! simulated event by event ([`Sim`]), observed through the layouts of
//! [`env`], and driven by a [`policy::Policy`]: a dispatching rule or a
//! trained actor. With the default feature `train`, [`learn`] trains the
//! paper's modified MADDPG and its baselines; [`ffi`] is the stable C ABI.
//!
//! The layers depend on the ones before them only:
//! `config -> line -> sim -> env -> policy -> eval -> learn / ffi / CLI`.

pub mod bound;
pub mod config;
pub mod env;
pub mod error;
pub mod eval;
pub mod ffi;
#[cfg(feature = "train")]
pub mod learn;
pub mod line;
pub mod policy;
pub mod props;
pub mod sim;

pub use env::{Action, ObsLayout, PlantState};
pub use error::{Error, Result};
pub use line::Line;
pub use policy::rules::{Rule, RuleKind};
pub use policy::Policy;
pub use sim::{EpisodeMetrics, Sim, Step};

/// The crate's version, as recorded in policy files.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
