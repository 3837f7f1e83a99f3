//! The velocity IK step against a straightforward reference: (16)-(19) and (27)-(28) written
//! out with dense nalgebra matrices, an explicit inverse for every pseudo-inverse and the
//! gradient of mu from the trace formula over the full Hessian,
//! `dmu/dq_i = mu/2 tr((J J^T)^-1 (H_i J^T + J H_i^T))`, instead of the step's shared Cholesky
//! factor and O(n) sums. Damped, undamped, every joint and a locked joint.

use nalgebra::{DMatrix, DVector};
use suture_kinematics::{ActiveSet, Robot, Transform, VelocityIk, exp_so3, pose_error};

use crate::testutil::{Rng, random_q};

/// One step of `step_posture` the long way.
#[allow(clippy::too_many_arguments)]
fn reference_step(
    robot: &Robot,
    ik: &VelocityIk,
    q: &[f64],
    twist: &[f64; 6],
    target: &Transform,
    dt: f64,
    posture: &[f64],
    posture_gain: f64,
    active: ActiveSet,
) -> (Vec<f64>, f64) {
    let n = robot.dof();
    let mut ws = robot.workspace();
    robot.hessian(q, &mut ws).unwrap();
    let on = |j: usize| if active.contains(j) { 1.0 } else { 0.0 };
    // J_S: the locked joints' columns are zero.
    let js = DMatrix::from_fn(6, n, |r, j| on(j) * ws.jacobian_at(r, j));
    let a = &js * js.transpose();
    let mu = a.determinant().max(0.0).sqrt();
    let l2 = if mu >= ik.damping_threshold || ik.damping_threshold == 0.0 {
        0.0
    } else {
        ik.damping.powi(2) * (1.0 - (mu / ik.damping_threshold).powi(2))
    };
    let damped = (&a + DMatrix::identity(6, 6) * l2).try_inverse().unwrap();
    let pinv = js.transpose() * damped;
    // (31) as a trace: H_i holds dJ_j/dq_i in column j (active columns only).
    let a_inv = a.clone().try_inverse().unwrap();
    let grad = DVector::from_fn(n, |i, _| {
        let hi = DMatrix::from_fn(6, n, |r, j| on(j) * ws.hessian_at(i, j)[r]);
        let da = &hi * js.transpose() + &js * hi.transpose();
        0.5 * mu * (&a_inv * da).trace()
    });
    let g = DVector::from_fn(n, |i, _| {
        on(i) * (ik.nullspace_gain * grad[i] + posture_gain * (posture[i] - q[i]))
    });
    let x_dot = DVector::from_column_slice(twist);
    let q_dot = &pinv * x_dot + (DMatrix::identity(n, n) - &pinv * &js) * g;
    let q_out: Vec<f64> = (0..n).map(|i| q[i] + q_dot[i] * dt).collect();
    // (17)-(19): the FK error after the predictor, corrected with the same J^+.
    let tip = *robot.forward(&q_out, &mut ws).unwrap();
    let e = DVector::from_column_slice(&pose_error(target, &tip)) * ik.k_error;
    let dq = &pinv * e;
    ((0..n).map(|i| q_out[i] + dq[i]).collect(), mu)
}

/// Random configurations of both wristed arms, a random twist, a target off the integrated
/// pose, a posture off the joints: the step agrees with the reference to 1e-12 rad per joint
/// (a step moves joints by about 1e-3 rad), and its reported mu with the determinant.
#[test]
fn the_velocity_step_agrees_with_the_dense_reference() {
    let mut rng = Rng(14);
    let mut checked = 0;
    for name in ["panda-wrist", "ur3-wrist"] {
        let robot = Robot::builtin(name).unwrap();
        let n = robot.dof();
        let mut ws = robot.workspace();
        let gains = [
            VelocityIk {
                k_error: 0.5,
                ..VelocityIk::manipulability_max(0.5)
            },
            // Damping always on (mu below the threshold everywhere): the damped pseudo-inverse,
            // the undamped gradient.
            VelocityIk {
                damping_threshold: 10.0,
                ..VelocityIk::manipulability_max(0.1)
            },
            VelocityIk::conventional(),
        ];
        for _ in 0..20 {
            let q = random_q(&robot, &mut rng, 0.3);
            let mut sym = || 2.0 * rng.unit() - 1.0;
            let twist = [
                0.05 * sym(),
                0.05 * sym(),
                0.05 * sym(),
                0.3 * sym(),
                0.3 * sym(),
                0.3 * sym(),
            ];
            let posture: Vec<f64> = q.iter().map(|x| x + 0.05 * sym()).collect();
            let offset = Transform::from_parts(
                exp_so3(&nalgebra::Vector3::new(
                    1e-4 * sym(),
                    1e-4 * sym(),
                    1e-4 * sym(),
                )),
                nalgebra::Vector3::new(1e-5 * sym(), 1e-5 * sym(), 1e-5 * sym()),
            );
            let locked = (rng.unit() * n as f64) as usize % n;
            let here = *robot.forward(&q, &mut ws).unwrap();
            let target = offset * here.integrate_twist(&twist, 1e-3);
            for ik in &gains {
                for active in [ActiveSet::all(n), ActiveSet::all(n).without(locked)] {
                    for gain in [0.0, 2.0] {
                        let (want, mu) = reference_step(
                            &robot, ik, &q, &twist, &target, 1e-3, &posture, gain, active,
                        );
                        let mut got = q.clone();
                        let report = ik
                            .step_posture(
                                &robot, &mut ws, &mut got, &twist, &target, 1e-3, &posture, gain,
                                active,
                            )
                            .unwrap();
                        let worst = got
                            .iter()
                            .zip(&want)
                            .map(|(a, b)| (a - b).abs())
                            .fold(0.0, f64::max);
                        assert!(worst < 1e-12, "{name} {ik:?} {active:?}: {worst} rad");
                        assert!(
                            (report.manipulability - mu).abs() < 1e-12 * mu.max(1e-3),
                            "{name}: mu {} vs {mu}",
                            report.manipulability
                        );
                        checked += 1;
                    }
                }
            }
        }
    }
    assert_eq!(checked, 2 * 20 * 3 * 2 * 2);
}
