//! The coded enums of the protocol, each with its one table (code, JSON name): the roles that
//! join a run, the kinds of sim event, the statuses of a control input, and the sources of an
//! estimate. The wire structs keep
//! the raw `u32` (shared memory may hold any bits); these enums are how everything else reads
//! and writes them.

use std::borrow::Cow;

/// Defines a `#[repr(u32)]` enum from one table of `Variant = code, "name"` rows, with the
/// conversions both ways, serde as the name, and a JSON schema listing the names.
macro_rules! code_table {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident = $code:literal, $text:literal;)* }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[repr(u32)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $code,)*
        }

        impl $name {
            /// Every value, in code order.
            pub const ALL: &'static [$name] = &[$($name::$variant),*];

            pub const fn code(self) -> u32 {
                self as u32
            }

            pub const fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $text,)*
                }
            }

            pub fn from_code(code: u32) -> Option<Self> {
                match code {
                    $($code => Some($name::$variant),)*
                    _ => None,
                }
            }

            pub fn from_name(name: &str) -> Option<Self> {
                match name {
                    $($text => Some($name::$variant),)*
                    _ => None,
                }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }

        impl<'de> serde::Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let text = <Cow<'de, str>>::deserialize(d)?;
                $name::from_name(&text).ok_or_else(|| {
                    serde::de::Error::unknown_variant(&text, &[$($text),*])
                })
            }
        }

        impl schemars::JsonSchema for $name {
            fn schema_name() -> Cow<'static, str> {
                stringify!($name).into()
            }

            fn inline_schema() -> bool {
                true
            }

            fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
                schemars::json_schema!({"type": "string", "enum": [$($text),*]})
            }
        }
    };
}

code_table! {
    /// Who joins a run: the code in `Heartbeat::process` and on the start barrier, and the
    /// process's name on the bus (`<run id>/<name>`).
    Role {
        /// A process that is none of the stack's (a test's echo peer, a benchmark).
        Other = 0, "other";
        Sim = 1, "sim";
        Perception = 2, "perception";
        Controller = 3, "controller";
        Planner = 4, "planner";
        /// A test harness that must see every message.
        Observer = 5, "observer";
        Recorder = 6, "recorder";
        Bridge = 7, "bridge";
        Launch = 8, "launch";
        /// A host's zenoh gateway (`nrb run --listen`, `nrb join`), which also stands in for
        /// the roles that run on the other host.
        Gateway = 9, "gateway";
        /// The live Foxglove WebSocket server (`nrb run --foxglove`).
        Foxglove = 10, "foxglove";
    }
}

code_table! {
    /// `SimEvent::kind`: what happened in the sim at a step.
    EventKind {
        Running = 0, "running";
        Collision = 1, "collision";
        LeftWorld = 2, "left_world";
        GoalReached = 3, "goal_reached";
        Timeout = 4, "timeout";
    }
}

code_table! {
    /// `ControlInput::status`: how the tracking solve ended, or that the controller commanded
    /// a safe stop instead.
    InputStatus {
        Converged = 0, "converged";
        MaxIterations = 1, "max_iterations";
        TimeLimit = 2, "time_limit";
        Infeasible = 3, "infeasible";
        Stalled = 4, "stalled";
        NonFinite = 5, "non_finite";
        /// No usable reference, estimate or solution: the controller stopped the robot.
        SafeStop = 100, "safe_stop";
    }
}

code_table! {
    /// `StateEstimate::status`: what produced the estimate.
    EstimateSource {
        /// The UKF over the joint state.
        Ukf = 0, "ukf";
        /// The measurement itself, with the measurement noise as covariance (no filter; the
        /// Monte Carlo's `--estimator none`, full-state sensors only).
        Measurement = 1, "measurement";
    }
}

impl Role {
    /// The processes of the control loop, in start order.
    pub const CORE: [Role; 4] = [Role::Sim, Role::Perception, Role::Controller, Role::Planner];
}

impl EventKind {
    /// Whether the run ends with this event.
    pub fn is_terminal(self) -> bool {
        self != EventKind::Running
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_table_round_trips() {
        for r in Role::ALL {
            assert_eq!(Role::from_code(r.code()), Some(*r));
            assert_eq!(Role::from_name(r.name()), Some(*r));
        }
        for k in EventKind::ALL {
            assert_eq!(EventKind::from_code(k.code()), Some(*k));
            assert_eq!(EventKind::from_name(k.name()), Some(*k));
        }
        for s in InputStatus::ALL {
            assert_eq!(InputStatus::from_code(s.code()), Some(*s));
            assert_eq!(InputStatus::from_name(s.name()), Some(*s));
        }
        assert_eq!(Role::from_code(99), None);
        assert_eq!(EventKind::from_name("exploded"), None);
        let json = serde_json::to_string(&InputStatus::SafeStop).unwrap();
        assert_eq!(json, "\"safe_stop\"");
        let back: InputStatus = serde_json::from_str(&json).unwrap();
        assert_eq!(back, InputStatus::SafeStop);
        assert!(serde_json::from_str::<EventKind>("\"exploded\"").is_err());
    }
}
