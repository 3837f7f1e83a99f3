//! The suture plan: cell layout, tissue, calibration, incision, needle and stitches (serde, v1).
//!
//! Frames. The *world* (cell) frame has z up; the tissue is a flat pad whose surface lies at the
//! height of [`Calibration::origin_m`]. The *image* frame is the tissue image in centimetres:
//! x right, y down, origin at the image's top-left corner, which is also the tissue's top-left
//! corner (the image shows exactly the `width_cm x height_cm` pad). A point `(x, y)` cm maps to
//! `world = origin + Rz(yaw) * (x / 100, -y / 100, 0)` (y flips because the image looks down on
//! the pad). Each arm's base pose is `world_from_base`.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The plan format version this build reads and writes.
pub const PLAN_VERSION: u32 = 1;

/// One of the two arms of the dual-arm cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[cfg_attr(feature = "openapi", schema(as = ArmName))]
#[serde(rename_all = "snake_case")]
pub enum Arm {
    /// Grasps and drives the needle, ties the knot.
    Primary,
    /// Pulls the needle out and hands it back.
    Secondary,
}

impl Arm {
    /// Both arms, primary first.
    pub const ALL: [Arm; 2] = [Arm::Primary, Arm::Secondary];

    /// `"primary"` or `"secondary"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Arm::Primary => "primary",
            Arm::Secondary => "secondary",
        }
    }

    /// The arm's index in the cell and in every per-arm array (0 primary, 1 secondary: the
    /// position in [`Arm::ALL`]).
    pub fn index(self) -> usize {
        match self {
            Arm::Primary => 0,
            Arm::Secondary => 1,
        }
    }
}

impl std::fmt::Display for Arm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Which point of a stitch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PointKind {
    /// Where the needle tip enters the tissue.
    Insertion,
    /// Where the needle tip leaves the tissue.
    Exit,
}

impl std::fmt::Display for PointKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PointKind::Insertion => "insertion",
            PointKind::Exit => "exit",
        })
    }
}

/// A rigid pose `world_from_frame`: position in metres and roll-pitch-yaw in radians
/// (`R = Rz(yaw) * Ry(pitch) * Rx(roll)`; Euler angles appear only here, at the file edge).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Pose {
    /// Position (m).
    #[cfg_attr(feature = "openapi", schema(min_items = 3, max_items = 3))]
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw (rad).
    #[cfg_attr(feature = "openapi", schema(min_items = 3, max_items = 3))]
    pub rpy_rad: [f64; 3],
}

impl Pose {
    /// The pose as an isometry.
    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.position_m;
        let [r, p, yaw] = self.rpy_rad;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, yaw),
        )
    }

    /// The pose of an isometry (roll-pitch-yaw from its rotation).
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let (r, p, y) = iso.rotation.euler_angles();
        let t = iso.translation.vector;
        Self {
            position_m: [t.x, t.y, t.z],
            rpy_rad: [r, p, y],
        }
    }

    fn numbers(&self) -> impl Iterator<Item = f64> + '_ {
        self.position_m.iter().chain(self.rpy_rad.iter()).copied()
    }
}

/// The dual-arm cell: which robot model each arm is, and where its base stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Cell {
    /// Built-in robot model name of both arms (`suture_kinematics::Robot::builtin`).
    pub robot: String,
    /// `world_from_base` of the primary arm.
    pub primary_base: Pose,
    /// `world_from_base` of the secondary arm.
    pub secondary_base: Pose,
}

impl Cell {
    /// `world_from_base` of an arm.
    pub fn base(&self, arm: Arm) -> &Pose {
        match arm {
            Arm::Primary => &self.primary_base,
            Arm::Secondary => &self.secondary_base,
        }
    }
}

/// The tissue pad: a flat rectangle, shown whole by the tissue image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Tissue {
    /// Width along image x (cm).
    pub width_cm: f64,
    /// Height along image y (cm).
    pub height_cm: f64,
    /// Pad thickness below the surface (mm); the needle must not bite deeper.
    pub thickness_mm: f64,
}

/// Image pixels <-> image centimetres <-> world metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Calibration {
    /// World position of the image's top-left corner on the tissue surface (m); its z is the
    /// fixed height of the flat tissue surface.
    #[cfg_attr(feature = "openapi", schema(min_items = 3, max_items = 3))]
    pub origin_m: [f64; 3],
    /// Angle from world x to image x about world z (rad).
    pub yaw_rad: f64,
    /// Image scale (pixels per centimetre).
    pub px_per_cm: f64,
}

impl Calibration {
    /// Image centimetres -> world point on the tissue surface (m).
    pub fn image_to_world(&self, p_cm: [f64; 2]) -> Point3<f64> {
        let (s, c) = self.yaw_rad.sin_cos();
        let (x, y) = (p_cm[0] / 100.0, -p_cm[1] / 100.0);
        let [ox, oy, oz] = self.origin_m;
        Point3::new(ox + c * x - s * y, oy + s * x + c * y, oz)
    }

    /// World point -> image centimetres (the point's height is ignored: projected on the pad).
    pub fn world_to_image(&self, p: &Point3<f64>) -> [f64; 2] {
        let (s, c) = self.yaw_rad.sin_cos();
        let (dx, dy) = (p.x - self.origin_m[0], p.y - self.origin_m[1]);
        let (x, y) = (c * dx + s * dy, -s * dx + c * dy);
        [x * 100.0, -y * 100.0]
    }

    /// A direction in the image (cm, y down) -> unit-free world direction on the pad.
    pub fn image_dir_to_world(&self, d_cm: [f64; 2]) -> Vector3<f64> {
        let (s, c) = self.yaw_rad.sin_cos();
        let (x, y) = (d_cm[0] / 100.0, -d_cm[1] / 100.0);
        Vector3::new(c * x - s * y, s * x + c * y, 0.0)
    }

    /// Image pixels -> image centimetres.
    pub fn px_to_cm(&self, p_px: [f64; 2]) -> [f64; 2] {
        [p_px[0] / self.px_per_cm, p_px[1] / self.px_per_cm]
    }

    /// Image centimetres -> image pixels.
    pub fn cm_to_px(&self, p_cm: [f64; 2]) -> [f64; 2] {
        [p_cm[0] * self.px_per_cm, p_cm[1] * self.px_per_cm]
    }

    /// The height of the tissue surface in the world frame (m).
    pub fn surface_z_m(&self) -> f64 {
        self.origin_m[2]
    }
}

/// The incision line, in image centimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Incision {
    /// Start point `[x, y]` (cm).
    #[cfg_attr(feature = "openapi", schema(min_items = 2, max_items = 2))]
    pub start_cm: [f64; 2],
    /// End point `[x, y]` (cm).
    #[cfg_attr(feature = "openapi", schema(min_items = 2, max_items = 2))]
    pub end_cm: [f64; 2],
}

impl Incision {
    /// Length (cm).
    pub fn length_cm(&self) -> f64 {
        (v2(self.end_cm) - v2(self.start_cm)).norm()
    }

    /// The point at fraction `t` from start (0) to end (1).
    pub fn point_at(&self, t: f64) -> [f64; 2] {
        let p = v2(self.start_cm) + (v2(self.end_cm) - v2(self.start_cm)) * t;
        [p.x, p.y]
    }

    /// Unit direction start -> end, or `None` for a zero-length incision.
    pub fn direction(&self) -> Option<Vector2<f64>> {
        (v2(self.end_cm) - v2(self.start_cm)).try_normalize(1e-12)
    }

    /// Signed side of a point: positive to the left of start -> end as drawn in the image
    /// (cross product in image axes), negative to the right, zero on the line.
    pub fn side(&self, p_cm: [f64; 2]) -> f64 {
        let d = v2(self.end_cm) - v2(self.start_cm);
        let r = v2(p_cm) - v2(self.start_cm);
        d.x * r.y - d.y * r.x
    }

    /// Fraction along the incision of a point's projection (0 at start, 1 at end).
    pub fn project(&self, p_cm: [f64; 2]) -> f64 {
        let d = v2(self.end_cm) - v2(self.start_cm);
        let l2 = d.norm_squared();
        if l2 == 0.0 {
            return 0.0;
        }
        (v2(p_cm) - v2(self.start_cm)).dot(&d) / l2
    }
}

/// How an arm's jaw holds the needle wire at one point of the needle.
///
/// The grasp frame sits on the wire at body angle `angle_rad` (see [`Needle`]); its y axis is
/// the wire tangent (the wire lies across the jaws), and its z axis (the jaw direction) is
/// `cos(tilt) * (-radial) + sin(tilt) * needle_z`: tilt 0 grips the wire from outside the circle,
/// pointing at the needle centre.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Grasp {
    /// Body angle of the grasped point (rad), 0 at the tail, pi at the tip.
    pub angle_rad: f64,
    /// Tilt of the jaw direction towards the needle axis (rad).
    pub tilt_rad: f64,
}

/// The semicircular needle.
///
/// Needle frame: origin at the circle's centre, z the axis about which the needle is driven
/// (tip leading for positive rotation); the wire is `radius * (cos phi, sin phi, 0)` for body
/// angles `phi` in `[0, pi]`, the tail at 0 and the tip at pi.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Needle {
    /// Radius of the semicircle (m).
    pub radius_m: f64,
    /// `world_from_needle` on its stand, where the primary picks it up.
    pub stand: Pose,
    /// Where the primary holds the needle.
    pub primary_grasp: Grasp,
    /// Where the secondary takes the tip when pulling out.
    pub secondary_grasp: Grasp,
    /// How far past the exit point the tip is driven before the secondary takes it (rad).
    pub overshoot_rad: f64,
}

/// Which arm does which job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Assignment {
    /// Grasps and drives the needle (insert), receives it back (handover), ties the knot.
    pub driver: Arm,
    /// Pulls the needle out and hands it over.
    pub receiver: Arm,
}

/// One stitch: where the needle enters and leaves, in image centimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Stitch {
    /// Insertion point `[x, y]` (cm, image frame).
    #[cfg_attr(feature = "openapi", schema(min_items = 2, max_items = 2))]
    pub insertion_cm: [f64; 2],
    /// Exit point `[x, y]` (cm, image frame).
    #[cfg_attr(feature = "openapi", schema(min_items = 2, max_items = 2))]
    pub exit_cm: [f64; 2],
}

impl Stitch {
    /// The midpoint of insertion and exit (cm).
    pub fn centre_cm(&self) -> [f64; 2] {
        let c = (v2(self.insertion_cm) + v2(self.exit_cm)) * 0.5;
        [c.x, c.y]
    }

    /// Insertion-to-exit distance (cm).
    pub fn bite_cm(&self) -> f64 {
        (v2(self.exit_cm) - v2(self.insertion_cm)).norm()
    }

    /// A point of the stitch.
    pub fn point(&self, kind: PointKind) -> [f64; 2] {
        match kind {
            PointKind::Insertion => self.insertion_cm,
            PointKind::Exit => self.exit_cm,
        }
    }
}

/// A whole suture plan (the file format; `version` must be [`PLAN_VERSION`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Plan {
    /// Format version, 1.
    pub version: u32,
    /// The dual-arm cell layout.
    pub cell: Cell,
    /// The tissue pad.
    pub tissue: Tissue,
    /// Image <-> world calibration.
    pub calibration: Calibration,
    /// The incision line.
    pub incision: Incision,
    /// The needle.
    pub needle: Needle,
    /// Arm roles.
    pub assignment: Assignment,
    /// Grid pitch shown on the image and used by [`Plan::snap_to_grid`] (cm).
    pub grid_cm: f64,
    /// Default distance of insertion and exit from the incision, each side (cm).
    pub bite_cm: f64,
    /// Which side of the incision insertions go: `true` for the left of start -> end as drawn
    /// (see [`Incision::side`]).
    pub insert_on_left: bool,
    /// The stitches, in execution order.
    pub stitches: Vec<Stitch>,
}

/// Default number of stitches.
pub const DEFAULT_STITCHES: usize = 10;

/// Height of the default tissue surface above the arm bases (m).
pub const DEFAULT_SURFACE_Z_M: f64 = 0.12;

impl Default for Plan {
    fn default() -> Self {
        Plan::default_plan()
    }
}

impl Plan {
    /// The default plan: a 12 x 8 cm pad centred between two panda-wrist arms 0.6 m apart on
    /// the world y axis (primary at y = -0.3 facing +y, secondary at y = +0.3 facing -y), a
    /// 10 cm incision along image x at mid-height, 10 equidistant stitches 1 cm apart with
    /// 5 mm bites each side (insertions on the primary's side), all on the 0.5 cm grid.
    pub fn default_plan() -> Self {
        let half_pi = std::f64::consts::FRAC_PI_2;
        let tissue = Tissue {
            width_cm: 12.0,
            height_cm: 8.0,
            thickness_mm: 10.0,
        };
        // Image centre at the world origin; image x = world x, image y (down) = world -y.
        let calibration = Calibration {
            origin_m: [-0.06, 0.04, DEFAULT_SURFACE_Z_M],
            yaw_rad: 0.0,
            px_per_cm: 50.0,
        };
        let needle_radius_m = 0.0085;
        let primary_grasp = Grasp {
            angle_rad: 30f64.to_radians(),
            tilt_rad: 0.0,
        };
        // The needle waits on a stand beside the pad on the primary's side, in the pose it
        // has when its tip touches an insertion point of the default plan (plane vertical,
        // driven about world +x), 3 cm above the tissue surface.
        let alpha = insertion_start_angle(needle_radius_m, 0.01);
        let world_from_plane =
            Rotation3::from_basis_unchecked(&[Vector3::y(), Vector3::z(), Vector3::x()]);
        let world_from_needle =
            world_from_plane * Rotation3::from_axis_angle(&Vector3::z_axis(), alpha);
        let stand = Pose::from_isometry(&Isometry3::from_parts(
            Translation3::new(0.08, -0.06, DEFAULT_SURFACE_Z_M + 0.03),
            UnitQuaternion::from_rotation_matrix(&world_from_needle),
        ));
        let mut plan = Plan {
            version: PLAN_VERSION,
            cell: Cell {
                robot: "panda-wrist".to_owned(),
                primary_base: Pose {
                    position_m: [0.0, -0.3, 0.0],
                    rpy_rad: [0.0, 0.0, half_pi],
                },
                secondary_base: Pose {
                    position_m: [0.0, 0.3, 0.0],
                    rpy_rad: [0.0, 0.0, -half_pi],
                },
            },
            tissue,
            calibration,
            incision: Incision {
                start_cm: [1.0, 4.0],
                end_cm: [11.0, 4.0],
            },
            needle: Needle {
                radius_m: needle_radius_m,
                stand,
                primary_grasp,
                secondary_grasp: Grasp {
                    angle_rad: 160f64.to_radians(),
                    tilt_rad: 0.0,
                },
                overshoot_rad: 30f64.to_radians(),
            },
            assignment: Assignment {
                driver: Arm::Primary,
                receiver: Arm::Secondary,
            },
            grid_cm: 0.5,
            bite_cm: 0.5,
            // Start (1, 4) -> end (11, 4): left of it in image axes (cross > 0) is y > 4, i.e.
            // world y < 0, the primary's side.
            insert_on_left: true,
            stitches: Vec::new(),
        };
        // Cannot fail: the default incision has length 10 cm.
        let _ = plan.set_count(DEFAULT_STITCHES);
        plan
    }

    /// The default plan for a cell of `robot` (a built-in name): [`Plan::default_plan`]'s pad,
    /// incision and stitches; for `dvrk-psm` the cell and needle of [`Plan::psm_cell`], for
    /// any other name the default cell with that robot (which may not validate:
    /// `ur3-wrist` does not reach every default stitch).
    pub fn default_plan_for(robot: &str) -> Self {
        let mut plan = Self::default_plan();
        if robot == "dvrk-psm" {
            let (cell, needle) = Self::psm_cell();
            plan.cell = cell;
            plan.needle = needle;
        } else {
            plan.cell.robot = robot.to_owned();
        }
        plan
    }

    /// The cell and needle of two dVRK PSMs (`dvrk-psm`) over the default pad.
    ///
    /// A PSM's base is its remote centre of motion (the port its instrument pivots in), and its
    /// 6 joints leave no redundancy, so the layout decides what the arms can do. This one was
    /// found by a search (a (1+48) evolution strategy over both RCM poses, the stand's pose and
    /// the two grasps, scored by `validate` of the default plan's stitches 0, 5 and 9 and by
    /// both arms' home tips 3 cm or more above the pad), then rounded to millimetres and
    /// hundredths of a radian:
    /// - the primary's RCM 18 cm above the pad on its side (y < 0), its instrument tilted
    ///   towards the needle stand; the secondary's 10 cm above it beyond the pad's far corner,
    ///   tilted in;
    /// - the needle stand beside the pad's corner on the primary's side, 2.3 cm above the pad;
    /// - the primary holds the needle near its tail (0.25 rad) with its jaw close to the
    ///   needle's plane; the receiver holds it near the tip (2.64 rad) with its jaw tilted 78
    ///   degrees towards the needle's axis, from above, where a PSM's wrist can point (a jaw in
    ///   the needle's plane there would point up).
    ///
    /// The layout suits incisions along the pad's long side, as the default plan's: a PSM
    /// turns the needle about its own shaft, so an incision turned far from that direction is
    /// out of its reach (`suture plan random --robot dvrk-psm` shows how many validate).
    pub fn psm_cell() -> (Cell, Needle) {
        let cell = Cell {
            robot: "dvrk-psm".to_owned(),
            primary_base: Pose {
                position_m: [0.011, -0.094, 0.304],
                rpy_rad: [-0.14, -0.5, 1.19],
            },
            secondary_base: Pose {
                position_m: [0.124, 0.074, 0.216],
                rpy_rad: [-1.07, -0.07, 0.43],
            },
        };
        let needle = Needle {
            radius_m: 0.0085,
            stand: Pose {
                position_m: [0.104, -0.042, 0.143],
                rpy_rad: [2.28, -1.61, 1.53],
            },
            primary_grasp: Grasp {
                angle_rad: 0.25,
                tilt_rad: -0.16,
            },
            secondary_grasp: Grasp {
                angle_rad: 2.64,
                tilt_rad: -1.37,
            },
            overshoot_rad: 30f64.to_radians(),
        };
        (cell, needle)
    }

    /// Parses a plan from JSON and checks its version.
    ///
    /// # Errors
    /// [`Error::NotAPlan`] for bad JSON or a wrong shape, [`Error::UnsupportedVersion`].
    pub fn from_json(text: &str) -> Result<Self> {
        let plan: Plan = serde_json::from_str(text)?;
        if plan.version != PLAN_VERSION {
            return Err(Error::UnsupportedVersion {
                found: plan.version,
                supported: PLAN_VERSION,
            });
        }
        Ok(plan)
    }

    /// The plan as pretty-printed JSON.
    ///
    /// # Errors
    /// [`Error::NotAPlan`] if serialisation fails (it does not for finite numbers; serde_json
    /// writes non-finite numbers as `null`, which then fails to read back).
    pub fn to_json_pretty(&self) -> Result<String> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// Image cm -> world point on the tissue surface.
    pub fn to_world(&self, p_cm: [f64; 2]) -> Point3<f64> {
        self.calibration.image_to_world(p_cm)
    }

    /// The two points of a stitch laid out along the incision at fraction `t`, `bite_cm` each
    /// side, perpendicular to the incision.
    fn stitch_at(&self, t: f64, dir: Vector2<f64>) -> Stitch {
        let c = v2(self.incision.point_at(t));
        // Left normal in image axes: side() > 0 for c + n.
        let n = Vector2::new(-dir.y, dir.x);
        let sign = if self.insert_on_left { 1.0 } else { -1.0 };
        let ins = c + n * (sign * self.bite_cm);
        let exit = c - n * (sign * self.bite_cm);
        Stitch {
            insertion_cm: [ins.x, ins.y],
            exit_cm: [exit.x, exit.y],
        }
    }

    /// Edit: `count` stitches equidistant along the incision (at fractions `(i + 0.5) / count`),
    /// each perpendicular to it with [`Plan::bite_cm`] on both sides. Replaces all stitches.
    ///
    /// # Errors
    /// [`Error::DegenerateIncision`] when the incision has zero length.
    pub fn set_count(&mut self, count: usize) -> Result<()> {
        let dir = self.incision.direction().ok_or(Error::DegenerateIncision)?;
        self.stitches = (0..count)
            .map(|i| self.stitch_at((i as f64 + 0.5) / count as f64, dir))
            .collect();
        Ok(())
    }

    /// Edit: as many stitches as fit along the incision `spacing_cm` apart (at least one),
    /// centred on it. Replaces all stitches.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for a spacing that is not finite and positive,
    /// [`Error::DegenerateIncision`].
    pub fn set_spacing(&mut self, spacing_cm: f64) -> Result<()> {
        if !(spacing_cm.is_finite() && spacing_cm > 0.0) {
            return Err(Error::InvalidArgument {
                what: "spacing_cm",
                value: spacing_cm,
            });
        }
        let dir = self.incision.direction().ok_or(Error::DegenerateIncision)?;
        let len = self.incision.length_cm();
        let count = ((len / spacing_cm) + 1e-9).floor().max(1.0) as usize;
        let dt = spacing_cm / len;
        let first = 0.5 - dt * (count as f64 - 1.0) / 2.0;
        self.stitches = (0..count)
            .map(|i| self.stitch_at(first + dt * i as f64, dir))
            .collect();
        Ok(())
    }

    /// Edit: move one point of one stitch to `to_cm` (image cm).
    ///
    /// # Errors
    /// [`Error::NoSuchStitch`], [`Error::InvalidArgument`] for non-finite coordinates,
    /// [`Error::OffTissue`] for a point outside the pad.
    pub fn move_point(&mut self, stitch: usize, kind: PointKind, to_cm: [f64; 2]) -> Result<()> {
        self.check_point(kind, to_cm)?;
        let count = self.stitches.len();
        let s = self.stitches.get_mut(stitch).ok_or(Error::NoSuchStitch {
            index: stitch,
            count,
        })?;
        match kind {
            PointKind::Insertion => s.insertion_cm = to_cm,
            PointKind::Exit => s.exit_cm = to_cm,
        }
        Ok(())
    }

    /// Edit: add a stitch, kept in order along the incision; returns its index.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for non-finite coordinates, [`Error::OffTissue`].
    pub fn add_stitch(&mut self, stitch: Stitch) -> Result<usize> {
        self.check_point(PointKind::Insertion, stitch.insertion_cm)?;
        self.check_point(PointKind::Exit, stitch.exit_cm)?;
        let t = self.incision.project(stitch.centre_cm());
        let at = self
            .stitches
            .iter()
            .position(|s| self.incision.project(s.centre_cm()) > t)
            .unwrap_or(self.stitches.len());
        self.stitches.insert(at, stitch);
        Ok(at)
    }

    /// Edit: add a stitch perpendicular to the incision at fraction `t` along it; returns its
    /// index.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for `t` outside `[0, 1]`, [`Error::DegenerateIncision`],
    /// [`Error::OffTissue`].
    pub fn add_stitch_along(&mut self, t: f64) -> Result<usize> {
        if !(0.0..=1.0).contains(&t) {
            return Err(Error::InvalidArgument {
                what: "t",
                value: t,
            });
        }
        let dir = self.incision.direction().ok_or(Error::DegenerateIncision)?;
        let s = self.stitch_at(t, dir);
        self.add_stitch(s)
    }

    /// Edit: remove a stitch and return it.
    ///
    /// # Errors
    /// [`Error::NoSuchStitch`].
    pub fn remove_stitch(&mut self, stitch: usize) -> Result<Stitch> {
        if stitch >= self.stitches.len() {
            return Err(Error::NoSuchStitch {
                index: stitch,
                count: self.stitches.len(),
            });
        }
        Ok(self.stitches.remove(stitch))
    }

    /// Edit: round every stitch point to the nearest grid node.
    pub fn snap_to_grid(&mut self) {
        let g = self.grid_cm;
        if !(g.is_finite() && g > 0.0) {
            return;
        }
        let snap = |p: [f64; 2]| [(p[0] / g).round() * g, (p[1] / g).round() * g];
        for s in &mut self.stitches {
            s.insertion_cm = snap(s.insertion_cm);
            s.exit_cm = snap(s.exit_cm);
        }
    }

    fn check_point(&self, kind: PointKind, p: [f64; 2]) -> Result<()> {
        for v in p {
            if !v.is_finite() {
                return Err(Error::InvalidArgument {
                    what: "point_cm",
                    value: v,
                });
            }
        }
        if !self.on_tissue(p) {
            return Err(Error::OffTissue {
                kind,
                x_cm: p[0],
                y_cm: p[1],
            });
        }
        Ok(())
    }

    /// Whether an image point lies on the pad (edges included).
    pub fn on_tissue(&self, p: [f64; 2]) -> bool {
        (0.0..=self.tissue.width_cm).contains(&p[0])
            && (0.0..=self.tissue.height_cm).contains(&p[1])
    }

    /// Every number of the plan outside the stitches, named by its JSON path.
    pub(crate) fn scalar_fields(&self) -> Vec<(String, f64)> {
        let mut out = Vec::new();
        let mut push = |name: &str, vals: &mut dyn Iterator<Item = f64>| {
            for (i, v) in vals.enumerate() {
                out.push((format!("{name}[{i}]"), v));
            }
        };
        push("cell.primary_base", &mut self.cell.primary_base.numbers());
        push(
            "cell.secondary_base",
            &mut self.cell.secondary_base.numbers(),
        );
        push(
            "calibration.origin_m",
            &mut self.calibration.origin_m.iter().copied(),
        );
        push(
            "incision.start_cm",
            &mut self.incision.start_cm.iter().copied(),
        );
        push("incision.end_cm", &mut self.incision.end_cm.iter().copied());
        push("needle.stand", &mut self.needle.stand.numbers());
        let singles = [
            ("tissue.width_cm", self.tissue.width_cm),
            ("tissue.height_cm", self.tissue.height_cm),
            ("tissue.thickness_mm", self.tissue.thickness_mm),
            ("calibration.yaw_rad", self.calibration.yaw_rad),
            ("calibration.px_per_cm", self.calibration.px_per_cm),
            ("needle.radius_m", self.needle.radius_m),
            (
                "needle.primary_grasp.angle_rad",
                self.needle.primary_grasp.angle_rad,
            ),
            (
                "needle.primary_grasp.tilt_rad",
                self.needle.primary_grasp.tilt_rad,
            ),
            (
                "needle.secondary_grasp.angle_rad",
                self.needle.secondary_grasp.angle_rad,
            ),
            (
                "needle.secondary_grasp.tilt_rad",
                self.needle.secondary_grasp.tilt_rad,
            ),
            ("needle.overshoot_rad", self.needle.overshoot_rad),
            ("grid_cm", self.grid_cm),
            ("bite_cm", self.bite_cm),
        ];
        out.extend(singles.iter().map(|(n, v)| ((*n).to_owned(), *v)));
        out
    }
}

/// The needle's body rotation (about its axis, from the bite plane's x = bite direction) at
/// which the tip touches the insertion point, for a bite of `bite_m` between insertion and exit:
/// `atan2(h, bite/2)` with the centre `h = sqrt(r^2 - (bite/2)^2)` above the surface. `NaN` when
/// the bite is wider than the needle's diameter.
pub fn insertion_start_angle(radius_m: f64, bite_m: f64) -> f64 {
    let half = bite_m / 2.0;
    let h = (radius_m * radius_m - half * half).sqrt();
    h.atan2(half)
}

pub(crate) fn v2(p: [f64; 2]) -> Vector2<f64> {
    Vector2::new(p[0], p[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_plan_shape() {
        let p = Plan::default_plan();
        assert_eq!(p.stitches.len(), 10);
        // Hand-computed: x = 1.5, 2.5, ..., 10.5; insertion y = 4.5, exit y = 3.5.
        for (i, s) in p.stitches.iter().enumerate() {
            let x = 1.5 + i as f64;
            assert!((s.insertion_cm[0] - x).abs() < 1e-12, "{s:?}");
            assert!((s.insertion_cm[1] - 4.5).abs() < 1e-12, "{s:?}");
            assert!((s.exit_cm[0] - x).abs() < 1e-12);
            assert!((s.exit_cm[1] - 3.5).abs() < 1e-12);
            // On the 0.5 cm grid.
            for v in s.insertion_cm.iter().chain(&s.exit_cm) {
                assert!(((v / 0.5).round() * 0.5 - v).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn calibration_round_trip_and_axes() {
        let mut c = Plan::default_plan().calibration;
        // Default: image centre (6, 4) cm is the world origin on the surface.
        let w = c.image_to_world([6.0, 4.0]);
        assert!(w.x.abs() < 1e-12 && w.y.abs() < 1e-12);
        assert_eq!(w.z, DEFAULT_SURFACE_Z_M);
        // Image y down = world -y.
        let w2 = c.image_to_world([6.0, 5.0]);
        assert!((w2.y + 0.01).abs() < 1e-12);
        c.yaw_rad = 0.7;
        c.origin_m = [0.1, -0.2, 0.3];
        for p in [[0.0, 0.0], [3.0, 7.5], [-2.0, 1.25]] {
            let back = c.world_to_image(&c.image_to_world(p));
            assert!((back[0] - p[0]).abs() < 1e-12 && (back[1] - p[1]).abs() < 1e-12);
        }
        // A yaw of 90 degrees turns image x onto world y.
        c.yaw_rad = std::f64::consts::FRAC_PI_2;
        let d = c.image_to_world([100.0, 0.0]) - c.image_to_world([0.0, 0.0]);
        assert!((d - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        assert_eq!(c.px_to_cm(c.cm_to_px([1.5, 2.0])), [1.5, 2.0]);
    }

    #[test]
    fn insertions_on_primary_side() {
        let p = Plan::default_plan();
        let prim = p.cell.primary_base.position_m;
        for s in &p.stitches {
            let i = p.to_world(s.insertion_cm);
            let e = p.to_world(s.exit_cm);
            // The insertion is nearer the primary base than the exit.
            let d = |q: &Point3<f64>| ((q.x - prim[0]).powi(2) + (q.y - prim[1]).powi(2)).sqrt();
            assert!(d(&i) < d(&e));
            assert!((i - e).norm() - 0.01 < 1e-12);
        }
    }

    #[test]
    fn json_round_trip_and_version() {
        let p = Plan::default_plan();
        let text = p.to_json_pretty().unwrap();
        assert_eq!(Plan::from_json(&text).unwrap(), p);
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["version"], 1);
        assert_eq!(v["stitches"][0]["insertion_cm"][0], 1.5);
        assert_eq!(v["incision"]["start_cm"][1], 4.0);
        let bad = text.replacen("\"version\": 1", "\"version\": 2", 1);
        assert!(matches!(
            Plan::from_json(&bad),
            Err(Error::UnsupportedVersion { found: 2, .. })
        ));
        assert!(matches!(Plan::from_json("{}"), Err(Error::NotAPlan(_))));
    }

    #[test]
    fn edits() {
        let mut p = Plan::default_plan();
        p.set_count(4).unwrap();
        let xs: Vec<f64> = p.stitches.iter().map(|s| s.insertion_cm[0]).collect();
        assert_eq!(xs, vec![2.25, 4.75, 7.25, 9.75]);
        p.set_spacing(3.0).unwrap();
        // floor(10 / 3) = 3 stitches centred on x = 6: 3, 6, 9.
        let xs: Vec<f64> = p.stitches.iter().map(|s| s.insertion_cm[0]).collect();
        assert_eq!(xs.len(), 3);
        for (a, b) in xs.iter().zip([3.0, 6.0, 9.0]) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!(p.set_spacing(0.0).is_err());
        assert!(p.set_spacing(f64::NAN).is_err());
        p.move_point(1, PointKind::Exit, [6.5, 3.0]).unwrap();
        assert_eq!(p.stitches[1].exit_cm, [6.5, 3.0]);
        assert!(matches!(
            p.move_point(9, PointKind::Exit, [1.0, 1.0]),
            Err(Error::NoSuchStitch { index: 9, count: 3 })
        ));
        assert!(matches!(
            p.move_point(0, PointKind::Insertion, [13.0, 1.0]),
            Err(Error::OffTissue { .. })
        ));
        let i = p.add_stitch_along(0.45).unwrap();
        assert_eq!(i, 1);
        assert_eq!(p.stitches.len(), 4);
        assert!((p.stitches[1].insertion_cm[0] - 5.5).abs() < 1e-12);
        let removed = p.remove_stitch(1).unwrap();
        assert!((removed.exit_cm[0] - 5.5).abs() < 1e-12);
        assert!(p.remove_stitch(3).is_err());
        p.stitches[0].insertion_cm = [3.2, 4.74];
        p.snap_to_grid();
        assert_eq!(p.stitches[0].insertion_cm, [3.0, 4.5]);
        p.incision.end_cm = p.incision.start_cm;
        assert!(matches!(p.set_count(3), Err(Error::DegenerateIncision)));
    }

    #[test]
    fn start_angle() {
        // r = 8.5 mm, bite 10 mm: h = sqrt(72.25 - 25) mm, angle = atan(h / 5 mm).
        let a = insertion_start_angle(0.0085, 0.01);
        assert!((a - (47.25f64.sqrt() / 5.0).atan()).abs() < 1e-12);
        assert!(insertion_start_angle(0.004, 0.01).is_nan());
    }
}
