//! The whole algorithm stack in one process: NRB-RRT* plans on the small fixture world, then the
//! plant runs with its noise while the UKF estimates and the tracking NMPC follows the planned
//! reference from the estimate (the README's timing convention). The robot must reach the goal
//! without touching an obstacle, and the same seed must give the same run bit for bit.

use nalgebra::{SVector, Vector3};
use nrb_controller::{NmpcConfig, Terminal, Tracker};
use nrb_core::{CheckKind, Scenario};
use nrb_perception::Ukf;
use nrb_planner::Planner;
use nrb_sim::{Outcome, Plant};

fn load(rel: &str) -> Scenario {
    let path = format!("{}/{rel}", env!("CARGO_MANIFEST_DIR"));
    Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap()
}

fn fixture() -> Scenario {
    load("fixtures/plan_small.toml")
}

/// Plans, then runs the loop; returns the outcome, the steps and the input stream's bits.
fn mission(s: &Scenario, seed: u64) -> (Outcome, usize, Vec<u64>, f64) {
    mission_with(s, seed, s.planner.iterations)
}

fn mission_with(s: &Scenario, seed: u64, iterations: usize) -> (Outcome, usize, Vec<u64>, f64) {
    let mut planner = Planner::<3, 5, 5>::new(s, CheckKind::Dr, s.planner.seed, 2).unwrap();
    planner.run(iterations, None, &mut |_| false);
    let goal = planner.best_goal().expect("a plan");
    let mut reference = vec![{
        let m = &planner.nodes[0].terminal.mean;
        Vector3::new(m[0], m[1], m[2])
    }];
    for id in planner.path_to(goal).into_iter().skip(1) {
        for g in &planner.nodes[id].edge.as_ref().unwrap().distributions {
            reference.push(Vector3::new(g.mean[0], g.mean[1], g.mean[2]));
        }
    }
    let cfg = NmpcConfig::<3, 2>::from_scenario(s, &s.tracking, Terminal::Free).unwrap();
    let mut tracker = Tracker::<3, 2>::new(s.robot(), cfg, s.tracking.horizon, 10).unwrap();
    tracker.set_reference(0, &reference, 0);
    let mut ukf = Ukf::<5, 5>::from_scenario(s).unwrap();
    let mut plant = Plant::new(s, seed);
    let mut y = SVector::<f64, 5>::zeros();
    let mut y_prev = y;
    let mut u_prev = [0.0; 2];
    let mut inputs = Vec::new();
    let mut clearance = f64::INFINITY;
    for t in 0..s.sim.max_steps {
        plant.measure(y.as_mut_slice());
        if t > 0 {
            ukf.predict(&u_prev, Some(&y_prev)).unwrap();
        }
        ukf.update(&y).unwrap();
        let m = ukf.estimate().mean;
        tracker.mark_fresh(t);
        let cmd = tracker.control(t, &Vector3::new(m[0], m[1], m[2]), &mut || false);
        assert_eq!(cmd.stop, None, "t = {t}: safe stop");
        inputs.extend(cmd.u.iter().map(|v| v.to_bits()));
        u_prev = [cmd.u[0], cmd.u[1]];
        y_prev = y;
        let outcome = plant.apply(&u_prev).unwrap();
        clearance = clearance.min(plant.clearance());
        if outcome.is_terminal() {
            return (outcome, t + 1, inputs, clearance);
        }
    }
    (Outcome::Timeout, s.sim.max_steps, inputs, clearance)
}

#[test]
fn plan_then_track_with_the_filter_reaches_the_goal() {
    let s = fixture();
    let (outcome, steps, inputs, clearance) = mission(&s, 7);
    eprintln!("{outcome:?} after {steps} steps, minimum clearance {clearance:.3} m");
    assert_eq!(outcome, Outcome::GoalReached);
    assert!(clearance > 0.0);
    // Same scenario and seed: the same input stream, bit for bit.
    let (_, steps2, inputs2, _) = mission(&s, 7);
    assert_eq!((steps, &inputs), (steps2, &inputs2));
}

/// The paper's unicycle scenario (Laplace noise at 1e-7), with a 300-iteration plan to keep the
/// suite quick: the stack reaches the goal region through the fly trap.
#[test]
fn papers_unicycle_scenario_end_to_end() {
    let s = load("../scenarios/unicycle.toml");
    let (outcome, steps, _, clearance) = mission_with(&s, 1, 300);
    eprintln!("unicycle: {outcome:?} after {steps} steps, minimum clearance {clearance:.3} m");
    assert_eq!(outcome, Outcome::GoalReached);
}
