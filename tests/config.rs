//! Line YAML: the case study parses to the spec's numbers (section 8), every
//! semantic error is reported with its field path and value, all at once,
//! unknown fields and syntax errors are errors, the accepted variants work,
//! and no input panics.

mod support;

use fmsched::config::parse_line;
use fmsched::error::Issue;
use fmsched::line::Dest;
use fmsched::Error;
use proptest::prelude::*;
use support::*;

/// The issues of a YAML that must be semantically invalid.
fn issues(yaml: &str) -> Vec<Issue> {
    match parse_line(yaml, "bad.yaml") {
        Err(Error::Config { input, issues }) => {
            assert_eq!(input, "bad.yaml");
            assert!(!issues.is_empty());
            issues
        }
        Err(e) => panic!("expected semantic issues, got another error: {e}\n{yaml}"),
        Ok(_) => panic!("expected semantic issues, the line was accepted:\n{yaml}"),
    }
}

/// A non-finite number must be rejected naming where it is: serde-saphyr
/// already refuses `.nan` and `.inf` while parsing (a YAML error with line
/// and column and the value), otherwise the validator must name the field.
#[track_caller]
fn rejects_non_finite(yaml: &str, path: &str, shown: &str) {
    match parse_line(yaml, "bad.yaml") {
        Err(Error::Config { issues, .. }) => has(&issues, path, &[shown]),
        Err(Error::Yaml { message, .. }) => {
            let spelt = if shown == "NaN" { ".nan" } else { ".inf" };
            assert!(
                message.contains(spelt) && message.contains("line") && message.contains("column"),
                "{path}: {message}"
            );
        }
        Err(e) => panic!("{path}: unexpected error {e}"),
        Ok(_) => panic!("{path}: {shown} was accepted"),
    }
}

/// Assert that some issue has exactly `path` and a message containing every
/// one of `words` (the offending value, quoted as the message quotes it).
#[track_caller]
fn has(issues: &[Issue], path: &str, words: &[&str]) {
    let ok = issues
        .iter()
        .any(|i| i.path == path && words.iter().all(|w| i.message.contains(w)));
    assert!(
        ok,
        "no issue at {path:?} mentioning {words:?}; issues:\n{}",
        issues
            .iter()
            .map(|i| format!("  {i}"))
            .collect::<Vec<_>>()
            .join("\n")
    );
}

/// The case study as a builder, to mutate one field at a time.
fn case_def() -> LineDef {
    let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let mc = |n: &str, p: f64, b: f64, r: f64| MachineDef {
        name: n.into(),
        processing: Proc::All(p),
        load_s: 15.0,
        unload_s: 10.0,
        fail: Some((b, r)),
    };
    LineDef {
        name: "paper-case-study".into(),
        horizon_h: 8.0,
        travel_s: 5.0,
        robots: 2,
        start: Some(names(&["S1", "S1"])),
        machines: vec![
            mc("S1", 60.0, 16.0, 5.0),
            mc("S2", 55.0, 14.0, 3.0),
            mc("S3", 70.0, 22.0, 4.0),
            mc("S4", 65.0, 20.0, 4.0),
        ],
        buffers: (0..3)
            .map(|_| BufferDef {
                capacity: 25,
                initial: vec![],
            })
            .collect(),
        products: vec![
            ("P1".into(), names(&["S1", "S3", "S4"])),
            ("P2".into(), names(&["S1", "S2", "S4"])),
            ("P3".into(), names(&["S1", "S2", "S3", "S4"])),
        ],
        process: "poisson".into(),
        rate_per_h: 32.0,
        mix: vec![1.0, 1.0, 1.0],
        reward: Some((1.0, vec![1.0; 3], vec![0.0; 3])),
        bottleneck: None,
    }
}

#[test]
fn case_study_parses_to_the_spec_numbers() {
    let line = case_study();
    assert_eq!(line.name, "paper-case-study");
    assert_eq!(line.horizon_s, 8.0 * 3600.0);
    assert_eq!(line.travel_s, 5.0);
    assert_eq!(line.n_machines(), 4);
    assert_eq!(line.n_buffers(), 3);
    assert_eq!(line.n_products(), 3);
    assert_eq!(line.n_robots(), 2);
    assert_eq!(line.robot_start, vec![0, 0]);
    assert_eq!(line.n_actions(), 4 * (3 + 1) + 1);
    let tp = [60.0, 55.0, 70.0, 65.0];
    let mtbf_min = [16.0, 14.0, 22.0, 20.0];
    let mttr_min = [5.0, 3.0, 4.0, 4.0];
    let routes: [&[usize]; 3] = [&[0, 2, 3], &[0, 1, 3], &[0, 1, 2, 3]];
    for (j, mc) in line.machines.iter().enumerate() {
        assert_eq!(mc.name, format!("S{}", j + 1));
        assert_eq!(mc.load_s, 15.0);
        assert_eq!(mc.unload_s, 10.0);
        assert_eq!(mc.mtbf_s, Some(mtbf_min[j] * 60.0));
        assert_eq!(mc.mttr_s, mttr_min[j] * 60.0);
        let e = mtbf_min[j] / (mtbf_min[j] + mttr_min[j]);
        assert!((mc.efficiency() - e).abs() < 1e-15);
        for (l, route) in routes.iter().enumerate() {
            let routed = route.contains(&j);
            assert_eq!(line.routed(l, j), routed, "type {l} machine {j}");
            if routed {
                assert_eq!(mc.processing_s[l], tp[j]);
                assert_eq!(line.cycle_time(j, l), tp[j] + 25.0);
            }
        }
    }
    for (l, p) in line.products.iter().enumerate() {
        assert_eq!(p.name, format!("P{}", l + 1));
        assert_eq!(p.route, routes[l]);
    }
    // Route successors: P1 leaves S1 for S3, so into B_2 (index 1).
    assert_eq!(line.dest(0, 0), Dest::Buffer(1));
    assert_eq!(line.dest(1, 0), Dest::Buffer(0));
    assert_eq!(line.dest(1, 1), Dest::Buffer(2));
    assert_eq!(line.dest(2, 2), Dest::Buffer(2));
    for l in 0..3 {
        assert_eq!(line.dest(l, 3), Dest::Sink);
    }
    for b in &line.buffers {
        assert_eq!(b.capacity, 25);
        assert_eq!(b.initial, vec![0, 0, 0]);
    }
    assert_eq!(line.demand.rate_per_h, 32.0);
    for &x in &line.demand.mix {
        assert!((x - 1.0 / 3.0).abs() < 1e-15);
    }
    // About 85 per type per shift (docs/model.md §8): 32 * 8 / 3.
    assert!((line.demand.expected(0, line.horizon_s) - 256.0 / 3.0).abs() < 1e-9);
    assert_eq!(line.reward.ppl, 1.0);
    assert_eq!(line.reward.delay, vec![1.0; 3]);
    assert_eq!(line.reward.surfeit, vec![0.0; 3]);
    // S_sc by highest load rho_j = share * CT_j / e_j (docs/model.md §4):
    // S1 1 * 85 * 21/16 = 111.6, S2 2/3 * 80 * 17/14 = 64.8,
    // S3 2/3 * 95 * 26/22 = 74.8, S4 1 * 90 * 24/20 = 108: S1, not the
    // machine of highest cycle time (S3).
    assert!((line.load(0) - 85.0 * 21.0 / 16.0).abs() < 1e-9);
    assert!((line.load(2) - 2.0 / 3.0 * 95.0 * 26.0 / 22.0).abs() < 1e-9);
    assert_eq!(line.bottleneck, 0);
    assert_eq!(line.ct_sc(), 85.0);
    assert_eq!(line.ppl_unit_s(), 90.0);
    // The builder reproduces the file.
    assert_eq!(*case_def().build(), *line);
}

#[test]
fn each_semantic_error_names_its_field_and_value() {
    // Route not from the first machine.
    let mut d = case_def();
    d.products[0].1 = vec!["S2".into(), "S3".into(), "S4".into()];
    has(&issues(&d.to_yaml()), "products[0].route", &["S1", "S2"]);
    // Route not to the last machine.
    let mut d = case_def();
    d.products[1].1 = vec!["S1".into(), "S2".into()];
    has(&issues(&d.to_yaml()), "products[1].route", &["S4", "S2"]);
    // Route out of order.
    let mut d = case_def();
    d.products[2].1 = vec!["S1".into(), "S3".into(), "S2".into(), "S4".into()];
    has(&issues(&d.to_yaml()), "products[2].route[2]", &["S2", "S3"]);
    // A machine twice on a route is not "in increasing position" either.
    let mut d = case_def();
    d.products[2].1 = vec!["S1".into(), "S2".into(), "S2".into(), "S4".into()];
    has(&issues(&d.to_yaml()), "products[2].route[2]", &["S2"]);
    // Unknown machine on a route.
    let mut d = case_def();
    d.products[0].1[1] = "S9".into();
    has(&issues(&d.to_yaml()), "products[0].route[1]", &["S9"]);
    // Machine on no route.
    let mut d = case_def();
    d.products[0].1 = vec!["S1".into(), "S4".into()];
    d.products[2].1 = vec!["S1".into(), "S2".into(), "S4".into()];
    has(&issues(&d.to_yaml()), "machines[2]", &["S3"]);
    // Wrong number of buffers.
    let mut d = case_def();
    d.buffers.pop();
    has(&issues(&d.to_yaml()), "buffers", &["3", "2"]);
    // Wrong number of mix entries.
    let mut d = case_def();
    d.mix = vec![1.0, 1.0];
    has(&issues(&d.to_yaml()), "demand.mix", &["3", "2"]);
    // Wrong number of reward entries.
    let mut d = case_def();
    d.reward = Some((1.0, vec![1.0; 4], vec![0.0; 3]));
    has(&issues(&d.to_yaml()), "reward.delay", &["3", "4"]);
    let mut d = case_def();
    d.reward = Some((1.0, vec![1.0; 3], vec![0.0; 1]));
    has(&issues(&d.to_yaml()), "reward.surfeit", &["3", "1"]);
    // Non-positive and non-finite times.
    for (bad, shown) in [
        (0.0, "0"),
        (-5.0, "-5"),
        (f64::NAN, "NaN"),
        (f64::INFINITY, "inf"),
    ] {
        let check = |d: &LineDef, path: &str| {
            if bad.is_finite() {
                has(&issues(&d.to_yaml()), path, &[shown]);
            } else {
                rejects_non_finite(&d.to_yaml(), path, shown);
            }
        };
        let mut d = case_def();
        d.machines[1].processing = Proc::All(bad);
        check(&d, "machines[1].processing_s");
        let mut d = case_def();
        d.machines[1].processing = Proc::PerType(vec![("P2".into(), 5.0), ("P3".into(), bad)]);
        check(&d, "machines[1].processing_s.P3");
        let mut d = case_def();
        d.machines[2].load_s = bad;
        check(&d, "machines[2].load_s");
        let mut d = case_def();
        d.machines[3].unload_s = bad;
        check(&d, "machines[3].unload_s");
        let mut d = case_def();
        d.machines[0].fail = Some((bad, 5.0));
        check(&d, "machines[0].mtbf_min");
        let mut d = case_def();
        d.machines[0].fail = Some((16.0, bad));
        check(&d, "machines[0].mttr_min");
        let mut d = case_def();
        d.horizon_h = bad;
        check(&d, "horizon_h");
        let mut d = case_def();
        d.rate_per_h = bad;
        check(&d, "demand.rate_per_h");
    }
    for (bad, shown) in [(-1.0, "-1"), (f64::NAN, "NaN"), (f64::INFINITY, "inf")] {
        let check = |d: &LineDef, path: &str| {
            if bad.is_finite() {
                has(&issues(&d.to_yaml()), path, &[shown]);
            } else {
                rejects_non_finite(&d.to_yaml(), path, shown);
            }
        };
        let mut d = case_def();
        d.travel_s = bad;
        check(&d, "travel_s");
        let mut d = case_def();
        d.mix[1] = bad;
        check(&d, "demand.mix[1]");
        let mut d = case_def();
        d.reward = Some((bad, vec![1.0; 3], vec![0.0; 3]));
        if !bad.is_finite() {
            check(&d, "reward.ppl");
        }
    }
    // Zero robots, zero capacity.
    let mut d = case_def();
    d.robots = 0;
    d.start = None;
    has(&issues(&d.to_yaml()), "robots.count", &["0"]);
    let mut d = case_def();
    d.buffers[1].capacity = 0;
    has(&issues(&d.to_yaml()), "buffers[1].capacity", &["0"]);
    // Duplicate names.
    let mut d = case_def();
    d.machines[2].name = "S2".into();
    d.products[0].1[1] = "S2".into(); // keep the routes meaningful
    has(&issues(&d.to_yaml()), "machines[2].name", &["S2"]);
    let mut d = case_def();
    d.products[2].0 = "P1".into();
    has(&issues(&d.to_yaml()), "products[2].name", &["P1"]);
    // Initial parts that cannot be in that buffer: B_1 stands in front of
    // S2, which is not on P1's route.
    let mut d = case_def();
    d.buffers[0].initial = vec![("P1".into(), 2)];
    has(
        &issues(&d.to_yaml()),
        "buffers[0].initial.P1",
        &["P1", "S2"],
    );
    // ... of an unknown type, and more than fit.
    let mut d = case_def();
    d.buffers[0].initial = vec![("P7".into(), 2)];
    has(&issues(&d.to_yaml()), "buffers[0].initial.P7", &["P7"]);
    let mut d = case_def();
    d.buffers[0].initial = vec![("P2".into(), 20), ("P3".into(), 6)];
    has(&issues(&d.to_yaml()), "buffers[0].initial", &["26", "25"]);
    // Per-type processing_s missing a routed type (S2 serves P2 and P3).
    let mut d = case_def();
    d.machines[1].processing = Proc::PerType(vec![("P2".into(), 50.0)]);
    has(&issues(&d.to_yaml()), "machines[1].processing_s", &["P3"]);
    // ... naming a type not routed through it, or unknown.
    let mut d = case_def();
    d.machines[1].processing = Proc::PerType(vec![
        ("P1".into(), 5.0),
        ("P2".into(), 5.0),
        ("P3".into(), 5.0),
    ]);
    has(
        &issues(&d.to_yaml()),
        "machines[1].processing_s.P1",
        &["P1", "S2"],
    );
    let mut d = case_def();
    d.machines[1].processing = Proc::PerType(vec![
        ("P2".into(), 5.0),
        ("P3".into(), -2.0),
        ("Q".into(), 1.0),
    ]);
    let is = issues(&d.to_yaml());
    has(&is, "machines[1].processing_s.P3", &["-2"]);
    has(&is, "machines[1].processing_s.Q", &["Q"]);
    // mtbf without mttr and the other way round.
    let yaml = case_def().to_yaml().replace(", mttr_min: 3.0", "");
    has(&issues(&yaml), "machines[1].mttr_min", &["mtbf_min"]);
    let yaml = case_def().to_yaml().replace("mtbf_min: 22.0, ", "");
    has(&issues(&yaml), "machines[2].mtbf_min", &["mttr_min"]);
    // Unknown bottleneck.
    let mut d = case_def();
    d.bottleneck = Some("S5".into());
    has(&issues(&d.to_yaml()), "bottleneck", &["S5"]);
    // Robots starting at an unknown machine, or too few start entries.
    let mut d = case_def();
    d.start = Some(vec!["S1".into(), "X".into()]);
    has(&issues(&d.to_yaml()), "robots.start[1]", &["X"]);
    let mut d = case_def();
    d.start = Some(vec!["S1".into()]);
    has(&issues(&d.to_yaml()), "robots.start", &["2", "1"]);
    // No mix share > 0.
    let mut d = case_def();
    d.mix = vec![0.0; 3];
    has(&issues(&d.to_yaml()), "demand.mix", &[]);
}

#[test]
fn a_machine_field_names_the_machine_too() {
    // machines[3] is S4: the message says so, the path stays the field's.
    let mut d = case_def();
    d.machines[3].load_s = -5.0;
    d.machines[3].fail = Some((20.0, -1.0));
    let is = issues(&d.to_yaml());
    has(&is, "machines[3].load_s", &["-5", "(machine \"S4\")"]);
    has(&is, "machines[3].mttr_min", &["-1", "(machine \"S4\")"]);
    let text = Error::Config {
        input: "bad.yaml".into(),
        issues: is,
    }
    .to_string();
    assert!(
        text.contains("machines[3].load_s: must be a finite number > 0, got -5 (machine \"S4\")"),
        "{text}"
    );
    // A message that already names it does not say it twice.
    let mut d = case_def();
    d.machines[2].processing = Proc::PerType(vec![("P1".into(), 50.0), ("P2".into(), 5.0)]);
    let is = issues(&d.to_yaml());
    let i = is
        .iter()
        .find(|i| i.path == "machines[2].processing_s.P2")
        .expect("P2 is not routed through S3");
    assert_eq!(i.message.matches("\"S3\"").count(), 1, "{i}");
}

#[test]
fn all_errors_of_one_file_are_reported_at_once() {
    let mut d = case_def();
    d.products[0].1[1] = "S9".into();
    d.machines[1].load_s = -1.0;
    d.buffers[2].capacity = 0;
    d.robots = 0;
    d.start = None;
    d.mix = vec![1.0];
    d.bottleneck = Some("S0".into());
    d.machines[3].name = "S1".into();
    let is = issues(&d.to_yaml());
    has(&is, "products[0].route[1]", &["S9"]);
    has(&is, "machines[1].load_s", &["-1"]);
    has(&is, "buffers[2].capacity", &["0"]);
    has(&is, "robots.count", &["0"]);
    has(&is, "demand.mix", &["1"]);
    has(&is, "bottleneck", &["S0"]);
    has(&is, "machines[3].name", &["S1"]);
    // The error's text lists them all, one per line.
    let text = parse_line(&d.to_yaml(), "bad.yaml")
        .unwrap_err()
        .to_string();
    assert!(text.starts_with("bad.yaml"), "{text}");
    for i in &is {
        assert!(text.contains(&i.to_string()), "{text} lacks {i}");
    }
}

fn yaml_error(yaml: &str) -> String {
    match parse_line(yaml, "in.yaml") {
        Err(Error::Yaml { input, message }) => {
            assert_eq!(input, "in.yaml");
            message
        }
        Err(e) => panic!("expected a YAML error, got {e}"),
        Ok(_) => panic!("expected a YAML error, the line was accepted:\n{yaml}"),
    }
}

#[test]
fn unknown_fields_are_errors() {
    let base = case_study_yaml();
    for (from, to, field) in [
        ("travel_s: 5", "travel_s: 5\ncolour: red", "colour"),
        ("mttr_min: 5}", "mttr_min: 5, speed: 3}", "speed"),
        ("{capacity: 25}", "{capacity: 25, size: 3}", "size"),
        (
            "route: [S1, S3, S4]}",
            "route: [S1, S3, S4], priority: 1}",
            "priority",
        ),
        ("rate_per_h: 32", "rate_per_h: 32, rate: 4", "rate"),
        ("start: [S1, S1]", "start: [S1, S1], speed: 2", "speed"),
        (
            "surfeit: [0, 0, 0]",
            "surfeit: [0, 0, 0], bonus: 1",
            "bonus",
        ),
    ] {
        assert!(base.contains(from), "{from}");
        let msg = yaml_error(&base.replacen(from, to, 1));
        assert!(msg.contains(field), "{field}: {msg}");
    }
    // A misspelt required field is an unknown one (and the real one is missing).
    let msg = yaml_error(&base.replacen("horizon_h", "horizon_hours", 1));
    assert!(
        msg.contains("horizon_hours") || msg.contains("horizon_h"),
        "{msg}"
    );
}

#[test]
fn yaml_syntax_error_names_line_and_column() {
    let base = case_study_yaml();
    let line_of = |needle: &str| base.lines().position(|l| l.contains(needle)).unwrap() + 1;
    // An unclosed flow mapping on the robots line: the parser notices at
    // the start of the next line.
    let yaml = base.replacen("[S1, S1]}", "[S1, S1]", 1);
    let msg = yaml_error(&yaml);
    let want = format!("line {}, column 1", line_of("robots:") + 1);
    assert!(msg.contains(&want), "{msg} (want {want})");
    // A value of the wrong type, at its own position.
    let msg = yaml_error(&base.replacen("horizon_h: 8", "horizon_h: eight", 1));
    let want = format!("line {}, column 12", line_of("horizon_h"));
    assert!(msg.contains(&want), "{msg} (want {want})");
    // A tab in the indentation.
    let yaml = base.replacen(
        "  - {capacity: 25}\n",
        "  - {capacity: 25}\n\t- {capacity: 25}\n",
        1,
    );
    let msg = yaml_error(&yaml);
    let want = format!("line {}, column", line_of("{capacity: 25}") + 1);
    assert!(msg.contains(&want), "{msg} (want {want})");
    // A tab indenting the line after a plain scalar: the scanner notices
    // while reading the scalar and reports where the scalar began (line 2);
    // the message names the tab's own line and column (line 3, column 1).
    let yaml = base.replacen(
        "name: paper-case-study\n",
        "name: paper-case-study\n\thorizon_h: 8\n",
        1,
    );
    let tab_line = line_of("name: paper-case-study") + 1;
    let msg = yaml_error(&yaml);
    let want = format!("found a tab at line {tab_line}, column 1");
    assert!(msg.contains(&want), "{msg} (want {want})");
    // Deeper in the file, after spaces of indentation.
    let yaml = base.replacen(
        "demand: {process: poisson, rate_per_h: 32, mix: [1, 1, 1]}",
        "demand:\n  process: poisson\n \t rate_per_h: 32\n  mix: [1, 1, 1]",
        1,
    );
    let msg = yaml_error(&yaml);
    let want = format!("found a tab at line {}, column 2", line_of("demand:") + 2);
    assert!(msg.contains(&want), "{msg} (want {want})");
    // An unknown field, with its line.
    let msg = yaml_error(&base.replacen("travel_s: 5", "travel_s: 5\ncolour: red", 1));
    let want = format!("line {}", line_of("travel_s") + 1);
    assert!(
        msg.contains("colour") && msg.contains(&want),
        "{msg} (want {want})"
    );
    // Not YAML at all.
    let msg = yaml_error("name: x\nhorizon_h: [1\n");
    assert!(msg.contains("line") && msg.contains("column"), "{msg}");
}

#[test]
fn accepted_variants() {
    // processing_s per type, initial parts, a machine that never fails,
    // a named bottleneck, no reward section, no robots.start.
    let mut d = case_def();
    d.machines[2].processing = Proc::PerType(vec![("P1".into(), 50.0), ("P3".into(), 80.0)]);
    d.buffers[0].initial = vec![("P2".into(), 3), ("P3".into(), 1)];
    d.buffers[1].initial = vec![("P1".into(), 2)];
    d.buffers[2].initial = vec![("P1".into(), 1), ("P2".into(), 1), ("P3".into(), 1)];
    d.machines[1].fail = None;
    d.bottleneck = Some("S3".into());
    d.reward = None;
    d.start = None;
    d.robots = 3;
    let line = d.build();
    assert_eq!(line.machines[2].processing_s, vec![50.0, 0.0, 80.0]);
    assert_eq!(line.cycle_time(2, 0), 75.0);
    assert_eq!(line.cycle_time(2, 2), 105.0);
    assert_eq!(line.buffers[0].initial, vec![0, 3, 1]);
    assert_eq!(line.buffers[1].initial, vec![2, 0, 0]);
    assert_eq!(line.buffers[2].initial, vec![1, 1, 1]);
    // I_jl: type-l parts that start in a buffer past j.
    assert_eq!(line.initial_past(0, 0), 3);
    assert_eq!(line.initial_past(1, 1), 1);
    assert_eq!(line.initial_past(3, 0), 0);
    assert_eq!(line.machines[1].mtbf_s, None);
    assert_eq!(line.machines[1].efficiency(), 1.0);
    assert_eq!(line.bottleneck, 2);
    assert_eq!(line.reward.ppl, 1.0);
    assert_eq!(line.reward.delay, vec![1.0; 3]);
    assert_eq!(line.reward.surfeit, vec![0.0; 3]);
    assert_eq!(line.robot_start, vec![0, 0, 0]);
    // Mix-weighted CT_sc of S3 (P1 and P3 equally): (75 + 105) / 2.
    assert_eq!(line.ct_sc(), 90.0);
    // The simulator starts with the initial parts in the buffers.
    let sim = fmsched::Sim::new(line.clone(), 1);
    assert_eq!(sim.buffer_contents(0), &[0, 3, 1]);
    sim.check_invariants().unwrap();

    // A machine without failures never goes down.
    let mut d = case_def();
    for m in d.machines.iter_mut() {
        m.fail = None;
    }
    let line = d.build();
    let mut sim = fmsched::Sim::new(line, 3);
    let mut rule = fmsched::Rule::new(fmsched::RuleKind::FcfsBacklog);
    fmsched::eval::run_episode(&mut sim, &mut rule, 3, &mut Vec::new()).unwrap();
    let m = sim.metrics();
    assert_eq!(m.downtime_s, vec![0.0; 4]);
    assert!(m.machines.iter().all(|t| t.down == 0.0));

    // Reward given with only some fields: the others default.
    let yaml = case_def()
        .to_yaml()
        .lines()
        .map(|l| {
            if l.starts_with("reward:") {
                "reward: {delay: [2, 1, 1]}".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let line = parse_line(&yaml, "r").unwrap();
    assert_eq!(line.reward.ppl, 1.0);
    assert_eq!(line.reward.delay, vec![2.0, 1.0, 1.0]);
    assert_eq!(line.reward.surfeit, vec![0.0; 3]);

    // Deterministic demand, travel 0 and a one-machine line (no buffers).
    let mut d = LineDef::serial(&[(5.0, 50.0, 5.0)], 1, 1);
    d.buffers.clear();
    let line = d.build();
    assert_eq!(line.n_buffers(), 0);
    assert_eq!(line.travel_s, 0.0);
    assert_eq!(line.n_actions(), 3);
    // ... also when `buffers` is left out altogether.
    let yaml = d.to_yaml().replace("buffers: []\n", "");
    assert_eq!(parse_line(&yaml, "x").unwrap(), *line);
}

/// A horizon that is finite in the file but infinite in seconds
/// (`horizon_h * 3600` overflows) must be rejected: an infinite shift never
/// ends, so `run_episode` on it would not return.
#[test]
fn huge_values_do_not_become_infinite() {
    let mut d = case_def();
    d.horizon_h = 1e306;
    match parse_line(&d.to_yaml(), "x") {
        Err(_) => {}
        Ok(line) => assert!(
            line.horizon_s.is_finite(),
            "horizon_h 1e306 was accepted as an infinite shift"
        ),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, .. ProptestConfig::default() })]

    /// Arbitrary bytes (as lossy UTF-8) never panic the parser.
    #[test]
    fn arbitrary_input_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let text = String::from_utf8_lossy(&bytes);
        let _ = parse_line(&text, "fuzz");
    }

    /// Random edits of the case study (delete, duplicate, replace a span,
    /// insert YAML-ish tokens) never panic; the result is Ok or Err.
    #[test]
    fn mutated_case_study_never_panics(
        edits in proptest::collection::vec((0usize..4, any::<prop::sample::Index>(), 0usize..40, 0usize..TOKENS.len()), 1..6)
    ) {
        let mut text = case_study_yaml().into_bytes();
        for (kind, at, len, tok) in edits {
            let i = at.index(text.len() + 1);
            let j = (i + len).min(text.len());
            match kind {
                0 => { text.drain(i..j); }
                1 => { let span = text[i..j].to_vec(); text.splice(i..i, span); }
                2 => { text.splice(i..j, TOKENS[tok].bytes()); }
                _ => { text.splice(i..i, TOKENS[tok].bytes()); }
            }
        }
        let text = String::from_utf8_lossy(&text);
        match parse_line(&text, "fuzz") {
            Ok(line) => {
                // Whatever is accepted must be a usable line.
                let mut sim = fmsched::Sim::new(std::sync::Arc::new(line), 0);
                prop_assert!(sim.check_invariants().is_ok());
                sim.advance();
            }
            Err(e) => { let _ = e.to_string(); }
        }
    }
}

const TOKENS: &[&str] = &[
    "{",
    "}",
    "[",
    "]",
    ":",
    ",",
    "-",
    "\n",
    "  ",
    "\t",
    "&a ",
    "*a",
    "!!str ",
    "?",
    "'",
    "\"",
    "0",
    "-1",
    "1e400",
    ".nan",
    ".inf",
    "null",
    "~",
    "S9",
    "P1",
    "|",
    ">",
    "#",
    "%YAML 1.2\n",
    "---\n",
    "...\n",
    "<<: *a",
    "4294967296",
    "0x10",
    "1_000",
    "\u{feff}",
    "é",
];
