//! `suture kinematics ...` (filled with the kinematics crate).

use std::process::ExitCode;

/// Kinematics subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Run the Table-4 experiment.
    Experiment {
        /// Robot name.
        #[arg(long)]
        robot: String,
    },
}

/// Runs a kinematics subcommand.
pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    match cmd {
        Command::Experiment { robot } => anyhow::bail!("not built yet for {robot}"),
    }
}
