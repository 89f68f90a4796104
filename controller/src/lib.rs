//! `nrb-controller`: nonlinear MPC for steering (the planner's steering law) and tracking (the
//! controller process) — [`Nmpc`], a multiple-shooting SQP over a Riccati interior-point QP
//! ([`qp::RiccatiQp`]), and [`Tracker`], the receding-horizon tracking law with its safe stop.
//!
//! Nothing here reads a clock, a file or the environment: the initial state, the reference, the
//! step index and an optional deadline closure are arguments, and every outcome (converged,
//! iteration cap, time cap, infeasible, non-finite) is a status in the returned report.
#![forbid(unsafe_code)]

mod boxes;
mod convexify;
mod nmpc;
pub mod qp;
mod tracking;

pub use nmpc::{Nmpc, NmpcConfig, NmpcError, SolveReport, SolveStatus, Terminal};
pub use tracking::{Command, StopReason, Tracker, safe_stop};
