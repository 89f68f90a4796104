//! `Steerer`: the planner's Steer(·) — the steering NMPC from a node's terminal robot state to a
//! target, then the covariance propagation along the resulting inputs by the UKF (or, with
//! `planner.estimator = "ekf"`, the EKF; docs/design.md §2), and
//! with `planner.covariance = "closed_loop"` the true state's covariance under tracking
//! ([`ClosedLoopModel`]) — with its own solver and filter workspaces, so that parallel workers
//! each own one.

use nalgebra::SVector;
use nrb_controller::{Nmpc, NmpcConfig, NmpcError, SolveStatus, Terminal};
use nrb_core::Scenario;
use nrb_core::math;
use nrb_core::scenario::{CovarianceModel, PropagationEstimator, SteeringGuess, SteeringSolver};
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
    /// The inputs the solve started from, rolled out from the edge's start: those of the edge
    /// it replaced, when re-steered after a rewire above it (its start moved a little, so the
    /// old manoeuvre is nearly optimal still). `None`: a cold solve from `[steering] guess`.
    pub warm_start: Option<Vec<[f64; 2]>>,
    /// ΔJ: the steering objective of the edge.
    pub cost: f64,
    /// The solve's status; `Converged` for a rolled-out edge, which has no solve.
    pub status: SolveStatus,
    /// Made by [`Steerer::roll_out`] (`planner.resteer = "rollout"`): the rollout of
    /// `warm_start` from the edge's start, its target the rollout's end, not a solve.
    pub rolled_out: bool,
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
    /// Where each cold solve starts (`[steering] guess`).
    guess: SteeringGuess,
    /// How a cold solve is solved (`planner.edge_solver`); a warm re-steer always by the SQP,
    /// which starts on the old manoeuvre where an interior point would first push it off it.
    solver: SteeringSolver,
    /// Of the stage and terminal weights, for [`Steerer::cost_lower_bound`].
    bound_weights: [BoundWeights; 2],
}

impl<const NX: usize, const NZ: usize, const P: usize> Steerer<NX, NZ, P> {
    pub fn new(s: &Scenario) -> Result<Self, SteerError> {
        let cfg = NmpcConfig::<NX, 2>::from_scenario(s, &s.steering, Terminal::Free)?;
        let filter: PropagationFilter<NZ, P> = match s.planner.estimator {
            PropagationEstimator::Ukf => Ukf::from_scenario(s)?.into(),
            PropagationEstimator::Ekf => Ekf::from_scenario(s)?.into(),
        };
        // Of the weights the solver minimizes with, not of the scenario's copy.
        let dynamic = |m: &nalgebra::SMatrix<f64, NX, NX>| {
            nalgebra::DMatrix::from_column_slice(NX, NX, m.as_slice())
        };
        let bound_weights = [
            BoundWeights::of(&dynamic(&cfg.q)),
            BoundWeights::of(&dynamic(&cfg.q_terminal)),
        ];
        Ok(Self {
            nmpc: Nmpc::new(s.robot(), cfg, s.steering.horizon)?,
            propagator: Propagator::new(filter, &s.model, s.sensor),
            closed_loop: match s.planner.covariance {
                CovarianceModel::Estimate => None,
                CovarianceModel::ClosedLoop => Some(ClosedLoopModel::new(s)?),
            },
            inputs: Vec::with_capacity(2 * s.steering.horizon),
            guess: s.steering_guess,
            solver: s.planner.edge_solver,
            bound_weights,
        })
    }

    /// A lower bound of the cost of any edge from robot state `from` to `target`: the robot
    /// moves at most `dt |v|` per step (the unicycle's speed is an input, the bicycle's grows by
    /// at most `dt |a|` per step), so stage k is at least `d₀ − D_k` from the target position,
    /// and the objective is at least the position weight ([`BoundWeights`]) times the sum of
    /// those squares, plus the cost of the speed that covers the distance: the unicycle's as an
    /// input, the bicycle's as a state, whose heading also turns by at most `κ` per metre
    /// travelled (`κ = max |tan δ| / L`). A candidate whose cost plus this bound cannot win
    /// needs no steering.
    pub fn cost_lower_bound(&self, from: &[f64], target: &SVector<f64, NX>) -> f64 {
        let c = &self.nmpc.config;
        let d0 = ((target[0] - from[0]).powi(2) + (target[1] - from[1]).powi(2)).sqrt();
        let [stage, terminal] = self.bound_weights;
        let (wq, wt) = (stage.position, terminal.position);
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
                let rv = speed_effort(&c.r);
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
            nrb_core::RobotModel::Bicycle { .. } => match self.edge_for_bounds(from, target) {
                Some(edge) => bicycle_bound(&edge),
                None => 0.0,
            },
        };
        // Rounding of the solver's own sums must not make the bound exceed a true cost.
        (bound * (1.0 - 1e-9) - 1e-12).max(0.0)
    }

    /// Whether every edge from robot state `from` to `target` costs at least `room`, by bounds
    /// tighter than [`Steerer::cost_lower_bound`] and dearer (over the whole speed profile,
    /// [`profile_exceeds`], and the unicycle's over the turns its sideways reach needs,
    /// [`turn_exceeds`]): asked only of candidates that the first bound leaves, with the cost
    /// they must beat.
    pub fn cannot_cost_less(&self, from: &[f64], target: &SVector<f64, NX>, room: f64) -> bool {
        self.edge_for_bounds(from, target)
            .is_some_and(|edge| profile_exceeds(&edge, room) || turn_exceeds(&edge, room))
    }

    /// The edge from `from` to `target` as the bounds see it: the bicycle's speed a state that
    /// the acceleration moves, the unicycle's an input whose cost is the speed's share of R
    /// (with the turn rate free, a Schur complement) and whose heading turns freely.
    fn edge_for_bounds(&self, from: &[f64], target: &SVector<f64, NX>) -> Option<EdgeBound> {
        let c = &self.nmpc.config;
        let input_max = |i: usize| c.u_min[i].abs().max(c.u_max[i].abs());
        let [stage, terminal] = self.bound_weights;
        let mut edge = EdgeBound {
            stage,
            terminal,
            horizon: self.nmpc.horizon(),
            dt: c.dt_s,
            speed: 0.0,
            accel: 0.0,
            speed_input: None,
            target_speed: 0.0,
            kappa: f64::INFINITY,
            d0: ((target[0] - from[0]).powi(2) + (target[1] - from[1]).powi(2)).sqrt(),
            heading_gap: nrb_core::linalg::wrap_angle(target[2] - from[2]).abs(),
            turn: None,
        };
        match self.nmpc.model() {
            nrb_core::RobotModel::Unicycle => {
                edge.speed_input = Some(input_max(0));
                edge.stage.speed = speed_effort(&c.r);
                edge.terminal.speed = 0.0;
                let (dx, dy) = (target[0] - from[0], target[1] - from[1]);
                let swapped = nalgebra::SMatrix::<f64, 2, 2>::new(
                    c.r[(1, 1)],
                    c.r[(1, 0)],
                    c.r[(0, 1)],
                    c.r[(0, 0)],
                );
                edge.turn = Some(TurnBound {
                    lateral: (dx * math::sin(from[2]) - dy * math::cos(from[2])).abs(),
                    along: (dx * math::cos(from[2]) + dy * math::sin(from[2])).abs(),
                    rate_max: input_max(1),
                    effort: speed_effort(&swapped),
                });
            }
            nrb_core::RobotModel::Bicycle { wheelbase_m } => {
                let steer_max = input_max(1);
                if steer_max < std::f64::consts::FRAC_PI_2 {
                    edge.kappa = math::tan(steer_max) / wheelbase_m;
                }
                edge.speed = from[3].abs();
                edge.accel = input_max(0);
                edge.target_speed = target[3].abs();
            }
        }
        Some(edge)
    }

    /// Steers from the distribution `from` (with its closed-loop covariance, in that mode) to
    /// the robot state `target`: the NMPC solve (from the rollout of `warm_start`'s inputs if
    /// given, else cold), then the covariance propagation along its inputs. `None` when the
    /// solver gives no dynamically consistent trajectory or the propagation fails.
    pub fn steer(
        &mut self,
        from: &Gaussian<NZ>,
        from_closed: Option<&ClosedLoop<NZ>>,
        target: &SVector<f64, NX>,
        warm_start: Option<&[[f64; 2]]>,
    ) -> Option<Edge<NX, NZ>> {
        let mut edge = self.solve(from, target, warm_start)?;
        self.propagate(from, from_closed, &mut edge).then_some(edge)
    }

    /// The NMPC solve alone: the edge's inputs and cost, no distributions yet (a candidate whose
    /// cost cannot win needs no propagation). It starts from the rollout of `warm_start`'s
    /// inputs when they cover the horizon, else from `[steering] guess`. `None` when the solver
    /// gives no dynamically consistent trajectory.
    pub fn solve(
        &mut self,
        from: &Gaussian<NZ>,
        target: &SVector<f64, NX>,
        warm_start: Option<&[[f64; 2]]>,
    ) -> Option<Edge<NX, NZ>> {
        let x0 = SVector::<f64, NX>::from_fn(|i, _| from.mean[i]);
        // The heading is an angle: steer to the target heading's turn nearest to the current one,
        // not through a full circle.
        let mut target = *target;
        target[2] = x0[2] + nrb_core::linalg::wrap_angle(target[2] - x0[2]);
        let target = &target;
        self.nmpc.set_target(target);
        let warm_start = warm_start.filter(|u| u.len() == self.nmpc.horizon());
        let report = match warm_start {
            Some(u) => {
                self.nmpc
                    .initialize_rollout(&x0, |k| SVector::<f64, 2>::new(u[k][0], u[k][1]));
                self.nmpc.solve(&x0, &mut || false)
            }
            None => {
                self.nmpc.initialize(self.guess, &x0);
                self.nmpc.solve_by(self.solver, &x0, &mut || false)
            }
        };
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
            warm_start: warm_start.map(<[_]>::to_vec),
            cost: report.cost,
            status: report.status,
            rolled_out: false,
        })
    }

    /// The edge of `inputs` from the distribution `from` with no solve: their rollout from its
    /// mean (clamped into the input bounds), the target moved to the rollout's end, the cost the
    /// steering objective on it ([`Nmpc::roll_out`]); no distributions yet. `None` when the
    /// inputs do not cover the horizon or the rollout leaves the states' box (the world).
    pub fn roll_out(&mut self, from: &Gaussian<NZ>, inputs: &[[f64; 2]]) -> Option<Edge<NX, NZ>> {
        if inputs.len() != self.nmpc.horizon() {
            return None;
        }
        let x0 = SVector::<f64, NX>::from_fn(|i, _| from.mean[i]);
        let (cost, outside) = self
            .nmpc
            .roll_out(&x0, |k| SVector::<f64, 2>::new(inputs[k][0], inputs[k][1]));
        if outside > 1e-6 || !cost.is_finite() {
            return None;
        }
        Some(Edge {
            target: self.nmpc.states()[self.nmpc.horizon()],
            distributions: Vec::new(),
            closed_loop: Vec::new(),
            inputs: self.nmpc.inputs().iter().map(|u| [u[0], u[1]]).collect(),
            warm_start: Some(inputs.to_vec()),
            cost,
            status: SolveStatus::Converged,
            rolled_out: true,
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

/// The least `uᵀ R u` per squared unit of the unicycle's speed, whatever the turn rate (the
/// Schur complement of R's turn-rate entry; 0 when that entry is not positive).
fn speed_effort(r: &nalgebra::SMatrix<f64, 2, 2>) -> f64 {
    if r[(1, 1)] > 0.0 {
        (r[(0, 0)] - r[(0, 1)] * r[(1, 0)] / r[(1, 1)]).max(0.0)
    } else {
        0.0
    }
}

/// What a state weight `Q` guarantees of `eᵀ Q e` for the bound's three parts of the robot
/// state: `eᵀ Q e ≥ position ‖e_xy‖² (+ heading e_ψ² + speed e_v²)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct BoundWeights {
    /// The least `eᵀ Q e` per squared metre whatever the other components are: the position
    /// block's smallest eigenvalue where `Q` does not couple it to them, else `Q`'s own.
    position: f64,
    /// `Q_ψψ` and `Q_vv` (the bicycle's), where `Q` couples neither to the others (the scenario
    /// files' diagonal weights); 0 otherwise, where the position term alone is a bound.
    heading: f64,
    speed: f64,
}

impl BoundWeights {
    fn of(q: &nalgebra::DMatrix<f64>) -> Self {
        let n = q.nrows();
        let sym = (q + q.transpose()) * 0.5;
        let decoupled =
            (0..n).all(|i| (0..n).all(|j| i == j || (i < 2 && j < 2) || sym[(i, j)] == 0.0));
        // Decoupled, the position block's smallest eigenvalue is exact. Coupled, the smallest
        // eigenvalue of the whole Q is a bound whatever the other components are; the Schur
        // complement would be tighter, but a pseudo-inverse's cut-off can drop a tiny pivot
        // whose coupling term is as large as the block itself, and overstate it.
        let position = if decoupled {
            let (a, b, d) = (sym[(0, 0)], sym[(0, 1)], sym[(1, 1)]);
            0.5 * (a + d) - (0.25 * (a - d).powi(2) + b * b).sqrt()
        } else {
            sym.clone().symmetric_eigen().eigenvalues.min()
        }
        .max(0.0);
        let diagonal = |i: usize| {
            if decoupled && i < n {
                sym[(i, i)].max(0.0)
            } else {
                0.0
            }
        };
        Self {
            position: if position.is_finite() { position } else { 0.0 },
            heading: diagonal(2),
            speed: diagonal(3),
        }
    }
}

/// An edge as the bounds see it: from speed `speed` (its magnitude) to a target `d0` metres
/// and `heading_gap` radians away, with the target speed's magnitude `target_speed`.
struct EdgeBound {
    stage: BoundWeights,
    terminal: BoundWeights,
    horizon: usize,
    dt: f64,
    speed: f64,
    accel: f64,
    /// The unicycle's speed limit: its speed is an input, any magnitude up to it at any stage.
    speed_input: Option<f64>,
    target_speed: f64,
    kappa: f64,
    d0: f64,
    heading_gap: f64,
    /// The unicycle's: what its sideways reach takes ([`turn_exceeds`]).
    turn: Option<TurnBound>,
}

/// The unicycle's edge across its heading: the target's distance from the start's line of
/// motion, the turn rate's limit and its cost per (rad/s)² (its share of R, the speed free).
#[derive(Debug, Clone, Copy)]
struct TurnBound {
    lateral: f64,
    along: f64,
    rate_max: f64,
    effort: f64,
}

impl EdgeBound {
    /// A non-finite state (a NaN from upstream) gives no bound, rather than a panic in a clamp.
    fn finite(&self) -> bool {
        [
            self.dt,
            self.speed,
            self.accel,
            self.target_speed,
            self.d0,
            self.heading_gap,
        ]
        .iter()
        .all(|v| v.is_finite())
            && self.speed_input.is_none_or(f64::is_finite)
            && self.turn.is_none_or(|t| {
                [t.lateral, t.along, t.rate_max, t.effort]
                    .iter()
                    .all(|v| v.is_finite())
            })
    }
}

/// The least cost of the bicycle's edge over the distance `D` it travels: with `D_k ≤ min(m_k,
/// D)` travelled before stage k (`m_k`: accelerating at the limit from the start speed), stage k
/// is at least `d₀ − D_k` from the target and `|Δψ| − κ D_k` off its heading, and the speeds
/// cost at least `Q_vv (|v₀| − |v_t|)²` at stage 0 and, as the magnitudes of the other N − 1 sum
/// to `D/dt − |v₀|`, at least `Q_vv (D/dt − |v₀| − (N − 1) |v_t|)² / (N − 1)` there
/// (Cauchy–Schwarz). With κ finite (validation keeps `|δ| < π/2`) that is a convex function of `D`, quadratic between the breakpoints (the
/// `m_k`, `d₀`, `|Δψ| / κ`): its minimum is the least over those intervals of each quadratic's.
fn bicycle_bound(b: &EdgeBound) -> f64 {
    if !b.finite() {
        return 0.0;
    }
    let n = b.horizon;
    // Travelled before stage k at the fastest: dt Σ_{j<k} (|v₀| + j dt a).
    let reach = |k: usize| {
        let k = k as f64;
        b.dt * (k * b.speed + b.dt * b.accel * k * (k - 1.0) * 0.5)
    };
    let heading_gap = |travelled: f64| {
        if travelled <= 0.0 {
            b.heading_gap
        } else {
            (b.heading_gap - b.kappa * travelled).max(0.0)
        }
    };
    // Stage 0's speed is the start's; the other N − 1 stages' magnitudes sum to `d / dt − |v₀|`.
    let later = n.saturating_sub(1) as f64;
    let speed_cost = if later > 0.0 {
        b.stage.speed / later
    } else {
        0.0
    };
    let speed_part = |d: f64| {
        let first = b.speed - b.target_speed;
        let excess = d / b.dt - b.speed - later * b.target_speed;
        b.stage.speed * first * first + speed_cost * excess * excess
    };
    let longest = reach(n);
    let turned = if b.kappa.is_finite() {
        b.heading_gap / b.kappa
    } else {
        0.0
    };
    // The intervals between consecutive `m_k`, each split at `d₀` and `|Δψ| / κ` if inside.
    let splits = |lo: f64, hi: f64| {
        let mut ends = [b.d0, turned, hi].map(|e| if e > lo && e < hi { e } else { hi });
        ends.sort_by(f64::total_cmp);
        ends
    };
    // On `[m_{j−1}, m_j]` stages below j have travelled their most (`D_k = m_k`): their terms
    // are constants, summed in `settled`; stages j … N travel `D` and share one weight.
    let mut settled = 0.0;
    let mut best = f64::INFINITY;
    let mut lo = 0.0;
    for j in 1..=n {
        let m = reach(j - 1);
        let gap = (b.d0 - m).max(0.0);
        settled += b.stage.position * gap * gap + b.stage.heading * heading_gap(m).powi(2);
        let moving = (n - j) as f64;
        let position = moving * b.stage.position + b.terminal.position;
        let heading = moving * b.stage.heading + b.terminal.heading;
        // The bound at travel `d` on this interval, a sum of squares (no cancellation).
        let value = |d: f64| {
            let gap = (b.d0 - d).max(0.0);
            settled + position * gap * gap + heading * heading_gap(d).powi(2) + speed_part(d)
        };
        if j == 1 {
            best = value(0.0);
        }
        for hi in splits(m, reach(j).min(longest)) {
            if hi <= lo {
                continue;
            }
            // The quadratic a d² + b d + e of this piece (its constant is not needed).
            let mid = 0.5 * (lo + hi);
            let mut qa = speed_cost / (b.dt * b.dt);
            let mut qb = -2.0 * speed_cost * (b.speed + later * b.target_speed) / b.dt;
            if mid < b.d0 {
                qa += position;
                qb -= 2.0 * position * b.d0;
            }
            if b.kappa.is_finite() && b.kappa * mid < b.heading_gap {
                qa += heading * b.kappa * b.kappa;
                qb -= 2.0 * heading * b.kappa * b.heading_gap;
            }
            let d = if qa > 0.0 {
                (-qb / (2.0 * qa)).clamp(lo, hi)
            } else {
                hi
            };
            best = best.min(value(d)).min(value(hi));
            lo = hi;
        }
    }
    if best.is_finite() { best } else { 0.0 }
}

/// FISTA iterations [`box_minimum_reaches`] spends at most, checking its certificate every
/// `PROFILE_CHECK`; it stops earlier once that decides, or is within `PROFILE_GAP` (relative) of
/// the cost; `PROFILE_SLACK` is taken off the certificate, relative to the cost.
const PROFILE_ITERATIONS: usize = 200;
const PROFILE_CHECK: usize = 5;
const PROFILE_GAP: f64 = 1e-7;
const PROFILE_SLACK: f64 = 1e-4;

/// The bound over the whole speed profile instead of the distance alone: with the speed
/// magnitudes `s_k` (the bicycle's stage 0 the start's, then within `|v₀| ± k dt a`, and at
/// least 0; the unicycle's input anywhere in `[0, v_max]`) and `D_k = dt Σ_{j<k} s_j` travelled
/// before stage k, every edge costs at least
/// `f(s) = Σ_k Q_xy (d₀ − D_k)₊² + Q_ψψ (|Δψ| − κ D_k)₊² + Σ_{k<N} w_v (s_k − |v_t|)²` for its
/// own profile (`w_v`: the bicycle's `Q_vv`, the unicycle's speed share of R with `v_t = 0`;
/// the unicycle's heading turns freely, `κ = ∞`, so only its stage 0 heading term stays), so at
/// least `min f` over the box; `f` is convex, decided by [`box_minimum_reaches`]. Stage N weighs
/// with `Q_T`. Unlike [`bicycle_bound`], the car cannot be at full speed for the position terms
/// and at the target's speed for the speed terms at once: on 400 choose-parent and 400 rewire
/// candidates of a 300-iteration plan, solved to convergence offline, the candidates that lost
/// had `min f` a median 0.95 and 0.5 of their edge's cost (0.57 and 0.29 for [`bicycle_bound`]).
fn profile_exceeds(b: &EdgeBound, room: f64) -> bool {
    let n = b.horizon;
    if n == 0 || n > nrb_core::scenario::limits::HORIZON || !room.is_finite() || !b.finite() {
        return false;
    }
    let step = b.dt * b.accel;
    let lo = |k: usize| match b.speed_input {
        Some(_) => 0.0,
        None => (b.speed - k as f64 * step).max(0.0),
    };
    let hi = |k: usize| match b.speed_input {
        Some(max) => max,
        None => b.speed + k as f64 * step,
    };
    let weights = |k: usize| if k < n { &b.stage } else { &b.terminal };
    // An unbounded curvature turns any heading in no distance: only stage 0's heading term stays.
    let kappa = if b.kappa.is_finite() { b.kappa } else { 0.0 };
    let heading_weight = |k: usize| {
        if b.kappa.is_finite() {
            weights(k).heading
        } else {
            0.0
        }
    };
    let constant = if b.kappa.is_finite() {
        0.0
    } else {
        b.stage.heading * b.heading_gap * b.heading_gap
    };
    let (wv, c, dt) = (b.stage.speed, b.target_speed, b.dt);
    // ∇f's Lipschitz constant: the position and heading terms' Hessian is at most 2 dt² Lᵀ W L
    // (L the lower-triangular ones, W the weights with κ² in the heading's), whose largest row
    // sum is its first row's, 2 dt² Σ_k k w_k.
    let curvature: f64 = (0..=n)
        .map(|k| k as f64 * (weights(k).position + kappa * kappa * heading_weight(k)))
        .sum();
    let lipschitz = 2.0 * (wv + dt * dt * curvature);
    if lipschitz <= 0.0 || !lipschitz.is_finite() {
        return false;
    }
    // f and its gradient at `x`: D_k forwards, then the suffix sums of ∂f/∂D_k backwards.
    let evaluate = |x: &[f64], gradient: &mut [f64]| {
        let mut travelled = dt * x.iter().sum::<f64>();
        let mut value = constant;
        let mut suffix = 0.0;
        for k in (0..=n).rev() {
            if k < n {
                travelled -= dt * x[k];
                let excess = x[k] - c;
                value += wv * excess * excess;
                gradient[k] = dt * suffix + 2.0 * wv * excess;
            }
            // `travelled` is now D_k (before stage k's own speed moves the car).
            let w = weights(k);
            let gap = (b.d0 - travelled).max(0.0);
            let turn = (b.heading_gap - kappa * travelled).max(0.0);
            let hw = heading_weight(k);
            value += w.position * gap * gap + hw * turn * turn;
            suffix += -2.0 * w.position * gap - 2.0 * hw * kappa * turn;
        }
        value
    };
    let mut s = [0.0; nrb_core::scenario::limits::HORIZON];
    let s = &mut s[..n];
    for (k, v) in s.iter_mut().enumerate() {
        *v = c.clamp(lo(k), hi(k));
    }
    box_minimum_reaches(s, lo, hi, lipschitz, room, evaluate)
}

/// The unicycle's bound across its heading. It moves sideways to its start's line of motion only
/// as far as its heading has turned: stage k is at least `(ℓ − L_k)₊` from the target, with `ℓ`
/// the target's distance from that line and `L_k = dt v_max Σ_{j<k} min(1, ψ_j)` (`|sin φ| ≤
/// min(1, |φ|)`, either direction of driving), `ψ_j = dt Σ_{i<j} u_i` the most it has turned
/// before stage j with turn rates of magnitudes `u_i ≤ ω_max`, each costing at least `r_ω u_i²`.
/// So every edge costs at least `min g` over that box of
/// `g(u) = Σ_k Q_xy (ℓ − L_k)₊² + r_ω Σ_i u_i²` (the speed's cost left out): convex, as `L_k` is
/// concave in `u`. Decided by [`box_minimum_reaches`], whose certificate a subgradient at the
/// kinks of `min(1, ψ)` keeps below `min g`. On a 1000-iteration unicycle plan the candidates that lost in choose-parent lay a
/// median 0.89 of their distance across the start's heading, where the distance bound was a
/// median quarter of their cost.
fn turn_exceeds(b: &EdgeBound, room: f64) -> bool {
    let n = b.horizon;
    let (Some(t), Some(v_max)) = (b.turn, b.speed_input) else {
        return false;
    };
    if n == 0 || n > nrb_core::scenario::limits::HORIZON || !room.is_finite() || !b.finite() {
        return false;
    }
    let weights = |k: usize| {
        if k < n {
            b.stage.position
        } else {
            b.terminal.position
        }
    };
    let reach = b.dt * v_max;
    let turn_step = b.dt;
    // The smooth part's curvature is at most 2 r_ω + 2 (dt · reach)² tr(Mᵀ W M), M_ki the
    // count of stages j with i < j < k: tr = Σ_k w_k Σ_{m<k−1} (m + 1)².
    let trace: f64 = (2..=n)
        .map(|k| {
            let m = (k - 1) as f64;
            weights(k) * m * (m + 1.0) * (2.0 * m + 1.0) / 6.0
        })
        .sum();
    let lipschitz = 2.0 * t.effort + 2.0 * (turn_step * reach).powi(2) * trace;
    if lipschitz <= 0.0 || !lipschitz.is_finite() || t.lateral <= 0.0 {
        return false;
    }
    let mut turned = [0.0; nrb_core::scenario::limits::HORIZON];
    let mut gaps = [0.0; nrb_core::scenario::limits::HORIZON + 1];
    // Along the line the error is at least (a − k dt v_max)₊ whatever the turns: a constant.
    let along: f64 = (0..=n)
        .map(|k| weights(k) * (t.along - k as f64 * reach).max(0.0).powi(2))
        .sum();
    // g and a subgradient at `x`: ψ_j and L_k forwards, then the suffix sums backwards
    // (∂g/∂u_i = 2 r_ω u_i − 2 dt · reach Σ_{j>i, ψ_j<1} Σ_{k>j} w_k (ℓ − L_k)₊).
    let evaluate = |x: &[f64], gradient: &mut [f64]| {
        let mut psi = 0.0;
        for j in 0..n {
            turned[j] = psi;
            psi += turn_step * x[j];
        }
        let mut value = along;
        let mut lateral = 0.0;
        for k in 0..=n {
            let gap = (t.lateral - lateral).max(0.0);
            gaps[k] = gap;
            value += weights(k) * gap * gap;
            if k < n {
                lateral += reach * turned[k].min(1.0);
            }
        }
        // after_j = Σ_{k>j} w_k gap_k; pull_i = Σ_{j>i, ψ_j<1} after_j.
        let mut after = 0.0;
        let mut pull = 0.0;
        for i in (0..n).rev() {
            after += weights(i + 1) * gaps[i + 1];
            // `after` is now Σ_{k>i} w_k gap_k, the weight of stage i's turn on later stages.
            gradient[i] = 2.0 * t.effort * x[i] - 2.0 * turn_step * reach * pull;
            if turned[i] < 1.0 {
                pull += after;
            }
            value += t.effort * x[i] * x[i];
        }
        value
    };
    let mut u = [0.0; nrb_core::scenario::limits::HORIZON];
    box_minimum_reaches(
        &mut u[..n],
        |_| 0.0,
        |_| t.rate_max,
        lipschitz,
        room,
        evaluate,
    )
}

/// Whether the minimum of a convex `f` over the box `[lo(k), hi(k)]` reaches `room`, from `x`
/// in the box: `evaluate(x, g)` gives `f(x)` and writes a subgradient into `g`. For any `x` in
/// the box `f(x) + min_y gᵀ (y − x)` (each component at the end its gradient prefers) is below
/// the minimum; accelerated projected gradient (FISTA, step `1 / lipschitz`) drives `x` to the
/// minimum and that certificate up to it, until the certificate less `PROFILE_SLACK` of the
/// cost reaches `room` (true), or `f(x)` falls below it, the two meet, or the iterations run out
/// (false).
fn box_minimum_reaches(
    x: &mut [f64],
    lo: impl Fn(usize) -> f64,
    hi: impl Fn(usize) -> f64,
    lipschitz: f64,
    room: f64,
    mut evaluate: impl FnMut(&[f64], &mut [f64]) -> f64,
) -> bool {
    let n = x.len();
    if n > nrb_core::scenario::limits::HORIZON {
        return false;
    }
    let mut previous = [0.0; nrb_core::scenario::limits::HORIZON];
    let mut y = [0.0; nrb_core::scenario::limits::HORIZON];
    let mut gradient = [0.0; nrb_core::scenario::limits::HORIZON];
    let (previous, y, gradient) = (&mut previous[..n], &mut y[..n], &mut gradient[..n]);
    previous.copy_from_slice(x);
    let mut momentum = 1.0_f64;
    for it in 0..=PROFILE_ITERATIONS {
        if it % PROFILE_CHECK == 0 || it == PROFILE_ITERATIONS {
            let value = evaluate(x, gradient);
            let linear: f64 = (0..n)
                .map(|k| (gradient[k] * (lo(k) - x[k])).min(gradient[k] * (hi(k) - x[k])))
                .sum();
            // Less a slack of 1e-4 of the cost: the solver's edges keep the dynamics to 1e-6 per
            // step, not exactly, and a straight edge's cost comes within 1.3e-5 of the profile
            // bound.
            let certificate = value + linear - PROFILE_SLACK * value.abs();
            if !certificate.is_finite() {
                return false;
            }
            if certificate >= room {
                return true;
            }
            // `min f ≤ f(x) < room`: no bound of this kind can reach it; nor can a converged one.
            if value < room || value - certificate <= PROFILE_GAP * value.abs() {
                return false;
            }
        }
        if it == PROFILE_ITERATIONS {
            return false;
        }
        let next = 0.5 * (1.0 + (1.0 + 4.0 * momentum * momentum).sqrt());
        let beta = (momentum - 1.0) / next;
        momentum = next;
        for k in 0..n {
            y[k] = x[k] + beta * (x[k] - previous[k]);
        }
        evaluate(y, gradient);
        previous.copy_from_slice(x);
        for k in 0..n {
            x[k] = (y[k] - gradient[k] / lipschitz).clamp(lo(k), hi(k));
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    /// `eᵀ Q e ≥ position ‖e_xy‖² + heading e_ψ² + speed e_v²` for random PSD weights, coupled
    /// (Q's smallest eigenvalue for the position alone) and diagonal (all three parts, exact),
    /// at random `e`.
    #[test]
    fn the_bound_weights_hold_for_any_psd_weight() {
        let mut rng = nrb_core::Rng::seed_from_u64(5);
        for case in 0..200 {
            let n = 3 + case % 2;
            let q = if case % 3 == 0 {
                DMatrix::from_diagonal(&nalgebra::DVector::from_fn(n, |_, _| {
                    rng.uniform_in(0.0, 10.0)
                }))
            } else {
                let l = DMatrix::from_fn(n, n, |_, _| rng.uniform_in(-2.0, 2.0));
                &l * l.transpose()
            };
            let w = BoundWeights::of(&q);
            if case % 3 != 0 {
                assert_eq!((w.heading, w.speed), (0.0, 0.0), "coupled: position alone");
            }
            for _ in 0..50 {
                let e = nalgebra::DVector::from_fn(n, |_, _| rng.uniform_in(-3.0, 3.0));
                let quadratic = (e.transpose() * &q * &e)[(0, 0)];
                let mut bound = w.position * (e[0] * e[0] + e[1] * e[1]) + w.heading * e[2] * e[2];
                if n > 3 {
                    bound += w.speed * e[3] * e[3];
                }
                assert!(
                    bound <= quadratic * (1.0 + 1e-12) + 1e-12,
                    "{bound} > {quadratic}"
                );
            }
            // Decoupled, the weight is exact along the position block's weakest direction;
            // coupled, it is Q's smallest eigenvalue.
            let eigen = q.clone().symmetric_eigen();
            if case % 3 == 0 {
                let block = q.view((0, 0), (2, 2)).into_owned().symmetric_eigen();
                let least = block.eigenvalues.min();
                assert!((least - w.position).abs() <= 1e-12 * least.abs().max(1.0));
            } else {
                let least = eigen.eigenvalues.min().max(0.0);
                assert!((least - w.position).abs() <= 1e-12 * least.abs().max(1.0));
            }
        }
    }
}
