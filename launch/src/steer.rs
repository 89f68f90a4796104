//! `nrb steer`: one steering solve of the scenario's steering NMPC, printed as the JSON of
//! docs/design.md §4 (the problem it solved, status, iterations, cost, solve time, states, inputs).

use std::time::Instant;

use nalgebra::SVector;
use nrb_controller::{Nmpc, NmpcConfig, SolveReport, Terminal};
use nrb_core::Scenario;
use nrb_core::linalg::to_rows;
use serde::Serialize;

/// The problem as solved, so that another tool can check the answer independently.
#[derive(Debug, Serialize)]
struct Problem {
    model: &'static str,
    dt: f64,
    horizon: usize,
    #[serde(rename = "Q")]
    q: Vec<Vec<f64>>,
    #[serde(rename = "R")]
    r: Vec<Vec<f64>>,
    #[serde(rename = "Q_terminal")]
    q_terminal: Vec<Vec<f64>>,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    /// State bounds, `null` where a component is unbounded.
    x_min: Vec<Option<f64>>,
    x_max: Vec<Option<f64>>,
    wheelbase: Option<f64>,
    terminal: &'static str,
    /// The iteration cap (`[steering] max_iterations`) of the SQP, or of the interior point and
    /// the SQP it may hand over to together: a solve that reaches it reports `max_iterations`.
    max_iterations: usize,
    from: Vec<f64>,
    to: Vec<f64>,
    /// The initial guess (`[steering] guess`) and its trajectory, so that another solver can
    /// start where this one did.
    guess: &'static str,
    guess_states: Vec<Vec<f64>>,
    guess_inputs: Vec<Vec<f64>>,
    /// The method (`[steering] solver`): `sqp` or `interior_point`.
    solver: &'static str,
}

#[derive(Debug, Serialize)]
pub struct SteerOutput {
    problem: Problem,
    status: &'static str,
    iterations: usize,
    cost: f64,
    solve_seconds: f64,
    constraint_violation: f64,
    kkt_residual: f64,
    qp_iterations: usize,
    /// `sqp` or `interior_point`: the method whose iterate this is (the SQP where the interior
    /// point handed the problem over, or for a constrained terminal state).
    method: &'static str,
    states: Vec<Vec<f64>>,
    inputs: Vec<Vec<f64>>,
}

pub fn terminal_name(t: Terminal) -> &'static str {
    match t {
        Terminal::Free => "free",
        Terminal::Position => "position",
        Terminal::Pose => "pose",
    }
}

fn finite_or_null(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn solve<const NX: usize>(
    s: &Scenario,
    from: &[f64],
    to: &[f64],
    terminal: Terminal,
) -> anyhow::Result<SteerOutput> {
    let cfg = NmpcConfig::<NX, 2>::from_scenario(s, &s.steering, terminal)?;
    let x_min = cfg.x_min.iter().map(|v| finite_or_null(*v)).collect();
    let x_max = cfg.x_max.iter().map(|v| finite_or_null(*v)).collect();
    let mut nmpc = Nmpc::<NX, 2>::new(s.robot(), cfg, s.steering.horizon)?;
    let x0 = SVector::<f64, NX>::from_column_slice(from);
    let target = SVector::<f64, NX>::from_column_slice(to);
    nmpc.set_target(&target);
    let guess = nmpc.initialize(s.steering_guess, &x0);
    let guess_states = nmpc
        .states()
        .iter()
        .map(|x| x.as_slice().to_vec())
        .collect();
    let guess_inputs = nmpc
        .inputs()
        .iter()
        .map(|u| u.as_slice().to_vec())
        .collect();
    let started = Instant::now();
    let report: SolveReport = nmpc.solve_by(s.steering_solver, &x0, &mut || false);
    let solve_seconds = started.elapsed().as_secs_f64();
    Ok(SteerOutput {
        problem: Problem {
            model: s.robot().name(),
            dt: s.model.dt_s,
            horizon: s.steering.horizon,
            q: to_rows(&s.steering.q),
            r: to_rows(&s.steering.r),
            q_terminal: to_rows(&s.steering.q_terminal),
            u_min: s.inputs.min.clone(),
            u_max: s.inputs.max.clone(),
            x_min,
            x_max,
            wheelbase: match s.robot() {
                nrb_core::RobotModel::Bicycle { wheelbase_m } => Some(wheelbase_m),
                nrb_core::RobotModel::Unicycle => None,
            },
            terminal: terminal_name(terminal),
            max_iterations: s.steering.max_iterations,
            from: from.to_vec(),
            to: to.to_vec(),
            guess: guess.name(),
            guess_states,
            guess_inputs,
            solver: s.steering_solver.name(),
        },
        status: report.status.name(),
        iterations: report.iterations,
        cost: report.cost,
        solve_seconds,
        constraint_violation: report.constraint_violation,
        kkt_residual: report.kkt_residual,
        qp_iterations: report.qp_iterations,
        method: report.method.name(),
        states: nmpc
            .states()
            .iter()
            .map(|v| v.iter().copied().collect())
            .collect(),
        inputs: nmpc
            .inputs()
            .iter()
            .map(|v| v.iter().copied().collect())
            .collect(),
    })
}

/// Solves one steering problem of the scenario. `from` and `to` must have the robot's state size
/// (checked by the caller).
pub fn steer(
    s: &Scenario,
    from: &[f64],
    to: &[f64],
    terminal: Terminal,
) -> anyhow::Result<SteerOutput> {
    match s.robot().state_dim() {
        3 => solve::<3>(s, from, to, terminal),
        4 => solve::<4>(s, from, to, terminal),
        n => anyhow::bail!("no steering solver for a {n}-dimensional robot state"),
    }
}
