//! Integration tests of suture-control: the loop over the seam, driving the simulated cell
//! (`suture-sim`, a dev-dependency) and a backend with arms only (no scene).
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod alloc;
mod arms_only;
mod control_loop;
mod testutil;
mod world;
