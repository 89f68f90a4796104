//! `ClosedLoopModel`: the covariance of the **true** state around the reference along a steered
//! edge, under the tracking law and the filter, linearized along the reference (docs/risk.md,
//! "Closed-loop covariance"). With `e = x − x̄` (true minus reference) and `ε = x̂ − x` (estimate
//! minus true), the tracking NMPC's local feedback `u = ū + K (x̂ − x̄)` and the filter's gain `L`:
//!
//! ```text
//! e⁺ = (A + B K) e + B K ε + w
//! ε⁺ = (I − L C) A ε − (I − L C) w + L v
//! ```
//!
//! `K` is the gain of the tracking NMPC's quadratic model at the reference (a Riccati recursion
//! over its horizon with its `Q`, `R`, `Q_T`; input bounds are not modelled), `L` the Kalman gain
//! from the planner's propagated covariance. The pair starts with `ε₀ ~ Σ_Z0` and `e₀ = −ε₀` (the
//! reference starts at the estimate).

use nalgebra::{SMatrix, SVector};
use nrb_core::linalg::SmallCholesky;
use nrb_core::scenario::CovarianceModel;
use nrb_core::{JointModel, Scenario, SensorModel};
use nrb_perception::Gaussian;

/// The covariance of `(e, ε)` at one step, as three blocks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosedLoop<const NZ: usize> {
    /// `Cov(e)`: the true state's spread around the reference, what the check uses.
    pub deviation: SMatrix<f64, NZ, NZ>,
    /// `Cov(ε)`: the estimation error's.
    pub error: SMatrix<f64, NZ, NZ>,
    /// `Cov(e, ε)`.
    pub cross: SMatrix<f64, NZ, NZ>,
}

impl<const NZ: usize> ClosedLoop<NZ> {
    /// At the root: the estimate is the reference, so `e₀ = −ε₀` with `Cov(ε₀)` the start's.
    pub fn start(covariance: &SMatrix<f64, NZ, NZ>) -> Self {
        Self {
            deviation: *covariance,
            error: *covariance,
            cross: -covariance,
        }
    }

    /// Every entry's bits (for the pool's "same problem" test).
    pub fn same_bits(&self, other: &Self) -> bool {
        let bits = |a: &SMatrix<f64, NZ, NZ>, b: &SMatrix<f64, NZ, NZ>| {
            a.iter()
                .zip(b.iter())
                .all(|(x, y)| x.to_bits() == y.to_bits())
        };
        bits(&self.deviation, &other.deviation)
            && bits(&self.error, &other.error)
            && bits(&self.cross, &other.cross)
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ClosedLoopError {
    /// The scenario's noise rules the model out (`CovarianceModel::refusal`).
    #[error("{0}")]
    Refused(&'static str),
    #[error(
        "the closed-loop model is built for {expected:?} (robot, joint, outputs) sizes, the scenario has {got:?}"
    )]
    Dimension {
        expected: (usize, usize, usize),
        got: (usize, usize, usize),
    },
}

/// The linearized tracking loop of one scenario, with its workspaces.
#[derive(Debug, Clone)]
pub struct ClosedLoopModel<const NX: usize, const NZ: usize, const P: usize> {
    model: JointModel,
    sensor: SensorModel,
    robot_dim: usize,
    /// `G Σw Gᵀ` (the effective process covariance) and `Σv`.
    process: SMatrix<f64, NZ, NZ>,
    measurement: SMatrix<f64, P, P>,
    q: SMatrix<f64, NX, NX>,
    r: SMatrix<f64, 2, 2>,
    q_terminal: SMatrix<f64, NX, NX>,
    horizon: usize,
    a: Vec<SMatrix<f64, NZ, NZ>>,
    b: Vec<SMatrix<f64, NZ, 2>>,
}

impl<const NX: usize, const NZ: usize, const P: usize> ClosedLoopModel<NX, NZ, P> {
    pub fn new(s: &Scenario) -> Result<Self, ClosedLoopError> {
        let got = (s.model.robot_dim(), s.state_dim(), s.output_dim);
        if got != (NX, NZ, P) || s.model.input_dim() != 2 {
            return Err(ClosedLoopError::Dimension {
                expected: (NX, NZ, P),
                got,
            });
        }
        if let Some(why) = CovarianceModel::ClosedLoop.refusal(&s.noise) {
            return Err(ClosedLoopError::Refused(why));
        }
        let t = &s.tracking;
        Ok(Self {
            model: s.model.clone(),
            sensor: s.sensor,
            robot_dim: NX,
            process: SMatrix::from_column_slice(s.noise.effective_process.as_slice()),
            measurement: SMatrix::from_column_slice(s.noise.measurement.as_slice()),
            q: SMatrix::from_column_slice(t.q.as_slice()),
            r: SMatrix::from_column_slice(t.r.as_slice()),
            q_terminal: SMatrix::from_column_slice(t.q_terminal.as_slice()),
            horizon: t.horizon,
            a: Vec::new(),
            b: Vec::new(),
        })
    }

    /// `∂f/∂Z` and `∂f/∂u` of the joint model at `(z, u)`.
    fn linearize(
        &self,
        z: &SVector<f64, NZ>,
        u: &[f64; 2],
    ) -> (SMatrix<f64, NZ, NZ>, SMatrix<f64, NZ, 2>) {
        let mut a = SMatrix::<f64, NZ, NZ>::zeros();
        let mut b = SMatrix::<f64, NZ, 2>::zeros();
        self.model.jacobian_z(z.as_slice(), u, a.as_mut_slice());
        self.model.jacobian_u(z.as_slice(), u, b.as_mut_slice());
        (a, b)
    }

    /// The tracking feedback at step `k` of the edge: the first gain of the Riccati recursion over
    /// stages `k .. k + N` of the linearizations (held at the edge's last state past its end, as
    /// the tracker holds the reference). `None` if a stage's `R + Bᵀ P B` is not positive
    /// definite.
    fn gain(&self, k: usize) -> Option<SMatrix<f64, 2, NX>> {
        let last = self.a.len() - 1;
        let mut p = self.q_terminal;
        let mut gain = SMatrix::<f64, 2, NX>::zeros();
        for j in (k..k + self.horizon).rev() {
            let (a, b) = (&self.a[j.min(last)], &self.b[j.min(last)]);
            let a = a.fixed_view::<NX, NX>(0, 0).into_owned();
            let b = b.fixed_view::<NX, 2>(0, 0).into_owned();
            let s = self.r + b.transpose() * p * b;
            let chol = SmallCholesky::new(&s)?;
            gain = -chol.solve_matrix(&(b.transpose() * p * a));
            p = self.q + a.transpose() * p * (a + b * gain);
            p = (p + p.transpose()) * 0.5;
        }
        Some(gain)
    }

    /// The closed-loop covariances after each step of an edge whose reference starts at
    /// `start.mean` and continues with `distributions` (the planner's propagated estimate after
    /// each of the `inputs`), from `closed` at its start. Appends one per step to `out` (cleared
    /// first). False when a gain cannot be formed (a matrix that is not positive definite).
    pub fn run(
        &mut self,
        start: &Gaussian<NZ>,
        closed: &ClosedLoop<NZ>,
        distributions: &[Gaussian<NZ>],
        inputs: &[[f64; 2]],
        out: &mut Vec<ClosedLoop<NZ>>,
    ) -> bool {
        out.clear();
        let steps = inputs.len().min(distributions.len());
        if steps == 0 {
            return true;
        }
        let reference = |k: usize| {
            if k == 0 { start } else { &distributions[k - 1] }
        };
        let (mut a, mut b) = (std::mem::take(&mut self.a), std::mem::take(&mut self.b));
        a.clear();
        b.clear();
        // Stage `steps` is the edge's last state with no input: where the tracker holds it.
        let held = [0.0; 2];
        for (k, u) in inputs[..steps].iter().chain([&held]).enumerate() {
            let (ak, bk) = self.linearize(&reference(k).mean, u);
            a.push(ak);
            b.push(bk);
        }
        (self.a, self.b) = (a, b);
        let identity = SMatrix::<f64, NZ, NZ>::identity();
        let mut c_jac = SMatrix::<f64, P, NZ>::zeros();
        let mut now = *closed;
        for k in 0..steps {
            let Some(k_robot) = self.gain(k) else {
                return false;
            };
            let mut k_joint = SMatrix::<f64, 2, NZ>::zeros();
            k_joint.fixed_view_mut::<2, NX>(0, 0).copy_from(&k_robot);
            let a = self.a[k];
            let g = self.b[k] * k_joint;
            let f = a + g;
            // The filter's gain at k + 1, from the planner's posterior at k.
            let p_pred = a * reference(k).covariance * a.transpose() + self.process;
            let next = &reference(k + 1).mean;
            if self
                .sensor
                .jacobian(next.as_slice(), self.robot_dim, c_jac.as_mut_slice())
                .is_err()
            {
                return false;
            }
            let s = c_jac * p_pred * c_jac.transpose() + self.measurement;
            let Some(chol) = SmallCholesky::new(&((s + s.transpose()) * 0.5)) else {
                return false;
            };
            let l = chol.solve_matrix(&(c_jac * p_pred)).transpose();
            let m = identity - l * c_jac;
            let h = m * a;
            let (d, e, x) = (now.deviation, now.error, now.cross);
            let deviation = f * d * f.transpose()
                + f * x * g.transpose()
                + g * x.transpose() * f.transpose()
                + g * e * g.transpose()
                + self.process;
            let error = h * e * h.transpose()
                + m * self.process * m.transpose()
                + l * self.measurement * l.transpose();
            let cross = (f * x + g * e) * h.transpose() - self.process * m.transpose();
            now = ClosedLoop {
                deviation: (deviation + deviation.transpose()) * 0.5,
                error: (error + error.transpose()) * 0.5,
                cross,
            };
            if !now.deviation.iter().all(|v| v.is_finite()) {
                return false;
            }
            out.push(now);
        }
        true
    }
}
