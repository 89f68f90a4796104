//! `Tracker`: the controller process's law — receding-horizon NMPC tracking the planner's
//! reference from the state estimate, warm-started from the shifted previous solution, with a
//! safe stop whenever there is no usable reference or no usable solution.
//!
//! Like the NMPC it reads no clock: time is the step index `t` the caller passes, staleness is
//! counted in steps since the caller last vouched for the reference ([`Tracker::mark_fresh`]).

use nalgebra::SVector;
use nrb_core::RobotModel;

use crate::{Nmpc, NmpcConfig, NmpcError, SolveReport, SolveStatus};

/// Why the tracker commanded a safe stop instead of tracking.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    NoReference,
    /// No fresh word of the reference for more than `max_age_steps`.
    StaleReference {
        age_steps: usize,
    },
    /// The solver returned no usable input (infeasible, non-finite).
    SolverFailed(SolveStatus),
    /// The estimate is not finite.
    BadEstimate,
}

/// One control decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command<const NU: usize> {
    pub u: SVector<f64, NU>,
    /// `None` when tracking; the reason when this is a safe-stop command.
    pub stop: Option<StopReason>,
    /// The solve behind a tracking command.
    pub report: Option<SolveReport>,
}

/// The reference the planner published: robot states from step `start_step` on.
#[derive(Debug, Clone, PartialEq)]
struct Reference<const NX: usize> {
    start_step: usize,
    states: Vec<SVector<f64, NX>>,
}

#[derive(Debug, Clone)]
pub struct Tracker<const NX: usize, const NU: usize> {
    nmpc: Nmpc<NX, NU>,
    reference: Option<Reference<NX>>,
    max_age_steps: usize,
    fresh_at: usize,
    /// Step of the last successful solve (for the warm start).
    last_solved: Option<usize>,
}

impl<const NX: usize, const NU: usize> Tracker<NX, NU> {
    pub fn new(
        model: RobotModel,
        config: NmpcConfig<NX, NU>,
        horizon: usize,
        max_age_steps: usize,
    ) -> Result<Self, NmpcError> {
        Ok(Self {
            nmpc: Nmpc::new(model, config, horizon)?,
            reference: None,
            max_age_steps,
            fresh_at: 0,
            last_solved: None,
        })
    }

    /// Installs a reference (states from `start_step` on) and marks it fresh at `now`.
    pub fn set_reference(&mut self, start_step: usize, states: &[SVector<f64, NX>], now: usize) {
        if states.is_empty() {
            self.reference = None;
            return;
        }
        self.reference = Some(Reference {
            start_step,
            states: states.to_vec(),
        });
        self.fresh_at = now;
        self.last_solved = None;
    }

    /// The caller has heard from the planner at step `now` (a heartbeat or a re-sent reference).
    pub fn mark_fresh(&mut self, now: usize) {
        self.fresh_at = now;
    }

    pub fn clear_reference(&mut self) {
        self.reference = None;
        self.last_solved = None;
    }

    pub fn nmpc(&self) -> &Nmpc<NX, NU> {
        &self.nmpc
    }

    /// The reference state for absolute step `t`: held at its last state past the end, at its
    /// first before the start.
    fn reference_at(r: &Reference<NX>, t: usize) -> SVector<f64, NX> {
        let i = t.saturating_sub(r.start_step).min(r.states.len() - 1);
        r.states[i]
    }

    /// The input for step `t` from the estimate `x_hat`.
    pub fn control(
        &mut self,
        t: usize,
        x_hat: &SVector<f64, NX>,
        deadline: &mut dyn FnMut() -> bool,
    ) -> Command<NU> {
        if !x_hat.iter().all(|v| v.is_finite()) {
            return self.stop(x_hat, StopReason::BadEstimate);
        }
        let Some(reference) = &self.reference else {
            return self.stop(x_hat, StopReason::NoReference);
        };
        let age = t.saturating_sub(self.fresh_at);
        if age > self.max_age_steps {
            return self.stop(x_hat, StopReason::StaleReference { age_steps: age });
        }
        let r = reference.clone();
        self.nmpc
            .set_reference(|k| Self::reference_at(&r, t + k), |_| SVector::zeros());
        match self.last_solved {
            Some(prev) if prev + 1 == t => self.nmpc.shift_warm_start(),
            _ => {
                let states: Vec<SVector<f64, NX>> = (0..=self.nmpc.horizon())
                    .map(|k| Self::reference_at(&r, t + k))
                    .collect();
                let inputs = vec![SVector::<f64, NU>::zeros(); self.nmpc.horizon()];
                self.nmpc.set_guess(&states, &inputs);
            }
        }
        let report = self.nmpc.solve(x_hat, deadline);
        let u = self.nmpc.inputs()[0];
        // An iteration or time cap still leaves an input inside its bounds from a descent
        // iteration: better than stopping. Infeasible or non-finite solves are not used.
        let usable = matches!(
            report.status,
            SolveStatus::Converged
                | SolveStatus::MaxIterations
                | SolveStatus::TimeLimit
                | SolveStatus::Stalled
        ) && u.iter().all(|v| v.is_finite());
        if !usable {
            self.last_solved = None;
            return self.stop(x_hat, StopReason::SolverFailed(report.status));
        }
        self.last_solved = Some(t);
        Command {
            u,
            stop: None,
            report: Some(report),
        }
    }

    fn stop(&self, x_hat: &SVector<f64, NX>, reason: StopReason) -> Command<NU> {
        Command {
            u: safe_stop(self.nmpc.model(), x_hat, &self.nmpc.config),
            stop: Some(reason),
            report: None,
        }
    }
}

/// The input that brings the robot to rest: zero velocity and turn rate for the unicycle; for
/// the bicycle, the braking that stops it within one step if the bounds allow (and the strongest
/// allowed braking otherwise), wheels straight. A non-finite estimate gets the neutral input.
pub fn safe_stop<const NX: usize, const NU: usize>(
    model: RobotModel,
    x_hat: &SVector<f64, NX>,
    config: &NmpcConfig<NX, NU>,
) -> SVector<f64, NU> {
    let mut u = SVector::<f64, NU>::zeros();
    if let RobotModel::Bicycle { .. } = model {
        let v = x_hat[3];
        if v.is_finite() {
            u[0] = (-v / config.dt_s).clamp(config.u_min[0], config.u_max[0]);
        }
    }
    u.sup(&config.u_min).inf(&config.u_max)
}
