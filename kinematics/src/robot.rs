//! The immutable robot model: a serial chain of revolute and prismatic joints loaded from URDF.

use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::Vector3;

use crate::error::{Error, Result};
use crate::transform::Transform;
use crate::workspace::Workspace;

static NEXT_MODEL_ID: AtomicU64 = AtomicU64::new(1);

/// Position, velocity and effort limits of one joint, in the joint's units (see [`JointKind`]):
/// rad, rad/s and N m for a revolute joint; m, m/s and N for a prismatic one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limit (rad, or m for a prismatic joint).
    pub lower: f64,
    /// Upper position limit (rad, or m for a prismatic joint).
    pub upper: f64,
    /// Largest speed magnitude (rad/s, or m/s for a prismatic joint).
    pub velocity: f64,
    /// Largest torque magnitude (N m), or force for a prismatic joint (N).
    pub effort: f64,
}

impl JointLimits {
    /// Mid-point of the position range.
    pub fn mid(&self) -> f64 {
        0.5 * (self.lower + self.upper)
    }
}

/// What a joint's coordinate `q` does. Every algorithm of the crate handles both kinds; a
/// joint's `q`, limits and speeds are in its own units (rad for revolute, m for prismatic).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum JointKind {
    /// A rotation by `q` (rad) about the axis: URDF `revolute` or `continuous`.
    Revolute,
    /// A translation by `q` (m) along the axis: URDF `prismatic`.
    Prismatic,
}

/// Metres of a prismatic joint's travel that count as one radian of a revolute joint's turn,
/// wherever one joint-space number covers both kinds: a limit margin, a joint tolerance, a
/// joint-space distance, the joint-limit cost's `beta_j`.
///
/// 0.1 m is about the lever of an instrument's tip about its remote centre (a dVRK PSM works
/// 0.10-0.16 m deep), so 0.01 rad of a PSM's yaw and 0.01 rad-equivalent (1 mm) of its
/// insertion move the tip about as far. Without it a tolerance of 0.05 rad would let the
/// insertion sit 5 cm off.
pub const PRISMATIC_M_PER_RAD: f64 = 0.1;

impl JointKind {
    /// The joint's units per radian-equivalent: 1 for a revolute joint, [`PRISMATIC_M_PER_RAD`]
    /// for a prismatic one. A joint-space tolerance `tol` written in rad is
    /// `tol * kind.per_rad()` in the joint's own unit.
    pub fn per_rad(self) -> f64 {
        match self {
            JointKind::Revolute => 1.0,
            JointKind::Prismatic => PRISMATIC_M_PER_RAD,
        }
    }
}

/// The joint axis in the joint frame. Coordinate axes get a faster rotation update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Axis {
    X,
    Y,
    Z,
    /// Any other unit axis.
    General(Vector3<f64>),
}

/// One joint: `parent_from_child(q) = origin * Rot(axis, sign * q)` (revolute) or
/// `origin * Trans(axis, sign * q)` (prismatic).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Joint {
    pub name: String,
    pub kind: JointKind,
    /// Fixed transform from the previous joint frame (fixed URDF joints folded in).
    pub origin: Transform,
    /// `true` when `origin.rotation` is the identity (skips a 3x3 product).
    pub origin_rot_identity: bool,
    /// `true` when `origin.rotation` is exactly `[1 0 0; 0 a b; 0 c d]`, a rotation about x (the
    /// Panda's URDF origins, `rpy="+-pi/2 0 0"`): FK updates two columns instead of a 3x3
    /// product, with the same values (the zero terms add nothing).
    pub origin_rot_about_x: bool,
    pub axis: Axis,
    /// +1 or -1: a negative coordinate axis is stored as the positive axis with `q` negated.
    pub sign: f64,
    pub limits: JointLimits,
}

/// An immutable serial-chain robot model (the "model" of a model/data split, as in Pinocchio).
/// Everything that changes per call lives in a [`Workspace`] made by [`Robot::workspace`].
///
/// Joint angles are in rad, prismatic joint positions and lengths in m, frames in the robot's
/// base frame.
#[derive(Debug, Clone)]
pub struct Robot {
    pub(crate) id: u64,
    pub(crate) name: String,
    pub(crate) tip_name: String,
    pub(crate) joints: Vec<Joint>,
    /// Fixed transform from the last joint frame to the tip frame.
    pub(crate) tip_offset: Transform,
    pub(crate) limits: Vec<JointLimits>,
    pub(crate) kinds: Vec<JointKind>,
    pub(crate) home: Vec<f64>,
    /// Index of `instrument_roll` when the last three joints are the instrument wrist.
    pub(crate) wrist_start: Option<usize>,
    /// See [`Robot::manipulability_scale`].
    pub(crate) manipulability_scale: f64,
}

/// The built-in robot models of the dual-arm cell, shipped as URDF files (see
/// `kinematics/urdf/`): the Panda alone and with an instrument wrist, a UR3 with the wrist, and
/// `dvrk-psm`, the da Vinci Research Kit's patient side manipulator (6-DOF, its third joint
/// `outer_insertion` prismatic).
pub const BUILTIN_ROBOTS: [&str; 4] = ["panda", "panda-wrist", "ur3-wrist", "dvrk-psm"];

const PANDA_URDF: &str = include_str!("../urdf/panda.urdf");
const PANDA_WRIST_URDF: &str = include_str!("../urdf/panda-wrist.urdf");
const UR3_WRIST_URDF: &str = include_str!("../urdf/ur3-wrist.urdf");
const DVRK_PSM_URDF: &str = include_str!("../urdf/dvrk-psm.urdf");

/// Franka's "ready" pose: far from limits and singularities.
const PANDA_HOME: [f64; 7] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// The Panda + instrument's home: the tool tip pointing down as in Franka's ready pose, drawn
/// back to 15 cm in front of the base and 20 cm up, the arm leaning sideways (flange 6 cm off
/// the tip's vertical). Found by IK from the ready pose; why not the ready pose itself: with two
/// arms facing each other 0.6 m apart (the default cell), both flanges of the ready pose sit in
/// the same place and the wrists' capsules overlap by 90 mm; here the arms are 0.16 m apart,
/// the tips 8 cm above the default tissue surface, and every planned motion of the default plan
/// keeps the cell's clearance (`suture_planner::CellClearance`).
const PANDA_WRIST_HOME: [f64; 10] = [
    0.042, -1.068, 0.123, -2.345, -0.004, 1.194, 0.832, 0.047, -0.031, 0.138,
];

/// A UR3 pose with the instrument pointing down in front of the base, elbow up (the best
/// manipulability of the six UR3 joints among tool-down poses at that height).
const UR3_HOME: [f64; 6] = [0.0, -1.0, 1.2, -1.9, -std::f64::consts::FRAC_PI_2, 0.0];

/// The dVRK's own home of a simulated PSM: every joint at zero but the insertion, 0.12 m
/// (`mtsIntuitiveResearchKitPSM::SetGoalHomingArm`, jhu-dvrk/sawIntuitiveResearchKit
/// `core/components/code/mtsIntuitiveResearchKitPSM.cpp`): the tool straight down the RCM
/// frame's axis, the wrist 0.1 m past the RCM.
const DVRK_PSM_HOME: [f64; 6] = [0.0, 0.0, 0.12, 0.0, 0.0, 0.0];

/// How much smaller a `dvrk-psm`'s manipulability is than the redundant arms' at comparable
/// margins: its `mu = |det J|` has no redundant joint to spread, and its translation rows
/// scale with the insertion depth (`mu` is about 0.015 at the 12 cm of its home, where the
/// 10-joint `panda-wrist` sits at 0.3-0.5 on the default plan). See
/// [`Robot::manipulability_scale`].
const DVRK_PSM_MANIPULABILITY_SCALE: f64 = 0.1;

impl Robot {
    /// What this robot's manipulability counts for against the redundant arms the thesis'
    /// thresholds were set on: 1 for every model but `dvrk-psm` (0.1) and URDFs. A threshold or
    /// gain in `mu` is scaled by it (`HapticCost::for_robot`, the validator's `mu >= 0.015`):
    /// with the Panda's, every PSM pose would be "near singular" and cost 0.98.
    pub fn manipulability_scale(&self) -> f64 {
        self.manipulability_scale
    }

    /// A built-in model by name: `panda` (7-DOF, flange), `panda-wrist` (10-DOF, tool tip),
    /// `ur3-wrist` (9-DOF, tool tip), `dvrk-psm` (6-DOF: the dVRK PSM with a large needle
    /// driver, from the dVRK's modified DH table, base at the remote centre of motion, tip
    /// `tool_tip` 0.0102 m past the dVRK's `measured_cp` frame `tool_cp`; joints
    /// `outer_yaw`, `outer_pitch`, `outer_insertion` (prismatic, m), `outer_roll`,
    /// `outer_wrist_pitch`, `outer_wrist_yaw`, as the dVRK's CRTK `measured_js` names them).
    ///
    /// # Errors
    /// [`Error::UnknownRobot`] for any other name.
    pub fn builtin(name: &str) -> Result<Self> {
        let (urdf, tip, arm_home): (&str, &str, &[f64]) = match name {
            "panda" => (PANDA_URDF, "panda_flange", &PANDA_HOME),
            "panda-wrist" => (PANDA_WRIST_URDF, "tool_tip", &PANDA_WRIST_HOME),
            "ur3-wrist" => (UR3_WRIST_URDF, "tool_tip", &UR3_HOME),
            "dvrk-psm" => (DVRK_PSM_URDF, "tool_tip", &DVRK_PSM_HOME),
            _ => {
                return Err(Error::UnknownRobot {
                    name: name.to_owned(),
                });
            }
        };
        let mut robot = Self::from_urdf_str(urdf, Some(tip))?;
        robot.name = name.to_owned();
        robot.home.iter_mut().for_each(|q| *q = 0.0);
        robot.home[..arm_home.len()].copy_from_slice(arm_home);
        if name == "dvrk-psm" {
            robot.manipulability_scale = DVRK_PSM_MANIPULABILITY_SCALE;
        }
        Ok(robot)
    }

    /// The URDF text of a built-in model (for recordings' attachments and for the `k` crate in
    /// benchmarks).
    pub fn builtin_urdf(name: &str) -> Option<&'static str> {
        match name {
            "panda" => Some(PANDA_URDF),
            "panda-wrist" => Some(PANDA_WRIST_URDF),
            "ur3-wrist" => Some(UR3_WRIST_URDF),
            "dvrk-psm" => Some(DVRK_PSM_URDF),
            _ => None,
        }
    }

    /// Loads the serial chain from the URDF's root link to `tip` (default: the single leaf link).
    /// Fixed joints are folded into the next joint's origin; `continuous` joints get position
    /// limits of +-pi; `prismatic` joints keep their URDF limits, in m and m/s (see
    /// [`JointKind`]). The home configuration is the middle of each joint's range.
    ///
    /// # Errors
    /// [`Error::Urdf`] for malformed XML, a missing tip link, a branch-free chain that cannot be
    /// found, planar/floating joints, zero axes, or inconsistent limits.
    pub fn from_urdf_str(urdf: &str, tip: Option<&str>) -> Result<Self> {
        let parsed = urdf_rs::read_from_string(urdf).map_err(|e| Error::Urdf {
            reason: e.to_string(),
        })?;
        let tip_name = match tip {
            Some(t) => t.to_owned(),
            None => {
                let leaves: Vec<&str> = parsed
                    .links
                    .iter()
                    .map(|l| l.name.as_str())
                    .filter(|l| !parsed.joints.iter().any(|j| j.parent.link == *l))
                    .collect();
                match leaves.as_slice() {
                    [one] => (*one).to_owned(),
                    [] => {
                        return Err(Error::Urdf {
                            reason: "no leaf link to use as the tip".into(),
                        });
                    }
                    many => {
                        return Err(Error::Urdf {
                            reason: format!(
                                "several leaf links ({}); choose the tip with --tip",
                                many.join(", ")
                            ),
                        });
                    }
                }
            }
        };
        if !parsed.links.iter().any(|l| l.name == tip_name) {
            return Err(Error::Urdf {
                reason: format!("tip link {tip_name:?} is not in the URDF"),
            });
        }
        // Walk from the tip to the root through each link's unique parent joint.
        let mut chain = Vec::new();
        let mut link = tip_name.clone();
        while let Some(j) = parsed.joints.iter().find(|j| j.child.link == link) {
            if chain.len() > parsed.joints.len() {
                return Err(Error::Urdf {
                    reason: "the joint graph has a cycle".into(),
                });
            }
            chain.push(j);
            link = j.parent.link.clone();
        }
        chain.reverse();

        let mut joints = Vec::new();
        let mut pending = Transform::identity();
        for j in chain {
            let origin = Transform::from_xyz_rpy(*j.origin.xyz, *j.origin.rpy);
            pending = pending * origin;
            let kind = match j.joint_type {
                urdf_rs::JointType::Fixed => continue,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    JointKind::Revolute
                }
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(Error::Urdf {
                        reason: format!(
                            "joint {:?} is {other:?}; only revolute, continuous, prismatic and fixed joints are supported",
                            j.name
                        ),
                    });
                }
            };
            let (axis, sign) = classify_axis(&j.name, *j.axis.xyz)?;
            let limits = if matches!(j.joint_type, urdf_rs::JointType::Continuous) {
                JointLimits {
                    lower: -std::f64::consts::PI,
                    upper: std::f64::consts::PI,
                    velocity: positive_or_inf(j.limit.velocity),
                    effort: positive_or_inf(j.limit.effort),
                }
            } else {
                JointLimits {
                    lower: j.limit.lower,
                    upper: j.limit.upper,
                    velocity: positive_or_inf(j.limit.velocity),
                    effort: positive_or_inf(j.limit.effort),
                }
            };
            if !(limits.lower.is_finite()
                && limits.upper.is_finite()
                && limits.lower < limits.upper)
            {
                return Err(Error::Urdf {
                    reason: format!(
                        "joint {:?} has limits [{}, {}]; lower must be below upper",
                        j.name, limits.lower, limits.upper
                    ),
                });
            }
            let origin_rot_identity =
                (pending.rotation - nalgebra::Matrix3::identity()).amax() == 0.0;
            let m = &pending.rotation;
            let origin_rot_about_x = !origin_rot_identity
                && m[(0, 0)] == 1.0
                && [m[(0, 1)], m[(0, 2)], m[(1, 0)], m[(2, 0)]] == [0.0; 4];
            joints.push(Joint {
                name: j.name.clone(),
                kind,
                origin: pending,
                origin_rot_identity,
                origin_rot_about_x,
                axis,
                sign,
                limits,
            });
            pending = Transform::identity();
        }
        if joints.is_empty() {
            return Err(Error::Urdf {
                reason: format!("no movable joint between the root and {tip_name:?}"),
            });
        }
        if joints.len() > 63 {
            return Err(Error::Urdf {
                reason: format!("{} joints; at most 63 are supported", joints.len()),
            });
        }
        let n = joints.len();
        // `n - 3` only when n >= 3 (an eager `then_some(n - 3)` underflows on shorter chains).
        let wrist_start = match joints.as_slice() {
            [.., roll, pitch, yaw]
                if WRIST_NAMES.iter().any(|names| {
                    [&roll.name, &pitch.name, &yaw.name]
                        .iter()
                        .zip(names)
                        .all(|(a, b)| a.as_str() == *b)
                }) && [roll, pitch, yaw]
                    .iter()
                    .all(|j| j.kind == JointKind::Revolute) =>
            {
                Some(n - 3)
            }
            _ => None,
        };
        let limits: Vec<JointLimits> = joints.iter().map(|j| j.limits).collect();
        let kinds: Vec<JointKind> = joints.iter().map(|j| j.kind).collect();
        Ok(Self {
            id: NEXT_MODEL_ID.fetch_add(1, Ordering::Relaxed),
            name: parsed.name,
            tip_name,
            home: limits.iter().map(JointLimits::mid).collect(),
            limits,
            kinds,
            joints,
            tip_offset: pending,
            wrist_start,
            manipulability_scale: 1.0,
        })
    }

    /// A workspace with every buffer this model's algorithms need, sized once. Nothing
    /// allocates afterwards.
    pub fn workspace(&self) -> Workspace {
        Workspace::new(self)
    }

    /// The model's name (`panda-wrist` for built-ins, the URDF robot name otherwise).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Name of the tip link (`panda_flange`, `tool_tip`, ...).
    pub fn tip_name(&self) -> &str {
        &self.tip_name
    }

    /// Number of joints (degrees of freedom).
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Joint names, base to tip.
    pub fn joint_names(&self) -> impl Iterator<Item = &str> {
        self.joints.iter().map(|j| j.name.as_str())
    }

    /// Joint limits, base to tip, each in its joint's units (see [`JointKind`]).
    pub fn limits(&self) -> &[JointLimits] {
        &self.limits
    }

    /// What each joint is, base to tip: revolute (`q` in rad) or prismatic (`q` in m).
    pub fn joint_kinds(&self) -> &[JointKind] {
        &self.kinds
    }

    /// The Euclidean distance of two joint vectors in radian-equivalents: each prismatic
    /// joint's difference divided by [`PRISMATIC_M_PER_RAD`] (see [`JointKind::per_rad`]), so a
    /// tolerance in rad means the same for every robot. Extra entries of longer slices are
    /// ignored.
    pub fn joint_distance(&self, a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .zip(&self.kinds)
            .map(|((x, y), k)| {
                let d = (x - y) / k.per_rad();
                d * d
            })
            .sum::<f64>()
            .sqrt()
    }

    /// `true` when some joint is prismatic (a joint vector then mixes rad and m).
    pub fn has_prismatic(&self) -> bool {
        self.kinds.contains(&JointKind::Prismatic)
    }

    /// A good home configuration (Franka's ready pose for the Panda; mid-range for URDFs).
    pub fn home(&self) -> &[f64] {
        &self.home
    }

    /// Index of the first instrument joint when the chain ends in a 3-DOF instrument wrist of
    /// revolute joints: `instrument_roll`, `instrument_pitch`, `instrument_yaw` (the built-in
    /// instrument) or `outer_roll`, `outer_wrist_pitch`, `outer_wrist_yaw` (the dVRK PSM's).
    pub fn wrist_start(&self) -> Option<usize> {
        self.wrist_start
    }

    /// Checks a joint vector: right length, finite, inside the position limits (inclusive).
    ///
    /// # Errors
    /// [`Error::WrongLength`], [`Error::NotFinite`] or [`Error::JointLimit`] naming the first
    /// offending joint.
    pub fn check_limits(&self, q: &[f64]) -> Result<()> {
        crate::error::check_vector("q", q, self.dof())?;
        for (joint, (&value, l)) in q.iter().zip(&self.limits).enumerate() {
            if value < l.lower || value > l.upper {
                return Err(Error::JointLimit {
                    joint,
                    value,
                    lower: l.lower,
                    upper: l.upper,
                });
            }
        }
        Ok(())
    }

    /// Checks a joint velocity vector against the velocity limits.
    ///
    /// # Errors
    /// [`Error::WrongLength`], [`Error::NotFinite`] or [`Error::VelocityLimit`].
    pub fn check_velocity(&self, dq: &[f64]) -> Result<()> {
        crate::error::check_vector("dq", dq, self.dof())?;
        for (joint, (&value, l)) in dq.iter().zip(&self.limits).enumerate() {
            if value.abs() > l.velocity {
                return Err(Error::VelocityLimit {
                    joint,
                    value,
                    limit: l.velocity,
                });
            }
        }
        Ok(())
    }
}

/// The joint names of an instrument wrist (roll, pitch, yaw) that [`Robot::wrist_start`] knows.
const WRIST_NAMES: [[&str; 3]; 2] = [
    ["instrument_roll", "instrument_pitch", "instrument_yaw"],
    ["outer_roll", "outer_wrist_pitch", "outer_wrist_yaw"],
];

fn positive_or_inf(v: f64) -> f64 {
    if v > 0.0 && v.is_finite() {
        v
    } else {
        f64::INFINITY
    }
}

fn classify_axis(name: &str, xyz: [f64; 3]) -> Result<(Axis, f64)> {
    let v = Vector3::new(xyz[0], xyz[1], xyz[2]);
    let n = v.norm();
    if !(n.is_finite() && n > 1e-12) {
        return Err(Error::Urdf {
            reason: format!("joint {name:?} has a zero or non-finite axis"),
        });
    }
    let v = v / n;
    for (i, axis) in [Axis::X, Axis::Y, Axis::Z].into_iter().enumerate() {
        if (v[i].abs() - 1.0).abs() < 1e-12 {
            return Ok((axis, v[i].signum()));
        }
    }
    Ok((Axis::General(v), 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_have_the_documented_shape() {
        let p = Robot::builtin("panda").unwrap();
        assert_eq!((p.dof(), p.tip_name()), (7, "panda_flange"));
        assert_eq!(p.wrist_start(), None);
        let pw = Robot::builtin("panda-wrist").unwrap();
        assert_eq!(
            (pw.dof(), pw.tip_name(), pw.wrist_start()),
            (10, "tool_tip", Some(7))
        );
        let ur = Robot::builtin("ur3-wrist").unwrap();
        assert_eq!((ur.dof(), ur.wrist_start()), (9, Some(6)));
        // Thesis Table 2.
        assert_eq!(pw.limits()[3].upper, -0.0698);
        assert_eq!(pw.limits()[5].lower, -0.0175);
        assert_eq!(pw.limits()[7].upper, 2.3561);
        assert_eq!(pw.limits()[4].velocity, 2.61);
        assert_eq!(pw.limits()[0].effort, 87.0);
        let psm = Robot::builtin("dvrk-psm").unwrap();
        assert_eq!(
            (psm.dof(), psm.tip_name(), psm.wrist_start()),
            (6, "tool_tip", Some(3))
        );
        assert_eq!(
            psm.joint_kinds()[..3],
            [
                JointKind::Revolute,
                JointKind::Revolute,
                JointKind::Prismatic
            ]
        );
        // sawIntuitiveResearchKit share/kinematic/PSM.json: the insertion in [0, 0.24] m.
        assert_eq!((psm.limits()[2].lower, psm.limits()[2].upper), (0.0, 0.24));
        for r in [&p, &pw, &ur, &psm] {
            r.check_limits(r.home()).unwrap();
        }
        for name in BUILTIN_ROBOTS {
            let urdf = Robot::builtin_urdf(name).unwrap();
            let from_text =
                Robot::from_urdf_str(urdf, Some(Robot::builtin(name).unwrap().tip_name()));
            assert!(from_text.is_ok(), "{name}");
        }
    }

    #[test]
    fn malformed_urdfs_give_errors_not_panics() {
        for bad in [
            "",
            "<robot",
            "<robot name=\"x\"></robot>",
            "<robot name=\"x\"><link name=\"a\"/><link name=\"b\"/><joint name=\"j\" type=\"planar\"><parent link=\"a\"/><child link=\"b\"/><limit lower=\"0\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint></robot>",
            "<robot name=\"x\"><link name=\"a\"/><link name=\"b\"/><joint name=\"j\" type=\"floating\"><parent link=\"a\"/><child link=\"b\"/></joint></robot>",
            "<robot name=\"x\"><link name=\"a\"/><link name=\"b\"/><joint name=\"j\" type=\"prismatic\"><parent link=\"a\"/><child link=\"b\"/><axis xyz=\"0 0 1\"/><limit lower=\"0.2\" upper=\"0.1\" effort=\"1\" velocity=\"1\"/></joint></robot>",
            "<robot name=\"x\"><link name=\"a\"/><link name=\"b\"/><joint name=\"j\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/><axis xyz=\"0 0 0\"/><limit lower=\"0\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint></robot>",
            "<robot name=\"x\"><link name=\"a\"/><link name=\"b\"/><joint name=\"j\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/><limit lower=\"1\" upper=\"0\" effort=\"1\" velocity=\"1\"/></joint></robot>",
        ] {
            assert!(
                matches!(Robot::from_urdf_str(bad, None), Err(Error::Urdf { .. })),
                "{bad}"
            );
        }
        assert!(matches!(
            Robot::from_urdf_str(PANDA_URDF, Some("nope")),
            Err(Error::Urdf { .. })
        ));
        assert!(matches!(
            Robot::builtin("kuka"),
            Err(Error::UnknownRobot { .. })
        ));
    }

    #[test]
    fn limit_checks_name_the_joint() {
        let r = Robot::builtin("panda").unwrap();
        let mut q = r.home().to_vec();
        q[3] = 0.0; // joint 4's upper limit is -0.0698
        assert!(matches!(
            r.check_limits(&q),
            Err(Error::JointLimit { joint: 3, .. })
        ));
        q[3] = f64::NAN;
        assert!(matches!(
            r.check_limits(&q),
            Err(Error::NotFinite { index: 3, .. })
        ));
        assert!(matches!(
            r.check_limits(&q[..6]),
            Err(Error::WrongLength { .. })
        ));
        let mut dq = vec![0.0; 7];
        dq[6] = -2.7;
        assert!(matches!(
            r.check_velocity(&dq),
            Err(Error::VelocityLimit { joint: 6, .. })
        ));
    }
}
