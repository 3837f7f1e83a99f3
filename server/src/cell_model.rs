//! The cell's robot model: one URDF for both arms, and the transforms of every link.
//!
//! [`CellModel`] joins two copies of a built-in arm (`kinematics/urdf/`) under one `world` link:
//! each copy's links and joints are prefixed with the arm's name (`primary/panda_link0`), and a
//! fixed joint `world -> <arm>/<root link>` carries the plan's `world_from_base`. That URDF is
//! what every viewer shows: `GET /api/v1/robot/model`, the browser's 3D view and its forward
//! kinematics, `/robot_description` in recordings and on the Foxglove server. The built-in
//! URDFs have no geometry, so each link gets simple visuals (a cylinder to each child joint, a
//! sphere at its origin) that a URDF viewer (Foxglove's URDF layer, RViz) draws.
//!
//! [`TfFrames`] turns both arms' joint angles into one transform per URDF joint (parent link ->
//! child link, `world -> base` first), with forward kinematics from `suture-kinematics`: each
//! moving joint's transform is its child frame relative to its parent frame, both from
//! [`suture_kinematics::Robot::forward`]; fixed joints are their URDF origin. Composing the
//! transforms from `<arm>/<root>` to `<arm>/<tip>` gives the robot's tip pose.

use std::fmt::Write as _;
use std::sync::Arc;

use nalgebra::{Isometry3, Vector3};
use suture_control::{ARMS, ArmState};
use suture_kinematics::{Robot, Transform, Workspace};
use suture_planner::{Arm, Plan};
use suture_recordings::FrameTransform;

/// The root link of the cell URDF (the world frame: z up, metres).
pub const WORLD_FRAME: &str = "world";

/// Why a cell model could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// Not a built-in robot model.
    #[error("no built-in robot model {name:?} (panda, panda-wrist, ur3-wrist, dvrk-psm)")]
    UnknownRobot {
        /// The name asked for.
        name: String,
    },
    /// The URDF does not parse or its chain is not one the kinematics accepts.
    #[error("the robot's URDF: {0}")]
    Urdf(String),
    /// The plan given with a recording is not valid plan JSON.
    #[error("the plan: {0}")]
    Plan(String),
}

/// A URDF joint, after parsing (names without the arm prefix).
#[derive(Debug, Clone)]
struct UrdfJoint {
    name: String,
    parent: String,
    child: String,
    kind: JointKind,
    xyz: [f64; 3],
    rpy: [f64; 3],
    axis: [f64; 3],
    limit: Option<[f64; 4]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum JointKind {
    Fixed,
    Revolute,
    Continuous,
    Prismatic,
}

impl JointKind {
    fn as_str(self) -> &'static str {
        match self {
            JointKind::Fixed => "fixed",
            JointKind::Revolute => "revolute",
            JointKind::Continuous => "continuous",
            JointKind::Prismatic => "prismatic",
        }
    }
}

/// Where a link's frame comes from in forward kinematics: the frame of moving joint `moving`
/// (`None`: the base) times a fixed `offset`.
#[derive(Debug, Clone, Copy)]
struct Anchor {
    moving: Option<usize>,
    offset: Transform,
}

/// How one URDF joint's transform is computed.
#[derive(Debug, Clone, Copy)]
enum TfSource {
    /// A fixed joint, or a moving joint off the kinematic chain (drawn at 0): its origin.
    Static(Transform),
    /// Moving joint `index` of the chain: its child frame relative to its parent's anchor.
    Moving { index: usize, parent: Anchor },
}

/// One arm of the cell model.
#[derive(Debug, Clone)]
pub struct ArmModel {
    /// `primary` or `secondary`.
    pub arm: Arm,
    /// The frame prefix (`primary/`).
    pub prefix: String,
    /// The arm's root link, prefixed (`primary/panda_link0`): the robot's base frame.
    pub base_link: String,
    /// The tip link, prefixed (`primary/tool_tip`).
    pub tip_link: String,
    /// The moving joints in the order of the joint vector `q`, prefixed.
    pub joint_names: Vec<String>,
    /// `world_from_base` (the plan's cell layout).
    pub world_from_base: Isometry3<f64>,
    /// Per URDF joint (in URDF order): parent and child link names, prefixed.
    frames: Vec<(String, String)>,
}

/// The dual-arm cell as one robot model (see the module docs). Immutable; share it with `Arc`.
#[derive(Debug, Clone)]
pub struct CellModel {
    robot_name: String,
    robot: Arc<Robot>,
    urdf: String,
    arms: [ArmModel; ARMS],
    sources: Vec<TfSource>,
}

fn xyz_rpy_transform(xyz: [f64; 3], rpy: [f64; 3]) -> Transform {
    Transform::from_xyz_rpy(xyz, rpy)
}

fn iso_to_transform(iso: &Isometry3<f64>) -> Transform {
    Transform::from_parts(
        *iso.rotation.to_rotation_matrix().matrix(),
        iso.translation.vector,
    )
}

fn parse_joints(urdf: &str) -> Result<(Vec<String>, Vec<UrdfJoint>), ModelError> {
    let parsed = urdf_rs::read_from_string(urdf).map_err(|e| ModelError::Urdf(e.to_string()))?;
    let links = parsed.links.iter().map(|l| l.name.clone()).collect();
    let mut joints = Vec::with_capacity(parsed.joints.len());
    for j in &parsed.joints {
        let kind = match j.joint_type {
            urdf_rs::JointType::Fixed => JointKind::Fixed,
            urdf_rs::JointType::Revolute => JointKind::Revolute,
            urdf_rs::JointType::Continuous => JointKind::Continuous,
            urdf_rs::JointType::Prismatic => JointKind::Prismatic,
            ref other => {
                return Err(ModelError::Urdf(format!(
                    "joint {:?} is {other:?}; only revolute, continuous, prismatic and fixed joints are supported",
                    j.name
                )));
            }
        };
        let l = &j.limit;
        joints.push(UrdfJoint {
            name: j.name.clone(),
            parent: j.parent.link.clone(),
            child: j.child.link.clone(),
            kind,
            xyz: *j.origin.xyz,
            rpy: *j.origin.rpy,
            axis: *j.axis.xyz,
            limit: matches!(kind, JointKind::Revolute | JointKind::Prismatic)
                .then_some([l.lower, l.upper, l.effort, l.velocity]),
        });
    }
    Ok((links, joints))
}

/// Escapes a name for an XML attribute.
fn attr(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('"', "&quot;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn v3(v: [f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

/// Roll-pitch-yaw (URDF, `R = Rz(y) Ry(p) Rx(r)`) of a rotation taking +z onto `d`.
fn rpy_z_onto(d: &Vector3<f64>) -> [f64; 3] {
    // Rz(yaw) Ry(pitch) e_z = (cos yaw sin pitch, sin yaw sin pitch, cos pitch).
    let n = d.norm();
    let pitch = (d.z / n).clamp(-1.0, 1.0).acos();
    let yaw = d.y.atan2(d.x);
    [0.0, pitch, yaw]
}

/// Link visuals: spheres at joints, cylinders along links; the instrument is thin.
fn link_visuals(
    out: &mut String,
    link: &str,
    joints: &[UrdfJoint],
    material: &str,
) -> std::fmt::Result {
    // The instrument: the wristed tool of `panda-wrist`/`ur3-wrist`, a PSM's from its
    // insertion stage on (the shaft down through the RCM, its wrist).
    let thin = [
        "instrument",
        "tool",
        "outer_insertion",
        "outer_roll",
        "outer_wrist",
    ]
    .iter()
    .any(|p| link.starts_with(p));
    let (radius, ball) = if thin { (0.003, 0.004) } else { (0.03, 0.04) };
    writeln!(
        out,
        "    <visual><origin xyz=\"0 0 0\" rpy=\"0 0 0\"/><geometry><sphere radius=\"{ball}\"/></geometry><material name=\"{material}\"/></visual>"
    )?;
    for j in joints.iter().filter(|j| j.parent == link) {
        let d = Vector3::from(j.xyz);
        let len = d.norm();
        if len < 1e-6 {
            continue;
        }
        writeln!(
            out,
            "    <visual><origin xyz=\"{}\" rpy=\"{}\"/><geometry><cylinder radius=\"{radius}\" length=\"{len}\"/></geometry><material name=\"{material}\"/></visual>",
            v3((d / 2.0).into()),
            v3(rpy_z_onto(&d)),
        )?;
    }
    Ok(())
}

impl CellModel {
    /// The cell of `plan`: its robot (`plan.cell.robot`, a built-in) at its two base poses.
    ///
    /// # Errors
    /// [`ModelError::UnknownRobot`], or [`ModelError::Urdf`] when the built-in does not load.
    pub fn of_plan(plan: &Plan) -> Result<CellModel, ModelError> {
        CellModel::new(
            &plan.cell.robot,
            [Arm::Primary, Arm::Secondary].map(|a| plan.cell.base(a).to_isometry()),
        )
    }

    /// The cell recorded with a recording: its `robot_model` and the bases of its plan JSON.
    ///
    /// # Errors
    /// [`ModelError::Plan`] for plan JSON that does not parse; as [`CellModel::new`].
    pub fn of_recording(robot: &str, plan_json: &str) -> Result<CellModel, ModelError> {
        let plan = Plan::from_json(plan_json).map_err(|e| ModelError::Plan(e.to_string()))?;
        CellModel::new(
            robot,
            [Arm::Primary, Arm::Secondary].map(|a| plan.cell.base(a).to_isometry()),
        )
    }

    /// Two `robot` arms (a built-in name) at `world_from_base` (primary, secondary).
    ///
    /// # Errors
    /// [`ModelError::UnknownRobot`], [`ModelError::Urdf`].
    pub fn new(
        robot: &str,
        world_from_base: [Isometry3<f64>; ARMS],
    ) -> Result<CellModel, ModelError> {
        let urdf = Robot::builtin_urdf(robot).ok_or_else(|| ModelError::UnknownRobot {
            name: robot.to_owned(),
        })?;
        let kin = Robot::builtin(robot).map_err(|e| ModelError::Urdf(e.to_string()))?;
        let (links, joints) = parse_joints(urdf)?;
        let root = links
            .iter()
            .find(|l| !joints.iter().any(|j| &j.child == *l))
            .cloned()
            .ok_or_else(|| ModelError::Urdf("no root link".into()))?;
        let moving: Vec<&str> = kin.joint_names().collect();
        let tip = kin.tip_name().to_owned();

        // Anchors of the links on the chain, root first.
        let mut anchors: Vec<(String, Anchor)> = vec![(
            root.clone(),
            Anchor {
                moving: None,
                offset: Transform::identity(),
            },
        )];
        let mut sources = Vec::with_capacity(joints.len());
        // URDF joints are not ordered root first in general: resolve parents as they appear.
        let mut pending: Vec<usize> = (0..joints.len()).collect();
        let mut resolved: Vec<Option<TfSource>> = vec![None; joints.len()];
        while !pending.is_empty() {
            let before = pending.len();
            pending.retain(|&k| {
                let j = &joints[k];
                let Some(parent) = anchors.iter().find(|(l, _)| *l == j.parent).map(|a| a.1) else {
                    return true;
                };
                let origin = xyz_rpy_transform(j.xyz, j.rpy);
                let index = moving.iter().position(|m| *m == j.name);
                let (source, child) = match (j.kind, index) {
                    (JointKind::Fixed, _) => (
                        TfSource::Static(origin),
                        Anchor {
                            moving: parent.moving,
                            offset: parent.offset * origin,
                        },
                    ),
                    (_, Some(i)) => (
                        TfSource::Moving { index: i, parent },
                        Anchor {
                            moving: Some(i),
                            offset: Transform::identity(),
                        },
                    ),
                    // A moving joint off the chain: drawn at 0, its subtree static.
                    (_, None) => (
                        TfSource::Static(origin),
                        Anchor {
                            moving: parent.moving,
                            offset: parent.offset * origin,
                        },
                    ),
                };
                resolved[k] = Some(source);
                anchors.push((j.child.clone(), child));
                false
            });
            if pending.len() == before {
                return Err(ModelError::Urdf(
                    "a joint's parent link is not connected to the root".into(),
                ));
            }
        }
        sources.extend(resolved.into_iter().flatten());

        let arms = [Arm::Primary, Arm::Secondary].map(|arm| {
            let prefix = format!("{}/", arm.as_str());
            ArmModel {
                arm,
                base_link: format!("{prefix}{root}"),
                tip_link: format!("{prefix}{tip}"),
                joint_names: moving.iter().map(|m| format!("{prefix}{m}")).collect(),
                world_from_base: world_from_base[arm as usize],
                frames: joints
                    .iter()
                    .map(|j| {
                        (
                            format!("{prefix}{}", j.parent),
                            format!("{prefix}{}", j.child),
                        )
                    })
                    .collect(),
                prefix,
            }
        });
        let urdf = cell_urdf(robot, &links, &joints, &arms)
            .map_err(|e| ModelError::Urdf(e.to_string()))?;
        Ok(CellModel {
            robot_name: robot.to_owned(),
            robot: Arc::new(kin),
            urdf,
            arms,
            sources,
        })
    }

    /// One arm's kinematic model.
    pub fn robot(&self) -> &Arc<Robot> {
        &self.robot
    }

    /// The cell URDF (both arms, prefixed, under `world`).
    pub fn urdf(&self) -> &str {
        &self.urdf
    }

    /// The two arms.
    pub fn arms(&self) -> &[ArmModel; ARMS] {
        &self.arms
    }

    /// Per-thread buffers for [`CellModel::transforms`].
    pub fn tf_frames(self: &Arc<Self>) -> TfFrames {
        let n = 1 + self.sources.len();
        TfFrames {
            model: self.clone(),
            ws: self.robot.workspace(),
            out: vec![TfEntry::IDENTITY; ARMS * n],
        }
    }

    /// The robot model's name.
    pub fn robot_name(&self) -> &str {
        &self.robot_name
    }
}

fn cell_urdf(
    robot: &str,
    links: &[String],
    joints: &[UrdfJoint],
    arms: &[ArmModel; ARMS],
) -> Result<String, std::fmt::Error> {
    let mut o = String::with_capacity(16 * 1024);
    writeln!(o, "<?xml version=\"1.0\"?>")?;
    writeln!(
        o,
        "<!-- The suture cell: two {} arms under world (suture serve, GET /api/v1/robot/model). Link and joint names are prefixed with the arm; /tf uses the same frames. -->",
        attr(robot)
    )?;
    writeln!(o, "<robot name=\"suture-cell-{}\">", attr(robot))?;
    writeln!(
        o,
        "  <material name=\"primary\"><color rgba=\"0.231 0.51 0.965 1\"/></material>"
    )?;
    writeln!(
        o,
        "  <material name=\"secondary\"><color rgba=\"0.961 0.62 0.043 1\"/></material>"
    )?;
    writeln!(o, "  <link name=\"{WORLD_FRAME}\"/>")?;
    for a in arms {
        let p = &a.prefix;
        let material = a.arm.as_str();
        let t = a.world_from_base.translation.vector;
        let (r, pi, y) = a.world_from_base.rotation.euler_angles();
        writeln!(
            o,
            "  <joint name=\"{}base_joint\" type=\"fixed\"><parent link=\"{WORLD_FRAME}\"/><child link=\"{}\"/><origin xyz=\"{}\" rpy=\"{}\"/></joint>",
            attr(p),
            attr(&a.base_link),
            v3([t.x, t.y, t.z]),
            v3([r, pi, y]),
        )?;
        for l in links {
            writeln!(o, "  <link name=\"{}\">", attr(&format!("{p}{l}")))?;
            link_visuals(&mut o, l, joints, material)?;
            writeln!(o, "  </link>")?;
        }
        for j in joints {
            write!(
                o,
                "  <joint name=\"{}\" type=\"{}\"><parent link=\"{}\"/><child link=\"{}\"/><origin xyz=\"{}\" rpy=\"{}\"/>",
                attr(&format!("{p}{}", j.name)),
                j.kind.as_str(),
                attr(&format!("{p}{}", j.parent)),
                attr(&format!("{p}{}", j.child)),
                v3(j.xyz),
                v3(j.rpy),
            )?;
            if j.kind != JointKind::Fixed {
                write!(o, "<axis xyz=\"{}\"/>", v3(j.axis))?;
            }
            if let Some([lower, upper, effort, velocity]) = j.limit {
                write!(
                    o,
                    "<limit lower=\"{lower}\" upper=\"{upper}\" effort=\"{effort}\" velocity=\"{velocity}\"/>"
                )?;
            }
            writeln!(o, "</joint>")?;
        }
    }
    writeln!(o, "</robot>")?;
    Ok(o)
}

/// One computed transform: `parent_from_child`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TfEntry {
    /// Translation (m).
    pub translation: [f64; 3],
    /// Rotation `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

impl TfEntry {
    const IDENTITY: TfEntry = TfEntry {
        translation: [0.0; 3],
        rotation: [0.0, 0.0, 0.0, 1.0],
    };

    fn of(t: &Transform) -> TfEntry {
        TfEntry {
            translation: [t.translation.x, t.translation.y, t.translation.z],
            rotation: t.quaternion_xyzw(),
        }
    }
}

/// Buffers to compute a cell's transforms, owned by one thread ([`CellModel::tf_frames`]).
#[derive(Debug, Clone)]
pub struct TfFrames {
    model: Arc<CellModel>,
    ws: Workspace,
    /// Per arm: `world -> base`, then one per URDF joint.
    out: Vec<TfEntry>,
}

impl TfFrames {
    /// The model the frames belong to.
    pub fn model(&self) -> &Arc<CellModel> {
        &self.model
    }

    /// Computes every transform of both arms at their joint angles `q[arm]` (the robot's joint
    /// order). Read them with [`TfFrames::each`].
    ///
    /// # Errors
    /// A `q` of the wrong length or with a non-finite value.
    pub fn compute(&mut self, q: [&[f64]; ARMS]) -> Result<(), suture_kinematics::Error> {
        let n = 1 + self.model.sources.len();
        for (a, arm) in self.model.arms.iter().enumerate() {
            self.model.robot.forward(q[a], &mut self.ws)?;
            let frames = self.ws.joint_frames();
            let out = &mut self.out[a * n..(a + 1) * n];
            out[0] = TfEntry::of(&iso_to_transform(&arm.world_from_base));
            for (slot, src) in out[1..].iter_mut().zip(&self.model.sources) {
                *slot = match *src {
                    TfSource::Static(t) => TfEntry::of(&t),
                    TfSource::Moving { index, parent } => {
                        let base_from_parent = match parent.moving {
                            Some(m) => frames[m] * parent.offset,
                            None => parent.offset,
                        };
                        TfEntry::of(&(base_from_parent.inverse() * frames[index]))
                    }
                };
            }
        }
        Ok(())
    }

    /// Computes the transforms of the arms of a telemetry frame.
    ///
    /// # Errors
    /// As [`TfFrames::compute`].
    pub fn compute_arms(
        &mut self,
        arms: &[ArmState; ARMS],
    ) -> Result<(), suture_kinematics::Error> {
        self.compute([arms[0].q(), arms[1].q()])
    }

    /// Every transform of the last computation as `(parent, child, parent_from_child)`: per
    /// arm, `world -> <arm>/<root>` first, then every URDF joint in URDF order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &str, &TfEntry)> + '_ {
        let n = 1 + self.model.sources.len();
        self.model
            .arms
            .iter()
            .enumerate()
            .flat_map(move |(a, arm)| {
                let names = std::iter::once((WORLD_FRAME, arm.base_link.as_str()))
                    .chain(arm.frames.iter().map(|(p, c)| (p.as_str(), c.as_str())));
                names
                    .zip(&self.out[a * n..(a + 1) * n])
                    .map(|((p, c), t)| (p, c, t))
            })
    }

    /// The last computation as `/tf` transforms for a recording.
    pub fn frame_transforms(&self) -> Vec<FrameTransform<'_>> {
        self.iter()
            .map(|(parent, child, t)| FrameTransform {
                parent,
                child,
                translation: t.translation,
                rotation: t.rotation,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use nalgebra::{Translation3, UnitQuaternion};
    use suture_kinematics::BUILTIN_ROBOTS;

    use super::*;

    fn bases() -> [Isometry3<f64>; ARMS] {
        [
            Isometry3::from_parts(
                Translation3::new(0.1, -0.3, 0.02),
                UnitQuaternion::from_euler_angles(0.01, -0.02, 1.2),
            ),
            Isometry3::from_parts(
                Translation3::new(-0.05, 0.3, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, -1.5),
            ),
        ]
    }

    fn entry_transform(e: &TfEntry) -> Transform {
        let q =
            nalgebra::Quaternion::new(e.rotation[3], e.rotation[0], e.rotation[1], e.rotation[2]);
        let r = UnitQuaternion::from_quaternion(q)
            .to_rotation_matrix()
            .into_inner();
        Transform::from_parts(r, Vector3::from(e.translation))
    }

    /// Composing the transforms from each arm's base to its tip gives the robot's FK, and
    /// `world -> base` is the base pose, for every built-in robot.
    #[test]
    fn transforms_compose_to_the_kinematics_tip() {
        for name in BUILTIN_ROBOTS {
            let model = Arc::new(CellModel::new(name, bases()).unwrap());
            let robot = Robot::builtin(name).unwrap();
            let mut ws = robot.workspace();
            let mut tf = model.tf_frames();
            let q: [Vec<f64>; ARMS] = [0.3, -0.2].map(|s: f64| {
                robot
                    .home()
                    .iter()
                    .enumerate()
                    .map(|(i, h)| h + s * (i as f64 + 1.0).sin())
                    .collect()
            });
            tf.compute([&q[0], &q[1]]).unwrap();
            let tree: HashMap<&str, (&str, Transform)> = tf
                .iter()
                .map(|(p, c, e)| (c, (p, entry_transform(e))))
                .collect();
            assert_eq!(
                tree.len(),
                tf.iter().count(),
                "{name}: one parent per frame"
            );
            for (a, arm) in model.arms().iter().enumerate() {
                let mut frame = arm.tip_link.as_str();
                let mut base_from_tip = Transform::identity();
                while frame != arm.base_link {
                    let (parent, t) = tree[frame];
                    base_from_tip = t * base_from_tip;
                    frame = parent;
                }
                let want = *robot.forward(&q[a], &mut ws).unwrap();
                let err = (base_from_tip.translation - want.translation).norm()
                    + (base_from_tip.rotation - want.rotation).amax();
                assert!(err < 1e-12, "{name} {:?}: {err}", arm.arm);
                let (parent, world_base) = tree[arm.base_link.as_str()];
                assert_eq!(parent, WORLD_FRAME);
                let b = iso_to_transform(&bases()[a]);
                assert!((world_base.translation - b.translation).norm() < 1e-15);
                assert!((world_base.rotation - b.rotation).amax() < 1e-15);
            }
        }
    }

    #[test]
    fn cylinders_run_from_the_link_origin_to_the_child_joint() {
        for d in [
            Vector3::new(0.0, 0.0, 0.333),
            Vector3::new(0.0, -0.316, 0.0),
            Vector3::new(-0.0825, 0.384, 0.0),
            Vector3::new(0.0, 0.0, -0.2),
            Vector3::new(-0.21325, 0.0, 0.11235),
        ] {
            let t = Transform::from_xyz_rpy([0.0; 3], rpy_z_onto(&d));
            let end = t.rotation * Vector3::new(0.0, 0.0, d.norm());
            assert!((end - d).norm() < 1e-12, "{d:?} -> {end:?}");
        }
    }

    #[test]
    fn the_cell_urdf_names_every_link_once_per_arm_and_parses() {
        let model = CellModel::new("ur3-wrist", bases()).unwrap();
        let parsed = urdf_rs::read_from_string(model.urdf()).unwrap();
        let single = urdf_rs::read_from_string(Robot::builtin_urdf("ur3-wrist").unwrap()).unwrap();
        assert_eq!(parsed.links.len(), 1 + 2 * single.links.len());
        assert_eq!(parsed.joints.len(), 2 + 2 * single.joints.len());
        assert!(parsed.links.iter().any(|l| l.name == "secondary/tool_tip"));
        assert!(
            parsed
                .links
                .iter()
                .all(|l| l.name == WORLD_FRAME || l.name.contains('/'))
        );
        assert!(matches!(
            CellModel::new("kuka", bases()),
            Err(ModelError::UnknownRobot { .. })
        ));
        assert!(matches!(
            CellModel::of_recording("panda-wrist", "{not json"),
            Err(ModelError::Plan(_))
        ));
    }
}
