//! `suture`: the command-line interface and (with the `[server]` issue) the orchestration server.
//!
//! Each subcommand lives in its own module under `cli/`; `main` only parses and dispatches, and
//! prints the whole error chain on failure. Exit codes: 0 success, 2 bad input (a clear line on
//! stderr), other codes as each subcommand documents.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod api;
mod app;
mod bridge;
mod cell_model;
mod cli;
mod demo;
mod foxglove;
mod learned;
mod recorder;
#[cfg(feature = "ros2")]
mod ros2_graph;
mod runs;
mod state;
mod store;
mod supervisor;
mod teleop_ik;
#[cfg(test)]
mod world_tests;

/// suture: autonomous robotic suturing with learning from demonstration.
#[derive(Debug, Parser)]
#[command(name = "suture", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Robot models, forward/inverse kinematics, manipulability and experiments.
    #[command(subcommand)]
    Kinematics(cli::kinematics::Command),
    /// MCAP recordings: inspect, echo, recover.
    #[command(subcommand)]
    Recordings(cli::recordings::Command),
    /// Suture plans: the default plan, validation, optimisation.
    #[command(subcommand)]
    Plan(cli::plan::Command),
    /// Synthetic teleoperated demonstrations of every primitive (MCAP sessions).
    #[command(subcommand)]
    Demo(cli::demo::Command),
    /// Export recordings as training data (Parquet, NPZ, CSV, LeRobot v3.0 or v2.1).
    Export(Box<cli::export::Args>),
    /// Import demonstrations from other formats (LeRobot datasets) as recordings.
    #[command(subcommand)]
    Import(cli::import::Command),
    /// Learned trajectory models: generate from a model folder, synthetic demonstrations.
    #[command(subcommand)]
    Lfd(cli::lfd::Command),
    /// Train a trajectory model (cnmp, promp, dmp) on an export.
    Train(cli::lfd::TrainArgs),
    /// Evaluate model folders on held-out demonstrations.
    Eval(cli::lfd::EvalArgs),
    /// Run the orchestration server (REST + WebSocket) with the simulated dual-arm cell.
    Serve(cli::serve::Args),
    /// Print the REST API's OpenAPI 3.1 document (what `GET /api/v1/openapi.json` serves), for
    /// client generators; `make openapi` writes it to web/openapi.json.
    Openapi,
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) => {
            // clap prints help/version to stdout with exit 0, usage errors to stderr with 2.
            // Nowhere left to write when printing fails; the exit code still says it.
            let _ = err.print();
            return if err.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    match run(cli) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Kinematics(cmd) => cli::kinematics::run(cmd),
        Command::Recordings(cmd) => cli::recordings::run(cmd),
        Command::Plan(cmd) => cli::plan::run(cmd),
        Command::Demo(cmd) => cli::demo::run(cmd),
        Command::Export(args) => cli::export::run(*args),
        Command::Import(cmd) => cli::import::run(cmd),
        Command::Lfd(cmd) => cli::lfd::run(cmd),
        Command::Train(args) => cli::lfd::train(args),
        Command::Eval(args) => cli::lfd::eval(args),
        Command::Serve(args) => cli::serve::run(args),
        Command::Openapi => {
            use std::io::Write;
            let text = format!("{:#}\n", api::openapi_document());
            match std::io::stdout().lock().write_all(text.as_bytes()) {
                // A reader that stopped early (`| head`) wanted no more of it.
                Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
                    Err(anyhow::Error::new(e).context("writing the document"))
                }
                _ => Ok(ExitCode::SUCCESS),
            }
        }
    }
}
