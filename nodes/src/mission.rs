//! One Monte Carlo trial: a mission of the in-process runner ([`crate::inprocess`]) along a
//! given reference, summed up as a [`Trial`]; the reference from a plan, and the scenario with
//! the noise of a table cell.

use anyhow::{Context, bail};
use nalgebra::DMatrix;
use nrb_bus::Message;
use nrb_bus::msg::{MAX_REFERENCE, ReferencePoint, Trajectory};
use nrb_core::scenario::ProcessGain;
use nrb_core::{Family, Scenario};
use nrb_planner::PlanReport;
use nrb_sim::Outcome;

use crate::inprocess;
pub use crate::task::Estimator;
use crate::task::trajectory_msg;

/// The planned reference, as the controller receives it, with the planned inputs.
#[derive(Debug, Clone)]
pub struct Reference {
    pub trajectory: Box<Trajectory>,
    /// Robot states from step 0 (for plots).
    pub states: Vec<Vec<f64>>,
    /// The planned inputs (one per step but the last).
    pub inputs: Vec<[f64; 2]>,
    /// The planner's cost of this path.
    pub cost: f64,
}

impl Reference {
    pub fn from_report(r: &PlanReport, robot_dim: usize) -> anyhow::Result<Self> {
        if r.status != "found" {
            bail!("the plan found no path to the goal");
        }
        Ok(Self {
            trajectory: trajectory_msg(r, robot_dim, 0)?,
            states: r
                .trajectory
                .iter()
                .map(|p| p.mean[..robot_dim].to_vec())
                .collect(),
            inputs: r.trajectory.iter().filter_map(|p| p.input).collect(),
            cost: r.cost.unwrap_or(f64::NAN),
        })
    }

    /// From a reference message as the planner sent it (e.g. read from a recording).
    pub fn from_trajectory(trajectory: Box<Trajectory>, robot_dim: usize) -> Self {
        let points = &trajectory.points[..trajectory.len as usize];
        let states = points.iter().map(|p| p.x[..robot_dim].to_vec()).collect();
        let inputs = points[..points.len().saturating_sub(1)]
            .iter()
            .map(|p| p.u)
            .collect();
        Self {
            cost: trajectory.cost,
            states,
            inputs,
            trajectory,
        }
    }

    /// From the JSON of `nrb plan --out`.
    pub fn from_plan_json(v: &serde_json::Value, robot_dim: usize) -> anyhow::Result<Self> {
        if v["status"] != "found" {
            bail!("the plan has status {} (no path to the goal)", v["status"]);
        }
        let traj = v["trajectory"]
            .as_array()
            .context("the plan has no `trajectory`")?;
        if traj.len() > MAX_REFERENCE {
            bail!(
                "the plan's trajectory has {} steps; the controller takes at most {MAX_REFERENCE}",
                traj.len()
            );
        }
        let numbers = |x: &serde_json::Value| -> Option<Vec<f64>> {
            x.as_array()?
                .iter()
                .map(serde_json::Value::as_f64)
                .collect()
        };
        let mut trajectory = Trajectory::empty(true, v["cost"].as_f64().unwrap_or(f64::NAN));
        let mut states = Vec::with_capacity(traj.len());
        let mut inputs = Vec::with_capacity(traj.len());
        for (k, p) in traj.iter().enumerate() {
            let mean = numbers(&p["mean"])
                .filter(|m| m.len() >= robot_dim && m.iter().all(|x| x.is_finite()))
                .with_context(|| {
                    format!("trajectory[{k}].mean: expected {robot_dim} finite numbers at least")
                })?;
            let mut x = [0.0; 4];
            x[..robot_dim].copy_from_slice(&mean[..robot_dim]);
            let u = match &p["input"] {
                serde_json::Value::Null => None,
                u => Some(
                    numbers(u)
                        .filter(|u| u.len() == 2)
                        .map(|u| [u[0], u[1]])
                        .with_context(|| format!("trajectory[{k}].input: expected 2 numbers"))?,
                ),
            };
            let c = p["covariance"].as_array();
            let entry = |i: usize, j: usize| {
                c.and_then(|c| c.get(i)?.get(j)?.as_f64())
                    .unwrap_or(f64::NAN)
            };
            trajectory.points[k] = ReferencePoint {
                step: k as u64,
                x,
                u: u.unwrap_or([0.0; 2]),
                p_xy: [entry(0, 0), entry(0, 1), entry(1, 0), entry(1, 1)],
            };
            states.push(mean[..robot_dim].to_vec());
            inputs.extend(u);
        }
        if states.is_empty() {
            bail!("the plan's trajectory is empty");
        }
        trajectory.len = states.len() as u32;
        Ok(Self {
            trajectory,
            states,
            inputs,
            cost: v["cost"].as_f64().unwrap_or(f64::NAN),
        })
    }

    /// `Σ uᵀ R u` of the planned inputs with the tracking `R` (the cost the ratio is taken to).
    pub fn input_cost(&self, s: &Scenario) -> f64 {
        self.inputs.iter().map(|u| input_cost(s, u)).sum()
    }
}

fn input_cost(s: &Scenario, u: &[f64; 2]) -> f64 {
    let r = &s.tracking.r;
    (0..2)
        .map(|i| (0..2).map(|j| u[i] * r[(i, j)] * u[j]).sum::<f64>())
        .sum()
}

/// The scenario with `Σw = level·I` on the robot's states (a tracked obstacle keeps its
/// scenario noise), `Σv = level·I`, no cross-correlation, and `distribution`.
pub fn with_noise(s: &Scenario, distribution: Family, level: f64) -> anyhow::Result<Scenario> {
    if !(level.is_finite() && level > 0.0) {
        bail!("--cov must be a positive number, got {level}");
    }
    let mut out = s.clone();
    let n = s.state_dim();
    let nx = s.model.robot_dim();
    let p = s.output_dim;
    let mut process = s.noise.process.clone();
    for i in 0..nx {
        for j in 0..n {
            process[(i, j)] = 0.0;
            process[(j, i)] = 0.0;
        }
        process[(i, i)] = level;
    }
    let g = match s.noise.process_gain {
        ProcessGain::Dt => s.model.dt_s,
        ProcessGain::Unit => 1.0,
    };
    out.noise.distribution = distribution;
    out.noise.effective_process = &process * (g * g);
    out.noise.process = process;
    out.noise.measurement = DMatrix::identity(p, p) * level;
    out.noise.cross = DMatrix::zeros(n, p);
    out.noise.effective_cross = DMatrix::zeros(n, p);
    Ok(out)
}

/// The result of one mission.
#[derive(Debug, Clone)]
pub struct Trial {
    pub outcome: Outcome,
    pub steps: usize,
    pub min_clearance: f64,
    /// `Σ uᵀ R u` of the applied inputs (tracking `R`).
    pub input_cost: f64,
    /// True positions, when asked for.
    pub path: Vec<[f64; 2]>,
    /// SQP iterations summed over the steps, and the steps whose solve did not converge (or
    /// that commanded a safe stop).
    pub nmpc_iterations: usize,
    pub nmpc_unconverged: usize,
}

/// Runs one mission along `reference` with the plant seeded by `seed`.
pub fn run(
    s: &Scenario,
    reference: &Reference,
    seed: u64,
    estimator: Estimator,
    keep_path: bool,
) -> anyhow::Result<Trial> {
    let config = inprocess::Config {
        seed,
        estimator,
        ..inprocess::Config::of(s)
    };
    let mut trial = Trial {
        outcome: Outcome::Running,
        steps: 0,
        min_clearance: f64::INFINITY,
        input_cost: 0.0,
        path: Vec::new(),
        nmpc_iterations: 0,
        nmpc_unconverged: 0,
    };
    let end = inprocess::run(s, &config, Some(&reference.trajectory), &mut |m| match m {
        Message::Truth(t) if keep_path => trial.path.push([t.z[0], t.z[1]]),
        Message::Input(u) => {
            trial.nmpc_iterations += u.iterations as usize;
            trial.nmpc_unconverged += usize::from(u.status != 0);
            trial.input_cost += input_cost(s, &u.u);
        }
        Message::Event(e) => trial.min_clearance = trial.min_clearance.min(e.clearance),
        _ => {}
    })?;
    if keep_path {
        trial.path.push(end.final_position);
    }
    trial.min_clearance = end.initial_clearance.min(trial.min_clearance);
    trial.outcome = end.outcome;
    trial.steps = end.steps as usize;
    Ok(trial)
}
