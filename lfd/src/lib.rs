//! Learned trajectory models, the (32)-(33) feedback blend, the model registry and training.
//!
//! Not built yet: this crate is filled by the `[lfd]` issue. It exists so the workspace has its
//! final shape; it exports nothing that pretends to work.
#![deny(missing_docs)]
