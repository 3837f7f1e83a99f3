//! Task frames: where a task-space model's poses are expressed, so that one learned motion
//! serves every stitch (and every base pose) of a plan.
//!
//! A demonstration of an insert in the world frame depends on where the stitch is; the same
//! insert in the *stitch frame* is (nearly) one motion, parameterised by the bite. Models in
//! `space: "task"` (`suture-lfd/2`) predict the instrument tip pose in the frame of their
//! primitive ([`TaskFrame::of`]), and the server maps it to joints with the arm's IK at run time.

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::plan::{Arm, Plan};
use crate::task::PrimitiveKind;

/// The frame of a primitive's task-space motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TaskFrame {
    /// Origin at the insertion point on the tissue surface, x toward the exit point (on the
    /// surface), z the tissue normal (world up), y = z x x. Insert, localise tip, pull out,
    /// handover (its meeting pose is fixed in this frame: the needle as the insert left it,
    /// raised) and the knot.
    Stitch,
    /// The needle on its stand (`needle.stand`, `world_from_needle`): the approach and the grasp
    /// end where the needle is, wherever the stand was put.
    Needle,
}

impl TaskFrame {
    /// The frame of `kind`'s motion.
    pub fn of(kind: PrimitiveKind) -> Self {
        match kind {
            PrimitiveKind::Approach | PrimitiveKind::Grasp => TaskFrame::Needle,
            PrimitiveKind::Insert
            | PrimitiveKind::LocalizeTip
            | PrimitiveKind::PullOut
            | PrimitiveKind::Handover
            | PrimitiveKind::Knot => TaskFrame::Stitch,
        }
    }

    /// The name used in manifests (`stitch`, `needle`).
    pub fn as_str(self) -> &'static str {
        match self {
            TaskFrame::Stitch => "stitch",
            TaskFrame::Needle => "needle",
        }
    }

    /// Parses [`TaskFrame::as_str`].
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "stitch" => Some(TaskFrame::Stitch),
            "needle" => Some(TaskFrame::Needle),
            _ => None,
        }
    }

    /// `world_from_frame` for stitch `stitch` of `plan`; `None` for a stitch that does not
    /// exist or has a zero bite (no direction).
    pub fn world_from_frame(self, plan: &Plan, stitch: usize) -> Option<Isometry3<f64>> {
        match self {
            TaskFrame::Needle => Some(plan.needle.stand.to_isometry()),
            TaskFrame::Stitch => {
                let s = plan.stitches.get(stitch)?;
                let i = plan.to_world(s.insertion_cm);
                let e = plan.to_world(s.exit_cm);
                let z = Vector3::z();
                let along = e - i;
                let x = along - z * along.dot(&z);
                let d = x.norm();
                if !(d.is_finite() && d > 1e-9) {
                    return None;
                }
                let x = x / d;
                let y = z.cross(&x);
                let rot = Rotation3::from_basis_unchecked(&[x, y, z]);
                Some(Isometry3::from_parts(
                    Translation3::from(i.coords),
                    UnitQuaternion::from_rotation_matrix(&rot),
                ))
            }
        }
    }

    /// `base_from_frame` of `arm`: the frame seen from the arm's base, where the arm's IK maps a
    /// task-space model's poses to joints.
    pub fn base_from_frame(self, plan: &Plan, stitch: usize, arm: Arm) -> Option<Isometry3<f64>> {
        let world_from_base = plan.cell.base(arm).to_isometry();
        Some(world_from_base.inverse() * self.world_from_frame(plan, stitch)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stitch frame puts the insertion point at its origin and the exit point on its x axis,
    /// with z up; the needle frame is the stand; an arm's view of it composes with its base.
    #[test]
    fn the_stitch_frame_has_the_insertion_at_its_origin_and_the_exit_on_x() {
        let plan = Plan::default_plan();
        for (k, s) in plan.stitches.iter().enumerate() {
            let f = TaskFrame::Stitch.world_from_frame(&plan, k).unwrap();
            let i = f.inverse() * plan.to_world(s.insertion_cm);
            let e = f.inverse() * plan.to_world(s.exit_cm);
            assert!(i.coords.norm() < 1e-12);
            assert!(e.y.abs() < 1e-12 && e.z.abs() < 1e-12, "{e}");
            let bite_m = s.bite_cm() / 100.0;
            assert!((e.x - bite_m).abs() < 1e-9, "{} vs {bite_m}", e.x);
            assert!((f.rotation * Vector3::z() - Vector3::z()).norm() < 1e-12);
        }
        let n = TaskFrame::Needle.world_from_frame(&plan, 0).unwrap();
        assert_eq!(n, plan.needle.stand.to_isometry());
        let b = TaskFrame::Stitch
            .base_from_frame(&plan, 2, Arm::Secondary)
            .unwrap();
        let w = plan.cell.secondary_base.to_isometry() * b;
        let direct = TaskFrame::Stitch.world_from_frame(&plan, 2).unwrap();
        assert!((w.to_homogeneous() - direct.to_homogeneous()).norm() < 1e-12);
        assert!(TaskFrame::Stitch.world_from_frame(&plan, 99).is_none());
        for kind in PrimitiveKind::ALL {
            let f = TaskFrame::of(kind);
            assert_eq!(TaskFrame::parse(f.as_str()), Some(f));
        }
    }
}
