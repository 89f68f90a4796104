//! Scenario files: `Scenario` (validated, ready to build models, filters, solvers and the planner),
//! parsed from TOML text by [`Scenario::from_toml_str`], and `ScenarioError`, which names the file,
//! the key path and what was expected.
//!
//! The library never reads files: the caller passes the text and a name for it (the path), so the
//! same code validates files, embedded scenarios and test fixtures. Keys are documented in
//! `docs/scenario.md`.

mod raw;
mod validate;

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use crate::geometry::{ConvexPolygon, Rect};
use crate::linalg::{serde_rows, serde_vec};
use crate::model::{JointModel, RobotModel};
use crate::noise::Family;
use crate::risk::{Allocation, CheckKind, RiskAllocation};
use crate::sensor::SensorModel;

/// Most obstacles a scenario may track in the joint state. The estimators are compiled for each
/// joint size (const generics), so the set is finite; three covers the paper's scenarios with room.
pub const MAX_TRACKED_OBSTACLES: usize = 3;

/// Upper limits on the sizes a scenario (or a flag that overrides one) may ask for. Validation
/// refuses more with [`ErrorKind::TooLarge`], naming the key, so that no valid file makes the
/// program allocate without bound. Each limit bounds memory that grows with its size: an NMPC's
/// workspaces with its horizon, the planner's tree (every node keeps its edge's distributions)
/// with iterations × steering horizon, and a run (its recording, a Monte Carlo's kept paths)
/// with its step cap; the SQP's iteration cap sizes nothing but bounds a solve's time.
/// `risk.steps` sizes nothing (it only sets `α = β / (T + 1)`) and has none.
pub mod limits {
    /// Most stages of the steering or the tracking NMPC (200 s at Δt = 0.2 s).
    pub const HORIZON: usize = 1000;
    /// Most planner iterations.
    pub const ITERATIONS: usize = 100_000;
    /// Most SQP iterations per NMPC solve (`steering.max_iterations`, `tracking.max_iterations`):
    /// it sizes nothing, but bounds the time one solve may take.
    pub const SQP_ITERATIONS: usize = 10_000;
    /// Most planner iterations × steering horizon: the edge steps the tree may store (about
    /// 1.8 GB of distributions for the largest joint state, 10).
    pub const TREE_STEPS: usize = 2_000_000;
    /// Most steps of a run (`sim.max_steps`; 5.5 h at Δt = 0.2 s).
    pub const MAX_STEPS: usize = 100_000;
    /// Most steps of a planned reference (4096 points, what a trajectory message on the bus
    /// holds): the planner does not build longer paths (the `length` constraint of its
    /// `rejections`), so no reference is ever cut.
    pub const REFERENCE_STEPS: usize = 4095;

    /// Why `iterations` planner iterations of a `horizon`-stage steering NMPC are too many, if
    /// they are.
    pub fn iterations(iterations: usize, horizon: usize) -> Result<(), String> {
        if iterations > ITERATIONS {
            return Err(format!("{iterations} iterations; at most {ITERATIONS}"));
        }
        match iterations.checked_mul(horizon) {
            Some(n) if n <= TREE_STEPS => Ok(()),
            _ => Err(format!(
                "{iterations} iterations of a {horizon}-step steering horizon would store up to {} edge steps; at most {TREE_STEPS} (iterations × steering.horizon)",
                iterations.saturating_mul(horizon)
            )),
        }
    }
}

/// What class of problem a scenario file has. Each has its own message; tests match on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum ErrorKind {
    /// Not TOML at all.
    Syntax,
    UnknownKey,
    MissingKey,
    WrongType,
    /// A value of the right type outside the accepted set (e.g. an unknown model name).
    InvalidValue,
    /// NaN or ±inf.
    NonFinite,
    /// A vector or matrix whose size does not match the model.
    WrongLength,
    NotSymmetric,
    NotPositiveDefinite,
    NotPositiveSemiDefinite,
    /// `Σw − M Σv⁻¹ Mᵀ` is not positive semi-definite: the joint (w, v) covariance is invalid.
    DecorrelatedNotPositive,
    /// A risk α or β outside (0, 0.5].
    RiskOutOfRange,
    OutsideWorld,
    StartInObstacle,
    GoalInObstacle,
    /// Geometry that is not a convex polygon.
    BadPolygon,
    /// A size above its limit in [`limits`].
    TooLarge,
}

/// A scenario that cannot be used, with where and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{origin}: {path}: {message}")]
pub struct ScenarioError {
    /// The file (or other source) the text came from.
    pub origin: String,
    /// Dotted key path, e.g. `noise.process` or `obstacles[2].rect`; `<root>` for the whole file.
    pub path: String,
    pub kind: ErrorKind,
    pub message: String,
}

/// The robot's state distribution at `t = 0`, over the joint state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StateDistribution {
    #[serde(with = "serde_vec")]
    pub mean: DVector<f64>,
    #[serde(with = "serde_rows")]
    pub covariance: DMatrix<f64>,
}

/// One obstacle as checked.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Obstacle {
    pub name: String,
    /// The obstacle's own shape at `t = 0`.
    pub polygon: ConvexPolygon,
    /// The shape inflated by the robot radius: the set the robot *centre* must avoid.
    pub inflated: ConvexPolygon,
    /// Position covariance `[xx, xy, yy]` of an untracked obstacle (tracked ones take theirs from
    /// the joint state estimate).
    pub covariance: [f64; 3],
    pub velocity_mps: [f64; 2],
    /// Index among the tracked obstacles (its position is `Z[n + 2k .. n + 2k + 2]`), if tracked.
    pub tracked: Option<usize>,
}

impl Obstacle {
    /// Where the obstacle's reference point (vertex centroid) is at time `t_s` if it keeps its
    /// constant velocity.
    pub fn predicted_offset(&self, t_s: f64) -> [f64; 2] {
        [self.velocity_mps[0] * t_s, self.velocity_mps[1] * t_s]
    }
}

/// How process noise enters the dynamics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProcessGain {
    /// `Z⁺ = f(Z, u) + Δt w` (paper eqs. st_unicycle and st_bicycle).
    Dt,
    /// `Z⁺ = f(Z, u) + w`.
    Unit,
}

/// Noise statistics. `process`, `measurement` and `cross` are as written in the file (Σw, Σv, M);
/// the `effective_*` fields are what is added per step, with the process gain applied.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NoiseSpec {
    /// The family of w and v (and of the start's draw): `distribution`, with `nu` or
    /// `outer_mass` where it has one.
    #[serde(flatten)]
    pub distribution: Family,
    pub process_gain: ProcessGain,
    #[serde(with = "serde_rows")]
    pub process: DMatrix<f64>,
    #[serde(with = "serde_rows")]
    pub measurement: DMatrix<f64>,
    #[serde(with = "serde_rows")]
    pub cross: DMatrix<f64>,
    /// `G Σw Gᵀ` with `G = Δt I` or `I`.
    #[serde(with = "serde_rows")]
    pub effective_process: DMatrix<f64>,
    /// `G M`.
    #[serde(with = "serde_rows")]
    pub effective_cross: DMatrix<f64>,
}

/// Van der Merwe scaled sigma-point parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct UkfParams {
    pub alpha: f64,
    pub beta: f64,
    pub kappa: f64,
}

/// Box bounds on the input.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InputBounds {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

/// Weights and horizon of one NMPC role (steering or tracking), over the robot state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NmpcWeights {
    pub horizon: usize,
    /// The SQP's iteration cap per solve (`max_iterations`, default
    /// [`NmpcWeights::DEFAULT_MAX_ITERATIONS`]).
    pub max_iterations: usize,
    #[serde(with = "serde_rows")]
    pub q: DMatrix<f64>,
    #[serde(with = "serde_rows")]
    pub r: DMatrix<f64>,
    #[serde(with = "serde_rows")]
    pub q_terminal: DMatrix<f64>,
}

/// The initial guess a cold steering solve starts from (`[steering] guess`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SteeringGuess {
    /// States on the straight line from the start to the target, zero inputs.
    StraightLine,
    /// The cheaper rollout of a law that turns toward the target and drives to it, forward or in
    /// reverse (`nrb-controller`'s `pursuit`).
    Pursuit,
}

impl SteeringGuess {
    pub const fn name(self) -> &'static str {
        match self {
            SteeringGuess::StraightLine => "straight_line",
            SteeringGuess::Pursuit => "pursuit",
        }
    }

    /// The guess a scenario gets when it names none: the one that reaches IPOPT's optimum more
    /// often on the planner's class of problems for that model (BENCHMARKS.md, issue 17): the
    /// pursuit for the unicycle (360/360 within 1e-4 against 334/360 from the straight line), the
    /// straight line for the bicycle (whose pursuit, blind to the street's sides, does worse).
    pub const fn default_for(robot: RobotModel) -> Self {
        match robot {
            RobotModel::Unicycle => SteeringGuess::Pursuit,
            RobotModel::Bicycle { .. } => SteeringGuess::StraightLine,
        }
    }
}

impl NmpcWeights {
    /// The SQP's iteration cap when a scenario names none.
    pub const DEFAULT_MAX_ITERATIONS: usize = 100;
}

/// Which covariance the planner checks along an edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CovarianceModel {
    /// The estimate's, propagated by the UKF (the paper's).
    Estimate,
    /// The true state's around the reference, under the tracking law and the filter
    /// (docs/risk.md).
    ClosedLoop,
}

impl CovarianceModel {
    pub const fn name(self) -> &'static str {
        match self {
            CovarianceModel::Estimate => "estimate",
            CovarianceModel::ClosedLoop => "closed_loop",
        }
    }

    /// Why this model cannot be used with `noise`, if it cannot: the closed-loop model is
    /// derived for uncorrelated process and measurement noise (docs/risk.md). The one rule
    /// behind validation, the `--covariance` flag and the planner's model.
    pub fn refusal(self, noise: &NoiseSpec) -> Option<&'static str> {
        (self == CovarianceModel::ClosedLoop && noise.effective_cross.iter().any(|v| *v != 0.0))
            .then_some(
                "the closed-loop covariance model needs uncorrelated process and measurement noise (noise.cross = 0)",
            )
    }
}

/// The filter the planner propagates each edge's distributions with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PropagationEstimator {
    /// The unscented Kalman filter (the paper's, and the perception process's).
    Ukf,
    /// The extended Kalman filter: first-order moments, for the paper's UKF/EKF comparison.
    Ekf,
}

impl PropagationEstimator {
    pub const fn name(self) -> &'static str {
        match self {
            PropagationEstimator::Ukf => "ukf",
            PropagationEstimator::Ekf => "ekf",
        }
    }
}

/// The one table of an enum's names in scenarios and flags (`ALL`), and what is derived from it:
/// `name`, `from_name`, and the `String` conversions serde parses and writes it through.
macro_rules! named_enum {
    ($ty:ident, [$(($variant:ident, $name:literal)),+ $(,)?]) => {
        impl $ty {
            /// Every value, with its name in scenarios and flags (the one table of this enum).
            pub const ALL: &'static [($ty, &'static str)] = &[$(($ty::$variant, $name)),+];

            pub fn name(self) -> &'static str {
                Self::ALL
                    .iter()
                    .find(|(v, _)| *v == self)
                    .map_or("", |(_, name)| name)
            }

            pub fn from_name(name: &str) -> Option<Self> {
                Self::ALL.iter().find(|(_, s)| *s == name).map(|(v, _)| *v)
            }
        }

        impl TryFrom<String> for $ty {
            type Error = String;
            fn try_from(s: String) -> Result<Self, String> {
                Self::from_name(&s).ok_or_else(|| {
                    let names: Vec<&str> = Self::ALL.iter().map(|(_, n)| *n).collect();
                    format!("unknown variant `{s}`, expected one of {names:?}")
                })
            }
        }

        impl From<$ty> for &'static str {
            fn from(v: $ty) -> Self {
                v.name()
            }
        }
    };
}

/// Which tree nodes the planner connects a new node to and rewires through (its "near nodes").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum Neighbors {
    /// Those within the shrinking radius `min(γ (log n / n)^{1/(d+1)}, μ_max)` (the paper's).
    Radius,
    /// The `⌈e (1 + 1/d) log n⌉` nearest in the planner's metric (Karaman and Frazzoli's
    /// k-nearest RRT*, also asymptotically optimal): a count that grows like the logarithm of
    /// the tree, where the radius form's grows like its square root.
    KNearest,
}

named_enum!(Neighbors, [(Radius, "radius"), (KNearest, "k_nearest")]);

/// Where the planner's re-steering of a rewired node's descendants starts (their starts moved by
/// what their parents' ends moved).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum Resteer {
    /// From `[steering] guess`, as a new edge: every edge is what a cold steer from its parent
    /// gives.
    Cold,
    /// From the rollout of the edge's old inputs: fewer SQP iterations (the bicycle's about a
    /// sixth), the manoeuvre kept, an edge that depends on the one it replaced.
    Warm,
    /// No solve: the old inputs rolled out and propagated from the new start, the edge's target
    /// moved to where they now lead (a start that moved a little moves the manoeuvre with it,
    /// at nearly its old cost); one that then leaves the world's box, ends outside the goal
    /// region a goal node was in, ends farther than `planner.rollout_reach_m` from the target
    /// the node was made for, or fails the check is steered cold to its target instead (to the
    /// target it was made for, with a reach).
    Rollout,
}

named_enum!(
    Resteer,
    [(Cold, "cold"), (Warm, "warm"), (Rollout, "rollout")]
);

impl Resteer {
    /// The default where a scenario names none, by what was measured for each model (BENCHMARKS.md,
    /// issue 17): rolled out for the bicycle, whose cold solves take about 19 SQP iterations and
    /// warm re-steers 3.4, and whose rolled-out plans were faster on 10 and cheaper on 11 of 12
    /// plans against warm ones (300 and 1000 iterations); cold for the unicycle, whose cold solves
    /// are cheap (5.3 against 3.2) and whose warm and rolled-out trees reached the small
    /// fixture's goal on fewer seeds (16 and 8 against 31 of 160). Where the bicycle's risk
    /// budget binds (the certificate's β = 0.1), its rolled-out tree finds a DR plan that the
    /// warm one did not, kept so far from the parked car that it runs 0.10 m (1.4 σ) from the
    /// street's far side, which the paper checks on the mean only (docs/results.md).
    pub const fn default_for(robot: RobotModel) -> Self {
        match robot {
            RobotModel::Unicycle => Resteer::Cold,
            RobotModel::Bicycle { .. } => Resteer::Rollout,
        }
    }

    /// Why `planner.rollout_reach_m = reach` cannot go with these re-steers, if it cannot: it is
    /// a positive, finite distance, and only rolled-out re-steers have one. The one rule behind
    /// validation and the `--rollout-reach` flag.
    pub fn reach_refusal(self, reach: f64) -> Option<String> {
        if !reach.is_finite() || reach <= 0.0 {
            Some(format!(
                "expected a positive, finite distance in metres, found {reach}"
            ))
        } else if self != Resteer::Rollout {
            Some(format!(
                "applies only to rolled-out re-steers (resteer = \"rollout\"), and they are \"{}\"",
                self.name()
            ))
        } else {
            None
        }
    }
}

/// Where the planner draws its samples once a path to the goal exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum Sampling {
    /// The whole sample region (and the goal region with `goal_bias`) throughout (the paper's).
    Uniform,
    /// As `Uniform` until a goal node exists; then a target from which no possible parent (the
    /// nearest node or a near node), at its cost now plus the lower bound of its edge's cost,
    /// could make a node cheaper than the best goal node is redrawn: the iterations go where a
    /// better path could pass.
    Informed,
}

named_enum!(Sampling, [(Uniform, "uniform"), (Informed, "informed")]);

/// The method of a cold steering solve: `nrb steer`'s (`[steering] solver`, default by model) and
/// the planner's edges' (`[planner] edge_solver`, default `sqp`: the interior point takes about a
/// hundred iterations on every edge, easy or not, and made bicycle plans three times slower,
/// BENCHMARKS.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum SteeringSolver {
    /// The line-search SQP on the exact Hessian (`nrb-controller`'s `Nmpc::solve`).
    Sqp,
    /// The primal-dual interior point with a filter line search, IPOPT's algorithm
    /// (`Nmpc::solve_interior_point`), the SQP where it does not converge.
    InteriorPoint,
}

named_enum!(
    SteeringSolver,
    [(Sqp, "sqp"), (InteriorPoint, "interior_point")]
);

impl SteeringSolver {
    /// The solver a scenario gets when it names none, by what was measured on the planner's
    /// class of problems (BENCHMARKS.md, issue 17): the interior point for the bicycle (within
    /// 1e-4 of IPOPT's objective or better on 59/60, 95/98 and 193/196 held out, against the
    /// SQP's 43/60, 60/98 and 133/196), the SQP for the unicycle (from its pursuit guess, at
    /// IPOPT's objective or better on all 360).
    pub const fn default_for(robot: RobotModel) -> Self {
        match robot {
            RobotModel::Unicycle => SteeringSolver::Sqp,
            RobotModel::Bicycle { .. } => SteeringSolver::InteriorPoint,
        }
    }
}

/// The planner's distance metric (paper eq. nonhol_dist).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum DistanceMetric {
    Euclidean,
    Nonholonomic { k_phi: f64, k_delta: f64 },
}

/// Region and heading range the planner samples targets from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampleRegion {
    pub region: Rect,
    pub heading_rad: [f64; 2],
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannerSettings {
    pub iterations: usize,
    pub gamma: f64,
    pub mu_max: f64,
    pub distance: DistanceMetric,
    pub check: CheckKind,
    pub seed: u64,
    /// Probability of sampling the goal region instead of the whole sample region.
    pub goal_bias: f64,
    /// Longest straight-line distance from the nearest node to a steering target.
    pub saturation_m: f64,
    pub sample: SampleRegion,
    /// Stop once this many goal nodes exist.
    pub goal_nodes: Option<usize>,
    /// Stop after this much planning time (anytime planning).
    pub time_budget_s: Option<f64>,
    /// The covariance the check uses (default `estimate`).
    pub covariance: CovarianceModel,
    /// The filter that propagates the distributions along an edge (default `ukf`).
    pub estimator: PropagationEstimator,
    /// The near nodes: within the shrinking radius, or the k nearest (default `radius`).
    pub neighbors: Neighbors,
    /// Where a rewired node's descendants are re-steered from (default by model,
    /// [`Resteer::default_for`]).
    pub resteer: Resteer,
    /// With rolled-out re-steers: how far a node's end may be from the target it was made for
    /// (its anchor); a rollout that ends farther, or fails otherwise, is steered cold to the
    /// anchor instead.
    /// `None`: no bound.
    pub rollout_reach_m: Option<f64>,
    /// Uniform throughout, or informed once a path exists (default `uniform`).
    pub sampling: Sampling,
    /// The method of the cold edge solves (new edges, cold re-steers; default `sqp`). A warm
    /// re-steer is always the SQP's.
    pub edge_solver: SteeringSolver,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimSettings {
    pub seed: u64,
    pub max_steps: usize,
}

/// A validated scenario: every size matches the model, every covariance is usable, every risk is in
/// (0, 0.5], and the start is a free, in-world state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    /// Robot plus tracked obstacles, with `dt`.
    pub model: JointModel,
    pub world: Rect,
    pub robot_radius_m: f64,
    pub obstacles: Vec<Obstacle>,
    pub start: StateDistribution,
    pub goal: Rect,
    pub sensor: SensorModel,
    /// Number of measurement outputs `p`.
    pub output_dim: usize,
    pub noise: NoiseSpec,
    pub ukf: UkfParams,
    pub inputs: InputBounds,
    pub steering: NmpcWeights,
    /// The steering NMPC's cold-start guess (the planner's new edges, its re-steers with
    /// `planner.resteer = "cold"`, and `nrb steer`).
    pub steering_guess: SteeringGuess,
    /// The method of `nrb steer`'s solve (`[steering] solver`, default by model; the planner's
    /// edges have `planner.edge_solver`).
    pub steering_solver: SteeringSolver,
    pub tracking: NmpcWeights,
    pub planner: PlannerSettings,
    pub risk: RiskAllocation,
    pub sim: SimSettings,
}

impl Scenario {
    /// Parses and validates a scenario. `origin` (usually the file path) prefixes every error.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        validate::parse(text, origin)
    }

    pub fn robot(&self) -> RobotModel {
        self.model.robot
    }

    /// `n_z`.
    pub fn state_dim(&self) -> usize {
        self.model.state_dim()
    }

    /// The region the robot centre must stay in: the world shrunk by the robot radius.
    pub fn free_world(&self) -> Rect {
        self.world.shrunk(self.robot_radius_m)
    }
}
