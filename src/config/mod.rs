//! Line YAML: the schema, the parser (serde-saphyr, with input budgets) and
//! the semantic checks that turn a file into a validated [`Line`].
//!
//! ```
//! let yaml = std::fs::read_to_string("examples/lines/paper-case-study.yaml").unwrap();
//! let line = fmsched::config::parse_line(&yaml, "paper-case-study.yaml").unwrap();
//! assert_eq!(line.n_machines(), 4);
//! assert_eq!(line.n_actions(), 4 * (3 + 1) + 1);
//! ```

pub mod random;
pub mod schema;
mod validate;

use crate::error::{Error, Result};
use crate::line::Line;
use schema::LineFile;

/// Largest line YAML accepted, bytes. A line of hundreds of machines is a few
/// tens of KiB; this keeps a hostile input from costing the host memory.
pub const MAX_YAML_BYTES: usize = 4 << 20;

/// Parse a line from YAML text. `source` names the input in error messages
/// (a file path, or e.g. `"<yaml>"`).
pub fn parse_line(yaml: &str, source: &str) -> Result<Line> {
    let file = parse_file(yaml, source)?;
    validate::validate(file).map_err(|issues| Error::Config {
        input: source.to_string(),
        issues,
    })
}

/// Parse YAML into the raw schema without semantic checks.
pub fn parse_file(yaml: &str, source: &str) -> Result<LineFile> {
    if yaml.len() > MAX_YAML_BYTES {
        return Err(Error::Yaml {
            input: source.to_string(),
            message: format!(
                "input of {} bytes exceeds the limit of {MAX_YAML_BYTES}",
                yaml.len()
            ),
        });
    }
    let mut budget = serde_saphyr::Budget::default();
    budget.max_events = 200_000;
    budget.max_aliases = 1_000;
    budget.max_anchors = 1_000;
    budget.max_depth = 32;
    let options = serde_saphyr::options! {
        budget: Some(budget),
        duplicate_keys: serde_saphyr::DuplicateKeyPolicy::Error,
        with_snippet: false,
    };
    serde_saphyr::from_str_with_options::<LineFile>(yaml, options).map_err(|e| Error::Yaml {
        input: source.to_string(),
        message: yaml_message(&e),
    })
}

fn yaml_message(e: &serde_saphyr::Error) -> String {
    let text = e.to_string();
    match e.location() {
        Some(loc) if loc.line() > 0 && !text.contains("line") => {
            format!("line {} column {}: {text}", loc.line(), loc.column())
        }
        _ => text,
    }
}

/// Read and parse a line file.
pub fn load_line(path: impl AsRef<std::path::Path>) -> Result<Line> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path.display(), e))?;
    parse_line(&text, &path.display().to_string())
}
