//! The data of the [`Scene`](crate::Scene) capability, as the loop carries it in telemetry and
//! events: the world's state and its success predicates ([`WorldCheck`]: who holds the
//! needle, where the tip entered and left the tissue, the knot), tip images, and the layout a
//! fresh needle is loaded into ([`SceneLayout`]). Fixed size and `Copy`, so they cross the loop's
//! channels without allocation.

use nalgebra::Isometry3;
use serde::Serialize;
use suture_planner::{Calibration, Plan, Tissue};

use crate::backend::{ARMS, PoseXyzw};

/// Nodes of the thread polyline (node 0 at the needle's tail).
pub const THREAD_POINTS: usize = 24;

/// What the success checks read (fixed size, `Copy`; arms by index, 0 primary, 1 secondary).
/// The default is an empty world: nothing held, nothing in the tissue, no needle loaded.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct WorldCheck {
    /// Which jaws hold the needle.
    pub held_by: [bool; ARMS],
    /// The jaw the needle moves with.
    pub holder: Option<usize>,
    /// Body angle of each holding jaw's grasp point on the wire (rad; 0 tail, pi tip).
    pub grasp_angle_rad: [f64; ARMS],
    /// The tip is inside the tissue.
    pub tip_in_tissue: bool,
    /// Some point of the wire is inside the tissue.
    pub needle_in_tissue: bool,
    /// Where the tip last entered the tissue (world, m).
    pub entry_m: Option<[f64; 3]>,
    /// Where it last left it after that entry (world, m).
    pub exit_m: Option<[f64; 3]>,
    /// Loops of the thread's head about the other jaw since the holder last changed.
    pub thread_loops: f64,
    /// The jaw holding the thread's free end.
    pub thread_end_held_by: Option<usize>,
    /// How far the thread ends moved apart after the free end was grasped (m).
    pub knot_pull_m: f64,
    /// Needles placed on the stand so far (the first one counts).
    pub needles_loaded: u64,
}

/// The world as telemetry carries it (fixed size, `Copy`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldState {
    /// `world_from_needle`.
    pub needle: PoseXyzw,
    /// Needle radius (m).
    pub radius_m: f64,
    /// The needle tip (world, m).
    pub tip_m: [f64; 3],
    /// Holder, tissue and knot state.
    pub check: WorldCheck,
    /// The thread, node 0 at the needle's tail (world, m).
    pub thread: [[f64; 3]; THREAD_POINTS],
    /// The last imaged tip position (world, m), `None` before any image or when not visible.
    pub imaged_tip_m: Option<[f64; 3]>,
    /// Images taken so far.
    pub images: u64,
}

/// One image of the needle tip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TipImage {
    /// The measured tip (world, m); `None` when the tip is inside the tissue.
    pub measured_m: Option<[f64; 3]>,
    /// The true tip (world, m).
    pub true_m: [f64; 3],
}

/// What a world takes from a plan: the needle's stand and radius, the pad (fixed size,
/// `Copy`, so a new plan's scene travels to the control loop without allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneLayout {
    /// `world_from_needle` on the stand.
    pub stand: Isometry3<f64>,
    /// Needle radius (m).
    pub radius_m: f64,
    /// Image <-> world calibration (the surface height is its origin's z).
    pub calibration: Calibration,
    /// The pad.
    pub tissue: Tissue,
}

impl SceneLayout {
    /// The scene of `plan`.
    pub fn of_plan(plan: &Plan) -> Self {
        Self {
            stand: plan.needle.stand.to_isometry(),
            radius_m: plan.needle.radius_m,
            calibration: plan.calibration,
            tissue: plan.tissue,
        }
    }
}
