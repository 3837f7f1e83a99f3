//! Integration tests for suture-recordings (one binary, see STYLE.md §6).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod conformance;
mod crash;
mod export;
mod lerobot;
mod python;
mod rosbag2;
mod roundtrip;
mod testutil;
