//! `nrb replay FILE.mcap [--nodes perception,controller]`: feeds the recorded inputs of the chosen
//! processes back into freshly started real processes over the bus and compares every output
//! with the recording, bit for bit. This process plays the parts of the run that are not
//! replayed (the sim always, the planner, and perception or the controller when only the other
//! one is replayed), each as its own bus node so the processes see the peers they expect; what it
//! sends are the recorded messages themselves, decoded through the protocol's types.

use std::ffi::OsString;
use std::path::Path;
use std::process::Child;

use anyhow::{Context, bail};
use nrb_bus::msg::{ControlInput, Measurement, StateEstimate, Trajectory};
use nrb_bus::{Bus, Role, topic};
use nrb_nodes::task::{PerceptionTask, SimTask};
use nrb_nodes::{END, wait_for_participants};

use crate::spawn;

/// The first difference between the recording and the replay.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    pub topic: String,
    pub step: u64,
    pub field: String,
    pub recorded: String,
    pub replayed: String,
}

/// What a replay needs from a recording, decoded.
#[derive(Debug)]
pub struct Recording {
    /// The scenario file's text as the run read it.
    pub toml: String,
    /// The controller's replanning threshold the run had, as given on its command line.
    pub replan_deviation: Option<String>,
    pub measurements: Vec<Measurement>,
    pub estimates: Vec<StateEstimate>,
    pub inputs: Vec<ControlInput>,
    pub trajectories: Vec<Box<Trajectory>>,
    /// Why the file was read only in part (a cut or damaged file): replay compares what it holds.
    pub truncated: Option<String>,
}

fn unboxed<T: Copy>(v: Vec<Box<T>>) -> Vec<T> {
    v.into_iter().map(|b| *b).collect()
}

/// Reads a recording for replay: bad input if it is not one, or if a message it holds does not
/// fit its topic's type (the error names the topic, the log time and the field).
pub fn load(file: &Path) -> anyhow::Result<Recording> {
    let bytes = std::fs::read(file).with_context(|| format!("cannot read {}", file.display()))?;
    let rec = nrb_nodes::playback::read(&bytes)
        .with_context(|| format!("{} is not a recording", file.display()))?;
    let toml = rec
        .metadata
        .get("scenario")
        .and_then(|m| m.get("toml"))
        .with_context(|| {
            format!(
                "{}: no scenario metadata (not written by nrb run?)",
                file.display()
            )
        })?
        .clone();
    let context = || format!("{}: a damaged message", file.display());
    Ok(Recording {
        toml,
        replan_deviation: rec
            .metadata
            .get("run")
            .and_then(|m| m.get("replan_deviation"))
            .cloned(),
        measurements: unboxed(rec.decoded(topic::MEASUREMENT).with_context(context)?),
        estimates: unboxed(rec.decoded(topic::ESTIMATE).with_context(context)?),
        inputs: unboxed(rec.decoded(topic::INPUT).with_context(context)?),
        trajectories: rec.decoded(topic::TRAJECTORY).with_context(context)?,
        truncated: rec.truncated.clone(),
    })
}

fn show(v: f64) -> String {
    format!("{v:?} (bits {:#018x})", v.to_bits())
}

fn compare(topic: &str, step: u64, field: &str, a: &[f64], b: &[f64]) -> Option<Divergence> {
    if a.len() != b.len() {
        return Some(Divergence {
            topic: topic.into(),
            step,
            field: format!("{field} length"),
            recorded: a.len().to_string(),
            replayed: b.len().to_string(),
        });
    }
    a.iter()
        .zip(b)
        .position(|(x, y)| x.to_bits() != y.to_bits())
        .map(|i| Divergence {
            topic: topic.into(),
            step,
            field: format!("{field}[{i}]"),
            recorded: show(a[i]),
            replayed: show(b[i]),
        })
}

fn differs(topic: &str, step: u64, field: &str, a: u64, b: u64) -> Option<Divergence> {
    (a != b).then(|| Divergence {
        topic: topic.into(),
        step,
        field: field.into(),
        recorded: a.to_string(),
        replayed: b.to_string(),
    })
}

fn compare_estimate(rec: &StateEstimate, e: &StateEstimate) -> Option<Divergence> {
    let topic = topic::ESTIMATE.mcap;
    let (n, m) = (rec.len as usize, e.len as usize);
    differs(topic, rec.t, "t", rec.t, e.t)
        .or_else(|| compare(topic, rec.t, "mean", &rec.mean[..n], &e.mean[..m]))
        .or_else(|| {
            compare(
                topic,
                rec.t,
                "covariance",
                &rec.covariance[..n * n],
                &e.covariance[..m * m],
            )
        })
}

fn compare_input(rec: &ControlInput, u: &ControlInput) -> Option<Divergence> {
    let topic = topic::INPUT.mcap;
    differs(topic, rec.t, "t", rec.t, u.t)
        .or_else(|| compare(topic, rec.t, "u", &rec.u, &u.u))
        .or_else(|| {
            differs(
                topic,
                rec.t,
                "status_code",
                rec.status.into(),
                u.status.into(),
            )
        })
        .or_else(|| {
            differs(
                topic,
                rec.t,
                "iterations",
                rec.iterations.into(),
                u.iterations.into(),
            )
        })
}

/// Kills the replayed processes on every exit path.
struct Children(Vec<(Role, Child, spawn::Log)>);

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c, _) in self.0.iter_mut() {
            if c.try_wait().ok().flatten().is_none() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// Bad input when the nodes cannot be replayed, or the recording lacks what replaying them
/// needs (a damaged or cut file): said before anything runs, so that a missing message is never
/// reported as a divergence.
pub fn check(rec: &Recording, nodes: &[Role]) -> anyhow::Result<()> {
    let perception = nodes.contains(&Role::Perception);
    let controller = nodes.contains(&Role::Controller);
    if let Some(n) = nodes
        .iter()
        .find(|n| !matches!(n, Role::Perception | Role::Controller))
    {
        bail!("--nodes: {n} cannot be replayed (perception and controller can)");
    }
    if !perception && !controller {
        bail!("--nodes: choose perception, controller or both");
    }
    let steps = rec.inputs.len();
    // Why a message is missing, where the reader found out: a damaged or cut file.
    let why = rec
        .truncated
        .as_ref()
        .map_or("damaged or cut?".to_string(), |w| format!("it is cut: {w}"));
    if controller && rec.trajectories.is_empty() {
        bail!("the recording has no /planner/trajectory to give the controller ({why})");
    }
    if steps == 0 {
        // Nothing to compare; and a process that starts only to be told the run is over may
        // end before a reader here has connected to it (iceoryx2 connects a reader to a
        // writer when it reads), which would read as a lost process.
        bail!(
            "the recording ends before the loop's first control input: nothing to replay ({why})"
        );
    }
    if rec.estimates.len() < steps || (perception && rec.measurements.len() < steps) {
        bail!(
            "the recording holds {} inputs but only {} estimates and {} measurements: it was cut",
            steps,
            rec.estimates.len(),
            rec.measurements.len()
        );
    }
    Ok(())
}

/// Replays `nodes` (perception and/or controller). Returns the number of compared messages, or
/// the first divergence.
pub fn replay(
    rec: &Recording,
    nodes: &[Role],
    log_dir: &Path,
) -> anyhow::Result<Result<usize, Divergence>> {
    check(rec, nodes)?;
    let run_id = spawn::run_id("replay");
    let result = replay_on(rec, nodes, log_dir, &run_id);
    // Every process and port of the replay is gone by now.
    nrb_bus::sweep_run(&run_id);
    result
}

fn replay_on(
    rec: &Recording,
    nodes: &[Role],
    log_dir: &Path,
    run_id: &str,
) -> anyhow::Result<Result<usize, Divergence>> {
    let perception = nodes.contains(&Role::Perception);
    let controller = nodes.contains(&Role::Controller);
    let steps = rec.inputs.len();

    std::fs::create_dir_all(log_dir)?;
    let scenario_path = log_dir.join("scenario.toml");
    std::fs::write(&scenario_path, &rec.toml)?;
    // The parts this process plays, each its own node.
    let sim = Bus::join(run_id, Role::Sim.name())?;
    let join = |wanted: bool, r: Role| wanted.then(|| Bus::join(run_id, r.name())).transpose();
    let planner = join(controller, Role::Planner)?;
    let fake_perception = join(!perception, Role::Perception)?;
    let fake_controller = join(!controller, Role::Controller)?;

    let y_tx = sim.sender(topic::MEASUREMENT)?;
    let est_rx = sim.receiver(topic::ESTIMATE)?;
    let u_rx = sim.receiver(topic::INPUT)?;
    let traj_tx = planner
        .as_ref()
        .map(|b| b.sender(topic::TRAJECTORY))
        .transpose()?;
    let req_rx = planner
        .as_ref()
        .map(|b| b.receiver(topic::REQUEST))
        .transpose()?;
    let est_tx = fake_perception
        .as_ref()
        .map(|b| b.sender(topic::ESTIMATE))
        .transpose()?;
    let u_tx = fake_controller
        .as_ref()
        .map(|b| b.sender(topic::INPUT))
        .transpose()?;

    let mut children = Children(Vec::new());
    let mut expect = Vec::new();
    for (role, wanted) in [
        (Role::Perception, perception),
        (Role::Controller, controller),
    ] {
        if !wanted {
            continue;
        }
        expect.push(role);
        let mut extra: Vec<OsString> = Vec::new();
        // Run as recorded: the controller's replanning threshold changes what it computes.
        if role == Role::Controller
            && let Some(d) = &rec.replan_deviation
        {
            extra.extend(["--replan-deviation".into(), d.into()]);
        }
        let log = log_dir.join(format!("{role}.log"));
        let spawned = spawn::spawn_role(role, run_id, &scenario_path, &extra, &log)?;
        children.0.push((role, spawned.child, spawned.log));
    }
    wait_for_participants(&sim, &expect)?;
    if let Some(tx) = &traj_tx {
        tx.send(&rec.trajectories[0])?;
    }
    let live: Vec<Role> = children.0.iter().map(|(r, _, _)| *r).collect();
    let mut compared = 0;
    let mut next_reference = 1;
    for t in 0..steps {
        if perception {
            y_tx.send(&rec.measurements[t])?;
            let e = est_rx.recv(&sim, &[Role::Perception])?;
            if let Some(d) = compare_estimate(&rec.estimates[t], &e) {
                return Ok(Err(d));
            }
            compared += 1;
        } else if let Some(tx) = &est_tx {
            tx.send(&rec.estimates[t])?;
        }
        if controller {
            // The controller may ask for a new plan before it answers: it gets the next recorded
            // reference, as the planner gave it then.
            let mut got: Option<ControlInput> = None;
            let mut failure: Option<anyhow::Error> = None;
            let (Some(req), Some(tx)) = (&req_rx, &traj_tx) else {
                bail!("internal: the planner part is missing");
            };
            let receivers: [&dyn nrb_bus::Wakeable; 2] = [&u_rx, req];
            sim.wait_loop(&receivers, std::time::Duration::from_millis(100), || {
                while let Some(_r) = req.try_recv()? {
                    match rec.trajectories.get(next_reference) {
                        Some(r) => tx.send(r)?,
                        None => {
                            failure = Some(anyhow::anyhow!(
                                "the controller asked for plan {} but the recording has {}",
                                next_reference + 1,
                                rec.trajectories.len()
                            ));
                            return Ok(false);
                        }
                    };
                    next_reference += 1;
                }
                if let Some(u) = u_rx.try_recv()? {
                    got = Some(u);
                    return Ok(false);
                }
                let missing = sim.missing(&live)?;
                if !missing.is_empty() {
                    failure = Some(anyhow::anyhow!(
                        "lost {} during the replay",
                        nrb_bus::role_names(&missing)
                    ));
                    return Ok(false);
                }
                Ok::<bool, anyhow::Error>(true)
            })?;
            if let Some(e) = failure {
                return Err(e);
            }
            let u = got.context("no input")?;
            if let Some(d) = compare_input(&rec.inputs[t], &u) {
                return Ok(Err(d));
            }
            compared += 1;
        } else if let Some(tx) = &u_tx {
            tx.send(&rec.inputs[t])?;
        }
    }
    // The end markers, as the sim and perception send them.
    if perception {
        y_tx.send(&SimTask::end())?;
        let e = est_rx.recv(&sim, &[Role::Perception])?;
        if e.t != END {
            bail!("perception sent step {} after the last measurement", e.t);
        }
    } else if let Some(tx) = &est_tx {
        tx.send(&PerceptionTask::end())?;
    }
    for (role, c, log) in children.0.iter_mut() {
        let status = c.wait()?;
        if !status.success() {
            bail!(
                "the replayed {role} process failed: {status}; its last lines:\n{}",
                log.tail(5)
            );
        }
    }
    Ok(Ok(compared))
}
