//! `nrb montecarlo` through the real binary: the JSON has the contract's fields, the results do
//! not depend on the thread count, stronger noise costs clearance and control effort, and bad
//! input exits 2.

use nrb_tests::{nrb, nrb_ok};
use serde_json::Value;

const FIXTURE: &str = "tests/fixtures/plan_small.toml";

fn montecarlo(extra: &[&str]) -> Value {
    let mut args = vec!["montecarlo", FIXTURE, "--json"];
    args.extend_from_slice(extra);
    let out = nrb_ok(&args);
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

/// Everything but the wall-clock figures.
fn outcome(v: &Value) -> Value {
    let mut v = v.clone();
    let o = v.as_object_mut().unwrap();
    o.remove("mean_run_seconds");
    o.remove("wall_seconds");
    v
}

#[test]
fn results_do_not_depend_on_threads_and_noise_matters() {
    let one = montecarlo(&["--trials", "8", "--cov", "1e-3", "--threads", "1"]);
    for key in ["trials", "collisions", "goal_reached", "mean_run_seconds"] {
        assert!(one.get(key).is_some(), "missing {key}: {one}");
    }
    assert_eq!(one["trials"], 8);
    let total = ["collisions", "goal_reached", "left_world", "timeouts"]
        .iter()
        .map(|k| one[k].as_u64().unwrap())
        .sum::<u64>();
    assert_eq!(total, 8, "every trial ends one way: {one}");
    let two = montecarlo(&["--trials", "8", "--cov", "1e-3", "--threads", "2"]);
    assert_eq!(
        outcome(&one),
        outcome(&two),
        "thread count changed the results"
    );

    let quiet = montecarlo(&["--trials", "8", "--cov", "1e-7"]);
    let loud = montecarlo(&["--trials", "8", "--cov", "1e-2"]);
    assert_eq!(quiet["goal_reached"], 8, "{quiet}");
    let f = |v: &Value, k: &str| v[k].as_f64().unwrap();
    assert!(f(&loud, "min_clearance") < f(&quiet, "min_clearance"));
    assert!(f(&loud, "mean_cost_ratio") > f(&quiet, "mean_cost_ratio"));
    // A different base seed draws different noise.
    let other = montecarlo(&["--trials", "8", "--cov", "1e-2", "--seed", "99"]);
    assert_ne!(outcome(&loud), outcome(&other));
}

#[test]
fn bad_input_exits_2() {
    for args in [
        vec!["montecarlo", FIXTURE, "--cov", "-1"],
        vec!["montecarlo", FIXTURE, "--trials", "0"],
        vec![
            "montecarlo",
            "scenarios/bicycle.toml",
            "--estimator",
            "none",
        ],
        vec!["montecarlo", FIXTURE, "--plan", "Cargo.toml"],
    ] {
        let out = nrb(&args);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
