//! `nrb run`: starts sim, perception, planner, controller and recorder (and the zenoh bridge when
//! asked) as separate processes of this same executable (`nrb node ROLE`), shows a live progress
//! line from the bus, and supervises them: a process that fails makes the others stop within a
//! second, and `nrb` exits 3 naming it. SIGINT/SIGTERM stop everything with the recording
//! finished. Afterwards iceoryx2's dead-node cleanup removes whatever the run left in shared
//! memory.

use nrb_core::math;
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::Context;
use nrb_bus::msg::{PlanProgress, SimEvent};
use nrb_bus::{Bus, EventKind, Role, topic};
use nrb_core::Scenario;
use nrb_nodes::{END, ProcessExit, announce_while_within};

use crate::spawn;

/// How much longer than the gateway the others wait for the other host, so that the gateway's
/// error (no host joined) is the one reported.
const JOIN_SLACK_S: f64 = 10.0;

/// How long stopped processes get to leave on their own before SIGKILL.
const GRACE: Duration = Duration::from_millis(800);

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub scenario: PathBuf,
    pub seed: Option<u64>,
    pub out: PathBuf,
    pub realtime: bool,
    pub zenoh: Option<String>,
    pub zenoh_queue: u32,
    /// `--foxglove`: the live Foxglove server's address.
    pub foxglove: Option<String>,
    pub foxglove_queue: u32,
    pub foxglove_backlog: u64,
    pub iterations: Option<usize>,
    pub replan_deviation: Option<f64>,
    pub quiet: bool,
    /// `--listen`: the zenoh endpoint where the roles in `remote` join from another host
    /// (`nrb join`), through a gateway.
    pub listen: Option<String>,
    pub remote: Vec<Role>,
    /// The run's key for the other host (default `$NRB_KEY`, else a new one, written to
    /// `<out>/join.key`).
    pub key_file: Option<PathBuf>,
    /// How long the start waits for the other host (seconds).
    pub join_timeout: f64,
}

/// How a run ended.
#[derive(Debug)]
pub enum RunEnd {
    /// The sim finished: the last event's kind (`None` if it sent none, or one outside the
    /// table).
    Finished { kind: Option<EventKind> },
    /// A process failed first: its name, exit status and the end of its log.
    ProcessFailed {
        name: String,
        status: String,
        log_tail: String,
    },
    /// SIGINT / SIGTERM.
    Interrupted,
}

pub(crate) struct Proc {
    pub name: Role,
    pub child: Child,
    pub status: Option<ExitStatus>,
    pub log: spawn::Log,
    /// Peak resident memory seen so far (kB, from /proc).
    pub peak_rss_kb: u64,
}

/// The flags of a role's process (besides its run id and scenario), for `nrb run` and
/// `nrb join` alike.
pub(crate) struct RoleFlags<'a> {
    pub seed: Option<u64>,
    pub iterations: Option<usize>,
    pub replan_deviation: Option<f64>,
    pub realtime: bool,
    /// The sim's participants.
    pub expect: &'a str,
    /// `--barrier-timeout`, when not the default.
    pub barrier_timeout: Option<f64>,
}

impl RoleFlags<'_> {
    pub fn of(&self, role: Role) -> Vec<OsString> {
        let mut extra: Vec<OsString> = Vec::new();
        let mut arg = |flag: &str, value: String| extra.extend([flag.into(), value.into()]);
        if let Some(seed) = self.seed {
            arg("--seed", seed.to_string());
        }
        if let Some(b) = self.barrier_timeout {
            arg("--barrier-timeout", b.to_string());
        }
        let iterations = self.iterations.map(|n| n.to_string());
        let replan = self.replan_deviation.map(|d| d.to_string());
        match role {
            Role::Sim => arg("--expect", self.expect.to_string()),
            Role::Planner => iterations.into_iter().for_each(|n| arg("--iterations", n)),
            Role::Controller => replan
                .into_iter()
                .for_each(|d| arg("--replan-deviation", d)),
            Role::Recorder | Role::Gateway => {
                replan
                    .into_iter()
                    .for_each(|d| arg("--replan-deviation", d));
                iterations.into_iter().for_each(|n| arg("--iterations", n));
            }
            _ => {}
        }
        if role == Role::Sim && self.realtime {
            extra.push("--realtime".into());
        }
        extra
    }
}

/// Of the processes that ended badly, the one that failed first: killed by a signal, else one
/// that failed on its own account, else one that lost a peer. Also reaps what has ended, and
/// says whether all have.
pub(crate) fn look(procs: &mut [Proc]) -> anyhow::Result<(Option<usize>, bool)> {
    let mut all_done = true;
    let mut failed: Option<(u8, usize)> = None;
    for (k, p) in procs.iter_mut().enumerate() {
        if p.status.is_none() {
            p.status = p.child.try_wait()?;
        }
        match p.status {
            Some(st) if !st.success() => {
                let rank = match st.code().map(ProcessExit::from_code) {
                    None => 0,
                    Some(Some(ProcessExit::LostPeer)) => 2,
                    Some(_) => 1,
                };
                if failed.is_none_or(|(r, _)| rank < r) {
                    failed = Some((rank, k));
                }
            }
            Some(_) => {}
            None => all_done = false,
        }
    }
    Ok((failed.map(|(_, k)| k), all_done))
}

/// The child that ended badly first ([`look`]), given a moment to be seen: a child killed by a
/// signal is reaped a little after the failures it caused elsewhere. `None` when all still run
/// (or ended well) after it.
fn child_failure(procs: &mut [Proc]) -> anyhow::Result<Option<usize>> {
    let deadline = Instant::now() + Duration::from_millis(500);
    loop {
        let (failed_first, _) = look(procs)?;
        if failed_first.is_some() || Instant::now() >= deadline {
            return Ok(failed_first);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `RunEnd::ProcessFailed` of `p`, which has ended.
pub(crate) fn failed(p: &mut Proc) -> RunEnd {
    RunEnd::ProcessFailed {
        name: p.name.to_string(),
        status: describe(p.status.unwrap_or_default()),
        log_tail: p.log.tail(5),
    }
}

/// `VmHWM` (peak resident set) of a live process, in kB.
fn peak_rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

pub(crate) fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(9)) => "killed by SIGKILL".to_string(),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => status.to_string(),
    }
}

/// The `ExitStatus` of a raw wait status.
fn wait_status(st: rustix::process::WaitStatus) -> ExitStatus {
    use std::os::unix::process::ExitStatusExt;
    ExitStatus::from_raw(st.as_raw())
}

fn terminate(p: &Proc) {
    if p.status.is_none() {
        let pid = rustix::process::Pid::from_raw(p.child.id() as i32);
        if let Some(pid) = pid {
            let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
        }
    }
}

/// The live state shown on the progress line and in the summary.
#[derive(Debug, Default)]
struct Live {
    step: u64,
    dist_to_goal: f64,
    cov_trace: f64,
    planning: Option<PlanProgress>,
    planned: Option<PlanProgress>,
    last_event: Option<SimEvent>,
    min_clearance: f64,
    path_length: f64,
    last_pos: Option<[f64; 2]>,
    /// Wall clock of the first and the latest estimate (the loop after planning).
    loop_started: Option<Instant>,
    loop_last: Option<Instant>,
    peak_rss: Vec<(&'static str, u64)>,
    /// How each process ended.
    exits: Vec<(&'static str, String)>,
    /// The last log lines of each process that ended in failure after the run's end was
    /// decided (stopped at the barrier or by a signal, but exiting non-zero): kept in memory,
    /// since its log file may be on the disk that filled.
    other_failures: Vec<(&'static str, String)>,
    /// Shared-memory files of killed processes removed after the run.
    swept: usize,
    /// The zenoh bridge's messages dropped for slow subscribers, and published.
    bridge: Option<(u64, u64)>,
    /// The Foxglove server's address, its messages dropped in its queue and published, and
    /// whether a client fell behind.
    foxglove: Option<(String, Option<nrb_nodes::foxglove::Summary>)>,
}

fn dist_to_rect(r: &nrb_core::Rect, p: [f64; 2]) -> f64 {
    let dx = (r.x[0] - p[0]).max(p[0] - r.x[1]).max(0.0);
    let dy = (r.y[0] - p[1]).max(p[1] - r.y[1]).max(0.0);
    math::hypot(dx, dy)
}

impl Live {
    fn line(&self, s: &Scenario) -> String {
        if self.planned.is_none() {
            return match &self.planning {
                Some(p) => format!(
                    "planning: iteration {}/{}, {} nodes, {} in the goal, {:.1} s",
                    p.iterations,
                    s.planner.iterations,
                    p.nodes,
                    p.goal_nodes,
                    p.elapsed_ns as f64 * 1e-9
                ),
                None => "planning: starting".to_string(),
            };
        }
        // The risk allotted to the steps so far: fixed per step (uniform), β/T per step over
        // the reference's T steps (path); an iterative allocation's is in the plan JSON.
        let beta = s.risk.beta.map_or(String::new(), |b| format!(" of β={b}"));
        let risk = match s.risk.allocation {
            nrb_core::Allocation::Uniform => format!(
                "risk used {:.4}{beta}",
                (self.step as f64 * s.risk.alpha_step).min(s.risk.beta.unwrap_or(f64::INFINITY))
            ),
            nrb_core::Allocation::Path => {
                let steps = self.planned.map_or(0, |p| p.reference_steps).max(1) as f64;
                let b = s.risk.beta.unwrap_or(0.0);
                format!(
                    "risk used {:.4}{beta}",
                    (self.step as f64 * b / steps).min(b)
                )
            }
            nrb_core::Allocation::Iterative => format!("iterative risk{beta}"),
        };
        format!(
            "step {:>4} | {:6.2} m to goal | tr(P) {:9.3e} | {risk} | clearance {:.3} m",
            self.step, self.dist_to_goal, self.cov_trace, self.min_clearance
        )
    }
}

pub fn run(s: &Scenario, o: &RunOptions) -> anyhow::Result<RunEnd> {
    std::fs::create_dir_all(&o.out)
        .with_context(|| format!("cannot create the output directory {}", o.out.display()))?;
    let logs = o.out.join("logs");
    std::fs::create_dir_all(&logs)?;
    let run_id = spawn::run_id("run");

    let bus = Bus::join(&run_id, Role::Launch.name())?;
    let estimates = bus.receiver(topic::ESTIMATE)?;
    let events = bus.receiver(topic::EVENT)?;
    let truth = bus.receiver(topic::TRUTH)?;
    let progress = bus.receiver(topic::PROGRESS)?;

    let mut roles: Vec<Role> = [
        Role::Recorder,
        Role::Sim,
        Role::Perception,
        Role::Controller,
        Role::Planner,
    ]
    .into_iter()
    .filter(|r| !o.remote.contains(r))
    .collect();
    if o.zenoh.is_some() {
        roles.push(Role::Bridge);
    }
    if o.foxglove.is_some() {
        roles.push(Role::Foxglove);
    }
    if o.listen.is_some() {
        roles.push(Role::Gateway);
    }
    let mut expect: Vec<&str> = roles
        .iter()
        .chain(&o.remote)
        .filter(|r| **r != Role::Sim)
        .map(|r| r.name())
        .collect();
    expect.push(Role::Launch.name());
    let expect = expect.join(",");
    let mut key_line = None;
    let gateway_flags: Vec<OsString> = match &o.listen {
        None => Vec::new(),
        Some(endpoint) => {
            let (key_file, shown) =
                match (&o.key_file, std::env::var_os(nrb_nodes::gateway::KEY_ENV)) {
                    (Some(f), _) => (Some(f.clone()), None),
                    (None, Some(_)) => (None, None),
                    (None, None) => {
                        let key = nrb_nodes::gateway::new_key()?;
                        let file = o.out.join("join.key");
                        write_private(&file, &key)?;
                        (Some(file), Some(key))
                    }
                };
            let here: Vec<&str> = roles
                .iter()
                .copied()
                .chain([Role::Launch])
                .map(Role::name)
                .collect();
            let there: Vec<&str> = o
                .remote
                .iter()
                .copied()
                .chain([Role::Gateway])
                .map(Role::name)
                .collect();
            let mut f: Vec<OsString> = vec![
                "--listen".into(),
                endpoint.into(),
                "--here".into(),
                here.join(",").into(),
                "--there".into(),
                there.join(",").into(),
            ];
            if let Some(k) = key_file {
                f.extend(["--key-file".into(), k.into_os_string()]);
            }
            if o.realtime {
                f.push("--realtime".into());
            }
            f.extend(["--expect".into(), expect.clone().into()]);
            f.extend(["--join-timeout".into(), o.join_timeout.to_string().into()]);
            let remote = nrb_bus::role_names(&o.remote).replace(", ", ",");
            key_line = Some(match shown {
                Some(key) => format!(
                    "waiting for {remote} to join: on the other host run\n  {}={key} nrb join {endpoint} --roles {remote}",
                    nrb_nodes::gateway::KEY_ENV
                ),
                None => format!(
                    "waiting for {remote} to join: on the other host run `nrb join {endpoint} --roles {remote}` with the same key"
                ),
            });
            f
        }
    };
    let flags = RoleFlags {
        seed: o.seed,
        iterations: o.iterations,
        replan_deviation: o.replan_deviation,
        realtime: o.realtime,
        expect: &expect,
        // The gateway gives up on the other host first, and says so.
        barrier_timeout: o.listen.as_ref().map(|_| o.join_timeout + JOIN_SLACK_S),
    };
    let mut procs: Vec<Proc> = Vec::new();
    for &name in &roles {
        let log = logs.join(format!("{name}.log"));
        let mut extra = flags.of(name);
        match name {
            Role::Recorder => extra.extend(["--out".into(), o.out.clone().into_os_string()]),
            Role::Bridge => {
                extra.extend(["--zenoh".into(), o.zenoh.clone().unwrap_or_default().into()]);
                extra.extend(["--zenoh-queue".into(), o.zenoh_queue.to_string().into()]);
            }
            Role::Foxglove => {
                let addr = o.foxglove.clone().unwrap_or_default();
                extra.extend(["--foxglove".into(), addr.into()]);
                extra.extend([
                    "--foxglove-queue".into(),
                    o.foxglove_queue.to_string().into(),
                ]);
                let backlog = o.foxglove_backlog.to_string();
                extra.extend(["--foxglove-backlog".into(), backlog.into()]);
            }
            Role::Gateway => extra.extend(gateway_flags.iter().cloned()),
            _ => {}
        }
        let spawned = spawn::spawn_role(name, &run_id, &o.scenario, &extra, &log)?;
        procs.push(Proc {
            name,
            child: spawned.child,
            status: None,
            log: spawned.log,
            peak_rss_kb: 0,
        });
    }

    let mut progress_line = crate::progress::Progress::new();
    let mut live = Live {
        min_clearance: f64::INFINITY,
        dist_to_goal: f64::NAN,
        ..Live::default()
    };
    let mut end: Option<RunEnd> = None;
    if let Some(line) = &key_line {
        progress_line.message(line);
    }
    let barrier = Duration::from_secs_f64(if o.listen.is_some() {
        o.join_timeout + JOIN_SLACK_S
    } else {
        60.0
    });
    let result = (|| -> anyhow::Result<()> {
        // The barrier, while watching the children: one that dies now fails the run at once
        // (the others would wait for it until the barrier's timeout).
        let went = announce_while_within(&bus, Role::Launch, barrier, || {
            for p in procs.iter_mut() {
                if let Some(st) = p.child.try_wait()? {
                    p.status = Some(st);
                    if !st.success() {
                        end = Some(RunEnd::ProcessFailed {
                            name: p.name.to_string(),
                            status: describe(st),
                            log_tail: p.log.tail(5),
                        });
                        return Ok(false);
                    }
                }
            }
            Ok(true)
        })?;
        if !went {
            return Ok(());
        }
        // The live server said where it listens before it joined the barrier: the address it
        // bound (the system's choice for a port 0), not the one asked for.
        if let Some(p) = procs.iter().find(|p| p.name == Role::Foxglove) {
            let addr = p
                .log
                .find_line(Duration::from_secs(1), nrb_nodes::foxglove::parse_serving)
                .or(o.foxglove.clone())
                .unwrap_or_default();
            progress_line.message(&format!(
                "serving Foxglove on ws://{addr} (in the app: Open connection → Foxglove WebSocket)"
            ));
        }
        let mut last_rss = Instant::now() - Duration::from_secs(1);
        let receivers: [&dyn nrb_bus::Wakeable; 4] = [&estimates, &events, &truth, &progress];
        bus.wait_loop(
            &receivers,
            Duration::from_millis(50),
            || -> anyhow::Result<bool> {
                while let Some(p) = progress.try_recv()? {
                    if p.done == 1 {
                        if let Some(w) =
                            nrb_nodes::task::length_warning(s, p.reference_steps as usize)
                        {
                            progress_line.message(&w);
                        }
                        live.planned = Some(p);
                    } else {
                        live.planning = Some(p);
                    }
                }
                while let Some(t) = truth.try_recv()? {
                    let p = [t.z[0], t.z[1]];
                    if let Some(q) = live.last_pos {
                        live.path_length += math::hypot(p[0] - q[0], p[1] - q[1]);
                    }
                    live.last_pos = Some(p);
                }
                while let Some(e) = estimates.try_recv()? {
                    if e.t != END {
                        let n = e.len as usize;
                        live.step = e.t;
                        // Estimate 0 comes before planning ends; the loop starts with estimate 1.
                        if e.t == 1 {
                            live.loop_started = Some(Instant::now());
                        }
                        live.loop_last = Some(Instant::now());
                        live.dist_to_goal = dist_to_rect(&s.goal, [e.mean[0], e.mean[1]]);
                        live.cov_trace = (0..n).map(|i| e.covariance[i * n + i]).sum();
                    }
                }
                while let Some(e) = events.try_recv()? {
                    live.min_clearance = live.min_clearance.min(e.clearance);
                    live.last_event = Some(e);
                }
                if !o.quiet {
                    progress_line.update(false, || live.line(s));
                }
                if bus.termination_requested() {
                    end = Some(RunEnd::Interrupted);
                    return Ok(false);
                }
                bus.beat()?;
                if last_rss.elapsed() >= Duration::from_millis(250) {
                    last_rss = Instant::now();
                    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
                        if let Some(kb) = peak_rss_kb(p.child.id()) {
                            p.peak_rss_kb = p.peak_rss_kb.max(kb);
                        }
                    }
                }
                let (failed_first, all_done) = look(&mut procs)?;
                if let Some(k) = failed_first {
                    end = Some(failed(&mut procs[k]));
                    return Ok(false);
                }
                if all_done {
                    end = Some(RunEnd::Finished {
                        kind: live.last_event.and_then(|e| e.kind()),
                    });
                    return Ok(false);
                }
                Ok(true)
            },
        )
    })();
    // A child killed while it made a service leaves it half made, and this process's own open
    // of it then fails (iceoryx2's `HangsInCreation`): the child's end is the cause, so it is
    // what the run reports. Looked for before `stop_all`, whose signals end the others too; not
    // after a stop asked for, which ends the children as well.
    let result = match result {
        Err(e) if end.is_none() && !bus.termination_requested() => match child_failure(&mut procs)?
        {
            Some(k) => {
                end = Some(failed(&mut procs[k]));
                Ok(())
            }
            None => Err(e),
        },
        r => r,
    };
    if !o.quiet {
        progress_line.update(true, || live.line(s));
        progress_line.finish();
    }
    stop_all(&mut procs)?;
    live.peak_rss = procs
        .iter()
        .map(|p| (p.name.name(), p.peak_rss_kb))
        .collect();
    if let Some(p) = procs.iter_mut().find(|p| p.name == Role::Bridge) {
        live.bridge = p
            .log
            .tail(5)
            .lines()
            .find_map(nrb_nodes::bridge::parse_drops);
    }
    if let Some(p) = procs.iter_mut().find(|p| p.name == Role::Foxglove) {
        let tail = p.log.tail(20);
        let addr = tail
            .lines()
            .find_map(nrb_nodes::foxglove::parse_serving)
            .or(o.foxglove.clone())
            .unwrap_or_default();
        let counts = tail.lines().find_map(nrb_nodes::foxglove::parse_summary);
        live.foxglove = Some((addr, counts));
    }
    live.exits = procs
        .iter()
        .map(|p| {
            (
                p.name.name(),
                p.status.map_or("not reaped".into(), describe),
            )
        })
        .collect();
    let first = match &end {
        Some(RunEnd::ProcessFailed { name, .. }) => Some(name.clone()),
        _ => None,
    };
    live.other_failures = procs
        .iter_mut()
        .filter(|p| p.status.is_some_and(|s| !s.success()))
        .filter(|p| first.as_deref() != Some(p.name.name()))
        .map(|p| (p.name.name(), p.log.tail(5)))
        .filter(|(_, tail)| !tail.is_empty())
        .collect();
    drop((estimates, events, truth, progress));
    bus.cleanup_dead();
    drop(bus);
    // What iceoryx2's cleanup could not remove (a process killed while it made a service).
    live.swept = nrb_bus::sweep_run(&run_id).len();
    // A recorder stopped while it wrote the start of the file leaves only that start.
    let _ = std::fs::remove_file(nrb_nodes::recorder::partial_path(&o.out.join("run.mcap")));
    result?;
    let end = end.unwrap_or(RunEnd::Interrupted);
    if !o.quiet {
        summary(s, o, &live, &end);
    }
    Ok(end)
}

/// Stops whatever still runs: SIGTERM, a grace period, then SIGKILL; reaps every process.
pub(crate) fn stop_all(procs: &mut [Proc]) -> anyhow::Result<()> {
    // Stop whatever still runs: SIGTERM, a grace period, then SIGKILL.
    for p in procs.iter() {
        terminate(p);
    }
    // One thread blocks in wait() per remaining child; SIGKILL for whoever misses the deadline.
    let deadline = Instant::now() + GRACE;
    let (done_tx, done_rx) = crossbeam::channel::unbounded();
    let mut waiting = 0;
    for (k, p) in procs.iter_mut().enumerate() {
        if p.status.is_none() {
            p.status = p.child.try_wait()?;
        }
        if p.status.is_none() {
            waiting += 1;
            let pid = p.child.id();
            let tx = done_tx.clone();
            std::thread::spawn(move || {
                // Reaps through the pid: the `Child` stays here for the SIGKILL below.
                let status = rustix::process::Pid::from_raw(pid as i32).and_then(|pid| {
                    rustix::process::waitpid(Some(pid), rustix::process::WaitOptions::empty())
                        .ok()
                        .flatten()
                });
                let _ = tx.send((k, status.map(|(_, st)| st)));
            });
        }
    }
    drop(done_tx);
    let mut killed = false;
    while waiting > 0 {
        let got = if killed {
            done_rx.recv().ok()
        } else {
            done_rx.recv_deadline(deadline).ok()
        };
        match got {
            Some((k, st)) => {
                waiting -= 1;
                procs[k].status = Some(st.map_or_else(ExitStatus::default, wait_status));
            }
            None if !killed => {
                killed = true;
                for p in procs.iter().filter(|p| p.status.is_none()) {
                    if let Some(pid) = rustix::process::Pid::from_raw(p.child.id() as i32) {
                        let _ = rustix::process::kill_process(pid, rustix::process::Signal::KILL);
                    }
                }
            }
            None => break,
        }
    }
    Ok(())
}

/// Writes `text` into a new file readable by this user only.
fn write_private(path: &std::path::Path, text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let _ = std::fs::remove_file(path);
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .and_then(|mut f| f.write_all(format!("{text}\n").as_bytes()))
        .with_context(|| format!("cannot write the key file {}", path.display()))
}

fn summary(s: &Scenario, o: &RunOptions, live: &Live, end: &RunEnd) {
    let outcome = match end {
        RunEnd::Finished { kind } => kind.map_or("unknown", EventKind::name).replace('_', " "),
        RunEnd::ProcessFailed { name, status, .. } => format!("process {name} failed ({status})"),
        RunEnd::Interrupted => "interrupted".to_string(),
    };
    let steps = live.last_event.map_or(0, |e| e.t);
    eprintln!("outcome:          {outcome}");
    eprintln!(
        "steps:            {steps} ({:.1} s simulated)",
        steps as f64 * s.model.dt_s
    );
    eprintln!("path length:      {:.3} m", live.path_length);
    if live.min_clearance.is_finite() {
        eprintln!("min clearance:    {:.3} m", live.min_clearance);
    } else {
        eprintln!("min clearance:    - (no step)");
    }
    match &live.planned {
        Some(p) => eprintln!(
            "planning:         {:.2} s, {} iterations, {} nodes, {} in the goal, cost {}",
            p.elapsed_ns as f64 * 1e-9,
            p.iterations,
            p.nodes,
            p.goal_nodes,
            if p.best_cost.is_finite() {
                format!("{:.3}", p.best_cost)
            } else {
                "- (no path)".to_string()
            }
        ),
        None => eprintln!("planning:         not finished"),
    }
    // The tree is for viewing; a larger one is recorded in part, and says so here.
    if let Some(p) = live.planned
        && p.nodes as usize > nrb_bus::msg::MAX_TREE
    {
        eprintln!(
            "tree:             {} nodes; /planner/tree holds the first {} (flagged truncated)",
            p.nodes,
            nrb_bus::msg::MAX_TREE
        );
    }
    if let (Some(a), Some(b)) = (live.loop_started, live.loop_last)
        && live.step > 1
    {
        let secs = (b - a).as_secs_f64();
        eprintln!(
            "loop:             {:.0} steps/s over {secs:.2} s (after planning{})",
            (live.step - 1) as f64 / secs,
            if o.realtime { ", paced at dt" } else { "" }
        );
    }
    let rss: Vec<String> = live
        .peak_rss
        .iter()
        .map(|(n, kb)| match kb {
            // Gone before the first look at /proc.
            0 => format!("{n} -"),
            kb => format!("{n} {:.1}", *kb as f64 / 1024.0),
        })
        .collect();
    eprintln!("peak memory (MB): {}", rss.join(", "));
    let exits: Vec<String> = live.exits.iter().map(|(n, e)| format!("{n} {e}")).collect();
    eprintln!("processes:        {}", exits.join(", "));
    if let Some((dropped, published)) = live.bridge {
        eprintln!(
            "zenoh bridge:     {dropped} of {published} messages dropped for slow subscribers"
        );
    }
    if let Some((addr, counts)) = &live.foxglove {
        match counts {
            Some(c) => eprintln!("foxglove:         ws://{addr}: {c}"),
            None => eprintln!("foxglove:         ws://{addr}: ended before its summary"),
        }
    }
    if live.swept > 0 {
        eprintln!(
            "shared memory:    removed {} files that killed processes left",
            live.swept
        );
    }
    let file = o.out.join("run.mcap");
    if file.exists() {
        eprintln!("recording:        {}", file.display());
    } else {
        eprintln!("recording:        none (the recorder was stopped before it began)");
    }
    if let RunEnd::ProcessFailed { log_tail, name, .. } = end {
        eprintln!("last lines of {name}'s log:\n{log_tail}");
    }
    for (name, tail) in &live.other_failures {
        eprintln!("last lines of {name}'s log:\n{tail}");
    }
}
