//! `nrb-controller`: nonlinear MPC for steering (the planner's steering law) and tracking (the
//! controller process) — [`Nmpc`], a multiple-shooting SQP over a Riccati interior-point QP
//! ([`qp::RiccatiQp`]).
#![forbid(unsafe_code)]

mod nmpc;
pub mod qp;

pub use nmpc::{Nmpc, NmpcConfig, NmpcError, SolveReport, SolveStatus, Terminal};
