//! `Propagator`: (mean, covariance) along a nominal input sequence, for the planner's steered
//! edges (docs/design.md §2): the UKF runs with the *expected* measurement `S(Z̄_k)` of the nominal
//! trajectory `Z̄` (the noise-free Euler rollout of the inputs from the start mean, i.e. the
//! NMPC's predicted states) in place of a real one. The covariance then shrinks as it would under
//! feedback from the sensor, and the mean is pulled onto the nominal as far as the sensor
//! observes it (instead of drifting with the unscented transform's second-order terms).
//! The filter is the UKF or, for the paper's comparison, the EKF ([`PropagationFilter`]).

use nalgebra::SVector;

use crate::{Ekf, FilterError, Gaussian, Ukf};

/// The filter a [`Propagator`] runs.
// One per steering worker: boxing would only add a pointer chase to every step.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum PropagationFilter<const N: usize, const P: usize> {
    Ukf(Ukf<N, P>),
    Ekf(Ekf<N, P>),
}

impl<const N: usize, const P: usize> From<Ukf<N, P>> for PropagationFilter<N, P> {
    fn from(f: Ukf<N, P>) -> Self {
        PropagationFilter::Ukf(f)
    }
}

impl<const N: usize, const P: usize> From<Ekf<N, P>> for PropagationFilter<N, P> {
    fn from(f: Ekf<N, P>) -> Self {
        PropagationFilter::Ekf(f)
    }
}

impl<const N: usize, const P: usize> PropagationFilter<N, P> {
    fn set_estimate(&mut self, g: Gaussian<N>) {
        match self {
            PropagationFilter::Ukf(f) => f.set_estimate(g),
            PropagationFilter::Ekf(f) => f.set_estimate(g),
        }
    }

    fn estimate(&self) -> &Gaussian<N> {
        match self {
            PropagationFilter::Ukf(f) => f.estimate(),
            PropagationFilter::Ekf(f) => f.estimate(),
        }
    }

    fn predict(&mut self, u: &[f64], y_prev: Option<&SVector<f64, P>>) -> Result<(), FilterError> {
        match self {
            PropagationFilter::Ukf(f) => f.predict(u, y_prev),
            PropagationFilter::Ekf(f) => f.predict(u, y_prev),
        }
    }

    fn update(&mut self, y: &SVector<f64, P>) -> Result<(), FilterError> {
        match self {
            PropagationFilter::Ukf(f) => f.update(y),
            PropagationFilter::Ekf(f) => f.update(y),
        }
    }
}

/// Owns its filter as its workspace; [`Propagator::run`] allocates nothing beyond `out`'s
/// capacity.
#[derive(Debug, Clone)]
pub struct Propagator<const N: usize, const P: usize> {
    filter: PropagationFilter<N, P>,
    robot_dim: usize,
    sensor: nrb_core::SensorModel,
    model: nrb_core::JointModel,
}

impl<const N: usize, const P: usize> Propagator<N, P> {
    pub fn new(
        filter: impl Into<PropagationFilter<N, P>>,
        model: &nrb_core::JointModel,
        sensor: nrb_core::SensorModel,
    ) -> Self {
        Self {
            filter: filter.into(),
            robot_dim: model.robot_dim(),
            sensor,
            model: model.clone(),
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
        let mut nominal = start.mean;
        let mut next = SVector::<f64, N>::zeros();
        for u in inputs.chunks_exact(input_dim) {
            let y_prev = self.expected(&nominal);
            self.filter.predict(u, Some(&y_prev))?;
            self.model.step(nominal.as_slice(), u, next.as_mut_slice());
            nominal = next;
            let y = self.expected(&nominal);
            self.filter.update(&y)?;
            out.push(*self.filter.estimate());
        }
        Ok(())
    }
}
