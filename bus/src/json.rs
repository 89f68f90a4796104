//! The JSON form of every wire type: one serde type per message ([`Wire::Json`]), from which the
//! recording's and the bridge's JSON is written, recordings are read back, and each channel's
//! JSON Schema is generated. Numbers are written with the shortest representation that parses
//! back to the same `f64`, so a recording carries the run bit for bit; NaN and ±∞ (not in JSON)
//! are `null` ([`Num`]). Matrices are arrays of rows. A record that does not fit its type (a
//! missing, mistyped or oversized field) is a [`FieldError`] naming the field, never a panic.

use std::borrow::Cow;

use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::codes::{EventKind, InputStatus, Role};
use crate::msg::{
    ControlInput, Heartbeat, MAX_OUTPUTS, MAX_REFERENCE, MAX_STATE, MAX_TREE, Measurement,
    PlanProgress, PlanRequest, ReferencePoint, SimEvent, StateEstimate, Trajectory, Tree, TreeNode,
    Truth,
};

/// A number that is `null` in JSON when it is not finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Num(pub f64);

impl Serialize for Num {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if self.0.is_finite() {
            s.serialize_f64(self.0)
        } else {
            s.serialize_none()
        }
    }
}

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Num(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN)))
    }
}

impl JsonSchema for Num {
    fn schema_name() -> Cow<'static, str> {
        "Num".into()
    }

    fn inline_schema() -> bool {
        true
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({"type": ["number", "null"]})
    }
}

fn nums(v: &[f64]) -> Vec<Num> {
    v.iter().map(|&x| Num(x)).collect()
}

fn rows(v: &[f64], n: usize) -> Vec<Vec<Num>> {
    (0..n).map(|i| nums(&v[i * n..(i + 1) * n])).collect()
}

/// `len` as a count of at most `cap` entries: a message from shared memory may hold any bits,
/// and writing it out must not index past its arrays.
fn count(len: u32, cap: usize) -> usize {
    (len as usize).min(cap)
}

fn values<const N: usize>(v: &[Num; N]) -> [f64; N] {
    v.map(|x| x.0)
}

/// A record that does not fit its message type.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `{field}`: {message}")]
pub struct FieldError {
    /// Where in the record, e.g. `points[3].x` (`.` for the record itself).
    pub field: String,
    pub message: String,
}

impl FieldError {
    fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// At most `max` values in `field`, copied into the front of `out`.
fn fill(out: &mut [f64], v: &[Num], field: &str) -> Result<u32, FieldError> {
    if v.len() > out.len() {
        return Err(FieldError::new(
            field,
            format!("{} values, at most {} fit", v.len(), out.len()),
        ));
    }
    for (o, x) in out.iter_mut().zip(v) {
        *o = x.0;
    }
    Ok(v.len() as u32)
}

/// An `n × n` matrix of rows into the front of `out` (row-major).
fn fill_rows(out: &mut [f64], m: &[Vec<Num>], n: usize, field: &str) -> Result<(), FieldError> {
    if m.len() != n {
        return Err(FieldError::new(
            field,
            format!("{} rows for a {n}-state mean", m.len()),
        ));
    }
    for (i, row) in m.iter().enumerate() {
        if row.len() != n {
            return Err(FieldError::new(
                format!("{field}[{i}]"),
                format!("{} values in a row of a {n} × {n} matrix", row.len()),
            ));
        }
        for (j, x) in row.iter().enumerate() {
            out[i * n + j] = x.0;
        }
    }
    Ok(())
}

/// A wire type and its JSON form.
pub trait Wire: Copy + std::fmt::Debug + 'static {
    /// The serde type of the JSON form; its JSON Schema is the channel's.
    type Json: Serialize + DeserializeOwned + JsonSchema;
    /// The schema's name in recordings (`nrb.<Type>`).
    const SCHEMA_NAME: &'static str;
    fn to_json(&self) -> Self::Json;
    /// Boxed: the trajectory and the tree are hundreds of kilobytes.
    fn from_json(j: Self::Json) -> Result<Box<Self>, FieldError>;
}

/// The JSON value of a message.
pub fn encode<T: Wire>(m: &T) -> Value {
    serde_json::to_value(m.to_json()).unwrap_or(Value::Null)
}

/// A message's JSON text, written straight from its JSON form (no `Value` in between).
pub fn encode_bytes<T: Wire>(m: &T) -> Vec<u8> {
    serde_json::to_vec(&m.to_json()).unwrap_or_default()
}

/// A message from its JSON value; the error names the field.
pub fn decode<T: Wire>(v: &Value) -> Result<Box<T>, FieldError> {
    let j: T::Json = serde_path_to_error::deserialize(v).map_err(|e| {
        let path = e.path().to_string();
        FieldError::new(path, e.into_inner().to_string())
    })?;
    T::from_json(j)
}

/// A message from its JSON text, read straight into its JSON form; the error names the field, or
/// says where the text stops being JSON. Only a record that fails is read a second time, with the
/// path tracked: tracking it on every record would cost as much again.
pub fn decode_bytes<T: Wire>(bytes: &[u8]) -> Result<Box<T>, FieldError> {
    match serde_json::from_slice::<T::Json>(bytes) {
        Ok(j) => T::from_json(j),
        Err(_) => {
            let mut de = serde_json::Deserializer::from_slice(bytes);
            let j: T::Json = serde_path_to_error::deserialize(&mut de).map_err(|e| {
                let path = e.path().to_string();
                FieldError::new(path, e.into_inner().to_string())
            })?;
            de.end()
                .map_err(|e| FieldError::new(".", format!("after the record: {e}")))?;
            // Not reached: what fails once fails again.
            T::from_json(j)
        }
    }
}

/// The JSON Schema (draft 2020-12) of a message's JSON form, titled with its schema name.
pub fn schema<T: Wire>() -> String {
    let mut s = schemars::schema_for!(T::Json);
    s.insert("title".into(), Value::from(T::SCHEMA_NAME));
    serde_json::to_string(&s).unwrap_or_default()
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct TruthJson {
    pub t: u64,
    pub z: Vec<Num>,
}

impl Wire for Truth {
    type Json = TruthJson;
    const SCHEMA_NAME: &'static str = "nrb.Truth";
    fn to_json(&self) -> TruthJson {
        TruthJson {
            t: self.t,
            z: nums(&self.z[..count(self.len, MAX_STATE)]),
        }
    }
    fn from_json(j: TruthJson) -> Result<Box<Self>, FieldError> {
        let mut m = Truth {
            t: j.t,
            len: 0,
            _reserved: 0,
            z: [0.0; MAX_STATE],
        };
        m.len = fill(&mut m.z, &j.z, "z")?;
        Ok(Box::new(m))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct MeasurementJson {
    pub t: u64,
    pub y: Vec<Num>,
}

impl Wire for Measurement {
    type Json = MeasurementJson;
    const SCHEMA_NAME: &'static str = "nrb.Measurement";
    fn to_json(&self) -> MeasurementJson {
        MeasurementJson {
            t: self.t,
            y: nums(&self.y[..count(self.len, MAX_OUTPUTS)]),
        }
    }
    fn from_json(j: MeasurementJson) -> Result<Box<Self>, FieldError> {
        let mut m = Measurement {
            t: j.t,
            len: 0,
            _reserved: 0,
            y: [0.0; MAX_OUTPUTS],
        };
        m.len = fill(&mut m.y, &j.y, "y")?;
        Ok(Box::new(m))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct SimEventJson {
    pub t: u64,
    /// `null` only for a code outside the table.
    pub kind: Option<EventKind>,
    pub kind_code: u32,
    /// The obstacle hit, or −1.
    pub obstacle: i32,
    /// Distance from the robot's disc to the nearest obstacle (negative inside), metres.
    pub clearance: Num,
}

impl Wire for SimEvent {
    type Json = SimEventJson;
    const SCHEMA_NAME: &'static str = "nrb.SimEvent";
    fn to_json(&self) -> SimEventJson {
        SimEventJson {
            t: self.t,
            kind: EventKind::from_code(self.kind),
            kind_code: self.kind,
            obstacle: self.obstacle,
            clearance: Num(self.clearance),
        }
    }
    fn from_json(j: SimEventJson) -> Result<Box<Self>, FieldError> {
        match j.kind {
            Some(k) if k.code() == j.kind_code => Ok(Box::new(SimEvent {
                t: j.t,
                kind: j.kind_code,
                obstacle: j.obstacle,
                clearance: j.clearance.0,
            })),
            _ => Err(FieldError::new(
                "kind",
                format!("{:?} does not name kind_code {}", j.kind, j.kind_code),
            )),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct StateEstimateJson {
    pub t: u64,
    pub status: u32,
    pub mean: Vec<Num>,
    pub covariance: Vec<Vec<Num>>,
    pub covariance_trace: Num,
}

impl Wire for StateEstimate {
    type Json = StateEstimateJson;
    const SCHEMA_NAME: &'static str = "nrb.StateEstimate";
    fn to_json(&self) -> StateEstimateJson {
        let n = count(self.len, MAX_STATE);
        StateEstimateJson {
            t: self.t,
            status: self.status,
            mean: nums(&self.mean[..n]),
            covariance: rows(&self.covariance[..n * n], n),
            covariance_trace: Num((0..n).map(|i| self.covariance[i * n + i]).sum()),
        }
    }
    fn from_json(j: StateEstimateJson) -> Result<Box<Self>, FieldError> {
        let mut m = StateEstimate {
            t: j.t,
            len: 0,
            status: j.status,
            mean: [0.0; MAX_STATE],
            covariance: [0.0; MAX_STATE * MAX_STATE],
        };
        m.len = fill(&mut m.mean, &j.mean, "mean")?;
        fill_rows(
            &mut m.covariance,
            &j.covariance,
            m.len as usize,
            "covariance",
        )?;
        Ok(Box::new(m))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct ControlInputJson {
    pub t: u64,
    pub u: [Num; 2],
    /// `null` only for a code outside the table.
    pub status: Option<InputStatus>,
    pub status_code: u32,
    /// SQP iterations of the solve.
    pub iterations: u32,
    pub solve_seconds: f64,
}

impl Wire for ControlInput {
    type Json = ControlInputJson;
    const SCHEMA_NAME: &'static str = "nrb.ControlInput";
    fn to_json(&self) -> ControlInputJson {
        ControlInputJson {
            t: self.t,
            u: self.u.map(Num),
            status: InputStatus::from_code(self.status),
            status_code: self.status,
            iterations: self.iterations,
            solve_seconds: self.solve_ns as f64 * 1e-9,
        }
    }
    fn from_json(j: ControlInputJson) -> Result<Box<Self>, FieldError> {
        match j.status {
            Some(s) if s.code() == j.status_code => Ok(Box::new(ControlInput {
                t: j.t,
                u: values(&j.u),
                status: j.status_code,
                iterations: j.iterations,
                solve_ns: (j.solve_seconds * 1e9).round() as u64,
            })),
            _ => Err(FieldError::new(
                "status",
                format!("{:?} does not name status_code {}", j.status, j.status_code),
            )),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct ReferencePointJson {
    /// The absolute step of this point.
    pub step: u64,
    /// The robot state (zero-padded for the unicycle).
    pub x: [Num; 4],
    /// The planned input from this step.
    pub u: [Num; 2],
    /// The planned position covariance, row-major 2 × 2.
    pub p_xy: [Num; 4],
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct TrajectoryJson {
    pub found: bool,
    pub cost: Num,
    /// The step the reference starts at (none for a plan that found no path).
    pub start_step: Option<u64>,
    pub points: Vec<ReferencePointJson>,
}

impl Wire for Trajectory {
    type Json = TrajectoryJson;
    const SCHEMA_NAME: &'static str = "nrb.Trajectory";
    fn to_json(&self) -> TrajectoryJson {
        let points = &self.points[..count(self.len, MAX_REFERENCE)];
        TrajectoryJson {
            found: self.found == 1,
            cost: Num(self.cost),
            start_step: points.first().map(|p| p.step),
            points: points
                .iter()
                .map(|p| ReferencePointJson {
                    step: p.step,
                    x: p.x.map(Num),
                    u: p.u.map(Num),
                    p_xy: p.p_xy.map(Num),
                })
                .collect(),
        }
    }
    fn from_json(j: TrajectoryJson) -> Result<Box<Self>, FieldError> {
        if j.points.len() > MAX_REFERENCE {
            return Err(FieldError::new(
                "points",
                format!("{} points, at most {MAX_REFERENCE} fit", j.points.len()),
            ));
        }
        if j.start_step != j.points.first().map(|p| p.step) {
            return Err(FieldError::new(
                "start_step",
                format!("{:?} is not the first point's step", j.start_step),
            ));
        }
        let mut m = Trajectory::empty(j.found, j.cost.0);
        for (k, p) in j.points.iter().enumerate() {
            m.points[k] = ReferencePoint {
                step: p.step,
                x: values(&p.x),
                u: values(&p.u),
                p_xy: values(&p.p_xy),
            };
        }
        m.len = j.points.len() as u32;
        Ok(m)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct TreeNodeJson {
    /// The parent's index, or −1 for the root.
    pub parent: i32,
    pub in_goal: bool,
    pub cost: Num,
    /// The mean robot state (zero-padded for the unicycle).
    pub x: [Num; 4],
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct TreeJson {
    pub iterations: u32,
    pub goal_nodes: u32,
    pub truncated: bool,
    pub nodes: Vec<TreeNodeJson>,
}

impl Wire for Tree {
    type Json = TreeJson;
    const SCHEMA_NAME: &'static str = "nrb.Tree";
    fn to_json(&self) -> TreeJson {
        TreeJson {
            iterations: self.iterations,
            goal_nodes: self.goal_nodes,
            truncated: self.truncated == 1,
            nodes: self.nodes[..count(self.len, MAX_TREE)]
                .iter()
                .map(|n| TreeNodeJson {
                    parent: n.parent,
                    in_goal: n.in_goal == 1,
                    cost: Num(n.cost),
                    x: n.x.map(Num),
                })
                .collect(),
        }
    }
    fn from_json(j: TreeJson) -> Result<Box<Self>, FieldError> {
        if j.nodes.len() > MAX_TREE {
            return Err(FieldError::new(
                "nodes",
                format!("{} nodes, at most {MAX_TREE} fit", j.nodes.len()),
            ));
        }
        let mut m = Tree::empty(j.iterations, j.goal_nodes, j.truncated);
        let len = j.nodes.len() as i64;
        for (k, n) in j.nodes.iter().enumerate() {
            // A rewire may give a node a parent added after it: any other node of the tree.
            let p = i64::from(n.parent);
            if p < -1 || p >= len || p == k as i64 {
                return Err(FieldError::new(
                    format!("nodes[{k}].parent"),
                    format!("{} is not another node of the tree (nor −1)", n.parent),
                ));
            }
            m.nodes[k] = TreeNode {
                parent: n.parent,
                in_goal: u32::from(n.in_goal),
                cost: n.cost.0,
                x: values(&n.x),
            };
        }
        m.len = j.nodes.len() as u32;
        Ok(m)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct PlanProgressJson {
    pub iterations: u32,
    pub nodes: u32,
    pub goal_nodes: u32,
    pub done: bool,
    /// Cheapest goal cost so far (`null` while none).
    pub best_cost: Num,
    pub elapsed_seconds: f64,
    /// The steps of the plan's reference (0 while planning or when none was found; absent in
    /// recordings made before it existed).
    #[serde(default)]
    pub reference_steps: u32,
}

impl Wire for PlanProgress {
    type Json = PlanProgressJson;
    const SCHEMA_NAME: &'static str = "nrb.PlanProgress";
    fn to_json(&self) -> PlanProgressJson {
        PlanProgressJson {
            iterations: self.iterations,
            nodes: self.nodes,
            goal_nodes: self.goal_nodes,
            done: self.done == 1,
            best_cost: Num(self.best_cost),
            elapsed_seconds: self.elapsed_ns as f64 * 1e-9,
            reference_steps: self.reference_steps,
        }
    }
    fn from_json(j: PlanProgressJson) -> Result<Box<Self>, FieldError> {
        Ok(Box::new(PlanProgress {
            iterations: j.iterations,
            nodes: j.nodes,
            goal_nodes: j.goal_nodes,
            done: u32::from(j.done),
            best_cost: j.best_cost.0,
            elapsed_ns: (j.elapsed_seconds * 1e9).round() as u64,
            reference_steps: j.reference_steps,
            _reserved: 0,
        }))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct PlanRequestJson {
    pub t: u64,
    pub mean: Vec<Num>,
    pub covariance: Vec<Vec<Num>>,
}

impl Wire for PlanRequest {
    type Json = PlanRequestJson;
    const SCHEMA_NAME: &'static str = "nrb.PlanRequest";
    fn to_json(&self) -> PlanRequestJson {
        let n = count(self.len, MAX_STATE);
        PlanRequestJson {
            t: self.t,
            mean: nums(&self.mean[..n]),
            covariance: rows(&self.covariance[..n * n], n),
        }
    }
    fn from_json(j: PlanRequestJson) -> Result<Box<Self>, FieldError> {
        let mut m = PlanRequest {
            t: j.t,
            len: 0,
            _reserved: 0,
            mean: [0.0; MAX_STATE],
            covariance: [0.0; MAX_STATE * MAX_STATE],
        };
        m.len = fill(&mut m.mean, &j.mean, "mean")?;
        fill_rows(
            &mut m.covariance,
            &j.covariance,
            m.len as usize,
            "covariance",
        )?;
        Ok(Box::new(m))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct HeartbeatJson {
    pub process: Role,
    pub seq: u64,
}

impl Wire for Heartbeat {
    type Json = HeartbeatJson;
    const SCHEMA_NAME: &'static str = "nrb.Heartbeat";
    fn to_json(&self) -> HeartbeatJson {
        HeartbeatJson {
            process: Role::from_code(self.process).unwrap_or(Role::Other),
            seq: self.seq,
        }
    }
    fn from_json(j: HeartbeatJson) -> Result<Box<Self>, FieldError> {
        Ok(Box::new(Heartbeat {
            process: j.process.code(),
            _reserved: 0,
            seq: j.seq,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_message_round_trips_bit_for_bit_through_json() {
        let mut e = StateEstimate {
            t: 7,
            len: 3,
            status: 0,
            mean: [0.0; MAX_STATE],
            covariance: [0.0; MAX_STATE * MAX_STATE],
        };
        e.mean[..3].copy_from_slice(&[0.1, -2.5e-300, f64::NAN]);
        for (k, c) in e.covariance[..9].iter_mut().enumerate() {
            *c = 1.0 / (k as f64 + 3.0);
        }
        let text = serde_json::to_string(&encode(&e)).unwrap();
        let back = decode::<StateEstimate>(&serde_json::from_str(&text).unwrap()).unwrap();
        assert_eq!(back.mean[0].to_bits(), e.mean[0].to_bits());
        assert_eq!(back.mean[1].to_bits(), e.mean[1].to_bits());
        assert!(back.mean[2].is_nan());
        assert_eq!(back.covariance, e.covariance);

        let u = ControlInput {
            t: 3,
            u: [0.25, -1.0 / 3.0],
            status: InputStatus::SafeStop.code(),
            iterations: 4,
            solve_ns: 12_345,
        };
        assert_eq!(*decode::<ControlInput>(&encode(&u)).unwrap(), u);
        let mut t = Trajectory::empty(true, 4.5);
        t.points[0].step = 10;
        t.points[1].step = 11;
        t.points[1].x = [1.0, 2.0, 0.5, 0.0];
        t.len = 2;
        assert_eq!(*decode::<Trajectory>(&encode(&*t)).unwrap(), *t);
        assert_eq!(*decode_bytes::<Trajectory>(&encode_bytes(&*t)).unwrap(), *t);
        let back = decode_bytes::<StateEstimate>(text.as_bytes()).unwrap();
        assert_eq!(back.mean[1].to_bits(), e.mean[1].to_bits());
        assert!(back.mean[2].is_nan());
    }

    #[test]
    fn text_that_is_not_one_record_is_refused_with_where() {
        let e = decode_bytes::<Measurement>(br#"{"t": 1, "y": [0.5]"#).unwrap_err();
        assert!(e.message.contains("EOF"), "{e}");
        let e = decode_bytes::<Measurement>(br#"{"t": 1, "y": [0.5]} {}"#).unwrap_err();
        assert_eq!(e.field, ".", "{e}");
        assert!(e.message.starts_with("after the record"), "{e}");
        let e = decode_bytes::<Measurement>(br#"{"t": 1, "y": [0.5, "x"]}"#).unwrap_err();
        assert_eq!(e.field, "y[1]", "{e}");
    }

    #[test]
    fn a_message_with_an_impossible_len_is_written_without_reading_past_its_arrays() {
        let m = Truth {
            t: 1,
            len: u32::MAX,
            _reserved: 0,
            z: [0.5; MAX_STATE],
        };
        assert_eq!(m.to_json().z.len(), MAX_STATE);
        let mut t = Trajectory::empty(true, 1.0);
        t.len = u32::MAX;
        assert_eq!(t.to_json().points.len(), MAX_REFERENCE);
    }

    #[test]
    fn a_short_or_mistyped_record_names_its_field() {
        let v = serde_json::json!({"found": true, "cost": 1.0, "start_step": 0,
            "points": [{"step": 0, "x": [1.0, 2.0], "u": [0.0, 0.0], "p_xy": [0, 0, 0, 0]}]});
        let e = decode::<Trajectory>(&v).unwrap_err();
        assert_eq!(e.field, "points[0].x", "{e}");
        let v = serde_json::json!({"t": "seven", "y": []});
        assert_eq!(decode::<Measurement>(&v).unwrap_err().field, "t");
        let v = serde_json::json!({"t": 1, "y": vec![0.0; 11]});
        assert_eq!(decode::<Measurement>(&v).unwrap_err().field, "y");
        let v = serde_json::json!({"t": 1, "status": 0, "mean": [1.0, 2.0],
            "covariance": [[1.0, 0.0], [0.0]], "covariance_trace": 1.0});
        assert_eq!(
            decode::<StateEstimate>(&v).unwrap_err().field,
            "covariance[1]"
        );
        let v = serde_json::json!({"t": 1, "u": [0.0, 0.0], "status": "converged",
            "status_code": 100, "iterations": 1, "solve_seconds": 0.0});
        assert_eq!(decode::<ControlInput>(&v).unwrap_err().field, "status");
        assert_eq!(
            decode::<Truth>(&Value::Null).unwrap_err().field,
            ".",
            "a record that is not an object"
        );
    }
}
