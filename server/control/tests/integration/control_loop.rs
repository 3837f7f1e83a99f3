//! The loop on the simulated cell: execution and settling, the clearance, the e-stop, the
//! (32)-(33) blend, teleoperation and its watchdog.

use std::time::Duration;

use suture_control::{Command, FailReason, LoopEvent, MAX_DOF, Trajectory};
use suture_lfd::blend::blend_weight;
use suture_planner::{Contact, MotionPlanner, MotionSettings, Plan};

use crate::testutil::*;

#[test]
fn executes_a_planned_primitive_and_settles_at_its_end() {
    let (h, out, join) = start(20.0);
    let plan = Plan::default_plan();
    let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
    let home = mp.home_state();
    let m = mp
        .plan(suture_planner::PrimitiveKind::Approach, 0, &home)
        .unwrap();
    let traj = Trajectory::from_motion_plan(&m);
    traj.validate(&h.robot).unwrap();
    h.send(Command::Execute {
        id: 7,
        trajectory: Box::new(traj.clone()),
    })
    .unwrap();
    let ev = wait_event(&out, |e| {
        matches!(
            e,
            LoopEvent::Completed { .. } | LoopEvent::Failed { .. } | LoopEvent::Refused { .. }
        )
    });
    assert!(matches!(ev, LoopEvent::Completed { id: 7, .. }), "{ev:?}");
    let t = latest(&out);
    let end = traj.q_at(0, traj.len() - 1);
    for (i, (a, b)) in t.arms[0].q().iter().zip(end).enumerate() {
        assert!((a - b).abs() < 6e-3, "joint {i}: {a} vs {b}");
    }
    h.send(Command::Shutdown).unwrap();
    join.join().unwrap();
}

/// [plan-truth] the loop's safety layer: a trajectory that drives the primary through the
/// secondary is abandoned at the first target inside the clearance, before it reaches the
/// robot; the arm stops short of the collision (checked with the same capsule model,
/// independently of the loop, on the arm's measured joints).
#[test]
fn a_trajectory_into_the_other_arm_is_stopped_at_the_clearance() {
    let (h, out, join) = start(5.0);
    let plan = Plan::default_plan();
    let policy = suture_planner::ClearancePolicy::default();
    let guard = suture_planner::CellClearance::new(&plan, policy).unwrap();
    h.send(Command::SetClearance(Some(Box::new(guard))))
        .unwrap();
    let robot = h.robot.clone();
    let home = robot.home().to_vec();
    let mut into = home.clone();
    into[0] = 0.0;
    into[1] = 1.2;
    into[3] = -0.3;
    let mut check = suture_planner::CellClearance::new(&plan, policy).unwrap();
    assert!(
        check.check(Contact::None, &into, &home).is_err(),
        "the end collides"
    );
    let traj = Trajectory::new(
        robot.dof(),
        vec![0.0, 4.0],
        [
            [home.clone(), into.clone()].concat(),
            [home.clone(), home.clone()].concat(),
        ],
        [vec![0.0, 0.0], vec![0.0, 0.0]],
    );
    traj.validate(&robot).unwrap();
    h.send(Command::Execute {
        id: 3,
        trajectory: Box::new(traj),
    })
    .unwrap();
    let ev = wait_event(&out, |e| {
        matches!(
            e,
            LoopEvent::Completed { .. } | LoopEvent::Failed { .. } | LoopEvent::Refused { .. }
        )
    });
    assert!(
        matches!(
            ev,
            LoopEvent::Failed {
                id: 3,
                why: FailReason::Clearance { .. },
                ..
            }
        ),
        "{ev:?}"
    );
    std::thread::sleep(Duration::from_millis(300));
    let t = latest(&out);
    let q = t.arms[0].q().to_vec();
    check
        .check(Contact::None, &q, t.arms[1].q())
        .unwrap_or_else(|v| panic!("the arm went into the clearance: {}", check.describe(&v)));
    let moved = (q[1] - home[1]).abs();
    assert!(moved > 0.1, "it moved before being stopped ({moved} rad)");
    h.send(Command::Shutdown).unwrap();
    join.join().unwrap();
}

#[test]
fn estop_mid_trajectory_stops_motion_within_a_tick_and_refuses_new_work() {
    let (h, out, join) = start(1.0);
    let robot = h.robot.clone();
    let home = robot.home().to_vec();
    let mut end = home.clone();
    end[0] += 1.0;
    let traj = Trajectory::new(
        robot.dof(),
        vec![0.0, 1.0],
        [
            [home.clone(), end].concat(),
            [home.clone(), home.clone()].concat(),
        ],
        [vec![0.0, 0.0], vec![0.0, 0.0]],
    );
    traj.validate(&robot).unwrap();
    h.send(Command::Execute {
        id: 1,
        trajectory: Box::new(traj.clone()),
    })
    .unwrap();
    wait_event(&out, |e| matches!(e, LoopEvent::Started { id: 1, .. }));
    std::thread::sleep(Duration::from_millis(300));
    h.estop();
    let ev = wait_event(&out, |e| matches!(e, LoopEvent::EStopped { .. }));
    assert!(matches!(
        ev,
        LoopEvent::EStopped {
            interrupted: Some(1),
            ..
        }
    ));
    let a = latest(&out);
    assert!(a.braked);
    assert!(a.arms[0].q[0] > home[0] + 0.01, "it was moving");
    std::thread::sleep(Duration::from_millis(200));
    let b = latest(&out);
    assert_eq!(a.arms[0].q, b.arms[0].q, "no motion after the e-stop");
    h.send(Command::Execute {
        id: 2,
        trajectory: Box::new(traj),
    })
    .unwrap();
    let ev = wait_event(&out, |e| matches!(e, LoopEvent::Refused { .. }));
    assert_eq!(
        ev,
        LoopEvent::Refused {
            id: 2,
            why: FailReason::Braked
        }
    );
    h.send(Command::Shutdown).unwrap();
    join.join().unwrap();
}

#[test]
fn a_learned_trajectory_is_blended_with_the_reference_by_32_33() {
    let (h, out, join) = start(20.0);
    let robot = h.robot.clone();
    let home = robot.home().to_vec();
    let mut end = home.clone();
    end[0] += 0.2;
    // q_LfD: the reference offset by 0.3 rad on joint 1 at every sample.
    let offset = |q: &[f64]| {
        let mut q = q.to_vec();
        q[1] += 0.3;
        q
    };
    let mut traj = Trajectory::new(
        robot.dof(),
        vec![0.0, 0.5, 1.0],
        [
            [home.clone(), home.clone(), end.clone()].concat(),
            [home.clone(), home.clone(), home.clone()].concat(),
        ],
        [vec![0.0; 3], vec![0.0; 3]],
    );
    traj.lfd[0] = Some([offset(&home), offset(&home), offset(&end)].concat());
    traj.blend_k = 0.1;
    traj.validate(&robot).unwrap();
    h.send(Command::Execute {
        id: 3,
        trajectory: Box::new(traj),
    })
    .unwrap();
    let ev = wait_event(&out, |e| {
        matches!(
            e,
            LoopEvent::Completed { .. } | LoopEvent::Failed { .. } | LoopEvent::Refused { .. }
        )
    });
    assert!(matches!(ev, LoopEvent::Completed { id: 3, .. }), "{ev:?}");
    let t = latest(&out);
    // Settled at q = w q_LfD + (1 - w) q_ref with d = ||q - q_ref|| = w 0.3 (a fixed point).
    let d = t.arms[0].q[1] - end[1];
    let w = blend_weight(0.1, d);
    assert!(d > 0.0 && (d - w * 0.3).abs() < 2e-3, "d = {d}, w = {w}");
    assert!((t.arms[0].q[0] - end[0]).abs() < 6e-3);
    // The secondary had no model: it follows the reference.
    assert!((t.arms[1].q[1] - home[1]).abs() < 1e-3);
    h.send(Command::Shutdown).unwrap();
    join.join().unwrap();
}

#[test]
fn teleop_targets_move_the_arm_and_the_watchdog_holds_it() {
    let (h, out, join) = start(1.0);
    let robot = h.robot.clone();
    let mut q = [0.0; MAX_DOF];
    q[..robot.dof()].copy_from_slice(robot.home());
    // 0.3 s of targets at 2 ms, 0.5 rad/s on joint 0.
    for _ in 0..150 {
        q[0] += 0.5 * 0.002;
        h.send(Command::Teleop {
            arm: 0,
            q,
            jaw: 0.0,
            dt_s: 0.002,
        })
        .unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    wait_event(&out, |e| matches!(e, LoopEvent::TeleopEngaged { arm: 0 }));
    let ev = wait_event(&out, |e| matches!(e, LoopEvent::TeleopHeld { .. }));
    assert_eq!(
        ev,
        LoopEvent::TeleopHeld {
            arm: 0,
            watchdog: true
        }
    );
    let a = latest(&out);
    assert!(a.arms[0].q[0] > robot.home()[0] + 0.05, "it moved");
    std::thread::sleep(Duration::from_millis(300));
    let b = latest(&out);
    assert!((a.arms[0].q[0] - b.arms[0].q[0]).abs() < 0.02);
    std::thread::sleep(Duration::from_millis(200));
    let c = latest(&out);
    assert!((b.arms[0].q[0] - c.arms[0].q[0]).abs() < 1e-4, "held");
    // A jump is refused.
    q[0] = c.arms[0].q[0] + 0.5;
    h.send(Command::Teleop {
        arm: 0,
        q,
        jaw: 0.0,
        dt_s: 0.002,
    })
    .unwrap();
    let ev = wait_event(&out, |e| matches!(e, LoopEvent::TeleopRefused { .. }));
    assert!(
        matches!(
            ev,
            LoopEvent::TeleopRefused {
                arm: 0,
                why: FailReason::StartGap { arm: 0 }
            }
        ),
        "{ev:?}"
    );
    h.send(Command::Shutdown).unwrap();
    join.join().unwrap();
}
