//! End-to-end tests: they run the real `suture` binary.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod crtk;
mod learned_run;
mod plan_truth;
mod task_space;
mod util;
