//! The Riccati QP against clarabel, an independent conic interior-point solver, on the same
//! structured QPs given to it as one sparse problem: both of our paths (the active-set phase
//! and the interior point) must reach clarabel's optimum, with and without state bounds.

#[path = "common/qp_problems.rs"]
mod qp_problems;

use nrb_controller::qp::{QpMethod, QpStatus};
use qp_problems::{solve_with_clarabel, unicycle_qp};

/// Returns how many QPs the active-set phase solved, and how many input and state bounds were
/// active at the solutions.
fn agree(walls: bool, active_set: bool) -> (usize, usize, usize) {
    let (mut by_active_set, mut inputs_active, mut states_active) = (0, 0, 0);
    for seed in 0..25 {
        let mut qp = unicycle_qp(30, seed, walls);
        if !active_set {
            qp.method = QpMethod::InteriorPoint;
        }
        let before = qp.active_set_solves;
        assert_eq!(qp.solve(), QpStatus::Solved, "seed {seed}");
        by_active_set += qp.active_set_solves - before;
        let reference = solve_with_clarabel(&qp);
        assert!(reference.solved, "clarabel failed on seed {seed}");
        let ours = qp.objective();
        let gap = (ours - reference.objective).abs() / reference.objective.abs().max(1.0);
        assert!(
            gap < 1e-7,
            "seed {seed}: objective {ours} vs clarabel {}",
            reference.objective
        );
        for k in 0..30 {
            let st = &qp.stages[k];
            let near = |v: f64, lo: f64, hi: f64| (v - lo).abs() < 1e-7 || (v - hi).abs() < 1e-7;
            for i in 0..2 {
                inputs_active += usize::from(near(qp.sol.u[k][i], st.ul[i], st.uu[i]));
            }
            let next = &qp.stages[k + 1];
            for i in 0..3 {
                states_active += usize::from(near(qp.sol.x[k + 1][i], next.xl[i], next.xu[i]));
            }
            for i in 0..2 {
                let d = (qp.sol.u[k][i] - reference.u[k][i]).abs();
                assert!(d < 1e-4, "seed {seed} u[{k}][{i}]: {d:e}");
            }
            for i in 0..3 {
                let d = (qp.sol.x[k + 1][i] - reference.x[k][i]).abs();
                assert!(d < 1e-4, "seed {seed} x[{}][{i}]: {d:e}", k + 1);
            }
        }
    }
    (by_active_set, inputs_active, states_active)
}

#[test]
fn the_active_set_phase_reaches_clarabels_optimum() {
    let (solved_there, inputs, _) = agree(false, true);
    assert!(
        solved_there >= 20,
        "only {solved_there} of 25 QPs solved by the active set"
    );
    assert!(
        inputs >= 50,
        "only {inputs} active input bounds: not a test of the active set"
    );
}

#[test]
fn the_interior_point_reaches_clarabels_optimum_with_state_bounds() {
    let (solved_there, inputs, states) = agree(true, false);
    assert_eq!(solved_there, 0);
    assert!(
        inputs >= 50 && states >= 50,
        "{inputs} input and {states} state bounds active"
    );
    // With the walls, the default path hands what the active set cannot hold to the interior
    // point; either way the optimum is clarabel's.
    agree(true, true);
}
