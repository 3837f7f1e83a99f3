//! Needle geometry of a stitch in the world frame, after Jackson & Cavusoglu (ICRA 2013):
//! the semicircular needle is rotated about its own centre, which sits above the midpoint of
//! insertion and exit, so the tip enters at the insertion point and leaves at the exit point
//! along the needle's own circle (no tissue is torn by lateral motion).

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::plan::{Grasp, Plan};
use suture_kinematics::Transform;

/// Where the needle goes for one stitch.
///
/// The *bite frame* has its origin at the needle centre `C = (I + E) / 2 + h n` (`h =
/// sqrt(r^2 - (d/2)^2)` for a bite `d = |E - I|`), x the bite direction `(E - I) / d`, y the
/// tissue normal `n` (world z) and z = x cross y, the axis the needle turns about. The needle at
/// body rotation `theta` is `world_from_bite * Rz(theta)`; its tip (body angle pi) is then at
/// angle `pi + theta` in the bite frame: at the insertion point for `theta = alpha = atan2(h,
/// d/2)` and at the exit point for `theta = pi - alpha`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StitchGeometry {
    /// Insertion point on the tissue surface (world, m).
    pub insertion_m: Point3<f64>,
    /// Exit point on the tissue surface (world, m).
    pub exit_m: Point3<f64>,
    /// `world_from_bite` (see the type docs).
    pub world_from_bite: Isometry3<f64>,
    /// Needle radius (m).
    pub radius_m: f64,
    /// Body rotation with the tip at the insertion point (rad).
    pub enter_rad: f64,
    /// Body rotation with the tip at the exit point (rad).
    pub exit_rad: f64,
}

impl StitchGeometry {
    /// The geometry of a stitch given in image cm. `None` when the bite is zero, not finite, or
    /// wider than the needle's diameter.
    pub fn new(plan: &Plan, insertion_cm: [f64; 2], exit_cm: [f64; 2]) -> Option<Self> {
        let i = plan.calibration.image_to_world(insertion_cm);
        let e = plan.calibration.image_to_world(exit_cm);
        let r = plan.needle.radius_m;
        let d = (e - i).norm();
        if !(d.is_finite() && d > 0.0 && d <= 2.0 * r) {
            return None;
        }
        let x = (e - i) / d;
        let y = Vector3::z();
        let z = x.cross(&y);
        let h = (r * r - d * d / 4.0).max(0.0).sqrt();
        let c = nalgebra::center(&i, &e) + y * h;
        let rot = Rotation3::from_basis_unchecked(&[x, y, z]);
        let alpha = h.atan2(d / 2.0);
        Some(Self {
            insertion_m: i,
            exit_m: e,
            world_from_bite: Isometry3::from_parts(
                Translation3::from(c.coords),
                UnitQuaternion::from_rotation_matrix(&rot),
            ),
            radius_m: r,
            enter_rad: alpha,
            exit_rad: std::f64::consts::PI - alpha,
        })
    }

    /// `world_from_needle` at body rotation `theta`.
    pub fn world_from_needle(&self, theta: f64) -> Isometry3<f64> {
        self.world_from_bite * Isometry3::rotation(Vector3::z() * theta)
    }

    /// A point of the needle wire (body angle `phi`, 0 tail .. pi tip) at body rotation `theta`.
    pub fn wire_point(&self, theta: f64, phi: f64) -> Point3<f64> {
        self.world_from_needle(theta)
            * Point3::new(self.radius_m * phi.cos(), self.radius_m * phi.sin(), 0.0)
    }
}

/// `needle_from_grasp`: the jaw frame on the wire (see [`Grasp`]).
pub fn needle_from_grasp(radius_m: f64, grasp: &Grasp) -> Isometry3<f64> {
    let (s, c) = grasp.angle_rad.sin_cos();
    let radial = Vector3::new(c, s, 0.0);
    let tangent = Vector3::new(-s, c, 0.0);
    let (st, ct) = grasp.tilt_rad.sin_cos();
    let z = -radial * ct + Vector3::z() * st;
    let y = tangent;
    let x = y.cross(&z);
    Isometry3::from_parts(
        Translation3::from(radial * radius_m),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[x, y, z])),
    )
}

/// An isometry as the kinematics crate's transform.
pub fn to_transform(iso: &Isometry3<f64>) -> Transform {
    Transform::from_parts(
        *iso.rotation.to_rotation_matrix().matrix(),
        iso.translation.vector,
    )
}

/// The kinematics crate's transform as an isometry (its rotation as a unit quaternion).
pub fn to_isometry(t: &Transform) -> Isometry3<f64> {
    // The rotation is already orthonormal (a product of rotations): converted directly.
    // `Rotation3::from_matrix` re-extracts it by an iteration from the identity that can stop
    // at a wrong rotation for one near a half turn from it (measured: a receiver's jaw at its
    // knot post pose, pointing down, came back pointing up, and every learned knot's receiver
    // was refused for "missing its post pose by 180 degrees").
    let rot = Rotation3::from_matrix_unchecked(t.rotation);
    Isometry3::from_parts(
        Translation3::from(t.translation),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tip rotation of a receiver at its knot post pose (joints from a held-out plan's run)
    /// comes through the conversion as the matrix it is (compared column by column): through
    /// `Rotation3::from_matrix`'s iteration it came back pointing up, 180 degrees off.
    #[test]
    fn a_tip_rotation_near_a_half_turn_survives_the_conversion() {
        let robot = suture_kinematics::Robot::builtin("panda-wrist").unwrap();
        let mut ws = robot.workspace();
        let q = [
            -0.7439831706636386,
            -1.0158889498993864,
            -0.12037910861943868,
            -2.5949618888101154,
            0.34333641394611936,
            1.456352003487539,
            1.9292992309391914,
            1.1442992305646607,
            -0.09455905954246832,
            0.4530852252805905,
        ];
        let mut cases = vec![*robot.forward(&q, &mut ws).unwrap()];
        for axis in [
            Vector3::x(),
            Vector3::new(0.3, -0.8, 0.52) / 0.3f64.hypot(0.8).hypot(0.52),
        ] {
            for angle in [std::f64::consts::PI, 3.1, 1.0] {
                let m = suture_kinematics::exp_so3(&(axis * angle));
                cases.push(Transform::from_parts(m, Vector3::new(0.1, 0.2, 0.3)));
            }
        }
        for t in cases {
            let iso = to_isometry(&t);
            for i in 0..3 {
                let e = Vector3::ith(i, 1.0);
                let (got, want) = (iso.rotation * e, t.rotation * e);
                assert!(
                    (got - want).norm() < 1e-9,
                    "{}: {got:?} not {want:?}",
                    t.rotation
                );
            }
        }
    }

    #[test]
    fn needle_passes_through_insertion_and_exit() {
        let plan = Plan::default_plan();
        let s = plan.stitches[4];
        let g = StitchGeometry::new(&plan, s.insertion_cm, s.exit_cm).unwrap();
        let pi = std::f64::consts::PI;
        // The tip (body angle pi) sits on the insertion point at enter_rad, on the exit at exit_rad.
        assert!((g.wire_point(g.enter_rad, pi) - g.insertion_m).norm() < 1e-12);
        assert!((g.wire_point(g.exit_rad, pi) - g.exit_m).norm() < 1e-12);
        // Halfway the tip is at its deepest: r - h below the surface, straight under the centre.
        let mid = g.wire_point((g.enter_rad + g.exit_rad) / 2.0, pi);
        let h = (0.0085f64.powi(2) - 0.005f64.powi(2)).sqrt();
        assert!((mid.z - (plan.calibration.surface_z_m() - (0.0085 - h))).abs() < 1e-12);
        assert!((mid.xy() - nalgebra::center(&g.insertion_m, &g.exit_m).xy()).norm() < 1e-12);
        // Every wire point keeps the radius from the centre while turning.
        let c = g.world_from_bite.translation.vector;
        for k in 0..10 {
            let p = g.wire_point(k as f64 * 0.3, 0.1 * k as f64);
            assert!(((p.coords - c).norm() - 0.0085).abs() < 1e-12);
        }
    }

    #[test]
    fn grasp_frame_holds_the_wire_across_the_jaws() {
        for (angle, tilt) in [(0.5, 0.0), (2.8, 1.2), (1.0, -0.7)] {
            let g = Grasp {
                angle_rad: angle,
                tilt_rad: tilt,
            };
            let f = needle_from_grasp(0.01, &g);
            let p = f.translation.vector;
            assert!((p - Vector3::new(angle.cos(), angle.sin(), 0.0) * 0.01).norm() < 1e-15);
            let r = f.rotation.to_rotation_matrix();
            let tangent = Vector3::new(-angle.sin(), angle.cos(), 0.0);
            // Jaw y is the wire tangent, jaw z is perpendicular to it.
            assert!((r.matrix().column(1) - tangent).norm() < 1e-12);
            assert!(r.matrix().column(2).dot(&tangent).abs() < 1e-12);
            assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
        }
        // Tilt 0 points the jaw at the needle centre.
        let f = needle_from_grasp(
            0.01,
            &Grasp {
                angle_rad: 0.3,
                tilt_rad: 0.0,
            },
        );
        let z = f.rotation * Vector3::z();
        assert!((z + f.translation.vector / 0.01).norm() < 1e-12);
    }
}
