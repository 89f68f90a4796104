//! The soak's quick form (`scripts/soak --quick`): 24 consecutive `nrb run`s of the fixture with
//! varying seeds, a SIGKILL of a random process at a random moment in every third, then two
//! pairs of runs at the same time. The soak program checks every run (exit code, recording,
//! nothing left in shared memory or in iceoryx2's directory, no process left) and the memory
//! trend, and exits 1 naming each failed check.

use std::process::Command;

use nrb_tests::{nrb_binary, repo_root};

#[test]
fn the_quick_soak_passes_every_check() {
    let out = Command::new(env!("CARGO_BIN_EXE_soak"))
        .args(["--quick", "--nrb"])
        .arg(nrb_binary())
        .current_dir(repo_root())
        .output()
        .expect("the soak starts");
    let report = String::from_utf8_lossy(&out.stdout);
    eprintln!("{report}");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{report}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(report.contains("fixture: 24 runs"), "{report}");
    assert!(report.contains("pairs at the same time: 2"), "{report}");
}
