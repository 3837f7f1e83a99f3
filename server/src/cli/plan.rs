//! `suture plan default|validate|optimize|random`: suture plan files.
//!
//! Exit codes: `validate` exits 0 for a valid plan, 1 for an invalid one, 2 when the file is
//! not a plan (unreadable, not JSON, wrong shape or version). `default` and `optimize` exit 0,
//! or 2 on bad input.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use suture_planner::{
    OptimizeSettings, Plan, PlanDistribution, ReachSettings, Report, optimize, validate,
};

/// Draws before `plan random --valid-only` gives up (per plan asked for).
const MAX_DRAWS_PER_PLAN: u64 = 200;

/// Plan subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Print the default plan (10 stitches along a 10 cm incision) as JSON.
    Default {
        /// The cell's robot (a built-in: panda, panda-wrist, ur3-wrist, dvrk-psm). `dvrk-psm`
        /// gives a cell of two dVRK PSMs with their remote centres above the pad; any other
        /// name the default cell with that robot.
        #[arg(long, default_value = "panda-wrist", value_parser = builtin_robot)]
        robot: String,
    },
    /// Check a plan: geometry, reachability of every stitch's key poses, then every primitive
    /// of every stitch planned as a run at Go plans it (limits, velocity, clearance).
    Validate {
        /// Plan file (JSON).
        file: PathBuf,
        /// Print `{"valid": bool, "diagnostics": [...]}` instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Move and turn stitches within bounds to lower the arms' summed cost H; prints the
    /// improved plan (stdout) and the per-stitch cost table (stderr).
    Optimize {
        /// Plan file (JSON).
        file: PathBuf,
        /// Print one JSON object `{"plan", "costs", "before_total", "after_total"}` instead.
        #[arg(long)]
        json: bool,
    },
    /// Draw random plans the way a user makes them on the plan page (incision anywhere on the
    /// pad, any direction, 1-12 stitches, the page's bite range, the needle stand moved by up
    /// to 1 cm / 15 degrees) into `OUT/plan-<seed>-<i>.json`, each with its validation report
    /// beside it (`.report.json`); prints one line per plan.
    Random {
        /// Plans to draw.
        #[arg(long, default_value_t = 10)]
        count: usize,
        /// Seed of the first draw (plan i uses seed + i).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output folder (created).
        #[arg(long)]
        out: PathBuf,
        /// Keep drawing until `count` plans validate, and write only those.
        #[arg(long)]
        valid_only: bool,
        /// Largest bite each side (cm; the plan page allows 3, the default needle spans 0.85).
        #[arg(long, default_value_t = 3.0, value_name = "CM")]
        bite_max: f64,
        /// Draw from the default plan of this robot's cell (as `plan default --robot`).
        #[arg(long, default_value = "panda-wrist", value_parser = builtin_robot)]
        robot: String,
    },
}

/// A built-in robot name, or the list of them.
fn builtin_robot(name: &str) -> Result<String, String> {
    if suture_kinematics::BUILTIN_ROBOTS.contains(&name) {
        Ok(name.to_owned())
    } else {
        Err(format!(
            "no built-in robot {name:?} ({})",
            suture_kinematics::BUILTIN_ROBOTS.join(", ")
        ))
    }
}

fn read_plan(path: &Path) -> anyhow::Result<Plan> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Plan::from_json(&text).with_context(|| format!("reading plan {}", path.display()))
}

/// Runs a plan subcommand.
pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    let mut out = std::io::stdout().lock();
    match cmd {
        Command::Default { robot } => {
            writeln!(out, "{}", Plan::default_plan_for(&robot).to_json_pretty()?)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Validate { file, json } => {
            let plan = read_plan(&file)?;
            let report = validate(&plan, ReachSettings::for_robot(&plan.cell.robot))
                .context("validating the plan")?;
            if json {
                writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
            } else {
                print_report(&mut out, &file, &plan, &report)?;
            }
            Ok(if report.valid {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Command::Random {
            count,
            seed,
            out: dir,
            valid_only,
            bite_max,
            robot,
        } => {
            let base = Plan::default_plan_for(&robot);
            let mut dist = PlanDistribution::default();
            if bite_max.is_nan() || bite_max.is_infinite() || bite_max <= dist.bite_cm.0 {
                anyhow::bail!("--bite-max must be a number above {} cm", dist.bite_cm.0);
            }
            dist.bite_cm.1 = bite_max;
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            let mut written = 0;
            let mut k = 0u64;
            while written < count {
                if valid_only && k >= MAX_DRAWS_PER_PLAN * count.max(1) as u64 {
                    anyhow::bail!("only {written} of {count} drawn plans validated in {k} draws");
                }
                let s = seed.wrapping_add(k);
                k += 1;
                let plan = dist.draw_from(&base, s);
                let report = validate(&plan, ReachSettings::for_robot(&plan.cell.robot))
                    .context("validating the plan")?;
                if valid_only && !report.valid {
                    continue;
                }
                let path = dir.join(format!("plan-{s}.json"));
                write_atomically(&path, &plan.to_json_pretty()?)?;
                write_atomically(
                    &dir.join(format!("plan-{s}.report.json")),
                    &serde_json::to_string_pretty(&report)?,
                )?;
                let codes: Vec<&str> = report.diagnostics.iter().map(|d| d.code.as_str()).collect();
                writeln!(
                    out,
                    "{}\t{}\t{} stitches\t{}",
                    path.display(),
                    if report.valid { "valid" } else { "invalid" },
                    plan.stitches.len(),
                    codes.join(",")
                )?;
                written += 1;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Optimize { file, json } => {
            let plan = read_plan(&file)?;
            let o = optimize(&plan, &OptimizeSettings::for_robot(&plan.cell.robot))
                .context("optimising the plan")?;
            if json {
                writeln!(out, "{}", serde_json::to_string_pretty(&o)?)?;
            } else {
                writeln!(out, "{}", o.plan.to_json_pretty()?)?;
                let mut err = std::io::stderr().lock();
                writeln!(
                    err,
                    "{:>6}  {:>10}  {:>10}  {:>9}  {:>8}",
                    "stitch", "H before", "H after", "shift cm", "turn deg"
                )?;
                for c in &o.costs {
                    writeln!(
                        err,
                        "{:>6}  {:>10.4}  {:>10.4}  {:>9.2}  {:>8.1}",
                        c.stitch,
                        c.before,
                        c.after,
                        c.shift_cm,
                        c.turn_rad.to_degrees()
                    )?;
                }
                writeln!(
                    err,
                    "{:>6}  {:>10.4}  {:>10.4}",
                    "total", o.before_total, o.after_total
                )?;
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Writes `text` to `path` through a `.part` file renamed when complete.
fn write_atomically(path: &Path, text: &str) -> anyhow::Result<()> {
    let part = path.with_extension("part");
    std::fs::write(&part, text).with_context(|| format!("writing {}", part.display()))?;
    std::fs::rename(&part, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

fn print_report(
    out: &mut impl Write,
    file: &Path,
    plan: &Plan,
    report: &Report,
) -> anyhow::Result<()> {
    if report.valid {
        writeln!(
            out,
            "{}: valid ({} stitches)",
            file.display(),
            plan.stitches.len()
        )?;
        return Ok(());
    }
    writeln!(
        out,
        "{}: invalid ({} diagnostics)",
        file.display(),
        report.diagnostics.len()
    )?;
    writeln!(
        out,
        "{:>6}  {:<24}  {:<18}  message",
        "stitch", "field", "code"
    )?;
    for d in &report.diagnostics {
        let stitch = d.stitch.map_or_else(|| "-".to_owned(), |s| s.to_string());
        writeln!(
            out,
            "{stitch:>6}  {:<24}  {:<18}  {}",
            d.field,
            d.code.as_str(),
            d.message
        )?;
    }
    Ok(())
}
