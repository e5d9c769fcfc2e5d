//! The leg control laws, all sampled at the control rate: the vendor's PI ([`pi`]),
//! the sliding mode controller of eq 31 ([`smc`]) and the second-order
//! super-twisting SMC on the same surface ([`super_twisting`]).
//!
//! A controller sees only what the sensor reports (extension `x̂` and velocity `v̂`)
//! and the set-point; it returns a duty in [−1, 1]. Positive duty extends the leg.
//!
//! **Adding a law.** A law lives in its own file: its parameters and `step`, the keys
//! a study gives it ([`Key`]) and how they build it, its two loop gains for margin
//! studies, its cast between precisions, its description for reports ([`Text`]), and
//! its tests. This file registers it: a variant of [`Law`] and of [`Controller`], and
//! one arm in each dispatch below and in [`with_law`]. The GPU needs its shader twin in
//! `shaders/controllers.wgsl` with its parameters packed in `engine/gpu/layout.rs`,
//! and a probe test against this file's `step`.

pub mod pi;
pub mod smc;
pub mod super_twisting;

pub use pi::PiGains;
pub use smc::{SmcParams, Switching};
pub use super_twisting::SuperTwistingParams;

use crate::model::plant::Actuator;
use crate::model::real::Real;

/// A control law: what a study's `[controllers.<name>]` runs (`law = "…"`).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    Pi,
    Smc,
    SuperTwisting,
}

impl Law {
    pub const ALL: [Law; 3] = [Law::Pi, Law::Smc, Law::SuperTwisting];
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
    /// The keys a study's `[controllers.<name>]` of this law gives.
    pub fn keys(self) -> &'static [Key] {
        match self {
            Law::Pi => pi::KEYS,
            Law::Smc => smc::KEYS,
            Law::SuperTwisting => super_twisting::KEYS,
        }
    }

    /// The two loop gains a gain-margin study scales.
    pub fn margin_axes(self) -> [&'static str; 2] {
        match self {
            Law::Pi => pi::MARGIN_AXES,
            Law::Smc => smc::MARGIN_AXES,
            Law::SuperTwisting => super_twisting::MARGIN_AXES,
        }
    }

    /// The controller from its keys' values (all of [`Law::keys`] present and valid),
    /// over the nominal actuator `model`.
    pub fn build(self, values: &dyn Values, model: Actuator<f64>) -> Controller<f64> {
        match self {
            Law::Pi => Controller::Pi(PiGains::build(values)),
            Law::Smc => Controller::Smc(SmcParams::build(values, model)),
            Law::SuperTwisting => Controller::SuperTwisting(SuperTwistingParams::build(values, model)),
        }
    }

    /// Whether the law drives a sliding variable `s` (and so reports one).
    pub const fn has_surface(self) -> bool {
        match self {
            Law::Pi => false,
            Law::Smc | Law::SuperTwisting => true,
        }
    }
}

/// What a study key of a law holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyKind {
    /// A number ≥ 0 (`positive: false`) or > 0.
    Gain { positive: bool },
    /// A number in [0, 1): a fraction of full duty that must leave some duty above it.
    Fraction,
    /// One of the listed words, and the word the key takes when the study leaves it out
    /// (`None`: the study must give it).
    Choice {
        words: &'static [&'static str],
        default: Option<&'static str>,
    },
}

/// One key of a law in a study file: its name (with its unit), what it holds, what it
/// means.
#[derive(Clone, Copy, Debug)]
pub struct Key {
    pub name: &'static str,
    pub kind: KeyKind,
    pub meaning: &'static str,
    /// The value a [`KeyKind::Gain`] or [`KeyKind::Fraction`] key takes when the study
    /// leaves it out; `None`: the study must give it (a [`KeyKind::Choice`] carries its
    /// own default word).
    pub default: Option<f64>,
}

/// The validated values of a law's keys, as the study gives them.
pub trait Values {
    /// The number of a [`KeyKind::Gain`] or [`KeyKind::Fraction`] key.
    fn number(&self, key: &str) -> f64;
    /// The word of a [`KeyKind::Choice`] key.
    fn choice(&self, key: &str) -> &str;
}

/// A piece of a law's description in a report: a paragraph or a displayed equation.
#[derive(Clone, Debug, PartialEq)]
pub enum Text {
    Para(String),
    Eq(String),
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
        with_law!(self, p => p.step(st, obs, dt))
    }

    /// The same controller at another precision.
    pub fn cast<U: Real>(&self) -> Controller<U> {
        match self {
            Controller::Pi(p) => Controller::Pi(p.cast()),
            Controller::Smc(p) => Controller::Smc(p.cast()),
            Controller::SuperTwisting(p) => Controller::SuperTwisting(p.cast()),
        }
    }

    /// The law in prose and equations for a report, with the study's values; `mark`
    /// gives what to append after the value of a key (a calibration badge, or nothing).
    pub fn describe(&self, mark: &dyn Fn(&str) -> String) -> Vec<Text> {
        with_law!(self, p => p.describe(mark))
    }
}

/// One control law's step, implemented by each law's parameters, so that a kernel can
/// take the law as a type and have its step inlined into its lane loop (a closure
/// calling the step is a function of its own, which the compiler may leave out of
/// line and then cannot vectorise across lanes).
pub trait ControlLaw<T: Real> {
    /// One control sample with period `dt` (s).
    fn step(&self, st: &mut ControllerState<T>, obs: &Observation<T>, dt: T) -> Command<T>;
}

impl<T: Real> ControlLaw<T> for pi::PiGains<T> {
    #[inline(always)]
    fn step(&self, st: &mut ControllerState<T>, obs: &Observation<T>, dt: T) -> Command<T> {
        pi::PiGains::step(self, st, obs, dt)
    }
}

impl<T: Real> ControlLaw<T> for smc::SmcParams<T> {
    #[inline(always)]
    fn step(&self, st: &mut ControllerState<T>, obs: &Observation<T>, dt: T) -> Command<T> {
        smc::SmcParams::step(self, st, obs, dt)
    }
}

impl<T: Real> ControlLaw<T> for super_twisting::SuperTwistingParams<T> {
    #[inline(always)]
    fn step(&self, st: &mut ControllerState<T>, obs: &Observation<T>, dt: T) -> Command<T> {
        super_twisting::SuperTwistingParams::step(self, st, obs, dt)
    }
}

/// Evaluates `$body` with `$p` bound to the parameters of whichever law `$c` (a
/// `&Controller<T>`) holds: one arm per law, each monomorphised, so that a loop over
/// many steps is compiled once per law instead of matching inside.
#[macro_export]
macro_rules! with_law {
    ($c:expr, $p:ident => $body:expr) => {
        match $c {
            $crate::model::controller::Controller::Pi($p) => $body,
            $crate::model::controller::Controller::Smc($p) => $body,
            $crate::model::controller::Controller::SuperTwisting($p) => $body,
        }
    };
}
pub use with_law;

/// A number in its shortest exact form after rounding to 12 significant digits (so
/// that a unit conversion's last-bit error does not show), with a true minus sign.
pub fn shown(x: f64) -> String {
    let x = format!("{x:.11e}").parse::<f64>().unwrap_or(x);
    let s = format!("{x}");
    match s.strip_prefix('-') {
        Some(rest) => format!("−{rest}"),
        None => s,
    }
}

#[inline(always)]
pub(crate) fn saturate<T: Real>(u: T) -> T {
    u.max(-T::one()).min(T::one())
}
