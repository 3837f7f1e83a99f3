//! IK solvers, adaptive IK, force cues and the Table-4 experiment.

use nalgebra::Vector3;
use suture_kinematics::{
    ActiveSet, AdaptiveIk, Error, HapticCost, PegAndRing, PositionIk, Robot, Speed, VelocityIk,
    pose_error,
};

use crate::testutil::{Rng, random_q};

fn norm3(e: &[f64; 6], off: usize) -> f64 {
    Vector3::new(e[off], e[off + 1], e[off + 2]).norm()
}

#[test]
fn position_ik_solves_random_reachable_panda_targets() {
    let robot = Robot::builtin("panda").unwrap();
    let mut ws = robot.workspace();
    let ik = PositionIk::default();
    let mut rng = Rng(99);
    let (mut ok, total) = (0, 1000);
    let mut q = vec![0.0; 7];
    for _ in 0..total {
        let q_true = random_q(&robot, &mut rng, 0.0);
        let target = *robot.forward(&q_true, &mut ws).unwrap();
        match ik.solve(&robot, &mut ws, &target, robot.home(), &mut q) {
            Ok(sol) => {
                ok += 1;
                robot.check_limits(&q).unwrap();
                // Independent check of the claim: FK of the answer.
                let e = pose_error(&target, robot.forward(&q, &mut ws).unwrap());
                assert!(norm3(&e, 0) < 1e-6 && norm3(&e, 3) < 1e-5);
                assert!(sol.position_error_m < 1e-6);
            }
            Err(Error::IkNotConverged { .. }) => robot.check_limits(&q).unwrap(),
            Err(e) => panic!("{e}"),
        }
    }
    let rate = ok as f64 / total as f64;
    println!("position IK success: {ok}/{total} = {:.1} %", rate * 100.0);
    assert!(rate >= 0.995, "success rate {rate}");
}

/// With a margin, every answer (converged or not) stays that far inside the limits, and the
/// redundant 10-DOF arm still reaches poses generated away from the limits. A target whose
/// only nearby solution has joint 9 on its limit is reached without a margin and refused (or
/// reached elsewhere, inside the margin) with one.
#[test]
fn position_ik_keeps_its_margin_from_the_limits() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut ws = robot.workspace();
    let m = 0.05;
    let ik = PositionIk {
        limit_margin_rad: m,
        ..PositionIk::default()
    };
    let inside = |q: &[f64]| {
        q.iter()
            .zip(robot.limits())
            .all(|(x, l)| *x >= l.lower + m - 1e-12 && *x <= l.upper - m + 1e-12)
    };
    let mut rng = Rng(7);
    let mut q = vec![0.0; 10];
    let (mut ok, total) = (0, 200);
    for _ in 0..total {
        let q_true = random_q(&robot, &mut rng, 2.0 * m);
        let target = *robot.forward(&q_true, &mut ws).unwrap();
        match ik.solve(&robot, &mut ws, &target, robot.home(), &mut q) {
            Ok(_) => {
                ok += 1;
                let e = pose_error(&target, robot.forward(&q, &mut ws).unwrap());
                assert!(norm3(&e, 0) < 1e-6 && norm3(&e, 3) < 1e-5);
            }
            Err(Error::IkNotConverged { .. }) => {}
            Err(e) => panic!("{e}"),
        }
        assert!(inside(&q), "{q:?}");
    }
    assert!(ok as f64 / total as f64 >= 0.95, "{ok}/{total}");
    // A configuration with joint 9 on its upper limit: seeded there, the margin-free solver
    // stays; with the margin the answer is inside, whatever it converged to.
    let mut q_edge = robot.home().to_vec();
    q_edge[9] = robot.limits()[9].upper;
    let target = *robot.forward(&q_edge, &mut ws).unwrap();
    let _ = ik.solve(&robot, &mut ws, &target, &q_edge, &mut q);
    assert!(inside(&q), "{q:?}");
    PositionIk::default()
        .solve(&robot, &mut ws, &target, &q_edge, &mut q)
        .unwrap();
    assert!((q[9] - robot.limits()[9].upper).abs() < 1e-9, "{q:?}");
}

#[test]
fn position_ik_reports_an_unreachable_target() {
    let robot = Robot::builtin("panda").unwrap();
    let mut ws = robot.workspace();
    let mut target = *robot.forward(robot.home(), &mut ws).unwrap();
    target.translation = Vector3::new(2.0, 0.0, 0.5); // 2 m away: out of reach
    let mut q = vec![0.0; 7];
    let ik = PositionIk {
        restarts: 3,
        ..Default::default()
    };
    let err = ik
        .solve(&robot, &mut ws, &target, robot.home(), &mut q)
        .unwrap_err();
    assert!(
        matches!(err, Error::IkNotConverged { position_error_m, .. } if position_error_m > 0.5)
    );
    robot.check_limits(&q).unwrap();
}

#[test]
fn a_pure_nullspace_step_leaves_the_tip_still() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut ws = robot.workspace();
    let q0 = robot.home().to_vec();
    let target = *robot.forward(&q0, &mut ws).unwrap();
    // k_error = 0: only the nullspace term moves the joints.
    let ik = VelocityIk {
        k_error: 0.0,
        ..VelocityIk::manipulability_max(1.0)
    };
    let mut q = q0.clone();
    let dt = 1e-4;
    ik.step(&robot, &mut ws, &mut q, &[0.0; 6], &target, dt)
        .unwrap();
    let moved: f64 = q
        .iter()
        .zip(&q0)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(moved > 1e-7, "the joints must move ({moved})");
    // Joint velocity mapped through J (first-order tip motion) vanishes...
    robot.jacobian(&q0, &mut ws).unwrap();
    let dq: Vec<f64> = q.iter().zip(&q0).map(|(a, b)| (a - b) / dt).collect();
    let mut tip_vel = [0.0; 6];
    for (j, c) in ws.jacobian().iter().enumerate() {
        for r in 0..6 {
            tip_vel[r] += c[r] * dq[j];
        }
    }
    assert!(tip_vel.iter().all(|v| v.abs() < 1e-9), "{tip_vel:?}");
    // ...and the tip does not move by more than 1e-9 m over the step.
    let after = *robot.forward(&q, &mut ws).unwrap();
    assert!((after.translation - target.translation).norm() <= 1e-9);
}

/// The posture term of `step_posture` draws the redundant joints toward a posture with the same
/// tip pose (the distance shrinks tenfold over passive steps) while the tip holds its pose (FK, an independent check); a posture
/// of the wrong length or a negative gain is refused.
#[test]
fn the_posture_term_moves_only_the_nullspace_toward_the_posture() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut ws = robot.workspace();
    let q0 = robot.home().to_vec();
    let target = *robot.forward(&q0, &mut ws).unwrap();
    // A posture with the same tip pose: where passive manipulability maximisation takes home.
    let mut posture = q0.clone();
    let maximising = VelocityIk::manipulability_max(0.5);
    for _ in 0..3000 {
        maximising
            .step(&robot, &mut ws, &mut posture, &[0.0; 6], &target, 1e-3)
            .unwrap();
    }
    let dist = |q: &[f64]| -> f64 {
        q.iter()
            .zip(&posture)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let ik = VelocityIk::conventional();
    let all = ActiveSet::all(robot.dof());
    let mut q = q0.clone();
    for _ in 0..2000 {
        ik.step_posture(
            &robot, &mut ws, &mut q, &[0.0; 6], &target, 1e-3, &posture, 2.0, all,
        )
        .unwrap();
    }
    assert!(dist(&q0) > 0.05, "the posture must differ ({})", dist(&q0));
    assert!(dist(&q) < 0.1 * dist(&q0), "{} vs {}", dist(&q), dist(&q0));
    let after = *robot.forward(&q, &mut ws).unwrap();
    let e = pose_error(&target, &after);
    assert!(norm3(&e, 0) < 1e-6 && norm3(&e, 3) < 1e-5, "{e:?}");
    let mut q1 = q0.clone();
    let short = &posture[..9];
    assert!(matches!(
        ik.step_posture(
            &robot, &mut ws, &mut q1, &[0.0; 6], &target, 1e-3, short, 1.0, all
        ),
        Err(Error::WrongLength { .. })
    ));
    assert!(
        ik.step_posture(
            &robot, &mut ws, &mut q1, &[0.0; 6], &target, 1e-3, &posture, -1.0, all
        )
        .is_err()
    );
    assert_eq!(q1, q0);
    // With joint 3 locked the others take the posture term and the tip; joint 3 does not move.
    let locked = all.without(3);
    assert!(!locked.contains(3) && locked.len() == robot.dof() - 1);
    let mut q2 = q0.clone();
    let twist = [0.01, 0.0, -0.01, 0.0, 0.05, 0.0];
    let mut moving = target;
    for _ in 0..500 {
        moving = moving.integrate_twist(&twist, 1e-3);
        ik.step_posture(
            &robot, &mut ws, &mut q2, &twist, &moving, 1e-3, &posture, 2.0, locked,
        )
        .unwrap();
    }
    assert_eq!(q2[3], q0[3]);
    let e = pose_error(&moving, robot.forward(&q2, &mut ws).unwrap());
    assert!(norm3(&e, 0) < 1e-5 && norm3(&e, 3) < 1e-4, "{e:?}");
}

#[test]
fn passive_maximisation_raises_mu_to_a_plateau_without_moving_the_tip() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut ws = robot.workspace();
    // Start away from the optimum, at a random configuration.
    let q0 = random_q(&robot, &mut Rng(5), 0.3);
    let target = *robot.forward(&q0, &mut ws).unwrap();
    let ik = VelocityIk::manipulability_max(10.0);
    let mut q = q0.clone();
    let mut mus = Vec::new();
    let mut drift: f64 = 0.0;
    for _ in 0..2000 {
        let r = ik
            .step(&robot, &mut ws, &mut q, &[0.0; 6], &target, 0.001)
            .unwrap();
        mus.push(r.manipulability);
        drift = drift
            .max((robot.forward(&q, &mut ws).unwrap().translation - target.translation).norm());
    }
    for w in mus.windows(2) {
        assert!(w[1] >= w[0] - 1e-12, "mu decreased: {} -> {}", w[0], w[1]);
    }
    let (first, last) = (mus[0], mus[1999]);
    let early_gain = mus[199] - mus[0];
    let late_gain = mus[1999] - mus[1799];
    println!(
        "passive: mu {first:.4} -> {last:.4}; gain in the first 200 steps {early_gain:.2e}, in the last 200 {late_gain:.2e}; drift {drift:.2e} m"
    );
    assert!(last > 1.2 * first, "mu {first} -> {last}");
    // A plateau: the rise has slowed at least 20-fold.
    assert!(
        late_gain < 0.05 * early_gain,
        "no plateau: {early_gain} then {late_gain}"
    );
    assert!(drift <= 1e-4, "tip drift {drift}");
}

#[test]
fn velocity_ik_refuses_limit_violations_without_clamping() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut ws = robot.workspace();
    let mut q = robot.home().to_vec();
    q[3] = robot.limits()[3].upper - 1e-6; // joint 4 right at its upper limit
    let before = q.clone();
    let target = *robot.forward(&q, &mut ws).unwrap();
    // A twist that needs joint 4 to extend further.
    robot.jacobian(&q, &mut ws).unwrap();
    let c = ws.jacobian()[3];
    let twist = [c[0], c[1], c[2], c[3], c[4], c[5]].map(|x| x * 0.5);
    let moved_target = target.integrate_twist(&twist, 0.01);
    let ik = VelocityIk::conventional();
    let mut last = Ok(Default::default());
    for _ in 0..10 {
        last = ik.step(&robot, &mut ws, &mut q, &twist, &moved_target, 0.01);
        if last.is_err() {
            break;
        }
    }
    assert!(matches!(last, Err(Error::JointLimit { .. })), "{last:?}");
    robot.check_limits(&q).unwrap();
    // NaN input: an error, q untouched.
    let snapshot = q.clone();
    let bad = [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert!(matches!(
        ik.step(&robot, &mut ws, &mut q, &bad, &target, 0.001),
        Err(Error::NotFinite { .. })
    ));
    assert_eq!(q, snapshot);
    let _ = before;
}

#[test]
fn algorithm_2_switches_to_a_faster_set_and_refuses_when_all_are_singular() {
    let robot = Robot::builtin("ur3-wrist").unwrap();
    let n = robot.dof();
    let mut ws = robot.workspace();
    let q = robot.home().to_vec();
    let target = *robot.forward(&q, &mut ws).unwrap();
    let good = ActiveSet::from_indices(&[0, 1, 2, 3, 4, 5], n).unwrap();
    // A set that is singular at home: joints 4 and 6 are aligned... use mu to find one.
    let mut singular = None;
    for bits in 0u64..(1 << n) {
        if bits.count_ones() == 6 {
            let idx: Vec<usize> = (0..n).filter(|i| bits & (1 << i) != 0).collect();
            let s = ActiveSet::from_indices(&idx, n).unwrap();
            if robot.manipulability_of(&q, s, &mut ws).unwrap() < 1e-6 {
                singular = Some(s);
                break;
            }
        }
    }
    let singular = singular.expect("a singular 6-joint set exists at home");
    let slow_twist = [0.01, 0.0, 0.0, 0.0, 0.0, 0.0]; // Algorithm 1 -> slow
    // Slow set singular, medium fine: Algorithm 2 moves up one set.
    let mut adaptive = AdaptiveIk::new([good, good, singular]);
    let mut qa = q.clone();
    let t1 = target.integrate_twist(&slow_twist, 0.001);
    let r = adaptive
        .step(&robot, &mut ws, &mut qa, &slow_twist, &t1, 0.001, false)
        .unwrap();
    assert_eq!((r.decided, r.used), (Speed::Slow, Speed::Medium));
    // Slow and medium singular: up to fast.
    adaptive.sets = [good, singular, singular];
    let mut qb = q.clone();
    let r = adaptive
        .step(&robot, &mut ws, &mut qb, &slow_twist, &t1, 0.001, false)
        .unwrap();
    assert_eq!((r.decided, r.used), (Speed::Slow, Speed::Fast));
    // All singular: refused, q unchanged.
    adaptive.sets = [singular; 3];
    let mut qc = q.clone();
    let err = adaptive
        .step(&robot, &mut ws, &mut qc, &slow_twist, &t1, 0.001, false)
        .unwrap_err();
    assert!(matches!(err, Error::Singular { .. }), "{err}");
    assert_eq!(qc, q);
    // Chosen set fine: no switch (Algorithm 2's loop does not run).
    adaptive.sets = [good; 3];
    let mut qd = q.clone();
    let r = adaptive
        .step(&robot, &mut ws, &mut qd, &slow_twist, &t1, 0.001, false)
        .unwrap();
    assert_eq!(r.used, Speed::Slow);
}

#[test]
fn adaptive_ik_on_the_thesis_ramp_switches_fast_medium_slow_medium_fast() {
    let robot = Robot::builtin("ur3-wrist").unwrap();
    let mut ws = robot.workspace();
    let adaptive = AdaptiveIk::for_robot(&robot).unwrap();
    let mut q = robot.home().to_vec();
    let mut target = *robot.forward(&q, &mut ws).unwrap();
    let dt = 0.008; // UR3 servoj at 125 Hz (thesis 3.2.1)
    let steps = 500; // 4 s: 0.15 m/s -> -0.15 m/s along x
    let mut used = Vec::new();
    let mut prev_q = q.clone();
    let mut prev_dq = vec![0.0; q.len()];
    let mut spike: f64 = 0.0;
    let mut last_speed = None;
    for k in 0..=steps {
        let v = 0.15 - 0.30 * k as f64 / steps as f64;
        let twist = [v, 0.0, 0.0, 0.0, 0.0, 0.0];
        target = target.integrate_twist(&twist, dt);
        let r = adaptive
            .step(&robot, &mut ws, &mut q, &twist, &target, dt, false)
            .unwrap();
        let dq: Vec<f64> = q.iter().zip(&prev_q).map(|(a, b)| (a - b) / dt).collect();
        if last_speed.is_some_and(|s| s != r.used) {
            // Velocity jump of any joint at the switch.
            let jump = dq
                .iter()
                .zip(&prev_dq)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            spike = spike.max(jump);
        }
        if used.last() != Some(&r.used) {
            used.push(r.used);
        }
        last_speed = Some(r.used);
        prev_q.copy_from_slice(&q);
        prev_dq = dq;
    }
    println!(
        "ramp switches: {used:?}; peak joint-velocity jump at a switch {spike:.3} rad/s (thesis: 0.16)"
    );
    assert_eq!(
        used,
        vec![
            Speed::Fast,
            Speed::Medium,
            Speed::Slow,
            Speed::Medium,
            Speed::Fast
        ]
    );
}

#[test]
fn wrist_mode_moves_only_the_instrument_for_rotation() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let n = robot.dof();
    let mut ws = robot.workspace();
    let mut q = robot.home().to_vec();
    let start = *robot.forward(&q, &mut ws).unwrap();
    let twist = [0.0, 0.0, 0.0, 0.0, 0.3, 0.0];
    let mut target = start;
    let ik = VelocityIk::conventional();
    for _ in 0..200 {
        target = target.integrate_twist(&twist, 0.001);
        ik.step_wrist(
            &robot,
            &mut ws,
            &mut q,
            &twist,
            &target,
            0.001,
            ActiveSet::all(n),
        )
        .unwrap();
    }
    let end = *robot.forward(&q, &mut ws).unwrap();
    let e = pose_error(&target, &end);
    assert!(norm3(&e, 0) < 1e-4 && norm3(&e, 3) < 1e-3, "{e:?}");
    // The arm only compensated the instrument's tip offset: the flange barely turned.
    let home = robot.home();
    let arm_motion: f64 = (0..7).map(|i| (q[i] - home[i]).abs()).fold(0.0, f64::max);
    let wrist_motion: f64 = (7..10).map(|i| (q[i] - home[i]).abs()).fold(0.0, f64::max);
    assert!(
        wrist_motion > 0.03 && arm_motion < 0.2 * wrist_motion,
        "{arm_motion} vs {wrist_motion}"
    );
    // A robot without the instrument has no wrist mode.
    let panda = Robot::builtin("panda").unwrap();
    let mut pws = panda.workspace();
    let mut pq = panda.home().to_vec();
    let t = *panda.forward(&pq, &mut pws).unwrap();
    assert!(matches!(
        ik.step_wrist(
            &panda,
            &mut pws,
            &mut pq,
            &twist,
            &t,
            0.001,
            ActiveSet::all(7)
        ),
        Err(Error::NoWrist)
    ));
}

#[test]
fn force_cue_is_small_mid_range_grows_near_limits_and_lowers_the_cost() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut ws = robot.workspace();
    let cost = HapticCost::default();
    // Mid-range of every joint with a healthy manipulability.
    let mid: Vec<f64> = robot.limits().iter().map(|l| l.mid()).collect();
    let mu_mid = robot.manipulability(&mid, &mut ws).unwrap();
    let f_mid = cost.force_cue(&robot, &mid, &mut ws).unwrap();
    let fmag = |f: &[f64; 3]| Vector3::new(f[0], f[1], f[2]).norm();
    // Near joint 1's upper limit.
    let mut near = mid.clone();
    near[0] = robot.limits()[0].upper - 0.05;
    let f_near = cost.force_cue(&robot, &near, &mut ws).unwrap();
    println!(
        "mu(mid) {mu_mid:.3}: |F| mid {:.2e}, near limit {:.2e}; H {:.3e} -> {:.3e}",
        fmag(&f_mid.force()),
        fmag(&f_near.force()),
        f_mid.cost.total,
        f_near.cost.total
    );
    assert!(fmag(&f_mid.force()) < 1e-2);
    assert!(fmag(&f_near.force()) > 100.0 * fmag(&f_mid.force()));
    assert!(f_near.cost.total > f_mid.cost.total);
    // Near a singularity (panda elbow stretched: joint 4 near its upper limit -0.0698 is
    // also close to the straight-arm singularity) the singularity term dominates.
    // Moving the tip a little along F lowers H, at many configurations.
    let mut rng = Rng(8);
    for _ in 0..50 {
        let q = random_q(&robot, &mut rng, 0.02);
        let f = cost.force_cue(&robot, &q, &mut ws).unwrap();
        let h0 = f.cost.total;
        let wn: f64 = f.wrench.iter().map(|x| x * x).sum::<f64>().sqrt();
        if wn < 1e-9 {
            continue;
        }
        // A small tip motion along the cue, mapped to joints with the pseudo-inverse.
        let eps = 1e-4 / wn;
        let twist = f.wrench.map(|x| x * eps);
        let mut q2 = q.clone();
        let ik = VelocityIk {
            k_error: 0.0,
            damping: 0.0,
            ..VelocityIk::conventional()
        };
        let target = robot
            .forward(&q, &mut ws)
            .unwrap()
            .integrate_twist(&twist, 1.0);
        if ik
            .step(&robot, &mut ws, &mut q2, &twist, &target, 1.0)
            .is_err()
        {
            continue;
        }
        let h1 = cost.cost(&robot, &q2, &mut ws).unwrap();
        assert!(h1 < h0, "H rose along the cue: {h0} -> {h1}");
    }
    // Positive betas are refused (SPEC 4).
    let wrong = HapticCost {
        beta_j: 50.0,
        ..Default::default()
    };
    assert!(matches!(
        wrong.cost(&robot, &mid, &mut ws),
        Err(Error::InvalidParameter { .. })
    ));
}

#[test]
fn cost_gradient_matches_finite_differences() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut ws = robot.workspace();
    let cost = HapticCost::default();
    let mut rng = Rng(12);
    for _ in 0..20 {
        let q = random_q(&robot, &mut rng, 0.01);
        let mut g = vec![0.0; 10];
        cost.gradient(&robot, &q, &mut ws, &mut g).unwrap();
        for i in 0..10 {
            let (mut qp, mut qm) = (q.clone(), q.clone());
            qp[i] += 1e-6;
            qm[i] -= 1e-6;
            let fd = (cost.cost(&robot, &qp, &mut ws).unwrap()
                - cost.cost(&robot, &qm, &mut ws).unwrap())
                / 2e-6;
            assert!(
                (fd - g[i]).abs() < 1e-5 * (1.0 + fd.abs()),
                "dH/dq{i}: {} vs {fd}",
                g[i]
            );
        }
    }
}

#[test]
fn table_4_experiment_raises_mu_with_the_same_tip_poses() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let report = PegAndRing::default()
        .run(&robot, &PegAndRing::TUCKED_START)
        .unwrap();
    println!("{report:?}");
    // Thesis anchor: 0.3237 -> 0.5726 (1.77x) with the end-effector pose unchanged.
    assert!(report.ratio >= 1.77, "{report:?}");
    assert!(report.max_position_difference_m <= 1e-4, "{report:?}");
    assert!(report.max_tracking_error_m <= 1e-4, "{report:?}");
    // From the (already well-conditioned) home pose the gain is smaller but still positive.
    let home = PegAndRing {
        moves: 2,
        ..Default::default()
    }
    .run(&robot, robot.home())
    .unwrap();
    assert!(
        home.ratio > 1.05 && home.max_position_difference_m <= 1e-4,
        "{home:?}"
    );
}

#[test]
fn configuration_search_proposes_three_ranked_sets() {
    let robot = Robot::builtin("ur3-wrist").unwrap();
    let p = suture_kinematics::ConfigSearch::default()
        .run(&robot, robot.home())
        .unwrap();
    assert!(p.fast.manipulability >= p.medium.manipulability);
    assert!(p.medium.manipulability >= p.slow.manipulability);
    assert!(p.slow.manipulability >= 0.015);
    assert_eq!(p.ranked.len(), 84); // C(9, 6)
    // Each proposed set's mu is what the robot reports for it (independent recomputation).
    let mut ws = robot.workspace();
    for s in [&p.fast, &p.medium, &p.slow] {
        assert_eq!(s.set.len(), 6);
        let mu = robot
            .manipulability_of(robot.home(), s.set, &mut ws)
            .unwrap();
        assert!((mu - s.manipulability).abs() < 1e-12);
    }
}
