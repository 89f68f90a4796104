//! Criterion benchmarks of the NMPC on the problems of the CasADi fixtures: unicycle steering
//! (N = 30) and bicycle steering (N = 50) from the guess a scenario of that model gets by default
//! (the unicycle's pursuit rollout, the bicycle's straight line), cycling through the 20 seeded
//! problems of each, and warm-started tracking (N = 10) along a reference in closed loop.

use nrb_core::math;
use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{SMatrix, SVector};
use nrb_controller::{Nmpc, NmpcConfig, Terminal, Tracker};
use nrb_core::{RobotModel, Scenario};
use nrb_sim::Plant;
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

struct Problem<const NX: usize> {
    x0: SVector<f64, NX>,
    target: SVector<f64, NX>,
}

fn steering<const NX: usize>(
    c: &mut Criterion,
    case: &str,
    name: &str,
    solver: nrb_core::scenario::SteeringSolver,
) {
    let doc = fixture(case);
    let robot = match doc["model"].as_str().unwrap() {
        "unicycle" => RobotModel::Unicycle,
        _ => RobotModel::Bicycle {
            wheelbase_m: doc["wheelbase"].as_f64().unwrap(),
        },
    };
    let bound = |k: &str, inf: f64| {
        SVector::<f64, NX>::from_iterator(
            doc[k]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap_or(inf)),
        )
    };
    let diag = |k: &str| {
        SMatrix::<f64, NX, NX>::from_diagonal(&SVector::from_column_slice(&floats(&doc[k])))
    };
    let cfg = NmpcConfig::<NX, 2> {
        dt_s: 0.2,
        q: diag("Q"),
        r: SMatrix::from_diagonal(&SVector::from_column_slice(&floats(&doc["R"]))),
        q_terminal: diag("Q_terminal"),
        u_min: SVector::from_column_slice(&floats(&doc["u_min"])),
        u_max: SVector::from_column_slice(&floats(&doc["u_max"])),
        x_min: bound("x_min", f64::NEG_INFINITY),
        x_max: bound("x_max", f64::INFINITY),
        terminal: Terminal::Free,
        // The interior point's cap is the bicycle scenario's (it takes IPOPT's ~100 iterations).
        max_iterations: match solver {
            nrb_core::scenario::SteeringSolver::Sqp => 100,
            nrb_core::scenario::SteeringSolver::InteriorPoint => 500,
        },
        warm_start_qp: false,
        tolerance: 1e-9,
        stationarity_tolerance: 1e-6,
    };
    let mut nmpc =
        Nmpc::<NX, 2>::new(robot, cfg, doc["horizon"].as_u64().unwrap() as usize).unwrap();
    let problems: Vec<Problem<NX>> = doc["problems"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| Problem {
            x0: SVector::from_column_slice(&floats(&p["x0"])),
            target: SVector::from_column_slice(&floats(&p["references"][0])),
        })
        .collect();
    // The guess a scenario of this model gets by default, as `nrb steer` and the planner start.
    let guess = nrb_core::scenario::SteeringGuess::default_for(robot);
    let mut i = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            let p = &problems[i % problems.len()];
            i += 1;
            nmpc.set_target(&p.target);
            nmpc.initialize(guess, &p.x0);
            black_box(nmpc.solve_by(solver, black_box(&p.x0), &mut || false).cost)
        })
    });
}

fn tracking(c: &mut Criterion) {
    let path = format!("{}/../scenarios/unicycle.toml", env!("CARGO_MANIFEST_DIR"));
    let s = Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
    let mut x = SVector::<f64, 3>::new(4.0, 4.0, 0.0);
    let mut refs = vec![x];
    for k in 0..2000 {
        let u = if k % 400 < 8 {
            [0.4, -1.0]
        } else {
            [0.4, 0.1 * math::sin((k as f64) * 0.02)]
        };
        let mut next = [0.0; 3];
        s.robot().step(0.2, x.as_slice(), &u, &mut next);
        x = SVector::from(next);
        refs.push(x);
    }
    let mut cfg = NmpcConfig::<3, 2>::from_scenario(&s, &s.tracking, Terminal::Free).unwrap();
    // No world bounds here: the long reference is only a load, not a mission.
    cfg.x_min = SVector::repeat(f64::NEG_INFINITY);
    cfg.x_max = SVector::repeat(f64::INFINITY);
    cfg.warm_start_qp = true;
    let mut tracker = Tracker::<3, 2>::new(s.robot(), cfg, s.tracking.horizon, usize::MAX).unwrap();
    tracker.set_reference(0, &refs, 0);
    let mut plant = Plant::new(&s, 1);
    let mut t = 0;
    c.bench_function("nmpc tracking unicycle N = 10 warm", |b| {
        b.iter(|| {
            if t >= 1900 {
                t = 0;
                tracker.set_reference(0, &refs, 0);
                plant = Plant::new(&s, 1);
            }
            let z = plant.state();
            let x_hat = SVector::<f64, 3>::new(z[0], z[1], z[2]);
            let cmd = tracker.control(t, &x_hat, &mut || false);
            let _ = plant.apply(cmd.u.as_slice());
            t += 1;
            black_box(cmd.u)
        })
    });
}

fn benches(c: &mut Criterion) {
    use nrb_core::scenario::SteeringSolver::{InteriorPoint, Sqp};
    steering::<3>(c, "steer_unicycle", "nmpc steer unicycle N = 30 cold", Sqp);
    steering::<4>(c, "steer_bicycle", "nmpc steer bicycle N = 50 cold", Sqp);
    steering::<4>(
        c,
        "steer_bicycle",
        "nmpc steer bicycle N = 50 cold, interior point",
        InteriorPoint,
    );
    tracking(c);
}

criterion_group!(nmpc, benches);
criterion_main!(nmpc);
