//! The scenario file as written: serde types that mirror the TOML one to one (stage one of the
//! two-stage configuration; `super::validate` turns them into a `Scenario`).
//!
//! Every table denies unknown keys, so a typo is an error rather than a silently ignored setting.
//! Matrices stay as raw TOML values here because they accept three shapes (see `docs/scenario.md`).

use serde::Deserialize;

use crate::noise::Distribution;
use crate::risk::{Allocation, CheckKind};
use crate::scenario::{
    CovarianceModel, Neighbors, PropagationEstimator, Resteer, Sampling, SteeringGuess,
    SteeringSolver,
};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawScenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub model: RawModelKind,
    pub dt_s: f64,
    pub world: RawRect,
    pub robot: RawRobot,
    #[serde(default)]
    pub obstacles: Vec<RawObstacle>,
    pub start: RawStart,
    pub goal: RawRect,
    pub sensor: RawSensor,
    pub noise: RawNoise,
    pub ukf: RawUkf,
    pub inputs: RawInputs,
    pub steering: RawNmpc,
    pub tracking: RawNmpc,
    pub planner: RawPlanner,
    pub risk: RawRisk,
    pub sim: RawSim,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum RawModelKind {
    Unicycle,
    Bicycle,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawRect {
    pub x: [f64; 2],
    pub y: [f64; 2],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawRobot {
    pub radius_m: f64,
    pub wheelbase_m: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawObstacle {
    pub name: Option<String>,
    pub rect: Option<[f64; 4]>,
    pub vertices: Option<Vec<[f64; 2]>>,
    pub covariance: Option<toml::Value>,
    pub velocity_mps: Option<[f64; 2]>,
    #[serde(default)]
    pub tracked: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawStart {
    pub state: Vec<f64>,
    pub covariance: toml::Value,
}

// Unit variants of an internally tagged enum ignore `deny_unknown_fields` (serde #2123): the empty
// struct variants make `{ kind = "full_state", landmark = … }` an error as it should be.
#[derive(Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub(crate) enum RawSensor {
    FullState {},
    RangeBearing {
        landmark: [f64; 2],
        distortion_rad: f64,
    },
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum RawProcessGain {
    Dt,
    Unit,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawNoise {
    pub distribution: Distribution,
    pub nu: Option<f64>,
    pub outer_mass: Option<f64>,
    pub process: toml::Value,
    pub measurement: toml::Value,
    pub cross: toml::Value,
    pub process_gain: RawProcessGain,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawUkf {
    pub alpha: f64,
    pub beta: f64,
    pub kappa: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawInputs {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawNmpc {
    pub horizon: usize,
    pub q: toml::Value,
    pub r: toml::Value,
    pub q_terminal: toml::Value,
    pub max_iterations: Option<usize>,
    pub guess: Option<SteeringGuess>,
    pub solver: Option<SteeringSolver>,
}

#[derive(Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub(crate) enum RawDistance {
    Euclidean {},
    Nonholonomic { k_phi: f64, k_delta: f64 },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawSample {
    pub x: [f64; 2],
    pub y: [f64; 2],
    pub heading_rad: [f64; 2],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawPlanner {
    pub iterations: usize,
    pub gamma: f64,
    pub mu_max: f64,
    pub distance: RawDistance,
    pub check: CheckKind,
    pub seed: u64,
    pub goal_bias: f64,
    pub saturation_m: f64,
    pub sample: RawSample,
    pub goal_nodes: Option<usize>,
    pub time_budget_s: Option<f64>,
    pub covariance: Option<CovarianceModel>,
    pub estimator: Option<PropagationEstimator>,
    pub neighbors: Option<Neighbors>,
    pub resteer: Option<Resteer>,
    pub rollout_reach_m: Option<f64>,
    pub sampling: Option<Sampling>,
    pub edge_solver: Option<SteeringSolver>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawRisk {
    pub allocation: Option<Allocation>,
    pub beta: Option<f64>,
    pub steps: Option<usize>,
    pub alpha: Option<f64>,
    pub world_probabilistic: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawSim {
    pub seed: u64,
    pub max_steps: usize,
}
