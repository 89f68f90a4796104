//! The wire types: `#[repr(C)]`, fixed capacity plus a `len`, no pointers, so that they cross
//! processes zero-copy. Each has a pinned `type_name`, which iceoryx2 compares across processes;
//! the layout test below pins sizes and offsets so that a silent change fails.

use iceoryx2::prelude::*;

use crate::codes::{EstimateSource, EventKind, InputStatus, Role};

/// Largest joint state carried (robot 4 + 3 tracked obstacles × 2).
pub const MAX_STATE: usize = 10;
/// Largest measurement carried.
pub const MAX_OUTPUTS: usize = 10;
/// Inputs of both robot models.
pub const INPUTS: usize = 2;

/// `y_t` from the sim.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::Measurement")]
pub struct Measurement {
    pub t: u64,
    pub len: u32,
    pub _reserved: u32,
    pub y: [f64; MAX_OUTPUTS],
}

/// The true joint state `Z_t` (for recording and evaluation only; no controller reads it).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::Truth")]
pub struct Truth {
    pub t: u64,
    pub len: u32,
    pub _reserved: u32,
    pub z: [f64; MAX_STATE],
}

/// The perception's estimate at step `t`: mean and covariance (row-major, `len × len`).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::StateEstimate")]
pub struct StateEstimate {
    pub t: u64,
    pub len: u32,
    /// What produced the mean and covariance: an `EstimateSource` code (the UKF, or the
    /// measurement itself when no filter runs).
    pub status: u32,
    pub mean: [f64; MAX_STATE],
    pub covariance: [f64; MAX_STATE * MAX_STATE],
}

/// The controller's input `u_t`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::ControlInput")]
pub struct ControlInput {
    pub t: u64,
    pub u: [f64; INPUTS],
    /// An `InputStatus` code: how the tracking solve ended, or a safe stop.
    pub status: u32,
    pub iterations: u32,
    pub solve_ns: u64,
}

/// What happened in the sim at step `t`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::SimEvent/2")]
pub struct SimEvent {
    pub t: u64,
    /// An `EventKind` code.
    pub kind: u32,
    /// The obstacle hit, or −1.
    pub obstacle: i32,
    /// Distance from the robot's disc to the nearest obstacle (negative inside), metres.
    pub clearance: f64,
}

/// Longest reference carried (steps).
pub const MAX_REFERENCE: usize = 4096;

/// One step of the planner's reference: the robot state (zero-padded for the unicycle) and the
/// planned input from that step.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::ReferencePoint/2")]
pub struct ReferencePoint {
    pub step: u64,
    pub x: [f64; 4],
    pub u: [f64; INPUTS],
    /// The planned covariance of the position (row-major 2 × 2), for the 2σ ellipses.
    pub p_xy: [f64; 4],
}

/// The planner's reference trajectory: `len` points, each with its absolute step (a reference
/// planned on request starts at the request's step).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::Trajectory/2")]
pub struct Trajectory {
    pub len: u32,
    /// 1 if a path was found.
    pub found: u32,
    pub cost: f64,
    pub points: [ReferencePoint; MAX_REFERENCE],
}

impl Trajectory {
    /// No points yet, with the plan's outcome; boxed, the message being 360 KB.
    pub fn empty(found: bool, cost: f64) -> Box<Self> {
        let zero = ReferencePoint {
            step: 0,
            x: [0.0; 4],
            u: [0.0; INPUTS],
            p_xy: [0.0; 4],
        };
        Box::new(Self {
            len: 0,
            found: u32::from(found),
            cost,
            points: [zero; MAX_REFERENCE],
        })
    }
}

impl Tree {
    /// No nodes yet; boxed, the message being 393 KB.
    pub fn empty(iterations: u32, goal_nodes: u32, truncated: bool) -> Box<Self> {
        Box::new(Self {
            len: 0,
            iterations,
            goal_nodes,
            truncated: u32::from(truncated),
            nodes: [TreeNode {
                parent: -1,
                in_goal: 0,
                cost: 0.0,
                x: [0.0; 4],
            }; MAX_TREE],
        })
    }
}

/// Largest tree carried (nodes).
pub const MAX_TREE: usize = 8192;

/// One node of the planner's tree: its parent (−1 for the root), whether it is in the goal, its
/// cost-to-come, and the mean robot state it holds (zero-padded for the unicycle).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::TreeNode")]
pub struct TreeNode {
    pub parent: i32,
    pub in_goal: u32,
    pub cost: f64,
    pub x: [f64; 4],
}

/// The planner's tree when it published its reference (`len` nodes, node 0 the root).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::Tree")]
pub struct Tree {
    pub len: u32,
    pub iterations: u32,
    pub goal_nodes: u32,
    /// 1 if `len` was capped at `MAX_TREE`.
    pub truncated: u32,
    pub nodes: [TreeNode; MAX_TREE],
}

/// The planner's progress while it plans (about every 100 ms, and once when it is done).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::PlanProgress/2")]
pub struct PlanProgress {
    pub iterations: u32,
    pub nodes: u32,
    pub goal_nodes: u32,
    /// 1 in the last message of a planning round.
    pub done: u32,
    /// Cheapest goal cost so far (NaN while none).
    pub best_cost: f64,
    pub elapsed_ns: u64,
    /// The steps of the plan's reference (0 while planning or when none was found), so that a
    /// launcher can warn when it is longer than the sim runs.
    pub reference_steps: u32,
    pub _reserved: u32,
}

/// The controller asks the planner for a new reference from the estimate at step `t` (and waits
/// for it, so the loop stays deterministic).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::PlanRequest")]
pub struct PlanRequest {
    pub t: u64,
    pub len: u32,
    pub _reserved: u32,
    pub mean: [f64; MAX_STATE],
    pub covariance: [f64; MAX_STATE * MAX_STATE],
}

/// "I am alive", with a sequence number, per process.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("nrb::Heartbeat")]
pub struct Heartbeat {
    /// A `Role` code.
    pub process: u32,
    pub _reserved: u32,
    pub seq: u64,
}

impl SimEvent {
    /// The kind, or `None` for a code outside the table.
    pub fn kind(&self) -> Option<EventKind> {
        EventKind::from_code(self.kind)
    }
}

impl ControlInput {
    /// The status, or `None` for a code outside the table.
    pub fn status(&self) -> Option<InputStatus> {
        InputStatus::from_code(self.status)
    }
}

impl StateEstimate {
    /// The source, or `None` for a code outside the table.
    pub fn source(&self) -> Option<EstimateSource> {
        EstimateSource::from_code(self.status)
    }
}

impl Heartbeat {
    /// The sender's role (`Role::Other` for a code outside the table).
    pub fn role(&self) -> Role {
        Role::from_code(self.process).unwrap_or(Role::Other)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    /// Other programs (replay, recorders of older runs) rely on these layouts: change them only
    /// together with this test and a new type name.
    #[test]
    fn layouts_are_pinned() {
        assert_eq!(
            (size_of::<Measurement>(), align_of::<Measurement>()),
            (96, 8)
        );
        assert_eq!(offset_of!(Measurement, y), 16);
        assert_eq!((size_of::<Truth>(), align_of::<Truth>()), (96, 8));
        assert_eq!(offset_of!(Truth, z), 16);
        assert_eq!(
            (size_of::<StateEstimate>(), align_of::<StateEstimate>()),
            (896, 8)
        );
        assert_eq!(offset_of!(StateEstimate, mean), 16);
        assert_eq!(offset_of!(StateEstimate, covariance), 96);
        assert_eq!(
            (size_of::<ControlInput>(), align_of::<ControlInput>()),
            (40, 8)
        );
        assert_eq!(offset_of!(ControlInput, u), 8);
        assert_eq!(offset_of!(ControlInput, solve_ns), 32);
        assert_eq!((size_of::<SimEvent>(), align_of::<SimEvent>()), (24, 8));
        assert_eq!((size_of::<Heartbeat>(), align_of::<Heartbeat>()), (16, 8));
        assert_eq!(
            (size_of::<ReferencePoint>(), align_of::<ReferencePoint>()),
            (88, 8)
        );
        assert_eq!(offset_of!(ReferencePoint, p_xy), 56);
        assert_eq!(size_of::<Trajectory>(), 16 + 88 * MAX_REFERENCE);
        assert_eq!(offset_of!(Trajectory, points), 16);
        assert_eq!((size_of::<TreeNode>(), align_of::<TreeNode>()), (48, 8));
        assert_eq!(offset_of!(TreeNode, x), 16);
        assert_eq!(size_of::<Tree>(), 16 + 48 * MAX_TREE);
        assert_eq!(offset_of!(Tree, nodes), 16);
        assert_eq!(
            (size_of::<PlanProgress>(), align_of::<PlanProgress>()),
            (40, 8)
        );
        assert_eq!(
            (size_of::<PlanRequest>(), align_of::<PlanRequest>()),
            (896, 8)
        );
        assert_eq!(offset_of!(PlanRequest, mean), 16);
    }
}
