//! The C ABI from C and C++: builds the library's cdylib and staticlib (the
//! same profile and features as this test), compiles the example programs
//! and `tests/c/abi_checks.c` with `-Wall -Wextra -Werror -pedantic`, runs
//! them, checks their output against the Rust API on the same seeds, and
//! runs the C programs under valgrind (skipped, with a notice, when valgrind
//! is not installed).

use fmsched::policy::neural::{random_policy, write_policy, ActorKind, NeuralPolicy};
use fmsched::{config, eval, Line, ObsLayout, Sim};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Arc, OnceLock};

const C_FLAGS: &[&str] = &["-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic"];
const CXX_FLAGS: &[&str] = &["-std=c++17", "-Wall", "-Wextra", "-Werror", "-pedantic"];

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn case_study() -> PathBuf {
    root().join("examples/lines/paper-case-study.yaml")
}

fn cc() -> String {
    std::env::var("CC").unwrap_or_else(|_| "cc".into())
}

fn cxx() -> String {
    std::env::var("CXX").unwrap_or_else(|_| "c++".into())
}

/// `target/<profile>`, where this test binary's `deps/` directory is.
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test's path");
    exe.parent()
        .and_then(Path::parent)
        .expect("the test runs from target/<profile>/deps")
        .to_path_buf()
}

/// A scratch directory of this test process, `target/c-abi/<pid>`; those
/// of processes that have ended are removed first.
fn work_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let base = profile_dir().parent().expect("target dir").join("c-abi");
        if let Ok(entries) = std::fs::read_dir(&base) {
            for e in entries.flatten() {
                let name = e.file_name();
                let stale = name
                    .to_str()
                    .and_then(|s| s.parse::<u32>().ok())
                    .is_some_and(|pid| !Path::new(&format!("/proc/{pid}")).exists());
                if stale {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let d = base.join(std::process::id().to_string());
        std::fs::create_dir_all(&d).expect("create the scratch directory");
        d
    })
}

fn show(out: &Output) -> String {
    format!(
        "status {:?}\n--- stdout\n{}\n--- stderr\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    assert!(out.status.success(), "{cmd:?} failed: {}", show(&out));
    String::from_utf8(out.stdout).expect("UTF-8 output")
}

/// Build the library (cdylib and staticlib) with the profile and features
/// of this test and copy both into a private directory, so that builds by
/// other processes in the same target directory cannot swap them under us.
fn lib_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let profile_dir = profile_dir();
        let target_dir = profile_dir.parent().expect("target dir");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| env!("CARGO").to_string());
        // The library as this very test binary's build made it: the same
        // command (`cargo test`, so dev-dependencies take part in feature
        // resolution), features and profile, so that cargo finds every unit
        // fresh and only checks it. A `cargo build --lib` here resolved the
        // dependencies' features without the dev-dependencies and rebuilt a
        // large part of the tree (12 minutes of a CI run).
        let features: Vec<&str> = [
            ("train", cfg!(feature = "train")),
            ("cli", cfg!(feature = "cli")),
            ("avx512", cfg!(feature = "avx512")),
        ]
        .into_iter()
        .filter_map(|(name, on)| on.then_some(name))
        .collect();
        let mut cmd = Command::new(cargo);
        cmd.current_dir(root())
            .args([
                "test",
                "--no-run",
                "--test",
                "c_abi",
                "--no-default-features",
            ])
            .arg("--target-dir")
            .arg(target_dir);
        if !features.is_empty() {
            cmd.arg("--features").arg(features.join(","));
        }
        match profile_dir.file_name().and_then(|s| s.to_str()) {
            // `cargo test` builds with the test profile into target/debug.
            Some("debug") => {}
            Some("release") => {
                cmd.arg("--release");
            }
            Some(other) => {
                cmd.args(["--profile", other]);
            }
            None => panic!("no profile directory in {}", profile_dir.display()),
        };
        cmd.arg("--message-format=json");
        // Cargo names the library's files (`deps/libfmsched.so`, `.a`: a
        // test build does not copy them up to `target/<profile>`).
        let out = run_ok(&mut cmd);
        let files: Vec<PathBuf> = out
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter(|m| {
                m["reason"] == "compiler-artifact"
                    && m["target"]["name"] == "fmsched"
                    && m["profile"]["test"] == false
                    && m["target"]["kind"]
                        .as_array()
                        .is_some_and(|k| k.iter().any(|k| k == "cdylib"))
            })
            .flat_map(|m| {
                m["filenames"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .filter_map(|f| f.as_str().map(PathBuf::from))
                    .collect::<Vec<_>>()
            })
            .collect();
        let dir = work_dir().join("lib");
        std::fs::create_dir_all(&dir).unwrap();
        for name in ["libfmsched.so", "libfmsched.a"] {
            let src = files
                .iter()
                .find(|f| f.file_name().is_some_and(|n| n == name))
                .unwrap_or_else(|| panic!("cargo built no {name}: {files:?}"));
            std::fs::copy(src, dir.join(name))
                .unwrap_or_else(|e| panic!("copy {}: {e}", src.display()));
        }
        // What an install does (docs/c-abi.md): the file under its SONAME,
        // which programs linked with -lfmsched load at run time.
        install_soname(&dir);
        dir
    })
}

/// The SONAME of the shared library (`docs/c-abi.md`).
fn soname() -> String {
    format!("libfmsched.so.{}", fmsched::ffi::FMS_ABI_VERSION)
}

/// Make `dir/libfmsched.so.N` a link to `dir/libfmsched.so`.
fn install_soname(dir: &Path) {
    let link = dir.join(soname());
    let _ = std::fs::remove_file(&link);
    std::os::unix::fs::symlink("libfmsched.so", &link)
        .unwrap_or_else(|e| panic!("symlink {}: {e}", link.display()));
}

/// The policy the programs use: the shipped one when it exists, else a
/// random one written with the Rust API (the programs cannot tell).
fn policy_path() -> &'static Path {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| {
        let shipped = root().join("examples/policies/paper-case-study.safetensors");
        if shipped.exists() {
            return shipped;
        }
        let line = config::load_line(case_study()).unwrap();
        let (meta, tensors) = random_policy(
            &line,
            "modified-maddpg",
            ActorKind::PerRobot,
            ObsLayout::Extended,
            &[64, 64],
            7,
        );
        let p = work_dir().join("fixture.safetensors");
        write_policy(&p, &meta, &tensors).unwrap();
        p
    })
}

/// Compile `src` (relative to the crate) into `name`, linked against the
/// shared library with an rpath to it.
fn build(src: &str, name: &str) -> PathBuf {
    let exe = work_dir().join(name);
    let lib = lib_dir();
    let cpp = src.ends_with(".cpp");
    let mut cmd = Command::new(if cpp { cxx() } else { cc() });
    cmd.args(if cpp { CXX_FLAGS } else { C_FLAGS })
        .arg("-pthread")
        .arg(format!("-I{}", root().join("include").display()))
        .arg(format!("-I{}", root().join("bindings/cpp").display()))
        .arg(root().join(src))
        .arg(format!("-L{}", lib.display()))
        .arg("-lfmsched")
        .arg(format!("-Wl,-rpath,{}", lib.display()))
        .arg("-o")
        .arg(&exe);
    run_ok(&mut cmd);
    exe
}

/// `key v1 v2 ...` lines of a program's output.
fn field(out: &str, key: &str) -> Vec<f64> {
    let line = out
        .lines()
        .find(|l| l.split_whitespace().next() == Some(key))
        .unwrap_or_else(|| panic!("no `{key}` line in:\n{out}"));
    line.split_whitespace()
        .skip(1)
        .map(|v| {
            v.parse::<f64>()
                .unwrap_or_else(|e| panic!("`{key}`: {v:?}: {e}"))
        })
        .collect()
}

fn decisions_line(out: &str) -> (u64, u64, u64) {
    let l = out
        .lines()
        .find(|l| l.starts_with("decisions "))
        .unwrap_or_else(|| panic!("no decisions line in:\n{out}"));
    let v: Vec<u64> = l
        .split_whitespace()
        .skip(1)
        .step_by(2)
        .map(|x| x.parse().unwrap())
        .collect();
    (v[0], v[1], v[2])
}

fn rust_policy_episode(seed: u64) -> fmsched::EpisodeMetrics {
    let line = Arc::new(config::load_line(case_study()).unwrap());
    let mut policy = NeuralPolicy::load(policy_path()).unwrap();
    let mut sim = Sim::new(line, seed);
    let mut mask = Vec::new();
    eval::run_episode(&mut sim, &mut policy, seed, &mut mask).unwrap();
    sim.metrics()
}

#[test]
fn headers_compile_on_their_own() {
    let h = root().join("include/fmsched.h");
    let hpp = root().join("bindings/cpp/fmsched.hpp");
    let inc = format!("-I{}", root().join("include").display());
    run_ok(
        Command::new(cc())
            .args(C_FLAGS)
            .args(["-fsyntax-only", "-x", "c"])
            .arg(&h),
    );
    // Also as C89-compatible declarations would need stdint: C99 is enough.
    run_ok(
        Command::new(cc())
            .args(["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"])
            .args(["-fsyntax-only", "-x", "c"])
            .arg(&h),
    );
    run_ok(
        Command::new(cxx())
            .args(CXX_FLAGS)
            .args(["-fsyntax-only", "-x", "c++"])
            .arg(&h),
    );
    run_ok(
        Command::new(cxx())
            .args(CXX_FLAGS)
            .args(["-fsyntax-only", "-x", "c++"])
            .arg(&inc)
            .arg(&hpp),
    );
}

#[test]
fn gateway_c_answers_as_the_rust_api() {
    let exe = build("examples/c/gateway.c", "gateway");
    for seed in [1u64, 5] {
        let out = run_ok(
            Command::new(&exe)
                .arg(case_study())
                .arg(policy_path())
                .arg(seed.to_string()),
        );
        let (decisions, tasks, agree) = decisions_line(&out);
        assert_eq!(
            agree, decisions,
            "decide_state and decide_sim disagree:\n{out}"
        );
        assert!(tasks > 0 && tasks <= decisions, "{out}");
        let produced = field(&out, "produced");
        let production = field(&out, "production")[0];
        let satisfaction = field(&out, "satisfaction")[0];
        assert!(production > 0.0, "{out}");
        assert!((0.0..=1.0).contains(&satisfaction), "{out}");
        let m = rust_policy_episode(seed);
        assert_eq!(produced, m.produced, "seed {seed}:\n{out}");
        assert_eq!(field(&out, "demand"), m.demand, "seed {seed}");
        assert_eq!(decisions, m.decisions, "seed {seed}");
        assert!(
            (satisfaction - m.satisfaction).abs() < 1e-6,
            "{satisfaction} vs {}",
            m.satisfaction
        );
    }
}

#[test]
fn gateway_cpp_answers_as_the_c_gateway() {
    let c = build("examples/c/gateway.c", "gateway_for_cpp");
    let cpp = build("examples/cpp/gateway.cpp", "gateway_cpp");
    let args = |cmd: &mut Command| {
        cmd.arg(case_study()).arg(policy_path()).arg("3");
    };
    let mut a = Command::new(&c);
    args(&mut a);
    let mut b = Command::new(&cpp);
    args(&mut b);
    let (out_c, out_cpp) = (run_ok(&mut a), run_ok(&mut b));
    assert_eq!(out_c, out_cpp);
    assert!(field(&out_cpp, "production")[0] > 0.0);
}

#[test]
fn cpp_wrapper_throws_with_status_and_message() {
    let src = work_dir().join("throws.cpp");
    std::fs::write(
        &src,
        r#"#include "fmsched.hpp"
#include <cstdio>
#include <cstring>
#include <utility>
int main() {
    int ok = 0;
    try {
        fmsched::Line::from_yaml("name: x\nmachines: [\n");
    } catch (const fmsched::Error &e) {
        ok += e.status() == FMS_CONFIG_ERROR && std::strstr(e.what(), "line ") != nullptr;
    }
    try {
        fmsched::Policy::load("/nonexistent.safetensors");
    } catch (const fmsched::Error &e) {
        ok += e.status() == FMS_IO_ERROR;
    }
    auto line = fmsched::Line::from_file(CASE_STUDY);
    fmsched::Line moved = std::move(line);
    fmsched::Sim sim(moved, 1);
    try {
        sim.act(99, 0);
    } catch (const fmsched::Error &e) {
        ok += e.status() == FMS_INVALID_ARGUMENT && std::strstr(e.what(), "robot") != nullptr;
    }
    ok += !sim.metrics_json().empty() && sim.metrics_json().front() == '{';
    ok += sim.pending().size() > 0 && sim.observe(sim.pending()[0]).size() == moved.info().obs_len;
    ok += fmsched::abi_version() == FMS_ABI_VERSION;
    try {
        fmsched::Policy::rule(moved, "no-such-rule");
    } catch (const fmsched::Error &e) {
        ok += e.status() == FMS_INVALID_ARGUMENT && std::strstr(e.what(), "no-such-rule");
    }
    // A rule as a policy: a whole shift through the gateway calls, the same
    // as asking it on the sim robot by robot where the rule decides in
    // robot order (fcfs-backlog does).
    fmsched::Policy rule = fmsched::Policy::rule(moved, "fcfs-backlog");
    ok += rule.info().actor == 3;
    rule.reset(1);
    fmsched::Sim other(moved, 1);
    int agree = 1;
    while (!sim.done()) {
        std::vector<FmsAssignment> joint = rule.decide_epoch(moved, sim.plant_state());
        for (std::uint32_t r : other.pending()) {
            std::uint32_t a = rule.decide_sim(other, r);
            agree &= a == joint[r].action;
            other.act(r, a);
        }
        sim.act_epoch(joint);
        sim.advance();
        other.advance();
    }
    ok += agree && other.done() && sim.metrics_json() == other.metrics_json();
    fmsched::Policy planner = fmsched::Policy::rule(moved, "rollout:nearest:300:2");
    try {
        planner.decide_state(moved, sim.plant_state(), 0);
    } catch (const fmsched::Error &e) {
        ok += e.status() == FMS_UNSUPPORTED;
    }
    std::printf("%d\n", ok);
    return ok == 10 ? 0 : 1;
}
"#,
    )
    .unwrap();
    let exe = work_dir().join("throws");
    let lib = lib_dir();
    run_ok(
        Command::new(cxx())
            .args(CXX_FLAGS)
            .arg(format!("-DCASE_STUDY=\"{}\"", case_study().display()))
            .arg(format!("-I{}", root().join("include").display()))
            .arg(format!("-I{}", root().join("bindings/cpp").display()))
            .arg(&src)
            .arg(format!("-L{}", lib.display()))
            .arg("-lfmsched")
            .arg(format!("-Wl,-rpath,{}", lib.display()))
            .arg("-o")
            .arg(&exe),
    );
    assert_eq!(run_ok(&mut Command::new(&exe)).trim(), "10");
}

/// The C rule of `examples/c/simulate.c`, in Rust.
fn downstream_first(line: &Line, obs: &[f32], mask: &[bool]) -> usize {
    let (m, nl) = (line.n_machines(), line.n_products());
    let lp1 = nl + 1;
    let backlog = &obs[m + m * nl + 5 * m + (m - 1) * nl..];
    for j in (0..m).rev() {
        let row = &mask[j * lp1..(j + 1) * lp1];
        let mut best: Option<usize> = None;
        for l in 0..nl {
            if row[l] && best.is_none_or(|b| backlog[l] > backlog[b]) {
                best = Some(l);
            }
        }
        if let Some(l) = best {
            return j * lp1 + l;
        }
        if row[nl] {
            return j * lp1 + nl;
        }
    }
    line.n_actions() - 1
}

/// One trace event as `tests/c/trace_callback.c` prints it: time, kind,
/// then machine, robot, product, buffer, from, to, action, status (-1 where
/// the kind has none) and epoch.
type Row = (u64, String, [i64; 8], u64);

fn rust_row(e: &fmsched::sim::TraceEvent) -> Row {
    use fmsched::sim::TraceKind as K;
    let i = |x: usize| x as i64;
    // machine, robot, product, buffer, from, to, action, status
    let mut f = [-1i64; 8];
    let mut epoch = 0;
    match e.kind {
        K::Order { product } => f[2] = i(product),
        K::Failure { machine } | K::Repair { machine } => f[0] = i(machine),
        K::Decision {
            epoch: ep,
            robot,
            action,
            machine,
            load,
        } => {
            epoch = ep;
            f[1] = i(robot);
            f[6] = i(action);
            f[0] = machine.map_or(-1, i);
            f[2] = load.map_or(-1, i);
        }
        K::TravelStart { robot, from, to } => {
            f[1] = i(robot);
            f[4] = i(from);
            f[5] = i(to);
        }
        K::Arrival { robot, machine } | K::TaskEnd { robot, machine } => {
            f[1] = i(robot);
            f[0] = i(machine);
        }
        K::UnloadStart {
            machine,
            robot,
            product,
        }
        | K::UnloadEnd {
            machine,
            robot,
            product,
        }
        | K::LoadStart {
            machine,
            robot,
            product,
        }
        | K::LoadEnd {
            machine,
            robot,
            product,
        } => {
            f[0] = i(machine);
            f[1] = i(robot);
            f[2] = i(product);
        }
        K::ProcessingStart { machine, product } | K::ProcessingEnd { machine, product } => {
            f[0] = i(machine);
            f[2] = i(product);
        }
        K::IntoBuffer {
            buffer,
            product,
            from,
        } => {
            f[3] = i(buffer);
            f[2] = i(product);
            f[4] = i(from);
        }
        K::Produced { product, machine } => {
            f[2] = i(product);
            f[0] = i(machine);
        }
        K::Status { machine, status } => {
            f[0] = i(machine);
            f[7] = status as i64;
        }
        K::End => {}
    }
    (e.time_s.to_bits(), e.kind.name().to_string(), f, epoch)
}

/// The trace callback gets the Rust simulator's trace of the same episode,
/// event for event, through `fms_sim_act` and `fms_sim_act_epoch`, on two
/// lines and two seeds each; nothing before it is set or after it is
/// cleared.
#[test]
fn the_trace_callback_gets_the_simulators_trace() {
    use fmsched::Sim;
    use std::sync::Arc;
    let exe = build("tests/c/trace_callback.c", "trace_callback");
    let lines = [
        case_study(),
        root().join("examples/lines/ten-machines-six-robots.yaml"),
    ];
    for path in &lines {
        let line = Arc::new(fmsched::config::load_line(path).unwrap());
        for seed in [3u64, 8] {
            let out = run_ok(Command::new(&exe).arg(path).arg(seed.to_string()));
            let c: Vec<Row> = out
                .lines()
                .filter_map(|l| l.strip_prefix("event "))
                .map(|l| {
                    let w: Vec<&str> = l.split(' ').collect();
                    assert_eq!(w.len(), 11, "{l}");
                    let t: f64 = w[0].parse().unwrap();
                    let mut f = [0i64; 8];
                    for (k, x) in f.iter_mut().enumerate() {
                        *x = w[2 + k].parse().unwrap();
                    }
                    (t.to_bits(), w[1].to_string(), f, w[10].parse().unwrap())
                })
                .collect();
            let summary = field(&out, "events");
            assert_eq!(summary[0] as usize, c.len(), "{out}");
            // silent: nothing while no callback was set; small: every
            // event's struct_size covered the header's struct.
            assert_eq!(
                (field(&out, "silent")[0], field(&out, "small")[0]),
                (0.0, 0.0)
            );
            // The same episode in Rust.
            let mut sim = Sim::new(line.clone(), seed);
            sim.record_trace(true);
            sim.reset(seed);
            let wait = line.n_actions() - 1;
            let mut mask = vec![false; line.n_actions()];
            let mut epoch = 0u64;
            loop {
                let pending = sim.pending().to_vec();
                if epoch.is_multiple_of(2) {
                    for &r in &pending {
                        sim.action_mask(r as usize, &mut mask);
                        let a = mask.iter().position(|&m| m).unwrap();
                        sim.act(r as usize, a).unwrap();
                    }
                } else if let Some((&r0, rest)) = pending.split_first() {
                    sim.action_mask(r0 as usize, &mut mask);
                    let a = mask.iter().position(|&m| m).unwrap();
                    sim.act(r0 as usize, a).unwrap();
                    for &r in rest {
                        sim.act(r as usize, wait).unwrap();
                    }
                }
                let step = sim.advance();
                epoch += 1;
                if step.done {
                    break;
                }
            }
            assert_eq!(field(&out, "epochs")[0] as u64, epoch);
            let rust: Vec<Row> = sim.trace().iter().map(rust_row).collect();
            assert!(rust.len() > 100, "{}", rust.len());
            assert_eq!(c.len(), rust.len(), "{}, seed {seed}", path.display());
            for (k, (a, b)) in c.iter().zip(&rust).enumerate() {
                assert_eq!(a, b, "event {k} of {}, seed {seed}", path.display());
            }
            let kinds: std::collections::HashSet<&str> = c.iter().map(|r| r.1.as_str()).collect();
            for k in [
                "order",
                "decision",
                "travel_start",
                "load_end",
                "produced",
                "status",
                "end",
            ] {
                assert!(kinds.contains(k), "no {k} event");
            }
        }
    }
}

/// The C++ wrapper's `Sim::set_trace` gets the same events (counted per
/// kind), an exception from the callback is rethrown from the call, and
/// `Sim::set_event_budget` makes `advance` throw `FMS_EVENT_BUDGET`.
#[test]
fn cpp_sim_traces_and_bounds_events() {
    let src = work_dir().join("trace.cpp");
    std::fs::write(
        &src,
        r#"#include "fmsched.hpp"
#include <cstdio>
#include <map>
#include <stdexcept>
#include <string>
int main(int argc, char **argv) {
    if (argc < 3) return 2;
    auto line = fmsched::Line::from_file(argv[1]);
    std::uint64_t seed = std::stoull(argv[2]);
    fmsched::Sim sim(line, seed);
    std::map<std::string, long> kinds;
    long total = 0;
    sim.set_trace([&](const FmsTraceEvent &e) {
        ++kinds[fms_trace_kind_name(e.kind)];
        ++total;
    });
    sim.reset(seed);
    fmsched::Sim moved = std::move(sim);  // the callback survives a move
    while (!moved.done()) {
        for (std::uint32_t r : moved.pending()) {
            auto mask = moved.action_mask(r);
            std::uint32_t a = 0;
            while (!mask[a]) ++a;
            moved.act(r, a);
        }
        moved.advance();
    }
    for (const auto &k : kinds) std::printf("kind %s %ld\n", k.first.c_str(), k.second);
    std::printf("total %ld\n", total);
    bool rethrown = false;
    moved.set_trace([](const FmsTraceEvent &) { throw std::runtime_error("from the trace"); });
    try {
        moved.reset(seed);
    } catch (const std::runtime_error &e) {
        rethrown = std::string(e.what()) == "from the trace";
    }
    moved.set_trace({});
    moved.reset(seed);
    moved.set_event_budget(100);
    int budget = 0;
    try {
        while (!moved.done()) moved.advance();
    } catch (const fmsched::Error &e) {
        budget = e.status() == FMS_EVENT_BUDGET;
    }
    std::printf("rethrown %d\nbudget %d\n", rethrown, budget);
    return 0;
}
"#,
    )
    .unwrap();
    let exe = work_dir().join("trace_cpp");
    let lib = lib_dir();
    run_ok(
        Command::new(cxx())
            .args(CXX_FLAGS)
            .arg(format!("-I{}", root().join("include").display()))
            .arg(format!("-I{}", root().join("bindings/cpp").display()))
            .arg(&src)
            .arg(format!("-L{}", lib.display()))
            .arg("-lfmsched")
            .arg(format!("-Wl,-rpath,{}", lib.display()))
            .arg("-o")
            .arg(&exe),
    );
    let out = run_ok(Command::new(&exe).arg(case_study()).arg("4"));
    // The Rust simulator's trace of the same episode, counted per kind.
    let line = std::sync::Arc::new(fmsched::config::load_line(case_study()).unwrap());
    let mut sim = fmsched::Sim::new(line.clone(), 4);
    sim.record_trace(true);
    sim.reset(4);
    let mut mask = vec![false; line.n_actions()];
    while !sim.done() {
        for r in sim.pending().to_vec() {
            sim.action_mask(r as usize, &mut mask);
            let a = mask.iter().position(|&m| m).unwrap();
            sim.act(r as usize, a).unwrap();
        }
        sim.advance();
    }
    let mut kinds = std::collections::BTreeMap::<&str, usize>::new();
    for e in sim.trace() {
        *kinds.entry(e.kind.name()).or_default() += 1;
    }
    for (k, n) in &kinds {
        let got = out
            .lines()
            .find_map(|l| l.strip_prefix(&format!("kind {k} ")))
            .unwrap_or_else(|| panic!("no {k} events:\n{out}"));
        assert_eq!(got.parse::<usize>().unwrap(), *n, "{k}");
    }
    assert_eq!(field(&out, "total")[0] as usize, sim.trace().len());
    assert_eq!(field(&out, "rethrown")[0], 1.0, "{out}");
    assert_eq!(field(&out, "budget")[0], 1.0, "{out}");
}

/// Every dispatching rule, and the planner, as an `FmsPolicy` driving the
/// simulator through the C ABI as a gateway would (the sim's plant state to
/// `fms_policy_decide_epoch`, the joint assignment back with
/// `fms_sim_act_epoch`; the planner robot by robot with
/// `fms_policy_decide_sim`) gives the episode `fmsched simulate --policy`
/// gives, seed for seed: the same production, demand, rewards, PPL and
/// decisions. (`fms_sim_act_epoch` has every pending robot act, a wait
/// included; the simulator's own loop leaves the robots a
/// workcenter-initiated rule does not pick unasked, so for those rules the
/// CLI counts the episode's waits out of its decisions.)
#[cfg(feature = "cli")]
#[test]
fn every_rule_through_the_abi_gives_the_cli_episode() {
    use fmsched::RuleKind;
    let exe = build("tests/c/rule_episode.c", "rule_episode");
    let lines = [
        case_study(),
        root().join("examples/lines/ten-machines-six-robots.yaml"),
        root().join("examples/lines/coordination/line-001.yaml"),
    ];
    let mut specs: Vec<(String, bool)> = RuleKind::ALL
        .iter()
        .map(|k| (k.name().to_string(), k.workcenter_initiated()))
        .collect();
    specs.push(("rollout:nearest:300:2".into(), false));
    let mut compared = 0;
    for (i, line) in lines.iter().enumerate() {
        for (spec, workcenter) in &specs {
            // The planner simulates its look-ahead: one line is enough.
            if spec.starts_with("rollout") && i > 0 {
                continue;
            }
            for seed in [2u64, 9] {
                let out = run_ok(Command::new(&exe).arg(line).arg(spec).arg(seed.to_string()));
                let json = out
                    .lines()
                    .find_map(|l| l.strip_prefix("metrics "))
                    .unwrap_or_else(|| panic!("no metrics line:\n{out}"));
                let c: serde_json::Value = serde_json::from_str(json).expect("metrics JSON");
                let waits = field(&out, "waits")[0] as u64;
                let cli_out = run_ok(
                    Command::new(env!("CARGO_BIN_EXE_fmsched"))
                        .arg("simulate")
                        .arg(line)
                        .args(["--policy", spec, "-n", "1", "-t", "1", "--json"])
                        .args(["--no-progress", "--seed", &seed.to_string()]),
                );
                let cli: serde_json::Value = serde_json::from_str(&cli_out).expect("CLI JSON");
                let what = format!("{} {spec} seed {seed}", line.display());
                for key in ["produced", "demand", "satisfied"] {
                    assert_eq!(c[key], cli[key], "{what}: {key}");
                }
                for key in ["satisfaction", "ppl", "reward"] {
                    let (a, b) = (c[key].as_f64(), cli[key].as_f64());
                    assert!(a.is_some() && a == b, "{what}: {key}: {a:?} vs {b:?}");
                }
                let decisions = c["decisions"].as_u64().expect("decisions");
                let cli_decisions = cli["decisions"].as_f64().expect("decisions") as u64;
                let expected = if *workcenter {
                    decisions - waits
                } else {
                    decisions
                };
                assert_eq!(expected, cli_decisions, "{what}: decisions ({waits} waits)");
                assert!(decisions > 0, "{what}: no decisions");
                compared += 1;
            }
        }
    }
    assert_eq!(compared, 2 * (8 * 3 + 1));
}

/// The shared library's SONAME carries the ABI's major version, and a
/// program linked with `-lfmsched` asks for that name (so a library of
/// another ABI is never loaded in its place). Needs `readelf` (binutils);
/// skipped with a notice without it.
#[test]
fn shared_library_soname_carries_the_abi_version() {
    let Ok(out) = Command::new("readelf")
        .arg("-d")
        .arg(lib_dir().join("libfmsched.so"))
        .output()
    else {
        skipped(
            "shared_library_soname_carries_the_abi_version",
            "readelf (binutils) not found",
        );
        return;
    };
    let dynamic = String::from_utf8_lossy(&out.stdout);
    assert!(
        dynamic.contains(&format!("Library soname: [{}]", soname())),
        "{dynamic}"
    );
    let exe = build("examples/c/simulate.c", "simulate_soname");
    let out = Command::new("readelf")
        .arg("-d")
        .arg(&exe)
        .output()
        .unwrap();
    let dynamic = String::from_utf8_lossy(&out.stdout);
    assert!(
        dynamic.contains(&format!("Shared library: [{}]", soname())),
        "{dynamic}"
    );
}

#[test]
fn simulate_c_matches_the_same_rule_in_rust() {
    let exe = build("examples/c/simulate.c", "simulate");
    let seed = 4u64;
    let out = run_ok(Command::new(&exe).arg(case_study()).arg(seed.to_string()));
    let json = out
        .lines()
        .find_map(|l| l.strip_prefix("metrics "))
        .unwrap_or_else(|| panic!("no metrics line:\n{out}"));
    let c: serde_json::Value = serde_json::from_str(json).expect("the metrics are JSON");

    let line = Arc::new(config::load_line(case_study()).unwrap());
    let mut sim = Sim::new(line.clone(), seed);
    let mut obs = vec![0.0f32; ObsLayout::Extended.len(&line)];
    let mut mask = vec![false; line.n_actions()];
    while !sim.done() {
        for k in 0..sim.pending().len() {
            let r = sim.pending()[k] as usize;
            sim.observe(r, ObsLayout::Extended, &mut obs);
            sim.action_mask(r, &mut mask);
            sim.act(r, downstream_first(&line, &obs, &mask)).unwrap();
        }
        sim.advance();
    }
    let m = sim.metrics();
    let rust: serde_json::Value = serde_json::to_value(&m).unwrap();
    assert_eq!(c["line"], "paper-case-study");
    for key in [
        "seed",
        "produced",
        "demand",
        "satisfied",
        "decisions",
        "events",
    ] {
        assert_eq!(c[key], rust[key], "metrics field {key}");
    }
    // Sums of floats: equal up to rounding (the library under test may be
    // a later build of the same source than this test's own copy).
    for key in ["satisfaction", "reward", "ppl"] {
        let (a, b) = (c[key].as_f64().unwrap(), rust[key].as_f64().unwrap());
        assert!(
            (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
            "metrics field {key}: {a} vs {b}"
        );
    }
    assert_eq!(
        c["downtime_s"].as_array().map(Vec::len),
        Some(line.n_machines())
    );
    assert!(field(&out, "production")[0] > 0.0);
    let s = field(&out, "satisfaction")[0];
    assert!((s - m.satisfaction).abs() < 1e-6 && (0.0..=1.0).contains(&s));
}

/// The system libraries a program linked with `libfmsched.a` needs (what
/// `fmsched.pc.in`'s `Libs.private` lists for this build).
fn static_libs() -> Vec<&'static str> {
    // The plots embed their font: no fontconfig/freetype, with or without
    // the training stack.
    let mut v = Vec::new();
    v.extend([
        "-lgcc_s",
        "-lutil",
        "-lrt",
        "-lpthread",
        "-lm",
        "-ldl",
        "-lc",
    ]);
    v
}

/// `examples/c/simulate.c` linked against `libfmsched.a` and `libs`.
fn simulate_static(name: &str, libs: &[&str]) -> PathBuf {
    let exe = work_dir().join(name);
    run_ok(
        Command::new(cc())
            .args(C_FLAGS)
            .arg(format!("-I{}", root().join("include").display()))
            .arg(root().join("examples/c/simulate.c"))
            .arg(lib_dir().join("libfmsched.a"))
            .arg("-Wl,--gc-sections")
            .args(libs)
            .arg("-o")
            .arg(&exe),
    );
    exe
}

#[test]
fn simulate_links_against_the_static_library() {
    let dynamic = build("examples/c/simulate.c", "simulate_dyn");
    let exe = simulate_static("simulate_static", &static_libs());
    let a = run_ok(Command::new(&exe).arg(case_study()).arg("2"));
    let b = run_ok(Command::new(&dynamic).arg(case_study()).arg("2"));
    assert_eq!(a, b);

    // On glibc 2.34 or later (librt and libutil folded into libc; the
    // compiler driver adds libgcc_s) `-lpthread -ldl -lm` is all a gateway
    // needs, with or without the training stack (docs/c-abi.md).
    if glibc_at_least(2, 34) {
        let minimal = simulate_static("simulate_static_minimal", &["-lpthread", "-ldl", "-lm"]);
        assert_eq!(run_ok(Command::new(&minimal).arg(case_study()).arg("2")), b);
    }
}

/// Whether the C library is glibc of at least `major.minor`
/// (`getconf GNU_LIBC_VERSION` prints `glibc 2.36`).
fn glibc_at_least(major: u32, minor: u32) -> bool {
    let Ok(out) = Command::new("getconf").arg("GNU_LIBC_VERSION").output() else {
        return false;
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let mut v = text
        .trim()
        .strip_prefix("glibc ")
        .unwrap_or("")
        .split('.')
        .map(|p| p.parse::<u32>().unwrap_or(0));
    let (a, b) = (v.next().unwrap_or(0), v.next().unwrap_or(0));
    (a, b) >= (major, minor)
}

#[test]
fn c_negative_and_thread_checks() {
    let exe = build("tests/c/abi_checks.c", "abi_checks");
    let out = run_ok(Command::new(&exe).arg(case_study()).arg(policy_path()));
    assert!(out.contains(", 0 failed"), "{out}");
    let n: usize = out
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    assert!(n > 100, "too few checks ran: {out}");
}

#[test]
fn bench_program_runs() {
    let exe = build("examples/c/bench_decide.c", "bench_decide");
    let out = run_ok(
        Command::new(&exe)
            .arg(case_study())
            .arg(policy_path())
            .arg("2000"),
    );
    let median = field(&out, "median_us")[0];
    let p99 = field(&out, "p99_us")[0];
    assert!(median >= 0.0 && p99 >= median, "{out}");
}

#[test]
fn pkg_config_file_compiles_and_links_the_gateway() {
    if Command::new("pkg-config")
        .arg("--version")
        .output()
        .is_err()
    {
        skipped(
            "pkg_config_file_compiles_and_links_the_gateway",
            "pkg-config not found",
        );
        return;
    }
    // An install tree: <prefix>/include, <prefix>/lib, <prefix>/lib/pkgconfig.
    let prefix = work_dir().join("prefix");
    let pc_dir = prefix.join("lib/pkgconfig");
    std::fs::create_dir_all(&pc_dir).unwrap();
    std::fs::create_dir_all(prefix.join("include")).unwrap();
    std::fs::copy(
        root().join("include/fmsched.h"),
        prefix.join("include/fmsched.h"),
    )
    .unwrap();
    std::fs::copy(
        lib_dir().join("libfmsched.so"),
        prefix.join("lib/libfmsched.so"),
    )
    .unwrap();
    install_soname(&prefix.join("lib"));
    let template = std::fs::read_to_string(root().join("fmsched.pc.in")).unwrap();
    let pc = template
        .replace("@PREFIX@", &prefix.display().to_string())
        .replace("@VERSION@", env!("CARGO_PKG_VERSION"))
        .replace("@LIBS_PRIVATE@", &static_libs().join(" "));
    std::fs::write(pc_dir.join("fmsched.pc"), pc).unwrap();
    let flags = run_ok(
        Command::new("pkg-config")
            .env("PKG_CONFIG_PATH", &pc_dir)
            .args(["--cflags", "--libs", "fmsched"]),
    );
    let exe = work_dir().join("gateway_pc");
    run_ok(
        Command::new(cc())
            .args(C_FLAGS)
            .arg(root().join("examples/c/gateway.c"))
            .args(flags.split_whitespace())
            .arg(format!("-Wl,-rpath,{}", prefix.join("lib").display()))
            .arg("-o")
            .arg(&exe),
    );
    let out = run_ok(Command::new(&exe).arg(case_study()).arg(policy_path()));
    assert!(field(&out, "production")[0] > 0.0);
}

/// A check that cannot run here says so where it is seen: a `SKIPPED`
/// line written straight to the process's stderr, which the test harness
/// does not capture (it captures `eprintln!` of a passing test, which would
/// make the skip silent), so it shows in `cargo test`'s output. With
/// `FMSCHED_REQUIRE_TOOLS=1` (as `.ci/run` sets, having installed the tools)
/// a skip is a failure instead.
fn skipped(test: &str, why: &str) {
    use std::io::Write;
    if std::env::var_os("FMSCHED_REQUIRE_TOOLS").is_some_and(|v| v != "0") {
        panic!("{test}: {why}, and FMSCHED_REQUIRE_TOOLS is set");
    }
    let _ = writeln!(std::io::stderr(), "SKIPPED {test}: {why}");
}

fn valgrind_available() -> bool {
    match Command::new("valgrind").arg("--version").output() {
        Ok(o) if o.status.success() => true,
        _ => {
            skipped(
                "c_programs_are_clean_under_valgrind",
                "valgrind not found (install it to run the leak and invalid-access checks)",
            );
            false
        }
    }
}

fn valgrind(exe: &Path, args: &[&std::ffi::OsStr]) {
    let out = Command::new("valgrind")
        .args([
            "--error-exitcode=97",
            "--leak-check=full",
            "--show-leak-kinds=definite,indirect,possible",
            "--errors-for-leak-kinds=definite,indirect,possible",
            "--quiet",
        ])
        .arg(exe)
        .args(args)
        .output()
        .expect("run valgrind");
    assert!(
        out.status.success(),
        "valgrind found a problem in {}: {}",
        exe.display(),
        show(&out)
    );
}

#[test]
fn c_programs_are_clean_under_valgrind() {
    if !valgrind_available() {
        return;
    }
    let line = case_study();
    let policy = policy_path();
    let gateway = build("examples/c/gateway.c", "gateway_vg");
    valgrind(
        &gateway,
        &[line.as_os_str(), policy.as_os_str(), "2".as_ref()],
    );
    let simulate = build("examples/c/simulate.c", "simulate_vg");
    valgrind(&simulate, &[line.as_os_str(), "2".as_ref()]);
    let checks = build("tests/c/abi_checks.c", "abi_checks_vg");
    valgrind(&checks, &[line.as_os_str(), policy.as_os_str()]);
    let trace = build("tests/c/trace_callback.c", "trace_callback_vg");
    valgrind(&trace, &[line.as_os_str(), "3".as_ref()]);
    let cpp = build("examples/cpp/gateway.cpp", "gateway_cpp_vg");
    valgrind(&cpp, &[line.as_os_str(), policy.as_os_str(), "2".as_ref()]);
}

#[test]
fn cmake_package_builds_the_gateways() {
    if Command::new("cmake").arg("--version").output().is_err() {
        skipped("cmake_package_builds_the_gateways", "cmake not found");
        return;
    }
    let build_dir = work_dir().join("cmake-build");
    run_ok(
        Command::new("cmake")
            .arg("-S")
            .arg(root().join("cmake/example"))
            .arg("-B")
            .arg(&build_dir)
            .arg(format!("-DFMSCHED_LIBRARY_DIR={}", lib_dir().display()))
            .arg(format!(
                "-DCMAKE_C_FLAGS={}",
                ["-Wall", "-Wextra", "-Werror", "-pedantic"].join(" ")
            ))
            .arg(format!(
                "-DCMAKE_CXX_FLAGS={}",
                ["-Wall", "-Wextra", "-Werror", "-pedantic"].join(" ")
            )),
    );
    run_ok(Command::new("cmake").arg("--build").arg(&build_dir));
    let args = [
        case_study().into_os_string(),
        policy_path().into(),
        "6".into(),
    ];
    let c = run_ok(Command::new(build_dir.join("gateway")).args(&args));
    let cpp = run_ok(Command::new(build_dir.join("gateway_cpp")).args(&args));
    assert_eq!(c, cpp);
    assert!(field(&c, "production")[0] > 0.0);
    // fmsched::fmsched_static links a working program too.
    let st = run_ok(Command::new(build_dir.join("simulate_static")).arg(case_study()));
    assert!(field(&st, "production")[0] > 0.0);
}

/// Counts heap allocations per thread, for the no-allocation check below.
struct CountingAlloc;

thread_local! {
    static ALLOCS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

unsafe impl std::alloc::GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        std::alloc::System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        std::alloc::System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        std::alloc::System.realloc(ptr, layout, size)
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn decide_state_through_the_abi_allocates_nothing_after_the_first_call() {
    use fmsched::ffi::*;
    let yaml = std::fs::read_to_string(case_study()).unwrap();
    let bytes = std::fs::read(policy_path()).unwrap();
    unsafe {
        let mut line: *mut FmsLine = std::ptr::null_mut();
        let mut policy: *mut FmsPolicy = std::ptr::null_mut();
        let mut sim: *mut FmsSim = std::ptr::null_mut();
        assert_eq!(
            fms_line_from_yaml(yaml.as_ptr().cast(), yaml.len(), &mut line),
            FmsStatus::FMS_OK
        );
        assert_eq!(
            fms_policy_load_bytes(bytes.as_ptr(), bytes.len(), &mut policy),
            FmsStatus::FMS_OK
        );
        assert_eq!(fms_sim_new(line, 9, &mut sim), FmsStatus::FMS_OK);
        let mut state = std::mem::MaybeUninit::<FmsPlantState>::uninit();
        assert_eq!(
            fms_plant_state_init(state.as_mut_ptr(), std::mem::size_of::<FmsPlantState>()),
            FmsStatus::FMS_OK
        );
        assert_eq!(
            fms_sim_plant_state(sim, state.as_mut_ptr()),
            FmsStatus::FMS_OK
        );
        let state = state.assume_init();
        let mut out = FmsAssignment {
            action: 0,
            machine: 0,
            product: 0,
        };
        // The first call on this thread sizes its scratch space.
        assert_eq!(
            fms_policy_decide_state(policy, line, &state, 0, &mut out),
            FmsStatus::FMS_OK
        );
        let first = out;
        let before = ALLOCS.with(|c| c.get());
        for _ in 0..1000 {
            let st = fms_policy_decide_state(policy, line, &state, 0, &mut out);
            assert_eq!(st, FmsStatus::FMS_OK);
        }
        let after = ALLOCS.with(|c| c.get());
        assert_eq!(after - before, 0, "allocations in 1000 decisions");
        assert_eq!(out, first);
        let mut via_sim = u32::MAX;
        assert_eq!(
            fms_policy_decide_sim(policy, sim, 0, &mut via_sim),
            FmsStatus::FMS_OK
        );
        assert_eq!(via_sim, first.action);
        // The counter works: a failing call (which formats its message) allocates.
        let st = fms_policy_decide_state(policy, line, &state, 99, &mut out);
        assert_eq!(st, FmsStatus::FMS_INVALID_ARGUMENT);
        assert!(ALLOCS.with(|c| c.get()) > after);
        fms_sim_free(sim);
        fms_policy_free(policy);
        fms_line_free(line);
    }
}

/// Records every call; cancels at the first episode's end.
unsafe extern "C" fn cancel_after_first(
    user_data: *mut std::ffi::c_void,
    progress: *const fmsched::ffi::FmsTrainProgress,
) -> i32 {
    let seen = &mut *user_data.cast::<Vec<fmsched::ffi::FmsTrainProgress>>();
    seen.push(*progress);
    ((*progress).phase == fmsched::ffi::FmsTrainPhase::FMS_PHASE_EPISODE as u32) as i32
}

/// Records every call; cancels at the third shift of the demonstrator check.
unsafe extern "C" fn cancel_in_the_check(
    user_data: *mut std::ffi::c_void,
    progress: *const fmsched::ffi::FmsTrainProgress,
) -> i32 {
    let seen = &mut *user_data.cast::<Vec<fmsched::ffi::FmsTrainProgress>>();
    seen.push(*progress);
    ((*progress).phase_done == 2) as i32
}

#[test]
fn fms_train_reports_progress_and_cancels_with_valid_files() {
    use fmsched::ffi::*;
    // A short shift and small networks, so that one episode is quick.
    let yaml = std::fs::read_to_string(case_study())
        .unwrap()
        .replace("horizon_h: 8", "horizon_h: 0.5")
        + "training: {hidden: [16], demand_hidden: 8, batch: 16, warmup: 32, replay: 1000, \
           select_every: 1, select_episodes: 1}\n";
    let out_dir = work_dir().join("train-out");
    let out_c = std::ffi::CString::new(out_dir.to_str().unwrap()).unwrap();
    unsafe {
        let mut line: *mut FmsLine = std::ptr::null_mut();
        assert_eq!(
            fms_line_from_yaml(yaml.as_ptr().cast(), yaml.len(), &mut line),
            FmsStatus::FMS_OK,
            "{:?}",
            std::ffi::CStr::from_ptr(fms_last_error())
        );
        let mut opts = std::mem::MaybeUninit::<FmsTrainOptions>::uninit();
        assert_eq!(
            fms_train_options_default(opts.as_mut_ptr(), std::mem::size_of::<FmsTrainOptions>()),
            FmsStatus::FMS_OK
        );
        let mut opts = opts.assume_init();
        opts.episodes = 3;
        opts.seed = 11;
        let mut seen: Vec<FmsTrainProgress> = Vec::new();
        let env_before = std::env::var_os("RAYON_NUM_THREADS");
        let st = fms_train(
            line,
            &opts,
            Some(cancel_after_first),
            (&mut seen as *mut Vec<FmsTrainProgress>).cast(),
            out_c.as_ptr(),
        );
        let msg = std::ffi::CStr::from_ptr(fms_last_error())
            .to_string_lossy()
            .into_owned();
        // The library leaves the host's environment alone.
        assert_eq!(std::env::var_os("RAYON_NUM_THREADS"), env_before);
        if fms_has_training() == 0 {
            assert_eq!(st, FmsStatus::FMS_UNSUPPORTED, "{msg}");
            assert!(seen.is_empty());
        } else {
            assert_eq!(st, FmsStatus::FMS_CANCELLED, "{msg}");
            // From inside the long steps first: before every shift of the
            // demonstrator check (the default demonstrator is the planner),
            // then after the validation's one shift; then the episode's end,
            // which cancels.
            let check = fmsched::policy::rollout::TEACHER_SHIFTS;
            assert_eq!(seen.len() as u64, check + 2, "{seen:?}");
            for (k, p) in seen[..check as usize].iter().enumerate() {
                assert_eq!(p.phase, FmsTrainPhase::FMS_PHASE_DEMONSTRATOR as u32);
                assert_eq!((p.phase_done, p.phase_total), (k as u64, check));
                assert_eq!((p.episode, p.episodes, p.validated), (0, 3, 0));
            }
            let v = seen[check as usize];
            assert_eq!(v.phase, FmsTrainPhase::FMS_PHASE_VALIDATION as u32);
            assert_eq!((v.phase_done, v.phase_total, v.episode), (1, 1, 1));
            let p = *seen.last().unwrap();
            assert_eq!((p.phase, p.phase_done, p.phase_total), (0, 0, 0));
            assert_eq!(p.struct_size, std::mem::size_of::<FmsTrainProgress>());
            assert_eq!((p.episode, p.episodes), (1, 3));
            assert!(p.reward.is_finite() && (0.0..=1.0).contains(&p.satisfaction));
            // Validated after every episode (select_every: 1): the score comes too.
            assert_eq!(p.validated, 1);
            assert!((0.0..=1.0).contains(&p.validation), "{}", p.validation);
            assert!(p.wall_s >= 0.0);
            // The files saved on cancel are valid: the policy loads and fits.
            let policy_file =
                std::ffi::CString::new(out_dir.join("policy.safetensors").to_str().unwrap())
                    .unwrap();
            let mut policy: *mut FmsPolicy = std::ptr::null_mut();
            assert_eq!(
                fms_policy_load(policy_file.as_ptr(), &mut policy),
                FmsStatus::FMS_OK,
                "{:?}",
                std::ffi::CStr::from_ptr(fms_last_error())
            );
            assert_eq!(fms_policy_check_line(policy, line), FmsStatus::FMS_OK);
            fms_policy_free(policy);
            // Cancelled inside the check, before any episode: at once, and
            // nothing is written.
            let early = work_dir().join("train-cancel-early");
            let early_c = std::ffi::CString::new(early.to_str().unwrap()).unwrap();
            let mut seen: Vec<FmsTrainProgress> = Vec::new();
            let st = fms_train(
                line,
                &opts,
                Some(cancel_in_the_check),
                (&mut seen as *mut Vec<FmsTrainProgress>).cast(),
                early_c.as_ptr(),
            );
            assert_eq!(st, FmsStatus::FMS_CANCELLED);
            assert_eq!(seen.len(), 3, "{seen:?}");
            assert!(!early.join("policy.safetensors").exists());
            // A program built against the ABI 1 header (no
            // progress_within_steps) is called after episodes only.
            let mut old = opts;
            old.struct_size = std::mem::offset_of!(FmsTrainOptions, progress_within_steps);
            old.progress_within_steps = 0;
            let mut seen: Vec<FmsTrainProgress> = Vec::new();
            let st = fms_train(
                line,
                &old,
                Some(cancel_after_first),
                (&mut seen as *mut Vec<FmsTrainProgress>).cast(),
                out_c.as_ptr(),
            );
            assert_eq!(st, FmsStatus::FMS_CANCELLED);
            assert_eq!(seen.len(), 1, "{seen:?}");
            assert_eq!(seen[0].phase, 0);
        }
        fms_line_free(line);
    }
}

#[test]
fn cpp_train_wrapper_cancels_and_rethrows() {
    let yaml = std::fs::read_to_string(case_study())
        .unwrap()
        .replace("horizon_h: 8", "horizon_h: 0.5")
        + "training: {hidden: [16], demand_hidden: 8, batch: 16, warmup: 32, replay: 1000}\n";
    let line_file = work_dir().join("short-line.yaml");
    std::fs::write(&line_file, yaml).unwrap();
    let src = work_dir().join("train.cpp");
    std::fs::write(
        &src,
        r#"#include "fmsched.hpp"
#include <cstdio>
#include <stdexcept>
#include <string>
int main(int argc, char **argv) {
    if (argc < 3) return 2;
    auto line = fmsched::Line::from_file(argv[1]);
    FmsTrainOptions o = fmsched::train_options();
    o.episodes = 3;
    int calls = 0;
    FmsStatus got = FMS_OK;
    try {
        fmsched::train(line, o, std::string(argv[2]) + "/a",
                       [&](const FmsTrainProgress &) { return ++calls < 1; });
    } catch (const fmsched::Error &e) {
        got = e.status();
    }
    bool rethrown = false;
    try {
        fmsched::train(line, o, std::string(argv[2]) + "/b",
                       [](const FmsTrainProgress &) -> bool {
                           throw std::runtime_error("from the callback");
                       });
    } catch (const std::runtime_error &e) {
        rethrown = std::string(e.what()) == "from the callback";
    }
    std::printf("%d %d %d %d\n", fms_has_training(), static_cast<int>(got), calls, rethrown);
    return 0;
}
"#,
    )
    .unwrap();
    let exe = work_dir().join("train_cpp");
    let lib = lib_dir();
    run_ok(
        Command::new(cxx())
            .args(CXX_FLAGS)
            .arg(format!("-I{}", root().join("include").display()))
            .arg(format!("-I{}", root().join("bindings/cpp").display()))
            .arg(&src)
            .arg(format!("-L{}", lib.display()))
            .arg("-lfmsched")
            .arg(format!("-Wl,-rpath,{}", lib.display()))
            .arg("-o")
            .arg(&exe),
    );
    let out = run_ok(
        Command::new(&exe)
            .arg(&line_file)
            .arg(work_dir().join("train-cpp")),
    );
    let v: Vec<i32> = out.split_whitespace().map(|x| x.parse().unwrap()).collect();
    if v[0] == 1 {
        assert_eq!(v[1..], [FMS_CANCELLED, 1, 1], "{out}");
    } else {
        // Without training the callback never runs: UNSUPPORTED, no rethrow.
        assert_eq!(v[1..], [FMS_UNSUPPORTED, 0, 0], "{out}");
    }
}

const FMS_CANCELLED: i32 = fmsched::ffi::FmsStatus::FMS_CANCELLED as i32;
const FMS_UNSUPPORTED: i32 = fmsched::ffi::FmsStatus::FMS_UNSUPPORTED as i32;

/// A policy whose weights are near `f32::MAX` (they would overflow the
/// forward pass, and the masked argmax would decide as if every score were
/// equal) is refused as corrupted, through the file loader and the ABI; a
/// policy file larger than the limit is refused before it is read.
#[test]
fn policies_with_huge_weights_or_sizes_are_refused() {
    use fmsched::ffi::*;
    let line = config::load_line(case_study()).unwrap();
    let (meta, tensors) = random_policy(
        &line,
        "modified-maddpg",
        ActorKind::PerRobot,
        ObsLayout::Extended,
        &[16],
        3,
    );
    let good = fmsched::policy::neural::policy_bytes(&meta, &tensors).unwrap();
    // Patch one weight in place: the header says where its bytes are.
    let n = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&good[8..8 + n]).unwrap();
    let off = header["actor.0.l1.weight"]["data_offsets"][0]
        .as_u64()
        .unwrap() as usize;
    // A file without the checksum (as files of earlier versions are): the
    // header rewritten without it, padded to its length.
    let mut h = header.clone();
    h["__metadata__"]
        .as_object_mut()
        .unwrap()
        .remove("tensors_fnv1a64")
        .expect("the writer puts a checksum in");
    let mut text = serde_json::to_vec(&h).unwrap();
    text.resize(n, b' ');
    let mut unsummed = good.clone();
    unsummed[8..8 + n].copy_from_slice(&text);
    assert!(NeuralPolicy::from_bytes(&unsummed, "<no checksum>").is_ok());
    let mut bad = unsummed.clone();
    bad[8 + n + off..8 + n + off + 4].copy_from_slice(&3.0e38f32.to_le_bytes());
    let e = NeuralPolicy::from_bytes(&bad, "<patched>")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("actor.0.l1.weight") && e.contains("flat index 0"),
        "{e}"
    );
    let mut huge = tensors.clone();
    huge[0].data[1] = -1e7;
    let e = fmsched::policy::neural::policy_bytes(&meta, &huge)
        .unwrap_err()
        .to_string();
    assert!(e.contains("beyond"), "{e}");
    assert!(NeuralPolicy::from_bytes(&good, "<good>").is_ok());
    // A small change of one weight (still finite and in range) is caught by
    // the tensors' checksum the writer puts in the metadata.
    let mut flipped = good.clone();
    flipped[8 + n + off] ^= 0x01;
    let e = NeuralPolicy::from_bytes(&flipped, "<flipped>")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("tensors_fnv1a64") && e.contains("corrupted"),
        "{e}"
    );
    unsafe {
        let mut p: *mut FmsPolicy = std::ptr::null_mut();
        assert_eq!(
            fms_policy_load_bytes(bad.as_ptr(), bad.len(), &mut p),
            FmsStatus::FMS_POLICY_ERROR
        );
        assert!(p.is_null());
        // A sparse file beyond the size limit: refused from its size.
        let big = work_dir().join("big.safetensors");
        let f = std::fs::File::create(&big).unwrap();
        f.set_len(fmsched::policy::neural::MAX_POLICY_BYTES as u64 + 1)
            .unwrap();
        drop(f);
        let path = std::ffi::CString::new(big.to_str().unwrap()).unwrap();
        let t = std::time::Instant::now();
        assert_eq!(
            fms_policy_load(path.as_ptr(), &mut p),
            FmsStatus::FMS_POLICY_ERROR
        );
        let msg = std::ffi::CStr::from_ptr(fms_last_error()).to_string_lossy();
        assert!(msg.contains("exceeds the limit"), "{msg}");
        assert!(t.elapsed() < std::time::Duration::from_secs(2));
        std::fs::remove_file(&big).unwrap();
        // A non-UTF-8 line file is a configuration error, not an I/O error.
        let latin1 = work_dir().join("latin1.yaml");
        std::fs::write(&latin1, b"name: caf\xe9\n").unwrap();
        let path = std::ffi::CString::new(latin1.to_str().unwrap()).unwrap();
        let mut l: *mut FmsLine = std::ptr::null_mut();
        assert_eq!(
            fms_line_from_file(path.as_ptr(), &mut l),
            FmsStatus::FMS_CONFIG_ERROR
        );
        assert!(l.is_null());
    }
}

/// Loading (and writing) a policy is linear in its number of tensors: one
/// of 50,000 per-robot actors (100,000 tensors) loads in seconds. (The check
/// for unexpected tensors was quadratic: 65,536 robots took 200 s.)
#[test]
fn a_policy_of_many_tensors_loads_in_linear_time() {
    let line = config::load_line(case_study()).unwrap();
    let (mut meta, tensors) = random_policy(
        &line,
        "modified-maddpg",
        ActorKind::PerRobot,
        ObsLayout::Extended,
        &[2],
        5,
    );
    let robots = 50_000;
    meta.n_robots = robots;
    let mut many = Vec::with_capacity(robots * 4);
    for k in 0..robots {
        for t in tensors.iter().filter(|t| t.name.starts_with("actor.0.")) {
            let mut t = t.clone();
            t.name = t.name.replacen("actor.0.", &format!("actor.{k}."), 1);
            many.push(t);
        }
    }
    let t0 = std::time::Instant::now();
    let bytes = match fmsched::policy::neural::policy_bytes(&meta, &many) {
        Ok(b) => b,
        Err(e) => panic!("{e}"),
    };
    let p = NeuralPolicy::from_bytes(&bytes, "<many>").unwrap();
    let took = t0.elapsed();
    assert_eq!(p.meta().n_robots, robots);
    assert!(took < std::time::Duration::from_secs(30), "{took:?}");
}
