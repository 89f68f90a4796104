//! The perception process: [`PerceptionTask`] on the bus. For each `y_t` it waits for `u_{t−1}`
//! when the task needs it, steps, and publishes the estimate at t (the end marker too).

use nrb_bus::{Bus, Role, topic};

use crate::task::{END, Estimator, PerceptionTask};
use crate::{Args, announce_within, load_scenario};

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, Role::Perception.name())?;
    let measurement = bus.receiver(topic::MEASUREMENT)?;
    let input = bus.receiver(topic::INPUT)?;
    let estimate = bus.sender(topic::ESTIMATE)?;
    let mut perception = PerceptionTask::new(&s, Estimator::Ukf)?;
    announce_within(&bus, Role::Perception, args.barrier())?;
    loop {
        let m = measurement.recv(&bus, &[Role::Sim])?;
        let u = if perception.needs_input(&m) {
            Some(input.recv(&bus, &[Role::Controller, Role::Sim])?)
        } else {
            None
        };
        estimate.send(&perception.step(&m, u.as_ref())?)?;
        if m.t == END {
            return Ok(());
        }
    }
}
