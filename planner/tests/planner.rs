//! NRB-RRT* properties on a small world: the tree invariant (every node is exactly what steering
//! from its parent's terminal distribution to its target gives, and DR-feasible), the same tree
//! for any thread count, and a best cost that never increases.

use nrb_core::{CheckKind, Scenario};
use nrb_planner::{Planner, Steerer};

fn fixture() -> Scenario {
    let path = format!(
        "{}/../tests/fixtures/plan_small.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap()
}

type P = Planner<3, 5, 5>;

fn checked_edge(p: &P, id: usize) -> bool {
    let node = &p.nodes[id];
    p.feasible(node.parent.unwrap(), node.edge.as_ref().unwrap())
}

#[test]
fn every_node_is_what_steering_from_its_parent_gives_and_is_feasible() {
    let s = fixture();
    let mut p = P::new(&s, CheckKind::Dr, 3, 2).unwrap();
    p.run(120, None, &mut |_| false);
    assert!(p.stats.rewires > 0, "the run must exercise rewiring");
    let mut fresh = Steerer::<3, 5, 5>::new(&s).unwrap();
    for id in 1..p.nodes.len() {
        let node = &p.nodes[id];
        let parent = &p.nodes[node.parent.unwrap()];
        let edge = node.edge.as_ref().unwrap();
        let again = fresh
            .steer(&parent.terminal, &edge.target)
            .expect("steerable");
        assert_eq!(
            &again, edge,
            "node {id}: stored edge differs from re-steering"
        );
        assert_eq!(node.terminal, *edge.terminal());
        assert_eq!(node.step, parent.step + edge.distributions.len());
        assert!((node.cost - (parent.cost + edge.cost)).abs() <= 1e-9 * node.cost.max(1.0));
        assert!(checked_edge(&p, id), "node {id} is not DR-feasible");
        assert!(parent.children.contains(&id));
    }
}

#[test]
fn same_tree_for_any_thread_count() {
    let s = fixture();
    let run = |threads| {
        let mut p = P::new(&s, CheckKind::Dr, 5, threads).unwrap();
        p.run(80, None, &mut |_| false);
        p.nodes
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
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(run(1), run(2));
    assert_eq!(run(2), run(3));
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
