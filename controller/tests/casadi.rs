//! The NMPC against CasADi + IPOPT on the committed fixtures of
//! `controller/reference/casadi_nmpc.py`: 20 seeded steering problems per model and 10 tracking
//! problems per model, same formulation, bounds and initial guess, and 60 random steering
//! problems per model of the class a planner poses with 100 more held out and, for the unicycle,
//! 200 more drawn after its pursuit guess was designed (at the end of this file; those start from
//! the scenario's guess, IPOPT from the straight line). Where both reach the same local optimum
//! (state trajectories within 1e-2), the objectives agree to 1e-6 relative; every solution of
//! ours is feasible to 1e-8, and every
//! converged one passes our KKT check (stationarity relative to the gradient ≤ 1e-6). Some
//! bicycle problems are degenerate (the steering angle is nearly free where the speed is nearly
//! zero): there the SQP can stop at its iteration cap, with the objective already at IPOPT's to
//! 1e-6; that is reported as `MaxIterations` and counted.

use nalgebra::{SMatrix, SVector};
use nrb_controller::{Nmpc, NmpcConfig, SolveStatus, Terminal};
use nrb_core::RobotModel;
use nrb_core::scenario::SteeringSolver;
use serde_json::Value;

fn fixture(case: &str) -> Value {
    let path = format!(
        "{}/../tests/fixtures/casadi/{case}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap_or(f64::NAN))
        .collect()
}

fn bound(v: &Value, infinite: f64) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap_or(infinite))
        .collect()
}

/// Two solutions are the same local optimum when their state trajectories agree to 1 cm / 0.01
/// rad: the bicycle problems have valleys flat to 1e-7 in the objective along which both solvers
/// stop a few millimetres apart.
const SAME_OPTIMUM: f64 = 1e-2;

struct Summary {
    sqp_iterations: usize,
    qp_iterations: usize,
    problems: usize,
    converged: usize,
    same_optimum: usize,
    worst_relative_objective: f64,
    worst_violation: f64,
    worst_kkt: f64,
}

fn run<const NX: usize>(case: &str) -> Summary {
    let doc = fixture(case);
    let robot = match doc["model"].as_str().unwrap() {
        "unicycle" => RobotModel::Unicycle,
        _ => RobotModel::Bicycle {
            wheelbase_m: doc["wheelbase"].as_f64().unwrap(),
        },
    };
    let diag = |k: &str| {
        SMatrix::<f64, NX, NX>::from_diagonal(&SVector::from_column_slice(&floats(&doc[k])))
    };
    let cfg = NmpcConfig::<NX, 2> {
        dt_s: doc["dt"].as_f64().unwrap(),
        q: diag("Q"),
        r: SMatrix::from_diagonal(&SVector::from_column_slice(&floats(&doc["R"]))),
        q_terminal: diag("Q_terminal"),
        u_min: SVector::from_column_slice(&floats(&doc["u_min"])),
        u_max: SVector::from_column_slice(&floats(&doc["u_max"])),
        x_min: SVector::from_column_slice(&bound(&doc["x_min"], f64::NEG_INFINITY)),
        x_max: SVector::from_column_slice(&bound(&doc["x_max"], f64::INFINITY)),
        terminal: Terminal::Free,
        max_iterations: 200,
        warm_start_qp: false,
        tolerance: 1e-9,
        stationarity_tolerance: 1e-7,
    };
    let horizon = doc["horizon"].as_u64().unwrap() as usize;
    let mut nmpc = Nmpc::<NX, 2>::new(robot, cfg, horizon).unwrap();
    let problems = doc["problems"].as_array().unwrap();
    let mut s = Summary {
        sqp_iterations: 0,
        qp_iterations: 0,
        problems: problems.len(),
        converged: 0,
        same_optimum: 0,
        worst_relative_objective: 0.0,
        worst_violation: 0.0,
        worst_kkt: 0.0,
    };
    for (i, p) in problems.iter().enumerate() {
        let vecs =
            |k: &str| -> Vec<Vec<f64>> { p[k].as_array().unwrap().iter().map(floats).collect() };
        let refs = vecs("references");
        nmpc.set_reference(
            |k| SVector::from_column_slice(&refs[k]),
            |_| SVector::zeros(),
        );
        let gx: Vec<SVector<f64, NX>> = vecs("guess_states")
            .iter()
            .map(|v| SVector::from_column_slice(v))
            .collect();
        let gu: Vec<SVector<f64, 2>> = vecs("guess_inputs")
            .iter()
            .map(|v| SVector::from_column_slice(v))
            .collect();
        nmpc.set_guess(&gx, &gu);
        let x0 = SVector::<f64, NX>::from_column_slice(&floats(&p["x0"]));
        let r = nmpc.solve(&x0, &mut || false);
        s.sqp_iterations += r.iterations;
        s.qp_iterations += r.qp_iterations;
        assert!(
            matches!(
                r.status,
                SolveStatus::Converged | SolveStatus::MaxIterations
            ),
            "{case} #{i}: {r:?}"
        );
        if r.status == SolveStatus::Converged {
            s.converged += 1;
        }
        assert!(
            r.constraint_violation <= 1e-8,
            "{case} #{i}: violation {}",
            r.constraint_violation
        );
        s.worst_violation = s.worst_violation.max(r.constraint_violation);
        let ipopt_x = vecs("states");
        let dx = nmpc
            .states()
            .iter()
            .zip(&ipopt_x)
            .map(|(a, b)| (0..NX).map(|j| (a[j] - b[j]).abs()).fold(0.0, f64::max))
            .fold(0.0, f64::max);
        let theirs = p["objective"].as_f64().unwrap();
        let rel = (r.cost - theirs).abs() / theirs.abs().max(1e-12);
        if r.status == SolveStatus::Converged {
            assert!(
                r.kkt_residual <= 1e-6 * r.gradient_scale,
                "{case} #{i}: KKT {r:?}"
            );
            s.worst_kkt = s.worst_kkt.max(r.kkt_residual / r.gradient_scale);
        }
        if dx <= SAME_OPTIMUM && p["ipopt_converged"].as_bool().unwrap() {
            s.same_optimum += 1;
            assert!(
                rel <= 1e-6,
                "{case} #{i}: objective {} vs IPOPT {theirs} (rel {rel:e})",
                r.cost
            );
            s.worst_relative_objective = s.worst_relative_objective.max(rel);
        } else {
            eprintln!(
                "{case} #{i}: a different local optimum (max |Δx| {dx:.2e}): ours {} vs IPOPT {theirs}",
                r.cost
            );
        }
    }
    eprintln!(
        "{case}: mean {:.1} SQP iterations, {:.1} QP iterations per solve",
        s.sqp_iterations as f64 / s.problems as f64,
        s.qp_iterations as f64 / s.problems as f64
    );
    eprintln!(
        "{case}: {}/{} converged, {}/{} at IPOPT's optimum, worst relative objective difference {:.1e}, worst violation {:.1e}, worst relative KKT {:.1e}",
        s.converged,
        s.problems,
        s.same_optimum,
        s.problems,
        s.worst_relative_objective,
        s.worst_violation,
        s.worst_kkt
    );
    s
}

#[test]
fn unicycle_steering_matches_ipopt() {
    let s = run::<3>("steer_unicycle");
    assert!(s.problems >= 20);
    assert_eq!(s.converged, s.problems);
    assert!(
        s.same_optimum * 10 >= s.problems * 9,
        "only {} of {} at IPOPT's optimum",
        s.same_optimum,
        s.problems
    );
}

#[test]
fn bicycle_steering_matches_ipopt() {
    let s = run::<4>("steer_bicycle");
    assert!(s.problems >= 20);
    assert!(
        s.converged * 10 >= s.problems * 7,
        "only {} of {} converged",
        s.converged,
        s.problems
    );
    assert!(
        s.same_optimum * 10 >= s.problems * 8,
        "only {} of {} at IPOPT's optimum",
        s.same_optimum,
        s.problems
    );
}

#[test]
fn unicycle_tracking_matches_ipopt() {
    let s = run::<3>("track_unicycle");
    assert_eq!(s.converged, s.problems);
    assert_eq!(s.same_optimum, s.problems);
}

#[test]
fn bicycle_tracking_matches_ipopt() {
    let s = run::<4>("track_bicycle");
    assert_eq!(s.converged, s.problems);
    assert_eq!(s.same_optimum, s.problems);
}

/// One random problem's outcome: our status, our objective against IPOPT's (signed, relative:
/// negative is better than IPOPT's).
#[derive(Debug)]
struct Outcome {
    status: SolveStatus,
    relative: f64,
    violation: f64,
    qp_iterations: usize,
    method: SteeringSolver,
}

/// The problems of `case` solved as `nrb steer` solves them: the steering configuration of the
/// scenario file (checked to be the fixture's problem), the target, the scenario's initial guess
/// (`[steering] guess`: the unicycle's pursuit rollout, the bicycle's straight line; IPOPT starts
/// from the straight line, so the comparison is with its optimum from the problem's plain start).
fn outcomes<const NX: usize>(
    case: &str,
    scenario: &str,
    steering_keys: &str,
) -> (Vec<Outcome>, SteeringSolver) {
    let doc = fixture(case);
    let path = format!("{}/../scenarios/{scenario}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap();
    let keyed = text.replacen("[steering]\n", &format!("[steering]\n{steering_keys}"), 1);
    assert!(
        steering_keys.is_empty() || keyed != text,
        "{scenario}: no [steering]"
    );
    let s = nrb_core::Scenario::from_toml_str(&keyed, &path).unwrap();
    let cfg = NmpcConfig::<NX, 2>::from_scenario(&s, &s.steering, Terminal::Free).unwrap();
    let diag = |k: &str| {
        SMatrix::<f64, NX, NX>::from_diagonal(&SVector::from_column_slice(&floats(&doc[k])))
    };
    assert_eq!(cfg.q, diag("Q"), "{case} is not {scenario}'s problem");
    assert_eq!(cfg.q_terminal, diag("Q_terminal"));
    assert_eq!(cfg.r.diagonal().as_slice(), floats(&doc["R"]).as_slice());
    assert_eq!(cfg.u_min.as_slice(), floats(&doc["u_min"]).as_slice());
    assert_eq!(cfg.u_max.as_slice(), floats(&doc["u_max"]).as_slice());
    assert_eq!(
        cfg.x_min.as_slice(),
        bound(&doc["x_min"], f64::NEG_INFINITY).as_slice()
    );
    assert_eq!(
        cfg.x_max.as_slice(),
        bound(&doc["x_max"], f64::INFINITY).as_slice()
    );
    assert_eq!(cfg.dt_s, doc["dt"].as_f64().unwrap());
    assert_eq!(s.steering.horizon as u64, doc["horizon"].as_u64().unwrap());
    let mut nmpc = Nmpc::<NX, 2>::new(s.robot(), cfg, s.steering.horizon).unwrap();
    let mut out = Vec::new();
    let mut skipped = 0;
    for (i, p) in doc["problems"].as_array().unwrap().iter().enumerate() {
        let target = SVector::<f64, NX>::from_column_slice(&floats(&p["references"][0]));
        nmpc.set_target(&target);
        let x0 = SVector::<f64, NX>::from_column_slice(&floats(&p["x0"]));
        nmpc.initialize(s.steering_guess, &x0);
        let r = nmpc.solve_by(s.steering_solver, &x0, &mut || false);
        // A problem IPOPT did not solve has no optimum to compare with.
        if !p["ipopt_converged"].as_bool().unwrap() {
            eprintln!(
                "{case} #{i}: IPOPT did not converge ({}), skipped; ours {:?}, violation {:e}",
                p["ipopt_status"], r.status, r.constraint_violation
            );
            skipped += 1;
            continue;
        }
        let theirs = p["objective"].as_f64().unwrap();
        let o = Outcome {
            status: r.status,
            relative: (r.cost - theirs) / theirs.abs().max(1e-12),
            violation: r.constraint_violation,
            qp_iterations: r.qp_iterations,
            method: r.method,
        };
        if o.relative > 1e-4 || o.status != SolveStatus::Converged {
            eprintln!(
                "{case} #{i}: {o:?}, ours {} against IPOPT's {theirs}",
                r.cost
            );
        }
        out.push(o);
    }
    assert!(
        skipped * 50 <= out.len() + skipped,
        "{case}: IPOPT did not converge on {skipped} problems"
    );
    (out, s.steering_solver)
}

/// Problems of the class a planner poses (`user_problems` in the reference script): start and
/// target anywhere in the world, any headings, the bicycle at rest at the start in half of them,
/// each solved as the scenario says (`[steering] guess` and `solver`). What is asserted is where
/// the solver stands, so that it cannot slip back unseen. The target (95% within 1e-4 of
/// IPOPT's objective or better, none unconverged) is met by both models: the unicycle by the SQP
/// from its pursuit guess (every problem of all three sets), the bicycle by the interior point
/// (IPOPT's algorithm, `controller/src/nmpc/barrier.rs`) from the straight line, 59/60, 95/98
/// held out and 193/196 on a second held-out set, all converged (the SQP from the same guess:
/// 42/60, 60/98 and 133/196). Its misses are local minima of their own; one held-out problem (#46) ends at a line search that the restoration
/// by rollout cannot rescue, where IPOPT's restoration phase goes on, and is solved by the SQP.
///
/// `qp_at_most` bounds the QP iterations (for the SQP, active-set rounds and interior-point
/// iterations; for the interior point, its factorizations) summed over the set: a count, not a
/// time, so that a change that makes the solves dearer shows.
fn random_steering<const NX: usize>(
    case: &str,
    scenario: &str,
    at_least: usize,
    converged_at_least: usize,
    qp_at_most: usize,
    handed_over_at_most: usize,
) {
    random_steering_keyed::<NX>(
        case,
        scenario,
        "",
        [
            at_least,
            converged_at_least,
            qp_at_most,
            handed_over_at_most,
        ],
    );
}

/// [`random_steering`] with `steering_keys` (TOML lines) added to the scenario's `[steering]`;
/// `bounds` are its four bounds in order.
fn random_steering_keyed<const NX: usize>(
    case: &str,
    scenario: &str,
    steering_keys: &str,
    bounds: [usize; 4],
) {
    let [
        at_least,
        converged_at_least,
        qp_at_most,
        handed_over_at_most,
    ] = bounds;
    let (o, solver) = outcomes::<NX>(case, scenario, steering_keys);
    assert!(o.len() >= 50, "{case}: {} problems", o.len());
    for (i, o) in o.iter().enumerate() {
        assert!(o.violation <= 1e-8, "{case} #{i}: {o:?}");
    }
    let good = o.iter().filter(|o| o.relative <= 1e-4).count();
    let better = o.iter().filter(|o| o.relative < -1e-4).count();
    let converged = o
        .iter()
        .filter(|o| o.status == SolveStatus::Converged)
        .count();
    let qp: usize = o.iter().map(|o| o.qp_iterations).sum();
    let handed_over = o.iter().filter(|o| o.method != solver).count();
    eprintln!(
        "{case}: {good}/{} within 1e-4 of IPOPT's objective or better ({better} better by more), {converged} converged, {qp} QP iterations, {handed_over} handed over to the SQP",
        o.len()
    );
    assert!(
        handed_over <= handed_over_at_most,
        "{case}: the interior point handed {handed_over} problems over to the SQP"
    );
    assert!(qp <= qp_at_most, "{case}: {qp} QP iterations");
    assert!(
        converged >= converged_at_least,
        "{case}: {converged} of {} converged",
        o.len()
    );
    assert!(
        good >= at_least,
        "{case}: {good} of {} at IPOPT's objective or better",
        o.len()
    );
}

#[test]
fn random_unicycle_steering_against_ipopt() {
    random_steering::<3>("steer_random_unicycle", "unicycle.toml", 60, 60, 260, 0);
}

#[test]
fn random_bicycle_steering_against_ipopt() {
    random_steering::<4>("steer_random_bicycle", "bicycle.toml", 59, 60, 16_000, 0);
}

/// The held-out draw (`holdout` in the reference script: 100 more problems per model of the same
/// class, another seed), where a change made for the problems above must hold too.
#[test]
fn held_out_unicycle_steering_against_ipopt() {
    random_steering::<3>("steer_holdout_unicycle", "unicycle.toml", 100, 100, 420, 0);
}

#[test]
fn held_out_bicycle_steering_against_ipopt() {
    random_steering::<4>("steer_holdout_bicycle", "bicycle.toml", 95, 98, 25_000, 1);
}

/// A second held-out draw for the unicycle (`--holdout2` in the reference script: 200 problems,
/// seed 2028), drawn after the pursuit guess was designed on the two sets above, so that its
/// result is on problems it was not made with.
#[test]
fn second_held_out_unicycle_steering_against_ipopt() {
    random_steering::<3>(
        "steer_holdout2_unicycle",
        "unicycle.toml",
        200,
        200,
        1_000,
        0,
    );
}

/// A second held-out draw for the bicycle (`--holdout3` in the reference script: 200 problems,
/// seed 2029), drawn after its interior point was built on the two bicycle sets above, so that
/// its result is on problems it was not made with. IPOPT stops on 4 of them with
/// "Infeasible_Problem_Detected" (a local failure, as on two of the first held-out set); they
/// are skipped.
#[test]
fn second_held_out_bicycle_steering_against_ipopt() {
    random_steering::<4>(
        "steer_holdout2_bicycle",
        "bicycle.toml",
        193,
        196,
        55_000,
        4,
    );
}

/// The interior point is IPOPT's algorithm: from IPOPT's own start (the straight line), on every
/// unicycle problem of the three sets it ends at IPOPT's optimum, never at another (none better
/// or worse by more than 1e-4), with no hand-over to the SQP. (The unicycle's default stays the
/// SQP from its pursuit guess, at IPOPT's objective or better on all of them.)
#[test]
fn the_interior_point_lands_where_ipopt_does_on_the_unicycle() {
    let keys = "solver = \"interior_point\"\nguess = \"straight_line\"\n";
    for (case, n, factorizations) in [
        ("steer_random_unicycle", 60, 2_100),
        ("steer_holdout_unicycle", 100, 3_300),
        ("steer_holdout2_unicycle", 200, 7_000),
    ] {
        random_steering_keyed::<3>(case, "unicycle.toml", keys, [n, n, factorizations, 0]);
        let (o, _) = outcomes::<3>(case, "unicycle.toml", keys);
        assert!(
            o.iter().all(|o| o.relative.abs() <= 1e-4),
            "{case}: an optimum other than IPOPT's"
        );
    }
}
