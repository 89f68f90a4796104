//! `Ukf`: the Unscented Kalman Filter of paper §5.1 over the joint state, with Van der Merwe scaled
//! sigma points and the pseudo dynamics `f* = f − H S + H y` for cross-correlated noise.
//!
//! Sizes are const generics (`N` = joint state, `P` = outputs): every matrix lives on the stack or
//! in buffers allocated in [`Ukf::new`], so `predict` and `update` allocate nothing.

use nalgebra::{SMatrix, SVector};
use nrb_core::linalg::wrap_angle;
use nrb_core::scenario::UkfParams;
use nrb_core::{JointModel, Scenario, SensorModel};

use crate::noise::Decorrelated;
use crate::{FilterError, Gaussian, Stage};

/// Sigma-point weights (Van der Merwe). The paper prints `Wi = λ / (2(n + λ))`; the correct weight,
/// used here and by every reference implementation, is `1 / (2(n + λ))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SigmaWeights {
    pub lambda: f64,
    pub mean0: f64,
    pub cov0: f64,
    pub rest: f64,
    /// `sqrt(n + λ)`, the spread of the sigma points.
    pub spread: f64,
}

impl SigmaWeights {
    pub fn new(n: usize, p: UkfParams) -> Result<Self, FilterError> {
        let n = n as f64;
        let lambda = p.alpha * p.alpha * (n + p.kappa) - n;
        if n + lambda <= 0.0 || !lambda.is_finite() {
            return Err(FilterError::SigmaSpread {
                n_plus_lambda: n + lambda,
            });
        }
        let mean0 = lambda / (n + lambda);
        Ok(Self {
            lambda,
            mean0,
            cov0: mean0 + 1.0 - p.alpha * p.alpha + p.beta,
            rest: 0.5 / (n + lambda),
            spread: (n + lambda).sqrt(),
        })
    }

    #[inline]
    fn mean(&self, i: usize) -> f64 {
        if i == 0 { self.mean0 } else { self.rest }
    }

    #[inline]
    fn cov(&self, i: usize) -> f64 {
        if i == 0 { self.cov0 } else { self.rest }
    }
}

/// Symmetrizes in place: round-off makes `P − K S Kᵀ` slightly asymmetric, and the asymmetry grows.
#[inline]
pub(crate) fn symmetrize<const N: usize>(m: &mut SMatrix<f64, N, N>) {
    for i in 0..N {
        for j in (i + 1)..N {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}

#[inline]
pub(crate) fn all_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.iter().all(|v| v.is_finite())
}

/// The UKF. Holds the current estimate; `predict` then `update` advance it by one step.
#[derive(Debug, Clone)]
pub struct Ukf<const N: usize, const P: usize> {
    model: JointModel,
    sensor: SensorModel,
    noise: Decorrelated<N, P>,
    weights: SigmaWeights,
    estimate: Gaussian<N>,
    /// Sigma points (2N + 1): drawn from the estimate, then propagated in place by `predict`.
    sigmas: Vec<SVector<f64, N>>,
    /// `Θ_i = S(ξ_i)`.
    outputs: Vec<SVector<f64, P>>,
    /// The last measurement mean and innovation covariance, for NIS.
    innovation: Option<(SVector<f64, P>, SMatrix<f64, P, P>)>,
}

impl<const N: usize, const P: usize> Ukf<N, P> {
    pub fn new(
        model: JointModel,
        sensor: SensorModel,
        noise: Decorrelated<N, P>,
        params: UkfParams,
        initial: Gaussian<N>,
    ) -> Result<Self, FilterError> {
        if model.state_dim() != N || sensor.output_dim(N, model.robot_dim()) != P {
            return Err(FilterError::Dimension {
                expected: (N, P),
                got: (
                    model.state_dim(),
                    sensor.output_dim(model.state_dim(), model.robot_dim()),
                ),
            });
        }
        Ok(Self {
            model,
            sensor,
            noise,
            weights: SigmaWeights::new(N, params)?,
            estimate: initial,
            sigmas: vec![SVector::zeros(); 2 * N + 1],
            outputs: vec![SVector::zeros(); 2 * N + 1],
            innovation: None,
        })
    }

    /// The filter of a scenario, started at its start distribution.
    pub fn from_scenario(s: &Scenario) -> Result<Self, FilterError> {
        Self::new(
            s.model.clone(),
            s.sensor,
            Decorrelated::from_scenario(s)?,
            s.ukf,
            Gaussian::from_dynamic(&s.start.mean, &s.start.covariance)?,
        )
    }

    pub fn estimate(&self) -> &Gaussian<N> {
        &self.estimate
    }

    pub fn set_estimate(&mut self, g: Gaussian<N>) {
        self.estimate = g;
        self.innovation = None;
    }

    pub fn weights(&self) -> SigmaWeights {
        self.weights
    }

    /// Predicted measurement mean and innovation covariance of the last update.
    pub fn innovation(&self) -> Option<&(SVector<f64, P>, SMatrix<f64, P, P>)> {
        self.innovation.as_ref()
    }

    fn measure(&self, z: &SVector<f64, N>) -> SVector<f64, P> {
        let mut y = SVector::<f64, P>::zeros();
        self.sensor
            .measure(z.as_slice(), self.model.robot_dim(), y.as_mut_slice());
        y
    }

    /// `y − ŷ` with angular outputs wrapped.
    fn residual(&self, y: &SVector<f64, P>, y_hat: &SVector<f64, P>) -> SVector<f64, P> {
        let mut r = y - y_hat;
        for &i in self.sensor.angular_outputs() {
            r[i] = wrap_angle(r[i]);
        }
        r
    }

    /// Time update with input `u` (the input applied at the previous step). `previous_measurement`
    /// is `y_{t−1}`, the known input `H y` of the pseudo dynamics; it is ignored when `M = 0`.
    pub fn predict(
        &mut self,
        u: &[f64],
        previous_measurement: Option<&SVector<f64, P>>,
    ) -> Result<(), FilterError> {
        let w = self.weights;
        self.draw_sigmas(Stage::Posterior)?;
        let decorrelate = self
            .noise
            .is_correlated()
            .then_some(previous_measurement)
            .flatten();
        let mut next = SVector::<f64, N>::zeros();
        for i in 0..(2 * N + 1) {
            let chi = self.sigmas[i];
            self.model.step(chi.as_slice(), u, next.as_mut_slice());
            if let Some(y) = decorrelate {
                // f* = f − H S(χ) + H y = f + H (y − S(χ)), with the angular residual wrapped.
                let r = self.residual(y, &self.measure(&chi));
                next += self.noise.gain * r;
            }
            self.sigmas[i] = next;
        }
        let mut mean = SVector::<f64, N>::zeros();
        for (i, s) in self.sigmas.iter().enumerate() {
            mean += s * w.mean(i);
        }
        let mut cov = self.noise.process;
        for (i, s) in self.sigmas.iter().enumerate() {
            let d = s - mean;
            cov += (d * d.transpose()) * w.cov(i);
        }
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

    /// Sigma points `χ_i` of the current estimate into `self.sigmas`.
    fn draw_sigmas(&mut self, stage: Stage) -> Result<(), FilterError> {
        let spread2 = self.weights.spread * self.weights.spread;
        let chol = (self.estimate.covariance * spread2)
            .cholesky()
            .ok_or(FilterError::NotPositiveDefinite { stage })?;
        let l = chol.l();
        let x = self.estimate.mean;
        self.sigmas[0] = x;
        for j in 0..N {
            self.sigmas[1 + j] = x + l.column(j);
            self.sigmas[1 + N + j] = x - l.column(j);
        }
        Ok(())
    }

    /// Measurement update with `y_t` (paper eq. ukf).
    ///
    /// The sigma points are drawn afresh from the predicted distribution, as filterpy does, rather
    /// than reusing the propagated `ξ_i` as the paper prints: the `ξ_i` do not carry the process
    /// noise `Σw*`, so reusing them leaves `H Σw* Hᵀ` out of the innovation covariance and makes
    /// the filter overconfident (and unequal to the Kalman filter on linear models).
    pub fn update(&mut self, y: &SVector<f64, P>) -> Result<(), FilterError> {
        let w = self.weights;
        self.draw_sigmas(Stage::Prior)?;
        for i in 0..(2 * N + 1) {
            self.outputs[i] = self.measure(&self.sigmas[i]);
        }
        // Angular means are taken relative to the central sigma point so that a spread across
        // ±π averages correctly; without wrapping this equals the plain weighted sum.
        let reference = self.outputs[0];
        let mut y_mean = SVector::<f64, P>::zeros();
        for (i, o) in self.outputs.iter().enumerate() {
            y_mean += self.residual(o, &reference) * w.mean(i);
        }
        y_mean += reference;
        for &i in self.sensor.angular_outputs() {
            y_mean[i] = wrap_angle(y_mean[i]);
        }
        let mut s = self.noise.measurement;
        let mut pxy = SMatrix::<f64, N, P>::zeros();
        let x = self.estimate.mean;
        for i in 0..(2 * N + 1) {
            let dy = self.residual(&self.outputs[i], &y_mean);
            let dx = self.sigmas[i] - x;
            s += (dy * dy.transpose()) * w.cov(i);
            pxy += (dx * dy.transpose()) * w.cov(i);
        }
        symmetrize(&mut s);
        let s_inv = s
            .cholesky()
            .ok_or(FilterError::NotPositiveDefinite {
                stage: Stage::Innovation,
            })?
            .inverse();
        let k = pxy * s_inv;
        let mean = x + k * self.residual(y, &y_mean);
        let mut cov = self.estimate.covariance - k * s * k.transpose();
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
        self.innovation = Some((y_mean, s));
        Ok(())
    }
}
