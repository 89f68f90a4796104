//! `Planner`: NRB-RRT* (paper Algorithm 1). A tree of state *distributions*: each node holds the
//! edge from its parent — the distributions after each step, the inputs, the steering target —
//! its cost `J[N] = J[parent] + ΔJ`, and its absolute time in steps from the root.
//!
//! Invariant: every live node holds exactly what [`Steerer::steer`] produces from its parent's
//! stored terminal distribution to its stored target, and that edge passes [`RiskChecker`]. A
//! rewire re-steers and re-checks the whole subtree; it is dropped if any descendant becomes
//! infeasible or the best goal cost would rise, so the best cost never increases. (A re-steered
//! node other than the best may end just outside the goal region, so the goal-node count can
//! dip.)
//!
//! Steering candidates (choose-parent and rewire) run in parallel on crossbeam scoped threads;
//! results are gathered by candidate index, so the tree is the same for any thread count.

use nalgebra::SVector;
use nrb_core::scenario::{DistanceMetric, Scenario};
use nrb_core::{CheckKind, Rect, Rng};
use nrb_perception::Gaussian;

use crate::check::RiskChecker;
use crate::grid::Grid;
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
}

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
}

#[derive(Debug)]
pub struct Planner<const NX: usize, const NZ: usize, const P: usize> {
    pub nodes: Vec<Node<NX, NZ>>,
    workers: Vec<Steerer<NX, NZ, P>>,
    checker: RiskChecker,
    grid: Grid,
    rng: Rng,
    metric: DistanceMetric,
    sample: Rect,
    heading: [f64; 2],
    goal: Rect,
    goal_bias: f64,
    saturation: f64,
    gamma: f64,
    mu_max: f64,
    /// Skip candidates by the edge cost's lower bound (on by default; the tree is the same
    /// either way, which a test checks with it off).
    pub prune_by_bound: bool,
    pub stats: PlanStats,
}

/// Paper eq. (nonhol_dist): from pose `from` to pose `to`, with the angles measured from the
/// line of sight from `from`: `sqrt(r² + (kφ φ)²) + kδ |δ|`.
pub fn nonholonomic_distance(from: [f64; 3], to: [f64; 3], k_phi: f64, k_delta: f64) -> f64 {
    use nrb_core::linalg::wrap_angle;
    let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
    let r = (dx * dx + dy * dy).sqrt();
    let los = dy.atan2(dx);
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
        let workers = (0..threads.clamp(1, cores.max(1) * 2))
            .map(|_| Steerer::new(s))
            .collect::<Result<Vec<_>, _>>()?;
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
        };
        Ok(Self {
            nodes: vec![root],
            workers,
            checker: RiskChecker::new(s, check),
            grid,
            rng: Rng::seed_from_u64(seed),
            metric: p.distance,
            sample: p.sample.region,
            heading: p.sample.heading_rad,
            goal: s.goal,
            goal_bias: p.goal_bias,
            saturation: p.saturation_m,
            gamma: p.gamma,
            mu_max: p.mu_max,
            prune_by_bound: true,
            stats: PlanStats::default(),
        })
    }

    pub fn checker(&self) -> &RiskChecker {
        &self.checker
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
            if self.checker.position_free(p) {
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
        (self.gamma * (n.ln() / n).powf(1.0 / 3.0)).min(self.mu_max)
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

    /// DR-Feasible (Algorithm 2) of an edge leaving node `from`.
    pub fn feasible(&self, from: usize, edge: &Edge<NX, NZ>) -> bool {
        let parent = &self.nodes[from];
        let means: Vec<&[f64]> = edge
            .distributions
            .iter()
            .map(|g| g.mean.as_slice())
            .collect();
        let covs: Vec<&[f64]> = edge
            .distributions
            .iter()
            .map(|g| g.covariance.as_slice())
            .collect();
        self.checker
            .check_edge(
                parent.step + 1,
                parent.terminal.mean.as_slice(),
                &means,
                &covs,
                NZ,
            )
            .is_ok()
    }

    /// `edge` (from node `from`) with its distributions: the propagation is done only for edges
    /// whose cost can win. `None` when it fails.
    fn propagated(&mut self, from: usize, mut edge: Edge<NX, NZ>) -> Option<Edge<NX, NZ>> {
        let start = self.nodes[from].terminal;
        self.workers[0].propagate(&start, &mut edge).then_some(edge)
    }

    /// The lower bound of an edge's cost from node `from` to `target`
    /// ([`Steerer::cost_lower_bound`]), or 0 with pruning off.
    fn edge_bound(&self, from: usize, target: &SVector<f64, NX>) -> f64 {
        if !self.prune_by_bound {
            return 0.0;
        }
        let from = &self.nodes[from].terminal.mean;
        self.workers[0].cost_lower_bound(from.as_slice(), target)
    }

    /// Whether an edge from node `from` to `target` could give a cost below `than`: not when
    /// the node's cost plus the edge's lower bound already reaches it. Skipping those leaves the
    /// tree exactly as steering them would.
    fn may_improve(&mut self, from: usize, target: &SVector<f64, NX>, than: f64) -> bool {
        let cost = self.nodes[from].cost;
        if cost >= than {
            return false;
        }
        if cost + self.edge_bound(from, target) >= than {
            self.stats.pruned_by_bound += 1;
            return false;
        }
        true
    }

    /// Steers each `(from node, target)` pair on the workers in parallel; results in input order.
    /// `propagate`: also the covariance propagation (otherwise the edges have their inputs and
    /// cost only, see [`Planner::propagated`]).
    fn steer_many(
        &mut self,
        jobs: &[(usize, SVector<f64, NX>)],
        propagate: bool,
    ) -> Vec<Option<Edge<NX, NZ>>> {
        self.stats.steer_calls += jobs.len();
        let starts: Vec<Gaussian<NZ>> = jobs
            .iter()
            .map(|(id, _)| self.nodes[*id].terminal)
            .collect();
        let mut results: Vec<Option<Edge<NX, NZ>>> = vec![None; jobs.len()];
        // Workers take the next job as they finish one (solves take from 2 to 100 SQP
        // iterations). Which worker solves a job does not change its result: a steering solve
        // starts from scratch (straight-line guess, no multipliers, empty working set), so the
        // results do not depend on timing or on the thread count (tested).
        let next = std::sync::atomic::AtomicUsize::new(0);
        let take = |worker: &mut Steerer<NX, NZ, P>| {
            let mut out = Vec::new();
            loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some((_, target)) = jobs.get(i) else {
                    break;
                };
                let edge = if propagate {
                    worker.steer(&starts[i], target)
                } else {
                    worker.solve(&starts[i], target)
                };
                out.push((i, edge));
            }
            out
        };
        // The calling thread is one of the workers: one spawn fewer per batch, none for one job.
        let workers = self.workers.len().min(jobs.len()).max(1);
        let (own, others) = self.workers[..workers]
            .split_first_mut()
            .expect("at least one worker");
        let mut chunks: Vec<Vec<(usize, Option<Edge<NX, NZ>>)>> = Vec::new();
        if others.is_empty() {
            chunks.push(take(own));
        } else {
            crossbeam::scope(|scope| {
                let handles: Vec<_> = others
                    .iter_mut()
                    .map(|worker| {
                        let take = &take;
                        scope.spawn(move |_| take(worker))
                    })
                    .collect();
                chunks.push(take(own));
                for h in handles {
                    chunks.push(h.join().expect("a steering worker panicked"));
                }
            })
            .expect("steering threads");
        }
        for (i, r) in chunks.into_iter().flatten() {
            results[i] = r;
        }
        results
    }

    /// One tree expansion (paper Algorithm 1).
    pub fn iterate(&mut self) {
        self.stats.iterations += 1;
        let mut target = self.sample();
        let Some(nearest) = self.grid.nearest([target[0], target[1]], |id| {
            if self.alive(id) {
                self.distance(id, &target)
            } else {
                f64::INFINITY
            }
        }) else {
            return;
        };
        // Saturation: no target farther than `saturation` from the nearest node.
        let p = self.position(nearest);
        let d = ((target[0] - p[0]).powi(2) + (target[1] - p[1]).powi(2)).sqrt();
        if d > self.saturation {
            let s = self.saturation / d;
            target[0] = p[0] + s * (target[0] - p[0]);
            target[1] = p[1] + s * (target[1] - p[1]);
        }
        let radius = self.radius();
        // All near nodes are rewiring candidates (the nearest too, unless it becomes the parent);
        // the nearest is steered first for choose-parent, the others after it.
        let all_near = self.near_nodes(&target, radius);
        let near: Vec<usize> = all_near
            .iter()
            .copied()
            .filter(|&id| id != nearest)
            .collect();
        // Lines 4–6: the nearest node's edge must be feasible for the iteration to go on.
        let Some(edge) = self.steer_many(&[(nearest, target)], true).pop().flatten() else {
            return;
        };
        if !self.feasible(nearest, &edge) {
            self.stats.infeasible_edges += 1;
            return;
        }
        let c = self.nodes[nearest].cost + edge.cost;
        let mut best = (nearest, edge, c);
        // Lines 10–14. Edge costs are sums of squares (ΔJ ≥ 0), so a near node whose own cost is
        // already no better than the best connection cannot win: it is not steered at all. The
        // result is the same as steering every near node.
        let jobs: Vec<(usize, SVector<f64, NX>)> = near
            .iter()
            .filter(|&&id| self.may_improve(id, &target, best.2))
            .map(|&id| (id, target))
            .collect();
        let edges = self.steer_many(&jobs, false);
        for (k, edge) in edges.into_iter().enumerate() {
            let from = jobs[k].0;
            let Some(edge) = edge else { continue };
            let c = self.nodes[from].cost + edge.cost;
            if c >= best.2 {
                continue;
            }
            let Some(edge) = self.propagated(from, edge) else {
                continue;
            };
            if !self.feasible(from, &edge) {
                self.stats.infeasible_edges += 1;
                continue;
            }
            best = (from, edge, c);
        }
        let (parent, edge, cost) = best;
        let id = self.add_node(parent, edge, cost);
        self.rewire(id, &all_near);
    }

    fn add_node(&mut self, parent: usize, edge: Edge<NX, NZ>, cost: f64) -> usize {
        let id = self.nodes.len();
        let terminal = *edge.terminal();
        let step = self.nodes[parent].step + edge.distributions.len();
        let in_goal = self.goal.contains([terminal.mean[0], terminal.mean[1]]);
        self.nodes.push(Node {
            parent: Some(parent),
            children: Vec::new(),
            cost,
            step,
            edge: Some(edge),
            terminal,
            in_goal,
        });
        self.nodes[parent].children.push(id);
        self.grid.insert(id, [terminal.mean[0], terminal.mean[1]]);
        id
    }

    /// Lines 17–22: try `new` as the parent of each near node (ancestors of `new` excluded).
    fn rewire(&mut self, new: usize, near: &[usize]) {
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
        let promising: Vec<bool> = candidates
            .iter()
            .zip(&bounds)
            .map(|(&id, b)| new_cost + b < self.nodes[id].cost)
            .collect();
        let jobs: Vec<(usize, SVector<f64, NX>)> = (0..candidates.len())
            .filter(|&k| promising[k])
            .map(|k| (new, targets[k]))
            .collect();
        let mut batch = self.steer_many(&jobs, false).into_iter();
        for k in 0..candidates.len() {
            let target_node = candidates[k];
            let edge = if promising[k] {
                batch.next().flatten()
            } else if new_cost + bounds[k] < self.nodes[target_node].cost {
                self.steer_many(&[(new, targets[k])], false).pop().flatten()
            } else {
                self.stats.pruned_by_bound += 1;
                continue;
            };
            let Some(edge) = edge else { continue };
            // The tree may have changed since the jobs were made (an earlier rewire in this loop).
            if !self.alive(target_node) || self.ancestors(new).contains(&target_node) {
                continue;
            }
            let c = self.nodes[new].cost + edge.cost;
            if c >= self.nodes[target_node].cost {
                continue;
            }
            let Some(edge) = self.propagated(new, edge) else {
                continue;
            };
            if !self.feasible(new, &edge) {
                continue;
            }
            self.try_reparent(target_node, new, edge, c);
        }
    }

    /// Gives `node` the parent `parent` with `edge`, re-steering and re-checking its subtree.
    /// Rolls everything back if any descendant becomes infeasible or the best goal cost rises.
    fn try_reparent(&mut self, node: usize, parent: usize, edge: Edge<NX, NZ>, cost: f64) {
        let best_before = self.best_goal().map(|g| self.nodes[g].cost);
        // Snapshot of the subtree (node and descendants), to restore on failure.
        let mut subtree = vec![node];
        let mut i = 0;
        while i < subtree.len() {
            subtree.extend(self.nodes[subtree[i]].children.iter().copied());
            i += 1;
        }
        let saved: Vec<Node<NX, NZ>> = subtree.iter().map(|&id| self.nodes[id].clone()).collect();
        let old_parent = self.nodes[node].parent.expect("never rewire the root");
        let positions: Vec<[f64; 2]> = subtree.iter().map(|&id| self.position(id)).collect();

        self.detach(node, old_parent);
        self.nodes[parent].children.push(node);
        self.set_edge(node, parent, edge, cost);
        // Level by level: each child is re-steered from its parent's new terminal to its target;
        // the children of one level depend only on the level above, so a level is steered in
        // parallel.
        let mut ok = true;
        let mut level: Vec<usize> = self.nodes[node].children.clone();
        while ok && !level.is_empty() {
            let jobs: Vec<(usize, SVector<f64, NX>)> = level
                .iter()
                .map(|&id| {
                    let p = self.nodes[id].parent.expect("descendants have parents");
                    (p, self.nodes[id].edge.as_ref().expect("non-root").target)
                })
                .collect();
            self.stats.resteer_calls += jobs.len();
            let edges = self.steer_many(&jobs, true);
            let mut next = Vec::new();
            for (k, edge) in edges.into_iter().enumerate() {
                let (id, p) = (level[k], jobs[k].0);
                match edge {
                    Some(e) if self.feasible(p, &e) => {
                        let c = self.nodes[p].cost + e.cost;
                        self.set_edge(id, p, e, c);
                        next.extend(self.nodes[id].children.iter().copied());
                    }
                    _ => {
                        ok = false;
                        break;
                    }
                }
            }
            level = next;
        }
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
        for (k, &id) in subtree.iter().enumerate() {
            self.nodes[id] = saved[k].clone();
        }
        self.nodes[old_parent].children.push(node);
        self.nodes[old_parent].children.sort_unstable();
        self.stats.rejected_rewires += 1;
    }

    fn detach(&mut self, node: usize, parent: usize) {
        self.nodes[parent].children.retain(|&c| c != node);
    }

    fn set_edge(&mut self, id: usize, parent: usize, edge: Edge<NX, NZ>, cost: f64) {
        let terminal = *edge.terminal();
        let n = &mut self.nodes[id];
        n.parent = Some(parent);
        n.cost = cost;
        n.terminal = terminal;
        n.in_goal = self.goal.contains([terminal.mean[0], terminal.mean[1]]);
        n.edge = Some(edge);
        let step = self.nodes[parent].step
            + self.nodes[id]
                .edge
                .as_ref()
                .expect("set")
                .distributions
                .len();
        self.nodes[id].step = step;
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
