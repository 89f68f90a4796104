//! `foxglove.SceneUpdate` messages (JSON) for the recording: the world, obstacles, goal, tree,
//! path with 2σ ellipses, and the robot (true disc, estimated pose, estimate 2σ ellipse), so that
//! Foxglove's 3D panel draws a run without any plug-in. [`Painter`] turns a run's message
//! stream into these updates, for the recorder and the live Foxglove server alike.

use nrb_core::math;
use std::collections::BTreeMap;

use nrb_bus::Message;
use nrb_bus::msg::{StateEstimate, Tree, Truth};
use nrb_core::Scenario;
use schemars::JsonSchema;
use serde::Serialize;

pub const TOPIC: &str = "/foxglove/scene";
pub const SCHEMA_NAME: &str = "foxglove.SceneUpdate";

// The part of Foxglove's SceneUpdate schema that the scene uses, as types: written straight to
// JSON (building `serde_json::Value` maps for every point cost the recorder and the live server
// most of their time), and the channel's JSON schema generated from them.

/// An update of the 3D panel's scene (Foxglove's `foxglove.SceneUpdate`).
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct SceneUpdate {
    /// Always empty: each update replaces entities by id.
    pub deletions: Vec<SceneEntityDeletion>,
    pub entities: Vec<SceneEntity>,
}

#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct SceneEntityDeletion {
    pub timestamp: Time,
    /// 0: the entity `id`; 1: all entities.
    #[serde(rename = "type")]
    pub kind: u32,
    pub id: String,
}

/// A time or duration in Foxglove's form.
#[derive(Debug, Clone, Copy, Serialize, JsonSchema)]
pub struct Time {
    pub sec: u64,
    pub nsec: u64,
}

impl Time {
    fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: ns % 1_000_000_000,
        }
    }
}

/// One drawn object; the scene draws everything with lines.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct SceneEntity {
    pub timestamp: Time,
    pub frame_id: &'static str,
    pub id: &'static str,
    /// Zero: until replaced.
    pub lifetime: Time,
    pub frame_locked: bool,
    pub metadata: Unused,
    pub arrows: Unused,
    pub cubes: Unused,
    pub spheres: Unused,
    pub cylinders: Unused,
    pub lines: Vec<LinePrimitive>,
    pub triangles: Unused,
    pub texts: Unused,
    pub models: Unused,
}

/// A primitive list the scene never fills, written as `[]` (Foxglove expects every list).
#[derive(Debug, Clone, Copy)]
pub struct Unused;

impl Serialize for Unused {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeSeq;
        s.serialize_seq(Some(0))?.end()
    }
}

impl JsonSchema for Unused {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Unused".into()
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({"type": "array", "maxItems": 0})
    }
}

#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct LinePrimitive {
    /// 0: strip, 1: loop, 2: list of segments.
    #[serde(rename = "type")]
    pub kind: u32,
    pub pose: Pose,
    pub thickness: f64,
    pub scale_invisible: bool,
    pub points: Vec<Point3>,
    pub color: Color,
    /// Per-point colours: none, `color` for all.
    pub colors: Vec<Color>,
    /// Indices into `points`: none, all in order.
    pub indices: Vec<u32>,
}

#[derive(Debug, Clone, Copy, Serialize, JsonSchema)]
pub struct Pose {
    pub position: Point3,
    pub orientation: Quaternion,
}

#[derive(Debug, Clone, Copy, Serialize, JsonSchema)]
pub struct Point3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, Serialize, JsonSchema)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

#[derive(Debug, Clone, Copy, Serialize, JsonSchema)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}
const WORLD: Color = rgba(0.6, 0.6, 0.6, 1.0);
const OBSTACLE: Color = rgba(0.85, 0.2, 0.2, 1.0);
const GOAL: Color = rgba(0.1, 0.7, 0.2, 1.0);
const TREE: Color = rgba(0.5, 0.6, 0.9, 0.6);
const PATH: Color = rgba(0.1, 0.2, 0.9, 1.0);
const ROBOT: Color = rgba(0.1, 0.1, 0.1, 1.0);
const ESTIMATE: Color = rgba(0.9, 0.5, 0.0, 1.0);

/// A line primitive: kind 0 strip, 1 loop, 2 list.
fn line(kind: u32, points: &[[f64; 2]], thickness: f64, color: Color) -> LinePrimitive {
    LinePrimitive {
        kind,
        pose: Pose {
            position: Point3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            },
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            },
        },
        thickness,
        scale_invisible: false,
        points: points
            .iter()
            .map(|p| Point3 {
                x: p[0],
                y: p[1],
                z: 0.0,
            })
            .collect(),
        color,
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

fn entity(ns: u64, id: &'static str, lines: Vec<LinePrimitive>) -> SceneEntity {
    SceneEntity {
        timestamp: Time::from_ns(ns),
        frame_id: "world",
        id,
        lifetime: Time { sec: 0, nsec: 0 },
        frame_locked: false,
        metadata: Unused,
        arrows: Unused,
        cubes: Unused,
        spheres: Unused,
        cylinders: Unused,
        lines,
        triangles: Unused,
        texts: Unused,
        models: Unused,
    }
}

pub fn update(entities: Vec<SceneEntity>) -> SceneUpdate {
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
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
    let phi = 0.5 * math::atan2(2.0 * b, a - d);
    let (s1, s2) = (2.0 * l1.sqrt(), 2.0 * l2.sqrt());
    (0..24)
        .map(|k| {
            let th = k as f64 * std::f64::consts::TAU / 24.0;
            let (ex, ey) = (s1 * math::cos(th), s2 * math::sin(th));
            [
                c[0] + ex * math::cos(phi) - ey * math::sin(phi),
                c[1] + ex * math::sin(phi) + ey * math::cos(phi),
            ]
        })
        .collect()
}

/// World bounds, goal, and the obstacles where they are at step `t` (tracked ones from the
/// true joint state `z`, the others on their constant-velocity path).
pub fn world(s: &Scenario, ns: u64, t: u64, z: Option<&[f64]>) -> SceneUpdate {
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
) -> SceneUpdate {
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
pub fn robot(
    s: &Scenario,
    ns: u64,
    truth: &[f64],
    estimate: Option<(&[f64], &[f64])>,
) -> SceneUpdate {
    let (x, y, th) = (truth[0], truth[1], truth[2]);
    let disc: Vec<[f64; 2]> = (0..24)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 24.0;
            [
                x + s.robot_radius_m * math::cos(a),
                y + s.robot_radius_m * math::sin(a),
            ]
        })
        .collect();
    let r = s.robot_radius_m.max(0.2);
    let heading = [[x, y], [x + r * math::cos(th), y + r * math::sin(th)]];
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
    pub fn start(&self, ns: u64) -> SceneUpdate {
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
        mut out: impl FnMut(Part, SceneUpdate) -> anyhow::Result<()>,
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
                let drawn = m.t;
                self.truths = self.truths.split_off(&drawn);
                // This one, and any older one whose truth never came (a live server's full
                // queue drops messages) and now never will.
                self.waiting.retain(|w| w.t > drawn);
                k = 0;
            } else {
                k += 1;
            }
        }
        Ok(())
    }
}

/// The channel's JSON schema, generated from [`SceneUpdate`] and titled with the schema name
/// by which Foxglove picks its renderer.
pub fn schema() -> String {
    let mut s = schemars::schema_for!(SceneUpdate);
    s.insert("title".into(), serde_json::Value::from(SCHEMA_NAME));
    serde_json::to_string(&s).unwrap_or_default()
}
