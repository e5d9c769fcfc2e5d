//! The sliding mode controller (paper eqs 19–21 and 31, docs/model.md errata 4–6).
//!
//! With the error `e = x − x_d` and the PID sliding surface
//! `s = ė + λ_P e + λ_I ∫ e dt` (eq 19), the plant `m ẍ + b ẋ + k x = F d + p` gives
//! `m ṡ = F d + p − (b − mλ_P) ẋ − (k − mλ_I) x − m (ẍ_d + λ_P ẋ_d + λ_I x_d)`.
//! The control law (eqs 20, 31) cancels the modelled terms with the *nominal*
//! `m, b, k, F_max` and the estimate `p_est`, and adds a switching term:
//!
//! ```text
//! d = [(b − mλ_P) ẋ + (k − mλ_I) x − p_est + m (ẍ_d + λ_P ẋ_d + λ_I x_d)] / F_max − η σ(s)
//! σ(s) = tanh(s / φ)   (boundary layer of width φ, erratum 6)   or   sgn(s)   (eq 21)
//! ```
//!
//! leaving `m ṡ = p̃ − F_max η σ(s)` with `p̃ = p − p_est` when the model is exact.
//! `ẋ` and `x` are the sensor's `v̂` and `x̂`, so `ė = v̂ − ẋ_d`. The duty is then
//! saturated to [−1, 1].
//!
//! **A nominal Coulomb term (optional).** The plant's dry friction opposes the motion
//! (docs/model.md, *Friction and back-drive*). A study may give the law a nominal
//! Coulomb force `F̂_c` to cancel, `coulomb_model_n`, with the direction read from the
//! estimated velocity through a smooth sign of width `w`, `coulomb_width_mm_s`:
//!
//! ```text
//! u_eq ← u_eq + F̂_c tanh(v̂ / w) / F_max
//! ```
//!
//! With `F̂_c = 0` (the default) the law is the paper's. What the term leaves out of
//! the friction (its breakaway excess, the thread loss, and a wrong direction while
//! `|v̂|` is within the estimate's error of zero) is counted by the switching-gain
//! bound (`crate::analysis::bound`). The smooth sign keeps the estimate's noise at
//! rest from switching `±F̂_c` every sample.
//!
//! Units: λ_P in 1/s, λ_I in 1/s², φ in m/s (the study file gives mm/s), η
//! dimensionless (a fraction of full duty).

use super::{saturate, shown, Command, ControllerState, Key, KeyKind, Observation, Text, Values};
use crate::model::plant::Actuator;
use crate::model::real::Real;

/// The keys of the sliding surface, shared by every law on it.
pub const SURFACE_KEYS: [Key; 2] = [
    Key {
        name: "lambda_p_per_s",
        kind: KeyKind::Gain { positive: false },
        meaning: "surface gain on the error, 1/s",
        default: None,
    },
    Key {
        name: "lambda_i_per_s2",
        kind: KeyKind::Gain { positive: false },
        meaning: "surface gain on the error's integral, 1/s²",
        default: None,
    },
];

/// The optional keys of the nominal Coulomb term, shared by every law on the surface.
pub const COULOMB_KEYS: [Key; 2] = [
    Key {
        name: "coulomb_model_n",
        kind: KeyKind::Gain { positive: false },
        meaning: "nominal Coulomb friction the law cancels, N (0: none)",
        default: Some(0.0),
    },
    Key {
        name: "coulomb_width_mm_s",
        kind: KeyKind::Gain { positive: true },
        meaning: "velocity width of the Coulomb term's smooth sign tanh(v̂/w), mm/s",
        default: Some(DEFAULT_COULOMB_WIDTH_MM_S),
    },
];

/// The width of the Coulomb term's smooth sign when a study does not give one (mm/s):
/// about a small screw's Stribeck velocity, so the term is whole once the leg slides.
pub const DEFAULT_COULOMB_WIDTH_MM_S: f64 = 1.0;

/// The nominal Coulomb friction a law on the surface cancels: `F̂_c tanh(v̂ / w)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoulombModel<T> {
    /// `F̂_c` (N); 0: the law has no friction term.
    pub force: T,
    /// `w` (m/s).
    pub width: T,
}

impl<T: Real> CoulombModel<T> {
    /// No friction term: the paper's law.
    pub fn none() -> Self {
        CoulombModel {
            force: T::zero(),
            width: T::c(DEFAULT_COULOMB_WIDTH_MM_S * 1e-3),
        }
    }

    /// From the values of [`COULOMB_KEYS`].
    pub fn build(v: &dyn Values) -> Self {
        CoulombModel {
            force: T::c(v.number("coulomb_model_n")),
            width: T::c(v.number("coulomb_width_mm_s") * 1e-3),
        }
    }

    pub fn cast<U: Real>(&self) -> CoulombModel<U> {
        CoulombModel {
            force: U::c(self.force.f64()),
            width: U::c(self.width.f64()),
        }
    }

    /// The force the law assumes at the estimated velocity `v` (N).
    #[inline(always)]
    pub fn force_at(&self, v: T) -> T {
        self.force * (v / self.width).tanh_k()
    }

    /// The term in a report, or nothing when there is none.
    pub fn describe(&self, mark: &dyn Fn(&str) -> String) -> Option<Text> {
        (self.force.f64() > 0.0).then(|| {
            Text::Para(format!(
                "The equivalent control also cancels a nominal Coulomb friction: u_eq gains F̂_c tanh(v̂ / w) / F_max with F̂_c = {} N{} and w = {} mm/s{}, the friction's direction read from the estimated velocity through a smooth sign. What it leaves out (the breakaway excess, the thread loss, a wrong direction near rest) is counted in the switching-gain bound.",
                shown(self.force.f64()),
                mark("coulomb_model_n"),
                shown(self.width.f64() * 1e3),
                mark("coulomb_width_mm_s"),
            ))
        })
    }
}

/// The keys of `[controllers.<name>]` with `law = "smc"`.
pub const KEYS: &[Key] = &[
    SURFACE_KEYS[0],
    SURFACE_KEYS[1],
    COULOMB_KEYS[0],
    COULOMB_KEYS[1],
    Key {
        name: "eta",
        kind: KeyKind::Gain { positive: false },
        meaning: "switching gain, fraction of full duty",
        default: None,
    },
    Key {
        name: "phi_mm_s",
        kind: KeyKind::Gain { positive: true },
        meaning: "boundary-layer width of tanh(s/φ), mm/s",
        default: None,
    },
    Key {
        name: "switching",
        kind: KeyKind::Choice {
            words: &["tanh", "sign"],
            default: None,
        },
        meaning: "switching function: \"tanh\" (boundary layer) or \"sign\"",
        default: None,
    },
];

/// The loop gains a gain-margin study scales: the surface's.
pub const MARGIN_AXES: [&str; 2] = ["lambda_p_per_s", "lambda_i_per_s2"];

/// The switching function σ(s).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Switching {
    /// `tanh(s/φ)`: the boundary layer of eq 31.
    Tanh,
    /// `sgn(s)` of eq 21: ideal switching, chatters.
    Sign,
}

/// SMC parameters in SI, with the nominal actuator model the law uses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SmcParams<T> {
    pub lambda_p: T,
    pub lambda_i: T,
    pub eta: T,
    /// Boundary-layer width φ (m/s).
    pub phi: T,
    pub switching: Switching,
    /// Nominal m, b, k, F_max.
    pub model: Actuator<T>,
    /// The nominal Coulomb term, if any.
    pub coulomb: CoulombModel<T>,
}

/// The sliding variable `s = ė + λ_P e + λ_I ∫e` (m/s) for an error integral already
/// updated; shared by every law on this surface.
#[inline(always)]
pub fn sliding_variable<T: Real>(
    lambda_p: T,
    lambda_i: T,
    st: &ControllerState<T>,
    obs: &Observation<T>,
) -> T {
    let e = obs.x - obs.x_d;
    let e_dot = obs.v - obs.v_d;
    e_dot + lambda_p * e + lambda_i * st.integral
}

/// `sgn(s)` with `sgn(0) = 0`, shared by every law that switches on the surface.
#[inline(always)]
pub fn sign<T: Real>(s: T) -> T {
    if s > T::zero() {
        T::one()
    } else if s < T::zero() {
        -T::one()
    } else {
        T::zero()
    }
}

/// The equivalent control (duty) that cancels the nominal model's terms on the surface
/// `(λ_P, λ_I)`:
/// `[(b − mλ_P) v̂ + (k − mλ_I) x̂ − p_est + m (ẍ_d + λ_P ẋ_d + λ_I x_d) + F̂_c tanh(v̂/w)] / F_max`.
///
/// The Coulomb term is added only when `F̂_c > 0`, so the paper's law keeps its bits.
#[inline(always)]
pub fn equivalent_control<T: Real>(
    m: &Actuator<T>,
    coulomb: &CoulombModel<T>,
    lambda_p: T,
    lambda_i: T,
    obs: &Observation<T>,
) -> T {
    let mut f = (m.b - m.m * lambda_p) * obs.v + (m.k - m.m * lambda_i) * obs.x - obs.p_est
        + m.m * (obs.a_d + lambda_p * obs.v_d + lambda_i * obs.x_d);
    if coulomb.force > T::zero() {
        f = f + coulomb.force_at(obs.v);
    }
    f / m.f_max
}

impl<T: Real> SmcParams<T> {
    /// From the values of [`KEYS`] over the nominal actuator `model`.
    pub fn build(v: &dyn Values, model: Actuator<f64>) -> Self {
        SmcParams {
            lambda_p: T::c(v.number("lambda_p_per_s")),
            lambda_i: T::c(v.number("lambda_i_per_s2")),
            eta: T::c(v.number("eta")),
            phi: T::c(v.number("phi_mm_s") * 1e-3),
            switching: if v.choice("switching") == "sign" {
                Switching::Sign
            } else {
                Switching::Tanh
            },
            model: model.cast(),
            coulomb: CoulombModel::build(v),
        }
    }

    /// The same parameters at another precision.
    pub fn cast<U: Real>(&self) -> SmcParams<U> {
        SmcParams {
            lambda_p: U::c(self.lambda_p.f64()),
            lambda_i: U::c(self.lambda_i.f64()),
            eta: U::c(self.eta.f64()),
            phi: U::c(self.phi.f64()),
            switching: self.switching,
            model: self.model.cast(),
            coulomb: self.coulomb.cast(),
        }
    }

    /// The law in a report, with its gains in the study's units.
    pub fn describe(&self, mark: &dyn Fn(&str) -> String) -> Vec<Text> {
        let phi_mm_s = shown(self.phi.f64() * 1e3);
        let (sigma, sigma_note) = match self.switching {
            Switching::Tanh => (
                format!("σ(s) = tanh(s / φ),    φ = {phi_mm_s} mm/s"),
                format!(
                    "σ(s) = tanh(s / φ) is the boundary layer of eq 31 (docs/model.md erratum 6) with φ = {phi_mm_s} mm/s{}",
                    mark("phi_mm_s")
                ),
            ),
            Switching::Sign => (
                "σ(s) = sgn(s)".to_string(),
                "σ(s) = sgn(s), the ideal switching of eq 21 (switching = \"sign\")".to_string(),
            ),
        };
        let mut text = vec![
            Text::Para(format!(
                "Sliding mode (eqs 19–21, 31; docs/model.md errata 4–6): with the error e = x − x_d and the sliding surface s = ė + λ_P e + λ_I ∫ e dt (eq 19), λ_P = {} /s and λ_I = {} /s², the law cancels the modelled terms with the nominal m, b, k, F_max and the estimate p_est, and adds a switching term:",
                shown(self.lambda_p.f64()),
                shown(self.lambda_i.f64()),
            )),
            Text::Eq("d = [(b − mλ_P) ẋ + (k − mλ_I) x − p_est + m (ẍ_d + λ_P ẋ_d + λ_I x_d)] / F_max − η σ(s)".into()),
            Text::Eq(sigma),
            Text::Para(format!(
                "ẋ and x are the sensor's v̂ and x̂, so ė = v̂ − ẋ_d; η = {}{} is a fraction of full duty; {sigma_note}. The duty is then saturated to [−1, 1]. With an exact model the law leaves m ṡ = p̃ − F_max η σ(s), p̃ = p − p_est.",
                shown(self.eta.f64()),
                mark("eta"),
            )),
        ];
        text.extend(self.coulomb.describe(mark));
        text
    }

    /// The sliding variable for an error integral already updated.
    #[inline(always)]
    pub fn surface(&self, st: &ControllerState<T>, obs: &Observation<T>) -> T {
        sliding_variable(self.lambda_p, self.lambda_i, st, obs)
    }

    #[inline(always)]
    pub fn step(&self, st: &mut ControllerState<T>, obs: &Observation<T>, dt: T) -> Command<T> {
        st.integral = st.integral + (obs.x - obs.x_d) * dt;
        let s = self.surface(st, obs);
        let equivalent = equivalent_control(&self.model, &self.coulomb, self.lambda_p, self.lambda_i, obs);
        let sigma = match self.switching {
            Switching::Tanh => (s / self.phi).tanh_k(),
            Switching::Sign => sign(s),
        };
        let u = equivalent - self.eta * sigma;
        Command {
            duty: saturate(u),
            unsaturated: u,
            s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On the exact model with p̃ = 0, continuous state and no saturation, the law
    /// reduces the plant to m ṡ = −F η tanh(s/φ): check that algebra at one sample.
    #[test]
    fn law_cancels_the_model_exactly() {
        let model: Actuator<f64> = Actuator {
            m: 30.0,
            b: 3000.0,
            k: 200.0,
            f_max: 150.0,
        };
        let p = SmcParams {
            lambda_p: 0.4,
            lambda_i: 0.02,
            eta: 0.3,
            phi: 1e-3,
            switching: Switching::Tanh,
            model,
            coulomb: CoulombModel::none(),
        };
        let mut st = ControllerState {
            integral: 1e-5,
            ..Default::default()
        };
        let obs = Observation {
            x: 0.1003,
            v: 0.0101,
            x_d: 0.1,
            v_d: 0.01,
            a_d: 0.02,
            p_est: -12.0,
        };
        let c = p.step(&mut st, &obs, 1e-3);
        let s = c.s;
        // plant acceleration under this duty with p = p_est
        let xdd = (model.f_max * c.unsaturated + obs.p_est - model.b * obs.v - model.k * obs.x) / model.m;
        let s_dot = (xdd - obs.a_d) + p.lambda_p * (obs.v - obs.v_d) + p.lambda_i * (obs.x - obs.x_d);
        let want = -model.f_max * p.eta * (s / p.phi).tanh() / model.m;
        assert!((s_dot - want).abs() < 1e-9, "ṡ = {s_dot}, want {want}");
    }

    /// With a plant whose only unmodelled force is a Coulomb friction `F_c sgn(v)`, a law
    /// whose nominal Coulomb term is that force leaves `m ṡ = −F η tanh(s/φ)` once the
    /// leg slides well outside the term's width (`tanh(v/w) = 1` to rounding at 50 w),
    /// and the residual `F_c (1 − tanh(v/w))` inside it; without the term the whole
    /// `F_c` remains. The term is absent from the duty when `F̂_c = 0`.
    #[test]
    fn the_coulomb_term_cancels_a_matching_coulomb_friction() {
        let model: Actuator<f64> = Actuator {
            m: 5.0,
            b: 1020.0,
            k: 0.0,
            f_max: 150.0,
        };
        let f_c = 1.0;
        let width = 1e-3;
        let with = SmcParams {
            lambda_p: 400.0,
            lambda_i: 20.0,
            eta: 0.1,
            phi: 0.25,
            switching: Switching::Tanh,
            model,
            coulomb: CoulombModel { force: f_c, width },
        };
        let without = SmcParams {
            coulomb: CoulombModel::none(),
            ..with
        };
        let dt = 1e-3;
        for v in [50.0 * width, -80.0 * width, 0.3 * width, -0.7 * width] {
            let obs = Observation {
                x: 0.1003,
                v,
                x_d: 0.1,
                v_d: 0.01,
                a_d: 0.02,
                p_est: -12.0,
            };
            let s_dot = |p: &SmcParams<f64>| {
                let mut st = ControllerState {
                    integral: 1e-5,
                    ..Default::default()
                };
                let c = p.step(&mut st, &obs, dt);
                let friction = f_c * v.signum();
                let xdd =
                    (model.f_max * c.unsaturated + obs.p_est - model.b * obs.v - model.k * obs.x - friction)
                        / model.m;
                let s_dot = (xdd - obs.a_d) + p.lambda_p * (obs.v - obs.v_d) + p.lambda_i * (obs.x - obs.x_d);
                (s_dot, c.s)
            };
            let (sd_with, s) = s_dot(&with);
            let (sd_without, _) = s_dot(&without);
            let ideal = -model.f_max * with.eta * (s / with.phi).tanh() / model.m;
            let residual = -f_c * (v.signum() - (v / width).tanh()) / model.m;
            assert!(
                (sd_with - ideal - residual).abs() < 1e-9,
                "v = {v}: ṡ = {sd_with}, want {ideal} + {residual}"
            );
            assert!(
                (sd_without - ideal + f_c * v.signum() / model.m).abs() < 1e-9,
                "v = {v}: without the term ṡ = {sd_without}"
            );
            if v.abs() >= 50.0 * width {
                assert!(residual.abs() < 1e-12, "v = {v}: residual {residual}");
            }
        }
        // F̂_c = 0 adds nothing, bit for bit
        let obs = Observation {
            x: 0.05,
            v: 3e-4,
            x_d: 0.05,
            v_d: 0.0,
            a_d: 0.0,
            p_est: -3.0,
        };
        let zero = SmcParams {
            coulomb: CoulombModel { force: 0.0, width },
            ..with
        };
        let eq = |p: &SmcParams<f64>| equivalent_control(&p.model, &p.coulomb, p.lambda_p, p.lambda_i, &obs);
        let bare = ((model.b - model.m * 400.0) * obs.v + (model.k - model.m * 20.0) * obs.x - obs.p_est
            + model.m * (obs.a_d + 400.0 * obs.v_d + 20.0 * obs.x_d))
            / model.f_max;
        assert_eq!(eq(&zero).to_bits(), bare.to_bits());
        assert_eq!(eq(&without).to_bits(), bare.to_bits());
        assert!((eq(&with) - bare - f_c * (obs.v / width).tanh() / model.f_max).abs() < 1e-15);
    }

    /// Exact model, no disturbance, true state fed back (no sensor): in closed loop
    /// `m ṡ = −F η tanh(s/φ)`, whose solution is
    /// `sinh(s(t)/φ) = sinh(s0/φ) · exp(−F η t / (m φ))`. The zero-order hold adds an
    /// error of order the control period, so the loop runs at 10 kHz here and the
    /// comparison allows 1 % of s0.
    #[test]
    fn sliding_variable_decays_as_the_surface_dynamics_predict() {
        use crate::model::plant::{advance, Disturbance, LegState};
        let model: Actuator<f64> = Actuator {
            m: 40.0,
            b: 1500.0,
            k: 50.0,
            f_max: 150.0,
        };
        let p = SmcParams {
            lambda_p: 0.4,
            lambda_i: 0.02,
            eta: 0.3,
            phi: 0.02,
            switching: Switching::Tanh,
            model,
            coulomb: CoulombModel::none(),
        };
        let none = Disturbance::none();
        let dt = 1e-4;
        let x_d = 0.1;
        let mut leg = LegState {
            x: 0.1002,
            v: 0.03,
            in_contact: false,
        };
        let mut st = ControllerState::default();
        let load = -5.0;
        let mut s0 = None;
        let rate = model.f_max * p.eta / (model.m * p.phi);
        for k in 0..3000 {
            let t = k as f64 * dt;
            let obs = Observation {
                x: leg.x,
                v: leg.v,
                x_d,
                v_d: 0.0,
                a_d: 0.0,
                p_est: load,
            };
            let c = p.step(&mut st, &obs, dt);
            assert!(c.unsaturated.abs() < 1.0, "the test must stay unsaturated");
            let s0v = *s0.get_or_insert(c.s);
            let want = p.phi * ((s0v / p.phi).sinh() * (-rate * t).exp()).asinh();
            assert!(
                (c.s - want).abs() < 0.01 * s0v.abs(),
                "t = {t:.4} s: s = {} m/s, predicted {} m/s",
                c.s,
                want
            );
            advance(&model, &mut leg, c.duty, load, &none, t, dt, 4, 0.2);
        }
        // s0 was outside the boundary layer: the reaching phase was exercised
        assert!(s0.unwrap() / p.phi > 1.4, "s0/φ = {}", s0.unwrap() / p.phi);
    }
}
