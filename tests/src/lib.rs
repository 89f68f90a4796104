//! `nrb-tests`: helpers for the end-to-end tests in `tests/tests/`, which drive the real `nrb`
//! program (and, as they land, its processes and recordings) as a user would.

use std::path::PathBuf;
use std::process::{Command, Output};

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the repository root")
        .to_path_buf()
}

/// The `nrb` executable built by the same `cargo test` run (the launch crate's own integration
/// test makes cargo build it next to the test binaries' `deps/` directory).
pub fn nrb_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("test binaries live in target/<profile>/deps");
    let bin = profile_dir.join(format!("nrb{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} does not exist: run the workspace tests (cargo test --workspace), which build it",
        bin.display()
    );
    bin
}

/// Runs `nrb` with `args` from the repository root.
pub fn nrb(args: &[&str]) -> Output {
    Command::new(nrb_binary())
        .args(args)
        .current_dir(repo_root())
        .output()
        .expect("nrb starts")
}

/// Runs `nrb` with `args` and requires exit 0 (failing with its stderr otherwise).
pub fn nrb_ok(args: &[&str]) -> Output {
    let out = nrb(args);
    assert_eq!(
        out.status.code(),
        Some(0),
        "nrb {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `nrb run` on the small fixture world with `extra` arguments into a fresh temporary
/// directory named after `tag`, requires exit 0, and returns the directory (with `run.mcap`).
pub fn recorded_run(tag: &str, extra: &[&str]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("nrb-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut args = vec!["run", "tests/fixtures/plan_small.toml", "--quiet", "--out"];
    let out_dir = dir
        .to_str()
        .expect("a UTF-8 temporary directory")
        .to_string();
    args.push(&out_dir);
    args.extend_from_slice(extra);
    nrb_ok(&args);
    dir
}
