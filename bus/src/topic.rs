//! The topics: each one typed constant that ties the bus name, the MCAP / zenoh name and the
//! payload type together ([`Topic`]), the table of every recorded topic ([`RECORDED`]), and
//! [`Message`], one message of any recorded topic.

use std::marker::PhantomData;

use serde_json::Value;

use iceoryx2::prelude::ZeroCopySend;

use crate::codes::Role;
use crate::json::{self, FieldError, Wire};
use crate::msg::{
    ControlInput, Heartbeat, Measurement, PlanProgress, PlanRequest, SimEvent, StateEstimate,
    Trajectory, Tree, Truth,
};

/// A topic carrying `T`: its bus service name (under `<run id>/`) and its name in recordings
/// and on zenoh (under `nrb/<run id>`).
#[derive(Debug)]
pub struct Topic<T> {
    pub name: &'static str,
    pub mcap: &'static str,
    _payload: PhantomData<fn() -> T>,
}

impl<T> Clone for Topic<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for Topic<T> {}

impl<T> Topic<T> {
    pub const fn new(name: &'static str, mcap: &'static str) -> Self {
        Self {
            name,
            mcap,
            _payload: PhantomData,
        }
    }
}

pub const TRUTH: Topic<Truth> = Topic::new("sim/truth", "/sim/truth");
pub const MEASUREMENT: Topic<Measurement> = Topic::new("sim/measurement", "/sim/measurement");
pub const EVENT: Topic<SimEvent> = Topic::new("sim/event", "/sim/event");
pub const ESTIMATE: Topic<StateEstimate> =
    Topic::new("perception/estimate", "/perception/estimate");
pub const INPUT: Topic<ControlInput> = Topic::new("controller/input", "/controller/input");
pub const TRAJECTORY: Topic<Trajectory> = Topic::new("planner/trajectory", "/planner/trajectory");
pub const TREE: Topic<Tree> = Topic::new("planner/tree", "/planner/tree");
pub const PROGRESS: Topic<PlanProgress> = Topic::new("planner/progress", "/planner/progress");
pub const REQUEST: Topic<PlanRequest> = Topic::new("planner/request", "/planner/request");
pub const HEARTBEAT: Topic<Heartbeat> = Topic::new("heartbeat", "/heartbeat");
/// The start barrier (not recorded): participants announce themselves on `ready` until the sim
/// says `go`.
pub const READY: Topic<Heartbeat> = Topic::new("ready", "/ready");
pub const GO: Topic<Heartbeat> = Topic::new("go", "/go");

/// The echo peer's topics (`nrb-bus-echo`, for the bus tests and the IPC benchmark): what it
/// receives, and where it sends it back.
pub const ECHO_IN: Topic<StateEstimate> = Topic::new("estimate", "/estimate");
pub const ECHO_OUT: Topic<StateEstimate> = Topic::new("echo", "/echo");

/// A recorded topic without its type: for code that handles every topic alike (the recorder,
/// the bridge, `nrb inspect`).
#[derive(Debug, Clone, Copy)]
pub struct TopicInfo {
    pub name: &'static str,
    pub mcap: &'static str,
    pub schema_name: &'static str,
    /// The JSON Schema of the payload's JSON form.
    pub schema: fn() -> String,
}

const fn info<T: Wire>(t: Topic<T>) -> TopicInfo {
    TopicInfo {
        name: t.name,
        mcap: t.mcap,
        schema_name: T::SCHEMA_NAME,
        schema: json::schema::<T>,
    }
}

/// Every topic of a run that is recorded and bridged, in the loop's causal order; the index is
/// [`Message::index`].
pub const RECORDED: [TopicInfo; 10] = [
    info(TRUTH),
    info(MEASUREMENT),
    info(EVENT),
    info(ESTIMATE),
    info(INPUT),
    info(TRAJECTORY),
    info(TREE),
    info(PROGRESS),
    info(REQUEST),
    info(HEARTBEAT),
];

/// The IPC benchmark's two topics (`nrb-ipc-bench`; its payload type varies by measurement).
pub const BENCH_PING: &str = "ping";
pub const BENCH_PONG: &str = "pong";

/// The topics that are not recorded: the start barrier, the echo peer's and the benchmark's.
pub const UNRECORDED: [&str; 6] = [
    READY.name,
    GO.name,
    ECHO_IN.name,
    ECHO_OUT.name,
    BENCH_PING,
    BENCH_PONG,
];

/// Whether `name` is a topic of this table (the bus opens no other service: what a killed
/// process leaves of a run is found through this list, `sweep_run`).
pub fn is_known(name: &str) -> bool {
    RECORDED.iter().any(|t| t.name == name) || UNRECORDED.contains(&name)
}

/// Every topic's name.
pub fn names() -> impl Iterator<Item = &'static str> {
    RECORDED.iter().map(|t| t.name).chain(UNRECORDED)
}

/// Who publishes a topic of a run and which roles read it: what the zenoh gateway forwards from
/// one host to the other (a topic goes to the host of one of its readers, from the host of its
/// publisher).
#[derive(Debug, Clone, Copy)]
pub struct Route {
    pub name: &'static str,
    /// `None`: every process publishes it.
    pub from: Option<Role>,
    pub to: &'static [Role],
}

const WATCHERS: [Role; 3] = [Role::Recorder, Role::Bridge, Role::Foxglove];

/// Every topic of a run with its publisher and its readers (`nrb run`'s own progress reads
/// truth, estimate, event and progress).
pub const ROUTES: [Route; 12] = [
    Route {
        name: TRUTH.name,
        from: Some(Role::Sim),
        to: &[Role::Launch, Role::Recorder, Role::Bridge, Role::Foxglove],
    },
    Route {
        name: MEASUREMENT.name,
        from: Some(Role::Sim),
        to: &[
            Role::Perception,
            Role::Recorder,
            Role::Bridge,
            Role::Foxglove,
        ],
    },
    Route {
        name: EVENT.name,
        from: Some(Role::Sim),
        to: &[
            Role::Planner,
            Role::Launch,
            Role::Recorder,
            Role::Bridge,
            Role::Foxglove,
        ],
    },
    Route {
        name: ESTIMATE.name,
        from: Some(Role::Perception),
        to: &[
            Role::Controller,
            Role::Launch,
            Role::Recorder,
            Role::Bridge,
            Role::Foxglove,
        ],
    },
    Route {
        name: INPUT.name,
        from: Some(Role::Controller),
        to: &[
            Role::Sim,
            Role::Perception,
            Role::Recorder,
            Role::Bridge,
            Role::Foxglove,
        ],
    },
    Route {
        name: TRAJECTORY.name,
        from: Some(Role::Planner),
        to: &[
            Role::Controller,
            Role::Recorder,
            Role::Bridge,
            Role::Foxglove,
        ],
    },
    Route {
        name: TREE.name,
        from: Some(Role::Planner),
        to: &WATCHERS,
    },
    Route {
        name: PROGRESS.name,
        from: Some(Role::Planner),
        to: &[Role::Launch, Role::Recorder, Role::Bridge, Role::Foxglove],
    },
    Route {
        name: REQUEST.name,
        from: Some(Role::Controller),
        to: &[Role::Planner, Role::Recorder, Role::Bridge, Role::Foxglove],
    },
    Route {
        name: HEARTBEAT.name,
        from: None,
        to: &WATCHERS,
    },
    Route {
        name: READY.name,
        from: None,
        to: &[Role::Sim],
    },
    Route {
        name: GO.name,
        from: Some(Role::Sim),
        to: Role::ALL,
    },
];

/// Code that handles a topic whatever its payload type ([`visit`]).
pub trait Visit {
    type Out;
    fn visit<T: Wire + ZeroCopySend>(self, topic: Topic<T>) -> Self::Out;
}

/// Calls `v` with the typed topic named `name` (a topic of [`ROUTES`]); `None` for any other.
pub fn visit<V: Visit>(name: &str, v: V) -> Option<V::Out> {
    Some(match name {
        n if n == TRUTH.name => v.visit(TRUTH),
        n if n == MEASUREMENT.name => v.visit(MEASUREMENT),
        n if n == EVENT.name => v.visit(EVENT),
        n if n == ESTIMATE.name => v.visit(ESTIMATE),
        n if n == INPUT.name => v.visit(INPUT),
        n if n == TRAJECTORY.name => v.visit(TRAJECTORY),
        n if n == TREE.name => v.visit(TREE),
        n if n == PROGRESS.name => v.visit(PROGRESS),
        n if n == REQUEST.name => v.visit(REQUEST),
        n if n == HEARTBEAT.name => v.visit(HEARTBEAT),
        n if n == READY.name => v.visit(READY),
        n if n == GO.name => v.visit(GO),
        _ => return None,
    })
}

/// One message of any recorded topic.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    Truth(Truth),
    Measurement(Measurement),
    Event(SimEvent),
    Estimate(StateEstimate),
    Input(ControlInput),
    Trajectory(Box<Trajectory>),
    Tree(Box<Tree>),
    Progress(PlanProgress),
    Request(PlanRequest),
    Heartbeat(Heartbeat),
}

impl Message {
    /// The message's entry in [`RECORDED`].
    pub fn index(&self) -> usize {
        match self {
            Message::Truth(_) => 0,
            Message::Measurement(_) => 1,
            Message::Event(_) => 2,
            Message::Estimate(_) => 3,
            Message::Input(_) => 4,
            Message::Trajectory(_) => 5,
            Message::Tree(_) => 6,
            Message::Progress(_) => 7,
            Message::Request(_) => 8,
            Message::Heartbeat(_) => 9,
        }
    }

    pub fn topic(&self) -> &'static TopicInfo {
        &RECORDED[self.index()]
    }

    pub fn json(&self) -> Value {
        match self {
            Message::Truth(m) => json::encode(m),
            Message::Measurement(m) => json::encode(m),
            Message::Event(m) => json::encode(m),
            Message::Estimate(m) => json::encode(m),
            Message::Input(m) => json::encode(m),
            Message::Trajectory(m) => json::encode(&**m),
            Message::Tree(m) => json::encode(&**m),
            Message::Progress(m) => json::encode(m),
            Message::Request(m) => json::encode(m),
            Message::Heartbeat(m) => json::encode(m),
        }
    }

    /// The JSON text of [`Message::json`], written without building the value.
    pub fn json_bytes(&self) -> Vec<u8> {
        match self {
            Message::Truth(m) => json::encode_bytes(m),
            Message::Measurement(m) => json::encode_bytes(m),
            Message::Event(m) => json::encode_bytes(m),
            Message::Estimate(m) => json::encode_bytes(m),
            Message::Input(m) => json::encode_bytes(m),
            Message::Trajectory(m) => json::encode_bytes(&**m),
            Message::Tree(m) => json::encode_bytes(&**m),
            Message::Progress(m) => json::encode_bytes(m),
            Message::Request(m) => json::encode_bytes(m),
            Message::Heartbeat(m) => json::encode_bytes(m),
        }
    }

    /// A message of the recorded topic named `mcap` from its JSON; `None` for a topic that is
    /// not one of [`RECORDED`].
    pub fn decode(mcap: &str, v: &Value) -> Option<Result<Message, FieldError>> {
        let index = RECORDED.iter().position(|t| t.mcap == mcap)?;
        Some(match index {
            0 => json::decode(v).map(|m| Message::Truth(*m)),
            1 => json::decode(v).map(|m| Message::Measurement(*m)),
            2 => json::decode(v).map(|m| Message::Event(*m)),
            3 => json::decode(v).map(|m| Message::Estimate(*m)),
            4 => json::decode(v).map(|m| Message::Input(*m)),
            5 => json::decode(v).map(Message::Trajectory),
            6 => json::decode(v).map(Message::Tree),
            7 => json::decode(v).map(|m| Message::Progress(*m)),
            8 => json::decode(v).map(|m| Message::Request(*m)),
            _ => json::decode(v).map(|m| Message::Heartbeat(*m)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_and_the_enum_agree() {
        let samples = [
            Message::Truth(Truth {
                t: 0,
                len: 0,
                _reserved: 0,
                z: [0.0; crate::msg::MAX_STATE],
            }),
            Message::Trajectory(Trajectory::empty(false, f64::NAN)),
            Message::Tree(Tree::empty(0, 0, false)),
            Message::Heartbeat(Heartbeat {
                process: 3,
                _reserved: 0,
                seq: 9,
            }),
        ];
        for m in samples {
            let t = m.topic();
            let back = Message::decode(t.mcap, &m.json()).unwrap().unwrap();
            assert_eq!(back.index(), m.index(), "{}", t.mcap);
            let schema: Value = serde_json::from_str(&(t.schema)()).unwrap();
            assert_eq!(schema["title"], t.schema_name);
            assert_eq!(schema["type"], "object");
        }
        // Every topic of a run has a route, and `visit` knows it.
        let routed: Vec<&str> = ROUTES.iter().map(|r| r.name).collect();
        for name in RECORDED.iter().map(|t| t.name).chain([READY.name, GO.name]) {
            assert!(routed.contains(&name), "{name} has no route");
            struct Name;
            impl Visit for Name {
                type Out = &'static str;
                fn visit<T: Wire + ZeroCopySend>(self, t: Topic<T>) -> &'static str {
                    t.name
                }
            }
            assert_eq!(visit(name, Name), Some(name));
        }
        assert_eq!(routed.len(), RECORDED.len() + 2);
        let mut names: Vec<&str> = RECORDED.iter().map(|t| t.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), RECORDED.len(), "topic names are unique");
        for t in RECORDED {
            assert_eq!(t.mcap, format!("/{}", t.name));
        }
    }
}
