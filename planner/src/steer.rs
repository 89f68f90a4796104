//! `Steerer`: the planner's Steer(·) — the steering NMPC from a node's terminal robot state to a
//! target, then the covariance propagation along the resulting inputs by the UKF (or, with
//! `planner.estimator = "ekf"`, the EKF; docs/design.md §2), and
//! with `planner.covariance = "closed_loop"` the true state's covariance under tracking
//! ([`ClosedLoopModel`]) — with its own solver and filter workspaces, so that parallel workers
//! each own one.

use nalgebra::SVector;
use nrb_controller::{Nmpc, NmpcConfig, NmpcError, SolveStatus, Terminal};
use nrb_core::Scenario;
use nrb_core::scenario::{CovarianceModel, PropagationEstimator};
use nrb_perception::{Ekf, FilterError, Gaussian, PropagationFilter, Propagator, Ukf};

use crate::closed_loop::{ClosedLoop, ClosedLoopError, ClosedLoopModel};

/// One steered edge: the distributions after each of its `N` steps, the inputs, and its cost.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge<const NX: usize, const NZ: usize> {
    pub target: SVector<f64, NX>,
    /// Empty until [`Steerer::propagate`] (an edge from [`Steerer::solve`]).
    pub distributions: Vec<Gaussian<NZ>>,
    /// The closed-loop covariances after each step (`planner.covariance = "closed_loop"`;
    /// empty otherwise), filled in with the distributions.
    pub closed_loop: Vec<ClosedLoop<NZ>>,
    pub inputs: Vec<[f64; 2]>,
    /// ΔJ: the steering objective of the edge.
    pub cost: f64,
    pub status: SolveStatus,
}

impl<const NX: usize, const NZ: usize> Edge<NX, NZ> {
    /// The distribution at the edge's end (of a propagated edge).
    pub fn terminal(&self) -> &Gaussian<NZ> {
        self.distributions
            .last()
            .expect("a propagated edge has at least one step")
    }
}

#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum SteerError {
    #[error(transparent)]
    Nmpc(#[from] NmpcError),
    #[error(transparent)]
    Filter(#[from] FilterError),
    #[error(transparent)]
    ClosedLoop(#[from] ClosedLoopError),
}

#[derive(Debug, Clone)]
pub struct Steerer<const NX: usize, const NZ: usize, const P: usize> {
    nmpc: Nmpc<NX, 2>,
    propagator: Propagator<NZ, P>,
    closed_loop: Option<ClosedLoopModel<NX, NZ, P>>,
    inputs: Vec<f64>,
}

impl<const NX: usize, const NZ: usize, const P: usize> Steerer<NX, NZ, P> {
    pub fn new(s: &Scenario) -> Result<Self, SteerError> {
        let cfg = NmpcConfig::<NX, 2>::from_scenario(s, &s.steering, Terminal::Free)?;
        let filter: PropagationFilter<NZ, P> = match s.planner.estimator {
            PropagationEstimator::Ukf => Ukf::from_scenario(s)?.into(),
            PropagationEstimator::Ekf => Ekf::from_scenario(s)?.into(),
        };
        Ok(Self {
            nmpc: Nmpc::new(s.robot(), cfg, s.steering.horizon)?,
            propagator: Propagator::new(filter, &s.model, s.sensor),
            closed_loop: match s.planner.covariance {
                CovarianceModel::Estimate => None,
                CovarianceModel::ClosedLoop => Some(ClosedLoopModel::new(s)?),
            },
            inputs: Vec::with_capacity(2 * s.steering.horizon),
        })
    }

    /// A lower bound of the cost of any edge from robot state `from` to `target`: the robot
    /// moves at most `dt |v|` per step (the unicycle's speed is an input, the bicycle's grows by
    /// at most `dt |a|` per step), so stage k is at least `d₀ − D_k` from the target position,
    /// and the objective is at least the position weights' smallest eigenvalue times the sum of
    /// those squares (plus, for the unicycle, the speed's input cost of covering the distance).
    /// A candidate whose cost plus this bound cannot win needs no steering.
    pub fn cost_lower_bound(&self, from: &[f64], target: &SVector<f64, NX>) -> f64 {
        let c = &self.nmpc.config;
        let d0 = ((target[0] - from[0]).powi(2) + (target[1] - from[1]).powi(2)).sqrt();
        let weight = |m: &nalgebra::SMatrix<f64, NX, NX>| {
            let (a, b, d) = (m[(0, 0)], 0.5 * (m[(0, 1)] + m[(1, 0)]), m[(1, 1)]);
            (0.5 * (a + d) - (0.25 * (a - d).powi(2) + b * b).sqrt()).max(0.0)
        };
        let (wq, wt) = (weight(&c.q), weight(&c.q_terminal));
        let dt = c.dt_s;
        let input_max = |i: usize| c.u_min[i].abs().max(c.u_max[i].abs());
        let n = self.nmpc.horizon();
        let bound = match self.nmpc.model() {
            nrb_core::RobotModel::Unicycle => {
                // The speed is an input, so moving costs too: a path of length D takes
                // Σ v_k² ≥ (D/dt)²/N (Cauchy–Schwarz), weighted by the speed's share of R
                // with the turn rate free (a Schur complement). Stage k is at least
                // d₀ − min(k·step, D) from the target; minimise the sum over D, one convex
                // quadratic per interval between the breakpoints k·step.
                let r = &c.r;
                let rv = if r[(1, 1)] > 0.0 {
                    (r[(0, 0)] - r[(0, 1)] * r[(1, 0)] / r[(1, 1)]).max(0.0)
                } else {
                    0.0
                };
                let effort = rv / (dt * dt * n as f64);
                let step = dt * input_max(0);
                let longest = d0.min(step * n as f64);
                let mut before = 0.0; // Σ over the stages already behind the interval
                let mut best = f64::INFINITY;
                for j in 0..n {
                    let lo = step * j as f64;
                    if lo > longest {
                        break;
                    }
                    let gap = (d0 - lo).max(0.0);
                    before += wq * gap * gap;
                    let hi = (step * (j + 1) as f64).min(longest);
                    let m = wq * (n - 1 - j) as f64 + wt;
                    let d = (m * d0 / (m + effort)).clamp(lo, hi);
                    let value = effort * d * d + before + m * (d0 - d) * (d0 - d);
                    best = best.min(value);
                }
                if best.is_finite() { best } else { 0.0 }
            }
            nrb_core::RobotModel::Bicycle { .. } => {
                // The speed is a state that grows by at most dt·|a| per step.
                let (mut speed, accel) = (from[3].abs(), input_max(0));
                let (mut reach, mut bound) = (0.0_f64, 0.0);
                for _ in 0..n {
                    let gap = (d0 - reach).max(0.0);
                    if gap == 0.0 {
                        break;
                    }
                    bound += wq * gap * gap;
                    reach += dt * speed;
                    speed += dt * accel;
                }
                let gap = (d0 - reach).max(0.0);
                bound + wt * gap * gap
            }
        };
        // Rounding of the solver's own sums must not make the bound exceed a true cost.
        (bound * (1.0 - 1e-9) - 1e-12).max(0.0)
    }

    /// Steers from the distribution `from` (with its closed-loop covariance, in that mode) to
    /// the robot state `target`: the NMPC solve, then the covariance propagation along its
    /// inputs. `None` when the solver gives no dynamically consistent trajectory or the
    /// propagation fails.
    pub fn steer(
        &mut self,
        from: &Gaussian<NZ>,
        from_closed: Option<&ClosedLoop<NZ>>,
        target: &SVector<f64, NX>,
    ) -> Option<Edge<NX, NZ>> {
        let mut edge = self.solve(from, target)?;
        self.propagate(from, from_closed, &mut edge).then_some(edge)
    }

    /// The NMPC solve alone: the edge's inputs and cost, no distributions yet (a candidate whose
    /// cost cannot win needs no propagation). `None` when the solver gives no dynamically
    /// consistent trajectory.
    pub fn solve(
        &mut self,
        from: &Gaussian<NZ>,
        target: &SVector<f64, NX>,
    ) -> Option<Edge<NX, NZ>> {
        let x0 = SVector::<f64, NX>::from_fn(|i, _| from.mean[i]);
        // The heading is an angle: steer to the target heading's turn nearest to the current one,
        // not through a full circle.
        let mut target = *target;
        target[2] = x0[2] + nrb_core::linalg::wrap_angle(target[2] - x0[2]);
        let target = &target;
        self.nmpc.set_target(target);
        self.nmpc.initialize_straight_line(&x0);
        let report = self.nmpc.solve(&x0, &mut || false);
        let usable = matches!(
            report.status,
            SolveStatus::Converged | SolveStatus::MaxIterations | SolveStatus::Stalled
        ) && report.constraint_violation <= 1e-6
            && report.cost.is_finite();
        if !usable {
            return None;
        }
        Some(Edge {
            target: *target,
            distributions: Vec::new(),
            closed_loop: Vec::new(),
            inputs: self.nmpc.inputs().iter().map(|u| [u[0], u[1]]).collect(),
            cost: report.cost,
            status: report.status,
        })
    }

    /// Fills `edge.distributions` by propagating `from` along the edge's inputs (the filter's
    /// prediction and update, docs/design.md §2), and in the closed-loop mode
    /// `edge.closed_loop` from `from_closed` (the start node's). False when the propagation
    /// fails, or the closed-loop mode has no start covariance.
    pub fn propagate(
        &mut self,
        from: &Gaussian<NZ>,
        from_closed: Option<&ClosedLoop<NZ>>,
        edge: &mut Edge<NX, NZ>,
    ) -> bool {
        self.inputs.clear();
        for u in &edge.inputs {
            self.inputs.extend_from_slice(u);
        }
        let mut distributions = Vec::with_capacity(edge.inputs.len());
        if self
            .propagator
            .run(from, &self.inputs, 2, &mut distributions)
            .is_err()
        {
            return false;
        }
        if let Some(model) = &mut self.closed_loop {
            let Some(closed) = from_closed else {
                return false;
            };
            let mut out = Vec::with_capacity(distributions.len());
            if !model.run(from, closed, &distributions, &edge.inputs, &mut out) {
                return false;
            }
            edge.closed_loop = out;
        }
        edge.distributions = distributions;
        true
    }
}
