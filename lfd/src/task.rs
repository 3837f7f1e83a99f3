//! Task space: a model's output as the instrument tip pose in a task frame.
//!
//! A joint-space demonstration of an insert depends on where the stitch lies relative to the
//! arm's base; the same insert seen from the stitch frame (origin at the insertion point, x
//! toward the exit, z the tissue normal) is nearly one motion for every stitch, parameterised by
//! the bite. Task-space models ([`crate::Space::Task`]) learn and predict that motion; the
//! server maps each predicted pose to joints with the arm's IK at run time (manipulability-
//! maximising nullspace, from the arm's joints), so the model serves any stitch, any base pose
//! and any robot whose tip can reach it.
//!
//! A pose is 9 channels ([`TASK_CHANNELS`]): the position (m) and the first two columns of the
//! rotation matrix (the tip's x and y axes in the frame). Unlike Euler angles, a quaternion (sign)
//! or a rotation vector (at pi), this is continuous over all rotations, so a regression over
//! demonstrations never averages across a wrap (Zhou et al., CVPR 2019); the rotation comes back
//! by Gram-Schmidt ([`features_to_pose`]).

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use suture_kinematics::Transform;

use crate::{ConditionField, Dataset, Demo, Error, Result, Space};

/// The output channels of a task-space model, in order.
pub const TASK_CHANNELS: [&str; 9] = [
    "x", "y", "z", "r_xx", "r_xy", "r_xz", "r_yx", "r_yy", "r_yz",
];

/// Number of output channels of a task-space model.
pub const TASK_DOF: usize = TASK_CHANNELS.len();

/// The task frames a manifest may name (the planner's `TaskFrame`): `stitch` (origin at the
/// insertion point, x toward the exit, z the tissue normal) and `needle` (the needle on its
/// stand).
pub const TASK_FRAMES: [&str; 2] = ["stitch", "needle"];

/// The condition of a task-space model: the bite (insertion to exit distance, m). Where the
/// stitch is, and where the arm stands, is the frame's business, not the model's.
pub const TASK_CONDITION: [&str; 1] = ["bite_m"];

/// The condition fields (`cond_frame_*`, written by the server into every segment's condition)
/// that carry the task frame in the frame the recorded tip poses are in (the cell's world:
/// `world_from_frame`): position then quaternion `x y z w`. They are not model inputs.
pub const FRAME_FIELDS: [&str; 7] = [
    "frame_x", "frame_y", "frame_z", "frame_qx", "frame_qy", "frame_qz", "frame_qw",
];

/// The 9 channels of `frame_from_tip`.
pub fn pose_to_features(p: &Transform) -> [f64; TASK_DOF] {
    let (t, r) = (&p.translation, &p.rotation);
    [
        t.x,
        t.y,
        t.z,
        r[(0, 0)],
        r[(1, 0)],
        r[(2, 0)],
        r[(0, 1)],
        r[(1, 1)],
        r[(2, 1)],
    ]
}

/// The pose of 9 channels: the rotation's x axis is the first column normalised, its y axis the
/// second made orthogonal to it (Gram-Schmidt), z their cross product.
///
/// # Errors
/// [`Error::NonFinite`] for a non-finite channel or columns that are (nearly) zero or parallel:
/// such an output names no rotation, and is refused rather than guessed.
pub fn features_to_pose(f: &[f64]) -> Result<Transform> {
    if f.len() != TASK_DOF {
        return Err(Error::WrongLength {
            what: "task-space pose",
            expected: TASK_DOF,
            actual: f.len(),
        });
    }
    if let Some(i) = f.iter().position(|x| !x.is_finite()) {
        return Err(Error::NonFinite {
            what: "task-space pose",
            index: i,
        });
    }
    let a = Vector3::new(f[3], f[4], f[5]);
    let b = Vector3::new(f[6], f[7], f[8]);
    let na = a.norm();
    if na < 1e-6 {
        return Err(Error::NonFinite {
            what: "task-space rotation (x axis of zero length)",
            index: 3,
        });
    }
    let x = a / na;
    let b = b - x * x.dot(&b);
    let nb = b.norm();
    if nb < 1e-6 {
        return Err(Error::NonFinite {
            what: "task-space rotation (y axis parallel to x)",
            index: 6,
        });
    }
    let y = b / nb;
    let z = x.cross(&y);
    Ok(Transform::from_parts(
        Matrix3::from_columns(&[x, y, z]),
        Vector3::new(f[0], f[1], f[2]),
    ))
}

/// `[x y z qx qy qz qw]` (the export's pose layout) as a transform.
fn pose7(p: &[f64]) -> Option<Transform> {
    if p.len() != 7 || p.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let q = Quaternion::new(p[6], p[3], p[4], p[5]);
    if q.norm() < 1e-9 {
        return None;
    }
    let r = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    Some(Transform::from_parts(
        *r.matrix(),
        Vector3::new(p[0], p[1], p[2]),
    ))
}

impl Dataset {
    /// The same demonstrations in task space: each frame's tip pose (`tip_*`, the recording's
    /// world frame) in the segment's task frame (`cond_frame_*`: `world_from_frame`), as
    /// [`TASK_CHANNELS`], with
    /// the condition reduced to [`TASK_CONDITION`] and the manifest's `frame` set to `frame`.
    ///
    /// # Errors
    /// [`Error::Dataset`] when the export lacks the tip pose or the frame (recorded before
    /// task frames existed: re-export from recordings made by this version), or the bite, or
    /// `frame` is not one of [`TASK_FRAMES`].
    pub fn to_task_space(&self, frame: &str) -> Result<Dataset> {
        if !TASK_FRAMES.contains(&frame) {
            return Err(Error::Dataset(format!(
                "task frame {frame:?} is not one of {TASK_FRAMES:?}"
            )));
        }
        if self.space == Space::Task {
            return Ok(self.clone());
        }
        let keep: Vec<usize> = TASK_CONDITION
            .iter()
            .map(|name| {
                self.condition
                    .iter()
                    .position(|f| f.name == *name)
                    .ok_or_else(|| {
                        Error::Dataset(format!(
                            "{}/{}: no cond_{name} column (exported before task-space \
                             training existed?)",
                            self.primitive, self.arm
                        ))
                    })
            })
            .collect::<Result<_>>()?;
        let mut demos = Vec::with_capacity(self.demos.len());
        for d in &self.demos {
            let why = |what: &str| {
                Error::Dataset(format!(
                    "{}/{} episode {}: {what}; task-space training needs the tip pose and the \
                     segment's task frame (recordings made by this version have both)",
                    self.primitive, self.arm, d.episode
                ))
            };
            let world_from_frame = d
                .frame
                .as_ref()
                .and_then(|f| pose7(f))
                .ok_or_else(|| why("no cond_frame_* fields"))?;
            let (Some(pos), Some(rot)) = (&d.tip, &d.tip_rot) else {
                return Err(why("no tip_x..tip_qw columns"));
            };
            let frame_from_world = world_from_frame.inverse();
            let mut q = Vec::with_capacity(d.len() * TASK_DOF);
            for (p, r) in pos.chunks_exact(3).zip(rot.chunks_exact(4)) {
                let tip = pose7(&[p[0], p[1], p[2], r[0], r[1], r[2], r[3]])
                    .ok_or_else(|| why("a non-finite or zero tip quaternion"))?;
                q.extend_from_slice(&pose_to_features(&(frame_from_world * tip)));
            }
            demos.push(Demo {
                q,
                condition: keep.iter().map(|&i| d.condition[i]).collect(),
                ..d.clone()
            });
        }
        Ok(Dataset {
            dof: TASK_DOF,
            joint_names: TASK_CHANNELS.map(str::to_owned).to_vec(),
            condition: keep.iter().map(|&i| self.condition[i].clone()).collect(),
            demos,
            space: Space::Task,
            frame: Some(frame.to_owned()),
            ..self.clone()
        })
    }
}

/// Condition fields of [`TASK_CONDITION`] (for building datasets by hand).
pub fn task_condition_fields() -> Vec<ConditionField> {
    TASK_CONDITION
        .iter()
        .map(|n| ConditionField {
            name: (*n).to_owned(),
            unit: crate::unit_for(n).to_owned(),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use suture_kinematics::exp_so3;

    /// Features of a pose come back to the same pose (rotation to 1e-12), for rotations near
    /// the identity and past pi, where a rotation vector would wrap.
    #[test]
    fn task_features_round_trip_every_rotation() {
        for k in 0..200 {
            let a = f64::from(k) * 0.37;
            let axis = Vector3::new(a.sin(), (1.3 * a).cos(), 0.4 + (0.7 * a).sin());
            let angle = (f64::from(k) / 200.0) * 2.0 * std::f64::consts::PI;
            let r = exp_so3(&(axis / axis.norm() * angle));
            let p = Transform::from_parts(r, Vector3::new(0.01 * a, -0.02, 0.3));
            let back = features_to_pose(&pose_to_features(&p)).unwrap();
            assert!((back.rotation - p.rotation).norm() < 1e-12, "k {k}");
            assert!((back.translation - p.translation).norm() < 1e-15);
        }
        // A slightly perturbed output still names a rotation (orthonormalised).
        let mut f = pose_to_features(&Transform::identity());
        f[4] = 0.05;
        f[8] = 0.02;
        let r = features_to_pose(&f).unwrap().rotation;
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        // Degenerate outputs are refused with the reason.
        let mut zero = f;
        zero[3..6].fill(0.0);
        assert!(features_to_pose(&zero).is_err());
        let mut parallel = f;
        parallel[6..9].copy_from_slice(&[f[3], f[4], f[5]]);
        assert!(features_to_pose(&parallel).is_err());
        let mut nan = f;
        nan[0] = f64::NAN;
        assert!(features_to_pose(&nan).is_err());
        assert!(features_to_pose(&f[..8]).is_err());
    }
}
