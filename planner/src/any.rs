//! `plan_scenario`: NRB-RRT* with the planner compiled for a scenario's (robot, joint state,
//! outputs) sizes, for callers that learn them from a file (`nrb plan`, the planner process).

use nrb_core::{CheckKind, Scenario};

use crate::{PlanError, PlanReport, Planner};

/// What to run (the scenario supplies the rest).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOptions {
    pub iterations: usize,
    pub seed: u64,
    pub check: CheckKind,
    pub threads: usize,
    pub goal_nodes: Option<usize>,
}

macro_rules! sizes {
    ($($nx:literal, $nz:literal, $p:literal);* $(;)?) => {
        /// Whether a planner is compiled for the scenario's sizes.
        pub fn supported(s: &Scenario) -> bool {
            matches!((s.model.robot_dim(), s.state_dim(), s.output_dim), $(($nx, $nz, $p))|*)
        }

        /// Plans. `progress(iterations, nodes, goal_nodes)` is called before every iteration and
        /// stops planning by returning true (a time budget lives in the caller, with the clock).
        /// `plan_seconds` in the report is left at 0 for the caller to fill in.
        pub fn plan_scenario(
            s: &Scenario,
            o: PlanOptions,
            progress: &mut dyn FnMut(usize, usize, usize) -> bool,
        ) -> Result<PlanReport, PlanError> {
            match (s.model.robot_dim(), s.state_dim(), s.output_dim) {
                $(($nx, $nz, $p) => {
                    let mut planner = Planner::<$nx, $nz, $p>::new(s, o.check, o.seed, o.threads)?;
                    planner.run(o.iterations, o.goal_nodes, &mut |p| {
                        progress(p.stats.iterations, p.nodes.len(), p.goal_nodes().len())
                    });
                    Ok(PlanReport::new(&planner, s, o.seed, 0.0))
                })*
                got => Err(PlanError::Unsupported { got }),
            }
        }
    };
}

sizes!(3, 3, 3; 3, 5, 5; 3, 7, 7; 4, 4, 2; 4, 6, 4; 4, 6, 6);
