//! `nrb plan`: runs NRB-RRT* on a scenario (the size dispatch lives in the planner library) with
//! a time budget and a progress callback, and fills in the planning time.

use std::time::Instant;

use nrb_core::Scenario;
use nrb_planner::{PlanOptions, PlanReport, plan_scenario};

pub use nrb_planner::supported;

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
