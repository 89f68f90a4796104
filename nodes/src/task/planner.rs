//! `PlannerTask`: NRB-RRT* as a task. It plans from the scenario's start distribution, or on a
//! request from the requested estimate with the obstacles moved to that step, and gives the
//! plan's reference trajectory, tree and progress as bus messages.

use nalgebra::{DMatrix, DVector};
use nrb_bus::msg::{
    MAX_REFERENCE, MAX_TREE, PlanProgress, PlanRequest, ReferencePoint, Trajectory, Tree, TreeNode,
};
use nrb_core::Scenario;
use nrb_planner::{PlanOptions, PlanReport, plan_scenario};

use super::TaskError;

/// Steering threads of the planner (the plan does not depend on it).
const THREADS: usize = 2;

#[derive(Debug)]
pub struct PlannerTask {
    scenario: Scenario,
    options: PlanOptions,
}

/// A plan and the step it starts at.
#[derive(Debug)]
pub struct Plan {
    pub report: PlanReport,
    pub start_step: u64,
    /// The robot's part of the joint state.
    pub robot_dim: usize,
}

impl Plan {
    pub fn trajectory(&self) -> Result<Box<Trajectory>, TaskError> {
        trajectory_msg(&self.report, self.robot_dim, self.start_step)
    }

    pub fn tree(&self) -> Box<Tree> {
        tree_msg(&self.report, self.robot_dim)
    }

    /// The last progress message of the planning round (`elapsed_ns` is the runner's).
    pub fn progress(&self, elapsed_ns: u64) -> PlanProgress {
        PlanProgress {
            iterations: self.report.iterations as u32,
            nodes: self.report.nodes as u32,
            goal_nodes: self.report.goal_nodes as u32,
            done: 1,
            best_cost: self.report.cost.unwrap_or(f64::NAN),
            elapsed_ns,
            reference_steps: self.report.trajectory.len().saturating_sub(1) as u32,
            _reserved: 0,
        }
    }

    /// A warning when the reference is longer than the sim runs (every run would time out).
    pub fn length_warning(&self, s: &Scenario) -> Option<String> {
        length_warning(s, self.report.trajectory.len().saturating_sub(1))
    }
}

/// A warning when a reference of `steps` steps is longer than `sim.max_steps`: the run, or
/// every Monte Carlo trial, stops on the step cap before the reference ends.
pub fn length_warning(s: &Scenario, steps: usize) -> Option<String> {
    (steps > s.sim.max_steps).then(|| {
        format!(
            "warning: the reference has {steps} steps but sim.max_steps = {}: the run times out before it ends (raise sim.max_steps)",
            s.sim.max_steps
        )
    })
}

impl PlannerTask {
    /// `iterations` overrides the scenario's `planner.iterations`.
    pub fn new(s: &Scenario, iterations: Option<usize>) -> Self {
        Self {
            options: PlanOptions {
                iterations: iterations.unwrap_or(s.planner.iterations),
                seed: s.planner.seed,
                check: s.planner.check,
                threads: THREADS,
                goal_nodes: s.planner.goal_nodes,
            },
            scenario: s.clone(),
        }
    }

    pub fn options(&self) -> PlanOptions {
        self.options
    }

    /// Plans from the start (`request` none) or from a request. `stop` sees (iterations, nodes,
    /// goal nodes) during planning and ends it early by returning true: the runner's time
    /// budget, progress messages and liveness checks live there.
    pub fn plan(
        &self,
        request: Option<&PlanRequest>,
        stop: &mut dyn FnMut(usize, usize, usize) -> bool,
    ) -> Result<Plan, TaskError> {
        let (report, start_step) = match request {
            None => (plan_scenario(&self.scenario, self.options, stop)?, 0),
            Some(r) => {
                let here = scenario_at(&self.scenario, r)?;
                (plan_scenario(&here, self.options, stop)?, r.t)
            }
        };
        Ok(Plan {
            report,
            start_step,
            robot_dim: self.scenario.model.robot_dim(),
        })
    }
}

/// The reference message of a plan (the robot part of the means, position covariances,
/// inputs), its steps counted from `start_step`.
pub fn trajectory_msg(
    report: &PlanReport,
    robot_dim: usize,
    start_step: u64,
) -> Result<Box<Trajectory>, TaskError> {
    // The planner builds no path longer than this (its `length` constraint); a report from
    // elsewhere that is longer is refused, never cut.
    if report.trajectory.len() > MAX_REFERENCE {
        return Err(TaskError::Mismatch {
            role: "planner",
            message: format!(
                "a reference of {} points; a trajectory message holds at most {MAX_REFERENCE}",
                report.trajectory.len()
            ),
        });
    }
    let mut msg = Trajectory::empty(report.status == "found", report.cost.unwrap_or(f64::NAN));
    for (k, p) in report.trajectory.iter().enumerate() {
        let mut x = [0.0; 4];
        x[..robot_dim].copy_from_slice(&p.mean[..robot_dim]);
        let c = &p.covariance;
        msg.points[k] = ReferencePoint {
            step: start_step + p.step as u64,
            x,
            u: p.input.unwrap_or([0.0; 2]),
            p_xy: [c[0][0], c[0][1], c[1][0], c[1][1]],
        };
        msg.len = k as u32 + 1;
    }
    Ok(msg)
}

// The planner's longest reference is what a trajectory message holds.
const _: () = assert!(MAX_REFERENCE == nrb_core::scenario::limits::REFERENCE_STEPS + 1);

/// The tree message of a plan (capped at `MAX_TREE` nodes, flagged then).
pub fn tree_msg(report: &PlanReport, robot_dim: usize) -> Box<Tree> {
    let mut msg = Tree::empty(
        report.iterations as u32,
        report.goal_nodes as u32,
        report.tree.len() > MAX_TREE,
    );
    for (k, n) in report.tree.iter().take(MAX_TREE).enumerate() {
        let mut x = [0.0; 4];
        x[..robot_dim].copy_from_slice(&n.mean[..robot_dim]);
        msg.nodes[k] = TreeNode {
            parent: n.parent.map_or(-1, |p| p as i32),
            in_goal: u32::from(n.in_goal),
            cost: n.cost,
            x,
        };
        msg.len = k as u32 + 1;
    }
    msg
}

/// The scenario as seen from a request at step `t`: the start is the requested estimate, and the
/// untracked obstacles are where their constant velocity has taken them (tracked ones are in the
/// estimate).
pub fn scenario_at(s: &Scenario, r: &PlanRequest) -> Result<Scenario, TaskError> {
    let n = s.state_dim();
    if r.len as usize != n {
        return Err(TaskError::Mismatch {
            role: "planner",
            message: format!(
                "a plan request with {} states for a {n}-state scenario",
                r.len
            ),
        });
    }
    let mut out = s.clone();
    out.start.mean = DVector::from_column_slice(&r.mean[..n]);
    out.start.covariance = DMatrix::from_row_slice(n, n, &r.covariance[..n * n]);
    let elapsed = r.t as f64 * s.model.dt_s;
    for o in out.obstacles.iter_mut().filter(|o| o.tracked.is_none()) {
        let d = o.predicted_offset(elapsed);
        o.polygon = o.polygon.translated(d);
        o.inflated = o.inflated.translated(d);
    }
    Ok(out)
}
