//! Jacobian, Hessian and manipulability gradient against central finite differences.

use nalgebra::Vector3;
use suture_kinematics::{ActiveSet, Robot, log_so3};

use crate::testutil::{ROBOTS, Rng, random_q};

const H: f64 = 1e-6;

#[test]
fn jacobian_matches_finite_differences_of_fk() {
    for name in ROBOTS {
        let robot = Robot::builtin(name).unwrap();
        let n = robot.dof();
        let mut ws = robot.workspace();
        let mut rng = Rng(1);
        for _ in 0..50 {
            let q = random_q(&robot, &mut rng, 0.01);
            robot.jacobian(&q, &mut ws).unwrap();
            let jac = ws.jacobian().to_vec();
            let r0 = robot.forward(&q, &mut ws).unwrap().rotation;
            for j in 0..n {
                let mut qp = q.clone();
                let mut qm = q.clone();
                qp[j] += H;
                qm[j] -= H;
                let tp = *robot.forward(&qp, &mut ws).unwrap();
                let tm = *robot.forward(&qm, &mut ws).unwrap();
                let v = (tp.translation - tm.translation) / (2.0 * H);
                // Angular velocity: log(R(q+h) R(q-h)^T) / 2h, in base axes.
                let w: Vector3<f64> = log_so3(&(tp.rotation * tm.rotation.transpose())) / (2.0 * H);
                let _ = r0;
                for r in 0..3 {
                    assert!((jac[j][r] - v[r]).abs() < 1e-6, "{name} J[{r},{j}]");
                    assert!(
                        (jac[j][3 + r] - w[r]).abs() < 1e-6,
                        "{name} J[{},{j}]",
                        3 + r
                    );
                }
            }
        }
    }
}

#[test]
fn hessian_matches_finite_differences_of_the_jacobian() {
    for name in ROBOTS {
        let robot = Robot::builtin(name).unwrap();
        let n = robot.dof();
        let mut ws = robot.workspace();
        let mut rng = Rng(2);
        for _ in 0..20 {
            let q = random_q(&robot, &mut rng, 0.01);
            robot.hessian(&q, &mut ws).unwrap();
            let hess: Vec<[f64; 6]> = (0..n * n).map(|k| *ws.hessian_at(k / n, k % n)).collect();
            for i in 0..n {
                let mut qp = q.clone();
                let mut qm = q.clone();
                qp[i] += H;
                qm[i] -= H;
                robot.jacobian(&qp, &mut ws).unwrap();
                let jp = ws.jacobian().to_vec();
                robot.jacobian(&qm, &mut ws).unwrap();
                let jm = ws.jacobian().to_vec();
                for j in 0..n {
                    for r in 0..6 {
                        let fd = (jp[j][r] - jm[j][r]) / (2.0 * H);
                        let an = hess[i * n + j][r];
                        assert!(
                            (fd - an).abs() < 1e-6,
                            "{name} dJ[{r},{j}]/dq{i}: {an} vs {fd}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn manipulability_gradient_matches_finite_differences() {
    for name in ROBOTS {
        let robot = Robot::builtin(name).unwrap();
        let n = robot.dof();
        let mut ws = robot.workspace();
        let mut rng = Rng(3);
        let sets = [
            ActiveSet::all(n),
            ActiveSet::from_indices(&[0, 1, 2, 3, 4, 5], n).unwrap(),
            ActiveSet::from_indices(&[1, 2, 3, n - 3, n - 2, n - 1], n).unwrap(),
        ];
        for _ in 0..20 {
            let q = random_q(&robot, &mut rng, 0.01);
            for set in sets {
                let mut g = vec![0.0; n];
                let mu = robot
                    .manipulability_gradient(&q, set, &mut ws, &mut g)
                    .unwrap();
                assert!((mu - robot.manipulability_of(&q, set, &mut ws).unwrap()).abs() < 1e-14);
                for i in 0..n {
                    let mut qp = q.clone();
                    let mut qm = q.clone();
                    qp[i] += H;
                    qm[i] -= H;
                    let fd = (robot.manipulability_of(&qp, set, &mut ws).unwrap()
                        - robot.manipulability_of(&qm, set, &mut ws).unwrap())
                        / (2.0 * H);
                    assert!(
                        (fd - g[i]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "{name} dmu/dq{i}: {} vs {fd} (set {:b})",
                        g[i],
                        set.bits()
                    );
                }
            }
        }
    }
}

#[test]
fn manipulability_equals_sqrt_det_of_j_jt_computed_by_nalgebra() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut ws = robot.workspace();
    let mut rng = Rng(4);
    for _ in 0..20 {
        let q = random_q(&robot, &mut rng, 0.0);
        robot.jacobian(&q, &mut ws).unwrap();
        let j = nalgebra::DMatrix::from_fn(6, 10, |r, c| ws.jacobian_at(r, c));
        let expected = (&j * j.transpose()).determinant().sqrt();
        let mu = robot.manipulability(&q, &mut ws).unwrap();
        assert!((mu - expected).abs() < 1e-12 * (1.0 + expected));
    }
}
