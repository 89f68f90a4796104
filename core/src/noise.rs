//! Noise sampling: `NoiseSampler` draws zero-mean vectors with a given covariance from a Gaussian or
//! a multivariate Laplace distribution; `JointNoise` draws the cross-correlated pair `(w, v)`.
//!
//! Multivariate Laplace with covariance Σ is `sqrt(E) · L n` with `E ~ Exp(1)`, `n ~ N(0, I)` and
//! `L Lᵀ = Σ` (docs/design.md §2): `E[E] = 1`, so the covariance is exactly Σ, with heavier tails.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::linalg::psd_factor;
use crate::rng::Rng;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Distribution {
    Gaussian,
    Laplace,
}

impl Distribution {
    pub const fn name(self) -> &'static str {
        match self {
            Distribution::Gaussian => "gaussian",
            Distribution::Laplace => "laplace",
        }
    }
}

/// Draws `x = s · L n` with `s = 1` (Gaussian) or `s = sqrt(E)` (Laplace). The factor is computed
/// once; a draw allocates nothing.
#[derive(Debug, Clone)]
pub struct NoiseSampler {
    distribution: Distribution,
    factor: DMatrix<f64>,
    normal: DVector<f64>,
}

impl NoiseSampler {
    /// `covariance` must be symmetric positive semi-definite (validated scenarios guarantee it).
    pub fn new(distribution: Distribution, covariance: &DMatrix<f64>) -> Self {
        let n = covariance.nrows();
        Self {
            distribution,
            factor: psd_factor(covariance),
            normal: DVector::zeros(n),
        }
    }

    pub fn dim(&self) -> usize {
        self.normal.len()
    }

    /// Writes one draw into `out` (length `dim`).
    pub fn sample_into(&mut self, rng: &mut Rng, out: &mut [f64]) {
        for v in self.normal.iter_mut() {
            *v = rng.standard_normal();
        }
        let scale = match self.distribution {
            Distribution::Gaussian => 1.0,
            Distribution::Laplace => rng.exponential().sqrt(),
        };
        let n = self.dim();
        for (i, o) in out.iter_mut().enumerate().take(n) {
            let mut acc = 0.0;
            for j in 0..n {
                acc += self.factor[(i, j)] * self.normal[j];
            }
            *o = scale * acc;
        }
    }

    pub fn sample(&mut self, rng: &mut Rng) -> DVector<f64> {
        let mut out = DVector::zeros(self.dim());
        self.sample_into(rng, out.as_mut_slice());
        out
    }
}

/// The pair `(w, v)` with `Cov([w; v]) = [[Σw, M], [Mᵀ, Σv]]` (paper eq. w_v_cross_correl).
///
/// With `M ≠ 0` the stacked vector is drawn jointly, so the cross-covariance is exact (with Laplace
/// noise one `E` then scales both: the multivariate Laplace law of `[w; v]`). With `M = 0` the two
/// are drawn by separate samplers, so they are independent, as the paper assumes, and not merely
/// uncorrelated (a shared `E` would couple their magnitudes).
#[derive(Debug, Clone)]
pub struct JointNoise {
    kind: JointKind,
    process_dim: usize,
    buffer: DVector<f64>,
}

#[derive(Debug, Clone)]
enum JointKind {
    Joint(NoiseSampler),
    Independent(NoiseSampler, NoiseSampler),
}

impl JointNoise {
    pub fn new(
        distribution: Distribution,
        process: &DMatrix<f64>,
        measurement: &DMatrix<f64>,
        cross: &DMatrix<f64>,
    ) -> Self {
        let nw = process.nrows();
        let nv = measurement.nrows();
        if cross.iter().all(|v| *v == 0.0) {
            return Self {
                kind: JointKind::Independent(
                    NoiseSampler::new(distribution, process),
                    NoiseSampler::new(distribution, measurement),
                ),
                process_dim: nw,
                buffer: DVector::zeros(0),
            };
        }
        let mut joint = DMatrix::zeros(nw + nv, nw + nv);
        joint.view_mut((0, 0), (nw, nw)).copy_from(process);
        joint.view_mut((nw, nw), (nv, nv)).copy_from(measurement);
        joint.view_mut((0, nw), (nw, nv)).copy_from(cross);
        joint
            .view_mut((nw, 0), (nv, nw))
            .copy_from(&cross.transpose());
        Self {
            kind: JointKind::Joint(NoiseSampler::new(distribution, &joint)),
            process_dim: nw,
            buffer: DVector::zeros(nw + nv),
        }
    }

    /// Writes one draw of `w` and `v`.
    pub fn sample_into(&mut self, rng: &mut Rng, w: &mut [f64], v: &mut [f64]) {
        match &mut self.kind {
            JointKind::Joint(s) => {
                s.sample_into(rng, self.buffer.as_mut_slice());
                let nw = self.process_dim;
                w[..nw].copy_from_slice(&self.buffer.as_slice()[..nw]);
                v[..self.buffer.len() - nw].copy_from_slice(&self.buffer.as_slice()[nw..]);
            }
            JointKind::Independent(sw, sv) => {
                sw.sample_into(rng, w);
                sv.sample_into(rng, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use proptest::prelude::*;

    fn sample_covariance(s: &mut NoiseSampler, rng: &mut Rng, n: usize) -> DMatrix<f64> {
        let d = s.dim();
        let mut acc = DMatrix::zeros(d, d);
        let mut x = vec![0.0; d];
        for _ in 0..n {
            s.sample_into(rng, &mut x);
            let v = DVector::from_column_slice(&x);
            acc += &v * v.transpose();
        }
        acc / n as f64
    }

    fn random_covariance(entries: &[f64], d: usize) -> DMatrix<f64> {
        let a = DMatrix::from_row_slice(d, d, &entries[..d * d]);
        &a * a.transpose() + DMatrix::identity(d, d) * 0.05
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(12))]
        #[test]
        fn samplers_reproduce_the_requested_covariance(
            entries in prop::collection::vec(-1.0f64..1.0, 9),
            laplace in any::<bool>(),
            seed in any::<u64>(),
        ) {
            let d = 3;
            let sigma = random_covariance(&entries, d);
            let dist = if laplace { Distribution::Laplace } else { Distribution::Gaussian };
            let mut s = NoiseSampler::new(dist, &sigma);
            let mut rng = Rng::seed_from_u64(seed);
            let n = 60_000;
            let est = sample_covariance(&mut s, &mut rng, n);
            // Standard error of a covariance entry is ~ sqrt(Σii Σjj (1 + kurtosis excess)/n);
            // Laplace's fourth moment is twice the Gaussian one.
            let k = if laplace { 2.0 } else { 1.0 };
            for i in 0..d {
                for j in 0..d {
                    let se = (k * 2.0 * sigma[(i, i)] * sigma[(j, j)] / n as f64).sqrt();
                    prop_assert!((est[(i, j)] - sigma[(i, j)]).abs() < 6.0 * se,
                        "{dist:?} ({i},{j}): {} vs {}", est[(i, j)], sigma[(i, j)]);
                }
            }
        }
    }

    #[test]
    fn laplace_has_heavier_tails_than_gaussian() {
        let sigma = DMatrix::identity(1, 1);
        let mut rng = Rng::seed_from_u64(3);
        let mut kurt = |dist| {
            let mut s = NoiseSampler::new(dist, &sigma);
            let mut x = [0.0];
            let (mut m2, mut m4) = (0.0, 0.0);
            for _ in 0..200_000 {
                s.sample_into(&mut rng, &mut x);
                m2 += x[0] * x[0];
                m4 += x[0].powi(4);
            }
            m4 * 200_000.0 / (m2 * m2)
        };
        let g = kurt(Distribution::Gaussian);
        let l = kurt(Distribution::Laplace);
        assert!((g - 3.0).abs() < 0.1, "gaussian kurtosis {g}");
        assert!((l - 6.0).abs() < 0.5, "laplace kurtosis {l}");
    }

    #[test]
    fn joint_noise_has_the_requested_cross_covariance() {
        let sw = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 2.0]));
        let sv = DMatrix::from_diagonal(&DVector::from_vec(vec![1.5, 1.0]));
        let m = DMatrix::from_row_slice(2, 2, &[0.5, 0.0, 0.0, -0.4]);
        let mut j = JointNoise::new(Distribution::Laplace, &sw, &sv, &m);
        let mut rng = Rng::seed_from_u64(11);
        let (mut w, mut v) = ([0.0; 2], [0.0; 2]);
        let mut acc = DMatrix::<f64>::zeros(2, 2);
        let n = 100_000;
        for _ in 0..n {
            j.sample_into(&mut rng, &mut w, &mut v);
            acc += DVector::from_column_slice(&w) * DVector::from_column_slice(&v).transpose();
        }
        acc /= n as f64;
        assert!((acc - m).abs().max() < 0.04);
    }

    #[test]
    fn same_seed_same_draws() {
        let sigma = DMatrix::identity(4, 4) * 1e-3;
        let mut a = NoiseSampler::new(Distribution::Laplace, &sigma);
        let mut b = a.clone();
        let (mut ra, mut rb) = (Rng::seed_from_u64(5), Rng::seed_from_u64(5));
        for _ in 0..10 {
            assert_eq!(a.sample(&mut ra), b.sample(&mut rb));
        }
    }
}
