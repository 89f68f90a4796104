//! The controller process: [`ControllerTask`] on the bus. Waits for the planner's reference,
//! then answers each estimate at t with `u_t`, first asking the planner for a new reference and
//! waiting for it when the task says so.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use nrb_bus::msg::StateEstimate;
use nrb_bus::{Bus, BusError, Role, topic};

use crate::task::{ControllerTask, END};
use crate::{Args, announce_within, load_scenario};

/// How often the wait for the first plan looks at its peers.
const SLICE: Duration = Duration::from_millis(100);

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, Role::Controller.name())?;
    let estimates = bus.receiver(topic::ESTIMATE)?;
    let references = bus.receiver(topic::TRAJECTORY)?;
    let input = bus.sender(topic::INPUT)?;
    let requests = bus.sender(topic::REQUEST)?;
    let mut controller = ControllerTask::new(&s, args.replan_deviation)?;
    announce_within(&bus, Role::Controller, args.barrier())?;
    let planner = [Role::Planner, Role::Sim];
    // While the first plan is made: the sim may be gone with the run over (its end marker still
    // on its way through perception), so a lost peer is a lost planner or perception.
    let first = [Role::Planner, Role::Perception];
    // The estimates that come while the first plan is made wait here; the end marker among them
    // means the run ended before it started (the sim found the start terminal), and the plan
    // will not come.
    let mut early: VecDeque<StateEstimate> = VecDeque::new();
    let mut reference = None;
    let receivers: [&dyn nrb_bus::Wakeable; 2] = [&references, &estimates];
    bus.wait_loop(&receivers, SLICE, || -> anyhow::Result<bool> {
        while let Some(e) = estimates.try_recv()? {
            early.push_back(e);
        }
        if early.iter().any(|e| e.t == END) {
            return Ok(false);
        }
        reference = references.try_recv()?;
        if reference.is_some() {
            return Ok(false);
        }
        bus.check_termination()?;
        bus.beat()?;
        let missing = bus.missing(&first)?;
        if !missing.is_empty() {
            // What they sent before they left still counts.
            reference = references.try_recv()?;
            while let Some(e) = estimates.try_recv()? {
                early.push_back(e);
            }
            if reference.is_none() && !early.iter().any(|e| e.t == END) {
                let peers: Vec<&str> = missing.iter().map(|r| r.name()).collect();
                return Err(BusError::PeerLost {
                    process: Role::Controller.name().into(),
                    topic: topic::TRAJECTORY.name.into(),
                    peers: peers.join(", "),
                }
                .into());
            }
            return Ok(false);
        }
        Ok(true)
    })?;
    let Some(reference) = reference else {
        return Ok(());
    };
    controller.set_reference(&reference, 0)?;
    loop {
        let e = match early.pop_front() {
            Some(e) => e,
            None => estimates.recv(&bus, &[Role::Perception])?,
        };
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
