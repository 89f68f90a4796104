//! The tasks: one type per role of the control loop (`SimTask`, `PerceptionTask`,
//! `ControllerTask`, `PlannerTask`), each built from the scenario and stepped with bus messages in
//! and bus messages out. A task touches no bus, clock, file or environment; whatever runs it owns
//! those. Three runners drive the same tasks, so each role's behaviour is written once:
//!
//! - the bus runner: one OS process per task (`crate::sim`, `crate::perception`,
//!   `crate::controller`, `crate::planner`), receiving and sending over iceoryx2;
//! - the in-process runner ([`crate::inprocess`]): every task in one loop, for the Monte Carlo,
//!   the closed-loop tests and the equality test against `nrb run`;
//! - the replay runner (`nrb replay`): recorded inputs into fresh processes, outputs compared.
//!
//! The order of operations in a step is the README's timing convention: the sim publishes the
//! truth and `y_t`, perception predicts with `u_{t−1}` (and `y_{t−1}` for the decorrelation) and
//! updates with `y_t`, the controller may ask the planner for a new reference, then answers with
//! `u_t`, and the sim applies it.

mod controller;
mod perception;
mod planner;
mod sim;

pub use controller::{ControllerTask, REPLAN_COOLDOWN};
pub use perception::{Estimator, PerceptionTask};
pub use planner::{Plan, PlannerTask, length_warning, scenario_at, trajectory_msg, tree_msg};
pub use sim::{SimTask, event_kind};

/// The step index that ends a run (carried by the sim's last measurement and perception's last
/// estimate).
pub const END: u64 = u64::MAX;

/// Why a task could not take its step.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TaskError {
    /// A message arrived out of the lockstep order.
    #[error("{role}: {message}")]
    OutOfOrder { role: &'static str, message: String },
    /// A message whose sizes do not fit the scenario.
    #[error("{role}: {message}")]
    Mismatch { role: &'static str, message: String },
    #[error("sim: {0}")]
    Sim(#[from] nrb_sim::SimError),
    #[error("perception: {0}")]
    Filter(#[from] nrb_perception::FilterError),
    #[error("controller: {0}")]
    Controller(#[from] nrb_controller::NmpcError),
    #[error("planner: {0}")]
    Planner(#[from] nrb_planner::PlanError),
    #[error("{0}")]
    Config(String),
}
