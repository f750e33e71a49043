//! Regenerate `include/fmsched.h` from `src/ffi` with the pinned cbindgen:
//!
//! ```text
//! cargo run --example gen_header            # writes include/fmsched.h
//! cargo run --example gen_header -- OUT.h   # writes elsewhere
//! ```
//!
//! `tests/header.rs` runs the same generation and fails when the committed
//! header differs.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

fn main() -> ExitCode {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::env::args_os()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("include/fmsched.h"));
    let config = match cbindgen::Config::from_file(root.join("cbindgen.toml")) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("gen_header: cbindgen.toml: {e}");
            return ExitCode::FAILURE;
        }
    };
    let bindings = cbindgen::Builder::new()
        .with_config(config)
        .with_src(root.join("src/ffi/mod.rs"))
        .with_src(root.join("src/env/plant.rs"))
        .generate();
    match bindings {
        Ok(b) => {
            b.write_to_file(&out);
            println!("gen_header: wrote {}", out.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("gen_header: {e}");
            ExitCode::FAILURE
        }
    }
}
