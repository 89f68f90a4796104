//! `nrb steer` through the real program: the JSON echoes the problem, and an independent check
//! here (not the library) re-verifies it: states follow the Euler dynamics of the inputs, inputs
//! and positions respect their bounds, and the reported cost is the cost of those trajectories.

use nrb_core::math;
use nrb_tests::{nrb, nrb_ok};
use serde_json::Value;

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().unwrap().iter().map(floats).collect()
}

fn quad(m: &[Vec<f64>], e: &[f64]) -> f64 {
    (0..e.len())
        .map(|i| (0..e.len()).map(|j| e[i] * m[i][j] * e[j]).sum::<f64>())
        .sum()
}

fn step(p: &Value, x: &[f64], u: &[f64]) -> Vec<f64> {
    let dt = p["dt"].as_f64().unwrap();
    match p["model"].as_str().unwrap() {
        "unicycle" => vec![
            x[0] + dt * u[0] * math::cos(x[2]),
            x[1] + dt * u[0] * math::sin(x[2]),
            x[2] + dt * u[1],
        ],
        _ => {
            let l = p["wheelbase"].as_f64().unwrap();
            vec![
                x[0] + dt * x[3] * math::cos(x[2]),
                x[1] + dt * x[3] * math::sin(x[2]),
                x[2] + dt * x[3] * math::tan(u[1]) / l,
                x[3] + dt * u[0],
            ]
        }
    }
}

fn check(args: &[&str]) -> Value {
    let out = nrb_ok(args);
    let d: Value = serde_json::from_slice(&out.stdout).unwrap();
    let p = &d["problem"];
    assert_eq!(d["status"], "converged");
    let (xs, us) = (rows(&d["states"]), rows(&d["inputs"]));
    let n = p["horizon"].as_u64().unwrap() as usize;
    assert_eq!((xs.len(), us.len()), (n + 1, n));
    assert_eq!(xs[0], floats(&p["from"]));
    let (umin, umax) = (floats(&p["u_min"]), floats(&p["u_max"]));
    let to = floats(&p["to"]);
    let (q, r, qt) = (rows(&p["Q"]), rows(&p["R"]), rows(&p["Q_terminal"]));
    let mut cost = 0.0;
    for k in 0..n {
        let next = step(p, &xs[k], &us[k]);
        for (a, b) in next.iter().zip(&xs[k + 1]) {
            assert!((a - b).abs() <= 1e-8, "dynamics defect at stage {k}");
        }
        for j in 0..2 {
            assert!(us[k][j] >= umin[j] - 1e-9 && us[k][j] <= umax[j] + 1e-9);
        }
        for (i, (lo, hi)) in p["x_min"]
            .as_array()
            .unwrap()
            .iter()
            .zip(p["x_max"].as_array().unwrap())
            .enumerate()
        {
            if let (Some(lo), Some(hi)) = (lo.as_f64(), hi.as_f64()) {
                assert!(xs[k + 1][i] >= lo - 1e-9 && xs[k + 1][i] <= hi + 1e-9);
            }
        }
        let e: Vec<f64> = xs[k].iter().zip(&to).map(|(a, b)| a - b).collect();
        cost += quad(&q, &e) + quad(&r, &us[k]);
    }
    let e: Vec<f64> = xs[n].iter().zip(&to).map(|(a, b)| a - b).collect();
    cost += quad(&qt, &e);
    let reported = d["cost"].as_f64().unwrap();
    assert!(
        (cost - reported).abs() <= 1e-9 * reported.abs().max(1.0),
        "{cost} vs {reported}"
    );
    assert!(d["solve_seconds"].as_f64().unwrap() > 0.0);
    d
}

#[test]
fn unicycle_steer_json_is_self_consistent() {
    let d = check(&[
        "steer",
        "scenarios/unicycle.toml",
        "--from",
        "4,4,0",
        "--to",
        "3,3.2,-1",
    ]);
    assert_eq!(d["problem"]["horizon"], 30);
}

#[test]
fn bicycle_steer_json_is_self_consistent() {
    let d = check(&[
        "steer",
        "scenarios/bicycle.toml",
        "--from",
        "-75,-45,4.712,0",
        "--to",
        "-78,-52,4.5,0",
    ]);
    assert_eq!(d["problem"]["wheelbase"], 2.9);
}

#[test]
fn terminal_position_constraint_is_met() {
    let d = check(&[
        "steer",
        "scenarios/unicycle.toml",
        "--from",
        "4,4,0",
        "--to",
        "3.5,3.5,0",
        "--terminal",
        "position",
    ]);
    let last = floats(d["states"].as_array().unwrap().last().unwrap());
    assert!((last[0] - 3.5).abs() < 1e-8 && (last[1] - 3.5).abs() < 1e-8);
}

#[test]
fn wrong_state_sizes_exit_2() {
    let out = nrb(&[
        "steer",
        "scenarios/unicycle.toml",
        "--from",
        "4,4",
        "--to",
        "1,1,1",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--from: expected 3"));
    let out = nrb(&[
        "steer",
        "scenarios/unicycle.toml",
        "--from",
        "4,4,nan",
        "--to",
        "1,1,1",
    ]);
    assert_eq!(out.status.code(), Some(2));
}
