//! `nrb-core`: the shared mathematics of the NRB-RRT* stack — motion models ([`JointModel`]),
//! sensors ([`SensorModel`]), seeded noise ([`Rng`], [`NoiseSampler`], [`JointNoise`]), convex
//! geometry ([`ConvexPolygon`], [`Rect`]), elementary functions with the same bits on every host
//! ([`math`]), risk ([`RiskAllocation`], the DR and Gaussian factors)
//! and the validated [`Scenario`].
//!
//! A [`Scenario`] is parsed from TOML text and, once validated, is enough to build every other
//! component: the joint model and sensor for the filters, the weights and bounds for the NMPC, the
//! obstacles and risk allocation for the planner's collision check, and the noise for the sim.
//!
//! This crate does no I/O and reads no clock or environment: time, seeds and text come in as
//! arguments, so every result is a function of its inputs.
#![forbid(unsafe_code)]

pub mod geometry;
pub mod linalg;
pub mod math;
pub mod model;
pub mod noise;
pub mod risk;
pub mod rng;
pub mod scenario;
pub mod sensor;

pub use geometry::{ConvexPolygon, Point, PolygonError, Rect};
pub use model::{ContractedHessian, JointModel, Linearization, PreparedInput, RobotModel};
pub use noise::{Distribution, Family, JointNoise, NoiseSampler};
pub use risk::{Allocation, CheckKind, RiskAllocation};
pub use rng::Rng;
pub use scenario::{ErrorKind, Scenario, ScenarioError};
pub use sensor::{SensorError, SensorModel};
