//! Replanning on request through `nrb run`: with a small deviation threshold the controller asks
//! the planner for new references from its estimate; the mission still reaches the goal, every
//! request is answered by a reference starting at the request's step, the same seed gives the
//! same inputs, and `nrb replay` reproduces the run (feeding the controller the recorded plans).

use std::path::PathBuf;

use nrb_nodes::playback;
use nrb_tests::{nrb, recorded_run};
use serde_json::Value;

fn run(tag: &str) -> PathBuf {
    recorded_run(&format!("replan-{tag}"), &["--replan-deviation", "0.002"])
}

fn inputs(rec: &playback::Recorded) -> Vec<Value> {
    rec.on("/controller/input")
        .map(|m| m.json["u"].clone())
        .collect()
}

#[test]
fn replanning_reaches_the_goal_is_deterministic_and_replays() {
    let dir = run("a");
    let rec = playback::read(&std::fs::read(dir.join("run.mcap")).unwrap()).unwrap();
    let requests: Vec<u64> = rec
        .on("/planner/request")
        .map(|m| m.json["t"].as_u64().unwrap())
        .collect();
    // `None`: that plan found no path, and the controller kept its reference.
    let starts: Vec<Option<u64>> = rec
        .on("/planner/trajectory")
        .map(|m| m.json["start_step"].as_u64())
        .collect();
    assert!(!requests.is_empty(), "no replanning happened");
    assert_eq!(
        starts.len(),
        requests.len() + 1,
        "one new reference per request"
    );
    assert_eq!(starts[0], Some(0));
    let found = starts[1..].iter().filter(|s| s.is_some()).count();
    assert!(found > 0, "no replan found a path: {starts:?}");
    for (start, t) in starts[1..].iter().zip(&requests) {
        if let Some(start) = start {
            assert_eq!(start, t, "a reference starts where it was asked for");
        }
    }
    assert!(
        requests.windows(2).all(|w| w[1] >= w[0] + 20),
        "{requests:?}"
    );
    assert_eq!(
        rec.on("/sim/event").last().unwrap().json["kind"],
        "goal_reached"
    );

    let again = run("b");
    let rec2 = playback::read(&std::fs::read(again.join("run.mcap")).unwrap()).unwrap();
    assert_eq!(inputs(&rec), inputs(&rec2), "same seed, different inputs");

    let out = nrb(&["replay", dir.join("run.mcap").to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("all identical"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&again);
}
