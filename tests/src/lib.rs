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
