//! `nrb-controller`: nonlinear MPC for steering (the planner's steering law) and tracking (the
//! controller process).
#![forbid(unsafe_code)]

pub mod qp;
