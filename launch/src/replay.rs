//! `nrb replay FILE.mcap [--nodes perception,controller]`: feeds the recorded inputs of the chosen
//! processes back into freshly started real processes over the bus and compares every output
//! with the recording, bit for bit. This process plays the parts of the run that are not
//! replayed (the sim always, the planner, and perception or the controller when only the other
//! one is replayed), each as its own bus node so the processes see the peers they expect.

use std::fs::File;
use std::path::Path;
use std::process::{Child, Command, Stdio};

use anyhow::{Context, bail};
use nrb_bus::Bus;
use nrb_bus::msg::{
    ControlInput, MAX_OUTPUTS, MAX_REFERENCE, MAX_STATE, Measurement, PlanRequest, ReferencePoint,
    StateEstimate, Trajectory,
};
use nrb_nodes::playback::Recorded;
use nrb_nodes::wire::f64_of;
use nrb_nodes::{END, wait_for_participants};
use serde_json::Value;

/// The first difference between the recording and the replay.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    pub topic: String,
    pub step: u64,
    pub field: String,
    pub recorded: String,
    pub replayed: String,
}

fn show(v: f64) -> String {
    format!("{v:?} (bits {:#018x})", v.to_bits())
}

fn floats(v: &Value, what: &str) -> anyhow::Result<Vec<f64>> {
    v.as_array()
        .with_context(|| format!("{what}: not an array"))?
        .iter()
        .map(|x| f64_of(x).with_context(|| format!("{what}: not a number")))
        .collect()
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

fn compare_estimate(rec: &Value, e: &StateEstimate) -> anyhow::Result<Option<Divergence>> {
    let t = rec["t"].as_u64().context("estimate without t")?;
    if e.t != t {
        return Ok(Some(Divergence {
            topic: "/perception/estimate".into(),
            step: t,
            field: "t".into(),
            recorded: t.to_string(),
            replayed: e.t.to_string(),
        }));
    }
    let n = e.len as usize;
    let mean = floats(&rec["mean"], "estimate mean")?;
    if let Some(d) = compare("/perception/estimate", t, "mean", &mean, &e.mean[..n]) {
        return Ok(Some(d));
    }
    let mut cov = Vec::new();
    for row in rec["covariance"].as_array().into_iter().flatten() {
        cov.extend(floats(row, "estimate covariance")?);
    }
    Ok(compare(
        "/perception/estimate",
        t,
        "covariance",
        &cov,
        &e.covariance[..n * n],
    ))
}

fn compare_input(rec: &Value, u: &ControlInput) -> anyhow::Result<Option<Divergence>> {
    let t = rec["t"].as_u64().context("input without t")?;
    let d = |field: &str, a: String, b: String| Divergence {
        topic: "/controller/input".into(),
        step: t,
        field: field.into(),
        recorded: a,
        replayed: b,
    };
    if u.t != t {
        return Ok(Some(d("t", t.to_string(), u.t.to_string())));
    }
    if let Some(x) = compare(
        "/controller/input",
        t,
        "u",
        &floats(&rec["u"], "input u")?,
        &u.u,
    ) {
        return Ok(Some(x));
    }
    let status = rec["status_code"].as_u64().unwrap_or(u64::MAX);
    if status != u64::from(u.status) {
        return Ok(Some(d(
            "status_code",
            status.to_string(),
            u.status.to_string(),
        )));
    }
    let it = rec["iterations"].as_u64().unwrap_or(u64::MAX);
    if it != u64::from(u.iterations) {
        return Ok(Some(d(
            "iterations",
            it.to_string(),
            u.iterations.to_string(),
        )));
    }
    Ok(None)
}

fn measurement_msg(v: &Value) -> anyhow::Result<Measurement> {
    let t = v["t"].as_u64().context("measurement without t")?;
    let y = floats(&v["y"], "measurement y")?;
    if y.len() > MAX_OUTPUTS {
        bail!("measurement with {} outputs", y.len());
    }
    let mut m = Measurement {
        t,
        len: y.len() as u32,
        _reserved: 0,
        y: [0.0; MAX_OUTPUTS],
    };
    m.y[..y.len()].copy_from_slice(&y);
    Ok(m)
}

fn estimate_msg(v: &Value) -> anyhow::Result<StateEstimate> {
    let t = v["t"].as_u64().context("estimate without t")?;
    let mean = floats(&v["mean"], "estimate mean")?;
    let n = mean.len();
    if n > MAX_STATE {
        bail!("estimate with {n} states");
    }
    let mut e = StateEstimate {
        t,
        len: n as u32,
        status: v["status"].as_u64().unwrap_or(0) as u32,
        mean: [0.0; MAX_STATE],
        covariance: [0.0; MAX_STATE * MAX_STATE],
    };
    e.mean[..n].copy_from_slice(&mean);
    let mut k = 0;
    for row in v["covariance"].as_array().into_iter().flatten() {
        for x in floats(row, "estimate covariance")? {
            if k < n * n {
                e.covariance[k] = x;
            }
            k += 1;
        }
    }
    Ok(e)
}

fn input_msg(v: &Value) -> anyhow::Result<ControlInput> {
    let u = floats(&v["u"], "input u")?;
    Ok(ControlInput {
        t: v["t"].as_u64().context("input without t")?,
        u: [u[0], u[1]],
        status: v["status_code"].as_u64().unwrap_or(0) as u32,
        iterations: v["iterations"].as_u64().unwrap_or(0) as u32,
        solve_ns: (v["solve_seconds"].as_f64().unwrap_or(0.0) * 1e9) as u64,
    })
}

fn trajectory_msg(v: &Value) -> anyhow::Result<Box<Trajectory>> {
    let mut msg = Trajectory::empty(v["found"] == true, f64_of(&v["cost"]).unwrap_or(f64::NAN));
    for (k, p) in v["points"]
        .as_array()
        .into_iter()
        .flatten()
        .take(MAX_REFERENCE)
        .enumerate()
    {
        let x = floats(&p["x"], "reference x")?;
        let u = floats(&p["u"], "reference u")?;
        let c = floats(&p["p_xy"], "reference p_xy")?;
        msg.points[k] = ReferencePoint {
            step: p["step"].as_u64().unwrap_or(k as u64),
            x: [x[0], x[1], x[2], x[3]],
            u: [u[0], u[1]],
            p_xy: [c[0], c[1], c[2], c[3]],
        };
        msg.len = k as u32 + 1;
    }
    Ok(msg)
}

/// Kills the replayed processes on every exit path.
struct Children(Vec<(String, Child)>);

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in self.0.iter_mut() {
            if c.try_wait().ok().flatten().is_none() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// Replays `nodes` (perception and/or controller). Returns the number of compared messages, or
/// the first divergence.
/// Reads a recording for replay: bad input if it is not one.
pub fn load(file: &Path) -> anyhow::Result<Recorded> {
    let bytes = std::fs::read(file).with_context(|| format!("cannot read {}", file.display()))?;
    let rec = nrb_nodes::playback::read(&bytes)
        .with_context(|| format!("{} is not a recording", file.display()))?;
    if !rec
        .metadata
        .get("scenario")
        .is_some_and(|m| m.contains_key("toml"))
    {
        bail!(
            "{}: no scenario metadata (not written by nrb run?)",
            file.display()
        );
    }
    Ok(rec)
}

pub fn replay(
    file: &Path,
    rec: &Recorded,
    nodes: &[String],
    log_dir: &Path,
) -> anyhow::Result<Result<usize, Divergence>> {
    let toml = rec
        .metadata
        .get("scenario")
        .and_then(|m| m.get("toml"))
        .with_context(|| format!("{}: no scenario metadata", file.display()))?;
    let perception = nodes.iter().any(|n| n == "perception");
    let controller = nodes.iter().any(|n| n == "controller");
    if !perception && !controller {
        bail!("--nodes: choose perception, controller or both");
    }
    if let Some(n) = nodes
        .iter()
        .find(|n| *n != "perception" && *n != "controller")
    {
        bail!("--nodes: {n} cannot be replayed (perception and controller can)");
    }
    let measurements: Vec<&Value> = rec.on("/sim/measurement").map(|m| &m.json).collect();
    let estimates: Vec<&Value> = rec.on("/perception/estimate").map(|m| &m.json).collect();
    let inputs: Vec<&Value> = rec.on("/controller/input").map(|m| &m.json).collect();
    let trajectories: Vec<&Value> = rec.on("/planner/trajectory").map(|m| &m.json).collect();
    let reference = trajectories.first().copied();
    if controller && reference.is_none() {
        bail!(
            "{}: no /planner/trajectory to give the controller",
            file.display()
        );
    }

    std::fs::create_dir_all(log_dir)?;
    let scenario_path = log_dir.join("scenario.toml");
    std::fs::write(&scenario_path, toml)?;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let run_id = format!("replay{}-{nanos}", std::process::id());
    // The parts this process plays, each its own node.
    let sim = Bus::join(&run_id, "sim")?;
    let join = |wanted: bool, name: &str| wanted.then(|| Bus::join(&run_id, name)).transpose();
    let planner = join(controller, "planner")?;
    let fake_perception = join(!perception, "perception")?;
    let fake_controller = join(!controller, "controller")?;

    let y_tx = sim.sender::<Measurement>("sim/measurement")?;
    let est_rx = sim.receiver::<StateEstimate>("perception/estimate")?;
    let u_rx = sim.receiver::<ControlInput>("controller/input")?;
    let traj_tx = planner
        .as_ref()
        .map(|b| b.sender::<Trajectory>("planner/trajectory"))
        .transpose()?;
    let req_rx = planner
        .as_ref()
        .map(|b| b.receiver::<PlanRequest>("planner/request"))
        .transpose()?;
    let est_tx = fake_perception
        .as_ref()
        .map(|b| b.sender::<StateEstimate>("perception/estimate"))
        .transpose()?;
    let u_tx = fake_controller
        .as_ref()
        .map(|b| b.sender::<ControlInput>("controller/input"))
        .transpose()?;

    let exe = std::env::current_exe()?;
    let mut children = Children(Vec::new());
    let mut expect = Vec::new();
    for (name, wanted) in [("perception", perception), ("controller", controller)] {
        if !wanted {
            continue;
        }
        expect.push(nrb_bus::msg::role_code(name));
        let mut cmd = Command::new(&exe);
        cmd.args(["node", name, "--run", &run_id, "--scenario"])
            .arg(&scenario_path);
        // Run as recorded: the controller's replanning threshold changes what it computes.
        if name == "controller"
            && let Some(d) = rec
                .metadata
                .get("run")
                .and_then(|m| m.get("replan_deviation"))
        {
            cmd.args(["--replan-deviation", d]);
        }
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(File::create(log_dir.join(format!("{name}.log")))?)
            .spawn()
            .with_context(|| format!("cannot start {name}"))?;
        children.0.push((name.to_string(), child));
    }
    wait_for_participants(&sim, &expect)?;
    if let (Some(tx), Some(r)) = (&traj_tx, reference) {
        tx.send(&*trajectory_msg(r)?)?;
    }
    let live: Vec<&str> = children.0.iter().map(|(n, _)| n.as_str()).collect();
    let mut compared = 0;
    let mut next_reference = 1;
    let steps = inputs.len();
    for t in 0..steps {
        if perception {
            let m = measurement_msg(measurements.get(t).context("recording ends early")?)?;
            y_tx.send(&m)?;
            let e = est_rx.recv(&sim, &["perception"])?;
            if let Some(d) = compare_estimate(estimates[t], &e)? {
                return Ok(Err(d));
            }
            compared += 1;
        } else if let Some(tx) = &est_tx {
            tx.send(&estimate_msg(
                estimates.get(t).context("recording ends early")?,
            )?)?;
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
                    match trajectories.get(next_reference) {
                        Some(v) => tx.send(&*trajectory_msg(v)?)?,
                        None => {
                            failure = Some(anyhow::anyhow!(
                                "the controller asked for plan {} but the recording has {}",
                                next_reference + 1,
                                trajectories.len()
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
                        missing.join(", ")
                    ));
                    return Ok(false);
                }
                Ok::<bool, anyhow::Error>(true)
            })?;
            if let Some(e) = failure {
                return Err(e);
            }
            let u = got.context("no input")?;
            if let Some(d) = compare_input(inputs[t], &u)? {
                return Ok(Err(d));
            }
            compared += 1;
        } else if let Some(tx) = &u_tx {
            tx.send(&input_msg(inputs[t])?)?;
        }
    }
    // The end markers, as the sim and perception send them.
    if perception {
        y_tx.send(&Measurement {
            t: END,
            len: 0,
            _reserved: 0,
            y: [0.0; MAX_OUTPUTS],
        })?;
        let e = est_rx.recv(&sim, &["perception"])?;
        if e.t != END {
            bail!("perception sent step {} after the last measurement", e.t);
        }
    } else if let Some(tx) = &est_tx {
        tx.send(&StateEstimate {
            t: END,
            len: 0,
            status: 0,
            mean: [0.0; MAX_STATE],
            covariance: [0.0; MAX_STATE * MAX_STATE],
        })?;
    }
    for (name, c) in children.0.iter_mut() {
        let status = c.wait()?;
        if !status.success() {
            bail!("the replayed {name} process failed: {status}");
        }
    }
    Ok(Ok(compared))
}
