//! `suture lfd ...`, `suture train` and `suture eval`: learned trajectory models.
//!
//! - `suture lfd generate --model DIR --condition v1,...,vC --steps T --json` prints
//!   `{"t": [...], "q": [[...]...], "std": [[...]...] | null}` in physical units (radians).
//! - `suture lfd synth --out DIR` writes a synthetic `insert` export (`DIR/insert.parquet`).
//! - `suture train --data EXPORT --primitive P --arm A --method cnmp|promp|dmp --out models/`
//!   writes `models/<P>/<A>/model.json` and the model file.
//! - `suture eval --models DIR --data HELDOUT` scores every model folder under DIR.
//!
//! Bad input (malformed manifest or model, wrong condition length) is one line on stderr and
//! exit code 2.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use serde_json::json;
use suture_lfd::{Dataset, Limits, Method, eval, synth, train};

/// `suture lfd` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Generate a trajectory from a model folder (model.json + model file).
    Generate {
        /// Model folder, e.g. models/insert/primary.
        #[arg(long)]
        model: PathBuf,
        /// Condition vector in the manifest's units, comma-separated (empty for none).
        #[arg(long, default_value = "", allow_hyphen_values = true)]
        condition: String,
        /// Number of uniformly spaced normalised times in [0, 1].
        #[arg(long, default_value_t = 100)]
        steps: usize,
        /// Print the whole trajectory as JSON (otherwise a short summary).
        #[arg(long)]
        json: bool,
    },
    /// Write synthetic insert demonstrations in the export layout (DIR/insert.parquet).
    Synth {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Number of demonstrations.
        #[arg(long, default_value_t = 40)]
        episodes: usize,
        /// Frames per demonstration.
        #[arg(long, default_value_t = 200)]
        frames: usize,
        /// Seed of the conditions and per-demonstration deviations.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Amplitude of the per-demonstration deviation, radians.
        #[arg(long, default_value_t = 0.002)]
        noise: f64,
    },
}

/// `suture train` arguments.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Export folder (or one Parquet file) from `suture export`.
    #[arg(long)]
    data: PathBuf,
    /// Primitive to train (e.g. insert).
    #[arg(long)]
    primitive: String,
    /// Arm (primary or secondary).
    #[arg(long, default_value = "primary")]
    arm: String,
    /// cnmp (tch, TorchScript output), promp or dmp (native).
    #[arg(long)]
    method: String,
    /// task (default): the model predicts the instrument tip pose in the primitive's task frame
    /// (the stitch frame, or the needle frame for approach and grasp), mapped to joints by the
    /// arm's IK at run time; joint: it predicts the joints.
    #[arg(long, default_value = "task", value_parser = ["task", "joint"])]
    space: String,
    /// Task frame of a task-space model (stitch or needle); default: the primitive's own.
    #[arg(long)]
    frame: Option<String>,
    /// Registry root; the model goes to OUT/<primitive>/<arm>/.
    #[arg(long, default_value = "models")]
    out: PathBuf,
    /// Seed (cnmp: initialisation and sampling).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// CNMP iterations (default 6000).
    #[arg(long)]
    iterations: Option<usize>,
    /// CNMP: std of the noise added to the normalised condition while training (default 0).
    #[arg(long)]
    condition_noise: Option<f64>,
}

/// `suture eval` arguments.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Folder searched for model folders (any depth up to 4).
    #[arg(long)]
    models: PathBuf,
    /// Held-out export folder (or Parquet file).
    #[arg(long)]
    data: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

fn parse_condition(s: &str) -> anyhow::Result<Vec<f64>> {
    s.split(',')
        .map(str::trim)
        .filter(|v| !v.is_empty())
        .map(|v| {
            v.parse::<f64>()
                .with_context(|| format!("condition value {v:?} is not a number"))
        })
        .collect()
}

fn limits_for(dof: usize) -> Option<Limits> {
    eval::robot_for_dof(dof).map(|r| Limits::of_robot(&r))
}

/// Runs `suture lfd ...`.
///
/// # Errors
/// Bad input (malformed model, wrong condition) as an error (exit 2 in `main`).
pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    match cmd {
        Command::Generate {
            model,
            condition,
            steps,
            json,
        } => generate(&model, &condition, steps, json),
        Command::Synth {
            out,
            episodes,
            frames,
            seed,
            noise,
        } => {
            if frames < 3 || episodes == 0 {
                bail!("need at least 1 episode and 3 frames");
            }
            let eps = synth::insert_episodes(episodes, frames, seed, noise);
            let path = out.join("insert.parquet");
            synth::write_export(&path, &eps, 4.0)
                .with_context(|| format!("writing {}", path.display()))?;
            println!(
                "{}",
                json!({"file": path, "episodes": episodes, "frames": frames,
                       "condition": synth::INSERT_CONDITION})
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn generate(dir: &Path, condition: &str, steps: usize, json_out: bool) -> anyhow::Result<ExitCode> {
    if steps == 0 {
        bail!("--steps must be at least 1");
    }
    let model =
        suture_lfd::load_model(dir).with_context(|| format!("loading model {}", dir.display()))?;
    let m = model.manifest();
    suture_lfd::canary(model.as_ref(), limits_for(m.dof).as_ref())
        .with_context(|| format!("model {} failed its canary check", dir.display()))?;
    let c = parse_condition(condition)?;
    if c.len() != m.conditions() {
        let names: Vec<String> = m
            .condition
            .iter()
            .map(|f| format!("{} [{}]", f.name, f.unit))
            .collect();
        bail!(
            "--condition has {} values, the model needs {}: {}",
            c.len(),
            m.conditions(),
            names.join(", ")
        );
    }
    let traj = model.generate(&c, steps)?;
    let dof = traj.dof;
    fn rows_of(v: &[f64], dof: usize) -> Vec<&[f64]> {
        v.chunks_exact(dof.max(1)).collect()
    }
    let rows = |v: &'_ [f64]| -> Vec<Vec<f64>> {
        rows_of(v, dof).into_iter().map(<[f64]>::to_vec).collect()
    };
    if json_out {
        let out = json!({
            "t": traj.t,
            "q": rows(&traj.q),
            "std": traj.std.as_deref().map(rows),
        });
        println!("{out}");
    } else {
        println!(
            "{}/{} ({}): {} steps x {} joints over {} s; q(0) = {:?}; q(1) = {:?}",
            m.primitive,
            m.arm,
            m.backend.as_str(),
            steps,
            traj.dof,
            m.duration_s,
            traj.row(0),
            traj.row(steps - 1)
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs `suture train`.
///
/// # Errors
/// Unreadable data, unknown method, a failed fit.
pub fn train(args: TrainArgs) -> anyhow::Result<ExitCode> {
    let method: Method = args.method.parse()?;
    let data = Dataset::load(&args.data, &args.primitive, &args.arm)
        .with_context(|| format!("reading training data from {}", args.data.display()))?;
    let data = if args.space == "task" {
        let frame = match &args.frame {
            Some(f) => f.clone(),
            None => suture_planner::PrimitiveKind::ALL
                .into_iter()
                .find(|k| k.as_str() == args.primitive)
                .map(|k| suture_planner::TaskFrame::of(k).as_str().to_owned())
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "primitive {:?} has no task frame of its own: pass --frame stitch|needle, \
                         or --space joint",
                        args.primitive
                    )
                })?,
        };
        data.to_task_space(&frame).with_context(|| {
            format!(
                "task-space training data for {}/{}",
                args.primitive, args.arm
            )
        })?
    } else {
        data
    };
    let dir = train::model_dir(&args.out, &data);
    eprintln!(
        "training {} for {}/{} on {} demonstrations ({} space{}, {} channels, condition {:?})",
        method.as_str(),
        data.primitive,
        data.arm,
        data.demos.len(),
        data.space.as_str(),
        data.frame
            .as_deref()
            .map(|f| format!(" in the {f} frame"))
            .unwrap_or_default(),
        data.dof,
        data.condition
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>()
    );
    let start = std::time::Instant::now();
    let manifest = match method {
        Method::Promp | Method::Dmp => train::train_native(&data, method, &dir)?,
        Method::Cnmp => train_cnmp(&data, &args, &dir)?,
    };
    // Validate what was written, as the registry will.
    suture_lfd::load_validated(&dir, limits_for(manifest.dof).as_ref())
        .with_context(|| format!("the trained model in {} does not validate", dir.display()))?;
    println!(
        "{}",
        json!({"model": dir, "method": method.as_str(), "backend": manifest.backend.as_str(),
               "space": manifest.space.as_str(), "frame": manifest.frame,
               "episodes": data.demos.len(), "seconds": start.elapsed().as_secs_f64()})
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(feature = "torch")]
fn train_cnmp(
    data: &Dataset,
    args: &TrainArgs,
    dir: &Path,
) -> anyhow::Result<suture_lfd::Manifest> {
    use std::io::Write;
    let mut config = suture_lfd::torch::CnmpConfig {
        seed: args.seed,
        ..Default::default()
    };
    if let Some(n) = args.iterations {
        config.iterations = n.max(1);
    }
    if let Some(x) = args.condition_noise {
        if !(x.is_finite() && x >= 0.0) {
            anyhow::bail!("--condition-noise must be a finite number >= 0, got {x}");
        }
        config.condition_noise = x;
    }
    let start = std::time::Instant::now();
    let manifest = suture_lfd::torch::train_cnmp(data, &config, dir, |p| {
        let width = 30;
        let done = p.iteration * width / p.iterations.max(1);
        eprint!(
            "\r[{}{}] {}/{} nll {:.4} mae {:.4} ({:.0} s)",
            "#".repeat(done),
            " ".repeat(width - done),
            p.iteration,
            p.iterations,
            p.loss,
            p.mae,
            start.elapsed().as_secs_f64()
        );
        // Progress only: a stderr that cannot be flushed loses a progress line, not a result.
        let _ = std::io::stderr().flush();
    })?;
    eprintln!();
    Ok(manifest)
}

#[cfg(not(feature = "torch"))]
fn train_cnmp(_: &Dataset, _: &TrainArgs, _: &Path) -> anyhow::Result<suture_lfd::Manifest> {
    bail!(
        "--method cnmp needs TorchScript support, which was not compiled in; rebuild with \
         `--features torch` (make build does)"
    )
}

fn find_models(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) {
    if dir.join("model.json").is_file() {
        out.push(dir.to_owned());
        return;
    }
    if depth == 0 {
        return;
    }
    if let Ok(rd) = std::fs::read_dir(dir) {
        let mut subs: Vec<PathBuf> = rd
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        subs.sort();
        for s in subs {
            find_models(&s, depth - 1, out);
        }
    }
}

/// Runs `suture eval`.
///
/// # Errors
/// No model folder found, unreadable held-out data. A model that fails to load is reported in
/// its row and makes the exit code 1.
pub fn eval(args: EvalArgs) -> anyhow::Result<ExitCode> {
    let mut dirs = Vec::new();
    find_models(&args.models, 4, &mut dirs);
    if dirs.is_empty() {
        bail!("no model.json under {}", args.models.display());
    }
    let mut rows = Vec::new();
    let mut failed = false;
    for dir in &dirs {
        let label = dir
            .strip_prefix(&args.models)
            .unwrap_or(dir)
            .display()
            .to_string();
        let result = (|| -> anyhow::Result<eval::EvalReport> {
            let model = suture_lfd::load_model(dir)?;
            let m = model.manifest();
            let data = Dataset::load(&args.data, &m.primitive, &m.arm)?;
            let robot = eval::robot_for_dof(m.dof);
            Ok(eval::evaluate(model.as_ref(), &data, robot.as_ref())?)
        })();
        match result {
            Ok(r) => rows.push(json!({
                "model": label, "primitive": r.primitive, "arm": r.arm, "method": r.backend,
                "trainer": r.trainer, "episodes": r.episodes,
                "joint_rmse_rad": r.joint_rmse_rad, "tip_rmse_mm": r.tip_rmse_m.map(|v| v * 1e3),
                "endpoint_tip_mm": r.endpoint_tip_m.map(|v| v * 1e3),
                "endpoint_joint_rad": r.endpoint_joint_rad,
                "generation_ms": r.generation_ms, "generation_4000x_ms": r.generation_4000_ms,
            })),
            Err(e) => {
                failed = true;
                rows.push(json!({"model": label, "error": format!("{e:#}")}));
            }
        }
    }
    if args.json {
        println!("{}", serde_json::Value::Array(rows));
    } else {
        println!(
            "{:<28} {:<10} {:<12} {:>4} {:>11} {:>9} {:>10} {:>10} {:>9} {:>11}",
            "model",
            "primitive",
            "method",
            "eps",
            "joint rmse",
            "tip rmse",
            "end tip",
            "end joint",
            "gen",
            "gen 4000x"
        );
        println!(
            "{:<28} {:<10} {:<12} {:>4} {:>11} {:>9} {:>10} {:>10} {:>9} {:>11}",
            "", "", "", "", "[rad]", "[mm]", "[mm]", "[rad]", "[ms]", "[ms]"
        );
        for r in &rows {
            if let Some(e) = r.get("error") {
                println!(
                    "{:<28} error: {}",
                    r["model"].as_str().unwrap_or(""),
                    e.as_str().unwrap_or("")
                );
                continue;
            }
            let f =
                |k: &str, p: usize| r[k].as_f64().map_or("-".to_owned(), |v| format!("{v:.p$}"));
            println!(
                "{:<28} {:<10} {:<12} {:>4} {:>11} {:>9} {:>10} {:>10} {:>9} {:>11}",
                r["model"].as_str().unwrap_or(""),
                r["primitive"].as_str().unwrap_or(""),
                r["method"].as_str().unwrap_or(""),
                r["episodes"],
                f("joint_rmse_rad", 5),
                f("tip_rmse_mm", 3),
                f("endpoint_tip_mm", 3),
                f("endpoint_joint_rad", 5),
                f("generation_ms", 3),
                f("generation_4000x_ms", 3),
            );
        }
    }
    Ok(if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
