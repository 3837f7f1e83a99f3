//! The seam without a scene: a backend with arms only (what a real driver offers), whose
//! joints follow their targets at once. The loop executes on it with no world in telemetry or
//! completions, answers tip imaging with nothing, ignores needle loading, and abandons a
//! trajectory when the link to the arms fails.

use std::sync::Arc;

use suture_control::{
    ARMS, ArmState, BackendError, Command, ControlConfig, FailReason, LoopEvent, RobotBackend,
    SceneLayout, Trajectory, build,
};
use suture_kinematics::Robot;
use suture_planner::Plan;

#[derive(Debug)]
struct Arms {
    robot: Arc<Robot>,
    state: [ArmState; ARMS],
    target: [ArmState; ARMS],
    brakes: bool,
    writes: u64,
    reads: u64,
    /// Reads from this one on fail with `Disconnected`.
    lost_after: Option<u64>,
}

impl Arms {
    fn new() -> Self {
        let robot = Arc::new(Robot::builtin("panda-wrist").unwrap());
        let s = ArmState::new(robot.dof(), robot.home());
        Self {
            robot,
            state: [s; ARMS],
            target: [s; ARMS],
            brakes: false,
            writes: 0,
            reads: 0,
            lost_after: None,
        }
    }
}

impl RobotBackend for Arms {
    fn name(&self) -> &'static str {
        "arms"
    }
    fn robot(&self) -> &Arc<Robot> {
        &self.robot
    }
    fn state(&self, arm: usize) -> &ArmState {
        &self.state[arm]
    }
    fn set_target(&mut self, arm: usize, q: &[f64], jaw: f64) -> Result<(), BackendError> {
        let t = self
            .target
            .get_mut(arm)
            .ok_or(BackendError::NoSuchArm(arm))?;
        self.robot.check_limits(q)?;
        t.q[..q.len()].copy_from_slice(q);
        t.jaw = jaw;
        Ok(())
    }
    fn hold(&mut self, arm: usize) {
        self.target[arm] = self.state[arm];
    }
    fn set_brakes(&mut self, on: bool) {
        self.brakes = on;
    }
    fn brakes(&self) -> bool {
        self.brakes
    }
    fn write(&mut self, _dt_s: f64) -> Result<(), BackendError> {
        self.writes += 1;
        Ok(())
    }
    fn read(&mut self) -> Result<(), BackendError> {
        self.reads += 1;
        if self.lost_after.is_some_and(|n| self.reads > n) {
            return Err(BackendError::Disconnected {
                what: "measured_js",
            });
        }
        if !self.brakes {
            self.state = self.target;
        }
        Ok(())
    }
}

fn trajectory(robot: &Robot, duration_s: f64) -> Trajectory {
    let home = robot.home().to_vec();
    let mut end = home.clone();
    end[0] += 0.05;
    let t = Trajectory::new(
        robot.dof(),
        vec![0.0, duration_s],
        [[home.clone(), end].concat(), [home.clone(), home].concat()],
        [vec![0.0; 2], vec![0.0; 2]],
    );
    t.validate(robot).unwrap();
    t
}

#[test]
fn a_backend_without_a_scene_executes_with_no_world_and_no_images() {
    let arms = Arms::new();
    let (h, out, mut lp) = build(Box::new(arms), ControlConfig::default());
    assert_eq!((h.backend, h.speed), ("arms", 1.0));
    h.send(Command::LoadNeedle(SceneLayout::of_plan(
        &Plan::default_plan(),
    )))
    .unwrap();
    h.send(Command::ImageTip).unwrap();
    h.send(Command::Execute {
        id: 1,
        trajectory: Box::new(trajectory(&h.robot, 0.1)),
    })
    .unwrap();
    let mut events = Vec::new();
    for _ in 0..300 {
        lp.tick();
        let frame = out.telemetry.try_recv().unwrap();
        assert!(frame.world.is_none());
        events.extend(out.events.try_iter());
    }
    assert!(lp.backend().scene().is_none());
    assert!(
        events.contains(&LoopEvent::TipImaged { image: None }),
        "{events:?}"
    );
    let done = events
        .iter()
        .find(|e| matches!(e, LoopEvent::Completed { .. }))
        .unwrap_or_else(|| panic!("{events:?}"));
    let LoopEvent::Completed { id, world, .. } = done else {
        unreachable!()
    };
    assert_eq!((*id, *world), (1, None));
}

#[test]
fn a_lost_link_abandons_the_running_trajectory() {
    let mut arms = Arms::new();
    arms.lost_after = Some(50);
    let (h, out, mut lp) = build(Box::new(arms), ControlConfig::default());
    h.send(Command::Execute {
        id: 2,
        trajectory: Box::new(trajectory(&h.robot, 1.0)),
    })
    .unwrap();
    let mut events = Vec::new();
    for _ in 0..100 {
        lp.tick();
        events.extend(out.events.try_iter());
    }
    assert!(
        // The robot's own words reach the task (`last_error`).
        events.iter().any(|e| matches!(
            e,
            LoopEvent::Failed {
                id: 2,
                why: FailReason::Robot {
                    fault: "measured_js"
                },
                ..
            }
        )),
        "{events:?}"
    );
    assert_eq!(lp.executing(), None);
}

/// Arms that cannot be read under teleoperation are not teleoperated: the loop holds them and
/// answers `TeleopRefused` with the robot's words, and a later target is a fresh engagement
/// (which the link refuses again while it is down).
#[test]
fn a_link_fault_under_teleoperation_holds_the_arm_with_the_reason() {
    let mut arms = Arms::new();
    arms.lost_after = Some(3);
    let (h, out, mut lp) = build(Box::new(arms), ControlConfig::default());
    let mut q = [0.0; suture_control::MAX_DOF];
    q[..h.robot.dof()].copy_from_slice(h.robot.home());
    let teleop = |q| Command::Teleop {
        arm: 0,
        q,
        jaw: 0.0,
        dt_s: 1e-3,
    };
    let mut events = Vec::new();
    for _ in 0..3 {
        h.send(teleop(q)).unwrap();
        lp.tick();
        events.extend(out.events.try_iter());
    }
    assert!(
        events.contains(&LoopEvent::TeleopEngaged { arm: 0 }),
        "{events:?}"
    );
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, LoopEvent::TeleopRefused { .. })),
        "{events:?}"
    );
    h.send(teleop(q)).unwrap();
    lp.tick();
    let frame = out.telemetry.try_iter().last().unwrap();
    let refused: Vec<LoopEvent> = out.events.try_iter().collect();
    assert_eq!(
        refused,
        vec![LoopEvent::TeleopRefused {
            arm: 0,
            why: FailReason::Robot {
                fault: "measured_js"
            }
        }],
    );
    assert_eq!(frame.teleop, [false, false]);
}
