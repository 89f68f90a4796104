//! `foxglove.SceneUpdate` messages (JSON) for the recording: the world, obstacles, goal, tree,
//! path with 2σ ellipses, and the robot (true disc, estimated pose, estimate 2σ ellipse), so that
//! Foxglove's 3D panel draws a run without any plug-in. [`Painter`] turns a run's message
//! stream into these updates, for the recorder and the live Foxglove server alike.

use std::collections::BTreeMap;

use nrb_bus::Message;
use nrb_bus::msg::{StateEstimate, Tree, Truth};
use nrb_core::Scenario;
use serde_json::{Value, json};

pub const TOPIC: &str = "/foxglove/scene";
pub const SCHEMA_NAME: &str = "foxglove.SceneUpdate";

type Rgba = [f64; 4];
const WORLD: Rgba = [0.6, 0.6, 0.6, 1.0];
const OBSTACLE: Rgba = [0.85, 0.2, 0.2, 1.0];
const GOAL: Rgba = [0.1, 0.7, 0.2, 1.0];
const TREE: Rgba = [0.5, 0.6, 0.9, 0.6];
const PATH: Rgba = [0.1, 0.2, 0.9, 1.0];
const ROBOT: Rgba = [0.1, 0.1, 0.1, 1.0];
const ESTIMATE: Rgba = [0.9, 0.5, 0.0, 1.0];

fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn pt(p: [f64; 2]) -> Value {
    json!({"x": p[0], "y": p[1], "z": 0.0})
}

/// A line primitive: kind 0 strip, 1 loop, 2 list.
fn line(kind: u32, points: &[[f64; 2]], thickness: f64, c: Rgba) -> Value {
    json!({
        "type": kind,
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                 "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "thickness": thickness, "scale_invisible": false,
        "points": points.iter().map(|&p| pt(p)).collect::<Vec<_>>(),
        "color": {"r": c[0], "g": c[1], "b": c[2], "a": c[3]},
        "colors": [], "indices": []
    })
}

fn entity(ns: u64, id: &str, lines: Vec<Value>) -> Value {
    json!({
        "timestamp": time(ns), "frame_id": "world", "id": id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": lines,
        "triangles": [], "texts": [], "models": []
    })
}

pub fn update(entities: Vec<Value>) -> Value {
    json!({"deletions": [], "entities": entities})
}

fn rect(r: &nrb_core::Rect) -> Vec<[f64; 2]> {
    vec![
        [r.x[0], r.y[0]],
        [r.x[1], r.y[0]],
        [r.x[1], r.y[1]],
        [r.x[0], r.y[1]],
    ]
}

/// The 2σ ellipse of a 2 × 2 covariance `[xx, xy, yx, yy]` around `c`, as a closed polygon.
pub fn ellipse(c: [f64; 2], p: [f64; 4]) -> Vec<[f64; 2]> {
    let (a, b, d) = (p[0], 0.5 * (p[1] + p[2]), p[3]);
    let mean = 0.5 * (a + d);
    let r = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    let (l1, l2) = ((mean + r).max(0.0), (mean - r).max(0.0));
    let phi = 0.5 * (2.0 * b).atan2(a - d);
    let (s1, s2) = (2.0 * l1.sqrt(), 2.0 * l2.sqrt());
    (0..24)
        .map(|k| {
            let th = k as f64 * std::f64::consts::TAU / 24.0;
            let (ex, ey) = (s1 * th.cos(), s2 * th.sin());
            [
                c[0] + ex * phi.cos() - ey * phi.sin(),
                c[1] + ex * phi.sin() + ey * phi.cos(),
            ]
        })
        .collect()
}

/// World bounds, goal, and the obstacles where they are at step `t` (tracked ones from the
/// true joint state `z`, the others on their constant-velocity path).
pub fn world(s: &Scenario, ns: u64, t: u64, z: Option<&[f64]>) -> Value {
    let mut obstacles = Vec::new();
    for o in &s.obstacles {
        let c = o.polygon.centroid();
        let d = match (o.tracked, z) {
            (Some(k), Some(z)) => {
                let j = s.model.obstacle_index(k);
                [z[j] - c[0], z[j + 1] - c[1]]
            }
            _ => o.predicted_offset(t as f64 * s.model.dt_s),
        };
        let shape = o.polygon.translated(d);
        obstacles.push(line(1, shape.vertices(), 0.04, OBSTACLE));
    }
    update(vec![
        entity(ns, "world", vec![line(1, &rect(&s.world), 0.03, WORLD)]),
        entity(ns, "goal", vec![line(1, &rect(&s.goal), 0.04, GOAL)]),
        entity(ns, "obstacles", obstacles),
    ])
}

/// The tree (parent → child segments), the reference path and its 2σ ellipses.
pub fn plan(
    ns: u64,
    tree: &nrb_bus::msg::Tree,
    reference: Option<&nrb_bus::msg::Trajectory>,
) -> Value {
    let nodes = &tree.nodes[..tree.len as usize];
    let mut segments = Vec::with_capacity(2 * nodes.len());
    for n in nodes {
        if n.parent >= 0
            && let Some(p) = nodes.get(n.parent as usize)
        {
            segments.push([p.x[0], p.x[1]]);
            segments.push([n.x[0], n.x[1]]);
        }
    }
    let mut entities = vec![entity(ns, "tree", vec![line(2, &segments, 0.01, TREE)])];
    if let Some(r) = reference {
        let points = &r.points[..r.len as usize];
        let path: Vec<[f64; 2]> = points.iter().map(|p| [p.x[0], p.x[1]]).collect();
        let mut lines = vec![line(0, &path, 0.03, PATH)];
        let every = (points.len() / 40).max(1);
        for p in points.iter().step_by(every) {
            lines.push(line(1, &ellipse([p.x[0], p.x[1]], p.p_xy), 0.01, PATH));
        }
        entities.push(entity(ns, "path", lines));
    }
    update(entities)
}

/// The robot: its true disc and heading, and the estimated position's 2σ ellipse.
pub fn robot(s: &Scenario, ns: u64, truth: &[f64], estimate: Option<(&[f64], &[f64])>) -> Value {
    let (x, y, th) = (truth[0], truth[1], truth[2]);
    let disc: Vec<[f64; 2]> = (0..24)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 24.0;
            [
                x + s.robot_radius_m * a.cos(),
                y + s.robot_radius_m * a.sin(),
            ]
        })
        .collect();
    let r = s.robot_radius_m.max(0.2);
    let heading = [[x, y], [x + r * th.cos(), y + r * th.sin()]];
    let mut lines = vec![line(1, &disc, 0.03, ROBOT), line(0, &heading, 0.03, ROBOT)];
    if let Some((mean, cov)) = estimate {
        let n = mean.len();
        let p = [cov[0], cov[1], cov[n], cov[n + 1]];
        lines.push(line(1, &ellipse([mean[0], mean[1]], p), 0.02, ESTIMATE));
    }
    update(vec![entity(ns, "robot", lines)])
}

/// Which part of the scene an update redraws: each replaces the previous one of its part (the
/// entities keep their ids), so the latest of each part is the whole scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Part {
    /// World bounds, goal and obstacles.
    World,
    /// Tree, reference path and its ellipses.
    Plan,
    /// The robot's true disc and its estimate.
    Robot,
}

/// The scene of a run, from its messages in the order the bus delivers them.
#[derive(Debug)]
pub struct Painter<'a> {
    s: &'a Scenario,
    /// Obstacles that move are redrawn at every truth.
    moving: bool,
    /// Truths by step, until the estimate of the same step is drawn with them.
    truths: BTreeMap<u64, Truth>,
    /// Estimates whose truth has not come yet.
    waiting: Vec<StateEstimate>,
    last_tree: Option<Box<Tree>>,
}

impl<'a> Painter<'a> {
    pub fn new(s: &'a Scenario) -> Self {
        Self {
            s,
            moving: s
                .obstacles
                .iter()
                .any(|o| o.tracked.is_some() || o.velocity_mps != [0.0, 0.0]),
            truths: BTreeMap::new(),
            waiting: Vec::new(),
            last_tree: None,
        }
    }

    /// The scene before the first message: the world at step 0.
    pub fn start(&self, ns: u64) -> Value {
        world(self.s, ns, 0, None)
    }

    /// The updates that `m` completes, handed to `out` (stamped `ns`). With `live` false the
    /// parts redrawn at every step (the robot, moving obstacles) are not drawn, as nobody
    /// watches them, though the state they are drawn from is kept.
    pub fn feed(
        &mut self,
        m: &Message,
        ns: u64,
        live: bool,
        mut out: impl FnMut(Part, Value) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        match m {
            Message::Truth(m) => {
                if self.moving && live {
                    let z = &m.z[..m.len as usize];
                    out(Part::World, world(self.s, ns, m.t, Some(z)))?;
                }
                self.truths.insert(m.t, *m);
            }
            Message::Estimate(m) if m.t != crate::END => self.waiting.push(*m),
            Message::Tree(m) => self.last_tree = Some(m.clone()),
            Message::Trajectory(m) => {
                if let Some(t) = &self.last_tree {
                    out(Part::Plan, plan(ns, t, Some(m.as_ref())))?;
                }
            }
            _ => {}
        }
        // An estimate is drawn with the truth of its step (which the bus delivers first, though
        // possibly in an earlier pass).
        let mut k = 0;
        while k < self.waiting.len() {
            let m = &self.waiting[k];
            if let Some(tr) = self.truths.get(&m.t) {
                if live {
                    let n = m.len as usize;
                    let est = (&m.mean[..n], &m.covariance[..n * n]);
                    out(
                        Part::Robot,
                        self::robot(self.s, ns, &tr.z[..tr.len as usize], Some(est)),
                    )?;
                }
                self.truths = self.truths.split_off(&m.t);
                self.waiting.remove(k);
            } else {
                k += 1;
            }
        }
        Ok(())
    }
}

/// A JSON schema good enough for tools that validate; Foxglove picks the renderer by the name.
pub fn schema() -> String {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_NAME,
        "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {"type": "array", "items": {"type": "object", "properties": {
                "timestamp": {"type": "object"}, "frame_id": {"type": "string"},
                "id": {"type": "string"}, "lines": {"type": "array"}}}}
        },
        "required": ["deletions", "entities"]
    })
    .to_string()
}
