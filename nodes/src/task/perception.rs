//! `PerceptionTask`: what perception does with a measurement. For `y_t` it predicts with
//! `u_{t−1}` (and `y_{t−1}` for the paper's noise decorrelation), updates with `y_t`, and gives
//! the estimate at t; or, without a filter, passes the measurement on as the estimate.

use nrb_bus::EstimateSource;
use nrb_bus::msg::{ControlInput, MAX_OUTPUTS, MAX_STATE, Measurement, StateEstimate};
use nrb_core::{Scenario, SensorModel};
use nrb_perception::AnyUkf;

use super::{END, TaskError};

/// What the controller sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Estimator {
    /// The UKF's estimate over the joint state.
    Ukf,
    /// The raw measurement (full-state sensors only), with the measurement noise as covariance.
    None,
}

#[derive(Debug)]
pub struct PerceptionTask {
    ukf: AnyUkf,
    estimator: Estimator,
    /// `y_{t−1}`, once a measurement has been taken.
    y_prev: [f64; MAX_OUTPUTS],
    has_prev: bool,
    /// Row-major `Σv`, for [`Estimator::None`].
    measurement_covariance: Vec<f64>,
}

impl PerceptionTask {
    pub fn new(s: &Scenario, estimator: Estimator) -> Result<Self, TaskError> {
        if estimator == Estimator::None && !matches!(s.sensor, SensorModel::FullState) {
            return Err(TaskError::Config(
                "estimator none needs a full-state sensor; this scenario measures range and bearing"
                    .into(),
            ));
        }
        let p = s.output_dim;
        let v = &s.noise.measurement;
        Ok(Self {
            ukf: AnyUkf::from_scenario(s)?,
            estimator,
            y_prev: [0.0; MAX_OUTPUTS],
            has_prev: false,
            measurement_covariance: (0..p * p).map(|k| v[(k / p, k % p)]).collect(),
        })
    }

    /// Whether the step for `m` needs the controller's input of the step before (every
    /// measurement after the first, except the end marker).
    pub fn needs_input(&self, m: &Measurement) -> bool {
        m.t != END && self.has_prev
    }

    /// The estimate at `m.t`; `u` is `u_{t−1}` when [`Self::needs_input`] says so. The end marker
    /// gives the end marker.
    pub fn step(
        &mut self,
        m: &Measurement,
        u: Option<&ControlInput>,
    ) -> Result<StateEstimate, TaskError> {
        let mut e = StateEstimate {
            t: m.t,
            len: 0,
            status: EstimateSource::Ukf.code(),
            mean: [0.0; MAX_STATE],
            covariance: [0.0; MAX_STATE * MAX_STATE],
        };
        if m.t == END {
            return Ok(e);
        }
        let p = m.len as usize;
        if p != self.ukf.output_dim() {
            return Err(TaskError::Mismatch {
                role: "perception",
                message: format!(
                    "a measurement with {p} outputs for a {}-output sensor",
                    self.ukf.output_dim()
                ),
            });
        }
        let y = &m.y[..p];
        if self.has_prev {
            let u = u.ok_or_else(|| TaskError::OutOfOrder {
                role: "perception",
                message: format!("no input before the measurement of step {}", m.t),
            })?;
            if u.t + 1 != m.t {
                return Err(TaskError::OutOfOrder {
                    role: "perception",
                    message: format!("input of step {} for the measurement of step {}", u.t, m.t),
                });
            }
            if self.estimator == Estimator::Ukf {
                self.ukf.predict(&u.u, Some(&self.y_prev[..p]))?;
            }
        }
        self.y_prev[..p].copy_from_slice(y);
        self.has_prev = true;
        if self.estimator == Estimator::None {
            e.status = EstimateSource::Measurement.code();
            e.len = p as u32;
            e.mean[..p].copy_from_slice(y);
            e.covariance[..p * p].copy_from_slice(&self.measurement_covariance);
            return Ok(e);
        }
        self.ukf.update(y)?;
        let n = self.ukf.state_dim();
        e.len = n as u32;
        e.mean[..n].copy_from_slice(self.ukf.mean());
        // Column-major in the filter, symmetric: row-major on the wire is the same numbers.
        e.covariance[..n * n].copy_from_slice(self.ukf.covariance());
        Ok(e)
    }

    /// The estimate that ends the run.
    pub fn end() -> StateEstimate {
        StateEstimate {
            t: END,
            len: 0,
            status: EstimateSource::Ukf.code(),
            mean: [0.0; MAX_STATE],
            covariance: [0.0; MAX_STATE * MAX_STATE],
        }
    }
}
