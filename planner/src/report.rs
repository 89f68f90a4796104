//! `PlanReport`: the JSON document of `nrb plan --out` (docs/design.md §4): the status and tree
//! statistics, the risk allocation and the obstacles *as checked*, the reference trajectory to the
//! cheapest goal node (means, covariances, inputs, and the risk allocated to each step's
//! constraints), the tree, and for a plan that found nothing, which constraints rejected the
//! edges. Matrices are arrays of rows.

use nalgebra::SMatrix;
use nrb_core::{Allocation, Scenario};
use serde::Serialize;

use crate::check::{Constraint, StepRisk};
use crate::rrt::{Planner, Rejections};

/// The allocation of the plan risk. `alpha_step`, `alpha_per_obstacle`, `alpha_world_side` and
/// `factor_per_obstacle` are the same at every step (`uniform`; `path` once the path and its
/// length are known) or `null` (`iterative`: each step's are in `trajectory[k].risk`).
#[derive(Debug, Clone, Serialize)]
pub struct RiskReport {
    pub allocation: &'static str,
    pub beta: Option<f64>,
    pub alpha_step: Option<f64>,
    pub alpha_per_obstacle: Option<Vec<f64>>,
    pub alpha_world_side: Option<f64>,
    /// The tightening factor `k(α_i)` used per obstacle.
    pub factor_per_obstacle: Option<Vec<f64>>,
    /// Σ α over the returned path's checked steps (1..T) and constraints: at most β.
    pub spent: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ObstacleReport {
    pub name: String,
    /// Inflated by the robot radius, at t = 0.
    pub vertices: Vec<[f64; 2]>,
    pub covariance: [[f64; 2]; 2],
    pub velocity_mps: [f64; 2],
    pub tracked: bool,
    /// For a tracked obstacle: the index of its x in the joint state (its position estimate and
    /// covariance come from there).
    pub state_index: Option<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrajectoryPoint {
    pub step: usize,
    pub mean: Vec<f64>,
    pub covariance: Vec<Vec<f64>>,
    /// The input applied from this step (none at the last).
    pub input: Option<[f64; 2]>,
    /// With `planner.covariance = "closed_loop"`: the covariance of the true joint state around
    /// this mean under tracking, which the check used instead of `covariance` (the estimate's).
    pub deviation_covariance: Option<Vec<Vec<f64>>>,
    /// The risk allocated to this step's constraints, each passing the check at it (none at
    /// step 0, which is not checked).
    pub risk: Option<StepRisk>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TreeNode {
    pub id: usize,
    pub parent: Option<usize>,
    pub mean: Vec<f64>,
    pub covariance: Vec<Vec<f64>>,
    pub cost: f64,
    pub step: usize,
    pub in_goal: bool,
    /// Robot positions along the edge from the parent (for drawing the tree).
    pub edge: Vec<[f64; 2]>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PlanReport {
    pub status: &'static str,
    pub iterations: usize,
    pub nodes: usize,
    pub goal_nodes: usize,
    pub cost: Option<f64>,
    pub plan_seconds: f64,
    pub check: &'static str,
    /// `estimate` or `closed_loop`: the covariance the check used.
    pub covariance: &'static str,
    /// `ukf` or `ekf`: the filter that propagated the distributions along the edges.
    pub estimator: &'static str,
    /// `radius` or `k_nearest`: how the near nodes were chosen.
    pub neighbors: &'static str,
    /// `cold`, `warm` or `rollout`: how rewired nodes' descendants were made again.
    pub resteer: &'static str,
    /// With `rollout`: how far a node could end from the target it was made for
    /// (`planner.rollout_reach_m`); `None` for no bound.
    pub rollout_reach_m: Option<f64>,
    /// `uniform` or `informed`: where the samples were drawn once a path existed.
    pub sampling: &'static str,
    /// `sqp` or `interior_point`: the method of the cold edge solves (`planner.edge_solver`).
    pub edge_solver: &'static str,
    pub seed: u64,
    pub dt_s: f64,
    pub steer_calls: usize,
    /// Of `steer_calls`, those re-steering descendants after rewires.
    pub resteer_calls: usize,
    pub rewires: usize,
    /// Rewires undone because a descendant became infeasible or the best goal cost would rise.
    pub rejected_rewires: usize,
    /// Steered edges that failed the risk check.
    pub infeasible_edges: usize,
    /// Candidate edges not steered: the parent's cost plus a lower bound of the edge's cost
    /// could not win.
    pub pruned_by_bound: usize,
    /// With `informed` sampling: draws rejected because no node made from them could be
    /// cheaper than the best goal node (an iteration that rejects all 100 of its draws counts
    /// in `iterations` and adds nothing).
    pub rejected_samples: usize,
    pub risk: RiskReport,
    /// Per obstacle, then the world, then the uniform allocation's horizon: the candidate edges
    /// each rejected.
    pub rejections: Vec<Rejections>,
    /// For a plan that found nothing: which constraints rejected how many edges, and the
    /// clearance the risk factor asked for, in one line.
    pub diagnosis: Option<String>,
    pub obstacles: Vec<ObstacleReport>,
    pub world: nrb_core::Rect,
    pub goal: nrb_core::Rect,
    pub robot_radius_m: f64,
    pub trajectory: Vec<TrajectoryPoint>,
    pub tree: Vec<TreeNode>,
}

fn rows<const N: usize>(m: &SMatrix<f64, N, N>) -> Vec<Vec<f64>> {
    (0..N)
        .map(|i| (0..N).map(|j| m[(i, j)]).collect())
        .collect()
}

impl PlanReport {
    pub fn new<const NX: usize, const NZ: usize, const P: usize>(
        planner: &Planner<NX, NZ, P>,
        s: &Scenario,
        seed: u64,
        plan_seconds: f64,
    ) -> Self {
        let best = planner.best_goal();
        let mut trajectory = Vec::new();
        if let Some(goal) = best {
            let path = planner.path_to(goal);
            let root_node = &planner.nodes[path[0]];
            let root = &root_node.terminal;
            trajectory.push(TrajectoryPoint {
                step: 0,
                mean: root.mean.iter().copied().collect(),
                covariance: rows(&root.covariance),
                input: None,
                deviation_covariance: root_node.closed_loop.map(|c| rows(&c.deviation)),
                risk: None,
            });
            for &id in &path[1..] {
                let node = &planner.nodes[id];
                let edge = node.edge.as_ref().expect("non-root nodes have edges");
                let first = node.step + 1 - edge.distributions.len();
                for (k, (g, u)) in edge.distributions.iter().zip(&edge.inputs).enumerate() {
                    // The input of step `first + k − 1` belongs to the point before.
                    trajectory.last_mut().expect("root pushed").input = Some(*u);
                    let deviation = edge.closed_loop.get(k).map(|c| c.deviation);
                    let checked = deviation.as_ref().unwrap_or(&g.covariance);
                    trajectory.push(TrajectoryPoint {
                        step: first + k,
                        mean: g.mean.iter().copied().collect(),
                        covariance: rows(&g.covariance),
                        input: None,
                        deviation_covariance: deviation.as_ref().map(rows),
                        // The risks each step needs (the iterative allocation's); the fixed
                        // allocations' are filled in by `allocate`.
                        risk: (s.risk.allocation == Allocation::Iterative).then(|| {
                            planner.checker().step_risk(
                                first + k,
                                g.mean.as_slice(),
                                checked.as_slice(),
                                NZ,
                            )
                        }),
                    });
                }
            }
        }
        let tree = (0..planner.nodes.len())
            .map(|id| {
                let n = &planner.nodes[id];
                TreeNode {
                    id,
                    parent: n.parent,
                    mean: n.terminal.mean.iter().copied().collect(),
                    covariance: rows(&n.terminal.covariance),
                    cost: n.cost,
                    step: n.step,
                    in_goal: n.in_goal,
                    edge: n
                        .edge
                        .as_ref()
                        .map(|e| {
                            e.distributions
                                .iter()
                                .map(|g| [g.mean[0], g.mean[1]])
                                .collect()
                        })
                        .unwrap_or_default(),
                }
            })
            .collect();
        let risk = allocate(s, planner, &mut trajectory);
        let diagnosis = best.is_none().then(|| diagnose(s, planner));
        Self {
            status: if best.is_some() { "found" } else { "not_found" },
            iterations: planner.stats.iterations,
            nodes: planner.node_count(),
            goal_nodes: planner.goal_nodes().len(),
            cost: best.map(|g| planner.nodes[g].cost),
            plan_seconds,
            check: planner.checker().kind.name(),
            covariance: s.planner.covariance.name(),
            estimator: s.planner.estimator.name(),
            neighbors: s.planner.neighbors.name(),
            resteer: s.planner.resteer.name(),
            rollout_reach_m: s.planner.rollout_reach_m,
            sampling: s.planner.sampling.name(),
            edge_solver: s.planner.edge_solver.name(),
            seed,
            dt_s: s.model.dt_s,
            steer_calls: planner.stats.steer_calls,
            resteer_calls: planner.stats.resteer_calls,
            rewires: planner.stats.rewires,
            rejected_rewires: planner.stats.rejected_rewires,
            infeasible_edges: planner.stats.infeasible_edges,
            pruned_by_bound: planner.stats.pruned_by_bound,
            rejected_samples: planner.stats.rejected_samples,
            risk,
            rejections: planner.rejections.clone(),
            diagnosis,
            obstacles: s
                .obstacles
                .iter()
                .map(|o| ObstacleReport {
                    name: o.name.clone(),
                    vertices: o.inflated.vertices().to_vec(),
                    // A tracked obstacle's covariance is its block of the joint covariance at each
                    // step (`trajectory[k].covariance` at `state_index`); here, the start's.
                    covariance: match o.tracked {
                        Some(k) => {
                            let j = s.model.obstacle_index(k);
                            let c = &s.start.covariance;
                            [
                                [c[(j, j)], c[(j, j + 1)]],
                                [c[(j + 1, j)], c[(j + 1, j + 1)]],
                            ]
                        }
                        None => [
                            [o.covariance[0], o.covariance[1]],
                            [o.covariance[1], o.covariance[2]],
                        ],
                    },
                    velocity_mps: o.velocity_mps,
                    tracked: o.tracked.is_some(),
                    state_index: o.tracked.map(|k| s.model.obstacle_index(k)),
                })
                .collect(),
            world: s.world,
            goal: s.goal,
            robot_radius_m: s.robot_radius_m,
            trajectory,
            tree,
        }
    }
}

/// The risk of each step of `trajectory` as allocated: the fixed split (`uniform`), `β share / T`
/// (`path`), or the needed risks the trajectory already holds (`iterative`); and the report's
/// summary of it.
fn allocate<const NX: usize, const NZ: usize, const P: usize>(
    s: &Scenario,
    planner: &Planner<NX, NZ, P>,
    trajectory: &mut [TrajectoryPoint],
) -> RiskReport {
    let kind = planner.checker().kind;
    let r = &s.risk;
    let steps = trajectory.len().saturating_sub(1);
    let alpha_step = match r.allocation {
        Allocation::Uniform => Some(r.alpha_step),
        Allocation::Path => r.beta.filter(|_| steps > 0).map(|b| b / steps as f64),
        Allocation::Iterative => None,
    };
    let split = alpha_step.map(|a| r.split(a));
    if let Some((obstacles, side)) = &split {
        for p in trajectory.iter_mut().skip(1) {
            p.risk = Some(StepRisk {
                obstacles: obstacles.clone(),
                world_sides: side.map(|a| [a; 4]),
            });
        }
    }
    let spent = (steps > 0).then(|| {
        trajectory
            .iter()
            .filter_map(|p| p.risk.as_ref())
            .map(|k| {
                k.obstacles.iter().sum::<f64>() + k.world_sides.map_or(0.0, |w| w.iter().sum())
            })
            .sum()
    });
    RiskReport {
        allocation: r.allocation.name(),
        beta: r.beta,
        alpha_step,
        alpha_world_side: split.as_ref().and_then(|(_, side)| *side),
        factor_per_obstacle: split
            .as_ref()
            .map(|(obstacles, _)| obstacles.iter().map(|a| kind.factor(*a)).collect()),
        alpha_per_obstacle: split.map(|(obstacles, _)| obstacles),
        spent,
    }
}

/// One line naming the constraints that rejected edges, most first, with the clearance the
/// factor asked for.
fn diagnose<const NX: usize, const NZ: usize, const P: usize>(
    s: &Scenario,
    planner: &Planner<NX, NZ, P>,
) -> String {
    let mut rejections: Vec<&Rejections> = planner
        .rejections
        .iter()
        .filter(|r| r.total() > 0)
        .collect();
    if rejections.is_empty() {
        return format!(
            "no edge was rejected by the risk check: {} steering solves, none reached the goal (try more iterations)",
            planner.stats.steer_calls
        );
    }
    rejections.sort_by_key(|r| std::cmp::Reverse(r.total()));
    let parts: Vec<String> = rejections
        .iter()
        .map(|r| {
            let name = match r.constraint {
                Constraint::Obstacle(i) => match s.obstacles.get(i) {
                    Some(o) => format!("obstacle {i} \"{}\"", o.name),
                    None => format!("obstacle {i}"),
                },
                Constraint::World => "the world boundary".to_string(),
                Constraint::Horizon => {
                    format!("the horizon risk.steps = {}", s.risk.steps.unwrap_or(0))
                }
                Constraint::Length => format!(
                    "the longest reference, {} steps (what a trajectory message holds)",
                    nrb_core::scenario::limits::REFERENCE_STEPS
                ),
            };
            let mut why = Vec::new();
            if r.too_close > 0 {
                why.push(match r.required_m {
                    Some([lo, hi]) => format!(
                        "{} too close (the factor asked for {lo:.3}–{hi:.3} m of clearance)",
                        r.too_close
                    ),
                    None => format!("{} too close", r.too_close),
                });
            }
            if r.crossed > 0 {
                why.push(format!("{} crossing it", r.crossed));
            }
            if r.over_budget > 0 {
                why.push(match r.constraint {
                    Constraint::Length => format!("{} too long", r.over_budget),
                    _ => format!("{} over the risk budget", r.over_budget),
                });
            }
            format!("{name}: {} edges ({})", r.total(), why.join(", "))
        })
        .collect();
    format!(
        "{} candidate edges rejected by the {} check with the {} allocation: {}",
        planner.stats.infeasible_edges,
        planner.checker().kind.name(),
        s.risk.allocation.name(),
        parts.join("; ")
    )
}
