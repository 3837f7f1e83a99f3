//! The TorchScript plugin of `suture-lfd`: the only library that links libtorch (through tch).
//!
//! `suture_lfd::torch` opens this shared library with `dlopen` the first time a process loads a
//! TorchScript model or trains a CNMP, and calls it through the C table of
//! [`suture_lfd::torch_abi`] (versioned, plain data, errors as text). Everything else, and every
//! command that runs no TorchScript model, starts without libtorch's 0.1 GB of libraries.
//!
//! What it does: load a TorchScript module on the CPU and run `forward(c, t)` without gradients,
//! checking the output's shape; train a conditional neural movement primitive (Seker et al.,
//! RSS 2019) on normalised data and export it traced. What it deliberately does not: manifests,
//! normalisation, validation and the trajectory contract stay in `suture-lfd`, which hands this
//! plugin flat `f32` buffers.
//!
//! The CNMP: an encoder maps observations `(c, t_obs, q_obs, m)` to latents that are averaged,
//! and a decoder maps `(latent, t)` to a mean and a standard deviation, trained by Gaussian
//! negative log-likelihood with AdamW. Every observation set holds the condition-only
//! observation `(c, 0, 0, m = 0)`; half of the batches add 1-3 joint observations
//! `(c, t_i, q_i, m = 1)` from the same demonstration. The exported `forward(c, t)` encodes the
//! condition-only observation, which is what the contract feeds. Time enters as
//! `[t, sin(k pi t), cos(k pi t)]`, k = 1..4. Training is deterministic for a given seed (one
//! libtorch thread, our own sampler).
//!
//! Without the `torch` feature the library is empty and the loader reports that.
// The plugin is an FFI boundary: its exports dereference the caller's pointers (the table's
// contract in `suture_lfd::torch_abi`), so it cannot be written without `unsafe`.
#![allow(unsafe_code)]
#![deny(missing_docs)]

#[cfg(feature = "torch")]
mod plugin;
