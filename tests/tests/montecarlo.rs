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

/// Everything of a `--paper --json` list of rows but the wall-clock figures.
fn outcomes(v: &Value) -> Vec<Value> {
    v["rows"].as_array().unwrap().iter().map(outcome).collect()
}

/// A study in three shards, merged, is the unsharded study, field for field: the plain form and
/// the paper's six configurations; and a set of parts that is not one study is refused.
#[test]
fn three_shards_merged_are_the_unsharded_run() {
    let dir = std::env::temp_dir().join(format!("nrb-shards-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let part = |name: &str| dir.join(name).display().to_string();
    for (tag, extra) in [
        ("plain", vec!["--trials", "11", "--cov", "1e-2"]),
        ("paper", vec!["--trials", "5", "--paper"]),
    ] {
        let mut whole = vec!["--out".to_string(), part(&format!("{tag}-whole"))];
        whole.extend(extra.iter().map(|s| s.to_string()));
        let whole: Vec<&str> = whole.iter().map(String::as_str).collect();
        let one = montecarlo(&whole);
        let mut parts = Vec::new();
        // Shards run in any order: 3 first.
        for k in [3, 1, 2] {
            let file = part(&format!("{tag}-{k}.json"));
            let shard = format!("{k}/3");
            let mut args = vec!["montecarlo", FIXTURE, "--shard", &shard, "--out", &file];
            args.extend_from_slice(&extra);
            nrb_ok(&args);
            parts.push(file);
        }
        let table = part(&format!("{tag}-merged"));
        let mut args = vec!["montecarlo", "merge", "--json", "--out", &table];
        args.extend(parts.iter().map(String::as_str));
        let merged: Value = serde_json::from_slice(&nrb_ok(&args).stdout).unwrap();
        if tag == "paper" {
            assert_eq!(outcomes(&one).len(), 6, "{one}");
            assert_eq!(outcomes(&merged), outcomes(&one), "paper study");
            assert!(std::path::Path::new(&table).join("table.md").is_file());
        } else {
            assert_eq!(merged["trials"], 11);
            assert_eq!(outcome(&merged), outcome(&one), "plain study");
        }
    }

    let refused = |args: &[&str], why: &str| {
        let out = nrb(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(why), "{args:?}: {err}");
    };
    let (p1, p2, p3) = (
        part("plain-1.json"),
        part("plain-2.json"),
        part("plain-3.json"),
    );
    refused(
        &["montecarlo", "merge", &p1, &p2],
        "missing shards: 2 parts given, the study has 3",
    );
    refused(&["montecarlo", "merge", &p1, &p1, &p2, &p3], "given twice");
    let paper = part("paper-1.json");
    refused(
        &["montecarlo", "merge", &p1, &p2, &paper],
        "not shards of one study",
    );
    let other_seed = part("seed.json");
    nrb_ok(&[
        "montecarlo",
        FIXTURE,
        "--trials",
        "11",
        "--cov",
        "1e-2",
        "--seed",
        "5",
        "--shard",
        "3/3",
        "--out",
        &other_seed,
    ]);
    refused(
        &["montecarlo", "merge", &p1, &p2, &other_seed],
        "not shards of one study",
    );
    let cut = part("cut.json");
    let text = std::fs::read(&p3).unwrap();
    std::fs::write(&cut, &text[..text.len() / 2]).unwrap();
    refused(&["montecarlo", "merge", &p1, &p2, &cut], "is not JSON");
    refused(&["montecarlo", "merge", &p1, &p2, FIXTURE], "is not JSON");
    refused(
        &["montecarlo", FIXTURE, "--shard", "0/3", "--out", &cut],
        "--shard 0/3",
    );
    refused(
        &["montecarlo", FIXTURE, "--shard", "2/3"],
        "--shard needs --out",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
