//! Write a randomly initialised policy for a line: a stand-in for a trained
//! one, for trying the C/C++ gateway examples before a real policy exists.
//!
//! ```text
//! cargo run --example make_fixture_policy -- OUT.safetensors [LINE.yaml] [SEED]
//! ```
//!
//! The policy has one actor per robot (as the modified MADDPG writes), the
//! extended observation and two hidden layers of 64, like the paper's.

use fmsched::policy::neural::{random_policy, write_policy, ActorKind};
use fmsched::ObsLayout;
use std::path::Path;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(out) = args.first() else {
        eprintln!("usage: make_fixture_policy OUT.safetensors [LINE.yaml] [SEED]");
        return ExitCode::from(2);
    };
    let line_path = args
        .get(1)
        .map_or("examples/lines/paper-case-study.yaml", String::as_str);
    let seed = match args.get(2).map(|s| s.parse::<u64>()) {
        None => 7,
        Some(Ok(s)) => s,
        Some(Err(e)) => {
            eprintln!("make_fixture_policy: seed: {e}");
            return ExitCode::from(2);
        }
    };
    let line = match fmsched::config::load_line(line_path) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("make_fixture_policy: {e}");
            return ExitCode::FAILURE;
        }
    };
    let (meta, tensors) = random_policy(
        &line,
        "modified-maddpg",
        ActorKind::PerRobot,
        ObsLayout::Extended,
        &[64, 64],
        seed,
    );
    match write_policy(Path::new(out), &meta, &tensors) {
        Ok(()) => {
            println!("make_fixture_policy: wrote {out}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("make_fixture_policy: {e}");
            ExitCode::FAILURE
        }
    }
}
