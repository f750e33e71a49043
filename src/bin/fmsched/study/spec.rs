//! The study spec (YAML): what to train and evaluate, checked field by
//! field, and the list of runs it makes (docs/study.md).

use fmsched::config::{self, random};
use fmsched::learn::{Algo, HyperParams};
use fmsched::{Error, Line, ObsLayout, RuleKind};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Largest spec file read, bytes.
const MAX_SPEC_BYTES: u64 = 1 << 20;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    pub name: String,
    #[serde(default)]
    pub description: Option<String>,
    /// Line files, relative to the spec file's directory.
    #[serde(default)]
    pub lines: Vec<String>,
    /// Random lines of `fmsched gen-lines`: line i is `random_line(seed, i)`.
    #[serde(default)]
    pub generate: Option<Generate>,
    /// Demand variants; none = the lines' own demand.
    #[serde(default)]
    pub demand: Vec<DemandVariant>,
    #[serde(default)]
    pub training: Option<Training>,
    pub evaluation: Evaluation,
    #[serde(default)]
    pub stable: Stable,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Generate {
    pub seed: u64,
    pub count: u64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemandVariant {
    pub name: String,
    /// Weights per product type (replaces the line's mix).
    #[serde(default)]
    pub mix: Option<Vec<f64>>,
    /// Demand rate, units per hour (replaces the line's).
    #[serde(default)]
    pub rate_per_h: Option<f64>,
    /// Evaluate the policies trained under that variant instead of training
    /// under this one.
    #[serde(default)]
    pub policies_from: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Training {
    pub algorithms: Vec<String>,
    pub seeds: Vec<u64>,
    pub episodes: u64,
    #[serde(default = "team")]
    pub obs: String,
    /// Starts: `none` (from scratch) or a policy file / training directory
    /// (`--init`), relative to the spec file's directory.
    #[serde(default = "scratch")]
    pub init: Vec<String>,
    /// Hyper-parameters, as in a line file's `training:` section.
    #[serde(default)]
    pub options: BTreeMap<String, serde_json::Value>,
}

fn team() -> String {
    "team".into()
}
fn scratch() -> Vec<String> {
    vec!["none".into()]
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Evaluation {
    pub episodes: u64,
    pub seed: u64,
    /// Rules (`rules` = all of them), `rollout` or `rollout:RULE`.
    #[serde(default)]
    pub baselines: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stable {
    #[serde(default = "ten")]
    pub window: usize,
    #[serde(default = "five_percent")]
    pub tolerance: f64,
    /// Absolute, on the validation satisfaction.
    #[serde(default = "half_a_point")]
    pub validation_tolerance: f64,
}

fn half_a_point() -> f64 {
    0.005
}

fn ten() -> usize {
    10
}
fn five_percent() -> f64 {
    0.05
}

impl Default for Stable {
    fn default() -> Self {
        Stable {
            window: ten(),
            tolerance: five_percent(),
            validation_tolerance: half_a_point(),
        }
    }
}

/// A line of the study under one demand variant, with the YAML it was made
/// from (written into the study's `lines/`).
#[derive(Debug, Clone)]
pub struct StudyLine {
    /// `NAME` or `NAME.VARIANT` (file name in `lines/` and in run ids).
    pub key: String,
    pub base: String,
    pub variant: String,
    pub yaml: String,
    pub line: Line,
}

/// One unit of work.
#[derive(Debug, Clone)]
pub enum Run {
    /// Train one policy, then evaluate it on its line and on every variant
    /// that borrows its policies (`eval_on`, keys into the lines).
    Train {
        id: String,
        line: usize,
        algo: Algo,
        seed: u64,
        init_label: String,
        init: Option<PathBuf>,
        eval_on: Vec<usize>,
    },
    /// Evaluate one baseline on one line.
    Baseline {
        id: String,
        line: usize,
        policy: String,
    },
}

impl Run {
    pub fn id(&self) -> &str {
        match self {
            Run::Train { id, .. } | Run::Baseline { id, .. } => id,
        }
    }
}

/// A checked spec and everything it implies.
pub struct Plan {
    pub spec: Spec,
    /// The spec file's bytes (copied to the output as `spec.yaml`).
    pub bytes: Vec<u8>,
    pub lines: Vec<StudyLine>,
    pub runs: Vec<Run>,
    pub hyper: HyperOverrides,
    pub obs: ObsLayout,
}

/// The spec's hyper-parameters, applied over each line's own.
pub struct HyperOverrides(pub BTreeMap<String, serde_json::Value>);

impl HyperOverrides {
    pub fn apply(&self, line: &Line) -> fmsched::Result<HyperParams> {
        let mut h = HyperParams::from_line(line)?;
        for (k, v) in &self.0 {
            h.set(&format!("training.options.{k}"), k, v)?;
        }
        h.validate("training.options")?;
        Ok(h)
    }
}

/// An error naming the spec file and the field.
pub fn field_err(file: &Path, field: &str, message: impl Into<String>) -> Error {
    Error::InvalidArgument {
        name: format!("{}: {field}", file.display()),
        message: message.into(),
    }
}

/// A name usable in file names and run ids.
fn slug(s: &str) -> String {
    let mut out: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if out.is_empty() || out.starts_with('.') {
        out.insert(0, '_');
    }
    out
}

/// Parse the spec's YAML (no checks beyond the schema).
pub fn parse(text: &str, file: &Path) -> fmsched::Result<Spec> {
    let options = serde_saphyr::options! {
        duplicate_keys: serde_saphyr::DuplicateKeyPolicy::Error,
        with_snippet: false,
    };
    serde_saphyr::from_str_with_options::<Spec>(text, options).map_err(|e| Error::Yaml {
        input: file.display().to_string(),
        message: e.to_string(),
    })
}

/// Read, parse and check a spec, load its lines, and list its runs.
pub fn load(file: &Path) -> fmsched::Result<Plan> {
    let bytes = config::read_limited(file, MAX_SPEC_BYTES).map_err(|e| match e {
        Error::Io { path, source } => Error::InvalidArgument {
            name: "SPEC".into(),
            message: format!("cannot read the study spec {path}: {source}"),
        },
        e => e,
    })?;
    let text = std::str::from_utf8(&bytes).map_err(|e| Error::Yaml {
        input: file.display().to_string(),
        message: format!("not UTF-8 text: invalid byte at {}", e.valid_up_to()),
    })?;
    let spec = parse(text, file)?;
    let base = file.parent().map(Path::to_path_buf).unwrap_or_default();
    plan(spec, bytes.clone(), file, &base)
}

/// A path of the spec, relative to its directory unless absolute.
fn rel(base: &Path, p: &str) -> PathBuf {
    let p = Path::new(p);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

fn plan(spec: Spec, bytes: Vec<u8>, file: &Path, base: &Path) -> fmsched::Result<Plan> {
    let err = |field: &str, m: String| field_err(file, field, m);
    if spec.name.trim().is_empty() {
        return Err(err("name", "must not be empty".into()));
    }
    // The lines, by name.
    let mut raw: Vec<(String, String)> = Vec::new(); // (name, yaml)
    match (&spec.generate, spec.lines.is_empty()) {
        (Some(_), false) => {
            return Err(err(
                "lines",
                "give either `lines` (files) or `generate` (random lines), not both".into(),
            ))
        }
        (None, true) => {
            return Err(err(
                "lines",
                "no lines: give `lines` (files) or `generate: {seed, count}`".into(),
            ))
        }
        (Some(g), true) => {
            if g.count == 0 || g.count > 100_000 {
                return Err(err(
                    "generate.count",
                    format!("{} is not in 1..=100000", g.count),
                ));
            }
            let width = (g.count - 1).to_string().len().max(3);
            for i in 0..g.count {
                let yaml = random::to_yaml(&random::random_line(g.seed, i))?;
                raw.push((format!("line-{i:0width$}"), yaml));
            }
        }
        (None, false) => {
            for (i, p) in spec.lines.iter().enumerate() {
                let path = rel(base, p);
                let bytes = config::read_limited(&path, config::MAX_YAML_BYTES as u64)
                    .map_err(|e| err(&format!("lines[{i}]"), format!("{p}: {e}")))?;
                let yaml = String::from_utf8(bytes)
                    .map_err(|_| err(&format!("lines[{i}]"), format!("{p} is not UTF-8 text")))?;
                let name = slug(
                    &Path::new(p)
                        .file_stem()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or_default(),
                );
                if let Some(j) = raw.iter().position(|(n, _)| *n == name) {
                    return Err(err(
                        &format!("lines[{i}]"),
                        format!("{p}: a line file named {name} is already lines[{j}]"),
                    ));
                }
                raw.push((name, yaml));
            }
        }
    }
    // Demand variants.
    let mut variants: Vec<DemandVariant> = spec.demand.clone();
    if variants.is_empty() {
        variants.push(DemandVariant {
            name: "line".into(),
            mix: None,
            rate_per_h: None,
            policies_from: None,
        });
    }
    let single = spec.demand.is_empty();
    for (i, v) in variants.iter().enumerate() {
        let f = format!("demand[{i}]");
        if v.name.is_empty() || slug(&v.name) != v.name {
            return Err(err(
                &format!("{f}.name"),
                format!("{:?}: use letters, digits, '-', '_' or '.'", v.name),
            ));
        }
        if variants[..i].iter().any(|w| w.name == v.name) {
            return Err(err(
                &format!("{f}.name"),
                format!("{} is given twice", v.name),
            ));
        }
        if let Some(r) = v.rate_per_h {
            if !(r.is_finite() && r > 0.0) {
                return Err(err(&format!("{f}.rate_per_h"), format!("{r} is not > 0")));
            }
        }
        if let Some(from) = &v.policies_from {
            match variants.iter().find(|w| w.name == *from) {
                None => {
                    return Err(err(
                        &format!("{f}.policies_from"),
                        format!("no demand variant is named {from}"),
                    ))
                }
                Some(w) if w.policies_from.is_some() || w.name == v.name => {
                    return Err(err(
                        &format!("{f}.policies_from"),
                        format!("{from} does not train its own policies"),
                    ))
                }
                _ => {}
            }
        }
    }
    let mut lines = Vec::new();
    for (name, yaml) in &raw {
        for (i, v) in variants.iter().enumerate() {
            let f = format!("demand[{i}]");
            let mut lf = config::parse_file(yaml, name)?;
            if let Some(mix) = &v.mix {
                if mix.len() != lf.products.len() {
                    return Err(err(
                        &format!("{f}.mix"),
                        format!(
                            "{} weights, but line {name} has {} product types",
                            mix.len(),
                            lf.products.len()
                        ),
                    ));
                }
                lf.demand.mix = mix.clone();
            }
            if let Some(r) = v.rate_per_h {
                lf.demand.rate_per_h = r;
            }
            let yaml = if v.mix.is_none() && v.rate_per_h.is_none() {
                yaml.clone()
            } else {
                format!(
                    "# {name} with the demand of variant {} of study {}\n{}",
                    v.name,
                    spec.name,
                    random::to_yaml(&lf)?
                )
            };
            let line = config::parse_line(&yaml, name).map_err(|e| err(&f, e.to_string()))?;
            let key = if single {
                name.clone()
            } else {
                format!("{name}.{}", v.name)
            };
            lines.push(StudyLine {
                key,
                base: name.clone(),
                variant: v.name.clone(),
                yaml,
                line,
            });
        }
    }
    // Evaluation.
    let ev = &spec.evaluation;
    if ev.episodes == 0 || ev.episodes > 1_000_000 {
        return Err(err(
            "evaluation.episodes",
            format!("{} is not in 1..=1000000", ev.episodes),
        ));
    }
    let mut baselines: Vec<String> = Vec::new();
    for (i, b) in ev.baselines.iter().enumerate() {
        let names: Vec<String> = if b == "rules" {
            RuleKind::ALL.iter().map(|k| k.name().to_string()).collect()
        } else if RuleKind::from_name(b).is_some()
            || b == "rollout"
            || b.strip_prefix("rollout:")
                .is_some_and(|r| RuleKind::from_name(r).is_some())
        {
            vec![b.clone()]
        } else {
            return Err(err(
                &format!("evaluation.baselines[{i}]"),
                format!(
                    "{b:?} is not `rules`, a rule ({}), `rollout` or `rollout:RULE`",
                    RuleKind::ALL.map(|k| k.name()).join(", ")
                ),
            ));
        };
        for n in names {
            if !baselines.contains(&n) {
                baselines.push(n);
            }
        }
    }
    // Stability.
    if spec.stable.window == 0 {
        return Err(err("stable.window", "must be at least 1".into()));
    }
    if !(spec.stable.tolerance.is_finite() && spec.stable.tolerance > 0.0) {
        return Err(err(
            "stable.tolerance",
            format!("{} is not a fraction > 0", spec.stable.tolerance),
        ));
    }
    if !(spec.stable.validation_tolerance.is_finite() && spec.stable.validation_tolerance >= 0.0) {
        return Err(err(
            "stable.validation_tolerance",
            format!("{} is not a number >= 0", spec.stable.validation_tolerance),
        ));
    }
    // Training.
    let mut runs = Vec::new();
    let mut obs = ObsLayout::from_name("team").expect("team is a layout");
    let hyper = HyperOverrides(
        spec.training
            .as_ref()
            .map(|t| t.options.clone())
            .unwrap_or_default(),
    );
    if let Some(t) = &spec.training {
        if t.algorithms.is_empty() {
            return Err(err("training.algorithms", "is empty".into()));
        }
        let mut algos = Vec::new();
        for (i, a) in t.algorithms.iter().enumerate() {
            let algo = Algo::from_name(a).ok_or_else(|| {
                err(
                    &format!("training.algorithms[{i}]"),
                    format!("unknown algorithm {a:?}; known: modified-maddpg, maddpg, ddpg, dqn"),
                )
            })?;
            if algos.contains(&algo) {
                return Err(err(
                    &format!("training.algorithms[{i}]"),
                    format!("{a} is given twice"),
                ));
            }
            algos.push(algo);
        }
        if t.seeds.is_empty() {
            return Err(err("training.seeds", "is empty".into()));
        }
        for (i, s) in t.seeds.iter().enumerate() {
            if t.seeds[..i].contains(s) {
                return Err(err(
                    &format!("training.seeds[{i}]"),
                    format!("{s} is given twice"),
                ));
            }
        }
        if t.episodes == 0 || t.episodes > 10_000_000 {
            return Err(err(
                "training.episodes",
                format!("{} is not in 1..=10000000", t.episodes),
            ));
        }
        obs = ObsLayout::from_name(&t.obs).ok_or_else(|| {
            err(
                "training.obs",
                format!("unknown layout {:?}; known: paper, extended, team", t.obs),
            )
        })?;
        let mut inits: Vec<(String, Option<PathBuf>)> = Vec::new();
        for (i, p) in t.init.iter().enumerate() {
            let (label, path) = if p == "none" {
                ("scratch".to_string(), None)
            } else {
                let path = rel(base, p);
                let file = if path.is_dir() {
                    path.join("policy.safetensors")
                } else {
                    path.clone()
                };
                if !file.is_file() {
                    return Err(err(
                        &format!("training.init[{i}]"),
                        format!("{p}: no policy file at {}", file.display()),
                    ));
                }
                let stem = file
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                (format!("init-{}", slug(&stem)), Some(path))
            };
            if inits.iter().any(|(l, _)| *l == label) {
                return Err(err(
                    &format!("training.init[{i}]"),
                    format!("{p}: a start named {label} is already given"),
                ));
            }
            inits.push((label, path));
        }
        if inits.is_empty() {
            return Err(err("training.init", "is empty (use [none])".into()));
        }
        // The options must make valid hyper-parameters on every line.
        for l in &lines {
            hyper.apply(&l.line).map_err(|e| match e {
                Error::InvalidArgument { name, message } => err(&name, message),
                e => err("training.options", e.to_string()),
            })?;
        }
        for (li, l) in lines.iter().enumerate() {
            let v = variants
                .iter()
                .find(|v| v.name == l.variant)
                .expect("variant");
            if v.policies_from.is_some() {
                continue;
            }
            let eval_on: Vec<usize> = std::iter::once(li)
                .chain(lines.iter().enumerate().filter_map(|(j, m)| {
                    let w = variants.iter().find(|w| w.name == m.variant)?;
                    (m.base == l.base && w.policies_from.as_deref() == Some(&l.variant))
                        .then_some(j)
                }))
                .collect();
            for (init_label, init) in &inits {
                for &algo in &algos {
                    for &seed in &t.seeds {
                        runs.push(Run::Train {
                            id: format!("{}.{}.{init_label}.s{seed}", l.key, algo.name()),
                            line: li,
                            algo,
                            seed,
                            init_label: init_label.clone(),
                            init: init.clone(),
                            eval_on: eval_on.clone(),
                        });
                    }
                }
            }
        }
    } else if variants.iter().any(|v| v.policies_from.is_some()) {
        return Err(err(
            "demand",
            "policies_from needs a `training` section".into(),
        ));
    }
    for (li, l) in lines.iter().enumerate() {
        for b in &baselines {
            runs.push(Run::Baseline {
                id: format!("{}.{}", l.key, slug(b)),
                line: li,
                policy: b.clone(),
            });
        }
    }
    if runs.is_empty() {
        return Err(err(
            "evaluation.baselines",
            "nothing to run: no `training` and no baselines".into(),
        ));
    }
    Ok(Plan {
        spec,
        bytes,
        lines,
        runs,
        hyper,
        obs,
    })
}

/// Which shard this process runs: `I/N` (0-based), or `auto` from the
/// environment of a Slurm job array or a Kubernetes Indexed Job.
pub fn parse_shard(
    arg: &str,
    env: &dyn Fn(&str) -> Option<String>,
) -> fmsched::Result<(usize, usize)> {
    let bad = |m: String| Error::InvalidArgument {
        name: "--shard".into(),
        message: m,
    };
    let num = |what: &str, v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|_| bad(format!("{what} = {v:?} is not a whole number")))
    };
    let (i, n) =
        if arg == "auto" {
            if let Some(id) = env("SLURM_ARRAY_TASK_ID") {
                let id = num("SLURM_ARRAY_TASK_ID", &id)?;
                let count = env("SLURM_ARRAY_TASK_COUNT").ok_or_else(|| {
                    bad("SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not".into())
                })?;
                let count = num("SLURM_ARRAY_TASK_COUNT", &count)?;
                let min = match env("SLURM_ARRAY_TASK_MIN") {
                    Some(m) => num("SLURM_ARRAY_TASK_MIN", &m)?,
                    None => 0,
                };
                if let Some(max) = env("SLURM_ARRAY_TASK_MAX") {
                    let max = num("SLURM_ARRAY_TASK_MAX", &max)?;
                    if max + 1 < min || max + 1 - min != count {
                        return Err(bad(format!(
                            "the job array {min}-{max} has {count} tasks: give it consecutive \
                         indices (--array=0-{}), without a step",
                            count.saturating_sub(1)
                        )));
                    }
                }
                (
                    id.checked_sub(min)
                        .ok_or_else(|| bad(format!("task {id} < min {min}")))?,
                    count,
                )
            } else if let Some(idx) = env("JOB_COMPLETION_INDEX") {
                let idx = num("JOB_COMPLETION_INDEX", &idx)?;
                let count = env("FMSCHED_SHARDS").ok_or_else(|| {
                bad("JOB_COMPLETION_INDEX is set but FMSCHED_SHARDS (the Job's completions) is not"
                    .into())
            })?;
                (idx, num("FMSCHED_SHARDS", &count)?)
            } else {
                return Err(bad(
                "auto: neither SLURM_ARRAY_TASK_ID (a Slurm job array) nor JOB_COMPLETION_INDEX \
                 (a Kubernetes Indexed Job) is set"
                    .into(),
            ));
            }
        } else {
            let (i, n) = arg
                .split_once('/')
                .ok_or_else(|| bad(format!("{arg:?}: expected I/N (e.g. 0/4) or auto")))?;
            (num("I", i)?, num("N", n)?)
        };
    if n == 0 || i >= n {
        return Err(bad(format!("shard {i} of {n}: need N >= 1 and 0 <= I < N")));
    }
    Ok((i, n))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env_of(vars: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let v: Vec<(String, String)> = vars
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect();
        move |k| v.iter().find(|(a, _)| a == k).map(|(_, b)| b.clone())
    }

    #[test]
    fn shards_from_arguments_and_environments() {
        let none = env_of(&[]);
        assert_eq!(parse_shard("2/5", &none).unwrap(), (2, 5));
        assert!(parse_shard("5/5", &none).is_err());
        assert!(parse_shard("0/0", &none).is_err());
        assert!(parse_shard("x", &none).is_err());
        assert!(parse_shard("auto", &none).is_err());
        let slurm = env_of(&[
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "3"),
        ]);
        assert_eq!(parse_shard("auto", &slurm).unwrap(), (2, 3));
        let stepped = env_of(&[
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "2"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "2"),
        ]);
        assert!(parse_shard("auto", &stepped).is_err());
        let k8s = env_of(&[("JOB_COMPLETION_INDEX", "1"), ("FMSCHED_SHARDS", "4")]);
        assert_eq!(parse_shard("auto", &k8s).unwrap(), (1, 4));
        let k8s_no_count = env_of(&[("JOB_COMPLETION_INDEX", "1")]);
        assert!(parse_shard("auto", &k8s_no_count).is_err());
    }

    fn plan_of(yaml: &str) -> fmsched::Result<Plan> {
        let file = Path::new("study.yaml");
        let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/studies");
        plan(parse(yaml, file)?, yaml.as_bytes().to_vec(), file, &base)
    }

    fn message(r: fmsched::Result<Plan>) -> String {
        match r {
            Ok(_) => panic!("accepted"),
            Err(e) => e.to_string(),
        }
    }

    const BASE: &str = "name: t\nlines: [../lines/paper-case-study.yaml]\n";

    #[test]
    fn errors_name_the_field() {
        let m = message(plan_of(&format!(
            "{BASE}evaluation: {{episodes: 2, seed: 0, baselines: [nope]}}\n"
        )));
        assert!(m.contains("evaluation.baselines[0]"), "{m}");
        let m = message(plan_of(&format!(
            "{BASE}training: {{algorithms: [maddpg, ppo], seeds: [0], episodes: 1}}\n\
             evaluation: {{episodes: 2, seed: 0}}\n"
        )));
        assert!(m.contains("training.algorithms[1]"), "{m}");
        let m = message(plan_of(&format!(
            "{BASE}demand: [{{name: a, mix: [1, 2]}}]\nevaluation: {{episodes: 2, seed: 0, baselines: [rules]}}\n"
        )));
        assert!(m.contains("demand[0].mix"), "{m}");
        let m = message(plan_of(&format!(
            "{BASE}training: {{algorithms: [dqn], seeds: [0], episodes: 1, options: {{tau: -1}}}}\n\
             evaluation: {{episodes: 2, seed: 0}}\n"
        )));
        assert!(m.contains("training.options.tau"), "{m}");
        let m = message(plan_of(&format!(
            "{BASE}evaluation: {{episodes: 2, seed: 0, baseline: [rules]}}\n"
        )));
        assert!(m.contains("baseline"), "{m}");
        let m = message(plan_of(
            "name: t\nevaluation: {episodes: 2, seed: 0, baselines: [rules]}\n",
        ));
        assert!(m.contains("lines"), "{m}");
    }

    #[test]
    fn runs_cover_every_combination_once() {
        let p = plan_of(&format!(
            "{BASE}demand: [{{name: eq, mix: [1, 1, 1]}}, {{name: t2, mix: [1, 2, 1], policies_from: eq}}]\n\
             training: {{algorithms: [maddpg, dqn], seeds: [0, 1], episodes: 1}}\n\
             evaluation: {{episodes: 2, seed: 0, baselines: [fcfs-backlog, nearest]}}\n"
        ))
        .unwrap();
        assert_eq!(p.lines.len(), 2);
        // 2 algorithms x 2 seeds trained under `eq`; 2 baselines x 2 variants.
        assert_eq!(p.runs.len(), 4 + 4);
        let mut ids: Vec<&str> = p.runs.iter().map(|r| r.id()).collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), 8);
        match &p.runs[0] {
            Run::Train { eval_on, .. } => assert_eq!(eval_on, &vec![0, 1]),
            _ => panic!("training runs come first"),
        }
        assert_eq!(p.lines[1].line.demand.mix, vec![0.25, 0.5, 0.25]);
    }
}
