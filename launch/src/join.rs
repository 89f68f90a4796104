//! `nrb join ENDPOINT`: runs, on this host, the roles that a run started elsewhere with
//! `nrb run --listen ENDPOINT --remote ROLES` waits for. The run's gateway tells the scenario,
//! the seed and the run id (this host needs no files); a gateway here forwards between the two
//! buses. Supervised like `nrb run`: the first process to fail stops the others, and `nrb` exits
//! 3 naming it; afterwards what the processes left in shared memory is swept.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow};
use nrb_bus::{Bus, Role};
use nrb_nodes::gateway::{self, Offer};
use zenoh::Wait;

use crate::Failure;
use crate::run::{Proc, RoleFlags, RunEnd, failed, look, stop_all};
use crate::spawn;

#[derive(Debug, Clone)]
pub struct JoinOptions {
    pub endpoint: String,
    /// Empty: every role the run waits for.
    pub roles: Vec<Role>,
    pub key_file: Option<PathBuf>,
    pub out: PathBuf,
    pub timeout: Duration,
    pub quiet: bool,
}

/// Asks the run at `endpoint` what to join.
fn offer(o: &JoinOptions, key: &str) -> anyhow::Result<Offer> {
    let session = gateway::connect(&o.endpoint, key)
        .context("no run accepted this host (is `nrb run --listen` there, with the same key?)")?;
    let replies = session
        .get(gateway::offer_key("*"))
        .timeout(o.timeout)
        .wait()
        .map_err(|e| anyhow!("zenoh query: {e}"))?;
    let reply = replies
        .recv()
        .map_err(|_| anyhow!("no run at {} answered within {:?}", o.endpoint, o.timeout))?;
    let sample = reply
        .result()
        .map_err(|e| anyhow!("the run answered with an error: {e:?}"))?;
    let offer: Offer = serde_json::from_slice(&sample.payload().to_bytes())
        .context("the run's offer is not what this version of nrb reads")?;
    let _ = session.close().wait();
    Ok(offer)
}

pub fn join(o: &JoinOptions) -> Result<(), Failure> {
    let key = gateway::key(o.key_file.as_deref()).map_err(Failure::BadInput)?;
    let offer = offer(o, &key).map_err(Failure::BadInput)?;
    let wanted = gateway::parse_loop_roles(&offer.remote)
        .context("the run waits for a role this version of nrb does not know")
        .map_err(Failure::BadInput)?;
    let roles = if o.roles.is_empty() {
        wanted.clone()
    } else {
        o.roles.clone()
    };
    let mut sorted = roles.clone();
    sorted.sort();
    let mut want_sorted = wanted.clone();
    want_sorted.sort();
    if sorted != want_sorted {
        return Err(Failure::BadInput(anyhow!(
            "run {} waits for {} here; join with --roles {} (or without --roles)",
            offer.run_id,
            nrb_bus::role_names(&wanted),
            nrb_bus::role_names(&wanted).replace(", ", ",")
        )));
    }
    let logs = o.out.join("logs");
    std::fs::create_dir_all(&logs)
        .with_context(|| format!("cannot create {}", logs.display()))
        .map_err(Failure::Internal)?;
    let scenario = o.out.join("scenario.toml");
    std::fs::write(&scenario, &offer.scenario_toml)
        .with_context(|| format!("cannot write {}", scenario.display()))
        .map_err(Failure::Internal)?;
    crate::load_scenario(&scenario)?;
    let run_id = offer.run_id.clone();
    if !o.quiet {
        eprintln!(
            "joining run {run_id} of host {}: {} here",
            offer.host,
            nrb_bus::role_names(&roles)
        );
    }
    let end = supervise(o, &offer, &roles, &scenario, &logs).map_err(Failure::Internal)?;
    match end {
        None => Ok(()),
        Some(end) => crate::run_end(end),
    }
}

/// Starts the gateway and the roles, and supervises them. `None`: every process finished.
fn supervise(
    o: &JoinOptions,
    offer: &Offer,
    roles: &[Role],
    scenario: &std::path::Path,
    logs: &std::path::Path,
) -> anyhow::Result<Option<RunEnd>> {
    let run_id = &offer.run_id;
    // For SIGINT / SIGTERM, as `nrb run` has; no heartbeat, no role.
    let bus = Bus::stand_in(run_id, "join")?;
    let flags = RoleFlags {
        seed: Some(offer.seed),
        iterations: offer.iterations,
        replan_deviation: offer.replan_deviation,
        realtime: offer.realtime,
        expect: &offer.expect,
        barrier_timeout: Some(offer.barrier_timeout_s),
    };
    let here: Vec<&str> = roles
        .iter()
        .copied()
        .chain([Role::Gateway])
        .map(Role::name)
        .collect();
    let mut gateway_flags = flags.of(Role::Gateway);
    gateway_flags.extend([
        "--connect".into(),
        o.endpoint.clone().into(),
        "--here".into(),
        here.join(",").into(),
        "--there".into(),
        offer.local.join(",").into(),
    ]);
    if let Some(k) = &o.key_file {
        gateway_flags.extend(["--key-file".into(), k.clone().into_os_string()]);
    }
    let mut procs: Vec<Proc> = Vec::new();
    let mut start = |role: Role, extra: Vec<std::ffi::OsString>| -> anyhow::Result<()> {
        let log = logs.join(format!("{role}.log"));
        let spawned = spawn::spawn_role(role, run_id, scenario, &extra, &log)?;
        procs.push(Proc {
            name: role,
            child: spawned.child,
            status: None,
            log: spawned.log,
            peak_rss_kb: 0,
        });
        Ok(())
    };
    let mut started = start(Role::Gateway, gateway_flags);
    for role in roles {
        if started.is_ok() {
            started = start(*role, flags.of(*role));
        }
    }
    let mut end = None;
    let result = started.and_then(|()| {
        loop {
            std::thread::sleep(Duration::from_millis(50));
            if bus.termination_requested() {
                end = Some(RunEnd::Interrupted);
                return Ok(());
            }
            let (failed_first, all_done) = look(&mut procs)?;
            if let Some(k) = failed_first {
                end = Some(failed(&mut procs[k]));
                return Ok(());
            }
            if all_done {
                return Ok(());
            }
        }
    });
    let stopping = Instant::now();
    stop_all(&mut procs)?;
    bus.cleanup_dead();
    drop(bus);
    let swept = nrb_bus::sweep_run(run_id).len();
    result?;
    if !o.quiet {
        let exits: Vec<String> = procs
            .iter()
            .map(|p| {
                format!(
                    "{} {}",
                    p.name,
                    p.status.map_or("not reaped".into(), crate::run::describe)
                )
            })
            .collect();
        eprintln!("processes:        {}", exits.join(", "));
        if swept > 0 {
            eprintln!("shared memory:    removed {swept} files that killed processes left");
        }
        eprintln!(
            "logs:             {} (stopped in {:.2} s)",
            logs.display(),
            stopping.elapsed().as_secs_f64()
        );
    }
    Ok(end)
}
