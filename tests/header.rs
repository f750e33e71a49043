//! The committed `include/fmsched.h` must be exactly what the pinned cbindgen
//! generates from `src/ffi` with `cbindgen.toml`.

use std::path::Path;

#[test]
fn committed_header_matches_cbindgen() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config =
        cbindgen::Config::from_file(root.join("cbindgen.toml")).expect("cbindgen.toml parses");
    let bindings = cbindgen::Builder::new()
        .with_config(config)
        .with_src(root.join("src/ffi/mod.rs"))
        .with_src(root.join("src/env/plant.rs"))
        .generate()
        .expect("cbindgen generates the header");
    let mut generated = Vec::new();
    bindings.write(&mut generated);
    let generated = String::from_utf8(generated).expect("the header is UTF-8");
    let committed_path = root.join("include/fmsched.h");
    let committed = std::fs::read_to_string(&committed_path).unwrap_or_default();
    if generated != committed {
        let tmp = std::env::temp_dir().join(format!("fmsched-{}.h", std::process::id()));
        let _ = std::fs::write(&tmp, &generated);
        let first_diff = generated
            .lines()
            .zip(committed.lines())
            .position(|(a, b)| a != b)
            .map_or_else(
                || "one is a prefix of the other".to_string(),
                |i| format!("first difference at line {}", i + 1),
            );
        panic!(
            "include/fmsched.h is stale ({first_diff}); the freshly generated header is at {}.\n\
             Regenerate it with `cargo run --example gen_header` and commit it.",
            tmp.display()
        );
    }
    // The contract's guards and names are there.
    for needle in [
        "#ifndef FMSCHED_H",
        "extern \"C\" {",
        "FMS_OK = 0,",
        "typedef struct FmsMachineState {",
        "enum FmsStatus fms_policy_decide_state(",
    ] {
        assert!(generated.contains(needle), "the header lacks {needle:?}");
    }
}
