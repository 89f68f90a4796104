//! `nrb-bus`: the wire types of the stack ([`msg`]: `#[repr(C)]`, fixed capacity, pinned layouts)
//! and typed iceoryx2 zero-copy channels ([`Bus`], [`Sender`], [`Receiver`]) with event-driven
//! waits, namespaced per run.
//!
//! This is the only crate that touches iceoryx2, and the only one allowed `unsafe` (the
//! `ZeroCopySend` derive expands to an `unsafe impl`; there is no hand-written unsafe code).

mod channel;
pub mod msg;

pub use channel::{Bus, BusError, Receiver, Sender, Wakeable};
