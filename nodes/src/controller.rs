//! The controller process: the tracking NMPC of `nrb-controller` on the bus. Waits for the
//! planner's reference, then answers each estimate at t with `u_t`.

use std::time::Instant;

use nalgebra::SVector;
use nrb_bus::Bus;
use nrb_bus::msg::{ControlInput, PlanRequest, StateEstimate, Trajectory};
use nrb_controller::{NmpcConfig, Terminal, Tracker};
use nrb_core::Scenario;

use crate::{Args, END, announce_until_go, load_scenario, role};

/// `ControlInput::status` of a safe stop (the solver codes are `SolveStatus as u32`, below 100).
pub const SAFE_STOP: u32 = 100;

/// Steps between two plan requests at least.
const REPLAN_COOLDOWN: u64 = 20;

/// The reference states of a trajectory message and the step it starts at, or `None` if the
/// planner found no path.
fn reference_of<const NX: usize>(r: &Trajectory) -> Option<(usize, Vec<SVector<f64, NX>>)> {
    if r.found != 1 || r.len == 0 {
        return None;
    }
    let states = r.points[..r.len as usize]
        .iter()
        .map(|p| SVector::from_fn(|i, _| p.x[i]))
        .collect();
    Some((r.points[0].step as usize, states))
}

fn run_sized<const NX: usize>(s: &Scenario, bus: &Bus, args: &Args) -> anyhow::Result<()> {
    let estimates = bus.receiver::<StateEstimate>("perception/estimate")?;
    let references = bus.receiver::<Trajectory>("planner/trajectory")?;
    let input = bus.sender::<ControlInput>("controller/input")?;
    let requests = bus.sender::<PlanRequest>("planner/request")?;
    let cfg = NmpcConfig::<NX, 2>::from_scenario(s, &s.tracking, Terminal::Free)?;
    let mut tracker = Tracker::<NX, 2>::new(s.robot(), cfg, s.tracking.horizon, usize::MAX)?;
    announce_until_go(bus, role::CONTROLLER)?;
    let first = references.recv(bus, &["planner", "sim"])?;
    let mut current = reference_of::<NX>(&first);
    if let Some((start, states)) = &current {
        tracker.set_reference(*start, states, 0);
    }
    let mut last_request: Option<u64> = None;
    loop {
        let e = estimates.recv(bus, &["perception"])?;
        if e.t == END {
            return Ok(());
        }
        let x_hat = SVector::<f64, NX>::from_fn(|i, _| e.mean[i]);
        // Replanning: when the estimate is farther than the threshold from the reference of this
        // step, ask the planner for a new reference from here and wait for it (so that the run
        // stays the same for the same seed, however long planning takes).
        if let (Some(limit), Some((start, states))) = (args.replan_deviation, &current)
            && last_request.is_none_or(|l| e.t >= l + REPLAN_COOLDOWN)
        {
            let k = (e.t as usize).saturating_sub(*start).min(states.len() - 1);
            let d = (x_hat[0] - states[k][0]).hypot(x_hat[1] - states[k][1]);
            if d > limit {
                requests.send(&PlanRequest {
                    t: e.t,
                    len: e.len,
                    _reserved: 0,
                    mean: e.mean,
                    covariance: e.covariance,
                })?;
                last_request = Some(e.t);
                let r = references.recv(bus, &["planner", "sim"])?;
                if let Some((start, states)) = reference_of::<NX>(&r) {
                    tracker.set_reference(start, &states, e.t as usize);
                    current = Some((start, states));
                }
            }
        }
        tracker.mark_fresh(e.t as usize);
        let started = Instant::now();
        let cmd = tracker.control(e.t as usize, &x_hat, &mut || false);
        let solve_ns = started.elapsed().as_nanos() as u64;
        let (status, iterations) = match (cmd.stop, cmd.report) {
            (Some(_), _) => (SAFE_STOP, 0),
            (None, Some(rep)) => (rep.status as u32, rep.iterations as u32),
            (None, None) => (0, 0),
        };
        input.send(&ControlInput {
            t: e.t,
            u: [cmd.u[0], cmd.u[1]],
            status,
            iterations,
            solve_ns,
        })?;
    }
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, "controller")?;
    if let Some(d) = args.replan_deviation
        && !(d.is_finite() && d > 0.0)
    {
        anyhow::bail!("--replan-deviation must be a positive distance in metres, got {d}");
    }
    match s.robot().state_dim() {
        3 => run_sized::<3>(&s, &bus, args),
        _ => run_sized::<4>(&s, &bus, args),
    }
}
