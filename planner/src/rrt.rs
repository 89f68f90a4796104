//! `Planner`: NRB-RRT* (paper Algorithm 1). A tree of state *distributions*: each node holds the
//! edge from its parent — the distributions after each step, the inputs, the steering target —
//! its cost `J[N] = J[parent] + ΔJ`, and its absolute time in steps from the root.
//!
//! Invariant: every live node holds exactly what [`Steerer::steer`] produces from its parent's
//! stored terminal distribution to its stored target from the edge's stored initial guess
//! (`Edge::warm_start`: `None`, the scenario's guess, or after a warm re-steer the inputs of the
//! edge it replaced), or for a rolled-out edge (`Edge::rolled_out`) what [`Steerer::roll_out`]
//! makes of those inputs from there, propagated; and that edge passes [`RiskChecker`]. A rewire
//! re-steers and re-checks the whole subtree, whose starts moved by what their parents' ends
//! moved; with `planner.resteer = "warm"` each descendant from the rollout of its old inputs, a
//! guess near the new optimum that keeps the old manoeuvre, where a cold solve chooses it afresh
//! (the SQP iterations each takes, and the trees: BENCHMARKS.md); with `"rollout"` by that
//! rollout alone, no solve, its target moved to where the inputs now lead (steered cold to its
//! target where the rollout leaves the world, ends outside the goal region a goal node was in,
//! ends farther than `planner.rollout_reach_m` from the target the node was made for, or fails
//! the check; with a reach, to the target it was made for). A rewire is dropped if any descendant
//! becomes infeasible or the best goal cost would rise, so the best cost never increases. (A
//! re-steered node other than the best may end just outside the goal region, so the goal-node
//! count can dip.)
//!
//! With `planner.sampling = "informed"`, once a goal node exists, a draw is redrawn when no node
//! made from it could be cheaper than the best goal node ([`Planner::could_improve`]): such a
//! node, its descendants and the nodes it would rewire all cost at least the best goal cost.
//!
//! Steering candidates (choose-parent, rewire and re-steered descendants) run in parallel on a
//! [`Pool`] of workers that also propagate and check the edges whose cost can win; results are
//! gathered by candidate index, so the tree is the same for any thread count.

use nalgebra::SVector;
use nrb_core::math;
use nrb_core::scenario::{DistanceMetric, Neighbors, Resteer, Sampling, Scenario};
use nrb_core::{CheckKind, Rect, Rng};
use nrb_perception::Gaussian;

use std::sync::Arc;

use crate::check::{Constraint, PathRisk, RiskChecker, Violation};
use crate::closed_loop::ClosedLoop;
use crate::grid::Grid;
use crate::pool::{Job, Origin, Pool, Steered, Verdict, Walk, WalkedResults, edge_feasible};
use crate::steer::{Edge, SteerError, Steerer};

/// A tree node (see the module docs for the invariant).
#[derive(Debug, Clone)]
pub struct Node<const NX: usize, const NZ: usize> {
    pub parent: Option<usize>,
    pub children: Vec<usize>,
    pub cost: f64,
    /// Absolute time of the terminal distribution, in steps from the root.
    pub step: usize,
    /// The edge from the parent (`None` for the root).
    pub edge: Option<Edge<NX, NZ>>,
    /// The terminal distribution (the root's is the start distribution).
    pub terminal: Gaussian<NZ>,
    pub in_goal: bool,
    /// The risk the path from the root to this node uses.
    pub risk: PathRisk,
    /// The closed-loop covariance at the terminal step (`planner.covariance = "closed_loop"`).
    pub closed_loop: Option<ClosedLoop<NZ>>,
    /// The iteration in which its re-steering after a rewire of an ancestor last failed
    /// (infeasible from the new start), if it has: the next rewire above it re-steers it first.
    pub resteer_failed: Option<usize>,
    /// The target the node was made for (`None` for the root): with a bound on rolled-out
    /// re-steers (`planner.rollout_reach_m`), how far the node has moved is measured from it.
    pub anchor: Option<SVector<f64, NX>>,
}

impl<const NX: usize, const NZ: usize> Node<NX, NZ> {
    /// The node without its edge: what a rewire's snapshot keeps of it.
    fn without_edge(&self) -> Self {
        Self {
            parent: self.parent,
            children: self.children.clone(),
            cost: self.cost,
            step: self.step,
            edge: None,
            terminal: self.terminal,
            in_goal: self.in_goal,
            risk: self.risk,
            closed_loop: self.closed_loop,
            resteer_failed: self.resteer_failed,
            anchor: self.anchor,
        }
    }
}

/// A node and its descendants, breadth first: their ids, depths below the node, and each
/// one's parent's place in the list (the node's own is 0).
struct Subtree {
    ids: Vec<usize>,
    depths: Vec<usize>,
    up: Vec<usize>,
}

/// The re-steers a walk runs ahead at most ([`Planner::walk_ahead`]): the calling thread
/// usually reaches the candidate before a worker has run that many.
const WALK_NODES: usize = 64;

/// How planning stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    Iterations,
    GoalNodes,
    /// The caller's `should_stop` said so (a time budget).
    Budget,
}

#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    #[error(transparent)]
    Steer(#[from] SteerError),
    #[error("no planner is compiled for (robot, joint, outputs) dimensions {got:?}")]
    Unsupported { got: (usize, usize, usize) },
    #[error(
        "the scenario has {got:?} (robot, joint, outputs) dimensions; this planner is built for {expected:?}"
    )]
    Dimension {
        expected: (usize, usize, usize),
        got: (usize, usize, usize),
    },
}

/// The edges one constraint rejected (for a `not_found` plan's diagnosis).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Rejections {
    pub constraint: Constraint,
    /// Edges whose mean came too close (or whose risk the constraint needed exceeded what the
    /// allocation gives).
    pub too_close: usize,
    /// Edges whose segment between two means crossed the obstacle.
    pub crossed: usize,
    /// Edges whose path would exceed β, this constraint having needed the most risk on them
    /// (for the horizon: edges that would make the path longer than `risk.steps`).
    pub over_budget: usize,
    /// The smallest and largest clearance `k(α) σ` the allocation's factor asked for at a
    /// rejecting step (`uniform`; `None` otherwise or when no edge was too close).
    pub required_m: Option<[f64; 2]>,
}

impl Rejections {
    fn new(constraint: Constraint) -> Self {
        Self {
            constraint,
            too_close: 0,
            crossed: 0,
            over_budget: 0,
            required_m: None,
        }
    }

    pub fn total(&self) -> usize {
        self.too_close + self.crossed + self.over_budget
    }

    fn record(&mut self, v: &Violation) {
        match *v {
            Violation::Obstacle { required_m, .. } | Violation::World { required_m, .. } => {
                self.too_close += 1;
                if required_m > 0.0 {
                    let [lo, hi] = self.required_m.unwrap_or([required_m, required_m]);
                    self.required_m = Some([lo.min(required_m), hi.max(required_m)]);
                }
            }
            Violation::Segment { .. } => self.crossed += 1,
            Violation::Budget { .. } | Violation::Horizon { .. } | Violation::Length { .. } => {
                self.over_budget += 1
            }
        }
    }
}

/// Counters for reports and benchmarks.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PlanStats {
    pub iterations: usize,
    pub steer_calls: usize,
    /// Of `steer_calls`, those re-steering descendants after a rewire.
    pub resteer_calls: usize,
    pub infeasible_edges: usize,
    pub rewires: usize,
    pub rejected_rewires: usize,
    /// Candidates not steered because their cost lower bound could not win.
    pub pruned_by_bound: usize,
    /// With informed sampling: draws rejected because no node made from them could be cheaper
    /// than the best goal node (an iteration that rejects all [`INFORMED_DRAWS`] counts as an
    /// iteration and adds nothing).
    pub rejected_samples: usize,
}

/// With informed sampling, the draws an iteration makes before it gives up and adds nothing: a
/// tree whose best path no draw in 100 can improve has (nearly) converged, and an iteration
/// that kept drawing would take longer than its steering would have.
pub const INFORMED_DRAWS: usize = 100;

#[derive(Debug)]
pub struct Planner<const NX: usize, const NZ: usize, const P: usize> {
    pub nodes: Vec<Node<NX, NZ>>,
    pool: Pool<NX, NZ, P>,
    grid: Grid,
    rng: Rng,
    /// The next iteration's first draw, made early for a speculation (the draws keep their
    /// order).
    next_sample: Option<SVector<f64, NX>>,
    metric: DistanceMetric,
    sample: Rect,
    heading: [f64; 2],
    goal: Rect,
    goal_bias: f64,
    saturation: f64,
    gamma: f64,
    mu_max: f64,
    neighbors: Neighbors,
    resteer: Resteer,
    /// `planner.rollout_reach_m`.
    rollout_reach: Option<f64>,
    sampling: Sampling,
    /// Skip candidates by the edge cost's lower bound (on by default; the tree is the same
    /// either way, which a test checks with it off). Informed sampling uses the bounds either
    /// way: with it, they decide which draws are kept, so a tighter bound is another tree.
    pub prune_by_bound: bool,
    /// After a rewire, re-steer the subtree in phases: the descendants that failed before
    /// first, and those that can keep the best goal cost from rising before the others (on by
    /// default; the tree is the same either way, which a test checks with it off).
    pub resteer_in_phases: bool,
    /// Walks ([`Planner::walk_ahead`]) run to their end on the calling thread as they are
    /// made, whatever the thread count (off by default: for the tests, which then know every
    /// walked result is there when its candidate is reached).
    pub walks_on_caller: bool,
    pub stats: PlanStats,
    /// Per obstacle, then the world, then the uniform allocation's horizon: the edges each
    /// rejected (counted with `stats.infeasible_edges`).
    pub rejections: Vec<Rejections>,
}

/// Paper eq. (nonhol_dist): from pose `from` to pose `to`, with the angles measured from the
/// line of sight from `from`: `sqrt(r² + (kφ φ)²) + kδ |δ|`.
pub fn nonholonomic_distance(from: [f64; 3], to: [f64; 3], k_phi: f64, k_delta: f64) -> f64 {
    use nrb_core::linalg::wrap_angle;
    let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
    let r = (dx * dx + dy * dy).sqrt();
    let los = math::atan2(dy, dx);
    let delta = wrap_angle(from[2] - los);
    let phi = wrap_angle(to[2] - los);
    (r * r + k_phi * k_phi * phi * phi).sqrt() + k_delta * delta.abs()
}

impl<const NX: usize, const NZ: usize, const P: usize> Planner<NX, NZ, P> {
    /// A tree with only the root (the start distribution). `threads` steering workers.
    pub fn new(
        s: &Scenario,
        check: CheckKind,
        seed: u64,
        threads: usize,
    ) -> Result<Self, PlanError> {
        let got = (s.model.robot_dim(), s.state_dim(), s.output_dim);
        if got != (NX, NZ, P) {
            return Err(PlanError::Dimension {
                expected: (NX, NZ, P),
                got,
            });
        }
        // More workers than cores only adds contention; the tree does not depend on the count.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let others = (1..threads.clamp(1, cores.max(1) * 2))
            .map(|_| Steerer::new(s))
            .collect::<Result<Vec<_>, _>>()?;
        let pool = Pool::new(
            Steerer::new(s)?,
            others,
            Arc::new(RiskChecker::new(s, check)),
        );
        let start = Gaussian::<NZ>::from_dynamic(&s.start.mean, &s.start.covariance)
            .map_err(SteerError::from)?;
        let p = &s.planner;
        let mut grid = Grid::new(&s.world, p.mu_max.max(p.saturation_m).max(0.5));
        grid.insert(0, [start.mean[0], start.mean[1]]);
        let root = Node {
            parent: None,
            children: Vec::new(),
            cost: 0.0,
            step: 0,
            edge: None,
            terminal: start,
            in_goal: s.goal.contains([start.mean[0], start.mean[1]]),
            risk: PathRisk::default(),
            closed_loop: (s.planner.covariance == nrb_core::scenario::CovarianceModel::ClosedLoop)
                .then(|| ClosedLoop::start(&start.covariance)),
            resteer_failed: None,
            anchor: None,
        };
        let rejections = (0..s.obstacles.len())
            .map(Constraint::Obstacle)
            .chain([Constraint::World, Constraint::Horizon, Constraint::Length])
            .map(Rejections::new)
            .collect();
        Ok(Self {
            nodes: vec![root],
            pool,
            grid,
            rng: Rng::seed_from_u64(seed),
            next_sample: None,
            metric: p.distance,
            sample: p.sample.region,
            heading: p.sample.heading_rad,
            goal: s.goal,
            goal_bias: p.goal_bias,
            saturation: p.saturation_m,
            gamma: p.gamma,
            mu_max: p.mu_max,
            neighbors: p.neighbors,
            resteer: p.resteer,
            rollout_reach: p.rollout_reach_m,
            sampling: p.sampling,
            prune_by_bound: true,
            resteer_in_phases: true,
            walks_on_caller: false,
            stats: PlanStats::default(),
            rejections,
        })
    }

    pub fn checker(&self) -> &RiskChecker {
        self.pool.checker()
    }

    /// Re-steers answered from walks so far, and walked results that were not the job asked
    /// for ([`Pool::submit_reusing`]).
    pub fn walked_results(&self) -> WalkedResults {
        self.pool.walked
    }

    /// Steering threads, the calling one included.
    pub fn threads(&self) -> usize {
        self.pool.threads()
    }

    fn alive(&self, id: usize) -> bool {
        id == 0 || self.nodes[id].parent.is_some()
    }

    /// Live node count.
    pub fn node_count(&self) -> usize {
        (0..self.nodes.len()).filter(|&i| self.alive(i)).count()
    }

    pub fn goal_nodes(&self) -> Vec<usize> {
        (0..self.nodes.len())
            .filter(|&i| self.alive(i) && self.nodes[i].in_goal)
            .collect()
    }

    /// The cheapest goal node.
    pub fn best_goal(&self) -> Option<usize> {
        self.goal_nodes().into_iter().min_by(|&a, &b| {
            self.nodes[a]
                .cost
                .total_cmp(&self.nodes[b].cost)
                .then(a.cmp(&b))
        })
    }

    fn position(&self, id: usize) -> [f64; 2] {
        let m = &self.nodes[id].terminal.mean;
        [m[0], m[1]]
    }

    fn pose(v: &[f64]) -> [f64; 3] {
        [v[0], v[1], v[2]]
    }

    /// The metric from node `id`'s terminal pose to `target`.
    fn distance(&self, id: usize, target: &SVector<f64, NX>) -> f64 {
        let m = &self.nodes[id].terminal.mean;
        match self.metric {
            DistanceMetric::Euclidean => {
                ((m[0] - target[0]).powi(2) + (m[1] - target[1]).powi(2)).sqrt()
            }
            DistanceMetric::Nonholonomic { k_phi, k_delta } => nonholonomic_distance(
                Self::pose(m.as_slice()),
                Self::pose(target.as_slice()),
                k_phi,
                k_delta,
            ),
        }
    }

    /// Sample(X_free): the goal region with probability `goal_bias`, else the sample region;
    /// positions inside an inflated obstacle or outside the world are redrawn.
    fn sample(&mut self) -> SVector<f64, NX> {
        let region = if self.rng.uniform() < self.goal_bias {
            self.goal
        } else {
            self.sample
        };
        let mut p = [0.0; 2];
        for _ in 0..1000 {
            p = [
                self.rng.uniform_in(region.x[0], region.x[1]),
                self.rng.uniform_in(region.y[0], region.y[1]),
            ];
            if self.pool.checker().position_free(p) {
                break;
            }
        }
        let mut x = SVector::<f64, NX>::zeros();
        x[0] = p[0];
        x[1] = p[1];
        x[2] = self.rng.uniform_in(self.heading[0], self.heading[1]);
        x
    }

    /// The shrinking radius `min(γ (log n / n)^{1/(d+1)}, μ_max)` with d = 2.
    pub fn radius(&self) -> f64 {
        let n = self.node_count().max(2) as f64;
        (self.gamma * math::powf(math::ln(n) / n, 1.0 / 3.0)).min(self.mu_max)
    }

    /// The k of the k-nearest form: `⌈e (1 + 1/d) log n⌉` with d = 2 (the dimension the radius
    /// form uses), the smallest k for which k-nearest RRT* is asymptotically optimal.
    pub fn k(&self) -> usize {
        let n = self.node_count().max(2) as f64;
        (std::f64::consts::E * 1.5 * math::ln(n)).ceil() as usize
    }

    /// NearNodes(target), sorted by id: within [`Planner::radius`], or the [`Planner::k`] nearest
    /// in the planner's metric (`planner.neighbors`).
    fn near(&self, target: &SVector<f64, NX>) -> Vec<usize> {
        match self.neighbors {
            Neighbors::Radius => self.near_nodes(target, self.radius()),
            Neighbors::KNearest => self.grid.k_nearest([target[0], target[1]], self.k(), |id| {
                if self.alive(id) {
                    self.distance(id, target)
                } else {
                    f64::INFINITY
                }
            }),
        }
    }

    fn near_nodes(&self, target: &SVector<f64, NX>, radius: f64) -> Vec<usize> {
        let mut out = Vec::new();
        self.grid
            .visit_within([target[0], target[1]], radius, |id| {
                if self.alive(id) && self.distance(id, target) <= radius {
                    out.push(id);
                }
            });
        out.sort_unstable();
        out
    }

    fn ancestors(&self, mut id: usize) -> Vec<usize> {
        let mut out = Vec::new();
        while let Some(p) = self.nodes[id].parent {
            out.push(p);
            id = p;
        }
        out
    }

    /// DR-Feasible (Algorithm 2) of an edge leaving node `from`: the risk the edge uses, or the
    /// first violation.
    pub fn feasible(&self, from: usize, edge: &Edge<NX, NZ>) -> Result<PathRisk, Violation> {
        let parent = &self.nodes[from];
        edge_feasible(
            self.pool.checker(),
            parent.step,
            parent.terminal.mean.as_slice(),
            parent.risk,
            edge,
        )
    }

    /// Counts an infeasible edge against the constraint that rejected it.
    fn reject(&mut self, v: &Violation) {
        self.stats.infeasible_edges += 1;
        let constraint = v.constraint();
        if let Some(r) = self
            .rejections
            .iter_mut()
            .find(|r| r.constraint == constraint)
        {
            r.record(v);
        }
    }

    /// A job steering from node `from` to `target`, propagated and checked only if its cost
    /// comes out below `propagate_below`.
    fn job(
        &self,
        index: usize,
        from: usize,
        target: SVector<f64, NX>,
        propagate_below: f64,
    ) -> Job<NX, NZ> {
        Job {
            propagate_below,
            ..Job::full(index, &self.origin(from), target)
        }
    }

    /// Where an edge from node `id` starts.
    fn origin(&self, id: usize) -> Origin<NZ> {
        let n = &self.nodes[id];
        Origin {
            terminal: n.terminal,
            closed_loop: n.closed_loop,
            cost: n.cost,
            step: n.step,
            risk: n.risk,
        }
    }

    /// A job's edge, propagated and checked (on this thread if the worker did not), with the
    /// check's verdict; `None` when the steering or the propagation failed.
    fn checked(&mut self, from: usize, result: Steered<NX, NZ>) -> Option<(Edge<NX, NZ>, Verdict)> {
        match result {
            Steered::Checked(edge, verdict) => Some((edge, verdict)),
            Steered::Solved(mut edge) => {
                let (start, closed) = (self.nodes[from].terminal, self.nodes[from].closed_loop);
                if !self.pool.own.propagate(&start, closed.as_ref(), &mut edge) {
                    return None;
                }
                let feasible = self.feasible(from, &edge);
                Some((edge, feasible))
            }
            Steered::Failed => None,
            Steered::Skipped => unreachable!("a job the planner needs is never skipped"),
        }
    }

    /// The lower bound of an edge's cost from node `from` to `target`
    /// ([`Steerer::cost_lower_bound`]), or 0 with pruning off.
    fn edge_bound(&self, from: usize, target: &SVector<f64, NX>) -> f64 {
        if !self.prune_by_bound {
            return 0.0;
        }
        let from = &self.nodes[from].terminal.mean;
        self.pool.own.cost_lower_bound(from.as_slice(), target)
    }

    /// Whether the edge from node `from` to `target` cannot cost less than `room`, by the
    /// steerer's dearer bound ([`Steerer::cannot_cost_less`]), asked once the cheap one has
    /// not settled it; false with pruning off.
    fn cannot_cost_less(&self, from: usize, target: &SVector<f64, NX>, room: f64) -> bool {
        self.prune_by_bound
            && self.pool.own.cannot_cost_less(
                self.nodes[from].terminal.mean.as_slice(),
                target,
                room,
            )
    }

    /// NearestNode(sample): the live node nearest to `sample` in the planner's metric (`None`
    /// only for a tree without live nodes).
    fn nearest_node(&self, sample: &SVector<f64, NX>) -> Option<usize> {
        self.grid.nearest([sample[0], sample[1]], |id| {
            if self.alive(id) {
                self.distance(id, sample)
            } else {
                f64::INFINITY
            }
        })
    }

    /// The steering target for `sample` from node `from`: the sample, its position saturated to
    /// `saturation` from the node's (its heading is the sample's).
    fn saturate(&self, from: usize, mut target: SVector<f64, NX>) -> SVector<f64, NX> {
        let p = self.position(from);
        let d = ((target[0] - p[0]).powi(2) + (target[1] - p[1]).powi(2)).sqrt();
        if d > self.saturation {
            let s = self.saturation / d;
            target[0] = p[0] + s * (target[0] - p[0]);
            target[1] = p[1] + s * (target[1] - p[1]);
        }
        target
    }

    /// Queues the next iteration's nearest-node steer on the tree as it is now, for an idle
    /// worker: if that node and target are still the ones when the iteration comes, its result
    /// is used (the same job gives the same result), otherwise it is steered then.
    fn speculate_next(&mut self) {
        if self.pool.threads() < 2 {
            return;
        }
        // Its first draw, which informed sampling may reject (the iteration decides on the tree
        // as it is then). Deciding here, on the tree as it is now, which draw to speculate on
        // saved nothing measurable (3000 unicycle iterations, three seeds, BENCHMARKS.md).
        let sample = self.sample();
        self.next_sample = Some(sample);
        if let Some(nearest) = self.nearest_node(&sample) {
            let target = self.saturate(nearest, sample);
            let job = self.job(0, nearest, target, f64::INFINITY);
            self.pool.speculate(job);
        }
    }

    /// With informed sampling, the best goal cost, which a draw must be able to beat to be kept;
    /// `None` with uniform sampling or before a goal node exists.
    fn informed_best(&self) -> Option<f64> {
        match self.sampling {
            Sampling::Uniform => None,
            Sampling::Informed => self.best_goal().map(|g| self.nodes[g].cost),
        }
    }

    /// One tree expansion (paper Algorithm 1): Sample, NearestNode and saturation, NearNodes,
    /// Steer from the nearest node (and DR-Feasible), ChooseParent, then Rewire.
    pub fn iterate(&mut self) {
        self.stats.iterations += 1;
        // All near nodes are rewiring candidates (the nearest too, unless it becomes the parent);
        // the nearest is steered first for choose-parent, the others after it.
        let Some((nearest, target, all_near)) = self.draw() else {
            return;
        };
        // Each other near node with its cost and the lower bound of its connection's cost.
        let near: Vec<(usize, f64, f64)> = all_near
            .iter()
            .copied()
            .filter(|&id| id != nearest)
            .map(|id| {
                let cost = self.nodes[id].cost;
                (id, cost, cost + self.edge_bound(id, &target))
            })
            .collect();
        // Lines 10–14 need the nearest node's cost first: a near node whose connection cannot
        // be cheaper is not a candidate (ΔJ ≥ 0 and the lower bound). While this thread steers
        // the nearest (lines 4–6), the other workers start on the near nodes, most promising
        // first; those that turn out not to be candidates are skipped or their results unused,
        // so the tree and the counters are those of steering the nearest first.
        let mut order: Vec<usize> = (0..near.len()).collect();
        order.sort_by(|&a, &b| near[a].2.total_cmp(&near[b].2).then(a.cmp(&b)));
        let speculative = self.pool.threads() > 1 && !near.is_empty();
        if speculative {
            let jobs: Vec<Job<NX, NZ>> = order
                .iter()
                .map(|&k| Job {
                    rank: near[k].2,
                    cutoff_is_cost: true,
                    prune_by_bound: self.prune_by_bound,
                    ..self.job(k, near[k].0, target, f64::INFINITY)
                })
                .collect();
            self.pool.submit(jobs);
        }
        self.stats.steer_calls += 1;
        let first = self
            .pool
            .run_speculated(&self.job(0, nearest, target, f64::INFINITY));
        let (edge, c, risk) = match first {
            Steered::Checked(edge, Ok(risk)) => {
                let c = self.nodes[nearest].cost + edge.cost;
                (edge, c, risk)
            }
            other => {
                if let Steered::Checked(_, Err(v)) = &other {
                    self.reject(v);
                }
                self.pool.set_cutoff(f64::NEG_INFINITY);
                self.pool.collect(near.len());
                return;
            }
        };
        let (parent, edge, cost, risk) =
            self.choose_parent(nearest, (edge, c, risk), target, &near, speculative);
        let id = self.add_node(parent, edge, risk);
        debug_assert_eq!(self.nodes[id].cost.to_bits(), cost.to_bits());
        self.rewire(id, &all_near);
    }

    /// Sample, NearestNode and saturation, NearNodes: the nearest node, the steering target and
    /// the near nodes of the iteration's draw. With informed sampling once a goal node exists,
    /// of the first of up to [`INFORMED_DRAWS`] draws from whose target a node cheaper than the
    /// best goal node could be made now ([`Planner::could_improve`]); `None` when every draw was
    /// rejected or the tree has no live node. The draws come from the one sampling stream in
    /// order, whichever are rejected, so a first draw made early for a speculation is the one
    /// this would make.
    fn draw(&mut self) -> Option<(usize, SVector<f64, NX>, Vec<usize>)> {
        let best = self.informed_best();
        for _ in 0..INFORMED_DRAWS {
            let sample = match self.next_sample.take() {
                Some(sample) => sample,
                None => self.sample(),
            };
            let nearest = self.nearest_node(&sample)?;
            let target = self.saturate(nearest, sample);
            let near = self.near(&target);
            match best {
                Some(best) if !self.could_improve(best, nearest, &target, &near) => {
                    self.stats.rejected_samples += 1;
                }
                _ => return Some((nearest, target, near)),
            }
        }
        None
    }

    /// Whether a node at `target` made now could cost less than `best`: its parent is the
    /// nearest node or a near node, so it costs at least the cheapest of their costs plus the
    /// lower bounds of their edges' costs ([`Steerer::cost_lower_bound`], then
    /// [`Steerer::cannot_cost_less`]). Edge costs are sums of squares, so a node that costs `best`
    /// or more has no descendant, and makes no rewired node, cheaper than the best goal node.
    /// The bound is of a node made from the tree as it stands: the edge cost has no part that
    /// a chain of short edges cannot make as small as it likes, so no bound of the cost from the
    /// root to `target` independent of the tree exceeds 0 (the informed set of Gammell et al.
    /// needs one), and a node whose parent a later rewire makes cheaper could have come under
    /// `best` after all.
    pub fn could_improve(
        &self,
        best: f64,
        nearest: usize,
        target: &SVector<f64, NX>,
        near: &[usize],
    ) -> bool {
        std::iter::once(nearest)
            .chain(near.iter().copied())
            .any(|u| {
                let room = best - self.nodes[u].cost;
                let from = self.nodes[u].terminal.mean.as_slice();
                room > 0.0
                    && self.pool.own.cost_lower_bound(from, target) < room
                    && !self.pool.own.cannot_cost_less(from, target, room)
            })
    }

    /// ChooseParent (lines 10–14): the parent of the new node at `target`, among the nearest node
    /// (steered already: a feasible edge, the total cost `c` and the risk the edge uses) and the
    /// other near nodes `near` (each with its cost and the lower bound of its connection's cost),
    /// which are steered here or, when `speculative`, were submitted to the workers before the
    /// nearest was steered. The cheapest feasible connection wins; returns the parent, its edge,
    /// the new node's cost and the edge's risk.
    fn choose_parent(
        &mut self,
        nearest: usize,
        (edge, c, risk): (Edge<NX, NZ>, f64, PathRisk),
        target: SVector<f64, NX>,
        near: &[(usize, f64, f64)],
        speculative: bool,
    ) -> (usize, Edge<NX, NZ>, f64, PathRisk) {
        let candidates: Vec<usize> = (0..near.len())
            .filter(|&k| {
                let (_, cost, lower) = near[k];
                if cost >= c {
                    return false;
                }
                if lower >= c || self.cannot_cost_less(near[k].0, &target, c - cost) {
                    self.stats.pruned_by_bound += 1;
                    return false;
                }
                true
            })
            .collect();
        self.stats.steer_calls += candidates.len();
        let mut results = if speculative {
            self.pool.set_cutoff(c);
            self.pool.collect(near.len())
        } else {
            let jobs = candidates
                .iter()
                .enumerate()
                .map(|(j, &k)| self.job(j, near[k].0, target, c))
                .collect();
            let mut out = vec![Steered::Skipped; near.len()];
            for (j, r) in self.pool.batch(jobs).into_iter().enumerate() {
                out[candidates[j]] = r;
            }
            out
        };
        // The cheapest feasible connection, the nearest node's on ties, then the first near
        // node's: in order of cost, the first that is feasible.
        let mut cheaper: Vec<(f64, usize)> = candidates
            .iter()
            .filter_map(|&k| match &results[k] {
                Steered::Solved(e) | Steered::Checked(e, _) => {
                    Some((near[k].1 + e.cost, k)).filter(|&(ck, _)| ck < c)
                }
                Steered::Failed => None,
                Steered::Skipped => unreachable!("candidates are below the cutoff"),
            })
            .collect();
        cheaper.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut best = (nearest, edge, c, risk);
        for (ck, k) in cheaper {
            let from = near[k].0;
            let result = std::mem::replace(&mut results[k], Steered::Failed);
            let Some((edge, verdict)) = self.checked(from, result) else {
                continue;
            };
            match verdict {
                Ok(risk) => {
                    best = (from, edge, ck, risk);
                    break;
                }
                Err(v) => self.reject(&v),
            }
        }
        best
    }

    /// Adds the node that `edge` from `parent` (using `risk`) makes.
    fn add_node(&mut self, parent: usize, edge: Edge<NX, NZ>, risk: PathRisk) -> usize {
        let id = self.nodes.len();
        let end = self.origin(parent).below(&edge, risk);
        let terminal = end.terminal;
        let in_goal = self.goal.contains([terminal.mean[0], terminal.mean[1]]);
        let anchor = Some(edge.target);
        self.nodes.push(Node {
            parent: Some(parent),
            children: Vec::new(),
            cost: end.cost,
            step: end.step,
            edge: Some(edge),
            terminal,
            in_goal,
            risk: end.risk,
            closed_loop: end.closed_loop,
            resteer_failed: None,
            anchor,
        });
        self.nodes[parent].children.push(id);
        self.grid.insert(id, [terminal.mean[0], terminal.mean[1]]);
        id
    }

    /// Lines 17–22: try `new` as the parent of each near node (ancestors of `new` excluded).
    fn rewire(&mut self, new: usize, near: &[usize]) {
        // What follows leaves a worker idle (the lower bounds of the candidates are computed
        // here, a batch of one job runs here, the loop re-steers subtrees, often chains that
        // keep one thread busy): it takes the next iteration's nearest-node steer, then the
        // later candidates' re-steers.
        self.speculate_next();
        let ancestors = self.ancestors(new);
        // ΔJ ≥ 0: only nodes costlier than `new` can be improved through it.
        let new_cost = self.nodes[new].cost;
        let candidates: Vec<usize> = near
            .iter()
            .copied()
            .filter(|&id| {
                id != 0
                    && id != new
                    && self.alive(id)
                    && self.nodes[id].cost > new_cost
                    && !ancestors.contains(&id)
            })
            .collect();
        if candidates.is_empty() {
            return;
        }
        let targets: Vec<SVector<f64, NX>> = candidates
            .iter()
            .map(|&id| {
                let m = &self.nodes[id].terminal.mean;
                SVector::<f64, NX>::from_fn(|i, _| m[i])
            })
            .collect();
        // Candidates that cannot win by the edge cost's lower bound are not steered now. An
        // earlier rewire in the loop below can raise a candidate's cost (its subtree is
        // re-steered); such a candidate is checked again at its turn and steered then if it
        // has become promising, so the tree is exactly the one steering every candidate gives.
        let bounds: Vec<f64> = targets.iter().map(|t| self.edge_bound(new, t)).collect();
        // The room each candidate's dearer bound was found to exceed (−∞: not asked or not
        // exceeded): a candidate whose cost has not risen above it needs no second asking.
        let mut exceeded = vec![f64::NEG_INFINITY; candidates.len()];
        let promising: Vec<usize> = (0..candidates.len())
            .filter(|&k| {
                let cost = self.nodes[candidates[k]].cost;
                if new_cost + bounds[k] >= cost {
                    return false;
                }
                let room = cost - new_cost;
                if self.cannot_cost_less(new, &targets[k], room) {
                    exceeded[k] = room;
                    return false;
                }
                true
            })
            .collect();
        // The workers propagate and check the edges that win at today's costs. `new` is not
        // re-steered in this loop (its ancestors are not candidates), so their results stay
        // valid; an edge that wins only after an earlier rewire is propagated here.
        let jobs: Vec<Job<NX, NZ>> = promising
            .iter()
            .enumerate()
            .map(|(j, &k)| self.job(j, new, targets[k], self.nodes[candidates[k]].cost))
            .collect();
        self.stats.steer_calls += jobs.len();
        let batch = self.pool.batch(jobs);
        let walks = self.walk_ahead(new, &candidates, &promising, &batch);
        let mut batch = batch.into_iter();
        let mut promising = promising.into_iter().peekable();
        for k in 0..candidates.len() {
            let target_node = candidates[k];
            let result = if promising.next_if_eq(&k).is_some() {
                batch.next().expect("one result per job")
            } else if new_cost + bounds[k] < self.nodes[target_node].cost && {
                let room = self.nodes[target_node].cost - new_cost;
                room > exceeded[k] && !self.cannot_cost_less(new, &targets[k], room)
            } {
                self.stats.steer_calls += 1;
                let cost = self.nodes[target_node].cost;
                self.pool.run_here(&self.job(0, new, targets[k], cost))
            } else {
                self.stats.pruned_by_bound += 1;
                continue;
            };
            let cost = match &result {
                Steered::Solved(e) | Steered::Checked(e, _) => new_cost + e.cost,
                Steered::Failed | Steered::Skipped => continue,
            };
            // The tree may have changed since the jobs were made (an earlier rewire in this loop).
            if !self.alive(target_node) || self.ancestors(new).contains(&target_node) {
                continue;
            }
            if cost >= self.nodes[target_node].cost {
                continue;
            }
            let Some((edge, Ok(risk))) = self.checked(new, result) else {
                continue;
            };
            // The candidate's walk goes on beside this thread's re-steers (a node it has not
            // started when this thread queues it is this thread's), and ends with them.
            self.try_reparent(target_node, new, (edge, cost, risk));
            if let Some(id) = walks[k] {
                self.pool.finish_walk(id);
            }
        }
        self.pool.forget_walks();
    }

    /// Gives `node` the parent `parent` with `edge` (its new cost and the risk the edge uses),
    /// re-steering and re-checking its subtree. Rolls everything back if any descendant becomes
    /// infeasible or the best goal cost rises.
    fn try_reparent(
        &mut self,
        node: usize,
        parent: usize,
        (edge, cost, risk): (Edge<NX, NZ>, f64, PathRisk),
    ) {
        let best_node = self.best_goal();
        let best_before = best_node.map(|g| self.nodes[g].cost);
        // Snapshot of the subtree, to restore on failure.
        let Subtree {
            ids: subtree,
            depths,
            up,
        } = self.subtree(node);
        let place: std::collections::HashMap<usize, usize> =
            subtree.iter().enumerate().map(|(k, &id)| (id, k)).collect();
        let phase = self.resteer_phases(&subtree, &up);
        // The snapshot leaves the edges out, nearly all of a node's size (a distribution per
        // step): each edge that a re-steer replaces is kept aside instead, and the others stay
        // where they are.
        let saved: Vec<Node<NX, NZ>> = subtree
            .iter()
            .map(|&id| self.nodes[id].without_edge())
            .collect();
        let mut replaced: Vec<Option<Edge<NX, NZ>>> = (0..subtree.len()).map(|_| None).collect();
        let old_parent = self.nodes[node].parent.expect("never rewire the root");
        let positions: Vec<[f64; 2]> = subtree.iter().map(|&id| self.position(id)).collect();

        self.detach(node, old_parent);
        self.nodes[parent].children.push(node);
        replaced[0] = self.set_edge(node, parent, edge, risk);
        debug_assert_eq!(self.nodes[node].cost.to_bits(), cost.to_bits());
        // Each descendant is re-steered from its parent's new terminal to its target as soon
        // as that parent is done, so branches run in parallel: first the paths to the nodes
        // that failed before, then the others. A node that fails ends the rewire; in its phase,
        // nodes deeper than the shallowest failure are then not needed (those queued are
        // skipped), but every node of the phase up to that depth still is. The counters are
        // those nodes, all of which run whatever the timing: the work of steering each phase
        // level by level. Every phase's edges start where they would without phases, so the
        // tree is the one steering level by level gives.
        //
        // When the best goal node is in the subtree the rewire is undone if the best goal cost
        // rises, which only the nodes whose parents' new costs are within the best goal cost can
        // prevent (edge costs are sums of squares, so no descendant of the others costs less):
        // the rest (phase 2) goes in two, those nodes first, and the others only if one of them
        // keeps the best goal cost from rising.
        let best_cost = best_before.unwrap_or(f64::INFINITY);
        let goal_gate = self.resteer_in_phases && best_node.is_some_and(|g| place.contains_key(&g));
        let mut done = vec![false; subtree.len()];
        done[0] = true;
        let mut failed = Vec::new();
        let mut goal_rose = false;
        let mut resteered = 0;
        for p in 0..4 {
            let pending: Vec<bool> = (0..subtree.len())
                .map(|k| !done[k] && phase[k] <= p.min(2))
                .collect();
            let gated = goal_gate && p == 2;
            let ready: Vec<usize> = (1..subtree.len())
                .filter(|&k| {
                    pending[k]
                        && done[up[k]]
                        && (!gated || self.nodes[subtree[up[k]]].cost <= best_cost)
                })
                .collect();
            if ready.is_empty() {
                continue;
            }
            let mut submitted = vec![false; subtree.len()];
            for &k in &ready {
                submitted[k] = true;
            }
            let mut shallowest_failure = usize::MAX;
            let mut failures = Vec::new();
            self.submit_resteers(ready.iter().map(|&k| (subtree[k], depths[k])));
            while let Some((id, result)) = self.pool.next() {
                let k = place[&id];
                match result {
                    Steered::Checked(e, Ok(risk)) => {
                        let p = self.nodes[id].parent.expect("descendants have parents");
                        let c = self.nodes[p].cost + e.cost;
                        // A node is re-steered at most once per rewire, so what it loses here is
                        // its edge from before the rewire, the one a rollback restores.
                        let old = self.set_edge(id, p, e, risk);
                        if replaced[k].is_none() {
                            replaced[k] = old;
                        }
                        done[k] = true;
                        if depths[k] < shallowest_failure && (!gated || c <= best_cost) {
                            let next: Vec<(usize, usize)> = self.nodes[id]
                                .children
                                .iter()
                                .filter(|c| pending[place[c]])
                                .map(|&c| (c, depths[k] + 1))
                                .collect();
                            for (c, _) in &next {
                                submitted[place[c]] = true;
                            }
                            self.submit_resteers(next);
                        }
                    }
                    Steered::Skipped => {}
                    _ => {
                        failures.push(k);
                        if depths[k] < shallowest_failure {
                            shallowest_failure = depths[k];
                            self.pool.set_cutoff(depths[k] as f64 + 0.5);
                        }
                    }
                }
            }
            // Every node of the phase up to the shallowest failure was submitted: its parent
            // succeeded.
            resteered += (1..subtree.len())
                .filter(|&k| submitted[k] && depths[k] <= shallowest_failure)
                .count();
            // Only the failures at the shallowest depth are remembered: a deeper node may or may
            // not have started before the cutoff fell, by the timing of the threads.
            failed.extend(
                failures
                    .into_iter()
                    .filter(|&k| depths[k] == shallowest_failure)
                    .map(|k| subtree[k]),
            );
            if shallowest_failure != usize::MAX {
                break;
            }
            if gated {
                // The nodes not re-steered yet cost more than the best goal cost whatever their
                // new edges; the others hold their new costs.
                let best = self
                    .goal_nodes()
                    .into_iter()
                    .filter(|g| place.get(g).is_none_or(|&k| done[k]))
                    .map(|g| self.nodes[g].cost)
                    .fold(f64::INFINITY, f64::min);
                if best > best_cost {
                    goal_rose = true;
                    break;
                }
            }
        }
        let ok = failed.is_empty() && !goal_rose;
        self.stats.steer_calls += resteered;
        self.stats.resteer_calls += resteered;
        let best_after = self.best_goal().map(|g| self.nodes[g].cost);
        if ok && best_after.unwrap_or(f64::INFINITY) <= best_before.unwrap_or(f64::INFINITY) {
            for (k, &id) in subtree.iter().enumerate() {
                self.grid.remove(id, positions[k]);
                self.grid.insert(id, self.position(id));
            }
            self.stats.rewires += 1;
            return;
        }
        // Roll back.
        let new_parent = self.nodes[node].parent.expect("attached");
        self.detach(node, new_parent);
        for ((&id, mut n), old) in subtree.iter().zip(saved).zip(replaced) {
            n.edge = old.or_else(|| self.nodes[id].edge.take());
            self.nodes[id] = n;
        }
        for id in failed {
            self.nodes[id].resteer_failed = Some(self.stats.iterations);
        }
        self.nodes[old_parent].children.push(node);
        self.nodes[old_parent].children.sort_unstable();
        self.stats.rejected_rewires += 1;
    }

    /// Node `node` and its descendants, breadth first.
    fn subtree(&self, node: usize) -> Subtree {
        let mut t = Subtree {
            ids: vec![node],
            depths: vec![0],
            up: vec![0],
        };
        let mut i = 0;
        while i < t.ids.len() {
            let children = &self.nodes[t.ids[i]].children;
            t.ids.extend(children.iter().copied());
            t.depths
                .extend(std::iter::repeat_n(t.depths[i] + 1, children.len()));
            t.up.extend(std::iter::repeat_n(i, children.len()));
            i += 1;
        }
        t
    }

    /// The phase in which each node of a subtree (`ids`, `up` of a [`Subtree`]) is re-steered
    /// after its root is rewired. Which descendant fails is much the same from one rewire to
    /// the next: in 3000 unicycle iterations (k-nearest) a node that had failed before failed
    /// again in 1,675 of the 1,922 rewires undone for an infeasible descendant, and
    /// re-steering the paths to those nodes alone would have taken 9.7k of their 52k
    /// re-steers. So each node has a phase: 0 on the path to the one that failed last (the
    /// shallowest of those), 1 on the paths to the others that have failed, 2 the rest (all 2
    /// without `resteer_in_phases`). A node's phase is never below its parent's.
    fn resteer_phases(&self, ids: &[usize], up: &[usize]) -> Vec<u8> {
        let mut phase = vec![2u8; ids.len()];
        let mut last: Option<(usize, usize)> = None;
        for k in (1..ids.len()).filter(|_| self.resteer_in_phases) {
            if let Some(at) = self.nodes[ids[k]].resteer_failed {
                if last.is_none_or(|(a, _)| at > a) {
                    last = Some((at, k));
                }
                let mut a = k;
                while a != 0 && phase[a] == 2 {
                    phase[a] = 1;
                    a = up[a];
                }
            }
        }
        if let Some((_, mut a)) = last {
            while a != 0 {
                phase[a] = 0;
                a = up[a];
            }
        }
        phase
    }

    /// The re-steer of node `id` (at `depth` below the rewired node) from its parent's terminal
    /// (from its edge's inputs with `planner.resteer = "warm"`, the module docs say why), under
    /// the node's id and skipped once the cutoff falls below its depth.
    fn resteer_job(&self, id: usize, depth: usize) -> Job<NX, NZ> {
        let n = &self.nodes[id];
        let edge = n.edge.as_ref().expect("non-root");
        let parent = n.parent.expect("non-root");
        Job {
            rank: depth as f64,
            warm_start: (self.resteer != Resteer::Cold).then(|| edge.inputs.clone()),
            rollout: self.resteer == Resteer::Rollout,
            end_in: n.in_goal.then_some(self.goal),
            end_near: self
                .rollout_reach
                .filter(|_| self.resteer == Resteer::Rollout)
                .zip(n.anchor)
                .map(|(r, a)| (a, r)),
            ..self.job(id, parent, edge.target, f64::INFINITY)
        }
    }

    /// Queues the re-steering of each `(node, depth)` ([`Planner::resteer_job`]); a walk's
    /// result for exactly that job is taken instead.
    fn submit_resteers(&mut self, nodes: impl IntoIterator<Item = (usize, usize)>) {
        let jobs: Vec<Job<NX, NZ>> = nodes
            .into_iter()
            .map(|(id, depth)| self.resteer_job(id, depth))
            .collect();
        self.pool.submit_reusing(jobs);
    }

    /// Walks ([`Walk`]) for the rewire candidates after the first that will be tried whatever
    /// the rewires before them do: their edges from `new` (`results`, of the candidates at
    /// `promising`) are feasible and cheaper now, and their subtrees hold no earlier tried
    /// candidate and lie in none (a rewire changes only its own subtree). Each walk runs its
    /// subtree's first [`WALK_NODES`] re-steers in about the order the rewire asks for them
    /// (by phase, then breadth first). Returns each candidate's walk id.
    fn walk_ahead(
        &mut self,
        new: usize,
        candidates: &[usize],
        promising: &[usize],
        results: &[Steered<NX, NZ>],
    ) -> Vec<Option<u64>> {
        let mut walks = vec![None; candidates.len()];
        if self.pool.threads() < 2 && !self.walks_on_caller {
            return walks;
        }
        let from = self.origin(new);
        // The tried candidates so far, each with its ancestors.
        let mut tried: Vec<(usize, Vec<usize>)> = Vec::new();
        for (&k, result) in promising.iter().zip(results) {
            let Steered::Checked(edge, Ok(risk)) = result else {
                continue;
            };
            let node = candidates[k];
            if from.cost + edge.cost >= self.nodes[node].cost {
                continue;
            }
            let ancestors = self.ancestors(node);
            let nested = tried
                .iter()
                .any(|(t, above)| ancestors.contains(t) || above.contains(&node));
            let first = tried.is_empty();
            tried.push((node, ancestors));
            if first || nested || self.nodes[node].children.is_empty() {
                continue;
            }
            let t = self.subtree(node);
            let phase = self.resteer_phases(&t.ids, &t.up);
            let root = from.below(edge, *risk);
            let mut order: Vec<usize> = (1..t.ids.len()).collect();
            order.sort_by_key(|&i| (phase[i], i));
            let walk = self.walk_of(&t, &order, root);
            walks[k] = Some(if self.walks_on_caller {
                self.pool.walk_here(walk)
            } else {
                self.pool.walk(walk)
            });
        }
        walks
    }

    /// The walk of the first [`WALK_NODES`] of subtree `t`'s nodes at places `order` (parents
    /// before children, the root's children's parent being the root), from `root`.
    fn walk_of(&self, t: &Subtree, order: &[usize], root: Origin<NZ>) -> Walk<NX, NZ> {
        let mut place = vec![usize::MAX; t.ids.len()];
        let mut nodes = Vec::with_capacity(order.len().min(WALK_NODES));
        for (at, &i) in order.iter().take(WALK_NODES).enumerate() {
            place[i] = at;
            let up = (t.up[i] != 0).then(|| place[t.up[i]]);
            nodes.push((up, self.resteer_job(t.ids[i], t.depths[i])));
        }
        Walk { root, nodes }
    }

    fn detach(&mut self, node: usize, parent: usize) {
        self.nodes[parent].children.retain(|&c| c != node);
    }

    /// Sets node `id`'s parent link to `parent` and its `edge`, which uses `risk`, with the cost,
    /// step and path risk that make (the callers move it between the parents' `children`);
    /// returns the edge it replaced.
    fn set_edge(
        &mut self,
        id: usize,
        parent: usize,
        edge: Edge<NX, NZ>,
        risk: PathRisk,
    ) -> Option<Edge<NX, NZ>> {
        let end = self.origin(parent).below(&edge, risk);
        let n = &mut self.nodes[id];
        n.risk = end.risk;
        n.closed_loop = end.closed_loop;
        n.parent = Some(parent);
        n.cost = end.cost;
        n.terminal = end.terminal;
        n.step = end.step;
        n.in_goal = self
            .goal
            .contains([end.terminal.mean[0], end.terminal.mean[1]]);
        n.edge.replace(edge)
    }

    /// Runs `iterate` until `iterations`, `goal_nodes` goal nodes, or `should_stop()`.
    pub fn run(
        &mut self,
        iterations: usize,
        goal_nodes: Option<usize>,
        should_stop: &mut dyn FnMut(&Self) -> bool,
    ) -> StopReason {
        while self.stats.iterations < iterations {
            if should_stop(self) {
                return StopReason::Budget;
            }
            self.iterate();
            if let Some(g) = goal_nodes
                && self.goal_nodes().len() >= g
            {
                return StopReason::GoalNodes;
            }
        }
        StopReason::Iterations
    }

    /// The node ids from the root to `id`.
    pub fn path_to(&self, id: usize) -> Vec<usize> {
        let mut path = vec![id];
        path.extend(self.ancestors(id));
        path.reverse();
        path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A planner on the small test world (`tests/fixtures/plan_small.toml`) as `change` leaves
    /// it, on one thread, after 150 iterations with `seed`; and its scenario.
    fn grown(seed: u64, change: impl FnOnce(&mut Scenario)) -> (Planner<3, 5, 5>, Scenario) {
        let path = format!(
            "{}/../tests/fixtures/plan_small.toml",
            env!("CARGO_MANIFEST_DIR")
        );
        let mut s =
            Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
        change(&mut s);
        let mut p = Planner::<3, 5, 5>::new(&s, CheckKind::Dr, seed, 1).unwrap();
        p.run(150, None, &mut |_| false);
        (p, s)
    }

    /// A draw that informed sampling rejects could not have made a node cheaper than the best
    /// goal node: steered from each of its possible parents (the nearest node and the near
    /// nodes), no edge costs less than the room the parent leaves under the best goal cost.
    /// The draws after a run that found a path, some kept and some rejected.
    #[test]
    fn a_rejected_draw_could_not_have_beaten_the_best_goal_node() {
        let (mut p, s) = grown(3, |s| s.planner.sampling = Sampling::Informed);
        let best = p.best_goal().map(|g| p.nodes[g].cost).expect("a path");
        assert!(p.stats.rejected_samples > 0, "{:?}", p.stats);
        let mut fresh = Steerer::<3, 5, 5>::new(&s).unwrap();
        let (mut rejected, mut kept, mut steered) = (0, 0, 0);
        for _ in 0..200 {
            let sample = p.sample();
            let nearest = p.nearest_node(&sample).unwrap();
            let target = p.saturate(nearest, sample);
            let near = p.near(&target);
            if p.could_improve(best, nearest, &target, &near) {
                kept += 1;
                continue;
            }
            rejected += 1;
            // A parent at the best cost or above cannot beat it whatever the bound says.
            for u in std::iter::once(nearest).chain(near) {
                let n = &p.nodes[u];
                if n.cost >= best {
                    continue;
                }
                if let Some(edge) = fresh.solve(&n.terminal, &target, None) {
                    steered += 1;
                    assert!(
                        n.cost + edge.cost >= best,
                        "node {u} ({}) reaches {target:?} for {}, under {best}",
                        n.cost,
                        edge.cost
                    );
                }
            }
        }
        assert!(rejected > 0 && kept > 0, "{rejected} rejected, {kept} kept");
        assert!(steered > 0);
    }

    /// In the k-nearest form, the near nodes of any target are the k live nodes nearest to it
    /// in the planner's metric (ties to the smaller id), as a search of every node finds them.
    #[test]
    fn the_k_nearest_are_the_nearest_in_the_metric() {
        let (mut p, _) = grown(5, |s| s.planner.neighbors = Neighbors::KNearest);
        let k = p.k();
        assert!(p.node_count() > k);
        for _ in 0..50 {
            let target = p.sample();
            let mut all: Vec<usize> = (0..p.nodes.len()).filter(|&i| p.alive(i)).collect();
            all.sort_by(|&a, &b| {
                p.distance(a, &target)
                    .total_cmp(&p.distance(b, &target))
                    .then(a.cmp(&b))
            });
            all.truncate(k);
            all.sort_unstable();
            assert_eq!(p.near(&target), all);
        }
    }
}
