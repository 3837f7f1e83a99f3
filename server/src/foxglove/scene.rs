//! The `foxglove.SceneUpdate`s of the live server: the cell from the plan (tissue pad,
//! incision, the planned insertion and exit points), and the simulated world (needle, thread,
//! the last entry and exit points, the imaged tip). World frame, metres.

use ::foxglove::messages::{
    Color, CubePrimitive, LinePrimitive, Point3, Pose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, TextPrimitive, Timestamp, Vector3, line_primitive,
};
use nalgebra::UnitQuaternion;
use suture_control::WorldState;
use suture_planner::Plan;

use crate::cell_model::WORLD_FRAME;

/// Segments of the needle's semicircle.
const NEEDLE_SEGMENTS: usize = 24;

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn point(p: [f64; 3]) -> Point3 {
    Point3 {
        x: p[0],
        y: p[1],
        z: p[2],
    }
}

fn pose(position: [f64; 3], xyzw: [f64; 4]) -> Option<Pose> {
    Some(Pose {
        position: Some(Vector3 {
            x: position[0],
            y: position[1],
            z: position[2],
        }),
        orientation: Some(Quaternion {
            x: xyzw[0],
            y: xyzw[1],
            z: xyzw[2],
            w: xyzw[3],
        }),
    })
}

fn sphere(p: [f64; 3], diameter_m: f64, c: Option<Color>) -> SpherePrimitive {
    SpherePrimitive {
        pose: pose(p, [0.0, 0.0, 0.0, 1.0]),
        size: Some(Vector3 {
            x: diameter_m,
            y: diameter_m,
            z: diameter_m,
        }),
        color: c,
    }
}

fn entity(id: &str, timestamp: Timestamp) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp),
        frame_id: WORLD_FRAME.to_owned(),
        id: id.to_owned(),
        ..SceneEntity::default()
    }
}

/// A timestamp from nanoseconds since the epoch.
pub fn timestamp(t_ns: u64) -> Timestamp {
    let sec = u32::try_from(t_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (t_ns % 1_000_000_000) as u32)
}

/// The plan's cell: the tissue pad (its top face on the surface), the incision and every
/// stitch's insertion (green) and exit (blue) point with its index.
pub fn cell(plan: &Plan, t_ns: u64) -> SceneUpdate {
    let ts = timestamp(t_ns);
    let cal = &plan.calibration;
    let (w_cm, h_cm) = (plan.tissue.width_cm, plan.tissue.height_cm);
    let thick_m = plan.tissue.thickness_mm / 1000.0;
    let centre = plan.to_world([w_cm / 2.0, h_cm / 2.0]);
    let yaw = UnitQuaternion::from_euler_angles(0.0, 0.0, cal.yaw_rad).coords;
    let mut pad = entity("tissue", ts);
    pad.cubes.push(CubePrimitive {
        pose: pose(
            [centre.x, centre.y, centre.z - thick_m / 2.0],
            [yaw.x, yaw.y, yaw.z, yaw.w],
        ),
        size: Some(Vector3 {
            x: w_cm / 100.0,
            y: h_cm / 100.0,
            z: thick_m,
        }),
        color: color(0.914, 0.659, 0.588, 1.0),
    });
    let lift = 0.0004;
    let up = |p: nalgebra::Point3<f64>| [p.x, p.y, p.z + lift];
    let mut incision = entity("incision", ts);
    incision.lines.push(LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        thickness: 0.0008,
        points: vec![
            point(up(plan.to_world(plan.incision.start_cm))),
            point(up(plan.to_world(plan.incision.end_cm))),
        ],
        color: color(0.498, 0.114, 0.114, 1.0),
        ..LinePrimitive::default()
    });
    let mut stitches = entity("stitches", ts);
    for (i, st) in plan.stitches.iter().enumerate() {
        let a = up(plan.to_world(st.insertion_cm));
        let b = up(plan.to_world(st.exit_cm));
        stitches
            .spheres
            .push(sphere(a, 0.0024, color(0.082, 0.502, 0.239, 1.0)));
        stitches
            .spheres
            .push(sphere(b, 0.0024, color(0.114, 0.306, 0.847, 1.0)));
        stitches.texts.push(TextPrimitive {
            pose: pose([a[0], a[1], a[2] + 0.004], [0.0, 0.0, 0.0, 1.0]),
            billboard: true,
            font_size: 12.0,
            scale_invariant: true,
            color: color(0.1, 0.1, 0.1, 1.0),
            text: i.to_string(),
        });
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![pad, incision, stitches],
    }
}

/// The simulated world: the needle (a semicircle in its frame, tail at angle 0), the thread
/// from the needle's tail, the last entry (green) and exit (blue) points and the imaged tip
/// (red); missing points are left out.
pub fn world(w: &WorldState, t_ns: u64) -> SceneUpdate {
    let ts = timestamp(t_ns);
    let mut needle = entity("needle", ts);
    let r = w.radius_m;
    needle.lines.push(LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: pose(w.needle.position_m, w.needle.quaternion_xyzw),
        thickness: 0.0007,
        points: (0..=NEEDLE_SEGMENTS)
            .map(|k| {
                let phi = std::f64::consts::PI * k as f64 / NEEDLE_SEGMENTS as f64;
                point([r * phi.cos(), r * phi.sin(), 0.0])
            })
            .collect(),
        color: color(0.067, 0.094, 0.153, 1.0),
        ..LinePrimitive::default()
    });
    let mut thread = entity("thread", ts);
    thread.lines.push(LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        thickness: 0.0005,
        points: w.thread.iter().map(|p| point(*p)).collect(),
        color: color(0.427, 0.157, 0.851, 1.0),
        ..LinePrimitive::default()
    });
    let mut marks = entity("marks", ts);
    let c = &w.check;
    for (p, col) in [
        (c.entry_m, color(0.133, 0.773, 0.369, 1.0)),
        (c.exit_m, color(0.231, 0.51, 0.965, 1.0)),
        (w.imaged_tip_m, color(0.937, 0.267, 0.267, 1.0)),
    ] {
        if let Some(p) = p {
            marks.spheres.push(sphere(p, 0.0016, col));
        }
    }
    SceneUpdate {
        // The marks entity is replaced whole, so a point that disappears goes away.
        deletions: Vec::new(),
        entities: vec![needle, thread, marks],
    }
}
