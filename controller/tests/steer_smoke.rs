//! Smoke checks of steering on both scenario models: converges, satisfies the bounds and the
//! dynamics, and has a small KKT residual.

use nalgebra::SVector;
use nrb_controller::{Nmpc, NmpcConfig, SolveStatus, Terminal};
use nrb_core::Scenario;
use nrb_core::math;

fn scenario(name: &str) -> Scenario {
    let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap()
}

#[test]
fn unicycle_steer() {
    let s = scenario("unicycle");
    let cfg = NmpcConfig::<3, 2>::from_scenario(&s, &s.steering, Terminal::Free).unwrap();
    let mut m = Nmpc::new(s.robot(), cfg, s.steering.horizon).unwrap();
    let x0 = SVector::<f64, 3>::new(4.0, 4.0, 0.0);
    let xs = SVector::<f64, 3>::new(3.0, 3.2, -1.0);
    m.set_target(&xs);
    m.initialize_straight_line(&x0);
    let r = m.solve(&x0, &mut || false);
    eprintln!("{r:?}");
    assert_eq!(r.status, SolveStatus::Converged);
    assert!(r.constraint_violation < 1e-8);
    assert!(r.kkt_residual < 1e-5, "{}", r.kkt_residual);
}

#[test]
fn bicycle_steer() {
    let s = scenario("bicycle");
    let cfg = NmpcConfig::<4, 2>::from_scenario(&s, &s.steering, Terminal::Free).unwrap();
    let mut m = Nmpc::new(s.robot(), cfg, s.steering.horizon).unwrap();
    let x0 = SVector::<f64, 4>::new(-75.0, -45.0, 4.712, 0.0);
    let xs = SVector::<f64, 4>::new(-78.0, -52.0, 4.5, 0.0);
    m.set_target(&xs);
    m.initialize_straight_line(&x0);
    let r = m.solve(&x0, &mut || false);
    eprintln!("{r:?}");
    assert_eq!(r.status, SolveStatus::Converged);
    assert!(r.constraint_violation < 1e-8);
}

/// The steering problems a bicycle planner poses most: every node's target is at rest, so an
/// edge starts almost at rest (|v| of order 1e-4), where the steering angle barely acts and the
/// first stage's Hessian couples it to the fixed start speed. Seeded random problems of that
/// class: a start anywhere in the planner's sample region, a target at rest up to the planner's
/// saturation distance away, headings from its heading range.
///
/// Where the solver stands, so that it cannot slip back unseen: 13 of these 100 stopped at the
/// iteration cap while the first stage was convexified with its fixed state (the SQP crept along
/// the start's steering angle); 3 did after that, in the same valley at the other end, where the
/// robot comes to rest before the horizon's end and the line search cut the steering angle's
/// steps (`tan δ` far from its linearization) to a few thousandths; 1 did with the trust region
/// on the input steps that such a cut sets; none does since a refused step near feasibility is
/// retried as the rollout of its inputs and a held step is judged by the adjoint's gradient.
#[test]
fn bicycle_steers_from_nearly_at_rest() {
    let s = scenario("bicycle");
    let cfg = NmpcConfig::<4, 2>::from_scenario(&s, &s.steering, Terminal::Free).unwrap();
    let mut m = Nmpc::new(s.robot(), cfg, s.steering.horizon).unwrap();
    let region = s.planner.sample.region;
    let heading = s.planner.sample.heading_rad;
    let mut rng = nrb_core::Rng::seed_from_u64(17);
    let mut unconverged = Vec::new();
    let problems = 100;
    for i in 0..problems {
        let x0 = SVector::<f64, 4>::new(
            rng.uniform_in(region.x[0], region.x[1]),
            rng.uniform_in(region.y[0], region.y[1]),
            rng.uniform_in(heading[0], heading[1]),
            rng.uniform_in(-3e-4, 3e-4),
        );
        // The planner's targets are samples in its region, pulled to within the saturation
        // distance of the node.
        let target = loop {
            let (distance, bearing) = (
                rng.uniform_in(0.5, s.planner.saturation_m),
                rng.uniform_in(-std::f64::consts::PI, std::f64::consts::PI),
            );
            let p = [
                x0[0] + distance * math::cos(bearing),
                x0[1] + distance * math::sin(bearing),
            ];
            if region.contains(p) {
                break SVector::<f64, 4>::new(
                    p[0],
                    p[1],
                    rng.uniform_in(heading[0], heading[1]),
                    0.0,
                );
            }
        };
        m.set_target(&target);
        m.initialize_straight_line(&x0);
        let r = m.solve(&x0, &mut || false);
        if r.status != SolveStatus::Converged || r.constraint_violation > 1e-8 {
            unconverged.push((i, r.status, r.iterations));
        }
    }
    eprintln!(
        "{} of {problems} unconverged: {unconverged:?}",
        unconverged.len()
    );
    assert!(unconverged.is_empty(), "{unconverged:?}");
}
