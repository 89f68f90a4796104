//! `Propagator`: (mean, covariance) along a nominal input sequence, for the planner's steered
//! edges (design.md §2): the UKF runs with the *expected* measurement in place of a real one, so
//! the covariance shrinks as it would under feedback from the sensor while the mean follows the
//! nominal dynamics.

use nalgebra::SVector;

use crate::{FilterError, Gaussian, Ukf};

/// Owns a UKF as its workspace; [`Propagator::run`] allocates nothing beyond `out`'s capacity.
#[derive(Debug, Clone)]
pub struct Propagator<const N: usize, const P: usize> {
    filter: Ukf<N, P>,
    robot_dim: usize,
    sensor: nrb_core::SensorModel,
}

impl<const N: usize, const P: usize> Propagator<N, P> {
    pub fn new(
        filter: Ukf<N, P>,
        model: &nrb_core::JointModel,
        sensor: nrb_core::SensorModel,
    ) -> Self {
        Self {
            filter,
            robot_dim: model.robot_dim(),
            sensor,
        }
    }

    fn expected(&self, z: &SVector<f64, N>) -> SVector<f64, P> {
        let mut y = SVector::<f64, P>::zeros();
        self.sensor
            .measure(z.as_slice(), self.robot_dim, y.as_mut_slice());
        y
    }

    /// From `start`, applies each input of `inputs` (`m` values each, flattened) and appends the
    /// distribution after each step to `out` (which is cleared first): `out[k]` is the distribution
    /// at step `k + 1`.
    pub fn run(
        &mut self,
        start: &Gaussian<N>,
        inputs: &[f64],
        input_dim: usize,
        out: &mut Vec<Gaussian<N>>,
    ) -> Result<(), FilterError> {
        out.clear();
        self.filter.set_estimate(*start);
        for u in inputs.chunks_exact(input_dim) {
            let y_prev = self.expected(&self.filter.estimate().mean);
            self.filter.predict(u, Some(&y_prev))?;
            let y = self.expected(&self.filter.estimate().mean);
            self.filter.update(&y)?;
            out.push(*self.filter.estimate());
        }
        Ok(())
    }
}
