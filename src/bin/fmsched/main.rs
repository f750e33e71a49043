//! The `fmsched` command line: one module per command. The commands hold no
//! logic beyond argument checking, conversion and printing; everything they
//! compute comes from the library.
//!
//! Exit codes: 0 success; 1 a run failed (I/O, the bound LP, an episode);
//! 2 invalid input (a line file that cannot be read, parse or validate, a bad
//! argument or policy file; clap's usage errors are 2 as well); 130 a run
//! stopped by Ctrl-C (`train`: what was saved is valid).

mod check;
mod compare;
mod gen_lines;
mod report;
mod simulate;
#[cfg(feature = "train")]
mod study;
#[cfg(feature = "train")]
mod train;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "fmsched",
    version,
    about = "Mobile-robot scheduling for multiproduct flexible manufacturing lines",
    long_about = "Mobile-robot scheduling for multiproduct flexible manufacturing lines: \
                  check a line file, simulate dispatching rules or trained policies on it, \
                  compare policies on the same seeds, generate random lines from the paper's \
                  ranges, and (with the default feature `train`) train the paper's modified \
                  MADDPG and its baselines."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate a line file and print its summary: machines, buffers, routes,
    /// robots, demand, the bottleneck S_sc and the expected upper bound.
    Check(check::CheckArgs),
    /// Run episodes of a line under a rule or a trained policy and print the
    /// means with 95% confidence intervals (Student t).
    Simulate(simulate::SimulateArgs),
    /// Run several policies on the same seeds and print their means and the
    /// paired differences against the first, with 95% intervals.
    Compare(compare::CompareArgs),
    /// Write random valid lines drawn from the paper's ranges (docs/model.md §8).
    GenLines(gen_lines::GenLinesArgs),
    /// Run policies over many lines (e.g. from gen-lines) and print a
    /// Markdown table of attainment per line and over all lines.
    Report(report::ReportArgs),
    /// Train a policy on a line: modified MADDPG (the paper's), MADDPG, DDPG
    /// or DQN (needs the default feature `train`).
    #[cfg(feature = "train")]
    Train(Box<train::TrainArgs>),
    /// Run an experiment described by a YAML spec (training runs over
    /// algorithms and seeds, evaluations, tables and figures), whole or as
    /// one shard of N; `study merge` gathers shards (docs/study.md).
    #[cfg(feature = "train")]
    Study(Box<study::StudyArgs>),
}

/// Write `text` to stdout. A closed pipe (`fmsched ... | head`) ends the
/// output quietly; any other failure is an error naming stdout.
pub(crate) fn emit(text: &str) -> fmsched::Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        Err(e) => Err(fmsched::Error::Io {
            path: "<stdout>".into(),
            source: e,
        }),
    }
}

/// Load a line file named on the command line. A file that cannot be read
/// is invalid input (exit 2) like one that does not parse, not a failed run.
pub(crate) fn load_line(path: &std::path::Path) -> fmsched::Result<fmsched::Line> {
    fmsched::config::load_line(path).map_err(|e| match e {
        fmsched::Error::Io { path: p, source } => fmsched::Error::InvalidArgument {
            name: "LINE".into(),
            message: format!("cannot read the line file {p}: {source}"),
        },
        e => e,
    })
}

/// Print `e` on stderr and map it to the exit code.
fn fail(e: &fmsched::Error) -> ExitCode {
    eprintln!("error: {e}");
    ExitCode::from(exit_code(e))
}

fn exit_code(e: &fmsched::Error) -> u8 {
    use fmsched::Error as E;
    match e {
        E::Yaml { .. } | E::Config { .. } | E::InvalidArgument { .. } | E::Policy { .. } => 2,
        // Stopped by Ctrl-C (what was saved is valid): the shell's SIGINT code.
        E::Cancelled => 130,
        _ => 1,
    }
}

/// The command line, with the defaults that live in the library (the
/// training hyper-parameters) written into the help.
fn command() -> clap::Command {
    let cmd = Cli::command();
    #[cfg(feature = "train")]
    let cmd = cmd.mut_subcommand("train", train::with_defaults);
    cmd
}

fn main() -> ExitCode {
    // candle reads RAYON_NUM_THREADS at every matmul; at the sizes fmsched
    // trains, one thread per network is faster (docs/learning.md). Set here,
    // while the process has one thread, never by the library (a host's
    // environment is its own). A user's choice is respected.
    #[cfg(feature = "train")]
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let cli = match Cli::from_arg_matches(&command().get_matches()) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    let result = match cli.command {
        Command::Check(a) => check::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Compare(a) => compare::run(a),
        Command::GenLines(a) => gen_lines::run(a),
        Command::Report(a) => report::run(a),
        #[cfg(feature = "train")]
        Command::Train(a) => train::run(*a),
        #[cfg(feature = "train")]
        Command::Study(a) => study::run(*a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => fail(&e),
    }
}
