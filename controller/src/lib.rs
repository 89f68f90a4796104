//! `nrb-controller`: nonlinear MPC for steering (the planner's steering law) and tracking (the
//! controller process) — [`Nmpc`], multiple-shooting NMPC solved by a line-search SQP (ℓ1 merit,
//! non-monotone, with a second-order correction) on the exact Hessian of the Lagrangian, pivots
//! that are not positive definite shifted and the stage blocks convexified only when that QP
//! cannot be solved; its QPs go to [`qp::RiccatiQp`], a primal-dual active-set phase on the input
//! boxes and then, if needed, a Mehrotra interior point, both on Riccati recursions; or, for
//! a one-off steering solve, by a primal-dual interior point that follows IPOPT's algorithm
//! (`Nmpc::solve_interior_point`), whose Newton systems go to the same Riccati recursion; and
//! [`Tracker`], the receding-horizon tracking law with its safe stop.
//!
//! Nothing here reads a clock, a file or the environment: the initial state, the reference, the
//! step index and an optional deadline closure are arguments, and every outcome (converged,
//! iteration cap, time cap, infeasible, non-finite) is a status in the returned report.
#![forbid(unsafe_code)]

mod boxes;
mod convexify;
mod nmpc;
mod pursuit;
pub mod qp;
mod tracking;

pub use nmpc::{Nmpc, NmpcConfig, NmpcError, SolveReport, SolveStatus, Terminal};
pub use tracking::{Command, StopReason, Tracker, safe_stop};
