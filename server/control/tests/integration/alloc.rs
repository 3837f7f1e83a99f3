//! A counting global allocator (per thread, so parallel tests do not interfere) proves that the
//! loop's ticks allocate nothing over the seam: trajectory sampling, the checks (limits,
//! velocity, clearance), the backend's writes and reads, and the simulated world behind the
//! [`Scene`](suture_control::Scene) capability.

use suture_control::{Command, ControlConfig, Trajectory, build};
use suture_counting_alloc::{Counting, allocations};
use suture_planner::{MotionPlanner, MotionSettings, Plan, PrimitiveKind};
use suture_sim::{SimCell, SimParams};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn loop_ticks_with_the_world_allocate_nothing() {
    // Setup (allowed to allocate): a loop at 20x running approach and grasp, so the world
    // sees the jaw open, close on the needle, attach and carry it.
    let plan = Plan::default_plan();
    let params = SimParams {
        speed: 20.0,
        ..SimParams::default()
    };
    let sim = SimCell::new(&plan, params).unwrap();
    let (h, out, mut lp) = build(Box::new(sim), ControlConfig::default());
    // Every target also passes the cell's clearance check.
    h.send(Command::SetClearance(Some(Box::new(
        suture_planner::CellClearance::new(&plan, suture_planner::ClearancePolicy::default())
            .unwrap(),
    ))))
    .unwrap();
    let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
    let home = mp.home_state();
    let a = mp.plan(PrimitiveKind::Approach, 0, &home).unwrap();
    let g = mp
        .plan(PrimitiveKind::Grasp, 0, &MotionPlanner::end_state(&a))
        .unwrap();
    let mut trajectories = vec![
        Box::new(Trajectory::from_motion_plan(&a)),
        Box::new(Trajectory::from_motion_plan(&g)),
    ];
    let mut allocated = 0;
    let mut ticks = 0;
    for (id, t) in trajectories.drain(..).enumerate() {
        h.send(Command::Execute {
            id: id as u64,
            trajectory: t,
        })
        .unwrap();
        h.send(Command::ImageTip).unwrap();
        let before = allocations();
        for _ in 0..400 {
            lp.tick();
            ticks += 1;
            if lp.executing().is_none() {
                break;
            }
        }
        allocated += allocations() - before;
        // Drain outside the counted region (the loop's channels are bounded).
        while out.telemetry.try_recv().is_ok() {}
        while out.events.try_recv().is_ok() {}
        while out.retired.try_recv().is_ok() {}
    }
    assert_eq!(allocated, 0, "{allocated} allocations in {ticks} ticks");
    assert!(
        lp.checks_clearance(),
        "the clearance check ran in those ticks"
    );
    let w = lp.backend().scene().unwrap().world();
    assert_eq!(w.check.holder, Some(0), "the grasp attached the needle");
    assert!(ticks > 20, "{ticks}");
}
