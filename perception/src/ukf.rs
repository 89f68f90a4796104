//! `Ukf`: the Unscented Kalman Filter of paper §5.1 over the joint state, with Van der Merwe scaled
//! sigma points and the pseudo dynamics `f* = f − H S + H y` for cross-correlated noise.
//!
//! Sizes are const generics (`N` = joint state, `P` = outputs). The 2N + 1 sigma points are kept
//! as the centre plus two `N × N` matrices (the `+` and `−` columns), so every quantity is a
//! fixed-size matrix, `predict` and `update` allocate nothing, and the weighted outer-product sums
//! become small matrix products.

use nalgebra::{SMatrix, SVector};
use nrb_core::linalg::{SmallCholesky, wrap_angle};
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

/// The 2N + 1 points: `centre`, and column j of `plus` / `minus`, in filterpy's order
/// (centre, plus 1…N, minus 1…N).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Points<const R: usize, const N: usize> {
    centre: SVector<f64, R>,
    plus: SMatrix<f64, R, N>,
    minus: SMatrix<f64, R, N>,
}

impl<const R: usize, const N: usize> Points<R, N> {
    fn zeros() -> Self {
        Self {
            centre: SVector::zeros(),
            plus: SMatrix::zeros(),
            minus: SMatrix::zeros(),
        }
    }

    /// `W0 c + W Σ_j (p_j + m_j)`.
    fn weighted_mean(&self, w0: f64, w: f64) -> SVector<f64, R> {
        let mut sum = SVector::<f64, R>::zeros();
        for j in 0..N {
            sum += self.plus.column(j) + self.minus.column(j);
        }
        self.centre * w0 + sum * w
    }
}

/// The UKF. Holds the current estimate; `predict` then `update` advance it by one step.
#[derive(Debug, Clone)]
pub struct Ukf<const N: usize, const P: usize> {
    model: JointModel,
    sensor: SensorModel,
    noise: Decorrelated<N, P>,
    weights: SigmaWeights,
    /// `M ≠ 0`: the pseudo dynamics need the previous measurement.
    correlated: bool,
    estimate: Gaussian<N>,
    /// Sigma points: drawn from the estimate, propagated in place by `predict`.
    sigmas: Points<N, N>,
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
        crate::check_sizes::<N, P>(&model, &sensor)?;
        Ok(Self {
            model,
            sensor,
            correlated: noise.is_correlated(),
            noise,
            weights: SigmaWeights::new(N, params)?,
            estimate: initial,
            sigmas: Points::zeros(),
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

    #[inline]
    fn measure_into(&self, z: &[f64], out: &mut [f64]) {
        self.sensor.measure(z, self.model.robot_dim(), out);
    }

    #[inline]
    fn wrap_outputs<const C: usize>(&self, m: &mut SMatrix<f64, P, C>) {
        for &i in self.sensor.angular_outputs() {
            for j in 0..C {
                m[(i, j)] = wrap_angle(m[(i, j)]);
            }
        }
    }

    /// Sigma points `χ_i` of the current estimate.
    fn draw_sigmas(&mut self, stage: Stage) -> Result<(), FilterError> {
        let spread2 = self.weights.spread * self.weights.spread;
        let chol = SmallCholesky::new(&(self.estimate.covariance * spread2))
            .ok_or(FilterError::NotPositiveDefinite { stage })?;
        let l = chol.l();
        let x = self.estimate.mean;
        self.sigmas.centre = x;
        for j in 0..N {
            self.sigmas.plus.set_column(j, &(x + l.column(j)));
            self.sigmas.minus.set_column(j, &(x - l.column(j)));
        }
        Ok(())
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
        let decorrelate = self.correlated.then_some(previous_measurement).flatten();
        let mut next = SVector::<f64, N>::zeros();
        let mut y_chi = SVector::<f64, P>::zeros();
        let prepared = self.model.robot.prepare(u);
        let mut propagate = |this: &Self, chi: &SVector<f64, N>| -> SVector<f64, N> {
            this.model
                .step_prepared(chi.as_slice(), &prepared, next.as_mut_slice());
            if let Some(y) = decorrelate {
                // f* = f − H S(χ) + H y = f + H (y − S(χ)), with the angular residual wrapped.
                this.measure_into(chi.as_slice(), y_chi.as_mut_slice());
                let mut r = y - y_chi;
                for &i in this.sensor.angular_outputs() {
                    r[i] = wrap_angle(r[i]);
                }
                next += this.noise.gain * r;
            }
            next
        };
        let centre = propagate(self, &self.sigmas.centre);
        let mut plus = SMatrix::<f64, N, N>::zeros();
        let mut minus = SMatrix::<f64, N, N>::zeros();
        for j in 0..N {
            let p = self.sigmas.plus.column(j).into_owned();
            let m = self.sigmas.minus.column(j).into_owned();
            plus.set_column(j, &propagate(self, &p));
            minus.set_column(j, &propagate(self, &m));
        }
        self.sigmas = Points {
            centre,
            plus,
            minus,
        };
        let mean = self.sigmas.weighted_mean(w.mean0, w.rest);
        let d0 = centre - mean;
        for j in 0..N {
            plus.set_column(j, &(plus.column(j) - mean));
            minus.set_column(j, &(minus.column(j) - mean));
        }
        let mut cov = self.noise.process + d0 * d0.transpose() * w.cov0;
        cov.gemm(w.rest, &plus, &plus.transpose(), 1.0);
        cov.gemm(w.rest, &minus, &minus.transpose(), 1.0);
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

    /// Measurement update with `y_t` (paper eq. ukf).
    ///
    /// The sigma points are drawn afresh from the predicted distribution, as filterpy does, rather
    /// than reusing the propagated `ξ_i` as the paper prints: the `ξ_i` do not carry the process
    /// noise `Σw*`, so reusing them leaves `H Σw* Hᵀ` out of the innovation covariance and makes
    /// the filter overconfident (and unequal to the Kalman filter on linear models).
    pub fn update(&mut self, y: &SVector<f64, P>) -> Result<(), FilterError> {
        if self.sensor == SensorModel::FullState {
            self.update_full_state(y)
        } else {
            self.update_unscented(y)
        }
    }

    /// [`Ukf::update`] through sigma points (any sensor).
    fn update_unscented(&mut self, y: &SVector<f64, P>) -> Result<(), FilterError> {
        let w = self.weights;
        self.draw_sigmas(Stage::Prior)?;
        let mut out = Points::<P, N>::zeros();
        self.measure_into(self.sigmas.centre.as_slice(), out.centre.as_mut_slice());
        for j in 0..N {
            let p = self.sigmas.plus.column(j).into_owned();
            let m = self.sigmas.minus.column(j).into_owned();
            self.measure_into(p.as_slice(), out.plus.column_mut(j).as_mut_slice());
            self.measure_into(m.as_slice(), out.minus.column_mut(j).as_mut_slice());
        }
        // Angular means are taken relative to the central sigma point so that a spread across
        // ±π averages correctly; without wrapping this equals the plain weighted sum.
        let reference = out.centre;
        let mut rel = out;
        rel.centre = SVector::zeros();
        for j in 0..N {
            rel.plus.set_column(j, &(out.plus.column(j) - reference));
            rel.minus.set_column(j, &(out.minus.column(j) - reference));
        }
        self.wrap_outputs(&mut rel.plus);
        self.wrap_outputs(&mut rel.minus);
        let mut y_mean = reference + rel.weighted_mean(w.mean0, w.rest);
        crate::wrap_outputs(&self.sensor, &mut y_mean);
        // Residuals Θ_i − ȳ (wrapped) and the matching state deviations ±L_j.
        let mut dy0 = out.centre - y_mean;
        crate::wrap_outputs(&self.sensor, &mut dy0);
        let mut dplus = out.plus;
        let mut dminus = out.minus;
        for j in 0..N {
            dplus.set_column(j, &(out.plus.column(j) - y_mean));
            dminus.set_column(j, &(out.minus.column(j) - y_mean));
        }
        self.wrap_outputs(&mut dplus);
        self.wrap_outputs(&mut dminus);
        let x = self.estimate.mean;
        let mut s = self.noise.measurement + dy0 * dy0.transpose() * w.cov0;
        s.gemm(w.rest, &dplus, &dplus.transpose(), 1.0);
        s.gemm(w.rest, &dminus, &dminus.transpose(), 1.0);
        symmetrize(&mut s);
        // The centre's state deviation is zero; the others are ±L_j, so
        // Pxy = W Σ_j L_j (dy⁺_j − dy⁻_j)ᵀ.
        let mut lx = self.sigmas.plus;
        for j in 0..N {
            lx.set_column(j, &(self.sigmas.plus.column(j) - x));
        }
        let pxy: SMatrix<f64, N, P> = lx * (dplus - dminus).transpose() * w.rest;
        self.correct(y, y_mean, s, &pxy)
    }

    /// [`Ukf::update`] for `y = Z + v`. The unscented transform of the identity is exact —
    /// ȳ = x̄, Pyy = P and Pxy = P (the weights sum to one, and `2 W (n + λ) = 1`) — so this is
    /// the Kalman update, without drawing or measuring sigma points (the planner's covariance
    /// propagation runs it at every step of every steered edge).
    fn update_full_state(&mut self, y: &SVector<f64, P>) -> Result<(), FilterError> {
        let x = self.estimate.mean;
        let p = self.estimate.covariance;
        let y_mean = SVector::<f64, P>::from_fn(|i, _| x[i]);
        let pxy = SMatrix::<f64, N, P>::from_fn(|i, j| p[(i, j)]);
        let mut s = self.noise.measurement + SMatrix::<f64, P, P>::from_fn(|i, j| p[(i, j)]);
        symmetrize(&mut s);
        self.correct(y, y_mean, s, &pxy)
    }

    /// The correction from the predicted measurement `y_mean`, its covariance `s` and the
    /// cross-covariance `pxy`.
    fn correct(
        &mut self,
        y: &SVector<f64, P>,
        y_mean: SVector<f64, P>,
        s: SMatrix<f64, P, P>,
        pxy: &SMatrix<f64, N, P>,
    ) -> Result<(), FilterError> {
        let x = self.estimate.mean;
        let chol = SmallCholesky::new(&s).ok_or(FilterError::NotPositiveDefinite {
            stage: Stage::Innovation,
        })?;
        // K = Pxy S⁻¹ by a solve rather than an inverse; K S Kᵀ = Pxy Kᵀ saves a product.
        let k = chol.solve_matrix(&pxy.transpose()).transpose();
        let mut innovation = y - y_mean;
        crate::wrap_outputs(&self.sensor, &mut innovation);
        let mean = x + k * innovation;
        let mut cov = self.estimate.covariance - pxy * k.transpose();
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The full-state shortcut is the unscented update in exact arithmetic; in floating point the
    /// two agree to rounding, on a correlated covariance far from the sensor noise's scale.
    #[test]
    fn full_state_update_is_the_unscented_update() {
        let text = include_str!("../../scenarios/unicycle.toml");
        let s = Scenario::from_toml_str(text, "unicycle").unwrap();
        let mut ukf = Ukf::<5, 5>::from_scenario(&s).unwrap();
        let b = SMatrix::<f64, 5, 5>::from_fn(|i, j| ((i * 7 + j * 3) % 5) as f64 * 0.1 - 0.2);
        let covariance = b * b.transpose() + SMatrix::<f64, 5, 5>::identity() * 0.05;
        let mean = SVector::<f64, 5>::from_column_slice(&[1.0, -2.0, 0.7, 1.5, 2.0]);
        ukf.set_estimate(Gaussian { mean, covariance });
        let y = SVector::<f64, 5>::from_column_slice(&[1.2, -1.9, 0.6, 1.5, 2.1]);
        let (mut kalman, mut unscented) = (ukf.clone(), ukf);
        kalman.update_full_state(&y).unwrap();
        unscented.update_unscented(&y).unwrap();
        let (a, b) = (kalman.estimate(), unscented.estimate());
        assert!((a.mean - b.mean).amax() < 1e-12, "{} vs {}", a.mean, b.mean);
        assert!(
            (a.covariance - b.covariance).amax() < 1e-12 * covariance.amax(),
            "{} vs {}",
            a.covariance,
            b.covariance
        );
        let (ya, sa) = kalman.innovation().unwrap();
        let (yb, sb) = unscented.innovation().unwrap();
        assert!((ya - yb).amax() < 1e-12 && (sa - sb).amax() < 1e-12);
    }
}
