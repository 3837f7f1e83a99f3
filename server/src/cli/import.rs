//! `suture import lerobot`: a LeRobot dataset (v2.0, v2.1, v3.0) into recordings with primitive
//! segment events, which `suture export` and `suture train` then use like any demonstration.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use suture_kinematics::Robot;
use suture_recordings::import::{ImportMap, ImportOptions, RobotJoint, import_lerobot};
use suture_recordings::lerobot::Dataset;

/// `suture import ...`.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// A LeRobot dataset folder (codebase v2.0, v2.1 or v3.0): one MCAP recording per episode,
    /// segments from its tasks (or a column), joints by name or through --map.
    Lerobot(LerobotArgs),
}

/// `suture import lerobot` arguments.
#[derive(Debug, clap::Args)]
pub struct LerobotArgs {
    /// The dataset folder (holding meta/info.json).
    dataset: PathBuf,
    /// Output folder for the recordings (`episode_000000.mcap`, ...).
    #[arg(long)]
    out: PathBuf,
    /// A TOML map file: arm, segment_by, [primitives], [joints], [fields] (README: Import).
    #[arg(long)]
    map: Option<PathBuf>,
    /// The robot model the joints are mapped onto: panda, panda-wrist, ur3-wrist, dvrk-psm or a URDF
    /// file (default: the dataset's robot_type when it is a built-in model, else panda-wrist).
    #[arg(long)]
    robot: Option<String>,
    /// Tip link of a URDF --robot with more than one leaf.
    #[arg(long)]
    tip: Option<String>,
    /// Print the import report as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Runs `suture import`.
pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    match cmd {
        Command::Lerobot(args) => lerobot(args),
    }
}

fn load_robot(name: &str, tip: Option<&str>) -> anyhow::Result<(Robot, String, Option<String>)> {
    let path = std::path::Path::new(name);
    if name.ends_with(".urdf") || path.is_file() {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read URDF {}", path.display()))?;
        let robot = Robot::from_urdf_str(&text, tip)
            .with_context(|| format!("robot model {}", path.display()))?;
        let model = path
            .file_stem()
            .map_or_else(|| name.to_owned(), |s| s.to_string_lossy().into_owned());
        return Ok((robot, model, Some(text)));
    }
    anyhow::ensure!(
        tip.is_none(),
        "--tip is for URDF files; built-in robots have a fixed tip"
    );
    let robot = Robot::builtin(name).with_context(|| format!("--robot {name}"))?;
    Ok((
        robot,
        name.to_owned(),
        Robot::builtin_urdf(name).map(str::to_owned),
    ))
}

fn lerobot(args: LerobotArgs) -> anyhow::Result<ExitCode> {
    let map = match &args.map {
        Some(f) => {
            let text = std::fs::read_to_string(f)
                .with_context(|| format!("reading map file {}", f.display()))?;
            ImportMap::parse_toml(&text, &f.display().to_string())?
        }
        None => ImportMap::default(),
    };
    let robot_name = match &args.robot {
        Some(r) => r.clone(),
        None => {
            // The dataset's robot_type when it names a built-in model (suture's own exports).
            let ds = Dataset::open(&args.dataset)
                .with_context(|| format!("reading {}", args.dataset.display()))?;
            ds.robot_type
                .filter(|t| Robot::builtin_urdf(t).is_some())
                .unwrap_or_else(|| "panda-wrist".to_owned())
        }
    };
    let (robot, robot_model, urdf) = load_robot(&robot_name, args.tip.as_deref())?;
    let joints = robot
        .joint_names()
        .zip(robot.limits())
        .map(|(name, l)| RobotJoint {
            name: name.to_owned(),
            lower: l.lower,
            upper: l.upper,
        })
        .collect();
    let opts = ImportOptions {
        dataset: args.dataset.clone(),
        out_dir: args.out.clone(),
        map,
        robot_model,
        joints,
        urdf,
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
    };
    let show = !args.quiet && std::io::stderr().is_terminal();
    let started = std::time::Instant::now();
    let mut bar = |done: usize, total: usize| {
        if show {
            eprint!("\rimported {done}/{total} episodes");
        }
    };
    let report = import_lerobot(&opts, &mut bar)
        .with_context(|| format!("importing {}", args.dataset.display()))?;
    if show {
        eprintln!();
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    if !args.quiet {
        let segments: usize = report.episodes.iter().map(|e| e.segments.len()).sum();
        eprintln!(
            "imported {} episodes ({} frames, {} segments) from LeRobot {} at {} fps into {} in {:.2} s{}",
            report.episodes.len(),
            report.frames,
            segments,
            report.codebase_version,
            report.fps,
            args.out.display(),
            started.elapsed().as_secs_f64(),
            if report.tip_only {
                "; tip trajectories only (no joints mapped)"
            } else {
                ""
            }
        );
        if !report.unused_features.is_empty() {
            eprintln!("not imported: {}", report.unused_features.join(", "));
        }
    }
    Ok(ExitCode::SUCCESS)
}
