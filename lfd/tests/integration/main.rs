//! The one integration-test binary of `suture-lfd`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod allocation;
mod cross_robot;
#[cfg(feature = "torch")]
mod torch_interop;
