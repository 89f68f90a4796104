//! The planner process: [`PlannerTask`] on the bus. Plans from the scenario's start, publishes
//! the tree and the reference, then answers plan requests until the sim ends the run. While it
//! plans it publishes its progress and heartbeat, watches for a lost sim, and keeps the time
//! budget, all from the planner's callback.

use std::time::{Duration, Instant};

use nrb_bus::msg::{PlanProgress, PlanRequest, SimEvent};
use nrb_bus::{Bus, BusError, Receiver, Role, Sender, topic};

use crate::task::{Plan, PlannerTask};
use crate::{Args, announce_within, load_scenario};

const PROGRESS_PERIOD: Duration = Duration::from_millis(100);

fn sim_lost(topic: &str) -> BusError {
    BusError::PeerLost {
        process: Role::Planner.name().into(),
        topic: topic.into(),
        peers: Role::Sim.name().into(),
    }
}

/// Whether the sim's event ends the run.
fn terminal(e: &SimEvent) -> bool {
    e.kind().is_none_or(|k| k.is_terminal())
}

/// One planning round, publishing progress and heartbeats; stops early on the time budget, a
/// lost sim or a stop request. `None` when the run ended while it planned (the sim found the
/// start already terminal: outside the world, in collision): there is nothing left to plan for.
fn plan_once(
    planner: &PlannerTask,
    request: Option<&PlanRequest>,
    budget_s: Option<f64>,
    bus: &Bus,
    progress: &Sender<PlanProgress>,
    events: &Receiver<SimEvent>,
) -> anyhow::Result<Option<Plan>> {
    let started = Instant::now();
    let mut last = Instant::now();
    let mut failure: Option<BusError> = None;
    let mut over = false;
    let mut plan = planner.plan(request, &mut |iterations, nodes, goal_nodes| {
        if budget_s.is_some_and(|b| started.elapsed().as_secs_f64() >= b) {
            return true;
        }
        if last.elapsed() < PROGRESS_PERIOD {
            return false;
        }
        last = Instant::now();
        // The planner is busy for seconds: it must notice the end of the run (a terminal event,
        // or a sim that is gone) itself.
        loop {
            match events.try_recv() {
                Ok(Some(e)) if terminal(&e) => {
                    over = true;
                    return true;
                }
                Ok(Some(_)) => {}
                Ok(None) => break,
                Err(e) => {
                    failure = Some(e);
                    return true;
                }
            }
        }
        let sent = bus
            .missing(&[Role::Sim])
            .and_then(|m| {
                // The terminal event may have come just before the sim left.
                match events.try_recv()? {
                    Some(e) if terminal(&e) => {
                        over = true;
                        Ok(())
                    }
                    _ if m.is_empty() => Ok(()),
                    _ => Err(sim_lost(topic::PROGRESS.name)),
                }
            })
            .and_then(|()| bus.beat())
            .and_then(|()| {
                progress.send(&PlanProgress {
                    iterations: iterations as u32,
                    nodes: nodes as u32,
                    goal_nodes: goal_nodes as u32,
                    done: 0,
                    best_cost: f64::NAN,
                    elapsed_ns: started.elapsed().as_nanos() as u64,
                    reference_steps: 0,
                    _reserved: 0,
                })
            });
        match sent {
            Ok(_) => over,
            Err(e) => {
                failure = Some(e);
                true
            }
        }
    })?;
    if let Some(e) = failure {
        return Err(e.into());
    }
    if over {
        crate::say!("planner: the run ended while planning");
        return Ok(None);
    }
    plan.report.plan_seconds = started.elapsed().as_secs_f64();
    progress.send(&plan.progress(started.elapsed().as_nanos() as u64))?;
    Ok(Some(plan))
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, Role::Planner.name())?;
    let reference = bus.sender(topic::TRAJECTORY)?;
    let tree = bus.sender(topic::TREE)?;
    let progress = bus.sender(topic::PROGRESS)?;
    let events = bus.receiver(topic::EVENT)?;
    let requests = bus.receiver(topic::REQUEST)?;
    let planner = PlannerTask::new(&s, args.iterations);
    announce_within(&bus, Role::Planner, args.barrier())?;
    let budget = s.planner.time_budget_s;
    let publish = |plan: &Plan| -> anyhow::Result<()> {
        tree.send(&plan.tree())?;
        let msg = plan.trajectory()?;
        reference.send(&msg)?;
        crate::say!(
            "planner: {} from step {} ({} nodes, {} reference steps, {:.2} s)",
            plan.report.status,
            plan.start_step,
            plan.report.nodes,
            msg.len,
            plan.report.plan_seconds
        );
        Ok(())
    };
    let Some(plan) = plan_once(&planner, None, budget, &bus, &progress, &events)? else {
        return Ok(());
    };
    publish(&plan)?;
    // Until the run ends (a terminal event from the sim), answering plan requests.
    let mut last_check = Instant::now();
    let receivers: [&dyn nrb_bus::Wakeable; 2] = [&events, &requests];
    bus.wait_loop(
        &receivers,
        Duration::from_millis(100),
        || -> anyhow::Result<bool> {
            while let Some(r) = requests.try_recv()? {
                match plan_once(&planner, Some(&r), budget, &bus, &progress, &events)? {
                    Some(plan) => publish(&plan)?,
                    None => return Ok(false),
                }
            }
            while let Some(e) = events.try_recv()? {
                if terminal(&e) {
                    return Ok(false);
                }
            }
            bus.check_termination()?;
            bus.beat()?;
            if last_check.elapsed() >= Duration::from_millis(100) {
                last_check = Instant::now();
                if !bus.missing(&[Role::Sim])?.is_empty() {
                    // The terminal event may have come just before the sim left.
                    while let Some(e) = events.try_recv()? {
                        if terminal(&e) {
                            return Ok(false);
                        }
                    }
                    return Err(sim_lost(topic::EVENT.name).into());
                }
            }
            Ok(true)
        },
    )
}
