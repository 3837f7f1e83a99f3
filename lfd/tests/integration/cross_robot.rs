//! A task-space model learned on one robot model drives another: demonstrations of the 10-joint
//! `panda-wrist` (joints, with the tip poses their FK gives, as a recording holds them) train a
//! task-space ProMP; its poses, placed in front of a 9-joint `ur3-wrist` (a UR3 with a wristed
//! instrument, other links, other limits) are retargeted onto that arm by its IK. The check is
//! independent of the retarget: the UR3's own forward kinematics of every retargeted row
//! against the pose the model asked for, and the UR3's joint limits on every row.

use suture_kinematics::{Robot, Transform, pose_error};
use suture_lfd::retarget::{Retarget, poses_in_base};
use suture_lfd::task::{TASK_DOF, features_to_pose};
use suture_lfd::{Dataset, Method, Space, synth};

/// The tip's largest position (m) and orientation (rad) error over `out`'s rows against
/// `poses`, by `robot`'s FK, and that every row is inside its limits.
fn tracking(robot: &Robot, poses: &[Transform], out: &[f64]) -> (f64, f64) {
    let mut ws = robot.workspace();
    let (mut lin, mut ang) = (0.0f64, 0.0f64);
    for (row, want) in out.chunks_exact(robot.dof()).zip(poses) {
        robot
            .check_limits(row)
            .expect("a retargeted row inside the limits");
        let got = *robot.forward(row, &mut ws).expect("fk");
        let e = pose_error(want, &got);
        lin = lin.max((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
        ang = ang.max((e[3] * e[3] + e[4] * e[4] + e[5] * e[5]).sqrt());
    }
    (lin, ang)
}

#[test]
fn a_task_space_model_from_panda_wrist_demonstrations_drives_a_ur3_wrist() {
    let tmp = tempfile::tempdir().unwrap();
    let eps = synth::insert_episodes(30, 120, 5, 0.002);
    synth::write_task_export(&tmp.path().join("insert.parquet"), &eps, 4.0).unwrap();
    let joints = Dataset::load(tmp.path(), "insert", "primary").unwrap();
    assert_eq!(joints.dof, 10, "demonstrated on the 10-joint panda-wrist");
    let data = joints.to_task_space("stitch").unwrap();
    let dir = tmp.path().join("model");
    suture_lfd::train::train_native(&data, Method::Promp, &dir).unwrap();
    let model = suture_lfd::load_validated(&dir, None).unwrap();
    assert_eq!(model.manifest().space, Space::Task);

    // A bite no demonstration had exactly (the middle of the training range).
    let range = model.manifest().training_range.clone().unwrap();
    let bite = 0.5 * (range.condition_min[0] + range.condition_max[0]);
    let n = 4000;
    let s = suture_lfd::uniform_times(n);
    let mut ws = model.workspace();
    let mut features = vec![0.0; n * TASK_DOF];
    model
        .generate_into(&[bite], &s, &mut ws, &mut features, None)
        .unwrap();
    let t_s: Vec<f64> = s.iter().map(|u| u * model.manifest().duration_s).collect();

    for name in ["ur3-wrist", "panda-wrist"] {
        let robot = Robot::builtin(name).unwrap();
        let home = robot.home().to_vec();
        let mut rws = robot.workspace();
        // The stitch frame where this arm's tip is now at the motion's first pose (a lab puts
        // the tissue in front of the arm; the model says nothing of where that is).
        let tip = *robot.forward(&home, &mut rws).unwrap();
        let first = features_to_pose(&features[..TASK_DOF]).unwrap();
        let base_from_frame = tip * first.inverse();
        let mut poses = Vec::new();
        poses_in_base(&features, &base_from_frame, &mut poses).unwrap();
        // The motion moves the tip by centimetres: a real motion, not a point.
        let travel = poses
            .iter()
            .map(|p| (p.translation - poses[0].translation).norm())
            .fold(0.0, f64::max);
        assert!(travel > 0.01, "{name}: the tip travels {travel} m");
        let posture: Vec<f64> = (0..n).flat_map(|_| home.iter().copied()).collect();
        let mut out = vec![0.0; n * robot.dof()];
        let report = Retarget::default()
            .run(&robot, &mut rws, &poses, &t_s, &home, &posture, &mut out)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(report.steps >= n - 1, "{name}: {report:?}");
        let (lin, ang) = tracking(&robot, &poses, &out);
        eprintln!(
            "{name} ({} joints): tip error max {:.3} mm, {:.3} deg over a {:.1} mm motion",
            robot.dof(),
            lin * 1e3,
            ang.to_degrees(),
            travel * 1e3
        );
        assert!(
            lin < 5e-4 && ang < 0.5f64.to_radians(),
            "{name}: {lin} m, {ang} rad"
        );
    }
}

/// `suture eval` of a task-space model on held-out joint-space demonstrations: compared in the
/// model's frame, its tip RMSE equals the one computed here independently, from the panda-wrist's
/// FK of the demonstrated joints and the predicted positions put back in the base frame.
#[test]
fn a_task_space_model_is_evaluated_on_held_out_joint_demonstrations_in_its_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let (train_dir, held_dir) = (tmp.path().join("train"), tmp.path().join("held"));
    let eps = synth::insert_episodes(20, 80, 5, 0.002);
    synth::write_task_export(&train_dir.join("insert.parquet"), &eps, 4.0).unwrap();
    let held_eps = synth::insert_episodes(4, 80, 77, 0.002);
    synth::write_task_export(&held_dir.join("insert.parquet"), &held_eps, 4.0).unwrap();
    let data = Dataset::load(&train_dir, "insert", "primary")
        .unwrap()
        .to_task_space("stitch")
        .unwrap();
    let dir = tmp.path().join("model");
    suture_lfd::train::train_native(&data, Method::Promp, &dir).unwrap();
    let model = suture_lfd::load_validated(&dir, None).unwrap();
    let held = Dataset::load(&held_dir, "insert", "primary").unwrap();
    let robot = Robot::builtin("panda-wrist").unwrap();
    let report = suture_lfd::eval::evaluate(model.as_ref(), &held, Some(&robot)).unwrap();

    let mut ws = robot.workspace();
    let mut mws = model.workspace();
    let (mut sq, mut n) = (0.0, 0usize);
    for ep in &held_eps {
        let (bite, f) = synth::stitch_frame(ep.condition.as_slice().try_into().unwrap());
        let frame = Transform::from_parts(
            *nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                f[6], f[3], f[4], f[5],
            ))
            .to_rotation_matrix()
            .matrix(),
            nalgebra::Vector3::new(f[0], f[1], f[2]),
        );
        let mut out = vec![0.0; ep.t.len() * TASK_DOF];
        model
            .generate_into(&[bite], &ep.t, &mut mws, &mut out, None)
            .unwrap();
        for (row, q) in out.chunks_exact(TASK_DOF).zip(ep.q.chunks_exact(10)) {
            let predicted =
                frame.rotation * nalgebra::Vector3::new(row[0], row[1], row[2]) + frame.translation;
            let demonstrated = robot.forward(q, &mut ws).unwrap().translation;
            sq += (predicted - demonstrated).norm_squared();
            n += 1;
        }
    }
    let rmse = (sq / n as f64).sqrt();
    let reported = report.tip_rmse_m.unwrap();
    eprintln!(
        "task-space eval: tip RMSE {:.3} mm (independent {:.3} mm)",
        reported * 1e3,
        rmse * 1e3
    );
    // (The synthetic inserts are joint motions that do not put the tip on their stitch, so the
    // error itself is large; what is checked is that the evaluation measures it in the frame.)
    assert!((reported - rmse).abs() < 1e-9, "{reported} vs {rmse}");
    assert!(reported > 0.0);
}
