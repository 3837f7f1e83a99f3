//! Task-space retarget of a 4 s motion sampled at 1 kHz: 4000 poses, one velocity-IK step each
//! (10-DOF `panda-wrist`, manipulability nullspace of (28) plus the posture term, joint and
//! velocity limits checked every step), as `suture_lfd::retarget::Retarget::run` does at Go.
//! And the pose pinning and the 9-channel -> pose decoding around it.
//!
//! Target (issue 14): retarget <= 10 ms; generation + retarget + checks of one primitive <= 20 ms.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench setup: a failure should stop the run

use std::hint::black_box;

use criterion::Criterion;
use nalgebra::Vector3;
use suture_kinematics::{Robot, Transform, exp_so3};
use suture_lfd::retarget::{Retarget, align_pose_keys, poses_in_base};
use suture_lfd::task::pose_to_features;

fn main() {
    let mut c = Criterion::default().configure_from_args();
    let robot = Robot::builtin("panda-wrist").expect("robot");
    let mut ws = robot.workspace();
    let q0 = robot.home().to_vec();
    let home = *robot.forward(&q0, &mut ws).expect("fk");
    let n = 4000;
    let t_s: Vec<f64> = (0..n).map(|k| 1e-3 * k as f64).collect();
    let s: Vec<f64> = t_s.iter().map(|t| t / t_s[n - 1]).collect();
    // A needle-drive-like path: a 1 cm arc with a half-turn of the wrist about the tip axis.
    let poses: Vec<Transform> = s
        .iter()
        .map(|&u| {
            let a = std::f64::consts::PI * u;
            let offset = Vector3::new(0.01 * (a.cos() - 1.0), 0.0, -0.01 * a.sin());
            let roll = exp_so3(&(home.rotation * Vector3::z() * 1.2 * u));
            Transform::from_parts(roll * home.rotation, home.translation + offset)
        })
        .collect();
    let features: Vec<f64> = poses.iter().flat_map(pose_to_features).collect();
    let posture: Vec<f64> = (0..n).flat_map(|_| q0.iter().copied()).collect();
    let mut out = vec![0.0; n * robot.dof()];
    let r = Retarget::default();
    let report = r
        .run(&robot, &mut ws, &poses, &t_s, &q0, &posture, &mut out)
        .expect("retarget");
    assert_eq!(report.steps, n - 1);
    c.bench_function("retarget_4000x10/velocity_ik_posture", |b| {
        b.iter(|| {
            r.run(
                &robot,
                &mut ws,
                black_box(&poses),
                &t_s,
                &q0,
                &posture,
                &mut out,
            )
            .expect("retarget");
            black_box(&out);
        })
    });
    let mut decoded = Vec::with_capacity(n);
    let pins = [
        (0.0, 0.0, poses[0]),
        (0.5, 0.55, poses[2000]),
        (1.0, 1.0, poses[n - 1]),
    ];
    c.bench_function("retarget_4000x10/decode_and_pin", |b| {
        b.iter(|| {
            poses_in_base(black_box(&features), &Transform::identity(), &mut decoded)
                .expect("decode");
            align_pose_keys(&mut decoded, &s, &pins);
            black_box(&decoded);
        })
    });
    c.final_summary();
}
