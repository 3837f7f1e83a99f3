//! Prismatic joints: a small URDF mixing revolute and prismatic joints (FK against a product of
//! transforms written out here, the Jacobian, Hessian and manipulability gradient against
//! central finite differences, a velocity-IK step that needs the slide, limits in metres, a
//! collision capsule carried by the slide) and the built-in `dvrk-psm` against the dVRK's own
//! modified DH table.

use nalgebra::{Matrix4, Rotation3, Unit, Vector3};
use suture_kinematics::{
    ActiveSet, Arm, ArmBodies, Attachment, CellCollision, Error, HapticCost, JointKind, Obstacle,
    PRISMATIC_M_PER_RAD, PositionIk, Robot, Transform, VelocityIk, pose_error,
};

use crate::testutil::{H, Rng, check_hessian, check_jacobian, random_q};

/// Revolute z, prismatic x, (a fixed joint), revolute y, prismatic -y (a negative axis),
/// revolute about a general axis, prismatic along a general axis, and a tip offset.
const RP_URDF: &str = r#"<?xml version="1.0"?>
<robot name="rp-test">
  <link name="l0"/><link name="l1"/><link name="l2"/><link name="l2f"/><link name="l3"/>
  <link name="l4"/><link name="l5"/><link name="l6"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="l0"/><child link="l1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" velocity="2" effort="10"/></joint>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.1 0 0.05" rpy="0.3 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.1" upper="0.2" velocity="0.5" effort="100"/></joint>
  <joint name="j2_fixed" type="fixed"><parent link="l2"/><child link="l2f"/>
    <origin xyz="0 0 0.02" rpy="0 0.1 0"/></joint>
  <joint name="j3" type="revolute"><parent link="l2f"/><child link="l3"/>
    <origin xyz="0 0.05 0.2" rpy="0 0 0.4"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" velocity="2" effort="10"/></joint>
  <joint name="j4" type="prismatic"><parent link="l3"/><child link="l4"/>
    <origin xyz="0.02 0 0.1" rpy="0.1 0.2 0.3"/><axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.15" velocity="0.3" effort="100"/></joint>
  <joint name="j5" type="revolute"><parent link="l4"/><child link="l5"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/><axis xyz="1 1 0"/>
    <limit lower="-2.5" upper="2.5" velocity="2" effort="10"/></joint>
  <joint name="j6" type="prismatic"><parent link="l5"/><child link="l6"/>
    <origin xyz="0 0.03 0" rpy="0 0 0"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-0.05" upper="0.05" velocity="0.2" effort="100"/></joint>
  <joint name="tip_joint" type="fixed"><parent link="l6"/><child link="tip"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/></joint>
</robot>"#;

fn rp() -> Robot {
    Robot::from_urdf_str(RP_URDF, None).unwrap()
}

/// URDF origin: `Trans(xyz) * Rz(y) Ry(p) Rx(r)`.
fn origin(xyz: [f64; 3], rpy: [f64; 3]) -> Matrix4<f64> {
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), rpy[2])
        * Rotation3::from_axis_angle(&Vector3::y_axis(), rpy[1])
        * Rotation3::from_axis_angle(&Vector3::x_axis(), rpy[0]);
    Matrix4::new_translation(&Vector3::from(xyz)) * r.to_homogeneous()
}

fn rot(axis: [f64; 3], q: f64) -> Matrix4<f64> {
    Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), q).to_homogeneous()
}

fn slide(axis: [f64; 3], q: f64) -> Matrix4<f64> {
    let axis = Vector3::from(axis);
    Matrix4::new_translation(&(axis / axis.norm() * q))
}

/// The joint frames (after each joint's motion) and the tip of `RP_URDF`, multiplied out here.
fn rp_by_hand(q: &[f64]) -> (Vec<Matrix4<f64>>, Matrix4<f64>) {
    let mut frames = Vec::new();
    let mut t = origin([0.0, 0.0, 0.3], [0.0; 3]) * rot([0.0, 0.0, 1.0], q[0]);
    frames.push(t);
    t *= origin([0.1, 0.0, 0.05], [0.3, 0.0, 0.0]) * slide([1.0, 0.0, 0.0], q[1]);
    frames.push(t);
    t = t
        * origin([0.0, 0.0, 0.02], [0.0, 0.1, 0.0])
        * origin([0.0, 0.05, 0.2], [0.0, 0.0, 0.4])
        * rot([0.0, 1.0, 0.0], q[2]);
    frames.push(t);
    t *= origin([0.02, 0.0, 0.1], [0.1, 0.2, 0.3]) * slide([0.0, -1.0, 0.0], q[3]);
    frames.push(t);
    t *= origin([0.0, 0.0, 0.15], [0.0; 3]) * rot([1.0, 1.0, 0.0], q[4]);
    frames.push(t);
    t *= origin([0.0, 0.03, 0.0], [0.0; 3]) * slide([0.6, 0.0, 0.8], q[5]);
    frames.push(t);
    let tip = t * origin([0.0, 0.0, 0.05], [0.0; 3]);
    (frames, tip)
}

fn as_matrix(t: &Transform) -> Matrix4<f64> {
    Matrix4::from_row_slice(&t.to_row_major_4x4())
}

fn point(m: &Matrix4<f64>, p: [f64; 3]) -> Vector3<f64> {
    (m * Vector3::from(p).push(1.0)).xyz()
}

#[test]
fn prismatic_joints_parse_with_their_kind_and_metre_limits() {
    let robot = rp();
    use JointKind::{Prismatic as P, Revolute as R};
    assert_eq!(robot.joint_kinds(), &[R, P, R, P, R, P]);
    assert!(robot.has_prismatic());
    assert!(!Robot::builtin("panda-wrist").unwrap().has_prismatic());
    let l = robot.limits()[3];
    assert_eq!(
        (l.lower, l.upper, l.velocity, l.effort),
        (0.0, 0.15, 0.3, 100.0)
    );
    // The mid-range home of a URDF is inside the metre limits too.
    robot.check_limits(robot.home()).unwrap();
    assert!((robot.home()[1] - 0.05).abs() < 1e-15);
}

#[test]
fn fk_of_a_revolute_prismatic_chain_is_the_product_of_its_transforms() {
    let robot = rp();
    let mut ws = robot.workspace();
    let mut rng = Rng(21);
    for _ in 0..200 {
        let q = random_q(&robot, &mut rng, 0.0);
        let tip = *robot.forward(&q, &mut ws).unwrap();
        let (frames, want) = rp_by_hand(&q);
        assert!((as_matrix(&tip) - want).amax() < 1e-14, "tip at {q:?}");
        for (k, (got, want)) in ws.joint_frames().iter().zip(&frames).enumerate() {
            assert!((as_matrix(got) - want).amax() < 1e-14, "frame {k} at {q:?}");
        }
    }
    // A slide moves its frame's origin by q along the joint axis (here the negative y of j4's
    // frame before the slide) and nothing else.
    let mut q = robot.home().to_vec();
    robot.forward(&q, &mut ws).unwrap();
    let before = ws.joint_frames()[3];
    q[3] += 0.01;
    robot.forward(&q, &mut ws).unwrap();
    let after = ws.joint_frames()[3];
    let axis = before.rotation * Vector3::new(0.0, -1.0, 0.0);
    assert!((after.translation - before.translation - 0.01 * axis).amax() < 1e-15);
    assert_eq!(after.rotation, before.rotation);
}

#[test]
fn jacobian_with_prismatic_columns_matches_finite_differences_of_fk() {
    check_jacobian(&rp(), 22, 100, 1e-3, 1e-7);
    check_jacobian(&Robot::builtin("dvrk-psm").unwrap(), 23, 100, 1e-3, 1e-7);
}

#[test]
fn hessian_with_prismatic_joints_matches_finite_differences_of_the_jacobian() {
    check_hessian(&rp(), 24, 50, 1e-3, 1e-7);
    check_hessian(&Robot::builtin("dvrk-psm").unwrap(), 25, 50, 1e-3, 1e-7);
}

fn check_mu_gradient(robot: &Robot, sets: &[ActiveSet], seed: u64) {
    let n = robot.dof();
    let mut ws = robot.workspace();
    let mut rng = Rng(seed);
    for _ in 0..30 {
        let q = random_q(robot, &mut rng, 1e-3);
        for &set in sets {
            let mut g = vec![0.0; n];
            let mu = robot
                .manipulability_gradient(&q, set, &mut ws, &mut g)
                .unwrap();
            assert!(mu > 0.0);
            for i in 0..n {
                let (mut qp, mut qm) = (q.clone(), q.clone());
                qp[i] += H;
                qm[i] -= H;
                let fd = (robot.manipulability_of(&qp, set, &mut ws).unwrap()
                    - robot.manipulability_of(&qm, set, &mut ws).unwrap())
                    / (2.0 * H);
                assert!(
                    (fd - g[i]).abs() < 1e-7 * (1.0 + fd.abs()),
                    "{} dmu/dq{i}: {} vs {fd} (set {:b})",
                    robot.name(),
                    g[i],
                    set.bits()
                );
            }
        }
    }
}

#[test]
fn manipulability_gradient_with_prismatic_joints_matches_finite_differences() {
    // Six joints for a 6 x n Jacobian: only the whole set has mu > 0.
    check_mu_gradient(&rp(), &[ActiveSet::all(6)], 26);
    let psm = Robot::builtin("dvrk-psm").unwrap();
    check_mu_gradient(&psm, &[ActiveSet::all(6)], 27);
}

/// Velocity IK steps (zero twist, the FK correction (17)-(19) only) from `q0` onto the pose of
/// `q_goal`; returns the joints reached.
fn follow_to(robot: &Robot, q0: &[f64], q_goal: &[f64], dt_s: f64) -> Vec<f64> {
    let mut ws = robot.workspace();
    let target = *robot.forward(q_goal, &mut ws).unwrap();
    let ik = VelocityIk::conventional();
    let mut q = q0.to_vec();
    for _ in 0..150 {
        ik.step(robot, &mut ws, &mut q, &[0.0; 6], &target, dt_s)
            .unwrap();
    }
    let e = pose_error(&target, robot.forward(&q, &mut ws).unwrap());
    assert!(e.iter().all(|x| x.abs() < 1e-9), "{e:?}");
    q
}

#[test]
fn velocity_ik_reaches_a_pose_that_needs_the_prismatic_joint() {
    // A pose 4 cm further along j2's slide, everything else the same: six joints for six pose
    // coordinates, so the IK has to move the slide (and only it).
    let robot = rp();
    let q0 = robot.home().to_vec();
    let mut goal = q0.clone();
    goal[1] += 0.04;
    let q = follow_to(&robot, &q0, &goal, 0.05);
    for (i, (a, b)) in q.iter().zip(&goal).enumerate() {
        assert!((a - b).abs() < 1e-7, "joint {i}: {a} vs {b}");
    }
    // The PSM's tip 3 cm deeper along the shaft: the insertion goes from 0.12 to 0.15 m.
    let psm = Robot::builtin("dvrk-psm").unwrap();
    let q0 = psm.home().to_vec();
    let mut goal = q0.clone();
    goal[2] = 0.15;
    let q = follow_to(&psm, &q0, &goal, 0.05);
    for (i, (a, b)) in q.iter().zip(&goal).enumerate() {
        assert!((a - b).abs() < 1e-7, "psm joint {i}: {a} vs {b}");
    }
    // Position IK from home finds it too, inside the metre limits.
    let mut ws = psm.workspace();
    let target = *psm.forward(&goal, &mut ws).unwrap();
    let mut out = vec![0.0; 6];
    PositionIk::default()
        .solve(&psm, &mut ws, &target, &q0, &mut out)
        .unwrap();
    assert!((out[2] - 0.15).abs() < 1e-6, "{out:?}");
    psm.check_limits(&out).unwrap();
}

#[test]
fn prismatic_limits_are_checked_in_metres() {
    let psm = Robot::builtin("dvrk-psm").unwrap();
    let mut q = psm.home().to_vec();
    q[2] = 0.2401; // the insertion's upper limit is 0.24 m
    assert!(matches!(
        psm.check_limits(&q),
        Err(Error::JointLimit { joint: 2, upper, .. }) if upper == 0.24
    ));
    q[2] = -0.001;
    assert!(matches!(
        psm.check_limits(&q),
        Err(Error::JointLimit { joint: 2, lower, .. }) if lower == 0.0
    ));
    q[2] = 0.24;
    psm.check_limits(&q).unwrap();
    let mut dq = vec![0.0; 6];
    dq[2] = 0.21; // 0.2 m/s
    assert!(matches!(
        psm.check_velocity(&dq),
        Err(Error::VelocityLimit { joint: 2, .. })
    ));
    // A velocity-IK step that would slide past the limit is refused, not clamped.
    let mut ws = psm.workspace();
    let mut q = psm.home().to_vec();
    q[2] = 0.2399;
    let before = q.clone();
    let target = *psm.forward(&q, &mut ws).unwrap();
    psm.jacobian(&q, &mut ws).unwrap();
    let c = ws.jacobian()[2];
    let twist = [c[0] * 0.01, c[1] * 0.01, c[2] * 0.01, 0.0, 0.0, 0.0]; // 1 cm/s deeper
    let r = VelocityIk::conventional().step(&psm, &mut ws, &mut q, &twist, &target, 0.1);
    assert!(
        matches!(r, Err(Error::JointLimit { joint: 2, .. })),
        "{r:?}"
    );
    assert_eq!(q, before);
}

/// The joint-limit cost (21) counts a prismatic joint's distance to its limits in
/// radian-equivalents (m / 0.1): a PSM's insertion 1 cm from its end costs what a revolute joint
/// 0.1 rad from its limit costs, written out here from (21); the gradient is the cost's
/// central finite difference.
#[test]
fn joint_limit_cost_counts_a_slide_in_radian_equivalents() {
    assert_eq!(PRISMATIC_M_PER_RAD, 0.1);
    let psm = Robot::builtin("dvrk-psm").unwrap();
    let mut ws = psm.workspace();
    let cost = HapticCost::default();
    let by_hand = |q: &[f64]| -> f64 {
        let mut h = 0.0;
        for (i, (&qi, l)) in q.iter().zip(psm.limits()).enumerate() {
            let s = if i == 2 { 0.1 } else { 1.0 };
            for d in [(qi - l.lower) / s, (l.upper - qi) / s] {
                h += (-50.0 * d * d).exp();
            }
        }
        h
    };
    let mut q = psm.home().to_vec();
    q[2] = 0.23; // 1 cm from the insertion's upper limit
    let terms = cost.terms(&psm, &q, &mut ws).unwrap();
    assert!((terms.joint_limits - by_hand(&q)).abs() < 1e-12);
    // The insertion's part alone: 0.61 at 1 cm (exp(-50 * 0.1^2)), as a joint at 0.1 rad.
    let mut far = q.clone();
    far[2] = 0.12;
    let part = terms.joint_limits - cost.terms(&psm, &far, &mut ws).unwrap().joint_limits;
    assert!(
        (part - ((-0.5f64).exp() - 2.0 * (-50.0f64 * 1.2 * 1.2).exp())).abs() < 1e-9,
        "{part}"
    );
    let mut g = vec![0.0; 6];
    cost.gradient(&psm, &q, &mut ws, &mut g).unwrap();
    for i in 0..6 {
        let h = 1e-6;
        let (mut a, mut b) = (q.clone(), q.clone());
        a[i] += h;
        b[i] -= h;
        let fd = (cost.cost(&psm, &a, &mut ws).unwrap() - cost.cost(&psm, &b, &mut ws).unwrap())
            / (2.0 * h);
        assert!(
            (g[i] - fd).abs() < 1e-5 * (1.0 + fd.abs()),
            "joint {i}: {} vs {fd}",
            g[i]
        );
    }
}

/// Joint distances count a slide in radian-equivalents: 1 cm of insertion is 0.1.
#[test]
fn joint_distance_counts_a_slide_in_radian_equivalents() {
    let psm = Robot::builtin("dvrk-psm").unwrap();
    let a = psm.home().to_vec();
    let mut b = a.clone();
    b[2] += 0.01;
    b[0] += 0.3;
    assert!((psm.joint_distance(&a, &b) - (0.3f64.hypot(0.1))).abs() < 1e-12);
    let panda = Robot::builtin("panda").unwrap();
    let (x, y) = ([0.0; 7], [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.4]);
    assert!((panda.joint_distance(&x, &y) - 0.5).abs() < 1e-12);
}

/// A PSM's manipulability counts a tenth of the redundant arms': `HapticCost::for_robot`
/// divides `beta_s` by 0.01, so at the PSM's home (mu about 0.015) the singularity cost (22) is
/// small, where the Panda's gains would charge about 0.98 for every PSM pose.
#[test]
fn a_psms_singularity_cost_is_scaled_to_its_manipulability() {
    let psm = Robot::builtin("dvrk-psm").unwrap();
    assert_eq!(psm.manipulability_scale(), 0.1);
    for name in ["panda", "panda-wrist", "ur3-wrist"] {
        let r = Robot::builtin(name).unwrap();
        assert_eq!(r.manipulability_scale(), 1.0, "{name}");
        assert_eq!(HapticCost::for_robot(&r), HapticCost::default(), "{name}");
    }
    let cost = HapticCost::for_robot(&psm);
    assert!((cost.beta_s - -10_000.0).abs() < 1e-9);
    let mut ws = psm.workspace();
    let q = psm.home().to_vec();
    let mu = psm.manipulability(&q, &mut ws).unwrap();
    assert!((0.005..0.05).contains(&mu), "{mu}");
    let scaled = cost.terms(&psm, &q, &mut ws).unwrap();
    assert!((scaled.singularity - (-10_000.0 * mu * mu).exp()).abs() < 1e-12);
    let pandas = HapticCost::default().terms(&psm, &q, &mut ws).unwrap();
    assert!(
        pandas.singularity > 0.97 && scaled.singularity < 0.3,
        "{pandas:?} {scaled:?}"
    );
}

/// The IK's limit margin is rad for a revolute joint and rad-equivalents for a prismatic one:
/// 0.03 keeps a PSM's insertion 3 mm (not 3 cm) inside its range.
#[test]
fn ik_limit_margin_is_in_radian_equivalents_for_a_slide() {
    let psm = Robot::builtin("dvrk-psm").unwrap();
    let mut ws = psm.workspace();
    let mut q = psm.home().to_vec();
    q[2] = 0.236; // 4 mm from the upper limit: inside a 3 mm margin, outside a 3 cm one
    let target = *psm.forward(&q, &mut ws).unwrap();
    let ik = PositionIk {
        limit_margin_rad: 0.03,
        restarts: 0,
        ..PositionIk::default()
    };
    let mut out = vec![0.0; 6];
    let seed = psm.home().to_vec();
    ik.solve(&psm, &mut ws, &target, &seed, &mut out).unwrap();
    assert!((out[2] - 0.236).abs() < 1e-6, "{out:?}");
    q[2] = 0.238; // 2 mm from it: outside the margin, no solution
    let target = *psm.forward(&q, &mut ws).unwrap();
    assert!(ik.solve(&psm, &mut ws, &target, &seed, &mut out).is_err());
}

#[test]
fn a_capsule_after_a_prismatic_joint_slides_with_it() {
    let robot = rp();
    let bodies = ArmBodies::for_robot(&robot).unwrap();
    // Body 2 rides on j2 (the slide), body 1 on j1 ends at j2's origin at q = 0.
    assert_eq!(bodies.bodies()[2].attachment, Attachment::Joint(1));
    let far = Transform::from_translation(10.0, 0.0, 0.0);
    let mut cell = CellCollision::for_robots(&robot, Transform::identity(), &robot, far).unwrap();
    let normal = Vector3::<f64>::new(0.3, -0.2, 0.9);
    let normal = normal / normal.norm();
    let plane_point = Vector3::new(0.0, 0.0, -1.0);
    let obstacle = cell
        .add_obstacle(Obstacle::HalfSpace {
            point: plane_point.into(),
            normal: normal.into(),
        })
        .unwrap();
    for arm in Arm::BOTH {
        for b in 0..cell.bodies(arm).len() {
            cell.set_obstacle_check(arm, b, obstacle, arm == Arm::Primary && b == 2)
                .unwrap();
        }
    }
    let mut ws = cell.workspace();
    let far_q = robot.home().to_vec();
    let r = bodies.bodies()[2].capsule.radius_m;
    let mut rng = Rng(28);
    for _ in 0..50 {
        let q = random_q(&robot, &mut rng, 0.0);
        // By hand: body 2 spans j2's frame origin (after the slide) to j3's origin, which the
        // fixed joint and j3's origin put at (0, 0.05, 0.2) then (0, 0, 0.02) rotated.
        let distance_by_hand = |q: &[f64]| {
            let (frames, _) = rp_by_hand(q);
            let f = frames[1];
            let a = point(&f, [0.0; 3]);
            let j3 = origin([0.0, 0.0, 0.02], [0.0, 0.1, 0.0]) * origin([0.0, 0.05, 0.2], [0.0; 3]);
            let b = point(&(f * j3), [0.0; 3]);
            let d = |p: Vector3<f64>| normal.dot(&(p - plane_point));
            (d(a).min(d(b)) - r, a, b)
        };
        let (want, a, b) = distance_by_hand(&q);
        let c = cell.clearance(&q, &far_q, &mut ws).unwrap().clone();
        assert!((c.environment.distance_m - want).abs() < 1e-12, "{q:?}");
        let world = ws.world_capsule(Arm::Primary, 2).unwrap();
        assert!((Vector3::from(world.a) - a).amax() < 1e-12);
        assert!((Vector3::from(world.b) - b).amax() < 1e-12);
        // Its gradient along the slide is n . axis, the hand distance's central difference.
        let (mut qp, mut qm) = (q.clone(), q.clone());
        qp[1] += H;
        qm[1] -= H;
        let fd = (distance_by_hand(&qp).0 - distance_by_hand(&qm).0) / (2.0 * H);
        let g = c.environment.gradient(Arm::Primary)[1];
        assert!((g - fd).abs() < 1e-7, "{g} vs {fd}");
    }
    // The body before the slide does not move with it: it ends at j2's origin at q = 0.
    let mut q = robot.home().to_vec();
    cell.clearance(&q, &far_q, &mut ws).unwrap();
    let before = ws.world_capsule(Arm::Primary, 1).unwrap();
    let slid_before = ws.world_capsule(Arm::Primary, 2).unwrap();
    q[1] += 0.05;
    cell.clearance(&q, &far_q, &mut ws).unwrap();
    assert_eq!(ws.world_capsule(Arm::Primary, 1).unwrap(), before);
    let slid = ws.world_capsule(Arm::Primary, 2).unwrap();
    let moved = Vector3::from(slid.a) - Vector3::from(slid_before.a);
    assert!((moved.norm() - 0.05).abs() < 1e-12);
    assert!(((Vector3::from(slid.b) - Vector3::from(slid_before.b)) - moved).amax() < 1e-12);
    let (frames, _) = rp_by_hand(robot.home());
    let j2_origin = point(
        &(frames[0] * origin([0.1, 0.0, 0.05], [0.3, 0.0, 0.0])),
        [0.0; 3],
    );
    assert!((Vector3::from(before.b) - j2_origin).amax() < 1e-12);
}

// ---- The dVRK PSM --------------------------------------------------------------------------

fn rx(a: f64) -> Matrix4<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), a).to_homogeneous()
}
fn rz(a: f64) -> Matrix4<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), a).to_homogeneous()
}
fn tx(d: f64) -> Matrix4<f64> {
    Matrix4::new_translation(&Vector3::new(d, 0.0, 0.0))
}
fn tz(d: f64) -> Matrix4<f64> {
    Matrix4::new_translation(&Vector3::new(0.0, 0.0, d))
}

/// The dVRK's modified DH table of the PSM with a large needle driver, as its configuration
/// files give it: jhu-dvrk/sawIntuitiveResearchKit `share/kinematic/PSM.json` (yaw, pitch,
/// insertion) and `share/tool/LARGE_NEEDLE_DRIVER_400006.json` (roll, wrist pitch, wrist yaw,
/// `tooltip_offset`). Rows `(alpha, a, theta, d, offset, prismatic)`; a revolute joint adds
/// `q + offset` to theta, a prismatic one to d; each row is `Rx(alpha) Tx(a) Rz(theta) Tz(d)`.
#[rustfmt::skip]
const PSM_DH: [(f64, f64, f64, f64, f64, bool); 6] = [
    ( Q, 0.0,    0.0, 0.0,     Q,      false),
    (-Q, 0.0,    0.0, 0.0,    -Q,      false),
    ( Q, 0.0,    0.0, 0.0,    -0.4318, true),
    ( 0.0, 0.0,  0.0, 0.4162,  0.0,    false),
    (-Q, 0.0,    0.0, 0.0,    -Q,      false),
    (-Q, 0.0091, 0.0, 0.0,    -Q,      false),
];

/// The tables' quarter turn, written 1.5708 there (not pi/2), as the dVRK computes with it.
#[allow(clippy::approx_constant)]
const Q: f64 = 1.5708;

/// The DH product times the tool's `tooltip_offset`: the dVRK's `measured_cp` in its RCM frame.
fn psm_dh(q: &[f64]) -> Matrix4<f64> {
    let mut t = Matrix4::<f64>::identity();
    for (&(alpha, a, theta, d, offset, prismatic), &qi) in PSM_DH.iter().zip(q) {
        let (theta, d) = if prismatic {
            (theta, d + qi + offset)
        } else {
            (theta + qi + offset, d)
        };
        t = t * rx(alpha) * tx(a) * rz(theta) * tz(d);
    }
    #[rustfmt::skip]
    let tooltip_offset = Matrix4::new(
         0.0, -1.0, 0.0, 0.0,
         0.0,  0.0, 1.0, 0.0,
        -1.0,  0.0, 0.0, 0.0,
         0.0,  0.0, 0.0, 1.0,
    );
    t * tooltip_offset
}

#[test]
fn dvrk_psm_fk_is_the_dvrk_dh_table() {
    let psm = Robot::builtin("dvrk-psm").unwrap();
    let cp =
        Robot::from_urdf_str(Robot::builtin_urdf("dvrk-psm").unwrap(), Some("tool_cp")).unwrap();
    assert_eq!(psm.dof(), 6);
    assert_eq!(psm.tip_name(), "tool_tip");
    assert_eq!(
        psm.joint_names().collect::<Vec<_>>(),
        [
            "outer_yaw",
            "outer_pitch",
            "outer_insertion",
            "outer_roll",
            "outer_wrist_pitch",
            "outer_wrist_yaw"
        ]
    );
    use JointKind::{Prismatic as P, Revolute as R};
    assert_eq!(psm.joint_kinds(), &[R, R, P, R, R, R]);
    let (mut ws, mut ws_cp) = (psm.workspace(), cp.workspace());
    let mut rng = Rng(29);
    for _ in 0..200 {
        let q = random_q(&psm, &mut rng, 0.0);
        let want = psm_dh(&q);
        let got = as_matrix(cp.forward(&q, &mut ws_cp).unwrap());
        assert!(
            (got - want).amax() < 1e-9,
            "measured_cp at {q:?}\n{got}\n{want}"
        );
        // The jaw tip: 0.0102 m along measured_cp's z (the jaws' direction).
        let got = as_matrix(psm.forward(&q, &mut ws).unwrap());
        assert!((got - want * tz(0.0102)).amax() < 1e-9, "tool_tip at {q:?}");
    }
}

#[test]
fn dvrk_psm_pivots_about_its_remote_centre_of_motion() {
    // Whatever the joints, the shaft (the insertion frame's z axis) passes through the base
    // origin, the RCM, and the roll frame (at the wrist) is q3 - 0.4318 + 0.4162 from it.
    let psm = Robot::builtin("dvrk-psm").unwrap();
    let mut ws = psm.workspace();
    let mut rng = Rng(30);
    for _ in 0..100 {
        let q = random_q(&psm, &mut rng, 0.0);
        psm.forward(&q, &mut ws).unwrap();
        let ins = ws.joint_frames()[2];
        let axis = ins.rotation.column(2).into_owned();
        let p = ins.translation;
        assert!(
            p.cross(&axis).norm() < 1e-12,
            "the shaft misses the RCM at {q:?}"
        );
        let wrist = ws.joint_frames()[3].translation;
        assert!((wrist - axis * (q[2] - 0.4318 + 0.4162)).norm() < 1e-12);
    }
    // The dVRK's home: everything zero, the tool 0.12 m in; limits from its JSON files.
    assert_eq!(psm.home(), &[0.0, 0.0, 0.12, 0.0, 0.0, 0.0]);
    psm.check_limits(psm.home()).unwrap();
    let l: Vec<(f64, f64)> = psm.limits().iter().map(|l| (l.lower, l.upper)).collect();
    assert_eq!(
        l,
        [
            (-1.588, 1.588),
            (-0.925025, 0.925025),
            (0.0, 0.24),
            (-4.53786, 4.53786),
            (-1.39626, 1.39626),
            (-1.39626, 1.39626)
        ]
    );
    assert_eq!(psm.limits()[2].velocity, 0.2);
    assert_eq!(psm.wrist_start(), Some(3));
    assert!(psm.manipulability(psm.home(), &mut ws).unwrap() > 1e-3);
}

#[test]
fn dvrk_psm_default_bodies_put_the_shaft_on_the_insertion() {
    let psm = Robot::builtin("dvrk-psm").unwrap();
    let bodies = ArmBodies::for_robot(&psm).unwrap();
    let shaft = bodies.index_of("shaft").unwrap();
    assert_eq!(bodies.bodies()[shaft].attachment, Attachment::Joint(2));
    assert!((bodies.bodies()[shaft].capsule.length_m() - 0.4162).abs() < 1e-12);
    assert!(bodies.index_of("wrist").is_some() && bodies.index_of("jaw").is_some());
}
