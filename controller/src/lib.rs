//! `nrb-controller`: nonlinear MPC for steering (the planner's steering law) and tracking (the
//! controller process). Not implemented yet (issue 4); the crate exists so that the workspace
//! layout of ARCHITECTURE.md is in place.
#![forbid(unsafe_code)]
