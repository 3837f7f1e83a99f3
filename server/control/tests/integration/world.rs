//! The loop with the simulated world behind the [`Scene`](suture_control::Scene) capability:
//! needle loading through [`Command::LoadNeedle`] and grasps that the world judges.

use suture_control::{Command, SceneLayout, Trajectory};
use suture_planner::{MotionPlanner, MotionSettings, Plan, PrimitiveKind};

use crate::testutil::*;

#[test]
fn a_grasp_where_the_needle_is_not_grasps_nothing() {
    // The assistant puts the needle 1 cm off the planned stand: the planned grasp closes
    // the jaw on air.
    let (h, out, join) = start(50.0);
    let plan = Plan::default_plan();
    let mut scene = SceneLayout::of_plan(&plan);
    scene.stand.translation.vector.x += 0.01;
    h.send(Command::LoadNeedle(scene)).unwrap();
    let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
    let mut state = mp.home_state();
    for (id, kind) in [PrimitiveKind::Approach, PrimitiveKind::Grasp]
        .into_iter()
        .enumerate()
    {
        let m = mp.plan(kind, 0, &state).unwrap();
        state = MotionPlanner::end_state(&m);
        run(&h, &out, id as u64, Trajectory::from_motion_plan(&m));
    }
    let w = latest(&out).world.unwrap();
    assert_eq!(w.check.holder, None);
    assert_eq!(w.check.needles_loaded, 2);
    let stand = scene.stand.translation.vector;
    assert!(
        (w.needle.position_m[0] - stand.x).abs() < 1e-12,
        "the needle stayed"
    );
    h.send(Command::Shutdown).unwrap();
    join.join().unwrap();
}
