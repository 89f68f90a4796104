//! `nrb-perception`: the estimators of the stack over the joint robot + obstacle state —
//! [`Ukf`] (paper §5.1, Van der Merwe sigma points, noise decorrelation `H = M Σv⁻¹`), [`Ekf`] (the
//! same decorrelation with its `−H ∂S/∂Z` Jacobian term, for the paper's comparison), and
//! [`Propagator`], which runs the UKF (or the EKF) with expected measurements along a nominal input
//! sequence to give the planner a sequence of (mean, covariance).
//!
//! Sizes are const generics (`N` joint state, `P` outputs); a filter step allocates nothing.
//! Errors are data ([`FilterError`]): a covariance that stops being positive definite (which the
//! paper's `α = 1, κ = 3 − n` can cause, since `W0` is then negative) is reported, never a panic.
#![forbid(unsafe_code)]

mod any;
mod ekf;
mod noise;
mod propagate;
mod ukf;

pub use any::{AnyEkf, AnyUkf, MAX_TRACKED_OBSTACLES};
pub use ekf::Ekf;
pub use noise::Decorrelated;
pub use propagate::{PropagationFilter, Propagator};
pub use ukf::{SigmaWeights, Ukf};

use nalgebra::{DMatrix, DVector, SMatrix, SVector};

/// Which covariance failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// The predicted covariance (input of the update).
    Prior,
    /// The innovation covariance `S`.
    Innovation,
    /// The updated covariance (input of the next prediction).
    Posterior,
    /// `Σv` itself.
    MeasurementNoise,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FilterError {
    #[error("the {stage:?} covariance is not positive definite")]
    NotPositiveDefinite { stage: Stage },
    #[error("the {stage:?} estimate is not finite")]
    NonFinite { stage: Stage },
    #[error("n + λ = {n_plus_lambda} must be positive for the sigma points to exist")]
    SigmaSpread { n_plus_lambda: f64 },
    #[error("expected size {expected:?}, got {got:?}")]
    Dimension {
        expected: (usize, usize),
        got: (usize, usize),
    },
    #[error(transparent)]
    Sensor(#[from] nrb_core::SensorError),
    #[error(
        "no filter is compiled for a joint state of {state} with {outputs} outputs (at most {} tracked obstacles)",
        crate::MAX_TRACKED_OBSTACLES
    )]
    Unsupported { state: usize, outputs: usize },
}

/// Whether a filter of sizes `N`, `P` fits the model and sensor.
pub(crate) fn check_sizes<const N: usize, const P: usize>(
    model: &nrb_core::JointModel,
    sensor: &nrb_core::SensorModel,
) -> Result<(), FilterError> {
    let got = (
        model.state_dim(),
        sensor.output_dim(model.state_dim(), model.robot_dim()),
    );
    if got == (N, P) {
        Ok(())
    } else {
        Err(FilterError::Dimension {
            expected: (N, P),
            got,
        })
    }
}

/// Wraps the sensor's angular components of an output-space vector to (−π, π].
#[inline]
pub(crate) fn wrap_outputs<const P: usize>(
    sensor: &nrb_core::SensorModel,
    v: &mut SVector<f64, P>,
) {
    for &i in sensor.angular_outputs() {
        v[i] = nrb_core::linalg::wrap_angle(v[i]);
    }
}

/// A state distribution by its first two moments.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gaussian<const N: usize> {
    pub mean: SVector<f64, N>,
    pub covariance: SMatrix<f64, N, N>,
}

impl<const N: usize> Gaussian<N> {
    pub fn from_dynamic(mean: &DVector<f64>, cov: &DMatrix<f64>) -> Result<Self, FilterError> {
        if mean.len() != N || cov.nrows() != N || cov.ncols() != N {
            return Err(FilterError::Dimension {
                expected: (N, N),
                got: (cov.nrows(), mean.len()),
            });
        }
        Ok(Self {
            mean: SVector::from_column_slice(mean.as_slice()),
            covariance: SMatrix::from_column_slice(cov.as_slice()),
        })
    }

    /// The robot position block `[xx, xy, yy]` (what the collision check needs).
    pub fn position_covariance(&self) -> [f64; 3] {
        [
            self.covariance[(0, 0)],
            self.covariance[(0, 1)],
            self.covariance[(1, 1)],
        ]
    }
}
