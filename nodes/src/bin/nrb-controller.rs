//! The controller process: the tracking NMPC of `nrb-controller` on the bus. Waits for the
//! planner's reference, then answers each estimate at t with `u_t`.

use anyhow::Context;
use clap::Parser;
use nalgebra::SVector;
use nrb_bus::Bus;
use nrb_bus::msg::{ControlInput, StateEstimate, Trajectory};
use nrb_controller::{NmpcConfig, Terminal, Tracker};
use nrb_core::Scenario;
use nrb_nodes::{Args, END, PEER_TIMEOUT, announce_until_go, load_scenario, role};

fn run<const NX: usize>(s: &Scenario, bus: &Bus) -> anyhow::Result<()> {
    let estimates = bus.receiver::<StateEstimate>("perception/estimate")?;
    let references = bus.receiver::<Trajectory>("planner/trajectory")?;
    let input = bus.sender::<ControlInput>("controller/input")?;
    let cfg = NmpcConfig::<NX, 2>::from_scenario(s, &s.tracking, Terminal::Free)?;
    let mut tracker = Tracker::<NX, 2>::new(s.robot(), cfg, s.tracking.horizon, usize::MAX)?;
    announce_until_go(bus, role::CONTROLLER)?;
    let r = references
        .recv_timeout(PEER_TIMEOUT)?
        .context("the planner sent no reference")?;
    let states: Vec<SVector<f64, NX>> = r.points[..r.len as usize]
        .iter()
        .map(|p| SVector::from_fn(|i, _| p.x[i]))
        .collect();
    if r.found == 1 {
        tracker.set_reference(0, &states, 0);
    }
    loop {
        let e = estimates
            .recv_timeout(PEER_TIMEOUT)?
            .context("perception sent no estimate")?;
        if e.t == END {
            return Ok(());
        }
        let x_hat = SVector::<f64, NX>::from_fn(|i, _| e.mean[i]);
        tracker.mark_fresh(e.t as usize);
        let cmd = tracker.control(e.t as usize, &x_hat, &mut || false);
        let (status, iterations) = match (cmd.stop, cmd.report) {
            (Some(_), _) => (100, 0),
            (None, Some(rep)) => (rep.status as u32, rep.iterations as u32),
            (None, None) => (0, 0),
        };
        input.send(&ControlInput {
            t: e.t,
            u: [cmd.u[0], cmd.u[1]],
            status,
            iterations,
            solve_ns: 0,
        })?;
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, "controller")?;
    match s.robot().state_dim() {
        3 => run::<3>(&s, &bus),
        _ => run::<4>(&s, &bus),
    }
}
