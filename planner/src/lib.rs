//! `nrb-planner`: NRB-RRT*, the kinodynamic RRT* over state distributions with the
//! distributionally robust collision check. Not implemented yet (issue 5); the crate exists so that
//! the workspace layout of ARCHITECTURE.md is in place.
#![forbid(unsafe_code)]
