//! The crate's error type. Every message names the file, field or argument
//! and what is wrong with it.

use std::fmt;

/// One semantic problem in a line description.
#[derive(Debug, Clone, PartialEq)]
pub struct Issue {
    /// Field path, e.g. `machines[2].mtbf_min`.
    pub path: String,
    /// What is wrong, quoting the value.
    pub message: String,
}

impl fmt::Display for Issue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path, self.message)
    }
}

/// Errors of fmsched.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The YAML could not be parsed (syntax, unknown field, wrong type).
    #[error("{input}: {message}")]
    Yaml { input: String, message: String },
    /// The YAML parsed but describes an invalid line; all problems at once.
    #[error("{input}: invalid line ({} problem{}):\n{}", issues.len(), if issues.len() == 1 { "" } else { "s" }, issues.iter().map(|i| format!("  - {i}")).collect::<Vec<_>>().join("\n"))]
    Config { input: String, issues: Vec<Issue> },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// An argument is out of range or malformed.
    #[error("invalid argument {name}: {message}")]
    InvalidArgument { name: String, message: String },
    /// An action that the mask forbids.
    #[error("infeasible action {action} for robot {robot}: {reason}")]
    Infeasible {
        robot: usize,
        action: usize,
        reason: String,
    },
    /// A policy file is malformed or does not fit the line.
    #[error("policy {file}: {message}")]
    Policy { file: String, message: String },
    /// The upper-bound linear program failed.
    #[error("upper bound LP: {0}")]
    Bound(String),
    /// Training failed.
    #[error("training: {0}")]
    Train(String),
    /// The run was cancelled (Ctrl-C or a callback); what was saved is valid.
    #[error("cancelled")]
    Cancelled,
    /// An episode spent its event budget (`Sim::set_event_budget`) before
    /// the end of the shift: its events come too fast for its horizon.
    #[error(
        "episode seed {seed}: stopped at its event budget of {events} events, at t = {time_s:.1} s \
         of a {horizon_s:.0} s horizon: the line's events (orders, failures, operations) come \
         faster than an episode can simulate (docs/c-abi.md, \"Limits\")"
    )]
    EventBudget {
        seed: u64,
        events: u64,
        time_s: f64,
        horizon_s: f64,
    },
}

impl Error {
    pub(crate) fn arg(name: impl Into<String>, message: impl Into<String>) -> Self {
        Error::InvalidArgument {
            name: name.into(),
            message: message.into(),
        }
    }
    pub(crate) fn io(path: impl fmt::Display, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_string(),
            source,
        }
    }
}

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
