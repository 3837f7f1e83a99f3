//! `suture kinematics ...`: forward/inverse kinematics, the Jacobian, the configuration search
//! and the thesis experiments, on a built-in robot or a URDF file. Output is one JSON object on
//! stdout (tables for the experiments); bad input is one line on stderr and exit code 2.

use std::process::ExitCode;

use anyhow::{Context, bail};
use serde_json::json;
use suture_kinematics::{
    AdaptiveIk, ConfigSearch, Error as KinError, PegAndRing, PositionIk, Robot, Speed, Transform,
};

/// Which robot: a built-in name or a URDF path.
#[derive(Debug, clap::Args)]
pub struct RobotArg {
    /// A built-in robot (panda, panda-wrist, ur3-wrist, dvrk-psm) or the path of a URDF file.
    #[arg(long)]
    robot: String,
    /// Tip link for a URDF (default: its single leaf link).
    #[arg(long)]
    tip: Option<String>,
}

/// Kinematics subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Forward kinematics: prints {"robot","frame","pose"} (pose: 4x4, rows).
    Fk {
        #[command(flatten)]
        robot: RobotArg,
        /// Joint angles (rad), comma-separated, one per joint.
        #[arg(long, allow_hyphen_values = true)]
        q: String,
    },
    /// The geometric Jacobian of the tip (rows vx vy vz wx wy wz, base axes) and mu.
    Jacobian {
        #[command(flatten)]
        robot: RobotArg,
        /// Joint angles (rad), comma-separated.
        #[arg(long, allow_hyphen_values = true)]
        q: String,
    },
    /// Position IK for a 4x4 target (16 values, row-major); exit 0 converged, 2 not.
    Ik {
        #[command(flatten)]
        robot: RobotArg,
        /// Target tip pose, 16 comma-separated values (row-major homogeneous matrix).
        #[arg(long, allow_hyphen_values = true)]
        target: String,
        /// Start configuration (default: the robot's home).
        #[arg(long, allow_hyphen_values = true)]
        seed: Option<String>,
    },
    /// Thesis 4.2.2: propose fast/medium/slow 6-joint active sets at the home pose.
    ChooseConfigs {
        #[command(flatten)]
        robot: RobotArg,
    },
    /// Thesis Table 4: conventional vs manipulability-maximising IK on a peg-and-ring replay.
    Experiment {
        #[command(flatten)]
        robot: RobotArg,
        /// Start pose: `tucked` (panda-wrist only), `home`, or comma-separated joint angles.
        #[arg(long, default_value = "tucked", allow_hyphen_values = true)]
        start: String,
        /// Pick-and-place moves.
        #[arg(long, default_value_t = 4)]
        moves: usize,
        /// Nullspace gain k of (28).
        #[arg(long, default_value_t = 5.0)]
        k: f64,
    },
    /// Thesis 4.2.3.1: adaptive IK on a linear-speed ramp 0.15 -> -0.15 m/s; prints the switches
    /// and the joint-velocity jumps at them.
    Ramp {
        #[command(flatten)]
        robot: RobotArg,
    },
}

/// Runs a kinematics subcommand.
///
/// # Errors
/// Bad input (unknown robot, malformed URDF, wrong joint count, NaN) as an error the binary
/// prints on one line with exit code 2.
pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    match cmd {
        Command::Fk { robot, q } => {
            let robot = load(&robot)?;
            let q = parse_list("--q", &q, Some(robot.dof()))?;
            warn_outside_limits(&robot, &q);
            let mut ws = robot.workspace();
            let tip = robot.forward(&q, &mut ws).map_err(bad)?;
            print_json(&json!({
                "robot": robot.name(),
                "frame": frame_name(&robot),
                "pose": pose_rows(tip),
            }));
            Ok(ExitCode::SUCCESS)
        }
        Command::Jacobian { robot, q } => {
            let robot = load(&robot)?;
            let q = parse_list("--q", &q, Some(robot.dof()))?;
            warn_outside_limits(&robot, &q);
            let mut ws = robot.workspace();
            robot.jacobian(&q, &mut ws).map_err(bad)?;
            let rows: Vec<Vec<f64>> = (0..6)
                .map(|r| (0..robot.dof()).map(|j| ws.jacobian_at(r, j)).collect())
                .collect();
            let mu = robot.manipulability(&q, &mut ws).map_err(bad)?;
            print_json(&json!({ "jacobian": rows, "manipulability": mu }));
            Ok(ExitCode::SUCCESS)
        }
        Command::Ik {
            robot,
            target,
            seed,
        } => {
            let robot = load(&robot)?;
            let t = parse_list("--target", &target, Some(16))?;
            let mut m = [0.0; 16];
            m.copy_from_slice(&t);
            let target = Transform::from_row_major_4x4(&m).map_err(bad)?;
            let seed = match seed {
                Some(s) => parse_list("--seed", &s, Some(robot.dof()))?,
                None => robot.home().to_vec(),
            };
            let mut ws = robot.workspace();
            let mut q = vec![0.0; robot.dof()];
            let (converged, iterations, ep, er) =
                match PositionIk::default().solve(&robot, &mut ws, &target, &seed, &mut q) {
                    Ok(s) => (
                        true,
                        s.iterations,
                        s.position_error_m,
                        s.orientation_error_rad,
                    ),
                    Err(KinError::IkNotConverged {
                        iterations,
                        position_error_m,
                        orientation_error_rad,
                    }) => (false, iterations, position_error_m, orientation_error_rad),
                    Err(e) => return Err(bad(e)),
                };
            print_json(&json!({
                "q": q,
                "converged": converged,
                "position_error_m": ep,
                "orientation_error_rad": er,
                "iterations": iterations,
            }));
            Ok(if converged {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(2)
            })
        }
        Command::ChooseConfigs { robot } => {
            let robot = load(&robot)?;
            let p = ConfigSearch::default()
                .run(&robot, robot.home())
                .map_err(bad)?;
            let names: Vec<&str> = robot.joint_names().collect();
            let set = |r: &suture_kinematics::RankedSet| {
                let idx: Vec<usize> = r.set.indices().collect();
                json!({
                    "joints": idx,
                    "joint_names": idx.iter().map(|&i| names[i]).collect::<Vec<_>>(),
                    "manipulability": r.manipulability,
                })
            };
            print_json(&json!({
                "robot": robot.name(),
                "home": robot.home(),
                "fast": set(&p.fast),
                "medium": set(&p.medium),
                "slow": set(&p.slow),
                "tested": p.ranked.len(),
                "following": p.ranked.iter().filter(|r| r.follows).count(),
            }));
            Ok(ExitCode::SUCCESS)
        }
        Command::Experiment {
            robot,
            start,
            moves,
            k,
        } => {
            let robot = load(&robot)?;
            let q0 = match start.as_str() {
                "tucked" if robot.name() == "panda-wrist" => PegAndRing::TUCKED_START.to_vec(),
                "tucked" => bail!("--start tucked is defined for panda-wrist; use home or angles"),
                "home" => robot.home().to_vec(),
                list => parse_list("--start", list, Some(robot.dof()))?,
            };
            let settings = PegAndRing {
                moves,
                nullspace_gain: k,
                ..Default::default()
            };
            let r = settings.run(&robot, &q0).map_err(bad)?;
            println!(
                "Table 4 replay: {} on {moves} pick-and-place moves, {} steps at {} Hz, k = {k}, start {start}",
                robot.name(),
                r.steps,
                1.0 / settings.dt_s
            );
            println!("| kinematics                  | mean manipulability |");
            println!("|-----------------------------|---------------------|");
            println!(
                "| conventional (16)-(19)      | {:>19.4} |",
                r.mean_mu_conventional
            );
            println!(
                "| manipulability max (28)     | {:>19.4} |",
                r.mean_mu_maximised
            );
            println!("| ratio                       | {:>18.3}x |", r.ratio);
            println!(
                "largest tip difference between the runs: {:.3e} m, {:.3e} rad; largest tracking error {:.3e} m",
                r.max_position_difference_m,
                r.max_orientation_difference_rad,
                r.max_tracking_error_m
            );
            println!("thesis: 0.3237 -> 0.5726 (1.77x), end-effector pose unchanged");
            Ok(ExitCode::SUCCESS)
        }
        Command::Ramp { robot } => {
            let robot = load(&robot)?;
            ramp(&robot)?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn ramp(robot: &Robot) -> anyhow::Result<()> {
    let adaptive = AdaptiveIk::for_robot(robot).map_err(bad)?;
    let mut ws = robot.workspace();
    let mut q = robot.home().to_vec();
    let mut target = *robot.forward(&q, &mut ws).map_err(bad)?;
    let (dt, steps) = (0.008, 500);
    let mut prev_q = q.clone();
    let mut prev_dq = vec![0.0; q.len()];
    let mut last: Option<Speed> = None;
    let mut peak: f64 = 0.0;
    println!("| t (s) | v (m/s) | switch           | largest joint-velocity jump (rad/s) |");
    println!("|-------|---------|------------------|-------------------------------------|");
    for k in 0..=steps {
        let v = 0.15 - 0.30 * k as f64 / steps as f64;
        let twist = [v, 0.0, 0.0, 0.0, 0.0, 0.0];
        target = target.integrate_twist(&twist, dt);
        let r = adaptive
            .step(robot, &mut ws, &mut q, &twist, &target, dt, false)
            .map_err(bad)
            .with_context(|| format!("at t = {:.3} s", k as f64 * dt))?;
        let dq: Vec<f64> = q.iter().zip(&prev_q).map(|(a, b)| (a - b) / dt).collect();
        if let Some(prev) = last.filter(|&p| p != r.used) {
            let jump = dq
                .iter()
                .zip(&prev_dq)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            peak = peak.max(jump);
            println!(
                "| {:5.3} | {v:7.3} | {:>6} -> {:<6} | {jump:35.3} |",
                k as f64 * dt,
                prev.as_str(),
                r.used.as_str()
            );
        }
        last = Some(r.used);
        prev_q.copy_from_slice(&q);
        prev_dq = dq;
    }
    println!("peak joint-velocity jump at a switch: {peak:.3} rad/s (thesis, UR3: 0.16 rad/s)");
    Ok(())
}

fn frame_name(robot: &Robot) -> &'static str {
    if robot.tip_name().contains("flange") {
        "flange"
    } else {
        "tip"
    }
}

fn pose_rows(t: &Transform) -> Vec<Vec<f64>> {
    t.to_row_major_4x4()
        .chunks(4)
        .map(<[f64]>::to_vec)
        .collect()
}

fn load(arg: &RobotArg) -> anyhow::Result<Robot> {
    let path = std::path::Path::new(&arg.robot);
    let is_file = arg.robot.ends_with(".urdf") || path.is_file();
    if !is_file {
        if arg.tip.is_some() {
            bail!("--tip is for URDF files; built-in robots have a fixed tip");
        }
        return Robot::builtin(&arg.robot).map_err(bad);
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read URDF {}", path.display()))?;
    Robot::from_urdf_str(&text, arg.tip.as_deref())
        .map_err(bad)
        .with_context(|| format!("in {}", path.display()))
}

fn parse_list(flag: &str, s: &str, expected: Option<usize>) -> anyhow::Result<Vec<f64>> {
    let values = s
        .split(',')
        .map(str::trim)
        .enumerate()
        .map(|(i, v)| {
            let x: f64 = v
                .parse()
                .with_context(|| format!("{flag}: value {} ({v:?}) is not a number", i + 1))?;
            if !x.is_finite() {
                bail!("{flag}: value {} is not finite ({v})", i + 1);
            }
            Ok(x)
        })
        .collect::<anyhow::Result<Vec<f64>>>()?;
    if let Some(n) = expected.filter(|&n| n != values.len()) {
        bail!("{flag}: expected {n} values, got {}", values.len());
    }
    Ok(values)
}

fn warn_outside_limits(robot: &Robot, q: &[f64]) {
    if let Err(e) = robot.check_limits(q) {
        eprintln!("note: {e} (FK is still well defined)");
    }
}

fn bad(e: KinError) -> anyhow::Error {
    anyhow::Error::new(e)
}

fn print_json(v: &serde_json::Value) {
    println!("{v}");
}
