//! The in-process runner: every task of the loop in one thread, in the order the processes run
//! them (README, "Timing"), handing each message to an observer as it is produced. The Monte
//! Carlo runs thousands of these in parallel; the tests compare them with `nrb run` bit for bit.

use std::time::Instant;

use nrb_bus::Message;
use nrb_bus::msg::Trajectory;
use nrb_core::Scenario;
use nrb_sim::Outcome;

use crate::task::{ControllerTask, Estimator, PerceptionTask, PlannerTask, SimTask, TaskError};

/// What a mission is run with, beside the scenario.
#[derive(Debug, Clone, Copy)]
pub struct Config {
    /// The sim's noise seed.
    pub seed: u64,
    pub estimator: Estimator,
    /// The controller's replanning threshold (metres); `None`: never replan.
    pub replan_deviation: Option<f64>,
    /// Planner iterations (default: the scenario's).
    pub iterations: Option<usize>,
}

impl Config {
    /// The scenario's seed, the UKF, no replanning, the scenario's iterations.
    pub fn of(s: &Scenario) -> Self {
        Self {
            seed: s.sim.seed,
            estimator: Estimator::Ukf,
            replan_deviation: None,
            iterations: None,
        }
    }
}

/// How a mission ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct End {
    pub outcome: Outcome,
    /// Inputs applied.
    pub steps: u64,
    /// The clearance before the first step (the events carry it after each step).
    pub initial_clearance: f64,
    /// The robot's true position at the end (the last truth is of the step before).
    pub final_position: [f64; 2],
}

/// Runs one mission: plans from the start unless `reference` is given, then the closed loop to
/// its end, replanning on the controller's requests. `observe` sees every message the processes
/// would publish, in the order they depend on each other (the planner's progress messages are
/// left out: they depend on the clock). The end markers are not sent.
pub fn run(
    s: &Scenario,
    c: &Config,
    reference: Option<&Trajectory>,
    observe: &mut dyn FnMut(&Message),
) -> Result<End, TaskError> {
    // Built on first use: a mission given its reference and never replanning needs none.
    let mut planner: Option<PlannerTask> = None;
    let mut sim = SimTask::new(s, c.seed);
    let mut perception = PerceptionTask::new(s, c.estimator)?;
    let mut controller = ControllerTask::new(s, c.replan_deviation)?;
    let end = |sim: &SimTask| End {
        outcome: sim.outcome(),
        steps: sim.step_index(),
        initial_clearance: sim.initial_clearance(),
        final_position: sim.position(),
    };
    if let Some(e) = sim.start_event() {
        // Over before it starts: nothing to plan or to track.
        observe(&Message::Event(e));
        return Ok(end(&sim));
    }
    match reference {
        Some(r) => controller.set_reference(r, 0)?,
        None => {
            let plan = planner
                .get_or_insert_with(|| PlannerTask::new(s, c.iterations))
                .plan(None, &mut |_, _, _| false)?;
            let r = plan.trajectory()?;
            observe(&Message::Tree(plan.tree()));
            controller.set_reference(&r, 0)?;
            observe(&Message::Trajectory(r));
        }
    }
    let mut last_input = None;
    while !sim.done() {
        let (truth, m) = sim.observe();
        observe(&Message::Truth(truth));
        observe(&Message::Measurement(m));
        let u = last_input.as_ref().filter(|_| perception.needs_input(&m));
        let e = perception.step(&m, u)?;
        observe(&Message::Estimate(e));
        if let Some(request) = controller.request(&e) {
            observe(&Message::Request(request));
            let plan = planner
                .get_or_insert_with(|| PlannerTask::new(s, c.iterations))
                .plan(Some(&request), &mut |_, _, _| false)?;
            let r = plan.trajectory()?;
            observe(&Message::Tree(plan.tree()));
            controller.set_reference(&r, e.t)?;
            observe(&Message::Trajectory(r));
        }
        let started = Instant::now();
        let mut u = controller.control(&e)?;
        u.solve_ns = started.elapsed().as_nanos() as u64;
        observe(&Message::Input(u));
        observe(&Message::Event(sim.step(&u)?));
        last_input = Some(u);
    }
    Ok(end(&sim))
}
