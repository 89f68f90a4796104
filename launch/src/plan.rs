//! `nrb plan`: runs NRB-RRT* on a scenario (the size dispatch lives in the planner library) with
//! a time budget and a progress callback, fills in the planning time, and writes the plan JSON.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::ValueEnum;
use nrb_core::Scenario;
use nrb_planner::{PlanOptions, PlanReport, plan_scenario};

pub use nrb_planner::supported;

use crate::{Failure, load_scenario, unsupported};

pub fn plan(
    s: &Scenario,
    o: PlanOptions,
    time_budget_s: Option<f64>,
    progress: &mut dyn FnMut(usize, usize, usize),
) -> anyhow::Result<PlanReport> {
    let started = Instant::now();
    let mut report = plan_scenario(s, o, &mut |it, nodes, goals| {
        progress(it, nodes, goals);
        time_budget_s.is_some_and(|b| started.elapsed().as_secs_f64() >= b)
    })?;
    report.plan_seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum CheckArg {
    Dr,
    Gaussian,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AllocationArg {
    Uniform,
    Path,
    Iterative,
}

impl From<AllocationArg> for nrb_core::Allocation {
    fn from(a: AllocationArg) -> Self {
        match a {
            AllocationArg::Uniform => nrb_core::Allocation::Uniform,
            AllocationArg::Path => nrb_core::Allocation::Path,
            AllocationArg::Iterative => nrb_core::Allocation::Iterative,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CovarianceArg {
    Estimate,
    ClosedLoop,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EstimatorArg {
    Ukf,
    Ekf,
}

impl From<EstimatorArg> for nrb_core::scenario::PropagationEstimator {
    fn from(a: EstimatorArg) -> Self {
        match a {
            EstimatorArg::Ukf => nrb_core::scenario::PropagationEstimator::Ukf,
            EstimatorArg::Ekf => nrb_core::scenario::PropagationEstimator::Ekf,
        }
    }
}

/// `--neighbors`, `--resteer`, `--sampling`, `--edge-solver NAME`: through the enum's one table of
/// names.
fn parse_named<T: TryFrom<String, Error = String>>(name: &str) -> Result<T, String> {
    T::try_from(name.to_string())
}

/// Bad input when `--iterations N` asks for more than the scenario limits allow
/// (`nrb_core::scenario::limits`, the same check validation applies to `planner.iterations`).
pub fn check_iterations(s: &Scenario, iterations: Option<usize>) -> Result<(), Failure> {
    let Some(n) = iterations else {
        return Ok(());
    };
    if n == 0 {
        return Err(Failure::BadInput(anyhow::anyhow!(
            "--iterations must be at least 1"
        )));
    }
    nrb_core::scenario::limits::iterations(n, s.steering.horizon)
        .map_err(|why| Failure::BadInput(anyhow::anyhow!("--iterations {n}: {why}")))
}

/// The scenario with its risk allocation replaced by `allocation` (if given); bad input when
/// the scenario lacks what that allocation needs.
pub fn with_allocation(
    s: Scenario,
    allocation: Option<AllocationArg>,
) -> Result<Scenario, Failure> {
    let Some(a) = allocation else {
        return Ok(s);
    };
    let mut s = s;
    s.risk = s.risk.reallocated(a.into()).map_err(|why| {
        Failure::BadInput(anyhow::anyhow!(
            "--allocation {}: {why}",
            nrb_core::Allocation::from(a).name()
        ))
    })?;
    Ok(s)
}

/// `nrb plan`'s flags.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The scenario file (TOML).
    pub scenario: PathBuf,
    /// Iterations (default: the scenario's `planner.iterations`).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Sampling seed (default: the scenario's `planner.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Collision check (default: the scenario's `planner.check`).
    #[arg(long, value_enum)]
    pub check: Option<CheckArg>,
    /// Risk allocation (default: the scenario's `risk.allocation`).
    #[arg(long, value_enum)]
    pub allocation: Option<AllocationArg>,
    /// The covariance the check uses: the estimate's, or the true state's under tracking
    /// (default: the scenario's `planner.covariance`).
    #[arg(long, value_enum)]
    pub covariance: Option<CovarianceArg>,
    /// The filter that propagates the distributions along each edge (default: the scenario's
    /// `planner.estimator`).
    #[arg(long, value_enum)]
    pub estimator: Option<EstimatorArg>,
    /// The near nodes: `radius` (within the shrinking radius) or `k_nearest` (default: the
    /// scenario's `planner.neighbors`).
    #[arg(long, value_parser = parse_named::<nrb_core::scenario::Neighbors>)]
    pub neighbors: Option<nrb_core::scenario::Neighbors>,
    /// Where a rewired node's descendants are re-steered from: `cold` (the scenario's steering
    /// guess), `warm` (their old inputs) or `rollout` (their old inputs rolled out from the new
    /// start, no solve) (default: the scenario's `planner.resteer`).
    #[arg(long, value_parser = parse_named::<nrb_core::scenario::Resteer>)]
    pub resteer: Option<nrb_core::scenario::Resteer>,
    /// With rolled-out re-steers: how far (m) a node may end from the target it was made for; a
    /// rollout that ends farther, or fails otherwise, is steered back there cold (default: the
    /// scenario's `planner.rollout_reach_m`, or no bound).
    #[arg(long, value_name = "M")]
    pub rollout_reach: Option<f64>,
    /// Where samples are drawn once a path exists: `uniform` (everywhere) or `informed` (only
    /// where a node cheaper than the best goal node could be made) (default: the scenario's
    /// `planner.sampling`).
    #[arg(long, value_parser = parse_named::<nrb_core::scenario::Sampling>)]
    pub sampling: Option<nrb_core::scenario::Sampling>,
    /// The method of the cold edge solves: `sqp` or `interior_point` (IPOPT's algorithm)
    /// (default: the scenario's `planner.edge_solver`).
    #[arg(long, value_parser = parse_named::<nrb_core::scenario::SteeringSolver>)]
    pub edge_solver: Option<nrb_core::scenario::SteeringSolver>,
    /// Steering threads (the plan does not depend on it).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Stop once this many goal nodes exist; 0: never (default: the scenario's
    /// `planner.goal_nodes`).
    #[arg(long)]
    pub goal_nodes: Option<usize>,
    /// Write the JSON here instead of standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `nrb plan`: plans with the scenario's settings and the flags' overrides, writes the JSON.
pub fn command(a: &Args) -> Result<(), Failure> {
    let Args {
        scenario,
        iterations,
        seed,
        check,
        allocation,
        covariance,
        estimator,
        neighbors,
        resteer,
        rollout_reach,
        sampling,
        edge_solver,
        threads,
        goal_nodes,
        out,
    } = a.clone();
    let mut s = with_allocation(load_scenario(&scenario)?, allocation)?;
    if let Some(c) = covariance {
        use nrb_core::scenario::CovarianceModel;
        s.planner.covariance = match c {
            CovarianceArg::Estimate => CovarianceModel::Estimate,
            CovarianceArg::ClosedLoop => CovarianceModel::ClosedLoop,
        };
        if let Some(why) = s.planner.covariance.refusal(&s.noise) {
            return Err(Failure::BadInput(anyhow::anyhow!("--covariance: {why}")));
        }
    }
    if let Some(e) = estimator {
        s.planner.estimator = e.into();
    }
    if let Some(n) = neighbors {
        s.planner.neighbors = n;
    }
    if let Some(r) = resteer {
        s.planner.resteer = r;
        // A scenario's bound on rolled-out nodes means nothing to other re-steers (the JSON's
        // `rollout_reach_m` then says null).
        if r != nrb_core::scenario::Resteer::Rollout {
            s.planner.rollout_reach_m = None;
        }
    }
    if let Some(m) = rollout_reach {
        if let Some(why) = s.planner.resteer.reach_refusal(m) {
            return Err(Failure::BadInput(anyhow::anyhow!(
                "--rollout-reach {m}: {why}"
            )));
        }
        s.planner.rollout_reach_m = Some(m);
    }
    if let Some(r) = sampling {
        s.planner.sampling = r;
    }
    if let Some(e) = edge_solver {
        s.planner.edge_solver = e;
    }
    check_iterations(&s, iterations)?;
    if !supported(&s) {
        return Err(unsupported(&scenario, &s));
    }
    if threads == 0 {
        return Err(Failure::BadInput(anyhow::anyhow!(
            "--threads must be at least 1"
        )));
    }
    let options = nrb_planner::PlanOptions {
        iterations: iterations.unwrap_or(s.planner.iterations),
        seed: seed.unwrap_or(s.planner.seed),
        check: match check {
            Some(CheckArg::Dr) => nrb_core::CheckKind::Dr,
            Some(CheckArg::Gaussian) => nrb_core::CheckKind::Gaussian,
            None => s.planner.check,
        },
        threads,
        goal_nodes: match goal_nodes {
            Some(0) => None,
            Some(n) => Some(n),
            None => s.planner.goal_nodes,
        },
    };
    let mut progress = crate::progress::Progress::new();
    let report = plan(
        &s,
        options,
        s.planner.time_budget_s,
        &mut |it, nodes, goals| {
            progress.update(false, || {
                format!(
                    "planning: iteration {it}/{}, {nodes} nodes, {goals} in the goal",
                    options.iterations
                )
            });
        },
    )
    .map_err(Failure::Internal)?;
    // Informed sampling says how many draws it rejected: its few goal nodes are by design.
    let rejected = if s.planner.sampling == nrb_core::scenario::Sampling::Informed {
        format!(
            ", {} draws rejected by informed sampling",
            report.rejected_samples
        )
    } else {
        String::new()
    };
    progress.message(&format!(
        "plan: {} after {} iterations in {:.2} s, {} nodes, {} in the goal, cost {}{rejected}",
        report.status,
        report.iterations,
        report.plan_seconds,
        report.nodes,
        report.goal_nodes,
        report.cost.map_or("-".to_string(), |c| format!("{c:.3}"))
    ));
    if let Some(d) = &report.diagnosis {
        eprintln!("no path: {d}");
    }
    if let Some(w) = nrb_nodes::task::length_warning(&s, report.trajectory.len().saturating_sub(1))
    {
        eprintln!("{w}");
    }
    let json = serde_json::to_string(&report)
        .context("cannot serialize the plan")
        .map_err(Failure::Internal)?;
    match out {
        Some(path) => std::fs::write(&path, json)
            .with_context(|| format!("cannot write {}", path.display()))
            .map_err(Failure::Internal)?,
        None => outln!("{json}"),
    }
    if report.status == "found" {
        Ok(())
    } else {
        Err(Failure::Mission)
    }
}
