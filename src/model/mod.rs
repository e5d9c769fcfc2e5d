//! The model: a Stewart platform with one electromechanical actuator per leg, its
//! sensing and its leg controllers, and the path it follows. Nothing here knows about
//! study files, backends or reports.
//!
//! - numbers: [`real`] (the `f32`/`f64` kernel scalar), [`mathf`] (portable `sin`,
//!   `exp`, `ln`, `tanh` mirrored in the shader), [`linalg`] (the 6×6 solve), [`rng`]
//!   (the counter-based hash and normals);
//! - the platform: [`geometry`] (joints), [`kinematics`] (IK, Jacobian, FK),
//!   [`trajectory`] (the inspection path and each leg's set-points and load),
//!   [`platform_dynamics`] (a coupled rigid-body reference plant, f64 on the CPU, that
//!   measures how far the decoupled legs are from it; no kernel uses it);
//! - one leg: [`actuator`] (its parameters), [`plant`] (its integrator and drive), [`friction`] (its friction and the lead
//!   screw's back-drive, and stick–slip), [`sensor`] (quantisation, noise, velocity
//!   filter), [`controller`] (PI and SMC);
//! - files: [`csv_text`] (a CSV's byte-order mark and invisible header characters).

pub mod actuator;
pub mod controller;
pub mod csv_text;
pub mod friction;
pub mod geometry;
pub mod kinematics;
pub mod linalg;
pub mod mathf;
pub mod plant;
pub mod platform_dynamics;
pub mod ranges;
pub mod real;
pub mod rng;
pub mod sensor;
pub mod trajectory;
