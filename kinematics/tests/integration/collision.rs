//! `CellCollision::clearance` against references that share nothing with its pruning: world
//! capsules rebuilt here from `Robot::forward` and `joint_frames()`, distances by sampling
//! points along every capsule axis (and, exactly, over every pair with the public pair
//! functions), gradients against central finite differences.

use std::f64::consts::FRAC_PI_2;

use nalgebra::Vector3;
use suture_kinematics::{
    Arm, ArmBodies, Attachment, BodyKind, Capsule, CellCollision, Counterpart, Error, Obstacle,
    Robot, Transform, capsule_distance, rot_z,
};

use crate::testutil::{Rng, random_q};

/// The suturing cell of the bench: two panda-wrist arms facing each other 0.6 m apart, a
/// table (z <= 0) and a 12 x 8 x 1 cm tissue pad whose top is at z = 0.12.
fn facing_cell(robot: &Robot) -> CellCollision {
    let a = Transform::from_parts(rot_z(FRAC_PI_2), Vector3::new(0.0, -0.3, 0.0));
    let b = Transform::from_parts(rot_z(-FRAC_PI_2), Vector3::new(0.0, 0.3, 0.0));
    let mut cell = CellCollision::for_robots(robot, a, robot, b).unwrap();
    cell.add_obstacle(Obstacle::HalfSpace {
        point: [0.0; 3],
        normal: [0.0, 0.0, 1.0],
    })
    .unwrap();
    cell.add_obstacle(Obstacle::Box {
        world_from_box: Transform::from_translation(0.0, 0.0, 0.115),
        half_extents_m: [0.06, 0.04, 0.005],
    })
    .unwrap();
    cell
}

/// World capsules of one arm from an independent FK call.
fn world_capsules(cell: &CellCollision, arm: Arm, q: &[f64]) -> Vec<Capsule> {
    let robot = cell.robot(arm);
    let mut ws = robot.workspace();
    robot.forward(q, &mut ws).unwrap();
    let base = *cell.world_from_base(arm);
    cell.bodies(arm)
        .bodies()
        .iter()
        .map(|b| {
            let world_from_body = match b.attachment {
                Attachment::Base => base,
                Attachment::Joint(j) => base * ws.joint_frames()[j],
            };
            let a = world_from_body.transform_point(&Vector3::from(b.capsule.a));
            let e = world_from_body.transform_point(&Vector3::from(b.capsule.b));
            Capsule::new([a.x, a.y, a.z], [e.x, e.y, e.z], b.capsule.radius_m)
        })
        .collect()
}

const SPACING_M: f64 = 0.002;

/// Points along a capsule axis no further than `SPACING_M` apart, and that spacing.
fn axis_samples(c: &Capsule) -> (Vec<Vector3<f64>>, f64) {
    let a = Vector3::from(c.a);
    let b = Vector3::from(c.b);
    let n = ((b - a).norm() / SPACING_M).ceil().max(1.0) as usize + 1;
    let pts = (0..n)
        .map(|i| a + (b - a) * (i as f64 / (n - 1) as f64))
        .collect();
    (pts, (b - a).norm() / (n - 1) as f64)
}

/// Sampled signed distance of every pair `(i, j)` and the sampling tolerance of that pair.
fn sampled_pairs(a: &[Capsule], b: &[Capsule]) -> Vec<Vec<(f64, f64)>> {
    let sa: Vec<_> = a.iter().map(axis_samples).collect();
    let sb: Vec<_> = b.iter().map(axis_samples).collect();
    a.iter()
        .zip(&sa)
        .map(|(ca, (pa, ha))| {
            b.iter()
                .zip(&sb)
                .map(|(cb, (pb, hb))| {
                    let mut m = f64::INFINITY;
                    for x in pa {
                        for y in pb {
                            m = m.min((x - y).norm_squared());
                        }
                    }
                    (m.sqrt() - ca.radius_m - cb.radius_m, 0.5 * (ha + hb))
                })
                .collect()
        })
        .collect()
}

/// Signed distance of a point to an obstacle, written out here.
fn point_obstacle(o: &Obstacle, x: &Vector3<f64>) -> f64 {
    match o {
        Obstacle::HalfSpace { point, normal } => {
            let n = Vector3::from(*normal);
            (x - Vector3::from(*point)).dot(&n) / n.norm()
        }
        Obstacle::Box {
            world_from_box,
            half_extents_m,
        } => {
            let p = world_from_box.inverse().transform_point(x);
            let q = Vector3::new(
                p.x.abs() - half_extents_m[0],
                p.y.abs() - half_extents_m[1],
                p.z.abs() - half_extents_m[2],
            );
            q.map(|v| v.max(0.0)).norm() + q.max().min(0.0)
        }
        _ => unreachable!("only these two obstacles are used"),
    }
}

fn pair_ranking(values: impl Iterator<Item = (f64, usize)>) -> ((f64, usize), f64) {
    let mut best = (f64::INFINITY, usize::MAX);
    let mut second = f64::INFINITY;
    for (d, k) in values {
        if d < best.0 {
            second = best.0;
            best = (d, k);
        } else if d < second {
            second = d;
        }
    }
    (best, second)
}

/// Exact arm-arm minimum over every non-allowed pair: ((distance, i * nb + j), second best).
fn exhaustive_arms(cell: &CellCollision, qa: &[f64], qb: &[f64]) -> ((f64, usize), f64) {
    let (a, b) = (
        world_capsules(cell, Arm::Primary, qa),
        world_capsules(cell, Arm::Secondary, qb),
    );
    let nb = b.len();
    pair_ranking((0..a.len() * nb).filter_map(|k| {
        let (i, j) = (k / nb, k % nb);
        (!cell.is_allowed(i, j)).then(|| (capsule_distance(&a[i], &b[j]).distance_m, k))
    }))
}

/// Exact environment minimum over every checked (obstacle, arm, body): key
/// `(obstacle * 2 + arm) * 64 + body`.
fn exhaustive_environment(cell: &CellCollision, qa: &[f64], qb: &[f64]) -> ((f64, usize), f64) {
    let caps = [
        world_capsules(cell, Arm::Primary, qa),
        world_capsules(cell, Arm::Secondary, qb),
    ];
    let mut all = Vec::new();
    for (k, o) in cell.obstacles().iter().enumerate() {
        for arm in Arm::BOTH {
            for (body, c) in caps[arm.index()].iter().enumerate() {
                if cell.is_obstacle_checked(arm, body, k) {
                    let d = o.distance_to_capsule(c).unwrap().distance_m;
                    all.push((d, (k * 2 + arm.index()) * 64 + body));
                }
            }
        }
    }
    pair_ranking(all.into_iter())
}

fn configs(robot: &Robot, seed: u64, count: usize) -> Vec<(Vec<f64>, Vec<f64>)> {
    let mut rng = Rng(seed);
    (0..count)
        .map(|k| {
            if k % 2 == 0 {
                (
                    random_q(robot, &mut rng, 0.0),
                    random_q(robot, &mut rng, 0.0),
                )
            } else {
                // Near home, so the instruments meet over the tissue.
                let near = |rng: &mut Rng| -> Vec<f64> {
                    robot
                        .home()
                        .iter()
                        .zip(robot.limits())
                        .map(|(h, l)| (h + 0.6 * (rng.unit() - 0.5)).clamp(l.lower, l.upper))
                        .collect()
                };
                (near(&mut rng), near(&mut rng))
            }
        })
        .collect()
}

#[test]
fn clearance_matches_brute_force_over_all_body_pairs() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut cell = facing_cell(&robot);
    cell.set_allowed_kinds(BodyKind::Jaw, BodyKind::Jaw, true);
    let l4 = cell.bodies(Arm::Primary).index_of("link4").unwrap();
    cell.set_allowed(l4, l4, true).unwrap();
    let tissue = 1;
    cell.set_obstacle_check_kind(BodyKind::Jaw, tissue, false)
        .unwrap();
    let mut ws = cell.workspace();
    let (mut negative, mut positive) = (0, 0);
    for (qa, qb) in configs(&robot, 21, 60) {
        let c = cell.clearance(&qa, &qb, &mut ws).unwrap().clone();
        let a = world_capsules(&cell, Arm::Primary, &qa);
        let b = world_capsules(&cell, Arm::Secondary, &qb);
        let nb = b.len();

        // Arm-arm, by sampling every non-allowed pair.
        let sampled = sampled_pairs(&a, &b);
        let closest = c.arms.closest.unwrap();
        let Counterpart::Body(j) = closest.other else {
            panic!("an arm-arm result names a body")
        };
        let i = closest.body;
        assert!(!cell.is_allowed(i, j));
        let mut sampled_min = f64::INFINITY;
        for (ii, row) in sampled.iter().enumerate() {
            for (jj, &(d, _)) in row.iter().enumerate() {
                if !cell.is_allowed(ii, jj) {
                    sampled_min = sampled_min.min(d);
                }
            }
        }
        let (d_ij, tol_ij) = sampled[i][j];
        assert!(
            c.arms.distance_m <= sampled_min + 1e-12,
            "{} above the sampled minimum {sampled_min}",
            c.arms.distance_m
        );
        assert!(
            d_ij <= c.arms.distance_m + tol_ij + 1e-12,
            "pair ({i}, {j}): sampled {d_ij} vs {} (tol {tol_ij})",
            c.arms.distance_m
        );
        // And exactly, over every pair.
        let ((exact, key), second) = exhaustive_arms(&cell, &qa, &qb);
        assert!((c.arms.distance_m - exact).abs() < 1e-12);
        if second - exact > 1e-9 {
            assert_eq!((i, j), (key / nb, key % nb));
        }
        // Witnesses: on the two surfaces, the normal unit and from B to A.
        let n = Vector3::from(closest.normal);
        assert!((n.norm() - 1.0).abs() < 1e-12);
        let gap = Vector3::from(closest.witness_m) - Vector3::from(closest.other_witness_m);
        if c.arms.distance_m > 0.0 {
            assert!((gap.norm() - c.arms.distance_m).abs() < 1e-9);
            assert!((gap.dot(&n) - c.arms.distance_m).abs() < 1e-9);
            positive += 1;
        } else {
            negative += 1;
        }

        // Environment, by sampling each checked body's axis against each obstacle.
        let caps = [&a, &b];
        let mut env_min = f64::INFINITY;
        let mut env_reported = None;
        let e = c.environment.closest.unwrap();
        for (k, o) in cell.obstacles().iter().enumerate() {
            for arm in Arm::BOTH {
                for (body, cap) in caps[arm.index()].iter().enumerate() {
                    if !cell.is_obstacle_checked(arm, body, k) {
                        continue;
                    }
                    let (pts, h) = axis_samples(cap);
                    let d = pts
                        .iter()
                        .map(|x| point_obstacle(o, x))
                        .fold(f64::INFINITY, f64::min)
                        - cap.radius_m;
                    env_min = env_min.min(d);
                    if (arm, body, Counterpart::Obstacle(k)) == (e.arm, e.body, e.other) {
                        env_reported = Some((d, 0.5 * h));
                    }
                }
            }
        }
        let (d_rep, tol) = env_reported.expect("the reported body is checked");
        assert!(c.environment.distance_m <= env_min + 1e-12);
        assert!(d_rep <= c.environment.distance_m + tol + 1e-12);
        let ((exact_env, _), _) = exhaustive_environment(&cell, &qa, &qb);
        assert!((c.environment.distance_m - exact_env).abs() < 1e-12);
        let _ = nb;
    }
    // Both regimes were exercised.
    assert!(
        negative >= 3 && positive >= 10,
        "{negative} overlapping, {positive} apart"
    );
}

/// Checks `grad` of `distance(q)` against central differences for every joint of one arm.
/// Joints where forward and backward differences disagree (a pair switch or a kink within
/// `h`) are skipped; returns how many joints were compared.
fn check_gradient(
    distance: &mut dyn FnMut(&[f64]) -> f64,
    q: &[f64],
    grad: &[f64],
    what: &str,
) -> usize {
    const H: f64 = 1e-6;
    let d0 = distance(q);
    let mut checked = 0;
    for k in 0..q.len() {
        let mut qp = q.to_vec();
        let mut qm = q.to_vec();
        qp[k] += H;
        qm[k] -= H;
        let (dp, dm) = (distance(&qp), distance(&qm));
        let (fwd, bwd) = ((dp - d0) / H, (d0 - dm) / H);
        if (fwd - bwd).abs() > 1e-3 {
            continue;
        }
        let central = (dp - dm) / (2.0 * H);
        assert!(
            (grad[k] - central).abs() < 1e-5,
            "{what}: joint {k}: analytic {} vs central difference {central}",
            grad[k]
        );
        checked += 1;
    }
    checked
}

#[test]
fn gradients_match_central_differences_away_from_pair_switches() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let cell = facing_cell(&robot);
    let mut ws = cell.workspace();
    let mut fd_ws = cell.workspace();
    let (mut arm_checks, mut env_checks, mut secondary_nonzero) = (0, 0, 0);
    for (qa, qb) in configs(&robot, 5, 160) {
        let c = cell.clearance(&qa, &qb, &mut ws).unwrap().clone();
        // Arm-arm: only where the best pair leads the second by a clear margin and the axes
        // are apart (a unique normal).
        let ((best, _), second) = exhaustive_arms(&cell, &qa, &qb);
        let closest = c.arms.closest.unwrap();
        let radii = cell.bodies(Arm::Primary).bodies()[closest.body]
            .capsule
            .radius_m
            + match closest.other {
                Counterpart::Body(j) => cell.bodies(Arm::Secondary).bodies()[j].capsule.radius_m,
                Counterpart::Obstacle(_) => unreachable!(),
            };
        if second - best > 2e-3 && best + radii > 1e-3 {
            let mut by_a = |q: &[f64]| cell.clearance(q, &qb, &mut fd_ws).unwrap().arms.distance_m;
            arm_checks += check_gradient(&mut by_a, &qa, c.arms.gradient(Arm::Primary), "arms/A");
            let mut by_b = |q: &[f64]| cell.clearance(&qa, q, &mut fd_ws).unwrap().arms.distance_m;
            arm_checks += check_gradient(&mut by_b, &qb, c.arms.gradient(Arm::Secondary), "arms/B");
            if c.arms
                .gradient(Arm::Secondary)
                .iter()
                .any(|g| g.abs() > 1e-3)
            {
                secondary_nonzero += 1;
            }
        }
        let ((best, _), second) = exhaustive_environment(&cell, &qa, &qb);
        if second - best > 2e-3 {
            let e = c.environment.closest.unwrap();
            let mut env = |qa: &[f64], qb: &[f64]| {
                cell.clearance(qa, qb, &mut fd_ws)
                    .unwrap()
                    .environment
                    .distance_m
            };
            // The arm not involved has a zero gradient.
            let other = match e.arm {
                Arm::Primary => Arm::Secondary,
                Arm::Secondary => Arm::Primary,
            };
            assert!(c.environment.gradient(other).iter().all(|&g| g == 0.0));
            env_checks += match e.arm {
                Arm::Primary => check_gradient(
                    &mut |q: &[f64]| env(q, &qb),
                    &qa,
                    c.environment.gradient(Arm::Primary),
                    "environment/A",
                ),
                Arm::Secondary => check_gradient(
                    &mut |q: &[f64]| env(&qa, q),
                    &qb,
                    c.environment.gradient(Arm::Secondary),
                    "environment/B",
                ),
            };
        }
    }
    assert!(
        arm_checks >= 1000 && env_checks >= 500 && secondary_nonzero >= 30,
        "{arm_checks} arm-arm and {env_checks} environment gradient entries checked, \
         {secondary_nonzero} configs with a non-zero secondary gradient"
    );
}

#[test]
fn overlapping_arms_are_negative_and_distant_arms_large() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let q = robot.home().to_vec();
    // Bases 5 cm apart, same pose: every link overlaps its twin.
    let close = CellCollision::for_robots(
        &robot,
        Transform::identity(),
        &robot,
        Transform::from_translation(0.05, 0.0, 0.0),
    )
    .unwrap();
    let mut ws = close.workspace();
    let c = close.clearance(&q, &q, &mut ws).unwrap();
    assert!(c.arms.distance_m < -0.05, "{}", c.arms.distance_m);
    let ((exact, _), _) = exhaustive_arms(&close, &q, &q);
    assert!((c.arms.distance_m - exact).abs() < 1e-12);
    // Parallel twins 5 cm apart: the thickest twin pair (two 0.06 m links) overlaps by 7 cm,
    // so the minimum is at most that.
    assert!(c.arms.distance_m <= 0.05 - 0.12 + 1e-12);
    // No obstacle: the environment result is empty.
    assert_eq!(c.environment.distance_m, f64::INFINITY);
    assert!(c.environment.closest.is_none());
    assert!(
        c.environment
            .gradient(Arm::Primary)
            .iter()
            .all(|&g| g == 0.0)
    );

    let far = CellCollision::for_robots(
        &robot,
        Transform::identity(),
        &robot,
        Transform::from_translation(10.0, 0.0, 0.0),
    )
    .unwrap();
    let mut ws = far.workspace();
    let c = far.clearance(&q, &q, &mut ws).unwrap();
    assert!(c.arms.distance_m > 8.5, "{}", c.arms.distance_m);
    let ((exact, _), _) = exhaustive_arms(&far, &q, &q);
    assert!((c.arms.distance_m - exact).abs() < 1e-12);
}

#[test]
fn allowed_pairs_and_obstacle_checks_change_what_is_reported() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut cell = facing_cell(&robot);
    let mut ws = cell.workspace();
    let q = robot.home().to_vec();
    let before = cell.clearance(&q, &q, &mut ws).unwrap().clone();
    let first = before.arms.closest.unwrap();
    let Counterpart::Body(j) = first.other else {
        panic!()
    };
    cell.set_allowed(first.body, j, true).unwrap();
    let after = cell.clearance(&q, &q, &mut ws).unwrap().clone();
    let second = after.arms.closest.unwrap();
    assert_ne!((second.body, second.other), (first.body, first.other));
    assert!(after.arms.distance_m >= before.arms.distance_m);
    // Allowing every pair leaves nothing to check.
    for i in 0..cell.bodies(Arm::Primary).len() {
        for j in 0..cell.bodies(Arm::Secondary).len() {
            cell.set_allowed(i, j, true).unwrap();
        }
    }
    let none = cell.clearance(&q, &q, &mut ws).unwrap();
    assert!(none.arms.closest.is_none() && none.arms.distance_m == f64::INFINITY);

    // Obstacles: unchecking the reported body moves the result to another one.
    let env = before.environment.closest.unwrap();
    let Counterpart::Obstacle(k) = env.other else {
        panic!()
    };
    cell.set_obstacle_check(env.arm, env.body, k, false)
        .unwrap();
    assert!(!cell.is_obstacle_checked(env.arm, env.body, k));
    let moved = cell
        .clearance(&q, &q, &mut ws)
        .unwrap()
        .environment
        .closest
        .unwrap();
    assert_ne!(
        (moved.arm, moved.body, moved.other),
        (env.arm, env.body, env.other)
    );
    // The fixed base is not checked against obstacles by default.
    assert!(!cell.is_obstacle_checked(Arm::Primary, 0, 0));
}

#[test]
fn bad_inputs_are_errors() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let mut cell = facing_cell(&robot);
    let mut ws = cell.workspace();
    let q = robot.home().to_vec();
    assert!(matches!(
        cell.clearance(&q[..9], &q, &mut ws),
        Err(Error::WrongLength {
            what: "q_primary",
            ..
        })
    ));
    let mut bad = q.clone();
    bad[4] = f64::NAN;
    assert!(matches!(
        cell.clearance(&q, &bad, &mut ws),
        Err(Error::NotFinite {
            what: "q_secondary",
            index: 4
        })
    ));
    let other = facing_cell(&robot);
    assert!(matches!(
        other.clearance(&q, &q, &mut ws),
        Err(Error::WorkspaceMismatch)
    ));
    // A clone of the cell shares its workspace layout.
    let clone = cell.clone();
    clone.clearance(&q, &q, &mut ws).unwrap();

    assert!(matches!(
        cell.set_allowed(11, 0, true),
        Err(Error::IndexOutOfRange { what: "body", .. })
    ));
    assert!(matches!(
        cell.set_obstacle_check(Arm::Primary, 0, 2, true),
        Err(Error::IndexOutOfRange {
            what: "obstacle",
            ..
        })
    ));
    assert!(matches!(
        cell.add_obstacle(Obstacle::HalfSpace {
            point: [0.0; 3],
            normal: [0.0; 3]
        }),
        Err(Error::InvalidParameter { .. })
    ));
    let table = Obstacle::HalfSpace {
        point: [0.0; 3],
        normal: [0.0, 0.0, 1.0],
    };
    while cell.obstacles().len() < suture_kinematics::MAX_OBSTACLES {
        cell.add_obstacle(table).unwrap();
    }
    assert!(matches!(
        cell.add_obstacle(table),
        Err(Error::CapacityExceeded { .. })
    ));
    // Bodies on joints the robot lacks; improper base rotations.
    let mut bodies = ArmBodies::for_robot(&robot).unwrap().bodies().to_vec();
    bodies[3].attachment = Attachment::Joint(10);
    let bodies = ArmBodies::new(bodies).unwrap();
    assert!(matches!(
        CellCollision::new(
            &robot,
            bodies,
            Transform::identity(),
            &robot,
            ArmBodies::for_robot(&robot).unwrap(),
            Transform::identity()
        ),
        Err(Error::IndexOutOfRange { index: 10, .. })
    ));
    let mut skew = Transform::identity();
    skew.rotation[(0, 1)] = 0.5;
    assert!(matches!(
        cell.set_world_from_base(Arm::Secondary, skew),
        Err(Error::InvalidParameter { .. })
    ));
}

/// The numbers the cell policy is calibrated with (printed with `--nocapture`).
#[test]
fn default_cell_at_home() {
    let robot = Robot::builtin("panda-wrist").unwrap();
    let cell = facing_cell(&robot);
    let mut ws = cell.workspace();
    let q = robot.home().to_vec();
    cell.clearance(&q, &q, &mut ws).unwrap();
    let c = ws.clearance();
    let a = c.arms.closest.unwrap();
    let Counterpart::Body(j) = a.other else {
        panic!()
    };
    let e = c.environment.closest.unwrap();
    let Counterpart::Obstacle(k) = e.other else {
        panic!()
    };
    println!(
        "home: arms {:.4} m (primary {} - secondary {}), environment {:.4} m ({:?} {} - obstacle {k}); tips at {:?} and {:?}",
        c.arms.distance_m,
        cell.bodies(Arm::Primary).bodies()[a.body].name,
        cell.bodies(Arm::Secondary).bodies()[j].name,
        c.environment.distance_m,
        e.arm,
        cell.bodies(e.arm).bodies()[e.body].name,
        (cell.world_from_base(Arm::Primary) * ws.arm_workspace(Arm::Primary).tip()).translation,
        (cell.world_from_base(Arm::Secondary) * ws.arm_workspace(Arm::Secondary).tip()).translation,
    );
    let ((exact, _), _) = exhaustive_arms(&cell, &q, &q);
    assert!((c.arms.distance_m - exact).abs() < 1e-12);
}

/// Two bodies inside one thin box: a thin segment right through it (deepest) and a fat sphere
/// just touching its top. Bounds that treat "overlapping" as "distance 0" would prune the thin
/// segment once the sphere is the best so far. Also exercises explicit bodies fixed to the base
/// and checks enabled by hand.
#[test]
fn the_deepest_of_several_penetrating_bodies_wins() {
    use suture_kinematics::Body;
    let robot = Robot::builtin("panda").unwrap();
    let body = |name: &str, capsule| Body {
        name: name.into(),
        kind: BodyKind::Link,
        attachment: Attachment::Base,
        capsule,
    };
    let bodies = ArmBodies::new(vec![
        // Centre on the top face: value 0 - 0.003.
        body("fat", Capsule::sphere([0.0, 0.0, 0.125], 0.003)),
        // value -0.005 - 0.001: straight through the 1 cm pad.
        body(
            "thin",
            Capsule::new([0.02, 0.0, 0.0], [0.02, 0.0, 0.3], 0.001),
        ),
    ])
    .unwrap();
    let far = Transform::from_translation(5.0, 0.0, 0.0);
    let mut cell = CellCollision::new(
        &robot,
        bodies.clone(),
        Transform::from_translation(0.0, 0.0, 0.0),
        &robot,
        bodies,
        far,
    )
    .unwrap();
    let pad = cell
        .add_obstacle(Obstacle::Box {
            world_from_box: Transform::from_translation(0.0, 0.0, 0.12),
            half_extents_m: [0.06, 0.04, 0.005],
        })
        .unwrap();
    for body in 0..2 {
        assert!(!cell.is_obstacle_checked(Arm::Primary, body, pad));
        cell.set_obstacle_check(Arm::Primary, body, pad, true)
            .unwrap();
    }
    let mut ws = cell.workspace();
    let q = robot.home().to_vec();
    // Twice: the second call starts from the first call's best (the thin segment).
    for _ in 0..2 {
        let c = cell.clearance(&q, &q, &mut ws).unwrap();
        let e = c.environment.closest.unwrap();
        assert_eq!(e.body, 1, "{c:?}");
        assert!((c.environment.distance_m + 0.006).abs() < 1e-12);
        // Fixed bodies: no gradient.
        assert!(
            c.environment
                .gradient(Arm::Primary)
                .iter()
                .all(|&g| g == 0.0)
        );
    }
    // The fat sphere alone.
    cell.set_obstacle_check(Arm::Primary, 1, pad, false)
        .unwrap();
    let c = cell.clearance(&q, &q, &mut ws).unwrap();
    assert_eq!(c.environment.closest.unwrap().body, 0);
    assert!((c.environment.distance_m + 0.003).abs() < 1e-12);
}
