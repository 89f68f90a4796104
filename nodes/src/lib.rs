//! `nrb-nodes`: the stack's processes as library functions (`sim`, `perception`, `planner`,
//! `controller`, `recorder`), their shared command line, and the start barrier. Each process is a
//! thin shell: receive, convert, step the library, convert, publish. The binaries in `src/bin/`
//! and the hidden `nrb node ROLE` subcommand both call these functions.
//!
//! The loop runs in lockstep on the simulated clock (README, "Timing"): the sim publishes `y_t`,
//! perception publishes the estimate at `t`, the controller publishes `u_t`, the sim steps. Start:
//! every process creates all its ports, then announces itself on `ready` until the sim, which
//! waits for every expected participant, says `go`; nothing is sent before every receiver exists.
//! End: the sim sends a measurement with `t = END`, which perception forwards as an estimate.
//! A process waits for a message only while the processes that publish it are alive
//! (`Receiver::recv`), so a killed peer is noticed within a fraction of a second.

pub mod bridge;
pub mod controller;
pub mod mission;
pub mod observe;
pub mod perception;
pub mod planner;
pub mod playback;
pub mod recorder;
pub mod scene;
pub mod sim;
pub mod wire;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Parser;
use nrb_bus::msg::{Heartbeat, role_code};
use nrb_bus::{Bus, BusError};
use nrb_core::Scenario;

/// The step index that ends a run.
pub const END: u64 = u64::MAX;

/// How long the barrier waits for every participant.
const BARRIER_TIMEOUT: Duration = Duration::from_secs(60);

/// How many times the sim says `go`.
const GO_REPEATS: u64 = 10;

/// Participant codes carried in `Heartbeat::process` on `ready` (the same as the heartbeat's).
pub mod role {
    pub const SIM: u32 = 1;
    pub const PERCEPTION: u32 = 2;
    pub const CONTROLLER: u32 = 3;
    pub const PLANNER: u32 = 4;
    /// A test harness that must see every message.
    pub const OBSERVER: u32 = 5;
    pub const RECORDER: u32 = 6;
    pub const BRIDGE: u32 = 7;
    pub const LAUNCH: u32 = 8;
}

/// The processes of the control loop, in start order.
pub const CORE: [&str; 4] = ["sim", "perception", "controller", "planner"];

#[derive(Debug, Clone, Parser)]
pub struct Args {
    /// The run id (namespaces the bus).
    #[arg(long)]
    pub run: String,
    /// The scenario file.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Sim seed (default: the scenario's `sim.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Planner iterations (default: the scenario's).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// For the sim: the participants to wait for (perception, controller, planner, observer,
    /// recorder, bridge, launch).
    #[arg(long, value_delimiter = ',')]
    pub expect: Vec<String>,
    /// For the sim: pace the loop at the scenario's dt instead of running as fast as possible.
    #[arg(long)]
    pub realtime: bool,
    /// For the recorder: the directory of `run.mcap`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// For the controller: ask the planner for a new reference when the estimated position is
    /// farther than this (metres) from the reference (at most every 20 steps). Default: never.
    #[arg(long)]
    pub replan_deviation: Option<f64>,
    /// For the bridge: the zenoh endpoint to listen on (default tcp/127.0.0.1:7447).
    #[arg(long)]
    pub zenoh: Option<String>,
}

impl Args {
    pub fn seed(&self, s: &Scenario) -> u64 {
        self.seed.unwrap_or(s.sim.seed)
    }
}

pub fn load_scenario(path: &std::path::Path) -> anyhow::Result<Scenario> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scenario file {}", path.display()))?;
    Ok(Scenario::from_toml_str(&text, &path.display().to_string())?)
}

/// Runs a process body and turns its result into an exit code: 0 on success and on a requested
/// stop (SIGINT/SIGTERM), 1 with the error chain on stderr otherwise.
pub fn exit_code(process: &str, result: anyhow::Result<()>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e)
            if matches!(
                e.downcast_ref::<BusError>(),
                Some(BusError::Terminated { .. })
            ) =>
        {
            eprintln!("{process}: stopped on request");
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("{process}: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Announces `role` on `ready` until the sim says `go`. Call after creating every other port.
pub fn announce_until_go(bus: &Bus, role: u32) -> anyhow::Result<()> {
    let go = bus.receiver::<Heartbeat>("go")?;
    let ready = bus.sender::<Heartbeat>("ready")?;
    let deadline = Instant::now() + BARRIER_TIMEOUT;
    let mut seq = 0;
    while Instant::now() < deadline {
        bus.check_termination()?;
        ready.send(&Heartbeat {
            process: role,
            _reserved: 0,
            seq,
        })?;
        seq += 1;
        if go.recv_timeout(Duration::from_millis(50))?.is_some() {
            return Ok(());
        }
        if seq > 20 && !bus.missing(&["sim"])?.is_empty() {
            bail!("the sim is not running (run id {})", bus.run_id());
        }
    }
    bail!("no `go` from the sim within {BARRIER_TIMEOUT:?}")
}

/// The sim's side of the barrier: waits until every role in `expect` has announced itself, then
/// says `go` to all of them.
pub fn wait_for_participants(bus: &Bus, expect: &[u32]) -> anyhow::Result<()> {
    let ready = bus.receiver::<Heartbeat>("ready")?;
    let go = bus.sender::<Heartbeat>("go")?;
    let mut seen = std::collections::BTreeSet::new();
    let deadline = Instant::now() + BARRIER_TIMEOUT;
    while !expect.iter().all(|r| seen.contains(r)) {
        bus.check_termination()?;
        if Instant::now() >= deadline {
            bail!(
                "participants {expect:?} did not all announce themselves within {BARRIER_TIMEOUT:?} (seen {seen:?})"
            );
        }
        if let Some(h) = ready.recv_timeout(Duration::from_millis(100))? {
            seen.insert(h.process);
        }
    }
    // Repeated: a participant that is slow to map the new connection still sees one; the spare
    // copies stay unread in queues far deeper than this.
    for seq in 0..GO_REPEATS {
        go.send(&Heartbeat {
            process: role::SIM,
            _reserved: 0,
            seq,
        })?;
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

pub fn parse_roles(names: &[String]) -> anyhow::Result<Vec<u32>> {
    names
        .iter()
        .map(|n| match role_code(n) {
            0 | role::SIM => bail!("unknown participant {n:?}"),
            code => Ok(code),
        })
        .collect()
}
