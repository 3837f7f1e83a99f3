//! MCAP demonstration recordings (ROS 2 schemas, CDR), reading any ROS 2 bag, and export.
//!
//! Not built yet: this crate is filled by the `[recordings]` issue. It exists so the workspace
//! has its final shape; it exports nothing that pretends to work.
#![deny(missing_docs)]
