//! The `fmsched` binary end to end: check, simulate, gen-lines.

// The `fmsched` binary: needs the `cli` feature (a default one).
#![cfg(feature = "cli")]

mod support;

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};
use support::{entries, Scratch};

const CASE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/examples/lines/paper-case-study.yaml"
);

fn fmsched(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fmsched"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}
fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The scratch directory of test `name` (see `support::Scratch`).
fn scratch(name: &str) -> Scratch {
    Scratch::new("cli", name, true)
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

#[test]
fn check_names_the_bottleneck_of_the_case_study() {
    let o = fmsched(&["check", CASE]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    let line = out
        .lines()
        .find(|l| l.contains("bottleneck"))
        .unwrap_or_else(|| panic!("no bottleneck line in\n{out}"));
    assert!(line.contains("S1"), "{line}");
    assert!(!line.contains("S2") && !line.contains("S3"), "{line}");
    // Every machine and route is listed, and the expected bound per shift.
    for name in [
        "S1",
        "S2",
        "S3",
        "S4",
        "S1 -> S3 -> S4",
        "S1 -> S2 -> S3 -> S4",
    ] {
        assert!(out.contains(name), "{name} missing in\n{out}");
    }
    let bound = out
        .lines()
        .find(|l| l.contains("expected upper bound per shift"))
        .unwrap_or_else(|| panic!("no bound in\n{out}"));
    // Demand of 32/h over 8 h is 256 units, within the line's capacity.
    assert!(bound.contains("256.0 units"), "{bound}");
    assert!(bound.contains("32.00 per hour"), "{bound}");
}

#[test]
fn check_json_is_the_summary_by_name() {
    let o = fmsched(&["check", "--json", CASE]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["name"], "paper-case-study");
    assert_eq!(v["bottleneck"]["name"], "S1");
    let units = v["expected_bound"]["units_per_shift"].as_f64().unwrap();
    // The text says 256.0 units; the JSON carries the same number.
    let text = stdout(&fmsched(&["check", CASE]));
    assert!(
        text.contains(&format!("{units:.1} units")),
        "{units} vs\n{text}"
    );
    let machines = v["machines"].as_array().unwrap();
    assert_eq!(machines.len(), 4);
    assert_eq!(machines[2]["name"], "S3");
    assert_eq!(machines[2]["processing_s"]["P1"], 70.0);
    assert!(
        machines[2]["processing_s"].get("P2").is_none(),
        "P2 skips S3"
    );
    assert_eq!(machines[0]["mtbf_min"], 16.0);
    assert_eq!(machines[0]["bottleneck"], true);
    assert_eq!(
        v["products"][2]["route"],
        serde_json::json!(["S1", "S2", "S3", "S4"])
    );
    assert_eq!(v["robots"]["names"], serde_json::json!(["R1", "R2"]));
    assert_eq!(v["buffers"][0]["in_front_of"], "S2");
    assert_eq!(v["demand"]["per_shift"], 256.0);
    // An invalid line is still an error with --json.
    let dir = scratch("check-json");
    let bad = write(&dir, "bad.yaml", "name: x\n");
    assert_eq!(fmsched(&["check", "--json", &bad]).status.code(), Some(2));
}

#[test]
fn bad_yaml_gives_line_and_column() {
    let dir = scratch("bad-yaml");
    let p = write(
        &dir,
        "bad.yaml",
        "name: x\nhorizon_h: 8\ntravel_s: [5\nrobots: {count: 2}\n",
    );
    let o = fmsched(&["check", &p]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("line") && err.contains("column"), "{err}");
    assert!(err.contains("bad.yaml"), "{err}");
    assert!(stdout(&o).is_empty());
}

#[test]
fn every_semantic_error_is_listed() {
    let dir = scratch("semantic");
    let yaml = std::fs::read_to_string(CASE)
        .unwrap()
        .replace("count: 2, start: [S1, S1]", "count: 0")
        .replace("route: [S1, S3, S4]", "route: [S1, S9, S4]")
        .replace("mix: [1, 1, 1]", "mix: [1, 1]")
        .replace("mtbf_min: 14", "mtbf_min: -14");
    let p = write(&dir, "semantic.yaml", &yaml);
    let o = fmsched(&["check", &p]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    for path in [
        "robots.count",
        "products[0].route[1]",
        "demand.mix",
        "machines[1].mtbf_min",
    ] {
        assert!(err.contains(path), "{path} missing in\n{err}");
    }
    assert!(err.contains("S9"), "{err}");
}

#[test]
fn missing_line_file_is_invalid_input() {
    // Exit 2 as the README promises for invalid input, from every command.
    let missing = "/nonexistent/line.yaml";
    let mut commands = vec![
        vec!["check", missing],
        vec!["simulate", missing, "--policy", "fcfs-backlog"],
        vec!["compare", missing],
        vec!["report", missing],
    ];
    if cfg!(feature = "train") {
        commands.push(vec!["train", missing, "--out", "/nonexistent/run"]);
    }
    for args in commands {
        let o = fmsched(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(missing), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("cannot read the line file"),
            "{}",
            stderr(&o)
        );
    }
}

#[test]
fn a_wrong_policies_entry_is_reported_as_policies() {
    for (command, flag) in [("compare", "--policies"), ("report", "--policies")] {
        let o = fmsched(&[command, CASE, flag, "fcfs-backlog,bogus", "-n", "1"]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        let err = stderr(&o);
        assert!(err.contains("invalid argument --policies:"), "{err}");
        assert!(err.contains("\"bogus\""), "{err}");
        let o = fmsched(&[command, CASE, flag, "rollout:random", "-n", "1"]);
        assert!(
            stderr(&o).contains("invalid argument --policies:"),
            "{}",
            stderr(&o)
        );
    }
    let o = fmsched(&["simulate", CASE, "--policy", "bogus", "-n", "1"]);
    assert!(
        stderr(&o).contains("invalid argument --policy:"),
        "{}",
        stderr(&o)
    );
}

fn simulate_json(extra: &[&str]) -> Value {
    let mut args = vec![
        "simulate",
        CASE,
        "--policy",
        "fcfs-backlog",
        "--episodes",
        "12",
        "--seed",
        "5",
        "--json",
    ];
    args.extend_from_slice(extra);
    let o = fmsched(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    serde_json::from_str(&stdout(&o)).unwrap_or_else(|e| panic!("{e}: {}", stdout(&o)))
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

#[test]
fn simulate_json_has_every_field_with_sane_values() {
    let v = simulate_json(&["--threads", "2"]);
    assert_eq!(v["line"], "paper-case-study");
    assert_eq!(v["policy"], "fcfs-backlog");
    assert_eq!(v["episodes"], 12);
    assert_eq!(v["seed"], 5);
    for key in ["produced", "demand"] {
        let a = v[key].as_array().unwrap_or_else(|| panic!("{key}"));
        assert_eq!(a.len(), 3, "{key}");
        for x in a {
            let x = x.as_f64().unwrap();
            assert!(x > 30.0 && x < 150.0, "{key}: {x}");
        }
    }
    let sat = num(&v, "satisfaction");
    assert!((0.0..=1.0).contains(&sat), "{sat}");
    let ci = num(&v, "satisfaction_ci95");
    assert!(ci > 0.0 && ci < 0.2, "{ci}");
    let bound = num(&v, "bound");
    let produced: f64 = v["produced"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .sum();
    assert!(bound > 150.0 && bound < 300.0, "{bound}");
    assert!(
        produced <= bound + 30.0,
        "produced {produced}, bound {bound}"
    );
    let att = num(&v, "attainment");
    assert!(att > 0.3 && att <= 1.0 + 1e-9, "{att}");
    assert!(num(&v, "ppl") >= 0.0);
    let decisions = num(&v, "decisions");
    assert!(decisions > 100.0, "{decisions}");
    assert!(num(&v, "decisions_per_s") > 0.0);
    assert!(num(&v, "wall_s") > 0.0);
    assert_eq!(
        v["total_decisions"].as_f64().unwrap(),
        (decisions * 12.0).round()
    );
    let machines = v["machines"].as_array().unwrap();
    assert_eq!(machines.len(), 4);
    for (j, m) in machines.iter().enumerate() {
        assert_eq!(m["name"], format!("S{}", j + 1));
        let parts = ["busy", "down", "starved", "blocked", "waiting"].map(|k| num(m, k));
        assert!(parts.iter().all(|&x| (0.0..=1.0).contains(&x)), "{m}");
        let sum: f64 = parts.iter().sum();
        assert!((sum - 1.0).abs() < 1e-9, "{m}: {sum}");
        assert!(num(m, "down") > 0.0, "machines fail: {m}");
    }
    let robots = v["robots"].as_array().unwrap();
    assert_eq!(robots.len(), 2);
    for (r, x) in robots.iter().enumerate() {
        assert_eq!(x["name"], format!("R{}", r + 1), "{x}");
        assert!(
            num(x, "busy") > 0.0 && num(x, "travel") <= num(x, "busy"),
            "{x}"
        );
    }
}

/// `simulate --trace --gantt --episodes-csv` on 3 case-study shifts from
/// `seed`: (JSON summary, trace lines, CSV text, PNG bytes). Without the
/// feature `train` (no plotting) the Gantt chart is left out and its bytes
/// are empty.
fn traced_run(dir: &Path, seed: &str, threads: &str) -> (Value, Vec<Value>, String, Vec<u8>) {
    let (trace, gantt, csv) = (
        dir.join(format!("t{seed}-{threads}.jsonl")),
        dir.join(format!("g{seed}-{threads}.png")),
        dir.join(format!("e{seed}-{threads}.csv")),
    );
    let mut args = vec![
        "simulate",
        CASE,
        "--policy",
        "nearest",
        "--episodes",
        "3",
        "--seed",
        seed,
        "--threads",
        threads,
        "--json",
        "--trace",
        trace.to_str().unwrap(),
        "--episodes-csv",
        csv.to_str().unwrap(),
    ];
    if cfg!(feature = "train") {
        args.extend(["--gantt", gantt.to_str().unwrap(), "--gantt-hours", "1"]);
    }
    let o = fmsched(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let lines = std::fs::read_to_string(&trace)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    (
        v,
        lines,
        std::fs::read_to_string(&csv).unwrap(),
        if cfg!(feature = "train") {
            std::fs::read(&gantt).unwrap()
        } else {
            Vec::new()
        },
    )
}

#[test]
fn simulate_writes_a_trace_a_gantt_chart_and_episode_records() {
    let dir = scratch("trace");
    let (v, trace, csv, png) = traced_run(&dir, "5", "2");
    // The CSV: a header and one row per episode, in seed order, whose mean
    // satisfaction is the summary's.
    let rows: Vec<Vec<&str>> = csv.lines().map(|l| l.split(',').collect()).collect();
    let header = &rows[0];
    assert_eq!(rows.len(), 4, "{csv}");
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
    };
    let cell = |row: usize, name: &str| rows[row][col(name)].parse::<f64>().unwrap();
    assert_eq!(
        (1..4).map(|r| cell(r, "seed")).collect::<Vec<_>>(),
        [5.0, 6.0, 7.0]
    );
    let mean: f64 = (1..4).map(|r| cell(r, "satisfaction")).sum::<f64>() / 3.0;
    assert!(
        (mean - num(&v, "satisfaction")).abs() < 1e-12,
        "{mean} vs {v}"
    );
    for name in [
        "S4_blocked",
        "R2_travel",
        "demand_P3",
        "produced_P1",
        "attainment",
    ] {
        col(name);
    }
    // The trace is the first episode's (seed 5): it opens with a start
    // object, every event has a time and a kind, names are the line's, and
    // its decisions, orders and production are the episode's.
    assert_eq!(trace[0]["kind"], "start");
    assert_eq!(trace[0]["seed"], 5);
    assert_eq!(trace[0]["robots"], serde_json::json!(["R1", "R2"]));
    assert_eq!(trace.last().unwrap()["kind"], "end");
    let count = |kind: &str, key: &str, value: &str| {
        trace
            .iter()
            .filter(|e| e["kind"] == kind && (key.is_empty() || e[key] == value))
            .count() as f64
    };
    assert_eq!(count("decision", "", ""), cell(1, "decisions"));
    for p in ["P1", "P2", "P3"] {
        assert_eq!(
            count("order", "product", p),
            cell(1, &format!("demand_{p}")),
            "{p}"
        );
        assert_eq!(
            count("produced", "product", p),
            cell(1, &format!("produced_{p}")),
            "{p}"
        );
    }
    let mut last = 0.0;
    for e in &trace[1..] {
        let t = e["t"].as_f64().unwrap_or_else(|| panic!("no time: {e}"));
        assert!(t >= last && t <= 28_800.0, "{e}");
        last = t;
        if let Some(m) = e.get("machine").and_then(Value::as_str) {
            assert!(["S1", "S2", "S3", "S4"].contains(&m), "{e}");
        }
        if let Some(r) = e.get("robot").and_then(Value::as_str) {
            assert!(["R1", "R2"].contains(&r), "{e}");
        }
    }
    for kind in [
        "failure",
        "repair",
        "travel_start",
        "arrival",
        "unload_start",
        "unload_end",
        "load_start",
        "load_end",
        "processing_start",
        "processing_end",
        "into_buffer",
        "task_end",
        "status",
    ] {
        assert!(count(kind, "", "") > 0.0, "no {kind} event");
    }
    let wait = trace
        .iter()
        .find(|e| e["kind"] == "decision" && e["machine"].is_string())
        .unwrap();
    assert!(wait["action"].is_u64() && wait["epoch"].is_u64(), "{wait}");
    // The Gantt chart is a PNG 1400 pixels wide.
    if cfg!(feature = "train") {
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 1400);
    }
    // Same seed, other thread count: the same bytes.
    let (_, trace2, csv2, png2) = traced_run(&dir, "5", "1");
    assert!(trace2 == trace && csv2 == csv && png2 == png);
    // Another seed: another episode.
    let (_, other, _, _) = traced_run(&dir, "6", "1");
    assert_eq!(other[0]["seed"], 6);
    assert_ne!(other[1..], trace[1..]);
}

#[test]
fn trace_and_gantt_arguments_are_checked() {
    let dir = scratch("trace-args");
    let base = [
        "simulate",
        CASE,
        "--policy",
        "fcfs-backlog",
        "--episodes",
        "1",
    ];
    let gantt = dir.join("g.png");
    let g = gantt.to_str().unwrap();
    for (extra, name) in [
        (vec!["--gantt", g, "--gantt-hours", "0"], "--gantt-hours"),
        (vec!["--gantt", g, "--gantt-hours", "nan"], "--gantt-hours"),
        (vec!["--gantt-hours", "1"], "--gantt-hours"),
    ] {
        let mut args = base.to_vec();
        args.extend(extra);
        let o = fmsched(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(name), "{args:?}: {}", stderr(&o));
    }
    // An output in a directory that does not exist: an I/O error naming it.
    for flag in ["--trace", "--episodes-csv", "--gantt"] {
        let mut args = base.to_vec();
        args.extend([flag, "/nonexistent-dir/out.file"]);
        let o = fmsched(&args);
        if flag == "--gantt" && cfg!(not(feature = "train")) {
            // Without the plotting library the flag itself is refused.
            assert_eq!(o.status.code(), Some(2), "{flag}: {}", stderr(&o));
            assert!(stderr(&o).contains("--gantt: this fmsched was built without"));
            continue;
        }
        assert_eq!(o.status.code(), Some(1), "{flag}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("/nonexistent-dir"),
            "{flag}: {}",
            stderr(&o)
        );
    }
    assert!(
        std::fs::read_dir(&dir).unwrap().next().is_none(),
        "left files behind"
    );
}

#[test]
fn thread_count_does_not_change_the_result() {
    let strip = |mut v: Value| {
        for key in [
            "wall_s",
            "decisions_per_s",
            "sim_decisions_per_s",
            "threads",
            "times",
        ] {
            assert!(v.as_object_mut().unwrap().remove(key).is_some(), "{key}");
        }
        v
    };
    let one = strip(simulate_json(&["--threads", "1"]));
    let two = strip(simulate_json(&["--threads", "2"]));
    assert_eq!(one, two);
    // A different seed gives a different result (the test can fail).
    let o = fmsched(&[
        "simulate",
        CASE,
        "--policy",
        "fcfs-backlog",
        "-n",
        "12",
        "--seed",
        "6",
        "--json",
    ]);
    let other = strip(serde_json::from_str(&stdout(&o)).unwrap());
    assert_ne!(one["produced"], other["produced"]);
}

#[test]
fn table_output_has_means_and_intervals() {
    let o = fmsched(&[
        "simulate", CASE, "--policy", "nearest", "-n", "8", "--seed", "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    for word in [
        "satisfaction",
        "attainment",
        "PPL",
        "±",
        "Student t",
        "S4",
        "decisions/s",
    ] {
        assert!(out.contains(word), "{word} missing in\n{out}");
    }
}

#[test]
fn bad_arguments_are_clear_errors() {
    let o = fmsched(&["simulate", CASE, "--policy", "fifo", "-n", "3"]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(err.contains("unknown policy \"fifo\""), "{err}");
    for rule in ["random", "fcfs-backlog", "nearest", "ow-priority"] {
        assert!(err.contains(rule), "{rule} not listed: {err}");
    }
    for (args, what) in [
        (vec!["--episodes", "0"], "--episodes"),
        (vec!["--threads", "0"], "--threads"),
        (vec!["--episodes", "ten"], "--episodes"),
        (vec!["--seed", "1.5"], "--seed"),
    ] {
        let mut all = vec!["simulate", CASE, "--policy", "random"];
        all.extend(args);
        let o = fmsched(&all);
        assert!(!o.status.success(), "{all:?}");
        assert!(stderr(&o).contains(what), "{all:?}: {}", stderr(&o));
    }
    let o = fmsched(&["simulate", CASE, "--policy", "/nonexistent/p.safetensors"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("/nonexistent/p.safetensors"),
        "{}",
        stderr(&o)
    );
}

/// Lines whose events come too fast for their horizon are refused up front
/// (exit 2, naming the horizon and the suspects) rather than simulated for
/// hours; an episode that meets its event budget stops with an error.
#[test]
fn event_storms_are_refused_and_an_episode_stops_at_its_event_budget() {
    let case = std::fs::read_to_string(CASE).unwrap();
    let dir = scratch("storms");
    let storms = [
        (
            "orders",
            case.replacen("rate_per_h: 32", "rate_per_h: 1e9", 1),
        ),
        (
            "failures",
            case.replace(
                "mtbf_min: 16, mttr_min: 5",
                "mtbf_min: 0.0001, mttr_min: 0.0001",
            )
            .replacen("horizon_h: 8", "horizon_h: 2000", 1),
        ),
        (
            "operations",
            case.replacen(
                "{name: S1, processing_s: 60, load_s: 15, unload_s: 10,",
                "{name: S1, processing_s: 0.001, load_s: 0.001, unload_s: 0.001,",
                1,
            )
            .replacen("horizon_h: 8", "horizon_h: 5000", 1),
        ),
    ];
    for (what, yaml) in storms {
        assert_ne!(yaml, case, "{what}");
        let path = write(&dir, &format!("{what}.yaml"), &yaml);
        for args in [
            vec!["check", path.as_str()],
            vec![
                "simulate",
                path.as_str(),
                "--policy",
                "fcfs-backlog",
                "-n",
                "1",
            ],
        ] {
            let o = fmsched(&args);
            let err = stderr(&o);
            assert_eq!(o.status.code(), Some(2), "{what} {args:?}: {err}");
            assert!(
                err.contains("horizon_h") && err.contains("events") && err.contains("5e7"),
                "{what}: {err}"
            );
        }
    }
    // A budget below what the case study's shift needs: exit 1, naming the
    // budget and the seed, nothing on stdout.
    let o = fmsched(&[
        "simulate",
        CASE,
        "--policy",
        "fcfs-backlog",
        "-n",
        "2",
        "--seed",
        "9",
        "--max-events",
        "500",
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("event budget of 500 events"), "{err}");
    assert!(
        err.contains("episode seed 9") || err.contains("episode seed 10"),
        "{err}"
    );
    assert!(stdout(&o).is_empty());
    let o = fmsched(&["simulate", CASE, "--policy", "random", "--max-events", "0"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--max-events"), "{}", stderr(&o));
    // The default budget leaves the case study alone.
    let o = fmsched(&["simulate", CASE, "--policy", "fcfs-backlog", "-n", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn policy_files_are_checked_against_the_line() {
    use fmsched::policy::neural::{random_policy, write_policy, ActorKind};
    let dir = scratch("policy");
    let line = fmsched::config::load_line(CASE).unwrap();
    let (meta, tensors) = random_policy(
        &line,
        "modified-maddpg",
        ActorKind::PerRobot,
        fmsched::ObsLayout::Extended,
        &[16, 16],
        3,
    );
    let pol = dir.join("case.safetensors");
    write_policy(&pol, &meta, &tensors).unwrap();
    let pol = pol.display().to_string();
    let o = fmsched(&["simulate", CASE, "--policy", &pol, "-n", "4", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!(num(&v, "decisions") > 0.0);

    // Same shape, another line: runs with a warning.
    let retimed = std::fs::read_to_string(CASE)
        .unwrap()
        .replace("travel_s: 5", "travel_s: 7");
    let p = write(&dir, "retimed.yaml", &retimed);
    let o = fmsched(&["simulate", &p, "--policy", &pol, "-n", "2", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("warning"), "{}", stderr(&o));

    // Another shape: refused.
    let five = std::fs::read_to_string(CASE)
        .unwrap()
        .replace("count: 2, start: [S1, S1]", "count: 3");
    let p = write(&dir, "three-robots.yaml", &five);
    let o = fmsched(&["simulate", &p, "--policy", &pol, "-n", "2"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("n_robots"), "{}", stderr(&o));
}

#[test]
fn gen_lines_writes_valid_lines_deterministically() {
    let dir = scratch("gen");
    let (a, b) = (dir.join("a"), dir.join("b"));
    for d in [&a, &b] {
        let o = fmsched(&[
            "gen-lines",
            "--count",
            "6",
            "--seed",
            "17",
            "--out",
            &d.display().to_string(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let names = entries(&a);
    let want: Vec<String> = (0..6).map(|i| format!("line-{i:03}.yaml")).collect();
    assert_eq!(names, want, "no temporary files are left behind");
    let mut distinct = std::collections::HashSet::new();
    for n in &names {
        let (pa, pb) = (a.join(n), b.join(n));
        let text = std::fs::read(&pa).unwrap();
        assert_eq!(text, std::fs::read(&pb).unwrap(), "{n}");
        distinct.insert(text);
        let o = fmsched(&["check", &pa.display().to_string()]);
        assert!(o.status.success(), "{n}: {}", stderr(&o));
        assert!(stdout(&o).contains("bottleneck"));
    }
    assert_eq!(distinct.len(), 6);
    let c = dir.join("c");
    let o = fmsched(&[
        "gen-lines",
        "-n",
        "1",
        "--seed",
        "18",
        "--out",
        &c.display().to_string(),
    ]);
    assert!(o.status.success());
    assert_ne!(
        std::fs::read(c.join("line-000.yaml")).unwrap(),
        std::fs::read(a.join("line-000.yaml")).unwrap()
    );
    let o = fmsched(&[
        "gen-lines",
        "--count",
        "0",
        "--out",
        &c.display().to_string(),
    ]);
    assert!(!o.status.success());
}

#[test]
fn compare_pairs_policies_on_the_same_seeds() {
    let o = fmsched(&[
        "compare",
        CASE,
        "-p",
        "fcfs-backlog,random,fcfs-backlog",
        "-n",
        "10",
        "--seed",
        "3",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let policies = v["policies"].as_array().unwrap();
    assert_eq!(policies.len(), 3);
    // The same policy on the same seeds: identical means, zero difference.
    assert_eq!(policies[0]["produced"], policies[2]["produced"]);
    let paired = v["paired"].as_array().unwrap();
    assert_eq!(paired.len(), 2);
    assert_eq!(paired[1]["satisfied"]["mean"], 0.0);
    assert_eq!(paired[1]["satisfied"]["sd"], 0.0);
    // Against random the difference is the difference of the means.
    let d = paired[0]["satisfied"]["mean"].as_f64().unwrap();
    let total = |p: &Value| {
        p["satisfied"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .sum::<f64>()
    };
    assert!((d - (total(&policies[1]) - total(&policies[0]))).abs() < 1e-9);
    let o = fmsched(&["compare", CASE, "-p", "fcfs-backlog,nope", "-n", "2"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("unknown policy \"nope\""),
        "{}",
        stderr(&o)
    );
}

#[test]
fn report_covers_every_line_and_policy() {
    let dir = scratch("report");
    let lines = dir.join("lines");
    let o = fmsched(&[
        "gen-lines",
        "-n",
        "2",
        "--seed",
        "4",
        "--out",
        &lines.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = fmsched(&[
        "report",
        &lines.display().to_string(),
        CASE,
        "-p",
        "fcfs-backlog,random",
        "-n",
        "4",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let per_line = v["lines"].as_array().unwrap();
    assert_eq!(per_line.len(), 3);
    assert!(per_line[0]["line_file"]
        .as_str()
        .unwrap()
        .ends_with("line-000.yaml"));
    assert!(per_line[2]["line_file"]
        .as_str()
        .unwrap()
        .ends_with("paper-case-study.yaml"));
    let mut att = Vec::new();
    for l in per_line {
        let ps = l["policies"].as_array().unwrap();
        assert_eq!(ps.len(), 2);
        assert_eq!(ps[0]["policy"], "fcfs-backlog");
        for p in ps {
            let a = num(p, "attainment");
            assert!(a > 0.2 && a <= 1.0 + 1e-9, "{a}");
        }
        att.push(num(&ps[0], "attainment"));
    }
    let mean = att.iter().sum::<f64>() / 3.0;
    let over = &v["attainment_over_lines"][0];
    assert!((num(over, "mean") - mean).abs() < 1e-12);
    assert_eq!(v["attainment_paired_vs_reference"][0]["mean"], 0.0);
    // The Markdown table has a row per line and the summary rows.
    let o = fmsched(&[
        "report",
        &lines.display().to_string(),
        "-p",
        "nearest",
        "-n",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert_eq!(
        out.lines().filter(|l| l.starts_with("| random-4-")).count(),
        2,
        "{out}"
    );
    assert!(out.contains("mean over lines"), "{out}");
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = fmsched(&["report", &empty.display().to_string()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no *.yaml"), "{}", stderr(&o));
}

#[test]
fn the_rollout_planner_runs_from_the_cli_and_is_deterministic() {
    // One hour of the case study keeps the planner quick in a debug build.
    let dir = scratch("rollout");
    let text = std::fs::read_to_string(CASE)
        .unwrap()
        .replace("horizon_h: 8", "horizon_h: 1");
    assert!(text.contains("horizon_h: 1"));
    let line = write(&dir, "short.yaml", &text);
    let run = |threads: &str| {
        let o = fmsched(&[
            "simulate",
            &line,
            "--policy",
            "rollout",
            "-n",
            "2",
            "--seed",
            "5",
            "--json",
            "--threads",
            threads,
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let mut v: Value = serde_json::from_str(&stdout(&o)).unwrap();
        assert_eq!(v["policy"], "rollout");
        let obj = v.as_object_mut().unwrap();
        for k in [
            "wall_s",
            "decisions_per_s",
            "sim_decisions_per_s",
            "times",
            "threads",
        ] {
            obj.remove(k);
        }
        v
    };
    let one = run("1");
    assert!(num(&one, "satisfaction") > 0.0);
    assert_eq!(one, run("2"));
}

#[cfg(not(feature = "train"))]
#[test]
fn without_plotting_png_is_refused_up_front() {
    let dir = scratch("no-png");
    let png = dir.join("x.png");
    for command in ["compare", "report"] {
        let o = fmsched(&[command, CASE, "-n", "1", "--png", png.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("--png"), "{}", stderr(&o));
    }
    assert!(!png.exists());
}

#[cfg(feature = "train")]
#[test]
fn compare_and_report_draw_a_png_when_asked() {
    let dir = scratch("png");
    let cmp = dir.join("compare.png");
    let o = fmsched(&[
        "compare",
        CASE,
        "--policies",
        "fcfs-backlog,nearest,shortest-task",
        "--episodes",
        "3",
        "--png",
        cmp.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rep = dir.join("report.png");
    let lines = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/lines/random");
    let o = fmsched(&[
        "report",
        lines,
        "--policies",
        "fcfs-backlog,nearest",
        "--episodes",
        "2",
        "--png",
        rep.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for p in [&cmp, &rep] {
        let bytes = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", p.display());
        assert!(
            bytes.len() > 10_000,
            "{}: {} bytes",
            p.display(),
            bytes.len()
        );
    }
    // Nothing but the two charts was left in the directory (no temporaries).
    let names = entries(&dir);
    assert_eq!(names, ["compare.png", "report.png"]);
}

/// A two-machine line that trains in a second or two.
#[cfg(feature = "train")]
const TINY: &str = "name: tiny\nhorizon_h: 1\ntravel_s: 5\nrobots: {count: 1}\nmachines:\n\
  - {name: S1, processing_s: 40, load_s: 10, unload_s: 10, mtbf_min: 30, mttr_min: 2}\n\
  - {name: S2, processing_s: 40, load_s: 10, unload_s: 10, mtbf_min: 30, mttr_min: 2}\n\
buffers:\n  - {capacity: 8}\nproducts:\n  - {name: A, route: [S1, S2]}\n  - {name: B, route: [S1, S2]}\n\
demand: {process: poisson, rate_per_h: 50, mix: [0.85, 0.15]}\n";

#[cfg(feature = "train")]
fn train(line: &str, out: &Path, episodes: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        line,
        "--episodes",
        episodes,
        "--out",
        out.to_str().unwrap(),
        "--demo",
        "fcfs-backlog",
        "--demo-episodes",
        "2",
        "--select-episodes",
        "3",
        "--hidden",
        "16,16",
        "--demand-hidden",
        "8",
        "--batch",
        "32",
        "--warmup",
        "100",
    ];
    args.extend_from_slice(extra);
    fmsched(&args)
}

#[cfg(feature = "train")]
#[test]
fn train_never_replaces_a_run_silently_and_says_when_nothing_was_trained() {
    let dir = scratch("train-runs");
    let line = write(&dir, "tiny.yaml", TINY);
    let out = dir.join("run");
    // Without a terminal, progress lines go to stderr: the first and the
    // last episode at least, every episode with --log-every 0.
    let o = train(&line, &out, "3", &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("for 3 episodes"), "{}", stdout(&o));
    let err = stderr(&o);
    assert!(
        err.contains("episode 1/3 (33%)") && err.contains("episode 3/3 (100%)"),
        "{err}"
    );
    assert!(err.contains("left"), "{err}");
    let png = std::fs::read(out.join("curve.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    let policy = std::fs::read(out.join("policy.safetensors")).unwrap();
    let curve = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    // The directory holds a run: refused, and nothing changes.
    let o = train(&line, &out, "3", &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    for word in ["--out", "already holds a run", "--resume", "--overwrite"] {
        assert!(stderr(&o).contains(word), "{word}: {}", stderr(&o));
    }
    assert_eq!(
        std::fs::read(out.join("policy.safetensors")).unwrap(),
        policy
    );
    // --resume with no episodes left: says nothing was trained.
    let o = train(&line, &out, "3", &["--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("nothing trained"), "{}", stdout(&o));
    assert!(
        stdout(&o).contains("already done 3 episodes"),
        "{}",
        stdout(&o)
    );
    assert!(
        !stdout(&o).contains("trained modified-maddpg"),
        "{}",
        stdout(&o)
    );
    assert_eq!(
        std::fs::read_to_string(out.join("curve.csv")).unwrap(),
        curve
    );
    // --resume with more: the new episodes only, one line each with --log-every 0.
    let o = train(&line, &out, "4", &["--resume", "--log-every", "0"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("episodes 4-4 (resumed after 3)"),
        "{}",
        stdout(&o)
    );
    assert_eq!(
        stderr(&o)
            .lines()
            .filter(|l| l.starts_with("episode "))
            .count(),
        1,
        "{}",
        stderr(&o)
    );
    // --overwrite replaces the run; --resume with --overwrite is refused.
    let o = train(&line, &out, "2", &["--overwrite", "--log-every", "0"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        stderr(&o)
            .lines()
            .filter(|l| l.starts_with("episode "))
            .count(),
        2,
        "{}",
        stderr(&o)
    );
    let rows = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    assert_eq!(rows.lines().count(), 3, "{rows}");
    let o = train(&line, &out, "2", &["--overwrite", "--resume"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = train(&line, &out, "2", &["--overwrite", "--log-every=-1"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--log-every"), "{}", stderr(&o));
}

#[cfg(feature = "train")]
#[test]
fn train_help_shows_the_library_defaults() {
    use fmsched::learn::HyperParams;
    let o = fmsched(&["train", "--help"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let help = stdout(&o);
    let h = HyperParams::default();
    let list = |v: &[usize]| {
        v.iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(",")
    };
    let want: Vec<(&str, String)> = vec![
        ("--hidden", list(&h.hidden)),
        ("--demand-hidden", h.demand_hidden.to_string()),
        ("--gamma", h.gamma.to_string()),
        ("--actor-lr", h.actor_lr.to_string()),
        ("--critic-lr", h.critic_lr.to_string()),
        ("--tau", h.tau.to_string()),
        ("--batch", h.batch.to_string()),
        ("--replay", h.replay.to_string()),
        ("--update-every", h.update_every.to_string()),
        ("--warmup", h.warmup.to_string()),
        ("--eps-start", h.eps_start.to_string()),
        ("--eps-end", h.eps_end.to_string()),
        ("--eps-episodes", h.eps_episodes.to_string()),
        ("--gumbel-temp", h.gumbel_temp.to_string()),
        ("--reward-scale", h.reward_scale.to_string()),
        ("--reward-rate-s", h.reward_rate_s.to_string()),
        ("--shaping", h.shaping.to_string()),
        ("--allow-idle", (!h.no_idle).to_string()),
        ("--shared-critic", h.shared_critic.to_string()),
        ("--share-actors", h.share_actors.to_string()),
        ("--grad-clip", h.grad_clip.to_string()),
        ("--actor-reg", h.actor_reg.to_string()),
        ("--checkpoint-every", h.checkpoint_every.to_string()),
        ("--demo", h.demo.clone()),
        ("--demo-episodes", h.demo_episodes.to_string()),
        ("--demo-frac", h.demo_frac.to_string()),
        ("--bc-weight", h.bc_weight.to_string()),
        ("--select-every", h.select_every.to_string()),
        ("--select-episodes", h.select_episodes.to_string()),
        ("--wait-hold", h.wait_hold.to_string()),
        ("--n-step", h.n_step.to_string()),
        ("--select-seed", h.select_seed.to_string()),
    ];
    // Each option's block: from its line to the next option's.
    let block = |flag: &str| -> String {
        let start = help
            .find(&format!("      {flag} <"))
            .unwrap_or_else(|| panic!("{flag} not in\n{help}"));
        let rest = &help[start + flag.len() + 6..];
        let end = rest.find("\n      -").unwrap_or(rest.len());
        rest[..end].to_string()
    };
    for (flag, value) in &want {
        let b = block(flag);
        assert_eq!(b.matches("[default:").count(), 1, "{flag}: {b}");
        assert!(
            b.contains(&format!("[default: {value}]")),
            "{flag}: want {value} in {b}"
        );
    }
    // Every hyper-parameter of the library has its flag here.
    assert_eq!(
        want.len(),
        fmsched::learn::HYPER_KEYS.len(),
        "{:?}",
        fmsched::learn::HYPER_KEYS
    );
    // The demonstrator is described as what it is.
    assert!(block("--demo").contains("rollout"), "{}", block("--demo"));
}
