//! The planner process: NRB-RRT* from the scenario's start distribution, then the reference
//! trajectory to the cheapest goal node on the bus; stays until the sim ends the run.

use std::time::Duration;

use clap::Parser;
use nrb_bus::Bus;
use nrb_bus::msg::{MAX_REFERENCE, ReferencePoint, SimEvent, Trajectory};
use nrb_nodes::{Args, announce_until_go, load_scenario, role};
use nrb_planner::{PlanOptions, plan_scenario};

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, "planner")?;
    let reference = bus.sender::<Trajectory>("planner/trajectory")?;
    let events = bus.receiver::<SimEvent>("sim/event")?;
    announce_until_go(&bus, role::PLANNER)?;
    let options = PlanOptions {
        iterations: args.iterations.unwrap_or(s.planner.iterations),
        seed: s.planner.seed,
        check: s.planner.check,
        threads: 2,
        goal_nodes: s.planner.goal_nodes,
    };
    let report = plan_scenario(&s, options, &mut |_, _, _| false)?;
    let mut msg = Box::new(Trajectory {
        len: 0,
        found: u32::from(report.status == "found"),
        cost: report.cost.unwrap_or(f64::NAN),
        points: [ReferencePoint {
            step: 0,
            x: [0.0; 4],
            u: [0.0; 2],
        }; MAX_REFERENCE],
    });
    for (k, p) in report.trajectory.iter().take(MAX_REFERENCE).enumerate() {
        let n = s.model.robot_dim();
        let mut x = [0.0; 4];
        x[..n].copy_from_slice(&p.mean[..n]);
        msg.points[k] = ReferencePoint {
            step: p.step as u64,
            x,
            u: p.input.unwrap_or([0.0; 2]),
        };
        msg.len = k as u32 + 1;
    }
    reference.send(&msg)?;
    eprintln!(
        "planner: {} ({} nodes, {} reference steps)",
        report.status, report.nodes, msg.len
    );
    // Until the run ends (a terminal event), or an hour.
    for _ in 0..3600 {
        if let Some(e) = events.recv_timeout(Duration::from_secs(1))?
            && e.kind != 0
        {
            return Ok(());
        }
    }
    Ok(())
}
