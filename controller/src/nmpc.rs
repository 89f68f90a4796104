//! `Nmpc`: multiple-shooting nonlinear MPC (paper eq. nmpc_defn) solved by a line-search SQP (ℓ1
//! merit, non-monotone, with a second-order correction) on the exact Hessian of the Lagrangian.
//! Each iteration's QP goes to [`RiccatiQp`]: first to its active-set phase alone, with pivots
//! that are not positive definite shifted; only if that QP cannot be solved are the stage blocks
//! convexified (`crate::convexify`) and the QP solved in full (the active-set phase, then the
//! Mehrotra interior point). The same NLP can instead be solved by IPOPT's algorithm, a
//! primal-dual interior point on the whole problem (`barrier`, [`Nmpc::solve_interior_point`]);
//! what follows is the SQP's.
//!
//! ```text
//! min  Σ_{k<N} ‖x_k − r_k‖²_Q + ‖u_k − ū_k‖²_R + ‖x_N − r_N‖²_{Q_T}
//! s.t. x_{k+1} = f(x_k, u_k) (Euler),  x_0 = x̂,  u_min ≤ u_k ≤ u_max,
//!      p_min ≤ (x_k, y_k) ≤ p_max (k ≥ 1),  optionally x_N = r_N on the position or the pose.
//! ```
//!
//! The QP Hessian is the exact Hessian of the Lagrangian: the cost's (constant) plus the dynamics'
//! curvature contracted with the multipliers of the previous QP (`RobotModel::hessian_contracted`).
//! Gauss–Newton alone (dropping the curvature) stalls when the multipliers are large, as with the
//! bicycle's weights. The exact Hessian is tried first: the Riccati recursion only needs
//! `R + Bᵀ P B ≻ 0` at every stage (a positive definite reduced Hessian), not convex stage blocks,
//! and a pivot that is not positive definite is shifted just enough (a regularization of that
//! stage's inputs alone), in the QP's active-set phase only. If that phase does not finish, the
//! stage blocks get their negative eigenvalues mirrored at a tenth of their size and the QP is
//! solved in full (active set, then interior point). Pivot shifts halved the bicycle's SQP
//! iterations against convexifying at once; small multiples of the identity on the whole
//! Hessian (IPOPT's inertia correction) rarely rescued a QP and cost a third of the time.
//!
//! Convergence is judged on the KKT conditions (stationarity with the QP's multipliers relative
//! to the gradient, feasibility absolute). Bounds are linear, so every SQP iterate satisfies
//! them exactly; the dynamics defects are driven to zero through an ℓ1 merit function with Armijo
//! backtracking. The line search is non-monotone over the last four merit values, a refused full
//! step is retried once with a second-order correction and, at a nearly feasible iterate, once as
//! the rollout of its inputs; a stationary iterate with tiny defects is made feasible by the
//! rollout of its inputs. Both keep full steps from being refused near the solution for a
//! transient increase of the defects (the Maratos effect). Exact derivatives come from the model;
//! nothing is differentiated numerically.
//!
//! The solver reads no clock: a time cap is a caller-supplied `deadline` closure, checked once per
//! iteration, and running out of time is a status like any other.

use nalgebra::{SMatrix, SVector};
use nrb_core::RobotModel;
use nrb_core::scenario::{SteeringGuess, SteeringSolver};

use crate::convexify::convexify;
use crate::pursuit::{Direction, pursuit_input};
use crate::qp::{QpMethod, QpStatus, RiccatiQp};

mod barrier;

/// What the terminal constraint fixes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Terminal {
    Free,
    /// `x_N, y_N` equal the final reference.
    Position,
    /// The whole robot state equals the final reference.
    Pose,
}

/// How a solve ended. Data, never a panic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolveStatus {
    Converged,
    MaxIterations,
    /// The deadline passed.
    TimeLimit,
    /// A QP was singular: e.g. an unreachable terminal constraint.
    Infeasible,
    /// The line search found no decrease of the merit function; the iterate reached so far
    /// (inputs within their bounds) is returned.
    Stalled,
    NonFinite,
}

impl SolveStatus {
    pub const fn name(self) -> &'static str {
        match self {
            SolveStatus::Converged => "converged",
            SolveStatus::MaxIterations => "max_iterations",
            SolveStatus::TimeLimit => "time_limit",
            SolveStatus::Infeasible => "infeasible",
            SolveStatus::Stalled => "stalled",
            SolveStatus::NonFinite => "non_finite",
        }
    }
}

/// Weights, bounds and options; the horizon is fixed by [`Nmpc::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct NmpcConfig<const NX: usize, const NU: usize> {
    pub dt_s: f64,
    pub q: SMatrix<f64, NX, NX>,
    pub r: SMatrix<f64, NU, NU>,
    pub q_terminal: SMatrix<f64, NX, NX>,
    pub u_min: SVector<f64, NU>,
    pub u_max: SVector<f64, NU>,
    /// Bounds on the robot state (infinite where unbounded); the world box on the position.
    pub x_min: SVector<f64, NX>,
    pub x_max: SVector<f64, NX>,
    pub terminal: Terminal,
    pub max_iterations: usize,
    /// Start each QP's interior point from the previous QP's bound multipliers.
    pub warm_start_qp: bool,
    /// Feasibility tolerance (absolute): the dynamics defects and the terminal constraint must be
    /// below it to converge; also the step tolerance, relative to the state scale.
    pub tolerance: f64,
    /// Stationarity tolerance, relative to `max(1, ‖∇J‖∞, ‖π‖∞)`: converged when the Lagrangian's
    /// gradient (with the QP's multipliers) is below it, or the step is below `tolerance`.
    pub stationarity_tolerance: f64,
}

/// The outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport {
    pub status: SolveStatus,
    pub iterations: usize,
    pub cost: f64,
    /// Largest violation of the dynamics, the bounds and the terminal constraint.
    pub constraint_violation: f64,
    /// Largest stationarity residual of the Lagrangian with the last QP's multipliers.
    pub kkt_residual: f64,
    /// Interior-point iterations summed over all QPs.
    pub qp_iterations: usize,
    /// `max(1, ‖∇J‖∞, ‖π‖∞)` at the solution: the scale the stationarity test is relative to.
    pub gradient_scale: f64,
    /// The method whose iterate this is: the SQP's where the interior point handed over to it.
    pub method: SteeringSolver,
}

/// Why an `Nmpc` cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum NmpcError {
    #[error("the model has {model} states and {model_inputs} inputs, the solver was built for {NX} and {NU}", NX = .expected.0, NU = .expected.1)]
    Dimension {
        model: usize,
        model_inputs: usize,
        expected: (usize, usize),
    },
    #[error("the horizon must be at least 1")]
    Horizon,
}

/// The solver with its iterate, reference and workspaces; `solve` allocates nothing.
#[derive(Debug, Clone)]
pub struct Nmpc<const NX: usize, const NU: usize> {
    model: RobotModel,
    pub config: NmpcConfig<NX, NU>,
    horizon: usize,
    qp: RiccatiQp<NX, NU>,
    x: Vec<SVector<f64, NX>>,
    u: Vec<SVector<f64, NU>>,
    reference: Vec<SVector<f64, NX>>,
    input_reference: Vec<SVector<f64, NU>>,
    trial_x: Vec<SVector<f64, NX>>,
    trial_u: Vec<SVector<f64, NU>>,
    /// Dynamics multipliers of the last QP, for the next Hessian.
    multipliers: Vec<SVector<f64, NX>>,
    /// `multipliers` hold the shifted ones of the last solve (`shift_warm_start`).
    warm_multipliers: bool,
    /// The QP's solution and offsets, kept across a second-order correction.
    saved_solution: crate::qp::QpSolution<NX, NU>,
    saved_offsets: Vec<SVector<f64, NX>>,
    rho: f64,
    /// The trust region on the input steps (∞: none), set after a cut-back step.
    input_radius: f64,
    /// The interior point's iterate and workspaces (`barrier`).
    barrier: barrier::Barrier<NX, NU>,
}

/// Defects below which a stationary iterate is made feasible by a rollout ([`Nmpc::polish`]).
const POLISH_DEFECT: f64 = 1e-6;

/// A line search that cuts the step below this share sets the trust region on the input steps.
const CUT_BACK: f64 = 0.25;

/// The smallest trust region on the input steps.
const MIN_INPUT_RADIUS: f64 = 1e-4;

/// Defects below which a solve that stopped early (iteration or time cap) is still returned as
/// the rollout of its inputs.
const FINAL_POLISH_DEFECT: f64 = 1e-3;

impl<const NX: usize, const NU: usize> NmpcConfig<NX, NU> {
    /// The configuration of one NMPC role of a scenario: its weights, the input box, and the
    /// world shrunk by the robot radius as the position bounds.
    pub fn from_scenario(
        s: &nrb_core::Scenario,
        weights: &nrb_core::scenario::NmpcWeights,
        terminal: Terminal,
    ) -> Result<Self, NmpcError> {
        let robot = s.robot();
        if robot.state_dim() != NX || robot.input_dim() != NU {
            return Err(NmpcError::Dimension {
                model: robot.state_dim(),
                model_inputs: robot.input_dim(),
                expected: (NX, NU),
            });
        }
        let free = s.free_world();
        let mut x_min = SVector::<f64, NX>::repeat(f64::NEG_INFINITY);
        let mut x_max = SVector::<f64, NX>::repeat(f64::INFINITY);
        x_min[0] = free.x[0];
        x_max[0] = free.x[1];
        x_min[1] = free.y[0];
        x_max[1] = free.y[1];
        Ok(Self {
            dt_s: s.model.dt_s,
            q: SMatrix::from_column_slice(weights.q.as_slice()),
            r: SMatrix::from_column_slice(weights.r.as_slice()),
            q_terminal: SMatrix::from_column_slice(weights.q_terminal.as_slice()),
            u_min: SVector::from_column_slice(&s.inputs.min),
            u_max: SVector::from_column_slice(&s.inputs.max),
            x_min,
            x_max,
            terminal,
            max_iterations: weights.max_iterations,
            warm_start_qp: false,
            tolerance: 1e-9,
            stationarity_tolerance: 1e-6,
        })
    }
}

impl<const NX: usize, const NU: usize> Nmpc<NX, NU> {
    pub fn new(
        model: RobotModel,
        config: NmpcConfig<NX, NU>,
        horizon: usize,
    ) -> Result<Self, NmpcError> {
        if model.state_dim() != NX || model.input_dim() != NU {
            return Err(NmpcError::Dimension {
                model: model.state_dim(),
                model_inputs: model.input_dim(),
                expected: (NX, NU),
            });
        }
        if horizon == 0 {
            return Err(NmpcError::Horizon);
        }
        let barrier = barrier::Barrier::new(horizon, config.max_iterations);
        Ok(Self {
            model,
            config,
            horizon,
            qp: RiccatiQp::new(horizon),
            x: vec![SVector::zeros(); horizon + 1],
            u: vec![SVector::zeros(); horizon],
            reference: vec![SVector::zeros(); horizon + 1],
            input_reference: vec![SVector::zeros(); horizon],
            trial_x: vec![SVector::zeros(); horizon + 1],
            trial_u: vec![SVector::zeros(); horizon],
            multipliers: vec![SVector::zeros(); horizon + 1],
            warm_multipliers: false,
            saved_solution: RiccatiQp::<NX, NU>::new(horizon).sol,
            saved_offsets: vec![SVector::zeros(); horizon],
            rho: 0.0,
            input_radius: f64::INFINITY,
            barrier,
        })
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    pub fn model(&self) -> RobotModel {
        self.model
    }

    pub fn states(&self) -> &[SVector<f64, NX>] {
        &self.x
    }

    pub fn inputs(&self) -> &[SVector<f64, NU>] {
        &self.u
    }

    /// The same target at every stage (steering to a sampled state), no input reference.
    pub fn set_target(&mut self, target: &SVector<f64, NX>) {
        self.reference.fill(*target);
        self.input_reference.fill(SVector::zeros());
    }

    /// A reference per stage (tracking): `reference(k)` for k = 0 … N and input references
    /// `input_reference(k)` for k < N.
    pub fn set_reference(
        &mut self,
        reference: impl Fn(usize) -> SVector<f64, NX>,
        input_reference: impl Fn(usize) -> SVector<f64, NU>,
    ) {
        for k in 0..=self.horizon {
            self.reference[k] = reference(k);
            if k < self.horizon {
                self.input_reference[k] = input_reference(k);
            }
        }
    }

    /// Initial guess: states on the straight line from `x0` to the final reference, zero inputs
    /// (clamped into their bounds).
    pub fn initialize_straight_line(&mut self, x0: &SVector<f64, NX>) {
        self.warm_multipliers = false;
        let target = self.reference[self.horizon];
        let n = self.horizon as f64;
        for k in 0..=self.horizon {
            self.x[k] = x0 + (target - x0) * (k as f64 / n);
        }
        let zero = SVector::<f64, NU>::zeros();
        for u in self.u.iter_mut() {
            *u = zero.sup(&self.config.u_min).inf(&self.config.u_max);
        }
    }

    /// The initial guess of a cold solve, as the scenario names it (`[steering] guess`). Returns
    /// the guess it set: the straight line where the pursuit's rollouts have no finite cost.
    pub fn initialize(&mut self, guess: SteeringGuess, x0: &SVector<f64, NX>) -> SteeringGuess {
        match guess {
            SteeringGuess::StraightLine => {
                self.initialize_straight_line(x0);
                SteeringGuess::StraightLine
            }
            SteeringGuess::Pursuit if self.initialize_pursuit(x0) => SteeringGuess::Pursuit,
            SteeringGuess::Pursuit => SteeringGuess::StraightLine,
        }
    }

    /// Initial guess: the cheaper of the pursuit law's rollouts toward the final reference, forward
    /// and in reverse (`crate::pursuit`, where the reason is); the straight line, and false, if
    /// neither has a finite cost.
    pub fn initialize_pursuit(&mut self, x0: &SVector<f64, NX>) -> bool {
        self.warm_multipliers = false;
        let target = self.reference[self.horizon];
        let mut best = f64::INFINITY;
        for direction in Direction::BOTH {
            self.trial_x[0] = *x0;
            for k in 0..self.horizon {
                let c = &self.config;
                let u = pursuit_input(
                    &self.model,
                    c.dt_s,
                    &self.trial_x[k],
                    &target,
                    direction,
                    &c.u_min,
                    &c.u_max,
                );
                self.trial_u[k] = u;
                self.trial_x[k + 1] = self.step_model(&self.trial_x[k], &u);
            }
            let cost = self.stage_cost(&self.trial_x, &self.trial_u);
            if cost < best {
                best = cost;
                std::mem::swap(&mut self.x, &mut self.trial_x);
                std::mem::swap(&mut self.u, &mut self.trial_u);
            }
        }
        if !best.is_finite() {
            self.initialize_straight_line(x0);
            return false;
        }
        true
    }

    /// Initial guess: the rollout from `x0` of the inputs `input(k)` (clamped into their bounds),
    /// e.g. those of a solution from a nearby start. A rollout has no defects to close, so the
    /// SQP starts on the manoeuvre those inputs drive instead of choosing one afresh.
    pub fn initialize_rollout(
        &mut self,
        x0: &SVector<f64, NX>,
        mut input: impl FnMut(usize) -> SVector<f64, NU>,
    ) {
        self.warm_multipliers = false;
        self.x[0] = *x0;
        for k in 0..self.horizon {
            let u = input(k).sup(&self.config.u_min).inf(&self.config.u_max);
            self.u[k] = u;
            self.x[k + 1] = self.step_model(&self.x[k], &u);
        }
    }

    /// The rollout from `x0` of the inputs `input(k)` (clamped into their bounds) as a solution
    /// of its own, with no iteration: the target becomes the rollout's last state, and the
    /// objective is evaluated on it. Returns the objective and how far the states leave their
    /// box (0 inside). The planner re-steers a rewired node's descendants so
    /// (`planner.resteer = "rollout"`): their starts moved a little, and the manoeuvre moves
    /// with them.
    pub fn roll_out(
        &mut self,
        x0: &SVector<f64, NX>,
        input: impl FnMut(usize) -> SVector<f64, NU>,
    ) -> (f64, f64) {
        self.initialize_rollout(x0, input);
        let end = self.x[self.horizon];
        self.set_target(&end);
        (self.stage_cost(&self.x, &self.u), self.bound_violation())
    }

    /// Receding-horizon warm start: drops the first stage and repeats the last.
    pub fn shift_warm_start(&mut self) {
        self.multipliers.rotate_left(1);
        self.multipliers[self.horizon] = self.multipliers[self.horizon - 1];
        self.warm_multipliers = true;
        self.qp.shift_active_set();
        self.x.rotate_left(1);
        self.x[self.horizon] = self.x[self.horizon - 1];
        self.u.rotate_left(1);
        if self.horizon >= 2 {
            self.u[self.horizon - 1] = self.u[self.horizon - 2];
        }
    }

    /// Sets the initial guess directly (e.g. a previous solution).
    pub fn set_guess(&mut self, states: &[SVector<f64, NX>], inputs: &[SVector<f64, NU>]) {
        self.warm_multipliers = false;
        self.x.copy_from_slice(&states[..=self.horizon]);
        self.u.copy_from_slice(&inputs[..self.horizon]);
    }

    fn stage_cost(&self, x: &[SVector<f64, NX>], u: &[SVector<f64, NU>]) -> f64 {
        let c = &self.config;
        let mut j = 0.0;
        for k in 0..self.horizon {
            let e = x[k] - self.reference[k];
            let du = u[k] - self.input_reference[k];
            j += (e.transpose() * c.q * e)[(0, 0)] + (du.transpose() * c.r * du)[(0, 0)];
        }
        let e = x[self.horizon] - self.reference[self.horizon];
        j + (e.transpose() * c.q_terminal * e)[(0, 0)]
    }

    #[inline]
    fn step_model(&self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX> {
        let mut out = SVector::<f64, NX>::zeros();
        self.model.step(
            self.config.dt_s,
            x.as_slice(),
            u.as_slice(),
            out.as_mut_slice(),
        );
        out
    }

    /// The ℓ1 norm of the equality constraints' violation — Σ_k ‖f(x_k, u_k) − x_{k+1}‖₁ plus the
    /// terminal constraint's — and the largest dynamics defect.
    fn defects(&self, x: &[SVector<f64, NX>], u: &[SVector<f64, NU>]) -> (f64, f64) {
        let (mut l1, mut max) = (0.0, 0.0_f64);
        for k in 0..self.horizon {
            let d = self.step_model(&x[k], &u[k]) - x[k + 1];
            l1 += d.lp_norm(1);
            max = max.max(d.amax());
        }
        (l1 + self.terminal_defect_l1(x), max)
    }

    /// [`Nmpc::defects`] at the iterate the QP was built at, read off its offsets
    /// `c_k = f(x_k, u_k) − x_{k+1}` (`linearize` steps as `step` does, so these are the same
    /// numbers, summed in the same order) instead of stepping the model again: that was a
    /// third of the SQP's model evaluations.
    fn built_defects(&self) -> (f64, f64) {
        let (mut l1, mut max) = (0.0, 0.0_f64);
        for st in &self.qp.stages[..self.horizon] {
            l1 += st.c.lp_norm(1);
            max = max.max(st.c.amax());
        }
        (l1 + self.terminal_defect_l1(&self.x), max)
    }

    fn terminal_defect_l1(&self, x: &[SVector<f64, NX>]) -> f64 {
        let mask = self.terminal_mask();
        let e = x[self.horizon] - self.reference[self.horizon];
        (0..NX)
            .filter(|&i| mask[i])
            .map(|i| e[i].abs())
            .sum::<f64>()
    }

    fn terminal_mask(&self) -> [bool; NX] {
        let mut mask = [false; NX];
        match self.config.terminal {
            Terminal::Free => {}
            Terminal::Position => {
                mask[0] = true;
                mask[1] = true;
            }
            Terminal::Pose => mask = [true; NX],
        }
        mask
    }

    /// Keeps the iterate inside the bounds (the QP is posed around it, with the bounds as
    /// distances from it).
    fn clamp_iterate(&mut self) {
        let c = &self.config;
        for u in self.u.iter_mut() {
            *u = u.sup(&c.u_min).inf(&c.u_max);
        }
        for x in self.x.iter_mut().skip(1) {
            *x = x.sup(&c.x_min).inf(&c.x_max);
        }
    }

    /// Linearizes at the current iterate and fills the QP with the exact Hessian of the
    /// Lagrangian.
    fn build_qp(&mut self) {
        let c = &self.config;
        let n = self.horizon;
        for k in 0..=n {
            let x = self.x[k];
            let st = &mut self.qp.stages[k];
            if k < n {
                let u = self.u[k];
                let lambda = self.multipliers[k + 1];
                let l = self
                    .model
                    .linearize(c.dt_s, x.as_slice(), u.as_slice(), lambda.as_slice());
                let h = l.hessian;
                st.a = SMatrix::from_column_slice(&l.jx[..NX * NX]);
                st.b = SMatrix::from_column_slice(&l.ju[..NX * NU]);
                st.c = SVector::<f64, NX>::from_column_slice(&l.step[..NX]) - self.x[k + 1];
                st.q = c.q * 2.0 + SMatrix::<f64, NX, NX>::from_column_slice(&h.xx[..NX * NX]);
                st.s = SMatrix::from_column_slice(&h.ux[..NU * NX]);
                st.r = c.r * 2.0 + SMatrix::<f64, NU, NU>::from_column_slice(&h.uu[..NU * NU]);
                st.qv = c.q * (x - self.reference[k]) * 2.0;
                st.rv = c.r * (u - self.input_reference[k]) * 2.0;
                st.ul = c.u_min - u;
                st.uu = c.u_max - u;
                if self.input_radius.is_finite() {
                    let r = SVector::<f64, NU>::repeat(self.input_radius);
                    st.ul = st.ul.sup(&-r);
                    st.uu = st.uu.inf(&r);
                }
            } else {
                st.q = c.q_terminal * 2.0;
                st.qv = c.q_terminal * (x - self.reference[k]) * 2.0;
            }
            if k > 0 {
                st.xl = c.x_min - x;
                st.xu = c.x_max - x;
            }
        }
        self.qp.terminal_mask = self.terminal_mask();
        self.qp.terminal_value = self.reference[n] - self.x[n];
    }

    /// Replaces the QP's terminal equality by the penalty `½ w ‖x_N − r_N‖²` on its components.
    /// Returns the penalty's gradient, which is not part of the merit function's.
    fn soften_terminal(&mut self, weight: f64) -> SVector<f64, NX> {
        let n = self.horizon;
        let e = self.x[n] - self.reference[n];
        let st = &mut self.qp.stages[n];
        let mut added = SVector::<f64, NX>::zeros();
        for i in 0..NX {
            if self.qp.terminal_mask[i] {
                st.q[(i, i)] += weight;
                st.qv[i] += weight * e[i];
                added[i] = weight * e[i];
                self.qp.terminal_mask[i] = false;
            }
        }
        added
    }

    fn terminal_violation(&self, x: &[SVector<f64, NX>]) -> f64 {
        let mask = self.terminal_mask();
        let e = x[self.horizon] - self.reference[self.horizon];
        (0..NX)
            .filter(|&i| mask[i])
            .map(|i| e[i].abs())
            .fold(0.0, f64::max)
    }

    /// Runs the SQP from the current guess with `x_0 = x0`. `deadline()` returning true stops it
    /// (checked once per iteration).
    pub fn solve(
        &mut self,
        x0: &SVector<f64, NX>,
        deadline: &mut dyn FnMut() -> bool,
    ) -> SolveReport {
        self.x[0] = *x0;
        self.clamp_iterate();
        self.rho = 0.0;
        self.input_radius = f64::INFINITY;
        let input_range = (self.config.u_max - self.config.u_min).amax();
        // The first QP has no multipliers yet (Gauss–Newton) unless the warm start shifted the
        // last solve's; a cold interior point.
        if !std::mem::take(&mut self.warm_multipliers) {
            self.multipliers.fill(SVector::zeros());
            self.qp.forget_active_set();
        }
        self.qp.warm_start = false;
        let scale = 1.0 + self.x.iter().fold(0.0_f64, |m, v| m.max(v.amax()));
        let tol = self.config.tolerance;
        let mut qp_iterations = 0;
        let hessian_scale = 2.0 * self.config.q.amax().max(self.config.r.amax()).max(1.0);
        let mut merit_history = [f64::NEG_INFINITY; 4];
        let mut status = SolveStatus::MaxIterations;
        let mut iterations = 0;
        for it in 0..self.config.max_iterations {
            iterations = it;
            if it > 0 && deadline() {
                status = SolveStatus::TimeLimit;
                break;
            }
            // The exact Hessian, pivots shifted where the reduced Hessian is not positive
            // definite, if the active-set phase solves that QP; convexified stage blocks and the
            // full QP solver otherwise. Near a minimum no shift is needed, which restores
            // Newton's fast local convergence.
            let mut soft_gradient: Option<SVector<f64, NX>> = None;
            self.qp.strict = false;
            self.qp.method = QpMethod::ShiftedActiveSet;
            self.build_qp();
            let mut qp_status = self.qp.solve();
            qp_iterations += self.qp.sol.iterations;
            if qp_status != QpStatus::Solved {
                self.qp.method = QpMethod::ActiveSetThenInteriorPoint;
                // The same linearization, its indefinite stage blocks convexified.
                // The first stage's state is x₀, fixed (its step is zero), so only its input block
                // is a part of the QP's Hessian: convexified with the state's rows, a start at
                // rest (the steering angle coupled to the speed through the dynamics' second
                // derivatives) got a steering curvature of order the state weights, and the SQP
                // crept along it by 5e-5 rad per iteration to the iteration cap.
                let (first, rest) = self.qp.stages[..self.horizon].split_at_mut(1);
                convexify::<0, NU>(
                    &mut SMatrix::zeros(),
                    &mut SMatrix::zeros(),
                    &mut first[0].r,
                );
                for st in rest {
                    convexify(&mut st.q, &mut st.s, &mut st.r);
                }
                qp_status = self.qp.solve();
                qp_iterations += self.qp.sol.iterations;
            }
            if qp_status == QpStatus::Singular && self.config.terminal != Terminal::Free {
                // The terminal constraint is not reachable in this linearization (e.g. a
                // straight-line guess at rest, where the heading cannot move the position
                // sideways): this once, a stiff penalty stands in for it.
                soft_gradient = Some(self.soften_terminal(1e4 * hessian_scale));
                qp_status = self.qp.solve();
                qp_iterations += self.qp.sol.iterations;
            }
            match qp_status {
                QpStatus::Solved | QpStatus::MaxIterations => {}
                QpStatus::Singular => {
                    status = SolveStatus::Infeasible;
                    break;
                }
                QpStatus::NonFinite => {
                    status = SolveStatus::NonFinite;
                    break;
                }
            }
            self.multipliers.copy_from_slice(&self.qp.sol.pi);
            self.qp.warm_start = self.config.warm_start_qp;
            let step = self
                .qp
                .sol
                .x
                .iter()
                .map(|v| v.amax())
                .chain(self.qp.sol.u.iter().map(|v| v.amax()))
                .fold(0.0, f64::max);
            let (defect_l1, defect_max) = self.built_defects();
            let kkt = self.kkt_residual(false);
            let gradient = self.gradient_scale();
            // A step that the trust region holds is no sign of stationarity (its multipliers
            // belong to the region, not to the problem).
            let held = self.input_radius.is_finite()
                && self
                    .qp
                    .sol
                    .u
                    .iter()
                    .any(|v| v.amax() >= self.input_radius * (1.0 - 1e-9));
            let stationary = qp_status == QpStatus::Solved
                && if held {
                    // Judged on the iterate alone, whose multipliers the adjoint gives.
                    self.reduced_gradient().is_some_and(|(residual, scale)| {
                        residual <= self.config.stationarity_tolerance * scale
                    })
                } else {
                    step <= tol * scale || kkt <= self.config.stationarity_tolerance * gradient
                };
            if stationary && defect_max <= tol && self.terminal_violation(&self.x) <= tol {
                status = SolveStatus::Converged;
                break;
            }
            if stationary && defect_max <= POLISH_DEFECT && self.polish(tol) {
                // Feasible now; the next iteration re-linearizes there and checks stationarity.
                iterations = it + 1;
                continue;
            }
            // ℓ1 merit: J + ρ Σ‖c_k‖₁ with ρ above the largest dynamics multiplier.
            let pi_max = self
                .qp
                .sol
                .pi
                .iter()
                .skip(1)
                .map(|v| v.amax())
                .fold(0.0, f64::max);
            let pi_max = pi_max.max(self.qp.sol.nu.amax());
            self.rho = self.rho.max(1.5 * pi_max + 1e-6);
            let j0 = self.stage_cost(&self.x, &self.u);
            let phi0 = j0 + self.rho * defect_l1;
            merit_history.rotate_right(1);
            merit_history[0] = phi0;
            let phi_ref = merit_history.iter().copied().fold(phi0, f64::max);
            let mut slope = 0.0;
            for k in 0..=self.horizon {
                slope += self.qp.stages[k].qv.dot(&self.qp.sol.x[k]);
                if k < self.horizon {
                    slope += self.qp.stages[k].rv.dot(&self.qp.sol.u[k]);
                }
            }
            if let Some(g) = soft_gradient {
                slope -= g.dot(&self.qp.sol.x[self.horizon]);
            }
            let slope = slope - self.rho * defect_l1;
            let mut alpha = 1.0;
            let mut accepted = false;
            let mut corrected = false;
            while alpha >= 1e-10 {
                for k in 0..=self.horizon {
                    self.trial_x[k] = self.x[k] + self.qp.sol.x[k] * alpha;
                    if k < self.horizon {
                        self.trial_u[k] = self.u[k] + self.qp.sol.u[k] * alpha;
                    }
                }
                let (l1, _) = self.defects(&self.trial_x, &self.trial_u);
                let phi = self.stage_cost(&self.trial_x, &self.trial_u) + self.rho * l1;
                if phi.is_finite() && phi <= phi_ref + 1e-4 * alpha * slope.min(0.0) {
                    accepted = true;
                    break;
                }
                if alpha == 1.0 && self.second_order_correction(phi_ref, slope) {
                    accepted = true;
                    corrected = true;
                    break;
                }
                // Near feasibility the merit's penalty (ρ of order the largest multiplier, 1e4
                // with the bicycle's weights) refuses steps for the defects that the curvature of
                // `tan δ` puts into a linearized step, even where the cost falls: a steering angle
                // near its bound was moved by 3e-3 rad per iteration to the iteration cap. The
                // rollout of the stepped inputs has no defects, so it is judged on the cost.
                if alpha == 1.0 && defect_max <= POLISH_DEFECT && self.rollout_step(phi_ref, slope)
                {
                    accepted = true;
                    break;
                }
                alpha *= 0.5;
            }
            let _ = corrected;
            if !accepted {
                // No decrease even for tiny steps: at a stationary point of the merit function
                // that is not feasible, or the QP direction is not a descent direction. A step
                // the trust region holds is short because of the region, not the problem.
                status = if !held && defect_max <= tol && step <= 1e-6 * scale {
                    SolveStatus::Converged
                } else {
                    SolveStatus::Stalled
                };
                break;
            }
            // A step cut back hard means the QP's model was poor over its length: typically a
            // steering angle at a stage near rest, moved by a radian where `tan δ` is far from
            // its linearization, which makes the line search shorten every other component of
            // the step too. The next QPs keep the inputs within the step that was accepted (a
            // trust region in the input boxes), widened again by full steps.
            let input_step = self.qp.sol.u.iter().map(|v| v.amax()).fold(0.0, f64::max);
            if alpha < CUT_BACK {
                self.input_radius = (alpha * input_step).max(MIN_INPUT_RADIUS);
            } else if alpha == 1.0 && self.input_radius.is_finite() {
                self.input_radius *= 2.0;
                if self.input_radius > input_range {
                    self.input_radius = f64::INFINITY;
                }
            }
            std::mem::swap(&mut self.x, &mut self.trial_x);
            std::mem::swap(&mut self.u, &mut self.trial_u);
            self.x[0] = *x0;
            self.clamp_iterate();
            if self.x.iter().any(|v| !v.iter().all(|c| c.is_finite())) {
                status = SolveStatus::NonFinite;
                break;
            }
            iterations = it + 1;
        }
        self.finish(status, iterations, qp_iterations)
    }

    /// Solves from the current guess by the method a scenario names (`[steering] solver`).
    pub fn solve_by(
        &mut self,
        solver: SteeringSolver,
        x0: &SVector<f64, NX>,
        deadline: &mut dyn FnMut() -> bool,
    ) -> SolveReport {
        match solver {
            SteeringSolver::Sqp => self.solve(x0, deadline),
            SteeringSolver::InteriorPoint => self.solve_interior_point(x0, deadline),
        }
    }

    /// Solves from the current guess with `x_0 = x0` by the interior point of `barrier` (IPOPT's
    /// algorithm on this problem's structure; `qp_iterations` counts its factorizations), for a
    /// free terminal state. Where it does not converge (a line search its restoration by rollout
    /// cannot rescue, a fixed variable) or the terminal state is constrained, the SQP solves
    /// from the same guess instead, within what is left of the iteration cap (none after the
    /// interior point's cap or the deadline), and its report is returned with the iterations
    /// and factorizations summed and `method` saying so.
    pub fn solve_interior_point(
        &mut self,
        x0: &SVector<f64, NX>,
        deadline: &mut dyn FnMut() -> bool,
    ) -> SolveReport {
        if self.config.terminal != Terminal::Free {
            return self.solve(x0, deadline);
        }
        self.barrier.guess_x.copy_from_slice(&self.x);
        self.barrier.guess_u.copy_from_slice(&self.u);
        let (status, iterations, factorizations) = self.barrier_solve(x0, deadline);
        let remaining = self.config.max_iterations.saturating_sub(iterations);
        if matches!(status, SolveStatus::Converged | SolveStatus::TimeLimit)
            || remaining == 0
            || deadline()
        {
            // The multipliers are the interior point's, not a shifted SQP's.
            self.multipliers.copy_from_slice(&self.qp.sol.pi);
            self.warm_multipliers = false;
            let mut report = self.finish(status, iterations, factorizations);
            report.method = SteeringSolver::InteriorPoint;
            return report;
        }
        // The SQP from the same guess, within what is left of the iteration cap.
        self.x.copy_from_slice(&self.barrier.guess_x);
        self.u.copy_from_slice(&self.barrier.guess_u);
        self.warm_multipliers = false;
        let cap = std::mem::replace(&mut self.config.max_iterations, remaining);
        let mut report = self.solve(x0, deadline);
        self.config.max_iterations = cap;
        report.iterations += iterations;
        report.qp_iterations += factorizations;
        report
    }

    /// The report of a solve that ended with `status`. Whatever stopped the iteration, a
    /// dynamically consistent trajectory is handed back when the defects are small: the rollout
    /// of the inputs (if it keeps the bounds).
    fn finish(
        &mut self,
        status: SolveStatus,
        iterations: usize,
        qp_iterations: usize,
    ) -> SolveReport {
        let (_, mut defect_max) = self.defects(&self.x, &self.u);
        if status != SolveStatus::Converged
            && defect_max > 0.0
            && defect_max <= FINAL_POLISH_DEFECT
            && self.polish(self.config.tolerance)
        {
            defect_max = self.defects(&self.x, &self.u).1;
        }
        SolveReport {
            status,
            iterations,
            cost: self.stage_cost(&self.x, &self.u),
            constraint_violation: defect_max
                .max(self.bound_violation())
                .max(self.terminal_violation(&self.x)),
            kkt_residual: self.kkt_residual(true),
            qp_iterations,
            gradient_scale: self.gradient_scale(),
            method: SteeringSolver::Sqp,
        }
    }

    /// Second-order correction after a refused full step (Nocedal & Wright §18.3): the same QP
    /// with each dynamics offset `c_k` increased by the defect at the trial point, whose step
    /// bends back onto the constraints. Accepted into `trial_*` if it passes the merit test of
    /// the original step; otherwise the original QP solution is restored for backtracking.
    fn second_order_correction(&mut self, phi_ref: f64, slope: f64) -> bool {
        let n = self.horizon;
        self.saved_solution.clone_from(&self.qp.sol);
        for k in 0..n {
            self.saved_offsets[k] = self.qp.stages[k].c;
            let d = self.step_model(&self.trial_x[k], &self.trial_u[k]) - self.trial_x[k + 1];
            self.qp.stages[k].c += d;
        }
        // `qp.method` is still the one that solved the step's QP.
        let ok = self.qp.solve() == QpStatus::Solved;
        let mut accepted = false;
        if ok {
            for k in 0..=n {
                self.trial_x[k] = self.x[k] + self.qp.sol.x[k];
                if k < n {
                    self.trial_u[k] = self.u[k] + self.qp.sol.u[k];
                }
            }
            let (l1, _) = self.defects(&self.trial_x, &self.trial_u);
            let phi = self.stage_cost(&self.trial_x, &self.trial_u) + self.rho * l1;
            accepted = phi.is_finite() && phi <= phi_ref + 1e-4 * slope.min(0.0);
        }
        for k in 0..n {
            self.qp.stages[k].c = self.saved_offsets[k];
        }
        self.qp.sol.clone_from(&self.saved_solution);
        accepted
    }

    /// The QP's full step in the inputs with the states their rollout from `x_0` (zero defects),
    /// into `trial_*`: accepted if the states keep their bounds and the merit test of the step
    /// passes.
    fn rollout_step(&mut self, phi_ref: f64, slope: f64) -> bool {
        for k in 0..self.horizon {
            self.trial_u[k] = self.u[k] + self.qp.sol.u[k];
        }
        if !self.roll_out_trial(self.config.tolerance) {
            return false;
        }
        let (l1, _) = self.defects(&self.trial_x, &self.trial_u);
        let phi = self.stage_cost(&self.trial_x, &self.trial_u) + self.rho * l1;
        phi.is_finite() && phi <= phi_ref + 1e-4 * slope.min(0.0)
    }

    /// `trial_x` becomes the rollout of `trial_u` from `x_0`; whether it keeps the state bounds
    /// to `tol`.
    fn roll_out_trial(&mut self, tol: f64) -> bool {
        self.trial_x[0] = self.x[0];
        for k in 0..self.horizon {
            self.trial_x[k + 1] = self.step_model(&self.trial_x[k], &self.trial_u[k]);
        }
        let c = &self.config;
        self.trial_x
            .iter()
            .skip(1)
            .all(|x| (0..NX).all(|i| x[i] >= c.x_min[i] - tol && x[i] <= c.x_max[i] + tol))
    }

    /// First-order stationarity of the current iterate without the QP's multipliers: the
    /// dynamics multipliers from the adjoint recursion back from the free terminal state, then
    /// the gradient in the inputs, projected onto their box. Returns that residual and its scale
    /// `max(1, ‖∇J‖∞, ‖π‖∞)`. This is the test for a step that the trust region holds: the QP's
    /// multipliers then include the region's, so its residual says nothing of the problem. `None`
    /// where the adjoint is not the whole story: a terminal constraint (its multiplier is free)
    /// or a state at its box (a multiplier of its own). It takes the QP's Jacobians, so the QP
    /// must have been built at the current iterate.
    fn reduced_gradient(&self) -> Option<(f64, f64)> {
        let c = &self.config;
        if c.terminal != Terminal::Free {
            return None;
        }
        let n = self.horizon;
        let at_box = self.x.iter().skip(1).any(|x| {
            (0..NX).any(|i| x[i] <= c.x_min[i] + c.tolerance || x[i] >= c.x_max[i] - c.tolerance)
        });
        if at_box {
            return None;
        }
        let mut pi = c.q_terminal * (self.x[n] - self.reference[n]) * 2.0;
        let mut scale = pi.amax().max(1.0);
        let mut worst = 0.0_f64;
        for k in (0..n).rev() {
            let st = &self.qp.stages[k];
            let u = self.u[k];
            let cost_u = c.r * (u - self.input_reference[k]) * 2.0;
            let g = cost_u + st.b.transpose() * pi;
            for i in 0..NU {
                let r = if u[i] <= c.u_min[i] {
                    (-g[i]).max(0.0)
                } else if u[i] >= c.u_max[i] {
                    g[i].max(0.0)
                } else {
                    g[i].abs()
                };
                worst = worst.max(r);
            }
            let cost_x = c.q * (self.x[k] - self.reference[k]) * 2.0;
            scale = scale.max(cost_u.amax()).max(cost_x.amax());
            if k > 0 {
                pi = cost_x + st.a.transpose() * pi;
                scale = scale.max(pi.amax());
            }
        }
        Some((worst, scale))
    }

    /// Makes a stationary, nearly feasible iterate exactly feasible: the states become the
    /// rollout of the inputs from `x_0` (zero defects), kept only if the bounds and the terminal
    /// constraint still hold to `tol`. Near the solution the full SQP step is often refused for a
    /// transient increase of tiny defects (the Maratos effect); the rollout moves the states by
    /// no more than those defects.
    fn polish(&mut self, tol: f64) -> bool {
        self.trial_u.copy_from_slice(&self.u);
        if self.roll_out_trial(tol) && self.terminal_violation(&self.trial_x) <= tol {
            std::mem::swap(&mut self.x, &mut self.trial_x);
            true
        } else {
            false
        }
    }

    /// `max(1, ‖∇J‖∞, ‖π‖∞)` at the current iterate: the scale of the stationarity residual
    /// `∇J + Jᵀπ`, whose two terms are of those sizes.
    fn gradient_scale(&self) -> f64 {
        let c = &self.config;
        let mut g = self.qp.sol.pi.iter().fold(1.0_f64, |m, v| m.max(v.amax()));
        for k in 0..self.horizon {
            g = g
                .max((c.q * (self.x[k] - self.reference[k]) * 2.0).amax())
                .max((c.r * (self.u[k] - self.input_reference[k]) * 2.0).amax());
        }
        g.max((c.q_terminal * (self.x[self.horizon] - self.reference[self.horizon]) * 2.0).amax())
    }

    fn bound_violation(&self) -> f64 {
        let c = &self.config;
        let mut v = 0.0_f64;
        for u in &self.u {
            v = v.max((c.u_min - u).max()).max((u - c.u_max).max());
        }
        for x in self.x.iter().skip(1) {
            for i in 0..NX {
                if c.x_min[i].is_finite() {
                    v = v.max(c.x_min[i] - x[i]);
                }
                if c.x_max[i].is_finite() {
                    v = v.max(x[i] - c.x_max[i]);
                }
            }
        }
        v.max(0.0)
    }

    /// Stationarity of the NLP Lagrangian at the current iterate with the last QP's multipliers
    /// (dynamics π, bounds, terminal ν). `relinearize`: the iterate moved since the QP was built
    /// (otherwise the QP's Jacobians are the iterate's).
    fn kkt_residual(&self, relinearize: bool) -> f64 {
        let c = &self.config;
        let n = self.horizon;
        let sol = &self.qp.sol;
        let mut ja = [0.0; 16];
        let mut jb = [0.0; 8];
        let mut worst = 0.0_f64;
        for k in 0..n {
            let (x, u) = (self.x[k], self.u[k]);
            let (a, b) = if relinearize {
                self.model
                    .jacobian_x(c.dt_s, x.as_slice(), u.as_slice(), &mut ja);
                self.model
                    .jacobian_u(c.dt_s, x.as_slice(), u.as_slice(), &mut jb);
                (
                    SMatrix::<f64, NX, NX>::from_column_slice(&ja[..NX * NX]),
                    SMatrix::<f64, NX, NU>::from_column_slice(&jb[..NX * NU]),
                )
            } else {
                (self.qp.stages[k].a, self.qp.stages[k].b)
            };
            let gu = c.r * (u - self.input_reference[k]) * 2.0
                + b.transpose() * sol.pi[k + 1]
                + sol.bound_u[k];
            worst = worst.max(gu.amax());
            if k > 0 {
                let gx = c.q * (x - self.reference[k]) * 2.0 + a.transpose() * sol.pi[k + 1]
                    - sol.pi[k]
                    + sol.bound_x[k];
                worst = worst.max(gx.amax());
            }
        }
        let mask = self.terminal_mask();
        let mut gn =
            c.q_terminal * (self.x[n] - self.reference[n]) * 2.0 - sol.pi[n] + sol.bound_x[n];
        for i in 0..NX {
            if mask[i] {
                gn[i] += sol.nu[i];
            }
        }
        worst.max(gn.amax())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: usize = 20;

    fn bicycle() -> Nmpc<4, 2> {
        let q = SMatrix::from_diagonal(&SVector::<f64, 4>::new(200.0, 200.0, 100.0, 500.0));
        let config = NmpcConfig {
            dt_s: 0.2,
            q,
            r: SMatrix::from_diagonal(&SVector::<f64, 2>::new(0.01, 0.01)),
            q_terminal: q,
            u_min: SVector::<f64, 2>::new(-3.0, -1.2),
            u_max: SVector::<f64, 2>::new(3.0, 1.2),
            x_min: SVector::repeat(f64::NEG_INFINITY),
            x_max: SVector::repeat(f64::INFINITY),
            terminal: Terminal::Free,
            max_iterations: 100,
            warm_start_qp: false,
            tolerance: 1e-9,
            stationarity_tolerance: 1e-6,
        };
        Nmpc::new(RobotModel::Bicycle { wheelbase_m: 2.9 }, config, N).unwrap()
    }

    /// The cost of the inputs' rollout from `x0` (single shooting).
    fn rollout_cost(m: &Nmpc<4, 2>, x0: &SVector<f64, 4>, u: &[SVector<f64, 2>]) -> f64 {
        let mut x = vec![*x0; N + 1];
        for k in 0..N {
            x[k + 1] = m.step_model(&x[k], &u[k]);
        }
        m.stage_cost(&x, u)
    }

    /// At a feasible iterate with the inputs inside their box, the adjoint's residual is the
    /// largest component of the gradient of the rollout's cost: checked against central
    /// differences at seeded random iterates. At a converged solve it is within the tolerance.
    #[test]
    fn the_reduced_gradient_is_the_gradient_of_the_rollout_cost() {
        let mut m = bicycle();
        let mut rng = nrb_core::Rng::seed_from_u64(3);
        m.set_target(&SVector::<f64, 4>::new(4.0, 2.0, 0.5, 0.0));
        for trial in 0..20 {
            let x0 = SVector::<f64, 4>::new(
                rng.uniform_in(-1.0, 1.0),
                rng.uniform_in(-1.0, 1.0),
                rng.uniform_in(-1.0, 1.0),
                rng.uniform_in(0.0, 2.0),
            );
            m.x[0] = x0;
            for k in 0..N {
                m.u[k] =
                    SVector::<f64, 2>::new(rng.uniform_in(-2.0, 2.0), rng.uniform_in(-1.0, 1.0));
                m.x[k + 1] = m.step_model(&m.x[k], &m.u[k]);
            }
            m.build_qp();
            let (residual, scale) = m.reduced_gradient().expect("free terminal, no state box");
            let h = 1e-6;
            let mut largest = 0.0_f64;
            for k in 0..N {
                for i in 0..2 {
                    let (mut up, mut down) = (m.u.clone(), m.u.clone());
                    up[k][i] += h;
                    down[k][i] -= h;
                    let g = (rollout_cost(&m, &x0, &up) - rollout_cost(&m, &x0, &down)) / (2.0 * h);
                    largest = largest.max(g.abs());
                }
            }
            assert!(
                (residual - largest).abs() <= 1e-6 * scale,
                "trial {trial}: {residual} against {largest} (scale {scale})"
            );
            assert!(
                residual > 1e-3 * scale,
                "trial {trial}: not a test away from a minimum"
            );
        }
        let x0 = SVector::<f64, 4>::new(0.0, 0.0, 0.0, 0.0);
        m.initialize_straight_line(&x0);
        let r = m.solve(&x0, &mut || false);
        assert_eq!(r.status, SolveStatus::Converged);
        m.build_qp();
        let (residual, scale) = m.reduced_gradient().expect("free terminal, no state box");
        assert!(
            residual <= 1e-5 * scale,
            "{residual} at the solution (scale {scale})"
        );
    }
    /// The interior point ends at a KKT point of the problem: feasible, stationary with its own
    /// multipliers (handed to `kkt_residual` unscaled), on seeded random steering problems of
    /// the bicycle with the start at rest or moving, from the straight line or from a feasible
    /// rollout. A constrained terminal state is the SQP's.
    #[test]
    fn the_interior_point_ends_at_a_kkt_point() {
        let mut m = bicycle();
        let mut rng = nrb_core::Rng::seed_from_u64(11);
        for trial in 0..12 {
            let x0 = SVector::<f64, 4>::new(
                rng.uniform_in(-1.0, 1.0),
                rng.uniform_in(-1.0, 1.0),
                rng.uniform_in(-3.0, 3.0),
                if trial % 2 == 0 {
                    0.0
                } else {
                    rng.uniform_in(0.0, 2.0)
                },
            );
            let target = SVector::<f64, 4>::new(
                rng.uniform_in(-6.0, 6.0),
                rng.uniform_in(-6.0, 6.0),
                rng.uniform_in(-1.0, 1.0),
                0.0,
            );
            m.set_target(&target);
            if trial % 3 == 0 {
                // A rollout is feasible: the line search starts at θ = 0.
                m.initialize_rollout(&x0, |_| SVector::<f64, 2>::new(0.3, -0.2));
            } else {
                m.initialize_straight_line(&x0);
            }
            let r = m.solve_interior_point(&x0, &mut || false);
            assert_eq!(r.status, SolveStatus::Converged, "trial {trial}: {r:?}");
            assert!(r.constraint_violation <= 1e-8, "trial {trial}: {r:?}");
            assert!(
                r.kkt_residual <= 1e-5 * r.gradient_scale,
                "trial {trial}: {r:?}"
            );
            assert!(
                r.qp_iterations >= r.iterations,
                "one factorization per iteration at least"
            );
            assert_eq!(
                r.method,
                SteeringSolver::InteriorPoint,
                "trial {trial}: {r:?}"
            );
        }
        m.config.terminal = Terminal::Position;
        let x0 = SVector::<f64, 4>::new(0.0, 0.0, 0.0, 1.0);
        m.set_target(&SVector::<f64, 4>::new(3.0, 0.5, 0.0, 0.0));
        m.initialize_straight_line(&x0);
        let r = m.solve_interior_point(&x0, &mut || false);
        m.initialize_straight_line(&x0);
        let sqp = m.solve(&x0, &mut || false);
        assert_eq!(r, sqp, "a constrained terminal state goes to the SQP");
    }
}
