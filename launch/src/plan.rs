//! `nrb plan`: runs NRB-RRT* on a scenario and writes the plan JSON of design.md §4.

use std::time::Instant;

use nrb_core::{CheckKind, Scenario};
use nrb_planner::{PlanReport, Planner};

/// Options from the command line (scenario defaults when absent).
#[derive(Debug, Clone, Copy)]
pub struct PlanOptions {
    pub iterations: usize,
    pub seed: u64,
    pub check: CheckKind,
    pub threads: usize,
    pub goal_nodes: Option<usize>,
    pub time_budget_s: Option<f64>,
}

fn plan_sized<const NX: usize, const NZ: usize, const P: usize>(
    s: &Scenario,
    o: PlanOptions,
    progress: &mut dyn FnMut(usize, usize, usize),
) -> anyhow::Result<PlanReport> {
    let started = Instant::now();
    let mut planner = Planner::<NX, NZ, P>::new(s, o.check, o.seed, o.threads)?;
    planner.run(o.iterations, o.goal_nodes, &mut |p| {
        progress(p.stats.iterations, p.nodes.len(), p.goal_nodes().len());
        o.time_budget_s
            .is_some_and(|b| started.elapsed().as_secs_f64() >= b)
    });
    Ok(PlanReport::new(
        &planner,
        s,
        o.seed,
        started.elapsed().as_secs_f64(),
    ))
}

/// Whether a planner is compiled for the scenario's (robot, joint state, outputs) sizes.
pub fn supported(s: &Scenario) -> bool {
    matches!(
        (s.model.robot_dim(), s.state_dim(), s.output_dim),
        (3, 3, 3) | (3, 5, 5) | (3, 7, 7) | (4, 6, 4) | (4, 4, 2) | (4, 6, 6)
    )
}

/// Plans with the planner compiled for the scenario's sizes.
pub fn plan(
    s: &Scenario,
    o: PlanOptions,
    progress: &mut dyn FnMut(usize, usize, usize),
) -> anyhow::Result<PlanReport> {
    match (s.model.robot_dim(), s.state_dim(), s.output_dim) {
        (3, 3, 3) => plan_sized::<3, 3, 3>(s, o, progress),
        (3, 5, 5) => plan_sized::<3, 5, 5>(s, o, progress),
        (3, 7, 7) => plan_sized::<3, 7, 7>(s, o, progress),
        (4, 6, 4) => plan_sized::<4, 6, 4>(s, o, progress),
        (4, 4, 2) => plan_sized::<4, 4, 2>(s, o, progress),
        (4, 6, 6) => plan_sized::<4, 6, 6>(s, o, progress),
        dims => anyhow::bail!("no planner is compiled for (robot, joint, outputs) = {dims:?}"),
    }
}
