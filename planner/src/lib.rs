//! `nrb-planner`: NRB-RRT* (paper §6, Algorithms 1 and 2) — a kinodynamic RRT* that grows a tree
//! of state distributions ([`Planner`], [`Node`]), steers with the NMPC and propagates the
//! covariance with the UKF ([`Steerer`]), and keeps an edge only if every step passes the
//! distributionally robust (or Gaussian) collision check ([`RiskChecker`]). [`PlanReport`] is the
//! JSON of `nrb plan`.
//!
//! No clock, file or environment: the seed, the scenario and a `should_stop` closure (for time
//! budgets) are arguments; the same seed gives the same tree for any thread count.
#![forbid(unsafe_code)]

mod any;
mod check;
mod closed_loop;
mod grid;
mod pool;
mod report;
mod rrt;
mod steer;

pub use any::{PlanOptions, plan_scenario, supported};
pub use check::{Constraint, PathRisk, RiskChecker, StepRisk, Violation};
pub use closed_loop::{ClosedLoop, ClosedLoopError, ClosedLoopModel};
pub use grid::Grid;
pub use pool::WalkedResults;
pub use report::{PlanReport, TrajectoryPoint, TreeNode};
pub use rrt::{Node, PlanError, PlanStats, Planner, Rejections, StopReason, nonholonomic_distance};
pub use steer::{Edge, SteerError, Steerer};
