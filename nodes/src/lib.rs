//! `nrb-nodes`: what the four processes share — their command line, the scenario loading, and
//! the start barrier. Each process (`src/bin/`) is a thin shell: receive, convert, step the
//! library, convert, publish.
//!
//! The loop runs in lockstep on the simulated clock (README, "Timing"): the sim publishes `y_t`,
//! perception publishes the estimate at `t`, the controller publishes `u_t`, the sim steps. Start:
//! every process creates all its ports, then announces itself on `ready` until the sim, which
//! waits for every expected participant, says `go`; nothing is sent before every receiver exists.
//! End: the sim sends a measurement with `t = END`, which perception forwards as an estimate.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Parser;
use nrb_bus::Bus;
use nrb_bus::msg::Heartbeat;
use nrb_core::Scenario;

/// The step index that ends a run.
pub const END: u64 = u64::MAX;

/// How long a process waits for a message that another process must send in the lockstep loop
/// (planning happens before the first input, so it is generous).
pub const PEER_TIMEOUT: Duration = Duration::from_secs(600);

/// How many times the sim says `go`.
const GO_REPEATS: u64 = 10;

/// Participant codes carried in `Heartbeat::process` on `ready`.
pub mod role {
    pub const PERCEPTION: u32 = 2;
    pub const CONTROLLER: u32 = 3;
    pub const PLANNER: u32 = 4;
    /// A test harness or recorder that must see every message.
    pub const OBSERVER: u32 = 5;
}

#[derive(Debug, Parser)]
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
    /// For the sim: the participants to wait for (perception, controller, planner, observer).
    #[arg(long, value_delimiter = ',')]
    pub expect: Vec<String>,
}

pub fn load_scenario(path: &std::path::Path) -> anyhow::Result<Scenario> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scenario file {}", path.display()))?;
    Ok(Scenario::from_toml_str(&text, &path.display().to_string())?)
}

/// Announces `role` on `ready` until the sim says `go`. Call after creating every other port.
pub fn announce_until_go(bus: &Bus, role: u32) -> anyhow::Result<()> {
    let go = bus.receiver::<Heartbeat>("go")?;
    let ready = bus.sender::<Heartbeat>("ready")?;
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut seq = 0;
    while Instant::now() < deadline {
        ready.send(&Heartbeat {
            process: role,
            _reserved: 0,
            seq,
        })?;
        seq += 1;
        if go.recv_timeout(Duration::from_millis(50))?.is_some() {
            return Ok(());
        }
    }
    bail!("no `go` from the sim within 60 s")
}

/// The sim's side of the barrier: waits until every role in `expect` has announced itself, then
/// says `go` to all of them.
pub fn wait_for_participants(bus: &Bus, expect: &[u32]) -> anyhow::Result<()> {
    let ready = bus.receiver::<Heartbeat>("ready")?;
    let go = bus.sender::<Heartbeat>("go")?;
    let mut seen = std::collections::BTreeSet::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while !expect.iter().all(|r| seen.contains(r)) {
        if Instant::now() >= deadline {
            bail!(
                "participants {expect:?} did not all announce themselves within 60 s (seen {seen:?})"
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
            process: 1,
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
        .map(|n| match n.as_str() {
            "perception" => Ok(role::PERCEPTION),
            "controller" => Ok(role::CONTROLLER),
            "planner" => Ok(role::PLANNER),
            "observer" => Ok(role::OBSERVER),
            other => bail!("unknown participant {other:?}"),
        })
        .collect()
}
