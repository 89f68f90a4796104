//! `Decorrelated`: the pseudo-noise statistics of the paper's decorrelation (§ "Noise
//! Decorrelation"): pseudo gain `H = M Σv⁻¹` and `Σw* = Σw − M Σv⁻¹ Mᵀ`, in fixed-size form.

use nalgebra::{DMatrix, SMatrix};
use nrb_core::Scenario;

use crate::FilterError;

/// Effective per-step process noise after decorrelation, and the measurement noise.
#[derive(Debug, Clone, PartialEq)]
pub struct Decorrelated<const N: usize, const P: usize> {
    /// `H = M Σv⁻¹` (`N × P`); zero when `M = 0`, which makes the filters the plain ones.
    pub gain: SMatrix<f64, N, P>,
    /// `Σw* = Σw − M Σv⁻¹ Mᵀ`, symmetrized.
    pub process: SMatrix<f64, N, N>,
    /// `Σv`.
    pub measurement: SMatrix<f64, P, P>,
}

fn fixed<const R: usize, const C: usize>(
    m: &DMatrix<f64>,
) -> Result<SMatrix<f64, R, C>, FilterError> {
    if m.nrows() != R || m.ncols() != C {
        return Err(FilterError::Dimension {
            expected: (R, C),
            got: (m.nrows(), m.ncols()),
        });
    }
    Ok(SMatrix::from_column_slice(m.as_slice()))
}

impl<const N: usize, const P: usize> Decorrelated<N, P> {
    /// From per-step `Σw`, `Σv` and `M` (already including the process gain).
    pub fn new(
        process: SMatrix<f64, N, N>,
        measurement: SMatrix<f64, P, P>,
        cross: SMatrix<f64, N, P>,
    ) -> Result<Self, FilterError> {
        let sv_inv = measurement
            .cholesky()
            .ok_or(FilterError::NotPositiveDefinite {
                stage: crate::Stage::MeasurementNoise,
            })?
            .inverse();
        let gain = cross * sv_inv;
        let q = process - gain * cross.transpose();
        Ok(Self {
            gain,
            process: (q + q.transpose()) * 0.5,
            measurement,
        })
    }

    /// The scenario's effective noise (process gain applied).
    pub fn from_scenario(s: &Scenario) -> Result<Self, FilterError> {
        Self::new(
            fixed(&s.noise.effective_process)?,
            fixed(&s.noise.measurement)?,
            fixed(&s.noise.effective_cross)?,
        )
    }

    pub fn is_correlated(&self) -> bool {
        self.gain.iter().any(|v| *v != 0.0)
    }
}
