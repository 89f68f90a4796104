//! `nrb-bus`: the protocol of the stack and its transport. The wire types ([`msg`]:
//! `#[repr(C)]`, fixed capacity, pinned layouts), the coded enums with one table each
//! ([`codes`]), the topics as typed constants ([`topic`]), the JSON form of every message with
//! its generated JSON Schema ([`json`]), and typed iceoryx2 zero-copy channels ([`Bus`],
//! [`Sender`], [`Receiver`]) with event-driven waits, namespaced per run.
//!
//! This is the only crate that touches iceoryx2, and the only one allowed `unsafe` (the
//! `ZeroCopySend` derive expands to an `unsafe impl`; there is no hand-written unsafe code).

mod channel;
pub mod codes;
pub mod json;
pub mod msg;
pub mod topic;

pub use channel::{Bus, BusError, Receiver, Sender, Wakeable, role_names, sweep_run};
pub use codes::{EstimateSource, EventKind, InputStatus, Role};
/// The bound of every payload type (for code generic over topics, `topic::Visit`).
pub use iceoryx2::prelude::ZeroCopySend;
pub use topic::{Message, Topic};
