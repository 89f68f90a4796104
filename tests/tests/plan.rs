//! `nrb plan` through the real program, checked by an independent re-implementation of the DR
//! condition that reads only the JSON: every step of the returned trajectory satisfies the
//! face disjunction at the risk the JSON allocates to it (the bound itself — Cantelli's
//! `σ²/(σ²+m²)` or the Gaussian tail — computed here and compared with α, no factor or quantile
//! of the planner's), the allocated risks sum to at most β, every step stays in the world, and
//! the segments miss the inflated obstacles. DR plans keep more clearance than Gaussian ones;
//! at noise 1e-4 the uniform split finds nothing and the iterative allocation does.

use nrb_tests::nrb;
use serde_json::Value;

fn plan(check: &str) -> Value {
    plan_file("tests/fixtures/plan_small.toml", check, None)
}

fn plan_file(scenario: &str, check: &str, iterations: Option<&str>) -> Value {
    let mut args = vec!["--check", check];
    if let Some(n) = iterations {
        args.extend(["--iterations", n]);
    }
    let (code, doc, stderr) = plan_with(scenario, &args);
    assert_eq!(code, Some(0), "{stderr}");
    doc
}

/// `nrb plan SCENARIO ARGS… --out FILE`: the exit code, the JSON and the standard error.
fn plan_with(scenario: &str, extra: &[&str]) -> (Option<i32>, Value, String) {
    let name = format!("{scenario}{}", extra.join("")).replace(['/', '.', '-'], "_");
    let out_path =
        std::env::temp_dir().join(format!("nrb-plan-test-{name}-{}.json", std::process::id()));
    let mut args = vec!["plan", scenario, "--out", out_path.to_str().unwrap()];
    args.extend_from_slice(extra);
    let out = nrb(&args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let text = std::fs::read_to_string(&out_path)
        .unwrap_or_else(|e| panic!("no plan written ({e}): {stderr}"));
    let doc: Value = serde_json::from_str(&text).unwrap();
    std::fs::remove_file(&out_path).ok();
    (out.status.code(), doc, stderr)
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

/// The risk bound of one half-plane constraint with mean margin `m` and deviation `sd` along
/// its normal: Cantelli's `σ² / (σ² + m²)` (DR) or the Gaussian tail `Φ(−m/σ)`; 1 when the mean
/// violates it.
fn face_bound(dr: bool, m: f64, sd: f64) -> f64 {
    if m <= 0.0 {
        return 1.0;
    }
    if sd == 0.0 {
        return 0.0;
    }
    if dr {
        sd * sd / (sd * sd + m * m)
    } else {
        0.5 * libm::erfc(m / sd / std::f64::consts::SQRT_2)
    }
}

struct Poly {
    normals: Vec<[f64; 2]>,
    offsets: Vec<f64>,
    vertices: Vec<[f64; 2]>,
}

fn poly(vertices: Vec<[f64; 2]>) -> Poly {
    let n = vertices.len();
    let mut normals = Vec::new();
    let mut offsets = Vec::new();
    for i in 0..n {
        let (a, b) = (vertices[i], vertices[(i + 1) % n]);
        let e = [b[0] - a[0], b[1] - a[1]];
        let l = (e[0] * e[0] + e[1] * e[1]).sqrt();
        let nrm = [e[1] / l, -e[0] / l];
        normals.push(nrm);
        offsets.push(nrm[0] * a[0] + nrm[1] * a[1]);
    }
    Poly {
        normals,
        offsets,
        vertices,
    }
}

fn distance_outside(p: &Poly, q: [f64; 2]) -> f64 {
    let inside = p
        .normals
        .iter()
        .zip(&p.offsets)
        .all(|(a, b)| a[0] * q[0] + a[1] * q[1] <= *b);
    if inside {
        return 0.0;
    }
    let n = p.vertices.len();
    (0..n)
        .map(|i| {
            let (a, b) = (p.vertices[i], p.vertices[(i + 1) % n]);
            let ab = [b[0] - a[0], b[1] - a[1]];
            let t = (((q[0] - a[0]) * ab[0] + (q[1] - a[1]) * ab[1])
                / (ab[0] * ab[0] + ab[1] * ab[1]))
                .clamp(0.0, 1.0);
            ((q[0] - a[0] - t * ab[0]).powi(2) + (q[1] - a[1] - t * ab[1]).powi(2)).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Re-verifies the plan; returns the smallest distance of a trajectory mean to an inflated
/// obstacle.
fn verify(doc: &Value) -> f64 {
    assert_eq!(doc["status"], "found");
    let dr = doc["check"] == "dr";
    let traj = doc["trajectory"].as_array().unwrap();
    assert!(traj.len() > 1);
    let radius = f(&doc["robot_radius_m"]);
    let world = &doc["world"];
    let (wx, wy) = (
        [f(&world["x"][0]) + radius, f(&world["x"][1]) - radius],
        [f(&world["y"][0]) + radius, f(&world["y"][1]) - radius],
    );
    let mut clearance = f64::INFINITY;
    let mut spent = 0.0;
    for k in 1..traj.len() {
        // The risk this step's constraints were given.
        let risk = &traj[k]["risk"];
        let alpha_obstacle = |i: usize| f(&risk["obstacles"][i]);
        let alpha_sides: Option<Vec<f64>> = risk["world_sides"]
            .as_array()
            .map(|a| a.iter().map(f).collect());
        spent += risk["obstacles"]
            .as_array()
            .unwrap()
            .iter()
            .map(f)
            .sum::<f64>()
            + alpha_sides.as_ref().map_or(0.0, |a| a.iter().sum());
        let m: Vec<f64> = traj[k]["mean"].as_array().unwrap().iter().map(f).collect();
        // The covariance the check used: the true state's around the reference in the
        // closed-loop mode, else the estimate's.
        let checked = match &traj[k]["deviation_covariance"] {
            Value::Null => &traj[k]["covariance"],
            deviation => deviation,
        };
        let c: Vec<Vec<f64>> = checked
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_array().unwrap().iter().map(f).collect())
            .collect();
        let prev: Vec<f64> = traj[k - 1]["mean"]
            .as_array()
            .unwrap()
            .iter()
            .map(f)
            .collect();
        let p = [m[0], m[1]];
        let d = [[c[0][0], c[0][1]], [c[1][0], c[1][1]]];
        let sd = |a: [f64; 2], s: [[f64; 2]; 2]| {
            (a[0] * a[0] * s[0][0] + 2.0 * a[0] * a[1] * s[0][1] + a[1] * a[1] * s[1][1]).sqrt()
        };
        // Sides in the order x max, y max, x min, y min.
        for (side, (a, b)) in [
            ([1.0, 0.0], wx[1]),
            ([0.0, 1.0], wy[1]),
            ([-1.0, 0.0], -wx[0]),
            ([0.0, -1.0], -wy[0]),
        ]
        .into_iter()
        .enumerate()
        {
            let m = b - (a[0] * p[0] + a[1] * p[1]);
            match &alpha_sides {
                Some(alpha) => {
                    let bound = face_bound(dr, m, sd(a, d));
                    assert!(
                        bound <= alpha[side] && m > 0.0,
                        "step {k}: world side {side} needs risk {bound}, given {}",
                        alpha[side]
                    );
                }
                None => assert!(m > 0.0, "step {k} leaves the world"),
            }
        }
        for (i, o) in doc["obstacles"].as_array().unwrap().iter().enumerate() {
            let mut verts: Vec<[f64; 2]> = o["vertices"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| [f(&v[0]), f(&v[1])])
                .collect();
            let mut sc = [
                [f(&o["covariance"][0][0]), f(&o["covariance"][0][1])],
                [f(&o["covariance"][1][0]), f(&o["covariance"][1][1])],
            ];
            // A moving obstacle is where its constant velocity has taken it at this step.
            let t = f(&traj[k]["step"]) * f(&doc["dt_s"]);
            let (vx, vy) = (f(&o["velocity_mps"][0]), f(&o["velocity_mps"][1]));
            for v in verts.iter_mut() {
                v[0] += vx * t;
                v[1] += vy * t;
            }
            if let Some(j) = o["state_index"].as_u64() {
                let j = j as usize;
                let cx = verts.iter().map(|v| v[0]).sum::<f64>() / verts.len() as f64;
                let cy = verts.iter().map(|v| v[1]).sum::<f64>() / verts.len() as f64;
                for v in verts.iter_mut() {
                    v[0] += m[j] - cx;
                    v[1] += m[j + 1] - cy;
                }
                sc = [[c[j][j], c[j][j + 1]], [c[j + 1][j], c[j + 1][j + 1]]];
            }
            let pg = poly(verts);
            let s = [
                [d[0][0] + sc[0][0], d[0][1] + sc[0][1]],
                [d[1][0] + sc[1][0], d[1][1] + sc[1][1]],
            ];
            // The disjunction holds at risk α if some face's bound is within α.
            let best = pg
                .normals
                .iter()
                .zip(&pg.offsets)
                .map(|(a, b)| face_bound(dr, a[0] * p[0] + a[1] * p[1] - b, sd(*a, s)))
                .fold(1.0, f64::min);
            assert!(
                best <= alpha_obstacle(i) && best < 1.0,
                "step {k}: obstacle {i} violates the {} condition (needs risk {best}, given {})",
                doc["check"],
                alpha_obstacle(i)
            );
            // The segment from the previous mean: dense samples stay outside the polygon.
            for s in 0..=200 {
                let t = s as f64 / 200.0;
                let q = [
                    prev[0] + t * (p[0] - prev[0]),
                    prev[1] + t * (p[1] - prev[1]),
                ];
                assert!(
                    distance_outside(&pg, q) > 0.0,
                    "step {k}: segment crosses obstacle {i}"
                );
            }
            clearance = clearance.min(distance_outside(&pg, p));
        }
    }
    // Boole: the risks allocated over the steps and constraints stay within β (up to the
    // rounding of this sum's own order).
    if let Some(beta) = doc["risk"]["beta"].as_f64() {
        assert!(
            spent <= beta * (1.0 + 1e-12),
            "the allocated risks sum to {spent} > β = {beta}"
        );
        let reported = f(&doc["risk"]["spent"]);
        assert!(
            (reported - spent).abs() <= 1e-9 * beta,
            "{reported} vs {spent}"
        );
    }
    clearance
}

#[test]
fn dr_plan_passes_an_independent_check_and_keeps_more_clearance_than_gaussian() {
    let dr = plan("dr");
    let gaussian = plan("gaussian");
    let c_dr = verify(&dr);
    let c_g = verify(&gaussian);
    eprintln!("minimum clearance: dr {c_dr:.4} m, gaussian {c_g:.4} m");
    assert!(
        c_dr > c_g,
        "DR clearance {c_dr} is not larger than Gaussian {c_g}"
    );
    // The JSON echoes the allocation it was checked with.
    assert!(dr["risk"]["alpha_step"].as_f64().unwrap() > 0.0);
    assert_eq!(
        dr["tree"].as_array().unwrap().len(),
        dr["nodes"].as_u64().unwrap() as usize
    );
}

/// The crossing box moves at 0.15 m/s: the plan is checked at every step against the box's
/// position at that step's absolute time.
#[test]
fn moving_obstacle_plan_passes_the_time_indexed_check() {
    let doc = plan_file("scenarios/moving_obstacle.toml", "dr", Some("120"));
    let clearance = verify(&doc);
    assert!(clearance > 0.0);
    assert!(doc["obstacles"][0]["velocity_mps"][1].as_f64().unwrap() > 0.0);
}

#[test]
fn no_path_exits_1_with_the_json_written() {
    let out_path = std::env::temp_dir().join(format!("nrb-plan-none-{}.json", std::process::id()));
    let out = nrb(&[
        "plan",
        "tests/fixtures/plan_small.toml",
        "--iterations",
        "2",
        "--out",
        out_path.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    assert_eq!(doc["status"], "not_found");
    std::fs::remove_file(&out_path).ok();
}

/// The paper's unicycle world at noise 1e-4 (σ = 1 cm): the uniform Boole split over 1000 steps
/// finds nothing and names the world boundary as what rejected every edge; the iterative
/// allocation finds a plan that passes the independent check within β; the path allocation
/// (β over the path's own steps) is refused by the budget, as its per-step share is still
/// β/T.
#[test]
fn at_noise_1e_4_the_iterative_allocation_finds_a_checked_dr_plan() {
    let scenario = std::env::temp_dir().join(format!("nrb-plan-1e-4-{}.toml", std::process::id()));
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/unicycle.toml"
    ))
    .unwrap()
    .replace(
        "process = [1e-7, 1e-7, 1e-7, 0.0, 0.0]",
        "process = [1e-4, 1e-4, 1e-4, 0.0, 0.0]",
    )
    .replace("measurement = 1e-7", "measurement = 1e-4");
    assert!(text.contains("measurement = 1e-4"));
    std::fs::write(&scenario, text).unwrap();
    let path = scenario.to_str().unwrap();

    let (code, uniform, stderr) = plan_with(path, &["--iterations", "300"]);
    assert_eq!(code, Some(1), "{stderr}");
    assert_eq!(uniform["status"], "not_found");
    let diagnosis = uniform["diagnosis"].as_str().unwrap();
    assert!(diagnosis.contains("world boundary"), "{diagnosis}");
    assert!(stderr.contains("no path: "), "{stderr}");
    let rejections = uniform["rejections"].as_array().unwrap();
    let world = rejections
        .iter()
        .find(|r| r["constraint"]["kind"] == "world")
        .expect("the world's rejections");
    // Every candidate edge was rejected, by the world sides' margin of k(α) σ ≈ 490 σ.
    assert_eq!(
        world["too_close"].as_u64(),
        uniform["infeasible_edges"].as_u64()
    );
    let required = world["required_m"][0].as_f64().unwrap();
    assert!(required > 1.0, "{required}");

    let (code, iterative, stderr) =
        plan_with(path, &["--iterations", "400", "--allocation", "iterative"]);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(iterative["risk"]["allocation"], "iterative");
    verify(&iterative);
    assert!(f(&iterative["risk"]["spent"]) <= 0.1);

    let (code, path_doc, stderr) =
        plan_with(path, &["--iterations", "100", "--allocation", "path"]);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        path_doc["rejections"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r["over_budget"].as_u64().unwrap() > 0),
        "{}",
        path_doc["diagnosis"]
    );
    std::fs::remove_file(&scenario).ok();
}

/// The path allocation on a world where it finds a path: every step gets `β share / T`, which
/// the independent check re-verifies, and the fixed fields report that split.
#[test]
fn path_allocation_plans_are_checked_at_beta_over_their_own_steps() {
    let doc = plan_file_with("tests/fixtures/plan_small.toml", &["--allocation", "path"]);
    verify(&doc);
    let steps = doc["trajectory"].as_array().unwrap().len() - 1;
    let alpha = f(&doc["risk"]["alpha_step"]);
    assert!(
        (alpha - 0.1 / steps as f64).abs() < 1e-15,
        "{alpha} for {steps} steps"
    );
    let gaussian = plan_file_with(
        "tests/fixtures/plan_small.toml",
        &["--allocation", "iterative", "--check", "gaussian"],
    );
    verify(&gaussian);
}

fn plan_file_with(scenario: &str, extra: &[&str]) -> Value {
    let (code, doc, stderr) = plan_with(scenario, extra);
    assert_eq!(code, Some(0), "{stderr}");
    doc
}

/// The closed-loop mode at noise 1e-5 (start covariance at that level): the DR plan passes the
/// independent check against the true state's covariance it reports, which is wider than the
/// estimate's.
#[test]
fn closed_loop_dr_plans_pass_the_check_on_the_deviation_covariance() {
    let scenario = std::env::temp_dir().join(format!("nrb-plan-cl-{}.toml", std::process::id()));
    let mut text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/unicycle.toml"
    ))
    .unwrap();
    for (old, new) in [
        (
            "process = [1e-7, 1e-7, 1e-7, 0.0, 0.0]",
            "process = [1e-5, 1e-5, 1e-5, 0.0, 0.0]",
        ),
        ("measurement = 1e-7", "measurement = 1e-5"),
        (
            "covariance = [0.1, 0.1, 0.1, 1e-4, 1e-4]",
            "covariance = [1e-5, 1e-5, 1e-5, 1e-4, 1e-4]",
        ),
    ] {
        assert!(text.contains(old), "{old}");
        text = text.replacen(old, new, 1);
    }
    std::fs::write(&scenario, text).unwrap();
    let doc = plan_file_with(
        scenario.to_str().unwrap(),
        &[
            "--iterations",
            "400",
            "--allocation",
            "iterative",
            "--covariance",
            "closed-loop",
        ],
    );
    std::fs::remove_file(&scenario).ok();
    assert_eq!(doc["covariance"], "closed_loop");
    verify(&doc);
    // Wider than the estimate's on average: the tracking error is in it.
    let traj = doc["trajectory"].as_array().unwrap();
    let trace = |m: &Value| m[0][0].as_f64().unwrap() + m[1][1].as_f64().unwrap();
    let (deviation, estimate): (f64, f64) = traj[1..]
        .iter()
        .map(|p| (trace(&p["deviation_covariance"]), trace(&p["covariance"])))
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    assert!(deviation > estimate, "{deviation} vs {estimate}");
}

/// `--resteer` overrides the scenario's `planner.resteer` (the bicycle's default is `rollout`),
/// the JSON says which, every plan passes the independent check, and the flag reaches the
/// planner: the three make descendants of rewired nodes differently, so the trees differ.
#[test]
fn the_resteer_flag_reaches_the_planner() {
    let rollout = plan_file_with("scenarios/bicycle.toml", &[]);
    let warm = plan_file_with("scenarios/bicycle.toml", &["--resteer", "warm"]);
    let cold = plan_file_with("scenarios/bicycle.toml", &["--resteer", "cold"]);
    assert_eq!(rollout["resteer"], "rollout");
    assert_eq!(warm["resteer"], "warm");
    assert_eq!(cold["resteer"], "cold");
    for doc in [&rollout, &warm] {
        assert!(
            f(&doc["resteer_calls"]) > 0.0,
            "no re-steers: {}",
            doc["resteer"]
        );
        verify(doc);
    }
    verify(&cold);
    assert_ne!(warm["cost"], cold["cost"]);
    assert_ne!(rollout["cost"], warm["cost"]);
}

/// `--rollout-reach M` bounds how far rolled-out nodes move (the JSON's `rollout_reach_m`, null
/// without it), changes the tree, passes the independent check, and is refused, naming the
/// flag, with a non-positive distance or with re-steers that are not rolled out.
#[test]
fn the_rollout_reach_flag_reaches_the_planner() {
    let args = [
        "--resteer",
        "rollout",
        "--iterations",
        "300",
        "--goal-nodes",
        "0",
    ];
    let free = plan_file_with("scenarios/unicycle.toml", &args);
    let held = plan_file_with(
        "scenarios/unicycle.toml",
        &[&args[..], &["--rollout-reach", "0.5"]].concat(),
    );
    assert!(free["rollout_reach_m"].is_null());
    assert_eq!(held["rollout_reach_m"], 0.5);
    assert_ne!(free["cost"], held["cost"]);
    verify(&held);
    for bad in [
        &["--resteer", "rollout", "--rollout-reach", "0"][..],
        &["--resteer", "rollout", "--rollout-reach", "inf"][..],
        &["--resteer", "cold", "--rollout-reach", "1"][..],
    ] {
        let out = nrb(&[&["plan", "scenarios/unicycle.toml"][..], bad].concat());
        assert_eq!(out.status.code(), Some(2), "{bad:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("--rollout-reach"), "{stderr}");
    }
}

/// `--sampling informed` overrides the scenario's `planner.sampling` (`uniform`): the JSON says
/// which, the informed plan redraws samples once its path exists (the uniform plan never does),
/// its summary line says how many, and it passes the independent check.
#[test]
fn the_sampling_flag_reaches_the_planner() {
    let args = ["--iterations", "400", "--goal-nodes", "0"];
    let uniform = plan_file_with("scenarios/unicycle.toml", &args);
    let (code, informed, stderr) = plan_with(
        "scenarios/unicycle.toml",
        &[&args[..], &["--sampling", "informed"]].concat(),
    );
    assert_eq!(code, Some(0), "{stderr}");
    let said = format!(
        ", {} draws rejected by informed sampling",
        informed["rejected_samples"]
    );
    assert!(stderr.contains(&said), "{stderr}");
    assert_eq!(uniform["sampling"], "uniform");
    assert_eq!(informed["sampling"], "informed");
    assert_eq!(f(&uniform["rejected_samples"]), 0.0);
    assert!(
        informed["cost"].is_number(),
        "no path to inform the sampling"
    );
    assert!(f(&informed["rejected_samples"]) > 0.0);
    verify(&informed);
}

/// The paper's bicycle comparison: the EKF propagates the planner's distributions when asked,
/// the JSON says so, and its plan passes the same independent check as the UKF's.
#[test]
fn bicycle_plans_with_the_ekf_propagation_pass_the_check() {
    let (code, ukf, stderr) = plan_with("scenarios/bicycle.toml", &[]);
    assert_eq!(code, Some(0), "{stderr}");
    // Into a pipe, progress is plain lines: no carriage return or escape code.
    assert!(!stderr.contains(['\r', '\x1b']), "{stderr:?}");
    let ekf = plan_file_with("scenarios/bicycle.toml", &["--estimator", "ekf"]);
    assert_eq!(ukf["estimator"], "ukf");
    assert_eq!(ekf["estimator"], "ekf");
    verify(&ukf);
    verify(&ekf);
    // The flag reached the filter: after one iteration each tree holds the same edge from the
    // root (the same sample, steered from the same start at the same cost), propagated by two
    // filters.
    let first = |estimator: &str| {
        let (code, doc, stderr) = plan_with(
            "scenarios/bicycle.toml",
            &["--iterations", "1", "--estimator", estimator],
        );
        assert!(matches!(code, Some(0 | 1)), "{stderr}");
        assert_eq!(doc["nodes"], 2, "{stderr}");
        doc["tree"][1].clone()
    };
    let (a, b) = (first("ukf"), first("ekf"));
    assert_eq!((&a["parent"], &a["cost"]), (&b["parent"], &b["cost"]));
    assert_ne!(a["covariance"], b["covariance"]);
}

/// Sizes past the limits are bad input naming the flag (exit 2), before any work.
#[test]
fn iterations_past_the_limit_are_refused() {
    let out = nrb(&["plan", "scenarios/unicycle.toml", "--iterations", "1000000"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--iterations 1000000"), "{stderr}");
    let out = nrb(&[
        "montecarlo",
        "tests/fixtures/plan_small.toml",
        "--trials",
        "2000000",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--trials 2000000"), "{stderr}");
}

/// `--edge-solver interior_point` overrides the scenario's `planner.edge_solver` (`sqp`): the
/// JSON says which, the edges differ (another solver's optima, equal only to its tolerance), and
/// the plan passes the independent check.
#[test]
fn the_edge_solver_flag_reaches_the_planner() {
    let args = ["--iterations", "400", "--goal-nodes", "0"];
    let sqp = plan_file_with("scenarios/unicycle.toml", &args);
    let ip = plan_file_with(
        "scenarios/unicycle.toml",
        &[&args[..], &["--edge-solver", "interior_point"]].concat(),
    );
    assert_eq!(sqp["edge_solver"], "sqp");
    assert_eq!(ip["edge_solver"], "interior_point");
    assert_ne!(sqp["tree"], ip["tree"], "the flag changed no edge");
    verify(&ip);
}
