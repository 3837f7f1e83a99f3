//! Suture plans, the suturing task state machine and geometric motion plans.
//!
//! Not built yet: this crate is filled by the `[planner]` issue. It exists so the workspace has
//! its final shape; it exports nothing that pretends to work.
#![deny(missing_docs)]
