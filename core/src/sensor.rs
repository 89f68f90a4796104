//! Sensor models `S(Z)` of the paper: the full joint state (unicycle scenario), and range/bearing to
//! a landmark plus distorted obstacle positions (bicycle scenario), with their exact Jacobians.

use crate::math;
use serde::Serialize;

use crate::linalg::wrap_angle;

/// The measurement function. Like the motion models it reads and writes caller-owned slices;
/// Jacobians are column-major `p × n_z`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SensorModel {
    /// `y = Z + v` (paper eq. sensor_model_unicycle).
    FullState,
    /// `y = [‖p − ℓ‖, atan2(p_y − ℓ_y, p_x − ℓ_x) − ψ, cos θ* x_obs,k, sin θ* y_obs,k …] + v`
    /// (paper eq. sensor_model_bicycle), one obstacle pair per tracked obstacle.
    RangeBearing {
        landmark: [f64; 2],
        distortion_rad: f64,
        /// `[cos θ*, sin θ*]`, computed once by [`SensorModel::range_bearing`]: the filters
        /// evaluate the sensor at every sigma point.
        #[serde(skip)]
        obstacle_gains: [f64; 2],
    },
}

/// Why a sensor Jacobian could not be formed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SensorError {
    #[error("range/bearing Jacobian is singular: the robot is {range_m:e} m from the landmark")]
    AtLandmark { range_m: f64 },
}

/// Below this range the bearing is undefined and its derivative unbounded.
const MIN_RANGE_M: f64 = 1e-9;

impl SensorModel {
    pub fn range_bearing(landmark: [f64; 2], distortion_rad: f64) -> Self {
        SensorModel::RangeBearing {
            landmark,
            distortion_rad,
            obstacle_gains: [math::cos(distortion_rad), math::sin(distortion_rad)],
        }
    }

    /// Number of outputs `p` for a joint state of `nz` components with `robot_dim` robot states.
    pub fn output_dim(&self, nz: usize, robot_dim: usize) -> usize {
        match self {
            SensorModel::FullState => nz,
            SensorModel::RangeBearing { .. } => 2 + (nz - robot_dim),
        }
    }

    /// Indices of outputs that are angles: their residuals must be wrapped to (−π, π].
    pub fn angular_outputs(&self) -> &'static [usize] {
        match self {
            SensorModel::FullState => &[],
            SensorModel::RangeBearing { .. } => &[1],
        }
    }

    /// `S(Z)`; writes `output_dim` values. The bearing is wrapped to (−π, π].
    #[inline]
    pub fn measure(&self, z: &[f64], robot_dim: usize, out: &mut [f64]) {
        match *self {
            SensorModel::FullState => out[..z.len()].copy_from_slice(z),
            SensorModel::RangeBearing {
                landmark,
                obstacle_gains: [c, s],
                ..
            } => {
                let dx = z[0] - landmark[0];
                let dy = z[1] - landmark[1];
                out[0] = (dx * dx + dy * dy).sqrt();
                out[1] = wrap_angle(math::atan2(dy, dx) - z[2]);
                let k = (z.len() - robot_dim) / 2;
                for j in 0..k {
                    out[2 + 2 * j] = c * z[robot_dim + 2 * j];
                    out[3 + 2 * j] = s * z[robot_dim + 2 * j + 1];
                }
            }
        }
    }

    /// `∂S/∂Z` (column-major, `p × n_z`).
    pub fn jacobian(
        &self,
        z: &[f64],
        robot_dim: usize,
        out: &mut [f64],
    ) -> Result<(), SensorError> {
        let nz = z.len();
        let p = self.output_dim(nz, robot_dim);
        out[..p * nz].fill(0.0);
        match *self {
            SensorModel::FullState => {
                for i in 0..nz {
                    out[i + i * p] = 1.0;
                }
            }
            SensorModel::RangeBearing {
                landmark,
                obstacle_gains: [c, s],
                ..
            } => {
                let dx = z[0] - landmark[0];
                let dy = z[1] - landmark[1];
                let r2 = dx * dx + dy * dy;
                let r = r2.sqrt();
                if r < MIN_RANGE_M {
                    return Err(SensorError::AtLandmark { range_m: r });
                }
                out[0] = dx / r;
                out[p] = dy / r;
                out[1] = -dy / r2;
                out[1 + p] = dx / r2;
                out[1 + 2 * p] = -1.0;
                let k = (nz - robot_dim) / 2;
                for j in 0..k {
                    let col = robot_dim + 2 * j;
                    out[(2 + 2 * j) + col * p] = c;
                    out[(3 + 2 * j) + (col + 1) * p] = s;
                }
            }
        }
        Ok(())
    }

    /// `y − ŷ` with angular components wrapped, written into `out`.
    #[inline]
    pub fn residual(&self, y: &[f64], y_hat: &[f64], out: &mut [f64]) {
        for i in 0..y.len() {
            out[i] = y[i] - y_hat[i];
        }
        for &i in self.angular_outputs() {
            out[i] = wrap_angle(out[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn range_bearing_jacobian_matches_finite_differences(
            zs in prop::collection::vec(-5.0f64..5.0, 6),
        ) {
            let s = SensorModel::range_bearing([7.0, -7.0], 0.01);
            let nz = 6;
            let robot_dim = 4;
            let p = s.output_dim(nz, robot_dim);
            let mut jac = vec![0.0; p * nz];
            s.jacobian(&zs, robot_dim, &mut jac).unwrap();
            let h = 1e-6;
            let (mut yp, mut ym, mut r) = (vec![0.0; p], vec![0.0; p], vec![0.0; p]);
            for j in 0..nz {
                let mut zp = zs.clone();
                let mut zm = zs.clone();
                zp[j] += h;
                zm[j] -= h;
                s.measure(&zp, robot_dim, &mut yp);
                s.measure(&zm, robot_dim, &mut ym);
                s.residual(&yp, &ym, &mut r);
                for i in 0..p {
                    let fd = r[i] / (2.0 * h);
                    prop_assert!((jac[i + j * p] - fd).abs() < 1e-6, "({i},{j}) {} vs {fd}", jac[i + j * p]);
                }
            }
        }
    }

    #[test]
    fn jacobian_at_the_landmark_is_an_error() {
        let s = SensorModel::range_bearing([1.0, 2.0], 0.01);
        let mut jac = vec![0.0; 4 * 6];
        let err = s
            .jacobian(&[1.0, 2.0, 0.0, 0.0, 0.0, 0.0], 4, &mut jac)
            .unwrap_err();
        assert!(matches!(err, SensorError::AtLandmark { .. }));
    }

    #[test]
    fn bearing_residual_is_wrapped() {
        let s = SensorModel::range_bearing([0.0, 0.0], 0.0);
        let mut r = [0.0; 2];
        s.residual(&[1.0, 3.1], &[1.0, -3.1], &mut r);
        assert!((r[1] - (6.2 - 2.0 * std::f64::consts::PI)).abs() < 1e-12);
    }
}
