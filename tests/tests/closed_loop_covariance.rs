//! The closed-loop covariance model against the stack it models: `nrb plan --covariance
//! closed-loop` on the paper's unicycle world at noise 1e-4 (start covariance at the same level),
//! then 300 closed-loop missions along that reference (UKF, tracking NMPC, the plant) on the
//! in-process runner. The spread of the true position around the reference, measured over the
//! missions, must match the model's `deviation_covariance` far better than the estimate's own
//! covariance does (which leaves out the tracking error).

use nrb_core::Scenario;
use nrb_core::math;
use nrb_nodes::mission::{self, Estimator, Reference};
use nrb_tests::nrb;
use serde_json::Value;

fn scenario_text() -> String {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/unicycle.toml"
    ))
    .unwrap();
    let edits = [
        (
            "process = [1e-7, 1e-7, 1e-7, 0.0, 0.0]",
            "process = [1e-4, 1e-4, 1e-4, 0.0, 0.0]",
        ),
        ("measurement = 1e-7", "measurement = 1e-4"),
        (
            "covariance = [0.1, 0.1, 0.1, 1e-4, 1e-4]",
            "covariance = [1e-4, 1e-4, 1e-4, 1e-4, 1e-4]",
        ),
        ("steps = 1000", "allocation = \"iterative\""),
        (
            "check = \"dr\"",
            "check = \"gaussian\"\ncovariance = \"closed_loop\"",
        ),
    ];
    let mut text = text;
    for (old, new) in edits {
        assert!(text.contains(old), "{old}");
        text = text.replacen(old, new, 1);
    }
    text
}

/// `[xx, xy, yy]` of a JSON matrix's position block.
fn position_block(m: &Value) -> [f64; 3] {
    let f = |i: usize, j: usize| m[i][j].as_f64().unwrap();
    [f(0, 0), f(0, 1), f(1, 1)]
}

#[test]
fn the_closed_loop_model_predicts_the_true_spread_around_the_reference() {
    let text = scenario_text();
    let path = std::env::temp_dir().join(format!("nrb-closed-loop-{}.toml", std::process::id()));
    std::fs::write(&path, &text).unwrap();
    let out_path = path.with_extension("json");
    let out = nrb(&[
        "plan",
        path.to_str().unwrap(),
        "--iterations",
        "400",
        "--out",
        out_path.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    std::fs::remove_file(&out_path).ok();
    std::fs::remove_file(&path).ok();
    assert_eq!(doc["covariance"], "closed_loop");
    let traj = doc["trajectory"].as_array().unwrap();
    let s = Scenario::from_toml_str(&text, "closed-loop test").unwrap();
    let reference = Reference::from_plan_json(&doc, s.model.robot_dim()).unwrap();

    let trials = 300;
    let steps = traj.len() - 1;
    // Per step: Σ of (true − reference) products over the trials still running.
    let mut sums = vec![[0.0f64; 3]; steps + 1];
    let mut counts = vec![0usize; steps + 1];
    for k in 0..trials {
        let trial = mission::run(&s, &reference, 1000 + k as u64, Estimator::Ukf, true).unwrap();
        for (t, p) in trial.path.iter().enumerate().take(steps + 1).skip(1) {
            let r = &reference.states[t];
            let (dx, dy) = (p[0] - r[0], p[1] - r[1]);
            sums[t][0] += dx * dx;
            sums[t][1] += dx * dy;
            sums[t][2] += dy * dy;
            counts[t] += 1;
        }
    }
    // Mean over the steps of the measured trace, the model's and the estimate's, on the steps
    // that nine in ten missions reach (near the goal, missions end at different steps).
    let (mut measured, mut model, mut estimate) = (0.0, 0.0, 0.0);
    let mut used = 0;
    for t in 1..=steps {
        if counts[t] * 10 < trials * 9 {
            continue;
        }
        used += 1;
        let n = counts[t] as f64;
        measured += (sums[t][0] + sums[t][2]) / n;
        let d = position_block(&traj[t]["deviation_covariance"]);
        model += d[0] + d[2];
        let e = position_block(&traj[t]["covariance"]);
        estimate += e[0] + e[2];
    }
    assert!(used >= 100, "only {used} steps reached by most missions");
    let ratio_model = measured / model;
    let ratio_estimate = measured / estimate;
    eprintln!(
        "over {used} steps: measured/model {ratio_model:.3}, measured/estimate {ratio_estimate:.3}"
    );
    assert!(
        (0.5..2.0).contains(&ratio_model),
        "the closed-loop model is off by {ratio_model}"
    );
    assert!(
        math::ln(ratio_model).abs() < math::ln(ratio_estimate).abs(),
        "the estimate's covariance ({ratio_estimate}) explains the spread better than the model ({ratio_model})"
    );
}
