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
        message: yaml_message(&e, yaml),
    })
}

fn yaml_message(e: &serde_saphyr::Error, yaml: &str) -> String {
    let text = e.to_string();
    if let Some(fixed) = e
        .location()
        .and_then(|loc| tab_in_plain_scalar(&text, loc, yaml))
    {
        return fixed;
    }
    match e.location() {
        Some(loc) if loc.line() > 0 && !text.contains("line") => {
            format!("line {} column {}: {text}", loc.line(), loc.column())
        }
        _ => text,
    }
}

/// The scanner reports a tab that indents the continuation of a plain
/// scalar at the scalar's start, the line before the tab (e.g. `horizon_h:
/// 8` on line 2 and a tab opening line 3 gives "found a tab at line 2"):
/// name the tab's own line and column instead, the first tab in the
/// indentation of a line after the reported one.
fn tab_in_plain_scalar(text: &str, loc: serde_saphyr::Location, yaml: &str) -> Option<String> {
    if !text.contains("while scanning a plain scalar, found a tab") || loc.line() == 0 {
        return None;
    }
    let start = loc.line() as usize;
    let (line, column) = yaml.lines().enumerate().skip(start).find_map(|(i, l)| {
        let indent = l.len() - l.trim_start_matches([' ', '\t']).len();
        l[..indent]
            .chars()
            .position(|c| c == '\t')
            .map(|c| (i + 1, c + 1))
    })?;
    Some(format!(
        "found a tab at line {line}, column {column}: YAML indents with spaces, not tabs \
         (the value that begins at line {}, column {} continues on that line)",
        loc.line(),
        loc.column()
    ))
}

/// Read and parse a line file. The file is read only up to
/// [`MAX_YAML_BYTES`] (a larger one, or an endless one such as `/dev/zero`,
/// is refused without reading the rest); text that is not UTF-8 is invalid
/// input ([`Error::Yaml`], naming the file and the byte), not an I/O error.
pub fn load_line(path: impl AsRef<std::path::Path>) -> Result<Line> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let bytes = read_limited(path, MAX_YAML_BYTES as u64).map_err(|e| match e {
        Error::InvalidArgument { message, .. } => Error::Yaml {
            input: name.clone(),
            message,
        },
        e => e,
    })?;
    let text = String::from_utf8(bytes).map_err(|e| Error::Yaml {
        input: name.clone(),
        message: format!(
            "not UTF-8 text: invalid byte sequence at byte {}",
            e.utf8_error().valid_up_to()
        ),
    })?;
    parse_line(&text, &name)
}

/// The contents of `path`, at most `limit` bytes: the size of a regular
/// file is checked before anything is read, and at most `limit + 1` bytes
/// are ever read (a pipe, a device or a file that grows), so the memory an
/// input costs is bounded whatever it is. A larger input is
/// [`Error::InvalidArgument`] naming the file and the limit.
pub fn read_limited(path: &std::path::Path, limit: u64) -> Result<Vec<u8>> {
    use std::io::Read;
    let name = path.display().to_string();
    let too_large = |what: String| {
        Error::arg(
            name.clone(),
            format!("{what} exceeds the limit of {limit} bytes"),
        )
    };
    let file = std::fs::File::open(path).map_err(|e| Error::io(&name, e))?;
    let meta = file.metadata().map_err(|e| Error::io(&name, e))?;
    if meta.is_dir() {
        return Err(Error::io(
            &name,
            std::io::Error::new(std::io::ErrorKind::InvalidInput, "is a directory"),
        ));
    }
    if meta.is_file() && meta.len() > limit {
        return Err(too_large(format!("the file's {} bytes", meta.len())));
    }
    let cap = if meta.is_file() { meta.len() } else { 64 << 10 };
    let mut bytes = Vec::with_capacity(cap.min(limit) as usize + 1);
    file.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(&name, e))?;
    if bytes.len() as u64 > limit {
        return Err(too_large("the input".into()));
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn case_study() -> String {
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/lines/paper-case-study.yaml"
        ))
        .unwrap()
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("abi-config-{}-{name}", std::process::id()))
    }

    #[test]
    fn a_non_utf8_line_file_is_invalid_input_naming_the_byte() {
        let p = scratch("latin1.yaml");
        let mut bytes = case_study().into_bytes();
        bytes.splice(0..0, b"# caf\xe9\n".iter().copied());
        std::fs::write(&p, &bytes).unwrap();
        let e = load_line(&p).unwrap_err();
        std::fs::remove_file(&p).unwrap();
        assert!(matches!(e, Error::Yaml { .. }), "{e:?}");
        let msg = e.to_string();
        assert!(msg.contains("not UTF-8") && msg.contains("byte 5"), "{msg}");
        assert!(msg.contains("latin1.yaml"), "{msg}");
    }

    #[test]
    fn an_oversized_or_endless_file_is_refused_without_reading_it() {
        // A sparse 3 GB file: refused from its size, nothing read.
        let p = scratch("huge.yaml");
        let f = std::fs::File::create(&p).unwrap();
        f.set_len(3 << 30).unwrap();
        drop(f);
        let t = std::time::Instant::now();
        let e = load_line(&p).unwrap_err().to_string();
        std::fs::remove_file(&p).unwrap();
        assert!(e.contains("exceeds the limit of 4194304"), "{e}");
        assert!(t.elapsed() < std::time::Duration::from_secs(2));
        // A device that never ends: at most the limit plus one byte is read.
        if std::path::Path::new("/dev/zero").exists() {
            let e = load_line("/dev/zero").unwrap_err().to_string();
            assert!(e.contains("exceeds the limit"), "{e}");
            let e = read_limited(std::path::Path::new("/dev/zero"), 10).unwrap_err();
            assert!(matches!(e, Error::InvalidArgument { .. }), "{e:?}");
        }
        assert_eq!(
            read_limited(
                std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml")),
                1 << 20
            )
            .unwrap(),
            std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml")).unwrap()
        );
    }

    #[test]
    fn times_beyond_what_the_model_represents_are_refused() {
        let y = case_study().replacen("load_s: 15", "load_s: 1e308", 1);
        let e = parse_line(&y, "<t>").unwrap_err().to_string();
        assert!(
            e.contains("load_s") && e.contains("at most 1e9 seconds"),
            "{e}"
        );
        let y = case_study().replacen("travel_s: 5", "travel_s: 1e300", 1);
        let e = parse_line(&y, "<t>").unwrap_err().to_string();
        assert!(e.contains("travel_s"), "{e}");
    }

    #[test]
    fn a_line_whose_episode_needs_too_many_events_is_refused() {
        let line = parse_line(&case_study(), "<ok>").unwrap();
        let n = validate::episode_events(&line);
        assert!(n > 1_000.0 && n < 1e6, "{n}");
        let y = case_study().replacen("rate_per_h: 32", "rate_per_h: 1e12", 1);
        let e = parse_line(&y, "<storm>").unwrap_err().to_string();
        assert!(e.contains("events") && e.contains("rate_per_h"), "{e}");
        let y = case_study().replacen("horizon_h: 8", "horizon_h: 90000", 1);
        let e = parse_line(&y, "<long>").unwrap_err().to_string();
        assert!(e.contains("horizon_h") && e.contains("events"), "{e}");
        // Failures and repairs every few milliseconds.
        let y = case_study()
            .replace(
                "mtbf_min: 16, mttr_min: 5",
                "mtbf_min: 1e-4, mttr_min: 1e-4",
            )
            .replacen("horizon_h: 8", "horizon_h: 1000", 1);
        let e = parse_line(&y, "<flicker>").unwrap_err().to_string();
        assert!(
            e.contains("mtbf_min/mttr_min") && e.contains("events"),
            "{e}"
        );
        // Millisecond operations over half a year.
        let y = case_study()
            .replacen(
                "processing_s: 60, load_s: 15, unload_s: 10",
                "processing_s: 0.001, load_s: 0.001, unload_s: 0.001",
                1,
            )
            .replacen("horizon_h: 8", "horizon_h: 4000", 1);
        let line = parse_file(&y, "<fast>").map(validate::validate);
        assert!(matches!(line, Ok(Err(_))), "accepted");
        // Just below the limit is accepted: the bound is the estimate, not a
        // guess about the line.
        let y = case_study().replacen("horizon_h: 8", "horizon_h: 1000", 1);
        let n = validate::episode_events(&parse_line(&y, "<ok>").unwrap());
        assert!(n < validate::MAX_EPISODE_EVENTS, "{n}");
    }

    #[test]
    fn too_many_product_types_are_refused() {
        let mut y = String::from(
            "name: many\nhorizon_h: 1\ntravel_s: 5\nrobots: {count: 1}\nmachines:\n  - {name: A, \
             processing_s: 60, load_s: 5, unload_s: 5}\n  - {name: B, processing_s: 60, load_s: 5, \
             unload_s: 5}\nbuffers:\n  - {capacity: 4}\nproducts:\n",
        );
        for k in 0..=validate::MAX_PRODUCTS {
            y += &format!("  - {{name: P{k}, route: [A, B]}}\n");
        }
        y += &format!(
            "demand: {{process: poisson, rate_per_h: 10, mix: [{}]}}\n",
            vec!["1"; validate::MAX_PRODUCTS + 1].join(", ")
        );
        let e = parse_line(&y, "<many>").unwrap_err().to_string();
        assert!(e.contains("at most 256 product types"), "{e}");
    }
}
