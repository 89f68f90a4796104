//! `nrb-bus`: the wire types of the stack (`#[repr(C)]`, fixed capacity) and the iceoryx2, MCAP and
//! zenoh adapters. Not implemented yet (issues 6 and 7); the crate exists so that the workspace
//! layout of ARCHITECTURE.md is in place.
