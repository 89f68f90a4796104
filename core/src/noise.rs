//! Noise sampling: `NoiseSampler` draws zero-mean vectors with a given covariance Σ from one of
//! the noise families, `JointNoise` the cross-correlated pair `(w, v)`. Every family has
//! covariance exactly Σ (docs/design.md §7); they differ in shape:
//! - Gaussian `L n`, `n ~ N(0, I)`, `L Lᵀ = Σ`;
//! - multivariate Laplace `sqrt(E) L n`, `E ~ Exp(1)` (`E[E] = 1`), heavier tails;
//! - uniform `L u`, `u` with independent entries uniform on `[−√3, √3]` (bounded);
//! - Student-t `sqrt((ν − 2) / W) L n`, `W ~ χ²_ν`, ν > 2 (`E[1/W] = 1/(ν − 2)`): polynomial
//!   tails, the heavier the smaller ν;
//! - two-point `L s`, `s` with independent entries ±1;
//! - three-point `L s`, `s` with independent entries `±1/√p` with probability `p/2` each and 0
//!   otherwise: rare large deviations, the shape that brings Chebyshev-type bounds close to
//!   tight as `p` shrinks.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::linalg::psd_factor;
use crate::rng::Rng;

/// The noise families, one row each: (variant, name).
macro_rules! distributions {
    ($($variant:ident => $name:literal),* $(,)?) => {
        /// The shape of a noise family (its parameter, if any, is in [`Family`]).
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        #[serde(rename_all = "snake_case")]
        pub enum Distribution {
            $($variant,)*
        }

        impl Distribution {
            pub const ALL: &'static [Distribution] = &[$(Distribution::$variant,)*];

            pub const fn name(self) -> &'static str {
                match self {
                    $(Distribution::$variant => $name,)*
                }
            }

            pub fn from_name(name: &str) -> Option<Self> {
                match name {
                    $($name => Some(Distribution::$variant),)*
                    _ => None,
                }
            }
        }
    };
}

distributions! {
    Gaussian => "gaussian",
    Laplace => "laplace",
    Uniform => "uniform",
    StudentT => "student_t",
    TwoPoint => "two_point",
    ThreePoint => "three_point",
}

/// A noise family: the distribution and its parameter — `nu` (ν > 2) for Student-t,
/// `outer_mass` (p ∈ (0, 1]) for three-point; `None` for the others. Only [`Family::new`] makes
/// one, so a sampler never sees a family without its parameter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Family {
    distribution: Distribution,
    #[serde(skip_serializing_if = "Option::is_none")]
    nu: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    outer_mass: Option<f64>,
}

impl Family {
    pub const GAUSSIAN: Family = Family {
        distribution: Distribution::Gaussian,
        nu: None,
        outer_mass: None,
    };
    pub const LAPLACE: Family = Family {
        distribution: Distribution::Laplace,
        nu: None,
        outer_mass: None,
    };

    pub fn distribution(&self) -> Distribution {
        self.distribution
    }

    /// The family with its parameter checked: `Err` says which is missing or out of range.
    pub fn new(
        distribution: Distribution,
        nu: Option<f64>,
        outer_mass: Option<f64>,
    ) -> Result<Self, String> {
        match (distribution, nu, outer_mass) {
            (Distribution::StudentT, Some(nu), None) if nu.is_finite() && nu > 2.0 => {}
            (Distribution::StudentT, Some(nu), None) => {
                return Err(format!(
                    "ν must be a finite number above 2 (the variance is infinite at ν ≤ 2), got {nu}"
                ));
            }
            (Distribution::StudentT, None, _) => {
                return Err("student_t needs its degrees of freedom `nu` (e.g. 3)".into());
            }
            (Distribution::ThreePoint, None, Some(p)) if p > 0.0 && p <= 1.0 => {}
            (Distribution::ThreePoint, None, Some(p)) => {
                return Err(format!("the outer mass p must be in (0, 1], got {p}"));
            }
            (Distribution::ThreePoint, _, None) => {
                return Err(
                    "three_point needs `outer_mass` p, the probability of a deviation (e.g. 0.01)"
                        .into(),
                );
            }
            (d, Some(_), _) if d != Distribution::StudentT => {
                return Err(format!("`nu` belongs to student_t, not {}", d.name()));
            }
            (d, _, Some(_)) => {
                return Err(format!(
                    "`outer_mass` belongs to three_point, not {}",
                    d.name()
                ));
            }
            _ => {}
        }
        Ok(Self {
            distribution,
            nu,
            outer_mass,
        })
    }

    /// `gaussian`, `student_t(nu=3)`, `three_point(p=0.01)`.
    pub fn label(&self) -> String {
        match (self.nu, self.outer_mass) {
            (Some(nu), _) => format!("{}(nu={nu})", self.distribution.name()),
            (_, Some(p)) => format!("{}(p={p})", self.distribution.name()),
            _ => self.distribution.name().to_string(),
        }
    }
}

/// Draws `x = s · L n` for the families with a common scale `s` (Gaussian 1, Laplace `√E`,
/// Student-t `√((ν−2)/W)`), `x = L u` for those with independent non-Gaussian entries. The factor
/// is computed once; a draw allocates nothing.
#[derive(Debug, Clone)]
pub struct NoiseSampler {
    family: Family,
    factor: DMatrix<f64>,
    normal: DVector<f64>,
}

impl NoiseSampler {
    /// `covariance` must be symmetric positive semi-definite (validated scenarios guarantee it),
    /// and `family` checked ([`Family::new`]).
    pub fn new(family: Family, covariance: &DMatrix<f64>) -> Self {
        let n = covariance.nrows();
        Self {
            family,
            factor: psd_factor(covariance),
            normal: DVector::zeros(n),
        }
    }

    pub fn dim(&self) -> usize {
        self.normal.len()
    }

    /// Writes one draw into `out` (length `dim`).
    pub fn sample_into(&mut self, rng: &mut Rng, out: &mut [f64]) {
        let sqrt3 = 3.0_f64.sqrt();
        let scale = match self.family.distribution {
            Distribution::Gaussian | Distribution::Laplace | Distribution::StudentT => {
                for v in self.normal.iter_mut() {
                    *v = rng.standard_normal();
                }
                match self.family.distribution {
                    Distribution::Laplace => rng.exponential().sqrt(),
                    // W ~ χ²_ν = 2 Gamma(ν/2); `Family::new` guarantees ν > 2, which keeps the
                    // shape above 1 (without ν, the Gaussian limit).
                    Distribution::StudentT => self.family.nu.map_or(1.0, |nu| {
                        let w = 2.0 * rng.gamma(0.5 * nu);
                        ((nu - 2.0) / w).sqrt()
                    }),
                    _ => 1.0,
                }
            }
            Distribution::Uniform => {
                for v in self.normal.iter_mut() {
                    *v = rng.uniform_in(-sqrt3, sqrt3);
                }
                1.0
            }
            Distribution::TwoPoint => {
                for v in self.normal.iter_mut() {
                    *v = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
                }
                1.0
            }
            Distribution::ThreePoint => {
                let p = self.family.outer_mass.unwrap_or(1.0);
                let a = 1.0 / p.sqrt();
                for v in self.normal.iter_mut() {
                    let u = rng.uniform();
                    *v = if u < 0.5 * p {
                        -a
                    } else if u < p {
                        a
                    } else {
                        0.0
                    };
                }
                1.0
            }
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
        distribution: Family,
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
            which in 0usize..6,
            seed in any::<u64>(),
        ) {
            let d = 3;
            let sigma = random_covariance(&entries, d);
            let dist = families()[which];
            let mut s = NoiseSampler::new(dist, &sigma);
            let mut rng = Rng::seed_from_u64(seed);
            let n = 60_000;
            let est = sample_covariance(&mut s, &mut rng, n);
            // Standard error of a covariance entry is ~ sqrt(Σii Σjj (1 + kurtosis excess)/n);
            // the bound below allows the fourth moment of each family (Student-t with ν = 5 has
            // kurtosis 9; the three-point entries with p = 0.1 have 1/p = 10).
            let k = match dist.distribution {
                Distribution::Laplace => 2.0,
                Distribution::StudentT => 4.0,
                Distribution::ThreePoint => 5.0,
                _ => 1.0,
            };
            for i in 0..d {
                for j in 0..d {
                    let se = (k * 2.0 * sigma[(i, i)] * sigma[(j, j)] / n as f64).sqrt();
                    prop_assert!((est[(i, j)] - sigma[(i, j)]).abs() < 6.0 * se,
                        "{dist:?} ({i},{j}): {} vs {}", est[(i, j)], sigma[(i, j)]);
                }
            }
        }
    }

    /// One of each family (Student-t with ν = 5, three-point with p = 0.1).
    fn families() -> Vec<Family> {
        Distribution::ALL
            .iter()
            .map(|&d| match d {
                Distribution::StudentT => Family::new(d, Some(5.0), None).unwrap(),
                Distribution::ThreePoint => Family::new(d, None, Some(0.1)).unwrap(),
                _ => Family::new(d, None, None).unwrap(),
            })
            .collect()
    }

    /// Each family's covariance, by a large sample of the scalar case, and its kurtosis (the
    /// shape: 3 Gaussian, 6 Laplace, 1.8 uniform, 1 two-point, 1/p three-point, 3 + 6/(ν−4)
    /// Student-t, here with ν = 10).
    #[test]
    fn each_family_has_unit_variance_and_its_own_kurtosis() {
        let sigma = DMatrix::identity(1, 1) * 4.0;
        // ν = 10 for Student-t: its sample kurtosis converges only when the 8th moment exists.
        let t10 = Family::new(Distribution::StudentT, Some(10.0), None).unwrap();
        let mut all = families();
        all.retain(|f| f.distribution != Distribution::StudentT);
        all.push(t10);
        for family in all {
            let mut rng = Rng::seed_from_u64(21);
            let mut s = NoiseSampler::new(family, &sigma);
            let n = 400_000;
            let (mut m1, mut m2, mut m4) = (0.0, 0.0, 0.0);
            let mut x = [0.0];
            for _ in 0..n {
                s.sample_into(&mut rng, &mut x);
                m1 += x[0];
                m2 += x[0] * x[0];
                m4 += x[0].powi(4);
            }
            let (m1, m2, m4) = (m1 / n as f64, m2 / n as f64, m4 / n as f64);
            let kurtosis = m4 / (m2 * m2);
            let want = match family.distribution {
                Distribution::Gaussian => 3.0,
                Distribution::Laplace => 6.0,
                Distribution::Uniform => 1.8,
                Distribution::TwoPoint => 1.0,
                Distribution::ThreePoint => 10.0,
                Distribution::StudentT => 4.0,
            };
            assert!(m1.abs() < 0.02, "{}: mean {m1}", family.label());
            assert!((m2 - 4.0).abs() < 0.06, "{}: variance {m2}", family.label());
            let tolerance = if family.distribution == Distribution::StudentT {
                0.1
            } else {
                0.05
            };
            assert!(
                (kurtosis / want - 1.0).abs() < tolerance,
                "{}: kurtosis {kurtosis}, expected {want}",
                family.label()
            );
        }
    }

    #[test]
    fn family_parameters_are_checked() {
        assert!(Family::new(Distribution::StudentT, None, None).is_err());
        assert!(Family::new(Distribution::StudentT, Some(2.0), None).is_err());
        assert!(Family::new(Distribution::StudentT, Some(3.0), None).is_ok());
        assert!(Family::new(Distribution::ThreePoint, None, Some(0.0)).is_err());
        assert!(Family::new(Distribution::ThreePoint, None, Some(0.01)).is_ok());
        assert!(Family::new(Distribution::Gaussian, Some(3.0), None).is_err());
        assert!(Family::new(Distribution::Uniform, None, Some(0.5)).is_err());
        for d in Distribution::ALL {
            assert_eq!(Distribution::from_name(d.name()), Some(*d));
        }
    }

    #[test]
    fn laplace_has_heavier_tails_than_gaussian() {
        let sigma = DMatrix::identity(1, 1);
        let mut rng = Rng::seed_from_u64(3);
        let mut kurt = |dist| {
            let mut s = NoiseSampler::new(Family::new(dist, None, None).unwrap(), &sigma);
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
        let mut j = JointNoise::new(Family::LAPLACE, &sw, &sv, &m);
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
        let mut a = NoiseSampler::new(Family::LAPLACE, &sigma);
        let mut b = a.clone();
        let (mut ra, mut rb) = (Rng::seed_from_u64(5), Rng::seed_from_u64(5));
        for _ in 0..10 {
            assert_eq!(a.sample(&mut ra), b.sample(&mut rb));
        }
    }
}
