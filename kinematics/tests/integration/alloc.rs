//! A counting global allocator proves the per-tick kinematics does not allocate once the
//! workspace exists. It counts per thread, so tests running in parallel do not interfere.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use suture_kinematics::{
    ActiveSet, AdaptiveIk, HapticCost, JointImpedance, PositionIk, Robot, VelocityIk,
};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only counts.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCATIONS.with(|c| c.get())
}

#[test]
fn a_control_tick_allocates_nothing_after_setup() {
    // Setup: allowed to allocate.
    let robot = Robot::builtin("panda-wrist").unwrap();
    let n = robot.dof();
    let mut ws = robot.workspace();
    let mut q = robot.home().to_vec();
    let target = *robot.forward(&q, &mut ws).unwrap();
    let mut grad = vec![0.0; n];
    let mut q_ik = vec![0.0; n];
    let mut tau = vec![0.0; n];
    let conventional = VelocityIk::conventional();
    let maximising = VelocityIk::manipulability_max(0.5);
    let adaptive = AdaptiveIk::for_robot(&robot).unwrap();
    let position = PositionIk::default();
    let cost = HapticCost::default();
    let mut impedance =
        JointImpedance::new(&vec![600.0; n], &vec![50.0; n], &vec![10.0; n]).unwrap();
    let twist = [0.01, -0.02, 0.005, 0.05, 0.0, -0.03];
    let q_target = q.clone();
    let zero = vec![0.0; n];

    let before = allocations();
    for _ in 0..10 {
        robot.forward(&q, &mut ws).unwrap();
        robot.jacobian(&q, &mut ws).unwrap();
        robot.hessian(&q, &mut ws).unwrap();
        robot.manipulability(&q, &mut ws).unwrap();
        robot
            .manipulability_gradient(&q, ActiveSet::all(n), &mut ws, &mut grad)
            .unwrap();
        let t = target.integrate_twist(&twist, 0.001);
        conventional
            .step(&robot, &mut ws, &mut q, &twist, &t, 0.001)
            .unwrap();
        maximising
            .step(&robot, &mut ws, &mut q, &[0.0; 6], &t, 0.001)
            .unwrap();
        conventional
            .step_wrist(
                &robot,
                &mut ws,
                &mut q,
                &twist,
                &t,
                0.001,
                ActiveSet::all(n),
            )
            .unwrap();
        adaptive
            .step(&robot, &mut ws, &mut q, &twist, &t, 0.001, false)
            .unwrap();
        cost.force_cue(&robot, &q, &mut ws).unwrap();
        position
            .solve(&robot, &mut ws, &target, &q, &mut q_ik)
            .unwrap();
        impedance
            .update(&q_target, &q, &zero, 0.001, &mut tau)
            .unwrap();
        // Errors on the hot path do not allocate either.
        let _ = robot.check_limits(&[f64::NAN; 10]);
    }
    let after = allocations();
    assert_eq!(
        after - before,
        0,
        "{} allocations in 10 ticks",
        after - before
    );
}
