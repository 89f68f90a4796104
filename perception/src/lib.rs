//! `nrb-perception`: the estimator of the stack — the Unscented Kalman Filter over the joint
//! robot+obstacle state with the paper's noise decorrelation, an EKF to compare, and covariance
//! propagation along a nominal trajectory. Not implemented yet (issue 3); the crate exists so that
//! the workspace layout of ARCHITECTURE.md is in place.
#![forbid(unsafe_code)]
