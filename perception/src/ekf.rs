//! `Ekf`: the extended Kalman filter with the paper's decorrelation done right: the pseudo
//! dynamics `f* = f − H S + H y` have Jacobian `∂f/∂Z − H ∂S/∂Z` (the authors' EKF drops the
//! second term). The update uses the Joseph form, which keeps the covariance symmetric PSD.

use nalgebra::{SMatrix, SVector};
use nrb_core::linalg::SmallCholesky;
use nrb_core::{JointModel, Scenario, SensorModel};

use crate::noise::Decorrelated;
use crate::ukf::{all_finite, symmetrize};
use crate::{FilterError, Gaussian, Stage};

#[derive(Debug, Clone)]
pub struct Ekf<const N: usize, const P: usize> {
    model: JointModel,
    sensor: SensorModel,
    noise: Decorrelated<N, P>,
    estimate: Gaussian<N>,
}

impl<const N: usize, const P: usize> Ekf<N, P> {
    pub fn new(
        model: JointModel,
        sensor: SensorModel,
        noise: Decorrelated<N, P>,
        initial: Gaussian<N>,
    ) -> Result<Self, FilterError> {
        crate::check_sizes::<N, P>(&model, &sensor)?;
        Ok(Self {
            model,
            sensor,
            noise,
            estimate: initial,
        })
    }

    pub fn from_scenario(s: &Scenario) -> Result<Self, FilterError> {
        Self::new(
            s.model.clone(),
            s.sensor,
            Decorrelated::from_scenario(s)?,
            Gaussian::from_dynamic(&s.start.mean, &s.start.covariance)?,
        )
    }

    pub fn estimate(&self) -> &Gaussian<N> {
        &self.estimate
    }

    pub fn set_estimate(&mut self, g: Gaussian<N>) {
        self.estimate = g;
    }

    fn measure(&self, z: &SVector<f64, N>) -> SVector<f64, P> {
        let mut y = SVector::<f64, P>::zeros();
        self.sensor
            .measure(z.as_slice(), self.model.robot_dim(), y.as_mut_slice());
        y
    }

    fn residual(&self, y: &SVector<f64, P>, y_hat: &SVector<f64, P>) -> SVector<f64, P> {
        let mut r = y - y_hat;
        crate::wrap_outputs(&self.sensor, &mut r);
        r
    }

    fn sensor_jacobian(&self, z: &SVector<f64, N>) -> Result<SMatrix<f64, P, N>, FilterError> {
        let mut h = SMatrix::<f64, P, N>::zeros();
        self.sensor
            .jacobian(z.as_slice(), self.model.robot_dim(), h.as_mut_slice())?;
        Ok(h)
    }

    /// Time update with the input of the previous step and `y_{t−1}` (used only when `M ≠ 0`).
    pub fn predict(
        &mut self,
        u: &[f64],
        previous_measurement: Option<&SVector<f64, P>>,
    ) -> Result<(), FilterError> {
        let x = self.estimate.mean;
        let mut f = SMatrix::<f64, N, N>::zeros();
        self.model.jacobian_z(x.as_slice(), u, f.as_mut_slice());
        let mut mean = SVector::<f64, N>::zeros();
        self.model.step(x.as_slice(), u, mean.as_mut_slice());
        if let Some(y) = self
            .noise
            .is_correlated()
            .then_some(previous_measurement)
            .flatten()
        {
            mean += self.noise.gain * self.residual(y, &self.measure(&x));
            f -= self.noise.gain * self.sensor_jacobian(&x)?;
        }
        let mut cov = f * self.estimate.covariance * f.transpose() + self.noise.process;
        symmetrize(&mut cov);
        if !all_finite(&mean) || !all_finite(&cov) {
            return Err(FilterError::NonFinite {
                stage: Stage::Prior,
            });
        }
        self.estimate = Gaussian {
            mean,
            covariance: cov,
        };
        Ok(())
    }

    pub fn update(&mut self, y: &SVector<f64, P>) -> Result<(), FilterError> {
        let x = self.estimate.mean;
        let p = self.estimate.covariance;
        let h = self.sensor_jacobian(&x)?;
        let mut s = h * p * h.transpose() + self.noise.measurement;
        symmetrize(&mut s);
        let chol = SmallCholesky::new(&s).ok_or(FilterError::NotPositiveDefinite {
            stage: Stage::Innovation,
        })?;
        // K = P Hᵀ S⁻¹ = (S⁻¹ H P)ᵀ, by a solve rather than an inverse (S and P are symmetric).
        let k = chol.solve_matrix(&(h * p)).transpose();
        let mean = x + k * self.residual(y, &self.measure(&x));
        let a = SMatrix::<f64, N, N>::identity() - k * h;
        let mut cov = a * p * a.transpose() + k * self.noise.measurement * k.transpose();
        symmetrize(&mut cov);
        if !all_finite(&mean) || !all_finite(&cov) {
            return Err(FilterError::NonFinite {
                stage: Stage::Posterior,
            });
        }
        self.estimate = Gaussian {
            mean,
            covariance: cov,
        };
        Ok(())
    }
}
