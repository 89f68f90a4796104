//! Plans and Monte Carlo studies do not depend on which build of the C library's elementary
//! functions the host gets: `nrb plan` (both models) and `nrb montecarlo`, run again with glibc
//! told to ignore the CPU's FMA and AVX2 (the builds of `sin`, `exp`, `log`, … that a CPU without
//! them gets, `GLIBC_TUNABLES`), give the same bits. Before `nrb_core::math` they did not: the
//! unicycle's 300-iteration plan came out different.
//!
//! The test first shows that the switch changes the platform's functions here (`f64::sin` and
//! `cos` over a sweep, `src/bin/platform-sin.rs`); on a host where it does not (another C
//! library, a CPU without FMA) there is nothing to compare and it says so.

use std::process::Command;

use nrb_tests::{nrb_binary, repo_root};
use serde_json::Value;

/// What a CPU without FMA or AVX2 gets from glibc.
const WITHOUT_FMA: &str = "glibc.cpu.hwcaps=-AVX2,-FMA";

/// The hash of the platform's `sin` and `cos` over a sweep (`src/bin/platform-sin.rs`), run
/// with `tunables` or without.
fn probe(tunables: Option<&str>) -> String {
    let mut c = Command::new(env!("CARGO_BIN_EXE_platform-sin"));
    if let Some(t) = tunables {
        c.env("GLIBC_TUNABLES", t);
    }
    let out = c.output().expect("the probe starts");
    assert!(out.status.success(), "the probe failed");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `nrb ARGS` (from the repository root, exit 0) as JSON on standard output, without the fields
/// that are wall-clock times, written out again (so that `-0.0` and `0.0` differ).
fn run(args: &[&str], tunables: Option<&str>) -> String {
    let mut c = Command::new(nrb_binary());
    c.args(args).current_dir(repo_root());
    if let Some(t) = tunables {
        c.env("GLIBC_TUNABLES", t);
    }
    let out = c.output().expect("nrb starts");
    assert_eq!(
        out.status.code(),
        Some(0),
        "nrb {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut v: Value = serde_json::from_slice(&out.stdout).expect("JSON on standard output");
    if let Some(o) = v.as_object_mut() {
        for k in ["plan_seconds", "wall_seconds", "mean_run_seconds"] {
            o.remove(k);
        }
    }
    serde_json::to_string(&v).expect("JSON")
}

#[test]
fn results_do_not_depend_on_the_c_librarys_build_of_the_elementary_functions() {
    if probe(None) == probe(Some(WITHOUT_FMA)) {
        eprintln!(
            "skipped: GLIBC_TUNABLES={WITHOUT_FMA} does not change the platform's sin and cos here \
             (not glibc on a CPU with FMA), so there is no other build to compare"
        );
        return;
    }
    let cases: [&[&str]; 3] = [
        &[
            "plan",
            "scenarios/unicycle.toml",
            "--iterations",
            "300",
            "--goal-nodes",
            "0",
        ],
        &[
            "plan",
            "scenarios/bicycle.toml",
            "--iterations",
            "40",
            "--goal-nodes",
            "0",
        ],
        &[
            "montecarlo",
            "tests/fixtures/plan_small.toml",
            "--json",
            "--trials",
            "6",
            "--cov",
            "1e-3",
            "--noise",
            "laplace",
        ],
    ];
    for args in cases {
        let a = run(args, None);
        let b = run(args, Some(WITHOUT_FMA));
        assert!(
            a == b,
            "nrb {args:?} differs with GLIBC_TUNABLES={WITHOUT_FMA}"
        );
    }
}
