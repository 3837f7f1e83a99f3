//! End-to-end tests: they run the real `suture` binary (the harness is the crate's library).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod api;
mod crtk;
mod demo_cli;
mod foxglove;
mod kinematics_cli;
mod learned_run;
mod lerobot_cli;
mod lfd_cli;
mod plan_cli;
mod plan_truth;
mod primitive_lists;
mod recordings_cli;
mod robot_model;
mod snapshots;
mod task_space;
mod util;
