//! The controller process: the tracking NMPC of `nrb-controller` on the bus. Waits for the
//! planner's reference, then answers each estimate at t with `u_t`.

use std::time::Instant;

use nalgebra::SVector;
use nrb_bus::Bus;
use nrb_bus::msg::{ControlInput, StateEstimate, Trajectory};
use nrb_controller::{NmpcConfig, Terminal, Tracker};
use nrb_core::Scenario;

use crate::{Args, END, announce_until_go, load_scenario, role};

/// `ControlInput::status` of a safe stop (the solver codes are `SolveStatus as u32`, below 100).
pub const SAFE_STOP: u32 = 100;

fn run_sized<const NX: usize>(s: &Scenario, bus: &Bus) -> anyhow::Result<()> {
    let estimates = bus.receiver::<StateEstimate>("perception/estimate")?;
    let references = bus.receiver::<Trajectory>("planner/trajectory")?;
    let input = bus.sender::<ControlInput>("controller/input")?;
    let cfg = NmpcConfig::<NX, 2>::from_scenario(s, &s.tracking, Terminal::Free)?;
    let mut tracker = Tracker::<NX, 2>::new(s.robot(), cfg, s.tracking.horizon, usize::MAX)?;
    announce_until_go(bus, role::CONTROLLER)?;
    let r = references.recv(bus, &["planner", "sim"])?;
    let states: Vec<SVector<f64, NX>> = r.points[..r.len as usize]
        .iter()
        .map(|p| SVector::from_fn(|i, _| p.x[i]))
        .collect();
    if r.found == 1 {
        tracker.set_reference(0, &states, 0);
    }
    loop {
        let e = estimates.recv(bus, &["perception"])?;
        if e.t == END {
            return Ok(());
        }
        let x_hat = SVector::<f64, NX>::from_fn(|i, _| e.mean[i]);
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
    match s.robot().state_dim() {
        3 => run_sized::<3>(&s, &bus),
        _ => run_sized::<4>(&s, &bus),
    }
}
