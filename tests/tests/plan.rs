//! `nrb plan` through the real program, checked by an independent re-implementation of the DR
//! condition that reads only the JSON: every step of the returned trajectory satisfies the
//! tightened face disjunction with the risk allocation the JSON reports, stays in the world, and
//! its segments miss the inflated obstacles. DR plans keep more clearance than Gaussian ones.

use nrb_tests::nrb;
use serde_json::Value;

fn plan(check: &str) -> Value {
    plan_file("tests/fixtures/plan_small.toml", check, None)
}

fn plan_file(scenario: &str, check: &str, iterations: Option<&str>) -> Value {
    let name = scenario.replace('/', "_");
    let out_path = std::env::temp_dir().join(format!(
        "nrb-plan-test-{name}-{check}-{}.json",
        std::process::id()
    ));
    let mut args = vec![
        "plan",
        scenario,
        "--check",
        check,
        "--out",
        out_path.to_str().unwrap(),
    ];
    if let Some(n) = iterations {
        args.extend(["--iterations", n]);
    }
    let out = nrb(&args);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    std::fs::remove_file(&out_path).ok();
    doc
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

/// Standard normal quantile by bisection on erfc-free series: accurate enough for a check.
fn gaussian_factor(alpha: f64) -> f64 {
    // Φ(x) via the complementary error function's continued fraction is overkill here; use a
    // high-precision rational approximation (Abramowitz–Stegun 26.2.23) for the upper tail.
    let p = alpha;
    let t = (-2.0 * p.ln()).sqrt();
    let (c0, c1, c2) = (2.515517, 0.802853, 0.010328);
    let (d1, d2, d3) = (1.432788, 0.189269, 0.001308);
    t - (c0 + c1 * t + c2 * t * t) / (1.0 + d1 * t + d2 * t * t + d3 * t * t * t)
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
    let factor = |alpha: f64| {
        if dr {
            ((1.0 - alpha) / alpha).sqrt()
        } else {
            gaussian_factor(alpha)
        }
    };
    let traj = doc["trajectory"].as_array().unwrap();
    assert!(traj.len() > 1);
    let radius = f(&doc["robot_radius_m"]);
    let world = &doc["world"];
    let (wx, wy) = (
        [f(&world["x"][0]) + radius, f(&world["x"][1]) - radius],
        [f(&world["y"][0]) + radius, f(&world["y"][1]) - radius],
    );
    let world_factor = doc["risk"]["alpha_world_side"].as_f64().map_or(0.0, factor);
    let mut clearance = f64::INFINITY;
    for k in 1..traj.len() {
        let m: Vec<f64> = traj[k]["mean"].as_array().unwrap().iter().map(f).collect();
        let c: Vec<Vec<f64>> = traj[k]["covariance"]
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
        for (a, b) in [
            ([1.0, 0.0], wx[1]),
            ([-1.0, 0.0], -wx[0]),
            ([0.0, 1.0], wy[1]),
            ([0.0, -1.0], -wy[0]),
        ] {
            assert!(
                b - (a[0] * p[0] + a[1] * p[1]) - world_factor * sd(a, d) > 0.0,
                "step {k} leaves the world"
            );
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
            let k_i = factor(f(&doc["risk"]["alpha_per_obstacle"][i]));
            let s = [
                [d[0][0] + sc[0][0], d[0][1] + sc[0][1]],
                [d[1][0] + sc[1][0], d[1][1] + sc[1][1]],
            ];
            let best = pg
                .normals
                .iter()
                .zip(&pg.offsets)
                .map(|(a, b)| a[0] * p[0] + a[1] * p[1] - b - k_i * sd(*a, s))
                .fold(f64::NEG_INFINITY, f64::max);
            assert!(
                best > 0.0,
                "step {k}: obstacle {i} violates the {} condition (margin {best})",
                doc["check"]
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
