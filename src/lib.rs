//! hexrobust: how robust is a Stewart platform's leg controller?
//!
//! The model (see `README.md` and the module docs): the platform's kinematics
//! ([`geometry`], [`kinematics`]), one electromechanical actuator per leg ([`plant`]),
//! a 12-bit length sensor with a velocity filter ([`sensor`]), the vendor PI and the
//! sliding mode controller ([`controller`]), the inspection path ([`trajectory`]),
//! the 1 kHz loop ([`sim`]) and what it measures ([`metrics`]). Studies come from TOML
//! files ([`study`]) and end as reports ([`report`]).

// Index loops over legs and matrix entries are kept: they read like the equations and
// like the WGSL that mirrors them.
#![allow(clippy::needless_range_loop)]

pub mod bound;
pub mod controller;
pub mod engine;
pub mod gain_study;
pub mod geometry;
pub mod gpu;
pub mod kinematics;
pub mod linalg;
pub mod mathf;
pub mod metrics;
pub mod montecarlo;
pub mod plant;
pub mod real;
pub mod report;
pub mod rng;
pub mod sampling;
pub mod sensor;
pub mod sim;
pub mod stats;
pub mod study;
pub mod trajectory;
pub mod uncertainty;
