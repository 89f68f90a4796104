//! The sim process: [`SimTask`] on the bus. Publishes the truth and `y_t`, waits for `u_t`,
//! steps and publishes the step's event; coordinates the start barrier and the end of the run.

use std::time::{Duration, Instant};

use nrb_bus::{Bus, Role, topic};

use crate::task::SimTask;
use crate::{Args, load_scenario, parse_roles, wait_for_participants_within};

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, Role::Sim.name())?;
    let measurement = bus.sender(topic::MEASUREMENT)?;
    let truth = bus.sender(topic::TRUTH)?;
    let event = bus.sender(topic::EVENT)?;
    let input = bus.receiver(topic::INPUT)?;
    wait_for_participants_within(&bus, &parse_roles(&args.expect)?, args.barrier())?;

    let mut sim = SimTask::new(&s, args.seed(&s));
    if let Some(e) = sim.start_event() {
        event.send(&e)?;
    }
    let start = Instant::now();
    let dt = Duration::from_secs_f64(s.model.dt_s);
    while !sim.done() {
        if args.realtime {
            // Pacing, not polling: the step is due at t·dt after the start.
            let due = dt * sim.step_index() as u32;
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        bus.beat()?;
        let (tr, m) = sim.observe();
        truth.send(&tr)?;
        measurement.send(&m)?;
        // On a failure the others notice that the sim is gone and say so themselves.
        let u = input.recv(&bus, &[Role::Controller])?;
        event.send(&sim.step(&u)?)?;
    }
    measurement.send(&SimTask::end())?;
    crate::say!("sim: {:?} after {} steps", sim.outcome(), sim.step_index());
    Ok(())
}
