//! Criterion benches of the kinematics hot paths, grouped by robot size. FK + Jacobian is
//! measured beside the `k` crate on the same URDF in the same run; the ratio is printed.
//! Absolute ns per call print so they can be set beside Pinocchio's (issue 2 lists them).
// Benches run on our own fixed inputs; a failure there is a bug to see at once.
#![allow(clippy::expect_used)]

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;
use suture_kinematics::{
    ActiveSet, Arm, CellCollision, Counterpart, Obstacle, PositionIk, Robot, Transform, VelocityIk,
    rot_z,
};

fn random_q(robot: &Robot, seed: &mut u64) -> Vec<f64> {
    robot
        .limits()
        .iter()
        .map(|l| {
            *seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            l.lower + ((*seed >> 11) as f64 / (1u64 << 53) as f64) * (l.upper - l.lower)
        })
        .collect()
}

fn k_chain(name: &str) -> (k::SerialChain<f64>, std::path::PathBuf) {
    let path =
        std::env::temp_dir().join(format!("suture-bench-{name}-{}.urdf", std::process::id()));
    std::fs::write(&path, Robot::builtin_urdf(name).expect("built-in")).expect("write temp URDF");
    let chain = k::Chain::<f64>::from_urdf_file(&path).expect("k loads our URDF");
    let robot = Robot::builtin(name).expect("built-in");
    let tip = chain.find_link(robot.tip_name()).expect("tip link");
    (k::SerialChain::from_end(tip), path)
}

/// Mean ns per call of `f` over `iters` calls (for the printed side-by-side ratio).
fn ns_per_call(iters: u32, mut f: impl FnMut()) -> f64 {
    for _ in 0..iters / 10 {
        f();
    }
    let t = Instant::now();
    for _ in 0..iters {
        f();
    }
    t.elapsed().as_nanos() as f64 / iters as f64
}

fn fk_jacobian(c: &mut Criterion) {
    let mut g = c.benchmark_group("fk_jacobian");
    for (name, label) in [("panda", "7dof"), ("panda-wrist", "10dof")] {
        let robot = Robot::builtin(name).expect("built-in");
        let mut ws = robot.workspace();
        let mut seed = 1;
        let q = random_q(&robot, &mut seed);
        g.bench_function(format!("suture/{label}"), |b| {
            b.iter(|| {
                robot.jacobian(black_box(&q), &mut ws).expect("valid q");
                black_box(ws.jacobian()[0][0])
            })
        });
        let (serial, path) = k_chain(name);
        g.bench_function(format!("k/{label}"), |b| {
            b.iter(|| {
                serial.set_joint_positions_unchecked(black_box(&q));
                black_box(k::jacobian(&serial))
            })
        });
        let ours = ns_per_call(200_000, || {
            robot.jacobian(black_box(&q), &mut ws).expect("valid q");
            black_box(ws.jacobian()[0][0]);
        });
        let theirs = ns_per_call(50_000, || {
            serial.set_joint_positions_unchecked(black_box(&q));
            black_box(k::jacobian(&serial));
        });
        println!(
            "fk+jacobian {label}: suture {ours:.0} ns, k {theirs:.0} ns, suture is {:.1}x faster",
            theirs / ours
        );
        let _ = std::fs::remove_file(path);
    }
    g.finish();
}

fn hessian_gradient(c: &mut Criterion) {
    let mut g = c.benchmark_group("hessian_gradient");
    for (name, label) in [("panda", "7dof"), ("panda-wrist", "10dof")] {
        let robot = Robot::builtin(name).expect("built-in");
        let n = robot.dof();
        let mut ws = robot.workspace();
        let mut seed = 2;
        let q = random_q(&robot, &mut seed);
        let mut grad = vec![0.0; n];
        g.bench_function(format!("hessian/{label}"), |b| {
            b.iter(|| {
                robot.hessian(black_box(&q), &mut ws).expect("valid q");
                black_box(ws.hessian_at(0, 1)[0])
            })
        });
        g.bench_function(format!("fk+jacobian+dmu/{label}"), |b| {
            b.iter(|| {
                black_box(
                    robot
                        .manipulability_gradient(
                            black_box(&q),
                            ActiveSet::all(n),
                            &mut ws,
                            &mut grad,
                        )
                        .expect("valid q"),
                )
            })
        });
    }
    g.finish();
}

fn manipulability_step(c: &mut Criterion) {
    let robot = Robot::builtin("panda-wrist").expect("built-in");
    let mut ws = robot.workspace();
    let q0 = robot.home().to_vec();
    let target = *robot.forward(&q0, &mut ws).expect("home");
    let ik = VelocityIk::manipulability_max(0.5);
    let conventional = VelocityIk::conventional();
    let mut q = q0.clone();
    let twist = [0.01, 0.0, -0.01, 0.0, 0.05, 0.0];
    let mut g = c.benchmark_group("ik_step");
    g.bench_function("manipulability_max/10dof", |b| {
        b.iter(|| {
            q.copy_from_slice(&q0);
            black_box(
                ik.step(&robot, &mut ws, &mut q, black_box(&twist), &target, 0.001)
                    .expect("step"),
            )
        })
    });
    g.bench_function("conventional/10dof", |b| {
        b.iter(|| {
            q.copy_from_slice(&q0);
            black_box(
                conventional
                    .step(&robot, &mut ws, &mut q, black_box(&twist), &target, 0.001)
                    .expect("step"),
            )
        })
    });
    g.finish();
}

fn position_ik(c: &mut Criterion) {
    let robot = Robot::builtin("panda").expect("built-in");
    let mut ws = robot.workspace();
    let ik = PositionIk::default();
    let mut seed = 3;
    let targets: Vec<_> = (0..1000)
        .map(|_| {
            let q = random_q(&robot, &mut seed);
            *robot.forward(&q, &mut ws).expect("q")
        })
        .collect();
    let mut q = vec![0.0; 7];
    // Success rate and mean time over the same 1000 targets, printed once.
    let t = Instant::now();
    let ok = targets
        .iter()
        .filter(|target| {
            ik.solve(&robot, &mut ws, target, robot.home(), &mut q)
                .is_ok()
        })
        .count();
    let mean_us = t.elapsed().as_secs_f64() * 1e6 / targets.len() as f64;
    println!(
        "position IK (panda, 1000 random reachable targets): {ok}/1000 converged ({:.1} %), {mean_us:.1} us mean per solve",
        ok as f64 / 10.0
    );
    let mut i = 0;
    c.bench_function("position_ik/7dof", |b| {
        b.iter(|| {
            i = (i + 1) % targets.len();
            black_box(
                ik.solve(&robot, &mut ws, &targets[i], robot.home(), &mut q)
                    .is_ok(),
            )
        })
    });
}

/// Two facing panda-wrist arms 0.6 m apart (y = -0.3 with yaw +90 deg, y = +0.3 with yaw
/// -90 deg, base z = 0), the table z <= 0 and a 12 x 8 x 1 cm tissue pad with its top at
/// z = 0.12, centred at the origin; every arm-arm pair and every moving body checked.
fn collision(c: &mut Criterion) {
    let robot = Robot::builtin("panda-wrist").expect("built-in");
    let a = Transform::from_parts(
        rot_z(std::f64::consts::FRAC_PI_2),
        Vector3::new(0.0, -0.3, 0.0),
    );
    let b = Transform::from_parts(
        rot_z(-std::f64::consts::FRAC_PI_2),
        Vector3::new(0.0, 0.3, 0.0),
    );
    let mut cell = CellCollision::for_robots(&robot, a, &robot, b).expect("cell");
    cell.add_obstacle(Obstacle::HalfSpace {
        point: [0.0; 3],
        normal: [0.0, 0.0, 1.0],
    })
    .expect("table");
    cell.add_obstacle(Obstacle::Box {
        world_from_box: Transform::from_translation(0.0, 0.0, 0.115),
        half_extents_m: [0.06, 0.04, 0.005],
    })
    .expect("tissue");
    let mut ws = cell.workspace();
    // Home and three configurations around it (+-0.3 rad per joint, inside the limits).
    let home = robot.home().to_vec();
    let mut seed = 4;
    let mut around = || -> Vec<f64> {
        random_q(&robot, &mut seed)
            .iter()
            .zip(&home)
            .zip(robot.limits())
            .map(|((r, h), l)| {
                let u = (r - l.lower) / (l.upper - l.lower);
                (h + 0.6 * (u - 0.5)).clamp(l.lower, l.upper)
            })
            .collect()
    };
    let mut configs = vec![(home.clone(), home.clone())];
    for _ in 0..3 {
        configs.push((around(), around()));
    }
    for (qa, qb) in &configs {
        let r = cell.clearance(qa, qb, &mut ws).expect("valid q");
        let name = |arm: Arm, i: usize| cell.bodies(arm).bodies()[i].name.as_str();
        let arms = r.arms.closest.expect("pairs are checked");
        let env = r.environment.closest.expect("obstacles are checked");
        let (Counterpart::Body(j), Counterpart::Obstacle(k)) = (arms.other, env.other) else {
            unreachable!("arm-arm names a body, environment an obstacle")
        };
        println!(
            "clearance: arms {:+.4} m ({} - {}), environment {:+.4} m ({:?} {} - obstacle {k})",
            r.arms.distance_m,
            name(Arm::Primary, arms.body),
            name(Arm::Secondary, j),
            r.environment.distance_m,
            env.arm,
            name(env.arm, env.body),
        );
    }
    let mut g = c.benchmark_group("collision");
    let mut i = 0;
    g.bench_function("clearance/panda-wrist-x2", |bench| {
        bench.iter(|| {
            i = (i + 1) % configs.len();
            let (qa, qb) = &configs[i];
            let r = cell
                .clearance(black_box(qa), black_box(qb), &mut ws)
                .expect("valid q");
            black_box(r.arms.distance_m + r.environment.distance_m)
        })
    });
    g.bench_function("clearance/panda-wrist-x2/home", |bench| {
        bench.iter(|| {
            let r = cell
                .clearance(black_box(&home), black_box(&home), &mut ws)
                .expect("valid q");
            black_box(r.arms.distance_m + r.environment.distance_m)
        })
    });
    // FK of both arms alone, for the share of the query that is kinematics.
    let mut ws_a = robot.workspace();
    let mut ws_b = robot.workspace();
    g.bench_function("fk-only/panda-wrist-x2", |bench| {
        bench.iter(|| {
            i = (i + 1) % configs.len();
            let (qa, qb) = &configs[i];
            robot.forward(black_box(qa), &mut ws_a).expect("valid q");
            robot.forward(black_box(qb), &mut ws_b).expect("valid q");
            black_box(ws_a.tip().translation[0] + ws_b.tip().translation[0])
        })
    });
    g.finish();
}

criterion_group!(
    benches,
    fk_jacobian,
    hessian_gradient,
    manipulability_step,
    position_ik,
    collision
);
criterion_main!(benches);
