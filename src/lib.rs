//! hexrobust: how robust is a Stewart platform's leg controller?
//!
//! The library is layered, each layer importing only the layers before it (a test,
//! `tests/architecture.rs`, reads the `use crate::` lines and fails on one that points
//! back up):
//!
//! 1. [`model`] — the physics and the numbers: the platform's geometry and
//!    kinematics, the actuator, the sensor, the PI and sliding-mode controllers, the
//!    inspection path, and the portable `f32` math the shader mirrors;
//! 2. [`kernel`] — one instance's 1 kHz loop and what it measures: the code
//!    `shaders/` mirrors;
//! 3. [`engine`] — the backends that run many instances (CPU threads, a GPU through
//!    wgpu) behind one trait;
//! 4. [`study`] — study files: the TOML schema, validated into a typed [`study::Study`],
//!    with the uncertainty tables and their samplers;
//! 5. [`analysis`] — what a study computes: Monte Carlo statistics, the switching-gain
//!    bound, gain studies;
//! 6. [`report`] — results written out: `summary.json`, CSV, figures, HTML pages, all
//!    through one atomic writer.
//!
//! The binary (`src/bin/hexrobust/`) turns arguments into library calls and prints.

// Index loops over legs and matrix entries are kept: they read like the equations and
// like the WGSL that mirrors them.
#![allow(clippy::needless_range_loop)]

pub mod model;

pub mod kernel;

pub mod engine;

pub mod study;

pub mod analysis;

pub mod report;
