//! The leg control laws, all sampled at the control rate: the vendor's PI ([`pi`]),
//! the sliding mode controller of eq 31 ([`smc`]) and the second-order
//! super-twisting SMC on the same surface ([`super_twisting`]).
//!
//! A controller sees only what the sensor reports (extension `x̂` and velocity `v̂`)
//! and the set-point; it returns a duty in [−1, 1]. Positive duty extends the leg.

pub mod pi;
pub mod smc;
pub mod super_twisting;

pub use pi::PiGains;
pub use smc::{SmcParams, Switching};
pub use super_twisting::SuperTwistingParams;

use crate::model::real::Real;

/// A control law: what a study's `[controllers.<name>]` runs (`law = "…"`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    Pi,
    Smc,
    SuperTwisting,
}

impl Law {
    pub const ALL: [Law; 3] = [Law::Pi, Law::Smc, Law::SuperTwisting];
    /// The paper's two laws, in the order the reports still list them.
    pub const PI_SMC: [Law; 2] = [Law::Pi, Law::Smc];
    /// The name a study file uses.
    pub fn name(self) -> &'static str {
        match self {
            Law::Pi => "pi",
            Law::Smc => "smc",
            Law::SuperTwisting => "super_twisting",
        }
    }
    pub fn label(self) -> &'static str {
        match self {
            Law::Pi => "PI",
            Law::Smc => "SMC",
            Law::SuperTwisting => "super-twisting SMC",
        }
    }
    /// Whether the law drives a sliding variable `s` (and so reports one).
    pub fn has_surface(self) -> bool {
        match self {
            Law::Pi => false,
            Law::Smc | Law::SuperTwisting => true,
        }
    }
}

/// A controller with its parameters at precision `T`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Controller<T> {
    Pi(PiGains<T>),
    Smc(SmcParams<T>),
    SuperTwisting(SuperTwistingParams<T>),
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

/// Controller memory of one leg: the integral of the error (m·s) and the
/// super-twisting integrator `w` (duty; 0 for the other laws).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ControllerState<T> {
    pub integral: T,
    pub w: T,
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
    pub fn law(&self) -> Law {
        match self {
            Controller::Pi(_) => Law::Pi,
            Controller::Smc(_) => Law::Smc,
            Controller::SuperTwisting(_) => Law::SuperTwisting,
        }
    }

    /// The sliding surface's `(λ_P, λ_I)`; zeros for a law without one.
    #[inline(always)]
    pub fn surface_gains(&self) -> (T, T) {
        match self {
            Controller::Pi(_) => (T::zero(), T::zero()),
            Controller::Smc(p) => (p.lambda_p, p.lambda_i),
            Controller::SuperTwisting(p) => (p.lambda_p, p.lambda_i),
        }
    }

    /// One control sample with period `dt` (s).
    #[inline(always)]
    pub fn step(&self, st: &mut ControllerState<T>, obs: &Observation<T>, dt: T) -> Command<T> {
        match self {
            Controller::Pi(g) => g.step(st, obs, dt),
            Controller::Smc(p) => p.step(st, obs, dt),
            Controller::SuperTwisting(p) => p.step(st, obs, dt),
        }
    }
}

#[inline(always)]
pub(crate) fn saturate<T: Real>(u: T) -> T {
    u.max(-T::one()).min(T::one())
}
