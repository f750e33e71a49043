//! `fmsched study` end to end: spec errors name their field, a study split
//! into shards and merged is byte for byte the unsharded study, a run done
//! is skipped on restart, and a training stopped halfway resumes to the
//! same bytes.

// Training needs the default feature `train`, the binary `cli`.
#![cfg(all(feature = "cli", feature = "train"))]

mod support;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use support::Scratch;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn fmsched(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fmsched"))
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .expect("the binary runs")
}

fn ok(o: Output) -> String {
    assert!(
        o.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The scratch directory of test `name` (see `support::Scratch`).
fn scratch(name: &str) -> Scratch {
    Scratch::new("study", name, true)
}

/// Every file under `dir` but `work/` (checkpoints and timings), by path.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(base: &Path, d: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(base).unwrap().display().to_string();
            if rel == "work" {
                continue;
            }
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn assert_same(a: &Path, b: &Path) {
    let (fa, fb) = (files(a), files(b));
    assert_eq!(
        fa.keys().collect::<Vec<_>>(),
        fb.keys().collect::<Vec<_>>(),
        "the same files"
    );
    for (k, v) in &fa {
        assert!(
            v == &fb[k],
            "{k} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

/// Tiny: two training seeds, a few episodes of small networks, two demand
/// variants (one borrowing the other's policies), two rules.
fn spec(dir: &Path) -> String {
    let text = format!(
        "name: test\n\
         lines: [{ROOT}/examples/lines/paper-case-study.yaml]\n\
         demand:\n  - {{name: equal, mix: [1, 1, 1]}}\n  - {{name: type2, mix: [1, 2, 1], policies_from: equal}}\n\
         training:\n  algorithms: [modified-maddpg]\n  seeds: [0, 1]\n  episodes: 3\n\
         \x20 options: {{hidden: [16], demand_hidden: 8, batch: 16, warmup: 100, demo: nearest-robot, \
         demo_episodes: 1, select_every: 2, select_episodes: 2}}\n\
         evaluation: {{episodes: 4, seed: 1000000, baselines: [fcfs-backlog, nearest-robot]}}\n\
         stable: {{window: 2, tolerance: 0.05}}\n"
    );
    let p = dir.join("spec.yaml");
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

#[test]
fn shards_merged_are_the_unsharded_study_and_restarts_resume() {
    let dir = scratch("shards");
    let spec = spec(&dir);
    let whole = dir.join("whole");
    let w = whole.display().to_string();
    ok(fmsched(&["study", &spec, "--out", &w]));
    for f in [
        "tables/curves.csv",
        "tables/production.md",
        "tables/gains.md",
        "figures/curves-paper-case-study.equal.png",
        "figures/production-paper-case-study.type2.png",
        "runs/paper-case-study.equal.modified-maddpg.scratch.s1.policy.safetensors",
    ] {
        assert!(whole.join(f).is_file(), "{f}");
    }
    // Two shards, then the merge.
    let mut parts = Vec::new();
    for i in 0..2 {
        let p = dir.join(format!("part{i}")).display().to_string();
        let out = ok(fmsched(&[
            "study",
            &spec,
            "--out",
            &p,
            "--shard",
            &format!("{i}/2"),
        ]));
        assert!(out.contains("merge"), "{out}");
        parts.push(p);
    }
    // One part alone is refused, naming what is missing.
    let lone = fmsched(&[
        "study",
        "merge",
        &parts[0],
        "--out",
        &dir.join("lone").display().to_string(),
    ]);
    assert_eq!(lone.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&lone.stderr).contains("missing"));
    let merged = dir.join("merged");
    let m = merged.display().to_string();
    ok(fmsched(&[
        "study", "merge", &parts[0], &parts[1], "--out", &m,
    ]));
    assert_same(&whole, &merged);

    // A restart skips what is done and rewrites the same tables.
    let again = ok(fmsched(&["study", &spec, "--out", &w]));
    assert!(again.contains("0 run, 6 already done"), "{again}");
    assert_same(&whole, &merged);

    // A training stopped after 2 of its 3 episodes (made here by `fmsched
    // train` with the spec's options) resumes to the same result.
    let resumed = dir.join("resumed");
    let id = "paper-case-study.equal.modified-maddpg.scratch.s0";
    let work = resumed.join("work").join(id);
    std::fs::create_dir_all(&work).unwrap();
    let line = whole.join("lines/paper-case-study.equal.yaml");
    ok(fmsched(&[
        "train",
        &line.display().to_string(),
        "--algo",
        "modified-maddpg",
        "--seed",
        "0",
        "--episodes",
        "2",
        "--out",
        &work.display().to_string(),
        "--no-progress",
        "--hidden",
        "16",
        "--demand-hidden",
        "8",
        "--batch",
        "16",
        "--warmup",
        "100",
        "--demo",
        "nearest-robot",
        "--demo-episodes",
        "1",
        "--select-every",
        "2",
        "--select-episodes",
        "2",
    ]));
    ok(fmsched(&[
        "study",
        &spec,
        "--out",
        &resumed.display().to_string(),
    ]));
    let curve = std::fs::read_to_string(work.join("curve.csv")).unwrap();
    assert_eq!(
        curve.lines().count(),
        1 + 3,
        "resumed to 3 episodes:\n{curve}"
    );
    assert_same(&whole, &resumed);

    // The directory of another spec is refused.
    std::fs::write(
        &spec,
        std::fs::read_to_string(&spec)
            .unwrap()
            .replace("episodes: 4", "episodes: 5"),
    )
    .unwrap();
    let other = fmsched(&["study", &spec, "--out", &w]);
    assert_eq!(other.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&other.stderr).contains("another study"));
}

#[test]
fn spec_errors_name_the_file_and_the_field() {
    let dir = scratch("errors");
    let cases = [
        (
            "training:\n  algorithms: [maddpg, ppo]\n  seeds: [0]\n  episodes: 1\n",
            "training.algorithms[1]",
        ),
        (
            "training:\n  algorithms: [dqn]\n  seeds: []\n  episodes: 1\n",
            "training.seeds",
        ),
        (
            "training:\n  algorithms: [dqn]\n  seeds: [0]\n  episodes: 1\n  options: {gamma: 7}\n",
            "training.options.gamma",
        ),
        ("trainig: {}\n", "trainig"),
        ("demand: [{name: a, mix: [1]}]\n", "demand[0].mix"),
        (
            "demand: [{name: a, policies_from: b}]\n",
            "demand[0].policies_from",
        ),
    ];
    for (i, (extra, field)) in cases.iter().enumerate() {
        let p = dir.join(format!("s{i}.yaml"));
        std::fs::write(
            &p,
            format!(
                "name: e\nlines: [{ROOT}/examples/lines/paper-case-study.yaml]\n{extra}\
                 evaluation: {{episodes: 2, seed: 0, baselines: [fcfs-backlog]}}\n"
            ),
        )
        .unwrap();
        let o = fmsched(&[
            "study",
            &p.display().to_string(),
            "--out",
            &dir.join("o").display().to_string(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{field}: {err}");
        assert!(err.contains(field), "{field}: {err}");
        assert!(err.contains(&format!("s{i}.yaml")), "{field}: {err}");
    }
    let o = fmsched(&[
        "study",
        &dir.join("s0.yaml").display().to_string(),
        "--out",
        "x",
        "--shard",
        "3/3",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--shard"));
}

#[test]
fn the_shipped_specs_are_valid() {
    let dir = Path::new(ROOT).join("examples/studies");
    let mut specs: Vec<PathBuf> = Vec::new();
    for d in [dir.clone(), dir.join("reduced")] {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "yaml") {
                specs.push(p);
            }
        }
    }
    assert!(specs.len() >= 9, "{specs:?}");
    for p in specs {
        let out = ok(fmsched(&[
            "study",
            &p.display().to_string(),
            "--out",
            "unused",
            "--list",
        ]));
        assert!(out.lines().count() >= 2, "{}: {out}", p.display());
    }
}

/// A self-skipping check says so past the harness's capture, and fails
/// instead under `FMSCHED_REQUIRE_TOOLS` (set by CI).
fn skipped(test: &str, why: &str) {
    use std::io::Write;
    if std::env::var_os("FMSCHED_REQUIRE_TOOLS").is_some_and(|v| v != "0") {
        panic!("{test}: {why}, and FMSCHED_REQUIRE_TOOLS is set");
    }
    let _ = writeln!(std::io::stderr(), "SKIPPED {test}: {why}");
}

/// The leading number of a Markdown cell such as `0.8574 ± 0.0204`.
fn lead(cell: &str) -> f64 {
    cell.split_whitespace()
        .next()
        .and_then(|x| x.trim_end_matches('%').parse().ok())
        .unwrap_or_else(|| panic!("no number in {cell:?}"))
}

/// `scripts/study-paired.py` on a finished study: a table per evaluated
/// line, each policy's mean as in tables/production.md, the reference's
/// paired difference equal to the difference of the means.
#[test]
fn the_paired_script_agrees_with_the_study_tables() {
    if Command::new("python3").arg("--version").output().is_err() {
        return skipped(
            "the_paired_script_agrees_with_the_study_tables",
            "python3 not found",
        );
    }
    let dir = scratch("paired");
    let spec = spec(&dir);
    let out = dir.join("out");
    let o = out.display().to_string();
    ok(fmsched(&["study", &spec, "--out", &o]));
    let script = Path::new(ROOT).join("scripts/study-paired.py");
    let text = ok(Command::new("python3")
        .arg(&script)
        .arg(&out)
        .output()
        .unwrap());
    let production = std::fs::read_to_string(out.join("tables/production.md")).unwrap();
    let mut sections = 0;
    for section in text.split("## ").skip(1) {
        sections += 1;
        let line = section.lines().next().unwrap().trim();
        // The same section of production.md: its satisfaction column.
        let prod = production
            .split("## ")
            .find(|s| s.lines().next().map(str::trim) == Some(line))
            .unwrap_or_else(|| panic!("no section {line} in production.md:\n{production}"));
        let header: Vec<&str> = prod
            .lines()
            .find(|l| l.starts_with("| policy"))
            .unwrap()
            .split('|')
            .map(str::trim)
            .collect();
        let sat_col = header.iter().position(|c| *c == "satisfaction").unwrap();
        let rows: Vec<Vec<&str>> = section
            .lines()
            .filter(|l| l.starts_with("| ") && !l.starts_with("| policy"))
            .map(|l| l.split('|').map(str::trim).collect())
            .collect();
        assert!(rows.len() >= 3, "{section}");
        let reference = rows
            .iter()
            .find(|r| r[1] == "modified-maddpg")
            .unwrap_or_else(|| panic!("no reference row in {section}"));
        assert_eq!(reference[4], "-");
        for r in &rows {
            let p = prod
                .lines()
                .find(|l| l.split('|').nth(1).map(str::trim) == Some(r[1]))
                .unwrap_or_else(|| panic!("{} not in production.md's {line}", r[1]));
            let want = lead(p.split('|').map(str::trim).nth(sat_col).unwrap());
            assert!(
                (lead(r[3]) - want).abs() < 1.5e-4,
                "{line} {}: {} vs {want}",
                r[1],
                r[3]
            );
            if r[1] != "modified-maddpg" {
                let diff = lead(r[3 + 1]);
                assert!(
                    (diff - (lead(reference[3]) - lead(r[3]))).abs() < 2.5e-4,
                    "{line} {}: paired {} against the means' {}",
                    r[1],
                    r[4],
                    lead(reference[3]) - lead(r[3])
                );
            }
        }
    }
    // Two demand variants: two evaluated lines.
    assert_eq!(sections, 2, "{text}");
    let bad = Command::new("python3")
        .arg(&script)
        .arg(dir.join("nothing"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no runs/*.json"));
}
