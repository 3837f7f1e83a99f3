//! One real tick of the control loop against its 1 ms budget: both simulated arms follow a
//! learned trajectory blended with its reference (sample, the (32)-(33) blend with key
//! distances, joint-limit, velocity and clearance checks, the backend's write and read, the
//! simulated world, one telemetry frame). Target: <= 10 us.
#![allow(clippy::expect_used)]

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use suture_control::{ARMS, BlendLaw, Command, ControlConfig, KEY_SCALE_RAD, Trajectory, build};
use suture_planner::{CellClearance, ClearancePolicy, Plan};
use suture_sim::{SimCell, SimParams};

/// Both arms swing a few joints about home for `duration_s` (samples every 20 ms), with a
/// learned trajectory a little off the reference: the loop blends every period.
fn swing(home: &[f64], duration_s: f64) -> Trajectory {
    let n = home.len();
    let samples = (duration_s / 0.02) as usize + 1;
    let t_s: Vec<f64> = (0..samples).map(|k| k as f64 * 0.02).collect();
    let at = |t: f64, amp: f64| -> Vec<f64> {
        let s = (2.0 * std::f64::consts::PI * t / duration_s).sin();
        (0..n)
            .map(|i| home[i] + if i < 4 { amp * s } else { 0.0 })
            .collect()
    };
    let q: Vec<f64> = t_s.iter().flat_map(|&t| at(t, 0.08)).collect();
    let lfd: Vec<f64> = t_s.iter().flat_map(|&t| at(t, 0.09)).collect();
    let jaw = vec![0.0; samples];
    let mut tr = Trajectory::new(n, t_s, [q.clone(), q], [jaw.clone(), jaw]);
    tr.lfd = [Some(lfd.clone()), Some(lfd)];
    tr.blend_k = 0.1;
    tr.law = BlendLaw::Keys {
        scale_rad: KEY_SCALE_RAD,
    };
    tr.keys = std::array::from_fn(|_| [home, home].concat());
    debug_assert_eq!(tr.keys.len(), ARMS);
    tr
}

fn tick(c: &mut Criterion) {
    let plan = Plan::default_plan();
    let sim = SimCell::new(&plan, SimParams::default()).expect("the default cell");
    let (handle, outputs, mut lp) = build(Box::new(sim), ControlConfig::default());
    let clearance = CellClearance::new(&plan, ClearancePolicy::default()).expect("clearance");
    handle
        .send(Command::SetClearance(Some(Box::new(clearance))))
        .expect("queue");
    let home = handle.robot.home().to_vec();
    let trajectory = swing(&home, 20.0);
    trajectory
        .validate(&handle.robot)
        .expect("a valid trajectory");
    let mut id = 0;
    c.bench_function("control_tick/2x10dof_blended", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                if lp.executing().is_none() {
                    id += 1;
                    let t = Box::new(trajectory.clone());
                    let _ = handle.send(Command::Execute { id, trajectory: t });
                    // The tick that starts it is not a following tick.
                    lp.tick();
                }
                let start = Instant::now();
                lp.tick();
                total += start.elapsed();
                while outputs.telemetry.try_recv().is_ok() {}
                while outputs.events.try_recv().is_ok() {}
                while outputs.retired.try_recv().is_ok() {}
            }
            black_box(lp.executing());
            total
        });
    });
    assert!(lp.checks_clearance());
}

criterion_group!(benches, tick);
criterion_main!(benches);
