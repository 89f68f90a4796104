//! The controller process: [`ControllerTask`] on the bus. Waits for the planner's reference,
//! then answers each estimate at t with `u_t`, first asking the planner for a new reference and
//! waiting for it when the task says so.

use std::time::Instant;

use nrb_bus::{Bus, Role, topic};

use crate::task::{ControllerTask, END};
use crate::{Args, announce_until_go, load_scenario};

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, Role::Controller.name())?;
    let estimates = bus.receiver(topic::ESTIMATE)?;
    let references = bus.receiver(topic::TRAJECTORY)?;
    let input = bus.sender(topic::INPUT)?;
    let requests = bus.sender(topic::REQUEST)?;
    let mut controller = ControllerTask::new(&s, args.replan_deviation)?;
    announce_until_go(&bus, Role::Controller)?;
    let planner = [Role::Planner, Role::Sim];
    controller.set_reference(&references.recv(&bus, &planner)?, 0)?;
    loop {
        let e = estimates.recv(&bus, &[Role::Perception])?;
        if e.t == END {
            return Ok(());
        }
        if let Some(r) = controller.request(&e) {
            requests.send(&r)?;
            controller.set_reference(&references.recv(&bus, &planner)?, e.t)?;
        }
        let started = Instant::now();
        let mut u = controller.control(&e)?;
        u.solve_ns = started.elapsed().as_nanos() as u64;
        input.send(&u)?;
    }
}
