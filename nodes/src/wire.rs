//! The JSON form of every bus message, as recorded in MCAP, bridged to zenoh, and read back by
//! replay. Numbers are written with the shortest representation that parses back to the same
//! `f64` (serde_json), so a recording carries the run bit for bit; NaN (not in JSON) is `null`.

use nrb_bus::msg::{
    ControlInput, Heartbeat, Measurement, PlanProgress, PlanRequest, SimEvent, StateEstimate,
    Trajectory, Tree, Truth, role_name,
};
use serde_json::{Value, json};

/// Every topic of a run, as (bus topic, MCAP / zenoh topic, JSON schema).
pub const TOPICS: [(&str, &str); 10] = [
    ("sim/truth", "/sim/truth"),
    ("sim/measurement", "/sim/measurement"),
    ("sim/event", "/sim/event"),
    ("perception/estimate", "/perception/estimate"),
    ("controller/input", "/controller/input"),
    ("planner/trajectory", "/planner/trajectory"),
    ("planner/tree", "/planner/tree"),
    ("planner/progress", "/planner/progress"),
    ("planner/request", "/planner/request"),
    ("heartbeat", "/heartbeat"),
];

fn num(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

fn nums(v: &[f64]) -> Value {
    Value::Array(v.iter().map(|&x| num(x)).collect())
}

fn rows(v: &[f64], n: usize) -> Value {
    Value::Array((0..n).map(|i| nums(&v[i * n..(i + 1) * n])).collect())
}

/// A number back from JSON (`null` is NaN).
pub fn f64_of(v: &Value) -> Option<f64> {
    match v {
        Value::Null => Some(f64::NAN),
        v => v.as_f64(),
    }
}

pub fn event_name(kind: u32) -> &'static str {
    match kind {
        0 => "running",
        1 => "collision",
        2 => "left_world",
        3 => "goal_reached",
        4 => "timeout",
        _ => "unknown",
    }
}

pub fn solve_status_name(code: u32) -> &'static str {
    match code {
        0 => "converged",
        1 => "max_iterations",
        2 => "time_limit",
        3 => "infeasible",
        4 => "stalled",
        5 => "non_finite",
        100 => "safe_stop",
        _ => "unknown",
    }
}

pub fn truth(m: &Truth) -> Value {
    json!({"t": m.t, "z": nums(&m.z[..m.len as usize])})
}

pub fn measurement(m: &Measurement) -> Value {
    json!({"t": m.t, "y": nums(&m.y[..m.len as usize])})
}

pub fn event(m: &SimEvent) -> Value {
    json!({"t": m.t, "kind": event_name(m.kind), "kind_code": m.kind, "obstacle": m.obstacle,
           "clearance": num(m.clearance)})
}

pub fn estimate(m: &StateEstimate) -> Value {
    let n = m.len as usize;
    let trace: f64 = (0..n).map(|i| m.covariance[i * n + i]).sum();
    json!({"t": m.t, "status": m.status, "mean": nums(&m.mean[..n]),
           "covariance": rows(&m.covariance[..n * n], n), "covariance_trace": num(trace)})
}

pub fn input(m: &ControlInput) -> Value {
    json!({"t": m.t, "u": nums(&m.u), "status": solve_status_name(m.status),
           "status_code": m.status, "iterations": m.iterations,
           "solve_seconds": m.solve_ns as f64 * 1e-9})
}

pub fn trajectory(m: &Trajectory) -> Value {
    let points: Vec<Value> = m.points[..m.len as usize]
        .iter()
        .map(|p| json!({"step": p.step, "x": nums(&p.x), "u": nums(&p.u), "p_xy": nums(&p.p_xy)}))
        .collect();
    // The step the reference starts at (none for a plan that found no path).
    let start = m.points.first().filter(|_| m.len > 0).map(|p| p.step);
    json!({"found": m.found == 1, "cost": num(m.cost), "start_step": start, "points": points})
}

pub fn tree(m: &Tree) -> Value {
    let nodes: Vec<Value> = m.nodes[..m.len as usize]
        .iter()
        .map(|n| {
            json!({"parent": n.parent, "in_goal": n.in_goal == 1, "cost": num(n.cost),
                        "x": nums(&n.x)})
        })
        .collect();
    json!({"iterations": m.iterations, "goal_nodes": m.goal_nodes,
           "truncated": m.truncated == 1, "nodes": nodes})
}

pub fn progress(m: &PlanProgress) -> Value {
    json!({"iterations": m.iterations, "nodes": m.nodes, "goal_nodes": m.goal_nodes,
           "done": m.done == 1, "best_cost": num(m.best_cost),
           "elapsed_seconds": m.elapsed_ns as f64 * 1e-9})
}

pub fn request(m: &PlanRequest) -> Value {
    let n = m.len as usize;
    json!({"t": m.t, "mean": nums(&m.mean[..n]), "covariance": rows(&m.covariance[..n * n], n)})
}

pub fn heartbeat(m: &Heartbeat) -> Value {
    json!({"process": role_name(m.process), "seq": m.seq})
}

fn schema(title: &str, properties: Value) -> String {
    let required: Vec<&String> = properties
        .as_object()
        .map_or(vec![], |o| o.keys().collect());
    json!({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
           "type": "object", "properties": properties, "required": required})
    .to_string()
}

/// The JSON schema of an MCAP topic (name, schema text).
pub fn schema_of(topic: &str) -> (String, String) {
    let number = json!({"type": ["number", "null"]});
    let vector = json!({"type": "array", "items": number});
    let matrix = json!({"type": "array", "items": vector});
    let int = json!({"type": "integer"});
    let string = json!({"type": "string"});
    let boolean = json!({"type": "boolean"});
    let (name, props) = match topic {
        "/sim/truth" => ("nrb.Truth", json!({"t": int, "z": vector})),
        "/sim/measurement" => ("nrb.Measurement", json!({"t": int, "y": vector})),
        "/sim/event" => (
            "nrb.SimEvent",
            json!({"t": int, "kind": string, "kind_code": int, "obstacle": int,
                   "clearance": number}),
        ),
        "/perception/estimate" => (
            "nrb.StateEstimate",
            json!({"t": int, "status": int, "mean": vector, "covariance": matrix,
                   "covariance_trace": number}),
        ),
        "/controller/input" => (
            "nrb.ControlInput",
            json!({"t": int, "u": vector, "status": string, "status_code": int,
                   "iterations": int, "solve_seconds": number}),
        ),
        "/planner/trajectory" => (
            "nrb.Trajectory",
            json!({"found": boolean, "cost": number, "start_step": {"type": ["integer", "null"]},
                   "points": {"type": "array", "items": {
                "type": "object", "properties": {"step": int, "x": vector, "u": vector,
                "p_xy": vector}}}}),
        ),
        "/planner/tree" => (
            "nrb.Tree",
            json!({"iterations": int, "goal_nodes": int, "truncated": boolean,
                   "nodes": {"type": "array", "items": {"type": "object", "properties": {
                   "parent": int, "in_goal": boolean, "cost": number, "x": vector}}}}),
        ),
        "/planner/progress" => (
            "nrb.PlanProgress",
            json!({"iterations": int, "nodes": int, "goal_nodes": int, "done": boolean,
                   "best_cost": number, "elapsed_seconds": number}),
        ),
        "/heartbeat" => ("nrb.Heartbeat", json!({"process": string, "seq": int})),
        "/planner/request" => (
            "nrb.PlanRequest",
            json!({"t": int, "mean": vector, "covariance": matrix}),
        ),
        "/scenario" => (
            "nrb.Scenario",
            json!({"scenario": {"type": "object"},
                        "toml": string, "seed": int}),
        ),
        _ => ("nrb.Unknown", json!({})),
    };
    (name.to_string(), schema(name, props))
}
