//! `AnyUkf` and `AnyEkf`: the filters behind one runtime type, for callers (the perception
//! process, the Monte Carlo) that learn the state and output sizes from a scenario file. Each
//! variant is a const-generic filter of one supported size pair; dispatch is one `match`.

use nalgebra::SVector;
use nrb_core::Scenario;

use crate::{Ekf, FilterError, Gaussian, Ukf};

/// Joint state sizes compiled in: robot dims 3 (unicycle) and 4 (bicycle), up to
/// [`MAX_TRACKED_OBSTACLES`] tracked obstacles (validation enforces it), and both sensors.
pub use nrb_core::scenario::MAX_TRACKED_OBSTACLES;

macro_rules! any_filter {
    ($any:ident, $filter:ident, $doc:literal, $($variant:ident => ($n:literal, $p:literal)),* $(,)?) => {
        #[doc = $doc]
        // A process holds one or a few filters: boxing the variants would only add a pointer
        // chase to every step.
        #[allow(clippy::large_enum_variant)]
        #[derive(Debug, Clone)]
        pub enum $any {
            $($variant($filter<$n, $p>),)*
        }

        impl $any {
            /// The filter for a scenario's sizes, at its start distribution.
            pub fn from_scenario(s: &Scenario) -> Result<Self, FilterError> {
                match (s.state_dim(), s.output_dim) {
                    $(($n, $p) => Ok($any::$variant($filter::from_scenario(s)?)),)*
                    (n, p) => Err(FilterError::Unsupported { state: n, outputs: p }),
                }
            }

            pub fn state_dim(&self) -> usize {
                match self { $($any::$variant(_) => $n,)* }
            }

            pub fn output_dim(&self) -> usize {
                match self { $($any::$variant(_) => $p,)* }
            }

            /// Time update; `previous_measurement` is `y_{t−1}` (needed when `M ≠ 0`).
            pub fn predict(&mut self, u: &[f64], previous_measurement: Option<&[f64]>) -> Result<(), FilterError> {
                let p = self.output_dim();
                if let Some(y) = previous_measurement {
                    check_len(y.len(), p)?;
                }
                match self {
                    $($any::$variant(f) => {
                        let y = previous_measurement.map(SVector::<f64, $p>::from_column_slice);
                        f.predict(u, y.as_ref())
                    })*
                }
            }

            /// Measurement update with `y_t`.
            pub fn update(&mut self, y: &[f64]) -> Result<(), FilterError> {
                check_len(y.len(), self.output_dim())?;
                match self {
                    $($any::$variant(f) => f.update(&SVector::<f64, $p>::from_column_slice(y)),)*
                }
            }

            /// The estimate's mean.
            pub fn mean(&self) -> &[f64] {
                match self { $($any::$variant(f) => f.estimate().mean.as_slice(),)* }
            }

            /// The estimate's covariance, `n × n` (symmetric, so row- and column-major agree).
            pub fn covariance(&self) -> &[f64] {
                match self { $($any::$variant(f) => f.estimate().covariance.as_slice(),)* }
            }

            /// Replaces the estimate (`covariance` column-major, `n × n`).
            pub fn set_estimate(&mut self, mean: &[f64], covariance: &[f64]) -> Result<(), FilterError> {
                let n = self.state_dim();
                check_len(mean.len(), n)?;
                check_len(covariance.len(), n * n)?;
                match self {
                    $($any::$variant(f) => {
                        f.set_estimate(Gaussian {
                            mean: SVector::from_column_slice(mean),
                            covariance: nalgebra::SMatrix::from_column_slice(covariance),
                        });
                        Ok(())
                    })*
                }
            }
        }
    };
}

fn check_len(got: usize, expected: usize) -> Result<(), FilterError> {
    if got == expected {
        Ok(())
    } else {
        Err(FilterError::Dimension {
            expected: (expected, 1),
            got: (got, 1),
        })
    }
}

macro_rules! for_all_sizes {
    ($mac:ident, $any:ident, $filter:ident, $doc:literal) => {
        $mac!($any, $filter, $doc,
            // unicycle, full state / range-bearing, 0..=3 tracked obstacles
            S3x3 => (3, 3), S5x5 => (5, 5), S7x7 => (7, 7), S9x9 => (9, 9),
            S3x2 => (3, 2), S5x4 => (5, 4), S7x6 => (7, 6), S9x8 => (9, 8),
            // bicycle
            S4x4 => (4, 4), S6x6 => (6, 6), S8x8 => (8, 8), S10x10 => (10, 10),
            S4x2 => (4, 2), S6x4 => (6, 4), S8x6 => (8, 6), S10x8 => (10, 8),
        );
    };
}

for_all_sizes!(any_filter, AnyUkf, Ukf, "A [`Ukf`] of any supported size.");
for_all_sizes!(any_filter, AnyEkf, Ekf, "An [`Ekf`] of any supported size.");

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str) -> Scenario {
        let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap()
    }

    #[test]
    fn dispatch_matches_the_fixed_size_filter() {
        let s = scenario("bicycle");
        let mut any = AnyUkf::from_scenario(&s).unwrap();
        let mut fixed = Ukf::<6, 4>::from_scenario(&s).unwrap();
        assert_eq!((any.state_dim(), any.output_dim()), (6, 4));
        let y = [30.0, 3.1, -74.99, -0.65];
        for _ in 0..5 {
            any.predict(&[0.5, 0.1], Some(&y)).unwrap();
            any.update(&y).unwrap();
            fixed.predict(&[0.5, 0.1], Some(&SVector::from(y))).unwrap();
            fixed.update(&SVector::from(y)).unwrap();
        }
        assert_eq!(any.mean(), fixed.estimate().mean.as_slice());
        assert_eq!(any.covariance(), fixed.estimate().covariance.as_slice());
        assert!(matches!(
            any.update(&[1.0]),
            Err(FilterError::Dimension { .. })
        ));
        let mut ekf = AnyEkf::from_scenario(&scenario("unicycle")).unwrap();
        assert_eq!(ekf.state_dim(), 5);
        ekf.update(&[4.0, 4.0, 0.0, 1.75, 2.6]).unwrap();
    }
}
