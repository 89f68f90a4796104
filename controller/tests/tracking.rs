//! The tracking law: follows a feasible reference from an offset start in closed loop with the
//! plant, warm-starts, and stops safely without a reference, with a stale one, or with a broken
//! estimate.

use nalgebra::SVector;
use nrb_controller::{NmpcConfig, StopReason, Terminal, Tracker};
use nrb_core::Scenario;
use nrb_core::math;
use nrb_sim::Plant;

fn scenario(name: &str) -> Scenario {
    let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap()
}

fn tracker3(s: &Scenario) -> Tracker<3, 2> {
    let mut cfg = NmpcConfig::<3, 2>::from_scenario(s, &s.tracking, Terminal::Free).unwrap();
    cfg.warm_start_qp = false;
    Tracker::new(s.robot(), cfg, s.tracking.horizon, 20).unwrap()
}

#[test]
fn follows_a_reference_in_closed_loop() {
    let s = scenario("unicycle");
    // Reference: from the start, a tight right turn to face south, then south along x ≈ 4.4,
    // east of every obstacle and inside the world.
    let mut x = SVector::<f64, 3>::new(4.0, 4.0, 0.0);
    let mut refs = vec![x];
    for k in 0..100 {
        let u = if k < 8 { [0.4, -1.0] } else { [0.4, 0.0] };
        let mut next = [0.0; 3];
        s.robot().step(s.model.dt_s, x.as_slice(), &u, &mut next);
        x = SVector::from(next);
        refs.push(x);
    }
    let mut tracker = tracker3(&s);
    tracker.set_reference(0, &refs, 0);
    let mut plant = Plant::new(&s, 3);
    let mut worst_late = 0.0_f64;
    for (t, r) in refs.iter().enumerate().take(100) {
        // Full-state sensing at 1e-7: the truth stands in for the estimate here.
        let z = plant.state();
        let x_hat = SVector::<f64, 3>::new(z[0], z[1], z[2]);
        tracker.mark_fresh(t);
        let cmd = tracker.control(t, &x_hat, &mut || false);
        assert_eq!(cmd.stop, None, "t = {t}");
        if t > 60 {
            let e = ((x_hat[0] - r[0]).powi(2) + (x_hat[1] - r[1]).powi(2)).sqrt();
            worst_late = worst_late.max(e);
        }
        plant.apply(cmd.u.as_slice()).unwrap();
    }
    // The start is off the reference by the start distribution (σ ≈ 0.3 m); the loop pulls in.
    assert!(worst_late < 0.05, "tracking error after 12 s: {worst_late}");
    eprintln!("worst tracking error after 12 s: {worst_late:.2e} m");
}

#[test]
fn safe_stop_without_a_usable_reference_or_estimate() {
    let s = scenario("unicycle");
    let mut tracker = tracker3(&s);
    let x = SVector::<f64, 3>::new(0.0, 0.0, 0.0);
    let cmd = tracker.control(0, &x, &mut || false);
    assert_eq!(cmd.stop, Some(StopReason::NoReference));
    assert_eq!(cmd.u, SVector::<f64, 2>::zeros());
    tracker.set_reference(0, &[x, x], 0);
    assert_eq!(tracker.control(5, &x, &mut || false).stop, None);
    let cmd = tracker.control(30, &x, &mut || false);
    assert_eq!(cmd.stop, Some(StopReason::StaleReference { age_steps: 30 }));
    let bad = SVector::<f64, 3>::new(f64::NAN, 0.0, 0.0);
    assert_eq!(
        tracker.control(6, &bad, &mut || false).stop,
        Some(StopReason::BadEstimate)
    );
}

#[test]
fn bicycle_safe_stop_brakes() {
    let s = scenario("bicycle");
    let cfg = NmpcConfig::<4, 2>::from_scenario(&s, &s.tracking, Terminal::Free).unwrap();
    let mut tracker = Tracker::<4, 2>::new(s.robot(), cfg, s.tracking.horizon, 5).unwrap();
    let x = SVector::<f64, 4>::new(-75.0, -50.0, 4.71, 2.0);
    let cmd = tracker.control(0, &x, &mut || false);
    assert_eq!(cmd.stop, Some(StopReason::NoReference));
    // 2 m/s to rest in one 0.2 s step needs −10 m/s²; the bound is −3.
    assert_eq!(cmd.u[0], -3.0);
    assert_eq!(cmd.u[1], 0.0);
}

/// A reference that runs out of the world pins the robot at the boundary: the solver must keep
/// returning finite, feasible inputs (or a safe stop), never garbage.
#[test]
fn a_reference_outside_the_world_is_handled() {
    let s = scenario("unicycle");
    let mut tracker = tracker3(&s);
    let refs: Vec<SVector<f64, 3>> = (0..100)
        .map(|k| SVector::<f64, 3>::from([4.0 + 0.08 * k as f64, 3.5, 0.0]))
        .collect();
    tracker.set_reference(0, &refs, 0);
    let mut plant = Plant::new(&s, 3);
    for t in 0..80 {
        let z = plant.state();
        let x_hat = SVector::<f64, 3>::new(z[0], z[1], z[2]);
        tracker.mark_fresh(t);
        let cmd = tracker.control(t, &x_hat, &mut || false);
        assert!(cmd.u.iter().all(|v| v.is_finite()));
        if let Some(reason) = cmd.stop {
            panic!("t = {t}: safe stop {reason:?} at {:?}", x_hat.as_slice());
        }
        plant.apply(cmd.u.as_slice()).unwrap();
    }
}

/// A reference that wanders far outside the world, with the robot pinned at the wall and
/// turning: every solve must end in a usable input, never a non-finite or infeasible status.
#[test]
fn a_wandering_reference_outside_the_world_keeps_the_solver_finite() {
    let s = scenario("unicycle");
    let mut x = SVector::<f64, 3>::new(4.0, 4.0, 0.0);
    let mut refs = vec![x];
    for k in 0..150 {
        let u = [0.4, 0.4 * math::sin(k as f64 * 0.05) - 0.3];
        let mut next = [0.0; 3];
        s.robot().step(s.model.dt_s, x.as_slice(), &u, &mut next);
        x = SVector::from(next);
        refs.push(x);
    }
    let mut tracker = tracker3(&s);
    tracker.set_reference(0, &refs, 0);
    let mut plant = Plant::new(&s, 3);
    for t in 0..120 {
        let z = plant.state();
        let x_hat = SVector::<f64, 3>::new(z[0], z[1], z[2]);
        tracker.mark_fresh(t);
        let cmd = tracker.control(t, &x_hat, &mut || false);
        assert_eq!(cmd.stop, None, "t = {t} at {:?}", x_hat.as_slice());
        plant.apply(cmd.u.as_slice()).unwrap();
    }
}
