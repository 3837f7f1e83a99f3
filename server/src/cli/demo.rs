//! `suture demo generate --count N --seed S --out DIR`: synthetic teleoperated demonstration
//! sessions (see [`crate::demo`]). Prints one line per session and a total; `--json` prints
//! the reports instead. Exit 0 when every session was written, 2 on an error.
//!
//! `suture demo plans --count N --seed S --out DIR`: the plans alone, as JSON, one path printed
//! per line (held-out plans for `scripts/sim-eval.py`), drawn as the sessions' are but
//! independently (the sessions spread their bites over the range, [`crate::demo`]).
//!
//! `--plans page` (the default) draws every plan from the plan page's distribution and keeps
//! it when it validates; `--plans default` perturbs the default plan by a few millimetres.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use crate::demo::{DemoOptions, PlanSpace, generate};

/// `suture demo` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Record synthetic teleoperated sessions of every primitive (MCAP, one file per session).
    Generate {
        /// Sessions to record (each a whole perturbed plan).
        #[arg(long, default_value_t = 10)]
        count: usize,
        /// Seed of every random choice (same seed, same files).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output folder (created): DIR/demo-<seed>-<i>.mcap.
        #[arg(long)]
        out: PathBuf,
        /// Stitches per session, at most (default: all of the drawn plan's).
        #[arg(long)]
        stitches: Option<usize>,
        /// Where the plans come from: `page` (drawn as a user makes them on the plan page,
        /// kept when they validate) or `default` (the default plan, moved by millimetres).
        #[arg(long, value_enum, default_value_t = PlanSpace::Page)]
        plans: PlanSpace,
        /// Print the session reports as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Write plans drawn as the sessions' are, as JSON: held-out plans to run learned models
    /// on (`PUT /api/v1/plan`, then Go) with another seed than the demonstrations'.
    Plans {
        /// Plans to write.
        #[arg(long, default_value_t = 20)]
        count: usize,
        /// Seed (use another than the demonstrations' for held-out plans).
        #[arg(long, default_value_t = 99)]
        seed: u64,
        /// Output folder (created): DIR/plan-<seed>-<i>.json.
        #[arg(long)]
        out: PathBuf,
        /// Stitches per plan, at most (default: all of the drawn plan's).
        #[arg(long)]
        stitches: Option<usize>,
        /// Where the plans come from (as for `generate`).
        #[arg(long, value_enum, default_value_t = PlanSpace::Page)]
        plans: PlanSpace,
    },
}

/// `--count` and `--stitches` must be at least 1.
fn check_sizes(count: usize, stitches: Option<usize>) -> anyhow::Result<()> {
    if count == 0 {
        anyhow::bail!("--count must be at least 1");
    }
    if stitches == Some(0) {
        anyhow::bail!("--stitches must be at least 1");
    }
    Ok(())
}

/// Runs `suture demo ...`.
///
/// # Errors
/// I/O, or a session that failed every draw.
pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    match cmd {
        Command::Plans {
            count,
            seed,
            out,
            stitches,
            plans,
        } => {
            check_sizes(count, stitches)?;
            for f in crate::demo::write_plans(count, seed, &out, stitches, plans)? {
                println!("{}", f.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Generate {
            count,
            seed,
            out,
            stitches,
            plans,
            json,
        } => {
            check_sizes(count, stitches)?;
            let t0 = Instant::now();
            let reports = generate(&DemoOptions {
                count,
                seed,
                out,
                stitches,
                plans,
            })?;
            if json {
                println!("{}", serde_json::to_string_pretty(&reports)?);
                return Ok(ExitCode::SUCCESS);
            }
            let mut segments = 0;
            let mut discarded = 0;
            let mut sim_s = 0.0;
            for r in &reports {
                println!(
                    "{}  {} stitches, {} segments, {} frames, {:.1} s simulated, {} assisted ticks{}",
                    r.file.display(),
                    r.stitches,
                    r.segments,
                    r.frames,
                    r.duration_s,
                    r.assisted_ticks,
                    if r.discarded > 0 {
                        format!(
                            ", {} draw(s) discarded: {}",
                            r.discarded,
                            r.discarded_because.join("; ")
                        )
                    } else {
                        String::new()
                    }
                );
                segments += r.segments;
                discarded += r.discarded;
                sim_s += r.duration_s;
            }
            println!(
                "{} sessions, {segments} segments, {:.0} s of demonstrations in {:.1} s; {discarded} failed draws discarded",
                reports.len(),
                sim_s,
                t0.elapsed().as_secs_f64()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}
