//! The super-twisting sliding mode controller: the standard second-order SMC.
//!
//! On the same PID sliding surface `s = ė + λ_P e + λ_I ∫e dt` and with the same
//! equivalent control `u_eq` as the first-order SMC ([`super::smc`]), the switching
//! term is replaced by the super-twisting algorithm (Levant 1993):
//!
//! ```text
//! d = u_eq − k₁ |s|^½ sgn(s) + w,      ẇ = −k₂ sgn(s)
//! ```
//!
//! With the exact model the closed loop is `m ṡ = p̃ − F_max (k₁ |s|^½ sgn(s) − w)`:
//! the discontinuity acts on `ẇ`, not on the duty, so the duty is continuous and the
//! chattering of `sgn(s)` is gone, while `w` integrates towards `−p̃ / F_max` and
//! cancels a perturbation the first-order law could only dominate. For a perturbation
//! whose rate is bounded, `|d(p̃/m)/dt| ≤ C`, the standard sufficient conditions on the
//! gains seen by `ṡ`, `k₁' = F k₁ / m` and `k₂' = F k₂ / m`, are `k₂' > C` and
//! `k₁'² ≥ 4 C (k₂' + C) / (k₂' − C)` (Moreno and Osorio 2012).
//!
//! **Discrete time.** At the 1 kHz sample `k` with period `Δt`, the surface and the
//! equivalent control are computed as the first-order law computes them, then
//!
//! ```text
//! d_k     = u_eq,k − k₁ |s_k|^½ sgn(s_k) + w_k
//! w_{k+1} = clamp(w_k − k₂ Δt sgn(s_k), −1, 1)
//! ```
//!
//! (explicit Euler: `w` enters the duty before its own update, so `w_0 = 0` gives the
//! first sample the pure first term). `w` is clamped to full duty: while the duty
//! saturates, the integrator would otherwise wind up without bound and overshoot on
//! leaving saturation (the same anti-windup as the PI's integrator). `sgn(0) = 0`.
//! The duty is then saturated to [−1, 1].
//!
//! Units: λ_P in 1/s, λ_I in 1/s², `k₁` in duty per √(m/s), `k₂` in duty per second,
//! `w` in duty.

use super::smc::{equivalent_control, sign, sliding_variable, CoulombModel, COULOMB_KEYS, SURFACE_KEYS};
use super::{saturate, shown, Command, ControllerState, Key, KeyKind, Observation, Text, Values};
use crate::model::plant::Actuator;
use crate::model::real::Real;

/// The keys of `[controllers.<name>]` with `law = "super_twisting"`.
pub const KEYS: &[Key] = &[
    SURFACE_KEYS[0],
    SURFACE_KEYS[1],
    COULOMB_KEYS[0],
    COULOMB_KEYS[1],
    Key {
        name: "k1_per_sqrt_m_s",
        kind: KeyKind::Gain { positive: true },
        meaning: "gain of |s|^½ sgn(s), duty per √(m/s)",
        default: None,
    },
    Key {
        name: "k2_per_s",
        kind: KeyKind::Gain { positive: true },
        meaning: "gain of the integrated sgn(s), duty per second",
        default: None,
    },
];

/// The loop gains a gain-margin study scales: the surface's.
pub const MARGIN_AXES: [&str; 2] = ["lambda_p_per_s", "lambda_i_per_s2"];

/// Super-twisting parameters in SI, with the nominal actuator model the law uses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SuperTwistingParams<T> {
    pub lambda_p: T,
    pub lambda_i: T,
    /// Gain of the `|s|^½ sgn(s)` term (duty per √(m/s)).
    pub k1: T,
    /// Gain of the integrated `sgn(s)` (duty per second).
    pub k2: T,
    /// Nominal m, b, k, F_max.
    pub model: Actuator<T>,
    /// The nominal Coulomb term of the equivalent control, if any.
    pub coulomb: CoulombModel<T>,
}

impl<T: Real> SuperTwistingParams<T> {
    /// From the values of [`KEYS`] over the nominal actuator `model`.
    pub fn build(v: &dyn Values, model: Actuator<f64>) -> Self {
        SuperTwistingParams {
            lambda_p: T::c(v.number("lambda_p_per_s")),
            lambda_i: T::c(v.number("lambda_i_per_s2")),
            k1: T::c(v.number("k1_per_sqrt_m_s")),
            k2: T::c(v.number("k2_per_s")),
            model: model.cast(),
            coulomb: CoulombModel::build(v),
        }
    }

    /// The same parameters at another precision.
    pub fn cast<U: Real>(&self) -> SuperTwistingParams<U> {
        SuperTwistingParams {
            lambda_p: U::c(self.lambda_p.f64()),
            lambda_i: U::c(self.lambda_i.f64()),
            k1: U::c(self.k1.f64()),
            k2: U::c(self.k2.f64()),
            model: self.model.cast(),
            coulomb: self.coulomb.cast(),
        }
    }

    /// The law in a report, with its gains in the study's units.
    pub fn describe(&self, mark: &dyn Fn(&str) -> String) -> Vec<Text> {
        let mut text = vec![
            Text::Para(format!(
                "Super-twisting sliding mode, the standard second-order SMC: the same surface s = ė + λ_P e + λ_I ∫ e dt (λ_P = {} /s, λ_I = {} /s²) and the same equivalent control u_eq as the SMC, with the switching term replaced by a continuous one whose discontinuity acts on the derivative of an integrator w:",
                shown(self.lambda_p.f64()),
                shown(self.lambda_i.f64()),
            )),
            Text::Eq("d = u_eq − k₁ |s|^½ sgn(s) + w,    ẇ = −k₂ sgn(s)".into()),
            Text::Para(format!(
                "k₁ = {} duty per √(m/s){}, k₂ = {} duty per second{}. At the 1 kHz sample k the duty uses w_k, then w_(k+1) = clamp(w_k − k₂ T sgn(s_k), −1, 1) (explicit Euler, w₀ = 0; the clamp keeps w from winding up while the duty saturates). With an exact model the loop is m ṡ = p̃ − F_max (k₁ |s|^½ sgn(s) − w): w learns −p̃ / F_max, so a slowly varying perturbation is cancelled rather than dominated, and the duty is continuous in s.",
                shown(self.k1.f64()),
                mark("k1_per_sqrt_m_s"),
                shown(self.k2.f64()),
                mark("k2_per_s"),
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
        let sg = sign(s);
        let u = equivalent - self.k1 * s.abs().sqrt_k() * sg + st.w;
        st.w = (st.w - self.k2 * dt * sg).max(-T::one()).min(T::one());
        Command {
            duty: saturate(u),
            unsaturated: u,
            s,
        }
    }

    /// The smallest `k₂` (duty per second) that meets `k₂' > C` for a perturbation
    /// rate bound `c` (m/s³, of `p̃ / m`), and the matching least `k₁` of the
    /// sufficient condition for that `k₂` times `margin` (> 1).
    pub fn sufficient_gains(model: &Actuator<f64>, c: f64, margin: f64) -> (f64, f64) {
        let b = model.f_max / model.m;
        let k2p = margin * c;
        let k1p = (4.0 * c * (k2p + c) / (k2p - c)).sqrt();
        (k1p / b, k2p / b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::plant::{advance, Disturbance, LegState};

    fn model() -> Actuator<f64> {
        Actuator {
            m: 40.0,
            b: 1500.0,
            k: 50.0,
            f_max: 150.0,
        }
    }

    /// One sample by hand: `u = u_eq − k₁ √|s| sgn(s) + w`, then `w` steps by
    /// `−k₂ Δt sgn(s)`; the equivalent control is the first-order SMC's, term for term.
    #[test]
    fn one_sample_by_hand() {
        let m = model();
        let p = SuperTwistingParams {
            lambda_p: 0.4,
            lambda_i: 0.02,
            k1: 0.5,
            k2: 2.0,
            model: m,
            coulomb: CoulombModel::none(),
        };
        let obs = Observation {
            x: 0.1003,
            v: 0.0101,
            x_d: 0.1,
            v_d: 0.01,
            a_d: 0.02,
            p_est: -12.0,
        };
        let dt = 1e-3;
        let mut st = ControllerState {
            integral: 1e-5,
            w: 0.05,
        };
        let c = p.step(&mut st, &obs, dt);
        let integral = 1e-5 + 0.0003 * dt;
        let s = (0.0101 - 0.01) + 0.4 * 0.0003 + 0.02 * integral;
        let ueq = ((m.b - m.m * 0.4) * obs.v + (m.k - m.m * 0.02) * obs.x - obs.p_est
            + m.m * (obs.a_d + 0.4 * obs.v_d + 0.02 * obs.x_d))
            / m.f_max;
        let u = ueq - 0.5 * s.sqrt() + 0.05;
        assert!((c.s - s).abs() < 1e-15, "s = {}, by hand {s}", c.s);
        assert!(
            (c.unsaturated - u).abs() < 1e-12,
            "u = {}, by hand {u}",
            c.unsaturated
        );
        assert!((st.w - (0.05 - 2.0 * dt)).abs() < 1e-15, "w = {}", st.w);
        // the same surface and equivalent control as the first-order law: with k₁ = 0
        // and w = 0 the duty is the SMC's with η = 0
        let smc = super::super::SmcParams {
            lambda_p: 0.4,
            lambda_i: 0.02,
            eta: 0.0,
            phi: 1.0,
            switching: super::super::Switching::Sign,
            model: m,
            coulomb: CoulombModel::none(),
        };
        let mut a = ControllerState {
            integral: 1e-5,
            w: 0.0,
        };
        let mut b = a;
        let flat = SuperTwistingParams { k1: 0.0, ..p };
        assert_eq!(
            smc.step(&mut a, &obs, dt).unsaturated,
            flat.step(&mut b, &obs, dt).unsaturated
        );
    }

    /// The integrator is clamped to full duty and does not move at s = 0.
    #[test]
    fn integrator_is_clamped_and_sign_of_zero_is_zero() {
        let p = SuperTwistingParams {
            lambda_p: 0.0,
            lambda_i: 0.0,
            k1: 1.0,
            k2: 1e4,
            model: model(),
            coulomb: CoulombModel::none(),
        };
        let still = Observation {
            x: 0.1,
            v: 0.0,
            x_d: 0.1,
            v_d: 0.0,
            a_d: 0.0,
            p_est: 0.0,
        };
        let mut st = ControllerState::default();
        let c = p.step(&mut st, &still, 1e-3);
        assert_eq!((c.s, st.w), (0.0, 0.0));
        let fast = Observation { v: 0.01, ..still };
        for _ in 0..5 {
            p.step(&mut st, &fast, 1e-3);
        }
        assert_eq!(st.w, -1.0, "k₂ Δt = 10 per sample: w must stop at −1");
    }

    /// Closed form of the surface dynamics. On the exact model with a constant
    /// perturbation `p̃ = p − p_est` and the true state fed back, the loop is
    /// `ṡ = p̃/m − b'(k₁ √|s| sgn(s) − w)`, `ẇ = −k₂ sgn(s)`, with `b' = F/m`.
    /// Starting at `s₀ > 0` with `w₀ = 0`, while `s > 0` the exact solution has
    /// `w(t) = −k₂ t` and `√s` obeys `d√s/dt = (p̃/m − b' k₂ t)/(2√s) − b' k₁ / 2`.
    /// With `p̃ = 0` and `k₂ = 0` this is `√s(t) = √s₀ − b' k₁ t / 2`: the surface
    /// reaches zero in the finite time `2√s₀ / (b' k₁)`. The 1 kHz loop (the
    /// discrete law above, RK4 plant) must follow that parabola to within the error of
    /// a zero-order hold, 1 % of s₀ here, and then stay within a band of order
    /// `(b' k₁ Δt)²` of the surface (the discrete super-twisting's accuracy class:
    /// `s = O(Δt²)`).
    #[test]
    fn finite_time_reaching_follows_the_closed_form() {
        let m = model();
        let p = SuperTwistingParams {
            lambda_p: 0.4,
            lambda_i: 0.0,
            k1: 0.2,
            k2: 0.0,
            model: m,
            coulomb: CoulombModel::none(),
        };
        let bp = m.f_max / m.m;
        let dt = 1e-3;
        let x_d = 0.1;
        let s0: f64 = 0.004;
        let mut leg = LegState {
            x: x_d,
            v: s0,
            in_contact: false,
        };
        let none = Disturbance::none();
        let load = -5.0;
        let mut st = ControllerState::default();
        let t_reach = 2.0 * s0.sqrt() / (bp * p.k1);
        let n = (2.0 * t_reach / dt) as usize;
        let band = (bp * p.k1 * dt).powi(2);
        let mut worst_after = 0.0f64;
        for k in 0..n {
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
            if t < 0.9 * t_reach {
                let want = (s0.sqrt() - bp * p.k1 * t / 2.0).powi(2);
                assert!(
                    (c.s - want).abs() < 0.01 * s0,
                    "t = {t:.4} s: s = {} m/s, closed form {want} m/s",
                    c.s
                );
            } else if t > 1.2 * t_reach {
                worst_after = worst_after.max(c.s.abs());
            }
            advance(&m, &mut leg, c.duty, load, &none, t, dt, 4, 0.2);
        }
        assert!(
            worst_after < 4.0 * band,
            "after reaching |s| ≤ {worst_after} m/s, more than 4 (b' k₁ Δt)² = {} m/s",
            4.0 * band
        );
    }

    /// Against an independently integrated case: a constant perturbation `p̃` that the
    /// first-order term alone cannot hold (`k₂ > 0`). The continuous-time loop
    /// `ṡ = p̃/m − b'(k₁√|s| sgn s − w)`, `ẇ = −k₂ sgn s` is integrated with a fine
    /// explicit step (10 µs, 100× the control period, smoothing sgn over 1e-9 m/s); the
    /// 1 kHz discrete loop on the RK4 plant must land on the same `w → −p̃/F` and
    /// keep `s` near 0 (the super-twisting rejects a constant perturbation exactly).
    #[test]
    fn integrator_learns_a_constant_perturbation() {
        let m = model();
        let p = SuperTwistingParams {
            lambda_p: 0.4,
            lambda_i: 0.0,
            k1: 0.3,
            k2: 0.5,
            model: m,
            coulomb: CoulombModel::none(),
        };
        let bp = m.f_max / m.m;
        let p_tilde = 6.0; // N: the true load is 6 N more than the estimate
        let est = -5.0;
        let dt = 1e-3;
        let x_d = 0.1;
        let none = Disturbance::none();
        let mut leg = LegState {
            x: x_d,
            v: 0.002,
            in_contact: false,
        };
        let mut st = ControllerState::default();
        let t_end = 3.0;
        for k in 0..(t_end / dt) as usize {
            let t = k as f64 * dt;
            let obs = Observation {
                x: leg.x,
                v: leg.v,
                x_d,
                v_d: 0.0,
                a_d: 0.0,
                p_est: est,
            };
            let c = p.step(&mut st, &obs, dt);
            advance(&m, &mut leg, c.duty, est + p_tilde, &none, t, dt, 4, 0.2);
        }
        // the independent continuous-time integration
        let (mut s, mut w): (f64, f64) = (0.002, 0.0);
        let h = 1e-5;
        for _ in 0..(t_end / h) as usize {
            let sg = (s / 1e-9).tanh();
            let ds = p_tilde / m.m - bp * (p.k1 * s.abs().sqrt() * sg - w);
            w += -p.k2 * sg * h;
            s += ds * h;
        }
        let want_w = -p_tilde / m.f_max;
        assert!(
            (w - want_w).abs() < 0.01 * want_w.abs(),
            "continuous w = {w}, −p̃/F = {want_w}"
        );
        assert!(
            (st.w - w).abs() < 0.02 * want_w.abs(),
            "discrete w = {}, continuous w = {w}",
            st.w
        );
        let s_now = leg.v + p.lambda_p * (leg.x - x_d);
        assert!(s_now.abs() < 1e-4, "s = {s_now} m/s after {t_end} s");
    }
}
