//! NRB-RRT* properties on a small world: the tree invariant (every node is exactly what steering
//! from its parent's terminal distribution to its target gives from the edge's own initial guess,
//! cold or, once re-steered, its old inputs, or their rollout; DR-feasible, and its path's risk
//! the parent's plus its edge's, within β), under every risk allocation, both forms of near
//! nodes, informed sampling and for the bicycle too, the same tree for any thread count, and a
//! best cost that never increases.

use nrb_core::math;
use nrb_core::{Allocation, CheckKind, Scenario};
use nrb_planner::{Edge, Planner, Steerer, WalkedResults};

fn fixture() -> Scenario {
    let path = format!(
        "{}/../tests/fixtures/plan_small.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap()
}

type P = Planner<3, 5, 5>;

/// The node's edge re-checked from its parent: its path's risk must be the parent's followed by
/// the edge's, bit for bit, and within the budget.
fn checked_edge<const NX: usize, const NZ: usize, const NP: usize>(
    p: &Planner<NX, NZ, NP>,
    id: usize,
) -> bool {
    let node = &p.nodes[id];
    let parent = &p.nodes[node.parent.unwrap()];
    match p.feasible(node.parent.unwrap(), node.edge.as_ref().unwrap()) {
        Ok(edge_risk) => {
            let risk = parent.risk.then(edge_risk);
            risk.bits() == node.risk.bits() && p.checker().within_budget(risk, node.step)
        }
        Err(_) => false,
    }
}

fn with_allocation(allocation: Allocation) -> Scenario {
    let mut s = fixture();
    s.risk = s.risk.reallocated(allocation).unwrap();
    s
}

#[test]
fn every_node_is_what_steering_from_its_parent_gives_and_is_feasible() {
    for allocation in [Allocation::Uniform, Allocation::Path, Allocation::Iterative] {
        tree_invariant(&with_allocation(allocation));
    }
    tree_invariant(&closed_loop());
    tree_invariant(&k_nearest());
    tree_invariant(&warm(k_nearest()));
    tree_invariant(&warm(closed_loop()));
    tree_invariant(&rolled_out(k_nearest()));
    tree_invariant(&rolled_out(closed_loop()));
    tree_invariant(&within_reach(rolled_out(k_nearest()), 0.2));
    // Long enough to find a path and reject draws after it.
    let mut informed = fixture();
    informed.planner.sampling = nrb_core::scenario::Sampling::Informed;
    tree_invariant_of::<3, 5, 5>(&informed, 3, 150);
}

/// The bicycle's tree, with its default rolled-out re-steers and with warm ones (four states,
/// the joint state of six).
#[test]
fn the_bicycles_nodes_are_what_steering_from_their_parents_gives() {
    let s = scenario("bicycle");
    assert_eq!(s.planner.resteer, nrb_core::scenario::Resteer::Rollout);
    tree_invariant_of::<4, 6, 4>(&s, 7, 80);
    tree_invariant_of::<4, 6, 4>(&warm(s), 7, 80);
}

/// Runs 150 iterations on `s` (seed 3), one at a time, and hands `f` each node whose edge an
/// iteration made again (its inputs or its end changed) with the inputs it held before.
fn each_remade_edge(s: &Scenario, mut f: impl FnMut(usize, &Edge<3, 5>, &[[f64; 2]])) {
    let mut p = P::new(s, CheckKind::Dr, 3, 2).unwrap();
    let mut before: Vec<(Vec<[f64; 2]>, Vec<f64>)> = Vec::new();
    for _ in 0..150 {
        p.iterate();
        for (id, (old, end)) in before.iter().enumerate().skip(1) {
            let edge = p.nodes[id].edge.as_ref().unwrap();
            if edge.inputs != *old || edge.terminal().mean.as_slice() != end.as_slice() {
                f(id, edge, old);
            }
        }
        before = p
            .nodes
            .iter()
            .map(|n| match &n.edge {
                Some(e) => (e.inputs.clone(), e.terminal().mean.as_slice().to_vec()),
                None => (Vec::new(), Vec::new()),
            })
            .collect();
    }
}

/// A warm re-steer starts from the inputs the node held before it: each edge that changed with a
/// warm start is compared with the node's inputs of the iteration before. A node re-steered
/// twice in one iteration (below two rewired nodes of one rewire loop, or rewired itself and
/// then below another) starts its second from its first new edge, so some differ (10 of 57
/// here); inputs taken from anywhere else would match none.
#[test]
fn a_warm_resteer_starts_from_the_inputs_it_replaces() {
    let (mut changed, mut matched) = (0, 0);
    each_remade_edge(&warm(k_nearest()), |_, edge, old| {
        if let Some(w) = edge.warm_start.as_ref().filter(|_| edge.inputs != *old) {
            changed += 1;
            matched += usize::from(w == old);
        }
    });
    assert!(changed > 0, "no warm re-steer");
    assert!(matched * 4 >= changed * 3, "{matched} of {changed}");
}

/// A rolled-out re-steer is made from the inputs the node held before it (as a warm one, a
/// node made twice in one iteration starts its second from its first) and keeps them, clamped
/// into their bounds, which they already are: no solve. Its target moves to where they now lead,
/// the deterministic rollout's end, near the filter's propagated mean.
#[test]
fn a_rolled_out_resteer_keeps_its_inputs() {
    let (mut rolled, mut matched) = (0, 0);
    each_remade_edge(&rolled_out(k_nearest()), |id, edge, old| {
        if !edge.rolled_out {
            return;
        }
        rolled += 1;
        matched += usize::from(edge.warm_start.as_deref() == Some(old));
        assert_eq!(Some(&edge.inputs), edge.warm_start.as_ref(), "node {id}");
        let end = edge.terminal().mean;
        assert!(
            math::hypot(end[0] - edge.target[0], end[1] - edge.target[1]) < 0.05,
            "node {id}: target {:?}, mean {end:?}",
            edge.target
        );
    });
    assert!(rolled > 0, "no rolled-out re-steer");
    assert!(matched * 4 >= rolled * 3, "{matched} of {rolled}");
}

/// With `planner.rollout_reach_m`, no rolled-out node ends farther than the reach from the target
/// it was made for, at any iteration; without the bound the same world leaves rolled-out nodes
/// farther away, so the bound is what holds them.
#[test]
fn a_rolled_out_node_stays_within_its_reach() {
    let reach = 0.2;
    let moved = |n: &nrb_planner::Node<3, 5>| {
        let (end, a) = (n.terminal.mean, n.anchor.unwrap());
        math::hypot(end[0] - a[0], end[1] - a[1])
    };
    let mut p = P::new(
        &within_reach(rolled_out(k_nearest()), reach),
        CheckKind::Dr,
        3,
        2,
    )
    .unwrap();
    let mut rolled = 0;
    for _ in 0..150 {
        p.iterate();
        for n in p.nodes.iter().skip(1) {
            if n.edge.as_ref().unwrap().rolled_out {
                rolled += 1;
                assert!(
                    moved(n) <= reach,
                    "a rolled-out node {} m from its anchor",
                    moved(n)
                );
            }
        }
    }
    assert!(rolled > 0, "no rolled-out node");
    let mut free = P::new(&rolled_out(k_nearest()), CheckKind::Dr, 3, 2).unwrap();
    free.run(150, None, &mut |_| false);
    let farthest = free
        .nodes
        .iter()
        .skip(1)
        .filter(|n| n.edge.as_ref().unwrap().rolled_out)
        .map(moved)
        .fold(0.0, f64::max);
    assert!(
        farthest > reach,
        "unbounded, the farthest moved {farthest} m"
    );
}

/// Rolled-out nodes held within `reach` of where they were made (`planner.rollout_reach_m`).
fn within_reach(mut s: Scenario, reach: f64) -> Scenario {
    s.planner.rollout_reach_m = Some(reach);
    s
}

/// Descendants re-steered from their old inputs (`planner.resteer = "warm"`).
fn warm(mut s: Scenario) -> Scenario {
    s.planner.resteer = nrb_core::scenario::Resteer::Warm;
    s
}

/// Descendants rolled out from their new starts (`planner.resteer = "rollout"`).
fn rolled_out(mut s: Scenario) -> Scenario {
    s.planner.resteer = nrb_core::scenario::Resteer::Rollout;
    s
}

/// The uniform allocation with the k nearest as near nodes.
fn k_nearest() -> Scenario {
    let mut s = fixture();
    s.planner.neighbors = nrb_core::scenario::Neighbors::KNearest;
    s
}

/// The iterative allocation checked on the closed-loop covariance.
fn closed_loop() -> Scenario {
    let mut s = with_allocation(Allocation::Iterative);
    s.planner.covariance = nrb_core::scenario::CovarianceModel::ClosedLoop;
    s
}

fn tree_invariant(s: &Scenario) {
    tree_invariant_of::<3, 5, 5>(s, 3, 120);
}

/// The tree invariant of a planner on `s` with `seed` after `iterations`.
fn tree_invariant_of<const NX: usize, const NZ: usize, const NP: usize>(
    s: &Scenario,
    seed: u64,
    iterations: usize,
) {
    let s = s.clone();
    let mut p = Planner::<NX, NZ, NP>::new(&s, CheckKind::Dr, seed, 2).unwrap();
    p.run(iterations, None, &mut |_| false);
    assert!(p.stats.rewires > 0, "the run must exercise rewiring");
    let mut fresh = Steerer::<NX, NZ, NP>::new(&s).unwrap();
    let warm = p.nodes[1..]
        .iter()
        .filter_map(|n| n.edge.as_ref().unwrap().warm_start.as_ref())
        .inspect(|u| assert_eq!(u.len(), s.steering.horizon))
        .count();
    if s.planner.sampling == nrb_core::scenario::Sampling::Informed {
        assert!(p.stats.rejected_samples > 0, "{:?}", p.stats);
    }
    let rolled = p.nodes[1..]
        .iter()
        .filter(|n| n.edge.as_ref().unwrap().rolled_out)
        .count();
    match s.planner.resteer {
        nrb_core::scenario::Resteer::Cold => {
            assert_eq!(warm, 0, "cold re-steers keep no warm start");
        }
        nrb_core::scenario::Resteer::Warm => assert!(
            warm > 0 && warm <= p.stats.resteer_calls && rolled == 0,
            "{warm} warm-started edges, {rolled} rolled out, {} re-steers",
            p.stats.resteer_calls
        ),
        // Each edge kept a warm start only by a rollout (a failed one is steered cold).
        nrb_core::scenario::Resteer::Rollout => assert!(
            rolled > 0 && rolled == warm && rolled <= p.stats.resteer_calls,
            "{warm} warm-started edges, {rolled} rolled out, {} re-steers",
            p.stats.resteer_calls
        ),
    }
    for id in 1..p.nodes.len() {
        let node = &p.nodes[id];
        let parent = &p.nodes[node.parent.unwrap()];
        let edge = node.edge.as_ref().unwrap();
        let again = if edge.rolled_out {
            let mut e = fresh
                .roll_out(&parent.terminal, edge.warm_start.as_deref().unwrap())
                .expect("inside the world");
            assert!(fresh.propagate(&parent.terminal, parent.closed_loop.as_ref(), &mut e));
            e
        } else {
            fresh
                .steer(
                    &parent.terminal,
                    parent.closed_loop.as_ref(),
                    &edge.target,
                    edge.warm_start.as_deref(),
                )
                .expect("steerable")
        };
        assert_eq!(
            &again, edge,
            "node {id}: stored edge differs from re-steering"
        );
        assert_eq!(node.terminal, *edge.terminal());
        assert_eq!(node.closed_loop, edge.closed_loop.last().copied());
        assert_eq!(
            edge.closed_loop.is_empty(),
            s.planner.covariance == nrb_core::scenario::CovarianceModel::Estimate
        );
        assert_eq!(node.step, parent.step + edge.distributions.len());
        assert!((node.cost - (parent.cost + edge.cost)).abs() <= 1e-9 * node.cost.max(1.0));
        assert!(checked_edge(&p, id), "node {id} is not DR-feasible");
        assert!(parent.children.contains(&id));
    }
}

/// The tree and every counter are the same for any thread count and from run to run: the
/// workers' speculative jobs (near nodes steered while the nearest is, the next iteration's
/// nearest, descendants below a failed re-steer) change only what is computed, never what is used.
#[test]
fn same_tree_and_counters_for_any_thread_count() {
    for allocation in [Allocation::Uniform, Allocation::Iterative] {
        same_tree_for_any_thread_count(&with_allocation(allocation));
    }
    same_tree_for_any_thread_count(&closed_loop());
    same_tree_for_any_thread_count(&k_nearest());
    same_tree_for_any_thread_count(&warm(k_nearest()));
    same_tree_for_any_thread_count(&rolled_out(k_nearest()));
    same_tree_for_any_thread_count(&within_reach(rolled_out(k_nearest()), 0.2));
}

/// The k-nearest form's k is `⌈e (1 + 1/d) log n⌉` (d = 2), and its near nodes grow a tree of
/// their own (which nodes they are is tested in `rrt.rs`).
#[test]
fn the_k_nearest_form_grows_its_own_tree() {
    let radius = {
        let mut p = P::new(&fixture(), CheckKind::Dr, 5, 2).unwrap();
        p.run(150, None, &mut |_| false);
        p.nodes.iter().map(|n| n.parent).collect::<Vec<_>>()
    };
    let mut p = P::new(&k_nearest(), CheckKind::Dr, 5, 2).unwrap();
    p.run(150, None, &mut |_| false);
    let n = p.node_count();
    assert_eq!(
        p.k(),
        (std::f64::consts::E * 1.5 * math::ln(n as f64)).ceil() as usize
    );
    assert!(n > p.k(), "{n} nodes");
    let parents = p.nodes.iter().map(|n| n.parent).collect::<Vec<_>>();
    assert_ne!(parents, radius, "the near nodes must make a difference");
}

fn same_tree_for_any_thread_count(s: &Scenario) {
    let run = |threads| {
        let mut p = P::new(s, CheckKind::Dr, 5, threads).unwrap();
        p.run(150, None, &mut |_| false);
        let tree = p
            .nodes
            .iter()
            .map(|n| {
                (
                    n.parent,
                    n.cost.to_bits(),
                    n.terminal
                        .mean
                        .iter()
                        .map(|v| v.to_bits())
                        .collect::<Vec<_>>(),
                    n.risk.bits(),
                )
            })
            .collect::<Vec<_>>();
        (tree, p.stats, p.rejections.clone())
    };
    let one = run(1);
    assert!(
        one.1.rewires > 0 && one.1.rejected_rewires > 0,
        "{:?}",
        one.1
    );
    for threads in [2, 3, 2, 2] {
        let other = run(threads);
        assert_eq!(one.0, other.0, "tree with {threads} threads");
        assert_eq!(one.1, other.1, "counters with {threads} threads");
        assert_eq!(one.2, other.2, "rejections with {threads} threads");
    }
}

/// Skipping candidates by the edge cost's lower bounds leaves the tree exactly as steering every
/// candidate does (in the calling thread and, once the cutoff is known, in the workers' queued
/// jobs), and does skip some: `iterations` of a planner on `s` with `seed`.
fn pruning_changes_nothing_but_the_work<const NX: usize, const NZ: usize, const NP: usize>(
    s: &Scenario,
    seed: u64,
    iterations: usize,
) {
    let run = |prune| {
        let mut p = Planner::<NX, NZ, NP>::new(s, CheckKind::Dr, seed, 2).unwrap();
        p.prune_by_bound = prune;
        p.run(iterations, None, &mut |_| false);
        let tree: Vec<_> = p
            .nodes
            .iter()
            .map(|n| (n.parent, n.cost.to_bits(), n.step))
            .collect();
        (tree, p.stats)
    };
    let (pruned, with) = run(true);
    let (full, without) = run(false);
    assert_eq!(pruned, full);
    assert_eq!(with.rewires, without.rewires);
    assert!(with.rewires > 0, "the run must exercise rewiring");
    assert!(with.pruned_by_bound > 0 && without.pruned_by_bound == 0);
    assert!(with.steer_calls < without.steer_calls);
}

#[test]
fn pruning_by_the_cost_bound_changes_nothing_but_the_work() {
    pruning_changes_nothing_but_the_work::<3, 5, 5>(&fixture(), 5, 150);
    let mut informed = fixture();
    informed.planner.sampling = nrb_core::scenario::Sampling::Informed;
    pruning_changes_nothing_but_the_work::<3, 5, 5>(&informed, 3, 150);
    pruning_changes_nothing_but_the_work::<3, 5, 5>(&rolled_out(fixture()), 5, 150);
}

/// The bicycle's bound over the speed profile prunes the most.
#[test]
fn the_bicycles_profile_bound_changes_nothing_but_the_work() {
    pruning_changes_nothing_but_the_work::<4, 6, 4>(&scenario("bicycle"), 7, 80);
}

/// Re-steering a rewired subtree in phases (first the paths to the descendants whose
/// re-steering failed before, then, when the best goal node is in the subtree, the nodes that can
/// keep the best goal cost from rising, then the rest) leaves the tree exactly as steering it
/// level by level does, and re-steers fewer: a run of `iterations` with `seed` on `s`, which must
/// undo rewires.
fn phases_change_nothing_but_the_work(s: &Scenario, seed: u64, iterations: usize) {
    let run = |first| {
        let mut p = P::new(s, CheckKind::Dr, seed, 2).unwrap();
        p.resteer_in_phases = first;
        p.run(iterations, None, &mut |_| false);
        let tree: Vec<_> = p
            .nodes
            .iter()
            .map(|n| {
                let m: Vec<u64> = n.terminal.mean.iter().map(|v| v.to_bits()).collect();
                (n.parent, n.cost.to_bits(), n.step, m, n.risk.bits())
            })
            .collect();
        (tree, p.stats, p.rejections.clone())
    };
    let (first, with, rejections) = run(true);
    let (level, without, rejections_level) = run(false);
    assert_eq!(first, level);
    assert_eq!(rejections, rejections_level);
    assert_eq!(
        (with.rewires, with.rejected_rewires),
        (without.rewires, without.rejected_rewires)
    );
    assert!(with.rejected_rewires > 0, "the run must undo rewires");
    assert!(
        with.resteer_calls < without.resteer_calls,
        "{} re-steers against {}",
        with.resteer_calls,
        without.resteer_calls
    );
}

/// Both forms of near nodes; the radius form's run is one where a goal-cost phase that stops
/// too early (at half the best goal cost) changes the tree.
#[test]
fn a_subtree_resteered_in_phases_changes_nothing_but_the_work() {
    let mut s = scenario("unicycle");
    phases_change_nothing_but_the_work(&s, 1, 500);
    s.planner.neighbors = nrb_core::scenario::Neighbors::KNearest;
    phases_change_nothing_but_the_work(&s, 1, 500);
    phases_change_nothing_but_the_work(&warm(s.clone()), 1, 500);
    phases_change_nothing_but_the_work(&rolled_out(s), 1, 500);
}

/// Informed sampling (`planner.sampling = "informed"`) grows the uniform tree until a goal node
/// exists and redraws after: the two trees are the same, bit for bit, through the iteration
/// that found the first path, and differ by the end; the informed tree and its counters are the
/// same for any thread count (a speculated draw is the first draw either way).
#[test]
fn informed_sampling_redraws_only_once_a_path_exists() {
    let tree = |p: &P| {
        p.nodes
            .iter()
            .map(|n| (n.parent, n.cost.to_bits(), n.step))
            .collect::<Vec<_>>()
    };
    let mut s = fixture();
    let mut uniform = P::new(&s, CheckKind::Dr, 3, 2).unwrap();
    s.planner.sampling = nrb_core::scenario::Sampling::Informed;
    let mut informed = P::new(&s, CheckKind::Dr, 3, 2).unwrap();
    let mut found = None;
    for it in 0..150 {
        uniform.iterate();
        informed.iterate();
        if found.is_none() {
            assert_eq!(tree(&uniform), tree(&informed), "iteration {it}");
            assert_eq!(informed.stats.rejected_samples, 0);
            found = informed.best_goal().map(|_| it);
        }
    }
    assert!(found.is_some_and(|it| it < 140), "first path at {found:?}");
    assert!(informed.stats.rejected_samples > 0);
    assert_eq!(uniform.stats.rejected_samples, 0);
    assert_ne!(tree(&uniform), tree(&informed));
    for threads in [1, 3] {
        let mut other = P::new(&s, CheckKind::Dr, 3, threads).unwrap();
        other.run(150, None, &mut |_| false);
        assert_eq!(tree(&other), tree(&informed), "tree with {threads} threads");
        assert_eq!(
            other.stats, informed.stats,
            "counters with {threads} threads"
        );
    }
}

#[test]
fn best_cost_never_increases() {
    let s = fixture();
    let mut p = P::new(&s, CheckKind::Dr, 3, 2).unwrap();
    let mut best = f64::INFINITY;
    let mut found_at = None;
    for it in 0..150 {
        p.iterate();
        if let Some(g) = p.best_goal() {
            let c = p.nodes[g].cost;
            assert!(
                c <= best,
                "iteration {it}: best cost rose from {best} to {c}"
            );
            best = c;
            found_at.get_or_insert(it);
        }
    }
    assert!(found_at.is_some(), "no path in 150 iterations");
}

fn scenario(name: &str) -> Scenario {
    let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap()
}

/// The cost lower bound that lets the planner skip candidates is a lower bound: never above the
/// cost steering actually gives, on random edges of both paper scenarios (the bicycle's half from
/// moving starts to moving targets), and not trivially 0; nor are the dearer bounds
/// (`Steerer::cannot_cost_less`: over the speed profile, and the unicycle's across its heading),
/// often within half of it.
fn bound_below_steered_cost<const NX: usize, const NZ: usize, const NP: usize>(s: &Scenario) {
    let mut steerer = Steerer::<NX, NZ, NP>::new(s).unwrap();
    let mut rng = nrb_core::Rng::seed_from_u64(11);
    let start =
        nrb_perception::Gaussian::<NZ>::from_dynamic(&s.start.mean, &s.start.covariance).unwrap();
    let (mut tested, mut useful, mut tight) = (0, 0, 0);
    for moving in 0..80 {
        let mut from = start;
        let region = s.planner.sample.region;
        from.mean[0] = rng.uniform_in(region.x[0], region.x[1]);
        from.mean[1] = rng.uniform_in(region.y[0], region.y[1]);
        let mut target = nalgebra::SVector::<f64, NX>::from_fn(|i, _| from.mean[i]);
        let reach = s.planner.saturation_m;
        target[0] += rng.uniform_in(-reach, reach);
        target[1] += rng.uniform_in(-reach, reach);
        target[2] = rng.uniform_in(-3.0, 3.0);
        if NX > 3 && moving % 2 == 1 {
            // The bicycle's speed is a state: a moving start and a moving target (a rewired
            // node's terminal), forwards or backwards.
            from.mean[3] = rng.uniform_in(-3.0, 3.0);
            target[3] = rng.uniform_in(-3.0, 3.0);
        }
        let bound = steerer.cost_lower_bound(from.mean.as_slice(), &target);
        let Some(edge) = steerer.steer(&from, None, &target, None) else {
            continue;
        };
        tested += 1;
        useful += usize::from(bound > 0.1 * edge.cost);
        assert!(
            bound <= edge.cost,
            "bound {bound} above the steered cost {} ({:?} -> {target:?})",
            edge.cost,
            &from.mean.as_slice()[..NX]
        );
        // The dearer bound: never that an edge cannot cost what this one did; often that it
        // cannot cost less than half of it.
        assert!(
            !steerer.cannot_cost_less(from.mean.as_slice(), &target, edge.cost),
            "the profile bound exceeds the steered cost {} ({:?} -> {target:?})",
            edge.cost,
            &from.mean.as_slice()[..NX]
        );
        tight +=
            usize::from(steerer.cannot_cost_less(from.mean.as_slice(), &target, 0.5 * edge.cost));
    }
    assert!(tested >= 50, "only {tested} edges steered");
    assert!(
        useful >= tested / 4,
        "the bound is rarely informative: {useful} of {tested}"
    );
    if NX > 3 {
        assert!(
            tight >= tested / 3,
            "the profile bound is rarely within half the cost: {tight} of {tested}"
        );
    } else {
        // The turn bound's share: 38 of 76 with the profile bound alone, 53 with it.
        assert!(
            tight >= 3 * tested / 5,
            "the turn bound is rarely within half the cost: {tight} of {tested}"
        );
    }
}

/// A NaN in a node's state (from upstream) gives no bound and no pruning, not a panic.
#[test]
fn the_cost_bounds_of_a_non_finite_state_are_none() {
    let s = scenario("bicycle");
    let steerer = Steerer::<4, 6, 4>::new(&s).unwrap();
    let target = nalgebra::SVector::<f64, 4>::new(-76.0, -60.0, 4.7, 0.0);
    for bad in 0..4 {
        let mut from = [-77.0, -64.0, 4.6, 1.0];
        from[bad] = f64::NAN;
        assert_eq!(
            steerer.cost_lower_bound(&from, &target),
            0.0,
            "component {bad}"
        );
        assert!(
            !steerer.cannot_cost_less(&from, &target, 1.0),
            "component {bad}"
        );
    }
}

#[test]
fn the_cost_lower_bound_never_exceeds_the_steered_cost() {
    bound_below_steered_cost::<3, 5, 5>(&scenario("unicycle"));
    bound_below_steered_cost::<4, 6, 4>(&scenario("bicycle"));
}

/// No path is longer than a reference message holds: under every allocation, an edge whose last
/// step is past `limits::REFERENCE_STEPS` is refused as the `length` constraint, and one that
/// ends on it is not refused for its length.
#[test]
fn edges_past_the_longest_reference_are_refused_as_too_long() {
    use nrb_core::scenario::limits::REFERENCE_STEPS;
    use nrb_planner::{Constraint, PathRisk, RiskChecker};
    for allocation in [Allocation::Uniform, Allocation::Path, Allocation::Iterative] {
        let s = with_allocation(allocation);
        let checker = RiskChecker::new(&s, CheckKind::Dr);
        let mean = s.start.mean.as_slice();
        let cov = s.start.covariance.as_slice();
        let (means, covs) = (vec![mean; 10], vec![cov; 10]);
        let nz = s.state_dim();
        let too_long = |first: usize| {
            checker
                .check_edge(first, mean, &means, &covs, nz, PathRisk::default())
                .is_err_and(|v| v.constraint() == Constraint::Length)
        };
        assert!(too_long(REFERENCE_STEPS - 8), "{allocation:?}");
        assert!(!too_long(REFERENCE_STEPS - 9), "{allocation:?}");
    }
}

/// A walk (a later rewire candidate's re-steers run ahead by an idle worker) makes exactly the
/// jobs its rewire asks for: with every walk run on the calling thread as it is made, so that
/// its results are there when the candidate is reached, walked results answer re-steers, none
/// was made differently from the job asked for, and the tree is the one without walks.
#[test]
fn walked_resteers_are_the_jobs_their_rewires_ask_for() {
    for s in [k_nearest(), rolled_out(k_nearest()), fixture()] {
        let grow = |on_caller| {
            let mut p = P::new(&s, CheckKind::Dr, 5, 1).unwrap();
            p.walks_on_caller = on_caller;
            p.run(150, None, &mut |_| false);
            let tree: Vec<_> = p
                .nodes
                .iter()
                .map(|n| (n.parent, n.cost.to_bits(), n.risk.bits()))
                .collect();
            (tree, p.stats, p.walked_results())
        };
        let (tree, stats, none) = grow(false);
        assert_eq!(none, WalkedResults::default(), "one thread walks nothing");
        let (walked_tree, walked_stats, walked) = grow(true);
        assert!(walked.reused > 0, "{walked:?} of {stats:?}");
        assert_eq!(walked.mismatched, 0, "{walked:?}");
        assert_eq!(tree, walked_tree);
        assert_eq!(stats, walked_stats);
    }
}
