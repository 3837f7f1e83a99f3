//! Helpers: a loop on the simulated cell, waiting for events, the latest frame.

use std::time::{Duration, Instant};

use suture_control::{
    Command, ControlConfig, ControlHandle, LoopEvent, Outputs, Telemetry, Trajectory, spawn,
};
use suture_planner::Plan;
use suture_sim::{SimCell, SimParams};

pub fn start(speed: f64) -> (ControlHandle, Outputs, std::thread::JoinHandle<()>) {
    let plan = Plan::default_plan();
    let params = SimParams {
        speed,
        ..SimParams::default()
    };
    let sim = SimCell::new(&plan, params).unwrap();
    spawn(Box::new(sim), ControlConfig::default()).unwrap()
}

pub fn wait_event(out: &Outputs, pred: impl Fn(&LoopEvent) -> bool) -> LoopEvent {
    let until = Instant::now() + Duration::from_secs(20);
    while Instant::now() < until {
        while let Ok(ev) = out.events.try_recv() {
            if pred(&ev) {
                return ev;
            }
        }
        while out.telemetry.try_recv().is_ok() {}
        std::thread::sleep(Duration::from_millis(1));
    }
    panic!("no such event");
}

pub fn latest(out: &Outputs) -> Telemetry {
    std::thread::sleep(Duration::from_millis(5));
    let mut last = None;
    while let Ok(t) = out.telemetry.try_recv() {
        last = Some(t);
    }
    last.unwrap()
}

/// Executes a trajectory to its end; the frame after it completed.
pub fn run(h: &ControlHandle, out: &Outputs, id: u64, t: Trajectory) -> Telemetry {
    t.validate(&h.robot).unwrap();
    h.send(Command::Execute {
        id,
        trajectory: Box::new(t),
    })
    .unwrap();
    let ev = wait_event(out, |e| {
        matches!(
            e,
            LoopEvent::Completed { .. } | LoopEvent::Failed { .. } | LoopEvent::Refused { .. }
        )
    });
    assert!(matches!(ev, LoopEvent::Completed { .. }), "{ev:?}");
    latest(out)
}
