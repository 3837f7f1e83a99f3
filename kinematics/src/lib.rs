//! Kinematics of redundant surgical arms (work in progress in this commit).
#![deny(missing_docs)]
