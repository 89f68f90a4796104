//! `nrb-nodes`: the roles of the stack as tasks ([`task`]: one pure step per role, bus messages
//! in and out) and the runners that drive them: the bus runner, one process per role (`sim`,
//! `perception`, `planner`, `controller`, beside the `recorder` and the zenoh `bridge`), and the
//! in-process runner ([`inprocess`]) that the Monte Carlo ([`mission`]) and the tests use; also
//! the processes' shared command line and the start barrier. The binaries in `src/bin/` and the
//! hidden `nrb node ROLE` subcommand both call the process functions.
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
pub mod foxglove;
pub mod gateway;
pub mod inprocess;
pub mod mission;
pub mod observe;
pub mod perception;
pub mod planner;
pub mod playback;
pub mod recorder;
pub mod scene;
pub mod sim;
pub mod task;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Parser;
use nrb_bus::msg::Heartbeat;
use nrb_bus::{Bus, BusError, Role, topic};
use nrb_core::Scenario;

pub use task::END;

/// How long the barrier waits for every participant.
const BARRIER_TIMEOUT: Duration = Duration::from_secs(60);

/// How many times the sim says `go`.
const GO_REPEATS: u64 = 10;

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
    /// For the bridge: how many messages it holds for slow zenoh subscribers before it drops.
    #[arg(long, default_value_t = bridge::DEFAULT_QUEUE)]
    pub zenoh_queue: u32,
    /// For the Foxglove server: the address to listen on (default 127.0.0.1:8765).
    #[arg(long)]
    pub foxglove: Option<String>,
    /// For the Foxglove server: how many messages it holds for its sending thread before it
    /// drops.
    #[arg(long, default_value_t = foxglove::DEFAULT_QUEUE)]
    pub foxglove_queue: u32,
    /// For the Foxglove server: how many messages it holds for each client before that
    /// client loses its oldest.
    #[arg(long, default_value_t = foxglove::CLIENT_BACKLOG)]
    pub foxglove_backlog: usize,
    /// How long the start barrier waits for every participant (seconds).
    #[arg(long, default_value_t = BARRIER_TIMEOUT.as_secs_f64())]
    pub barrier_timeout: f64,
    /// For the listening gateway: how long to wait for the other host (seconds).
    #[arg(long)]
    pub join_timeout: Option<f64>,
    /// For the gateway: the zenoh endpoint to listen on (the host of `nrb run`) …
    #[arg(long)]
    pub listen: Option<String>,
    /// … or to connect to (the host of `nrb join`).
    #[arg(long)]
    pub connect: Option<String>,
    /// For the gateway: the roles on this host and on the other one.
    #[arg(long, value_delimiter = ',')]
    pub here: Vec<String>,
    #[arg(long, value_delimiter = ',')]
    pub there: Vec<String>,
    /// For the gateway: the file with the run's key (default: `$NRB_KEY`).
    #[arg(long)]
    pub key_file: Option<PathBuf>,
    /// For the gateway: this host's name in liveliness keys and messages (default: the
    /// machine's host name).
    #[arg(long)]
    pub host: Option<String>,
}

impl Args {
    pub fn seed(&self, s: &Scenario) -> u64 {
        self.seed.unwrap_or(s.sim.seed)
    }

    /// The start barrier's timeout.
    pub fn barrier(&self) -> Duration {
        Duration::try_from_secs_f64(self.barrier_timeout).unwrap_or(BARRIER_TIMEOUT)
    }
}

pub fn load_scenario(path: &std::path::Path) -> anyhow::Result<Scenario> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scenario file {}", path.display()))?;
    Ok(Scenario::from_toml_str(&text, &path.display().to_string())?)
}

/// A line on the process's stderr, which is a pipe to `nrb run`: if that is gone, or cannot
/// take the line, the line is lost and the process goes on (`eprintln!` would panic).
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

/// How a process of the stack ended, as its exit code: `nrb run` reads it to tell the process
/// that failed first from the ones that only lost it as a peer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ProcessExit {
    /// Finished, or stopped on request (SIGINT/SIGTERM).
    Finished = 0,
    /// Failed on its own account (the error is on its stderr).
    Failed = 1,
    /// A peer it depended on is gone (exited, killed, or died with a full queue).
    LostPeer = 10,
}

impl ProcessExit {
    pub fn from_code(code: i32) -> Option<Self> {
        [Self::Finished, Self::Failed, Self::LostPeer]
            .into_iter()
            .find(|e| *e as i32 == code)
    }

    /// How a process body's result ends the process.
    pub fn of(result: &anyhow::Result<()>) -> Self {
        match result {
            Ok(()) => Self::Finished,
            Err(e) => match e.downcast_ref::<BusError>() {
                Some(BusError::Terminated { .. }) => Self::Finished,
                Some(BusError::PeerLost { .. } | BusError::ReceiverDead { .. }) => Self::LostPeer,
                _ => Self::Failed,
            },
        }
    }
}

/// Runs a process body and turns its result into its [`ProcessExit`] code, with the error chain
/// on stderr.
pub fn exit_code(process: &str, result: anyhow::Result<()>) -> std::process::ExitCode {
    let exit = ProcessExit::of(&result);
    match result {
        Ok(()) => {}
        Err(_) if exit == ProcessExit::Finished => say!("{process}: stopped on request"),
        Err(e) => say!("{process}: error: {e:#}"),
    }
    std::process::ExitCode::from(exit as u8)
}

/// Announces `role` on `ready` until the sim says `go`. Call after creating every other port.
pub fn announce_until_go(bus: &Bus, role: Role) -> anyhow::Result<()> {
    announce_within(bus, role, BARRIER_TIMEOUT)
}

/// [`announce_until_go`] with the barrier's timeout (`--barrier-timeout`).
pub fn announce_within(bus: &Bus, role: Role, timeout: Duration) -> anyhow::Result<()> {
    announce_while_within(bus, role, timeout, || Ok(true)).map(|_| ())
}

/// [`announce_until_go`], asking `go_on` every 50 ms whether to keep waiting: `Ok(true)` once
/// the sim said `go`, `Ok(false)` when `go_on` gave up first (`nrb run` watching its children).
pub fn announce_while(
    bus: &Bus,
    role: Role,
    go_on: impl FnMut() -> anyhow::Result<bool>,
) -> anyhow::Result<bool> {
    announce_while_within(bus, role, BARRIER_TIMEOUT, go_on)
}

pub fn announce_while_within(
    bus: &Bus,
    role: Role,
    timeout: Duration,
    mut go_on: impl FnMut() -> anyhow::Result<bool>,
) -> anyhow::Result<bool> {
    let go = bus.receiver(topic::GO)?;
    let ready = bus.sender(topic::READY)?;
    let deadline = Instant::now() + timeout;
    let mut seq = 0;
    // Only a sim once seen and then gone ends the wait early. One not yet seen may still be on
    // its way: started after this process by hand, or on another host, whose stand-in appears
    // only once that host's token arrives (seconds on a loaded machine, minutes for a person
    // walking to it). The barrier's timeout bounds that wait, and `nrb run` stops everyone at
    // once when a process it started fails.
    let mut sim_seen = false;
    while Instant::now() < deadline {
        bus.check_termination()?;
        ready.send(&Heartbeat {
            process: role.code(),
            _reserved: 0,
            seq,
        })?;
        seq += 1;
        if go.recv_timeout(Duration::from_millis(50))?.is_some() {
            return Ok(true);
        }
        if !go_on()? {
            return Ok(false);
        }
        // A stop that came during the wait above is why the sim is gone: `nrb run` signals
        // every process at once, and the sim may exit before this one looks again.
        bus.check_termination()?;
        let sim_alive = bus.missing(&[Role::Sim])?.is_empty();
        if sim_alive {
            sim_seen = true;
        } else if sim_seen {
            bail!(
                "the sim stopped before it said `go` (run id {})",
                bus.run_id()
            );
        }
    }
    if sim_seen {
        bail!("no `go` from the sim within {timeout:?}")
    }
    bail!(
        "no `go` from the sim within {timeout:?}: no sim of run {} appeared",
        bus.run_id()
    )
}

/// The sim's side of the barrier: waits until every role in `expect` has announced itself, then
/// says `go` to all of them.
pub fn wait_for_participants(bus: &Bus, expect: &[Role]) -> anyhow::Result<()> {
    wait_for_participants_within(bus, expect, BARRIER_TIMEOUT)
}

/// [`wait_for_participants`] with the barrier's timeout (`--barrier-timeout`).
pub fn wait_for_participants_within(
    bus: &Bus,
    expect: &[Role],
    timeout: Duration,
) -> anyhow::Result<()> {
    let ready = bus.receiver(topic::READY)?;
    let go = bus.sender(topic::GO)?;
    let mut seen = std::collections::BTreeSet::new();
    let deadline = Instant::now() + timeout;
    while !expect.iter().all(|r| seen.contains(r)) {
        bus.check_termination()?;
        if Instant::now() >= deadline {
            bail!(
                "participants {expect:?} did not all announce themselves within {timeout:?} (seen {seen:?})"
            );
        }
        if let Some(h) = ready.recv_timeout(Duration::from_millis(100))? {
            seen.insert(h.role());
        }
    }
    // Repeated: a participant that is slow to map the new connection still sees one; the spare
    // copies stay unread in queues far deeper than this.
    for seq in 0..GO_REPEATS {
        go.send(&Heartbeat {
            process: Role::Sim.code(),
            _reserved: 0,
            seq,
        })?;
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

pub fn parse_roles(names: &[String]) -> anyhow::Result<Vec<Role>> {
    names
        .iter()
        .map(|n| match Role::from_name(n) {
            None | Some(Role::Sim | Role::Other) => bail!("unknown participant {n:?}"),
            Some(r) => Ok(r),
        })
        .collect()
}
