//! `ControllerTask`: the tracking NMPC of `nrb-controller` as a task. It takes the planner's
//! reference, and for each estimate at t first says whether to ask the planner for a new
//! reference (the estimate strayed from the reference), then gives `u_t`.

use nalgebra::SVector;
use nrb_bus::InputStatus;
use nrb_bus::msg::{ControlInput, MAX_REFERENCE, PlanRequest, StateEstimate, Trajectory};
use nrb_controller::{NmpcConfig, SolveStatus, Terminal, Tracker};
use nrb_core::Scenario;
use nrb_core::math;

use super::{END, TaskError};

/// Steps between two plan requests at least.
pub const REPLAN_COOLDOWN: u64 = 20;

/// The wire status of a solve.
fn input_status(s: SolveStatus) -> InputStatus {
    match s {
        SolveStatus::Converged => InputStatus::Converged,
        SolveStatus::MaxIterations => InputStatus::MaxIterations,
        SolveStatus::TimeLimit => InputStatus::TimeLimit,
        SolveStatus::Infeasible => InputStatus::Infeasible,
        SolveStatus::Stalled => InputStatus::Stalled,
        SolveStatus::NonFinite => InputStatus::NonFinite,
    }
}

#[derive(Debug)]
struct Tracking<const NX: usize> {
    tracker: Tracker<NX, 2>,
    /// The reference being tracked: its first step and its states.
    current: Option<(usize, Vec<SVector<f64, NX>>)>,
}

impl<const NX: usize> Tracking<NX> {
    fn new(s: &Scenario) -> Result<Self, TaskError> {
        let cfg = NmpcConfig::<NX, 2>::from_scenario(s, &s.tracking, Terminal::Free)?;
        Ok(Self {
            tracker: Tracker::new(s.robot(), cfg, s.tracking.horizon, usize::MAX)?,
            current: None,
        })
    }

    fn set_reference(&mut self, r: &Trajectory, now: u64) {
        if r.found != 1 || r.len == 0 {
            return;
        }
        let states: Vec<SVector<f64, NX>> = r.points[..r.len as usize]
            .iter()
            .map(|p| SVector::from_fn(|i, _| p.x[i]))
            .collect();
        let start = r.points[0].step as usize;
        self.tracker.set_reference(start, &states, now as usize);
        self.current = Some((start, states));
    }

    /// How far the estimated position is from the reference of its step.
    fn deviation(&self, e: &StateEstimate) -> Option<f64> {
        let (start, states) = self.current.as_ref()?;
        let k = (e.t as usize).saturating_sub(*start).min(states.len() - 1);
        Some(math::hypot(
            e.mean[0] - states[k][0],
            e.mean[1] - states[k][1],
        ))
    }

    fn control(&mut self, e: &StateEstimate) -> ControlInput {
        let x_hat = SVector::<f64, NX>::from_fn(|i, _| e.mean[i]);
        self.tracker.mark_fresh(e.t as usize);
        let cmd = self.tracker.control(e.t as usize, &x_hat, &mut || false);
        let (status, iterations) = match (cmd.stop, cmd.report) {
            (None, Some(rep)) => (input_status(rep.status), rep.iterations as u32),
            _ => (InputStatus::SafeStop, 0),
        };
        ControlInput {
            t: e.t,
            u: [cmd.u[0], cmd.u[1]],
            status: status.code(),
            iterations,
            solve_ns: 0,
        }
    }
}

#[derive(Debug)]
enum Model {
    // Boxed: the two differ by a few hundred bytes of workspace.
    Unicycle(Box<Tracking<3>>),
    Bicycle(Box<Tracking<4>>),
}

#[derive(Debug)]
pub struct ControllerTask {
    model: Model,
    replan_deviation: Option<f64>,
    last_request: Option<u64>,
    state_dim: usize,
}

impl ControllerTask {
    /// `replan_deviation`: ask for a new reference when the estimated position is farther than
    /// this (metres) from the reference (at most every [`REPLAN_COOLDOWN`] steps); `None`: never.
    pub fn new(s: &Scenario, replan_deviation: Option<f64>) -> Result<Self, TaskError> {
        if let Some(d) = replan_deviation
            && !(d.is_finite() && d > 0.0)
        {
            return Err(TaskError::Config(format!(
                "the replanning deviation must be a positive distance in metres, got {d}"
            )));
        }
        let model = match s.robot().state_dim() {
            3 => Model::Unicycle(Box::new(Tracking::new(s)?)),
            4 => Model::Bicycle(Box::new(Tracking::new(s)?)),
            n => {
                return Err(TaskError::Config(format!(
                    "no tracking controller for a {n}-state robot"
                )));
            }
        };
        Ok(Self {
            model,
            replan_deviation,
            last_request: None,
            state_dim: s.state_dim(),
        })
    }

    /// Tracks `r` from now on (step `now`); a plan that found no path leaves the old reference
    /// (or none, and the controller stops the robot safely).
    pub fn set_reference(&mut self, r: &Trajectory, now: u64) -> Result<(), TaskError> {
        if r.len as usize > MAX_REFERENCE {
            return Err(TaskError::Mismatch {
                role: "controller",
                message: format!(
                    "a reference of {} points; a message holds at most {MAX_REFERENCE}",
                    r.len
                ),
            });
        }
        match &mut self.model {
            Model::Unicycle(c) => c.set_reference(r, now),
            Model::Bicycle(c) => c.set_reference(r, now),
        }
        Ok(())
    }

    /// A plan request from `e` when the estimate is farther than the replanning deviation from
    /// the reference of its step; the runner then gives the planner's answer to
    /// [`Self::set_reference`] before [`Self::control`] (the loop waits for it, so the run does
    /// not depend on how long planning takes).
    pub fn request(&mut self, e: &StateEstimate) -> Option<PlanRequest> {
        let limit = self.replan_deviation?;
        if e.t == END || self.last_request.is_some_and(|l| e.t < l + REPLAN_COOLDOWN) {
            return None;
        }
        let d = match &self.model {
            Model::Unicycle(c) => c.deviation(e),
            Model::Bicycle(c) => c.deviation(e),
        }?;
        if d <= limit {
            return None;
        }
        self.last_request = Some(e.t);
        Some(PlanRequest {
            t: e.t,
            len: e.len,
            _reserved: 0,
            mean: e.mean,
            covariance: e.covariance,
        })
    }

    /// `u_t` for the estimate at t (`solve_ns` is left to the runner, which owns the clock).
    pub fn control(&mut self, e: &StateEstimate) -> Result<ControlInput, TaskError> {
        if e.len as usize != self.state_dim {
            return Err(TaskError::Mismatch {
                role: "controller",
                message: format!(
                    "an estimate of {} states for a {}-state scenario",
                    e.len, self.state_dim
                ),
            });
        }
        Ok(match &mut self.model {
            Model::Unicycle(c) => c.control(e),
            Model::Bicycle(c) => c.control(e),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reference_longer_than_a_message_holds_is_refused() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/fixtures/plan_small.toml"
        );
        let s = crate::load_scenario(std::path::Path::new(path)).unwrap();
        let mut c = ControllerTask::new(&s, None).unwrap();
        let mut r = Trajectory::empty(true, 1.0);
        r.len = MAX_REFERENCE as u32 + 1;
        assert!(matches!(
            c.set_reference(&r, 0),
            Err(TaskError::Mismatch { .. })
        ));
        r.len = 1;
        c.set_reference(&r, 0).unwrap();
    }
}
