//! `SimTask`: the plant of `nrb-sim` as a task. Each step it gives the truth and the measurement
//! of the current step, then takes `u_t`, applies it and gives the step's event.

use nrb_bus::EventKind;
use nrb_bus::msg::{ControlInput, MAX_OUTPUTS, MAX_STATE, Measurement, SimEvent, Truth};
use nrb_core::Scenario;
use nrb_sim::{Outcome, Plant};

use super::{END, TaskError};

/// The event kind of an outcome.
pub fn event_kind(o: Outcome) -> EventKind {
    match o {
        Outcome::Running => EventKind::Running,
        Outcome::Collision { .. } => EventKind::Collision,
        Outcome::LeftWorld => EventKind::LeftWorld,
        Outcome::GoalReached => EventKind::GoalReached,
        Outcome::Timeout => EventKind::Timeout,
    }
}

/// The event of an outcome at step `t`.
fn event(t: u64, o: Outcome, clearance: f64) -> SimEvent {
    SimEvent {
        t,
        kind: event_kind(o).code(),
        obstacle: match o {
            Outcome::Collision { obstacle } => obstacle as i32,
            _ => -1,
        },
        clearance,
    }
}

#[derive(Debug)]
pub struct SimTask {
    plant: Plant,
    y: Vec<f64>,
    outcome: Outcome,
    initial_clearance: f64,
}

impl SimTask {
    /// The plant at the scenario's start, its noise seeded by `seed`.
    pub fn new(s: &Scenario, seed: u64) -> Self {
        let plant = Plant::new(s, seed);
        Self {
            y: vec![0.0; plant.output_dim()],
            outcome: plant.outcome(),
            initial_clearance: plant.clearance(),
            plant,
        }
    }

    /// Whether the run has ended (collision, left the world, goal, timeout).
    pub fn done(&self) -> bool {
        self.outcome.is_terminal()
    }

    pub fn outcome(&self) -> Outcome {
        self.outcome
    }

    /// The current step (inputs applied so far).
    pub fn step_index(&self) -> u64 {
        self.plant.step_index() as u64
    }

    /// The robot's true position now.
    pub fn position(&self) -> [f64; 2] {
        [self.plant.state()[0], self.plant.state()[1]]
    }

    /// The clearance at the start, before any step (the events carry it after each step).
    pub fn initial_clearance(&self) -> f64 {
        self.initial_clearance
    }

    /// The event of step 0 when the run is over before it starts (the start drawn outside the
    /// world or inside an obstacle): every runner sends it, so that the other roles learn that
    /// no step will come.
    pub fn start_event(&self) -> Option<SimEvent> {
        self.done()
            .then(|| event(0, self.outcome, self.initial_clearance))
    }

    /// The truth and the measurement `y_t` of the current step. Draws the measurement noise:
    /// call once per step.
    pub fn observe(&mut self) -> (Truth, Measurement) {
        let t = self.step_index();
        self.plant.measure(&mut self.y);
        let z = self.plant.state();
        let mut truth = Truth {
            t,
            len: z.len() as u32,
            _reserved: 0,
            z: [0.0; MAX_STATE],
        };
        truth.z[..z.len()].copy_from_slice(z);
        let mut m = Measurement {
            t,
            len: self.y.len() as u32,
            _reserved: 0,
            y: [0.0; MAX_OUTPUTS],
        };
        m.y[..self.y.len()].copy_from_slice(&self.y);
        (truth, m)
    }

    /// Applies `u_t` and gives the event of step t + 1.
    pub fn step(&mut self, u: &ControlInput) -> Result<SimEvent, TaskError> {
        let t = self.step_index();
        if u.t != t {
            return Err(TaskError::OutOfOrder {
                role: "sim",
                message: format!("input for step {} while the sim is at step {t}", u.t),
            });
        }
        self.outcome = self.plant.apply(&u.u)?;
        Ok(event(t + 1, self.outcome, self.plant.clearance()))
    }

    /// The measurement that ends the run.
    pub fn end() -> Measurement {
        Measurement {
            t: END,
            len: 0,
            _reserved: 0,
            y: [0.0; MAX_OUTPUTS],
        }
    }
}
