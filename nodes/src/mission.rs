//! One closed-loop mission in this process, with the same libraries and the same order of
//! operations as the processes (README, "Timing"): plant → measurement → UKF (or the raw
//! measurement) → tracking NMPC → plant. The Monte Carlo runs thousands of these in parallel.

use anyhow::{Context, bail};
use nalgebra::{DMatrix, SVector};
use nrb_controller::{NmpcConfig, Terminal, Tracker};
use nrb_core::scenario::ProcessGain;
use nrb_core::{Distribution, Scenario};
use nrb_perception::AnyUkf;
use nrb_planner::PlanReport;
use nrb_sim::{Outcome, Plant};

/// The planned reference: robot states from step 0 and the planned inputs.
#[derive(Debug, Clone)]
pub struct Reference {
    pub states: Vec<Vec<f64>>,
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
            states: r
                .trajectory
                .iter()
                .map(|p| p.mean[..robot_dim].to_vec())
                .collect(),
            inputs: r.trajectory.iter().filter_map(|p| p.input).collect(),
            cost: r.cost.unwrap_or(f64::NAN),
        })
    }

    /// From the JSON of `nrb plan --out`.
    pub fn from_plan_json(v: &serde_json::Value, robot_dim: usize) -> anyhow::Result<Self> {
        if v["status"] != "found" {
            bail!("the plan has status {} (no path to the goal)", v["status"]);
        }
        let traj = v["trajectory"]
            .as_array()
            .context("the plan has no `trajectory`")?;
        let mut states = Vec::with_capacity(traj.len());
        let mut inputs = Vec::with_capacity(traj.len());
        for (k, p) in traj.iter().enumerate() {
            let mean: Vec<f64> = p["mean"]
                .as_array()
                .with_context(|| format!("trajectory[{k}].mean"))?
                .iter()
                .map(|x| x.as_f64().unwrap_or(f64::NAN))
                .collect();
            if mean.len() < robot_dim || mean.iter().any(|x| !x.is_finite()) {
                bail!("trajectory[{k}].mean: expected {robot_dim} finite numbers at least");
            }
            states.push(mean[..robot_dim].to_vec());
            if let Some(u) = p["input"].as_array() {
                let u: Vec<f64> = u.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect();
                if u.len() == 2 {
                    inputs.push([u[0], u[1]]);
                }
            }
        }
        if states.is_empty() {
            bail!("the plan's trajectory is empty");
        }
        Ok(Self {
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

/// What the controller sees: the UKF's estimate, or the raw measurement (full-state sensors).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Estimator {
    Ukf,
    None,
}

/// The scenario with `Σw = level·I` on the robot's states (a tracked obstacle keeps its
/// scenario noise), `Σv = level·I`, no cross-correlation, and `distribution`.
pub fn with_noise(
    s: &Scenario,
    distribution: Distribution,
    level: f64,
) -> anyhow::Result<Scenario> {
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

/// Runs one mission with the plant seeded by `seed`.
pub fn run(
    s: &Scenario,
    reference: &Reference,
    seed: u64,
    estimator: Estimator,
    keep_path: bool,
) -> anyhow::Result<Trial> {
    match s.model.robot_dim() {
        3 => run_sized::<3>(s, reference, seed, estimator, keep_path),
        4 => run_sized::<4>(s, reference, seed, estimator, keep_path),
        n => bail!("no tracking controller for a {n}-state robot"),
    }
}

fn run_sized<const NX: usize>(
    s: &Scenario,
    reference: &Reference,
    seed: u64,
    estimator: Estimator,
    keep_path: bool,
) -> anyhow::Result<Trial> {
    if estimator == Estimator::None && !matches!(s.sensor, nrb_core::SensorModel::FullState) {
        bail!(
            "--estimator none needs a full-state sensor; this scenario measures range and bearing"
        );
    }
    let states: Vec<SVector<f64, NX>> = reference
        .states
        .iter()
        .map(|x| SVector::from_fn(|i, _| x[i]))
        .collect();
    let cfg = NmpcConfig::<NX, 2>::from_scenario(s, &s.tracking, Terminal::Free)?;
    let mut tracker = Tracker::<NX, 2>::new(s.robot(), cfg, s.tracking.horizon, usize::MAX)?;
    tracker.set_reference(0, &states, 0);
    let mut ukf = AnyUkf::from_scenario(s)?;
    let mut plant = Plant::new(s, seed);
    let mut y = vec![0.0; plant.output_dim()];
    let mut y_prev = y.clone();
    let mut u_prev = [0.0; 2];
    let mut trial = Trial {
        outcome: Outcome::Running,
        steps: 0,
        min_clearance: plant.clearance(),
        input_cost: 0.0,
        path: Vec::new(),
        nmpc_iterations: 0,
        nmpc_unconverged: 0,
    };
    let mut outcome = plant.outcome();
    while !outcome.is_terminal() {
        let t = plant.step_index();
        if keep_path {
            trial.path.push([plant.state()[0], plant.state()[1]]);
        }
        plant.measure(&mut y);
        let x_hat: SVector<f64, NX> = match estimator {
            Estimator::Ukf => {
                if t > 0 {
                    ukf.predict(&u_prev, Some(&y_prev))?;
                }
                ukf.update(&y)?;
                SVector::from_fn(|i, _| ukf.mean()[i])
            }
            Estimator::None => SVector::from_fn(|i, _| y[i]),
        };
        tracker.mark_fresh(t);
        let cmd = tracker.control(t, &x_hat, &mut || false);
        match (&cmd.stop, &cmd.report) {
            (None, Some(r)) => {
                trial.nmpc_iterations += r.iterations;
                trial.nmpc_unconverged +=
                    usize::from(r.status != nrb_controller::SolveStatus::Converged);
            }
            _ => trial.nmpc_unconverged += 1,
        }
        u_prev = [cmd.u[0], cmd.u[1]];
        trial.input_cost += input_cost(s, &u_prev);
        y_prev.copy_from_slice(&y);
        outcome = plant.apply(&u_prev)?;
        trial.min_clearance = trial.min_clearance.min(plant.clearance());
    }
    if keep_path {
        trial.path.push([plant.state()[0], plant.state()[1]]);
    }
    trial.outcome = outcome;
    trial.steps = plant.step_index();
    Ok(trial)
}
