//! The control loop, the simulated world and the planner's contact timing together: the
//! planned approach, grasp and insert of the default plan, the insert re-timed by
//! [`MotionPlanner::limit_tip_speed`], put the tip into the tissue within
//! [`ENTRY_TOLERANCE_M`] of the planned points (the loop's own tests, without the supervisor,
//! are in `suture-control`).

use std::time::{Duration, Instant};

use suture_control::{
    Command, ControlConfig, ControlHandle, LoopEvent, Outputs, Telemetry, Trajectory, spawn,
};
use suture_planner::{MotionPlanner, MotionSettings, Plan, PrimitiveKind};
use suture_sim::{SimCell, SimParams};

use suture_sim::ENTRY_TOLERANCE_M;

fn start(speed: f64) -> (ControlHandle, Outputs, std::thread::JoinHandle<()>) {
    let params = SimParams {
        speed,
        ..SimParams::default()
    };
    let sim = SimCell::new(&Plan::default_plan(), params).unwrap();
    spawn(Box::new(sim), ControlConfig::default()).unwrap()
}

fn latest(out: &Outputs) -> Telemetry {
    std::thread::sleep(Duration::from_millis(5));
    out.telemetry.try_iter().last().unwrap()
}

/// Executes a trajectory to its end; the frame after it completed.
fn run(h: &ControlHandle, out: &Outputs, id: u64, t: Trajectory) -> Telemetry {
    t.validate(&h.robot).unwrap();
    h.send(Command::Execute {
        id,
        trajectory: Box::new(t),
    })
    .unwrap();
    let until = Instant::now() + Duration::from_secs(20);
    while Instant::now() < until {
        for ev in out.events.try_iter() {
            match ev {
                LoopEvent::Completed { .. } => return latest(out),
                LoopEvent::Failed { .. } | LoopEvent::Refused { .. } => panic!("{ev:?}"),
                _ => {}
            }
        }
        while out.telemetry.try_recv().is_ok() {}
        std::thread::sleep(Duration::from_millis(1));
    }
    panic!("trajectory {id} did not complete");
}

#[test]
fn grasp_and_insert_through_the_loop_hit_the_planned_points() {
    let (h, out, join) = start(50.0);
    let plan = Plan::default_plan();
    let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
    let mut state = mp.home_state();
    let mut id = 0;
    for kind in [
        PrimitiveKind::Approach,
        PrimitiveKind::Grasp,
        PrimitiveKind::Insert,
    ] {
        let mut m = mp.plan(kind, 0, &state).unwrap();
        state = MotionPlanner::end_state(&m);
        id += 1;
        if kind == PrimitiveKind::Insert {
            mp.limit_tip_speed(&mut m).unwrap();
        }
        let traj = Trajectory::from_motion_plan(&m);
        let t = run(&h, &out, id, traj);
        let w = t.world.unwrap();
        eprintln!("{kind:?}: {:?}", w.check);
    }
    let t = latest(&out);
    let c = t.world.unwrap().check;
    let s = plan.stitches[0];
    let ins = plan.to_world(s.insertion_cm);
    let exit = plan.to_world(s.exit_cm);
    let e = nalgebra::Point3::from(c.entry_m.unwrap());
    let x = nalgebra::Point3::from(c.exit_m.unwrap());
    eprintln!(
        "entry {e} vs {ins}: {:.3} mm; exit {x} vs {exit}: {:.3} mm",
        (e - ins).norm() * 1e3,
        (x - exit).norm() * 1e3
    );
    assert_eq!(c.holder, Some(0));
    let tol = ENTRY_TOLERANCE_M;
    assert!((e - ins).norm() < tol && (x - exit).norm() < tol);
    h.send(Command::Shutdown).unwrap();
    join.join().unwrap();
}
