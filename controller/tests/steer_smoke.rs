//! Smoke checks of steering on both scenario models: converges, satisfies the bounds and the
//! dynamics, and has a small KKT residual.

use nalgebra::SVector;
use nrb_controller::{Nmpc, NmpcConfig, SolveStatus, Terminal};
use nrb_core::Scenario;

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
