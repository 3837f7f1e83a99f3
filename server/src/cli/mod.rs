//! One module per `suture` subcommand family. Each exposes a clap `Command` (or `Args`) type and
//! a `run` function returning the process exit code.

pub mod demo;
pub mod export;
pub mod import;
pub mod kinematics;
pub mod lfd;
pub mod plan;
pub mod recordings;
/// `suture serve --backend crtk`: its wiring, part of `serve` (feature `ros2`).
#[cfg(feature = "ros2")]
pub mod ros2_crtk;
pub mod serve;
