//! The planner process: NRB-RRT* from the scenario's start distribution, then the tree and the
//! reference trajectory to the cheapest goal node on the bus; stays until the sim ends the run.
//! While it plans it publishes its progress and its heartbeat from the planner's callback.

use std::time::{Duration, Instant};

use nalgebra::{DMatrix, DVector};
use nrb_bus::msg::{
    MAX_REFERENCE, MAX_TREE, PlanProgress, PlanRequest, ReferencePoint, SimEvent, Trajectory, Tree,
    TreeNode,
};
use nrb_bus::{Bus, BusError};
use nrb_core::Scenario;
use nrb_planner::{PlanOptions, PlanReport, plan_scenario};

use crate::{Args, announce_until_go, load_scenario, role};

const PROGRESS_PERIOD: Duration = Duration::from_millis(100);

/// The reference message of a plan (robot part of the means, position covariances, inputs).
pub fn trajectory_msg(report: &PlanReport, robot_dim: usize, start_step: u64) -> Box<Trajectory> {
    let mut msg = Trajectory::empty(report.status == "found", report.cost.unwrap_or(f64::NAN));
    for (k, p) in report.trajectory.iter().take(MAX_REFERENCE).enumerate() {
        let mut x = [0.0; 4];
        x[..robot_dim].copy_from_slice(&p.mean[..robot_dim]);
        let c = &p.covariance;
        msg.points[k] = ReferencePoint {
            step: start_step + p.step as u64,
            x,
            u: p.input.unwrap_or([0.0; 2]),
            p_xy: [c[0][0], c[0][1], c[1][0], c[1][1]],
        };
        msg.len = k as u32 + 1;
    }
    msg
}

/// The tree message of a plan (capped at `MAX_TREE` nodes, flagged then).
pub fn tree_msg(report: &PlanReport, robot_dim: usize) -> Box<Tree> {
    let mut msg = Box::new(Tree {
        len: 0,
        iterations: report.iterations as u32,
        goal_nodes: report.goal_nodes as u32,
        truncated: u32::from(report.tree.len() > MAX_TREE),
        nodes: [TreeNode {
            parent: -1,
            in_goal: 0,
            cost: 0.0,
            x: [0.0; 4],
        }; MAX_TREE],
    });
    for (k, n) in report.tree.iter().take(MAX_TREE).enumerate() {
        let mut x = [0.0; 4];
        x[..robot_dim].copy_from_slice(&n.mean[..robot_dim]);
        msg.nodes[k] = TreeNode {
            parent: n.parent.map_or(-1, |p| p as i32),
            in_goal: u32::from(n.in_goal),
            cost: n.cost,
            x,
        };
        msg.len = k as u32 + 1;
    }
    msg
}

/// The scenario as seen from a request at step `t`: the start is the requested estimate, and the
/// untracked obstacles are where their constant velocity has taken them (tracked ones are in the
/// estimate).
pub fn scenario_at(s: &Scenario, r: &PlanRequest) -> anyhow::Result<Scenario> {
    let n = s.state_dim();
    if r.len as usize != n {
        anyhow::bail!(
            "a plan request with {} states for a {n}-state scenario",
            r.len
        );
    }
    let mut out = s.clone();
    out.start.mean = DVector::from_column_slice(&r.mean[..n]);
    out.start.covariance = DMatrix::from_row_slice(n, n, &r.covariance[..n * n]);
    let elapsed = r.t as f64 * s.model.dt_s;
    for o in out.obstacles.iter_mut().filter(|o| o.tracked.is_none()) {
        let d = o.predicted_offset(elapsed);
        o.polygon = o.polygon.translated(d);
        o.inflated = o.inflated.translated(d);
    }
    Ok(out)
}

/// Plans on `s`, publishing progress and heartbeats; stops early on the time budget, a lost sim
/// or a stop request.
fn plan_once(
    s: &Scenario,
    args: &Args,
    bus: &Bus,
    progress: &nrb_bus::Sender<PlanProgress>,
) -> anyhow::Result<PlanReport> {
    let options = PlanOptions {
        iterations: args.iterations.unwrap_or(s.planner.iterations),
        seed: s.planner.seed,
        check: s.planner.check,
        threads: 2,
        goal_nodes: s.planner.goal_nodes,
    };
    let started = Instant::now();
    let mut last = Instant::now();
    let mut failure: Option<BusError> = None;
    let budget = s.planner.time_budget_s;
    let mut report = plan_scenario(s, options, &mut |iterations, nodes, goal_nodes| {
        if budget.is_some_and(|b| started.elapsed().as_secs_f64() >= b) {
            return true;
        }
        if last.elapsed() < PROGRESS_PERIOD {
            return false;
        }
        last = Instant::now();
        // The planner is busy for seconds: it must notice a lost sim (the run is over) itself.
        let sim_alive = bus.missing(&["sim"]).and_then(|m| {
            if m.is_empty() {
                Ok(())
            } else {
                Err(BusError::PeerLost {
                    process: "planner".into(),
                    topic: "planner/progress".into(),
                    peers: "sim".into(),
                })
            }
        });
        let sent = sim_alive.and_then(|()| bus.beat()).and_then(|()| {
            progress.send(&PlanProgress {
                iterations: iterations as u32,
                nodes: nodes as u32,
                goal_nodes: goal_nodes as u32,
                done: 0,
                best_cost: f64::NAN,
                elapsed_ns: started.elapsed().as_nanos() as u64,
            })
        });
        match sent {
            Ok(_) => false,
            Err(e) => {
                failure = Some(e);
                true
            }
        }
    })?;
    if let Some(e) = failure {
        return Err(e.into());
    }
    report.plan_seconds = started.elapsed().as_secs_f64();
    progress.send(&PlanProgress {
        iterations: report.iterations as u32,
        nodes: report.nodes as u32,
        goal_nodes: report.goal_nodes as u32,
        done: 1,
        best_cost: report.cost.unwrap_or(f64::NAN),
        elapsed_ns: started.elapsed().as_nanos() as u64,
    })?;
    Ok(report)
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, "planner")?;
    let reference = bus.sender::<Trajectory>("planner/trajectory")?;
    let tree = bus.sender::<Tree>("planner/tree")?;
    let progress = bus.sender::<PlanProgress>("planner/progress")?;
    let events = bus.receiver::<SimEvent>("sim/event")?;
    let requests = bus.receiver::<PlanRequest>("planner/request")?;
    announce_until_go(&bus, role::PLANNER)?;
    let n = s.model.robot_dim();
    let publish = |report: &PlanReport, start_step: u64| -> anyhow::Result<()> {
        tree.send(&tree_msg(report, n))?;
        let msg = trajectory_msg(report, n, start_step);
        reference.send(&msg)?;
        eprintln!(
            "planner: {} from step {start_step} ({} nodes, {} reference steps, {:.2} s)",
            report.status, report.nodes, msg.len, report.plan_seconds
        );
        Ok(())
    };
    publish(&plan_once(&s, args, &bus, &progress)?, 0)?;
    // Until the run ends (a terminal event from the sim), answering plan requests.
    let mut last_check = Instant::now();
    let receivers: [&dyn nrb_bus::Wakeable; 2] = [&events, &requests];
    bus.wait_loop(
        &receivers,
        Duration::from_millis(100),
        || -> anyhow::Result<bool> {
            while let Some(r) = requests.try_recv()? {
                let here = scenario_at(&s, &r)?;
                publish(&plan_once(&here, args, &bus, &progress)?, r.t)?;
            }
            while let Some(e) = events.try_recv()? {
                if e.kind != 0 {
                    return Ok(false);
                }
            }
            bus.check_termination()?;
            bus.beat()?;
            if last_check.elapsed() >= Duration::from_millis(100) {
                last_check = Instant::now();
                if !bus.missing(&["sim"])?.is_empty() {
                    // The terminal event may have come just before the sim left.
                    while let Some(e) = events.try_recv()? {
                        if e.kind != 0 {
                            return Ok(false);
                        }
                    }
                    return Err(BusError::PeerLost {
                        process: "planner".into(),
                        topic: "sim/event".into(),
                        peers: "sim".into(),
                    }
                    .into());
                }
            }
            Ok(true)
        },
    )
}
