//! The two leg controllers, both sampled at the control rate: the vendor's PI
//! ([`pi`]) and the sliding mode controller of eq 31 ([`smc`]).
//!
//! A controller sees only what the sensor reports (extension `x̂` and velocity `v̂`)
//! and the set-point; it returns a duty in [−1, 1]. Positive duty extends the leg.

pub mod pi;
pub mod smc;

pub use pi::PiGains;
pub use smc::{SmcParams, Switching};

use crate::model::real::Real;

/// Which controller runs the legs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    Pi,
    Smc,
}

impl ControllerKind {
    pub const ALL: [ControllerKind; 2] = [ControllerKind::Pi, ControllerKind::Smc];
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Pi => "pi",
            ControllerKind::Smc => "smc",
        }
    }
    pub fn label(self) -> &'static str {
        match self {
            ControllerKind::Pi => "PI",
            ControllerKind::Smc => "SMC",
        }
    }
}

/// A controller with its parameters at precision `T`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Controller<T> {
    Pi(PiGains<T>),
    Smc(SmcParams<T>),
}

/// What a controller sees at one sample.
#[derive(Clone, Copy, Debug)]
pub struct Observation<T> {
    /// Measured extension x̂ (m).
    pub x: T,
    /// Estimated extension rate v̂ (m/s).
    pub v: T,
    /// Desired extension x_d (m), its rate (m/s) and acceleration (m/s²).
    pub x_d: T,
    pub v_d: T,
    pub a_d: T,
    /// The controller's estimate of the perturbation p_est (N).
    pub p_est: T,
}

/// Controller memory of one leg: the integral of the error (m·s).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ControllerState<T> {
    pub integral: T,
}

/// Output of one sample: the saturated duty, the unsaturated command and, for SMC,
/// the sliding variable s (m/s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command<T> {
    pub duty: T,
    pub unsaturated: T,
    pub s: T,
}

impl<T: Real> Controller<T> {
    pub fn kind(&self) -> ControllerKind {
        match self {
            Controller::Pi(_) => ControllerKind::Pi,
            Controller::Smc(_) => ControllerKind::Smc,
        }
    }

    /// One control sample with period `dt` (s).
    #[inline(always)]
    pub fn step(&self, st: &mut ControllerState<T>, obs: &Observation<T>, dt: T) -> Command<T> {
        match self {
            Controller::Pi(g) => g.step(st, obs, dt),
            Controller::Smc(p) => p.step(st, obs, dt),
        }
    }
}

#[inline(always)]
pub(crate) fn saturate<T: Real>(u: T) -> T {
    u.max(-T::one()).min(T::one())
}
