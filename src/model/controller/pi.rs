//! The vendor's PI controller (Table 1: P = 0.04, I = 0.02).
//!
//! ```text
//! e_c = x_d − x̂,     d = P e_c + I ∫ e_c dt,     d_c = sat(d)
//! ```
//!
//! The paper gives no units for P and I. hexrobust reads them as per millimetre of
//! error and per millimetre-second of integrated error — the vendor's software works
//! in millimetres — and converts them to SI on load.
//!
//! **The firmware's form.** The paper does not say how the vendor's firmware bounds or
//! gates its integrator, so the law takes that form from optional keys; left out, each
//! takes the value that gives the law as it always ran here:
//!
//! - `anti_windup`: `"clamp"` (the default) clamps the integral so that its
//!   contribution alone never exceeds full duty, `|I ∫e| ≤ 1`; `"conditional"` stops
//!   integrating while the command is saturated and this sample's error would drive it
//!   further into saturation (conditional integration); `"none"` has no anti-windup,
//!   for comparison — its integral is held finite only by a guard at
//!   [`WINDUP_GUARD_DUTY`] times full duty, which no run of the paper's kind reaches
//!   (the error is at most the stroke).
//! - `integrator_deadband_mm`: no integration while `|e_c|` is below it (firmware that
//!   stops integrating inside its position tolerance, so that the integrator does not
//!   hunt on the sensor's quantisation).
//! - `integral_leak_per_s` (λ): a leaky integrator `İ = e_c − λ I`, which forgets old
//!   error with the time constant 1/λ; discretised exactly for the error held over
//!   one control period ([`leak_factors`]).
//! - `output_deadband`: a command whose magnitude is below this fraction of full duty
//!   is sent as 0 (firmware that does not drive the motor for tiny commands).
//!
//! One sample, with `ρ, c` the leak's factors (`ρ = 1, c = Δt` without a leak):
//!
//! ```text
//! I_kept = ρ I,    I' = I_kept + c e_c   if |e_c| ≥ deadband,   else I_kept
//! clamp:        I' ← clamp(I', ±1/I)
//! conditional:  I' ← I_kept   if |P e_c + I I'| > 1 and (P e_c + I I') e_c > 0
//! none:         I' ← clamp(I', ±WINDUP_GUARD_DUTY/I)
//! u = P e_c + I I',    u ← 0 if |u| < output deadband,    d_c = sat(u)
//! ```
//!
//! The deadband and conditional integration gate the integrator's input, not its
//! leak: a leaky integrator keeps forgetting while it does not integrate.

use super::{saturate, shown, Command, ControllerState, Key, KeyKind, Observation, Text, Values};
use crate::model::real::Real;

/// The words of `anti_windup`, in [`AntiWindup`]'s order.
pub const ANTI_WINDUP_WORDS: &[&str] = &["clamp", "conditional", "none"];

/// The keys of `[controllers.<name>]` with `law = "pi"`.
pub const KEYS: &[Key] = &[
    Key {
        name: "p_per_mm",
        kind: KeyKind::Gain { positive: false },
        meaning: "proportional gain, duty per mm of error",
        default: None,
    },
    Key {
        name: "i_per_mm_s",
        kind: KeyKind::Gain { positive: true },
        meaning: "integral gain, duty per mm·s of integrated error",
        default: None,
    },
    Key {
        name: "anti_windup",
        kind: KeyKind::Choice {
            words: ANTI_WINDUP_WORDS,
            default: Some("clamp"),
        },
        meaning: "anti-windup: \"clamp\" (the integral's part at most full duty), \"conditional\" (no integration while saturated further) or \"none\"",
        default: None,
    },
    Key {
        name: "integrator_deadband_mm",
        kind: KeyKind::Gain { positive: false },
        meaning: "error below which the integrator does not integrate, mm (0: none)",
        default: Some(0.0),
    },
    Key {
        name: "integral_leak_per_s",
        kind: KeyKind::Gain { positive: false },
        meaning: "leak λ of the integrator İ = e − λ I, 1/s (0: none)",
        default: Some(0.0),
    },
    Key {
        name: "output_deadband",
        kind: KeyKind::Fraction,
        meaning: "command below which the duty sent is 0, fraction of full duty (0: none)",
        default: Some(0.0),
    },
];

/// The loop gains a gain-margin study scales.
pub const MARGIN_AXES: [&str; 2] = ["p_per_mm", "i_per_mm_s"];

/// The integral's guard without anti-windup: its contribution is held within this many
/// times full duty, so that it stays finite whatever the input. A run never reaches it:
/// the error is at most the stroke (0.2 m), so at the paper's I = 20 /(m·s) it takes
/// 250 s of full-stroke error to wind up that far.
pub const WINDUP_GUARD_DUTY: f64 = 1e3;

/// How the integrator is kept from winding up while the command saturates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AntiWindup {
    /// The integral clamped so that its contribution alone is at most full duty.
    Clamp,
    /// Conditional integration: no integration while the command is saturated and the
    /// error would drive it further into saturation.
    Conditional,
    /// None (the integral only guarded at [`WINDUP_GUARD_DUTY`]).
    Off,
}

impl AntiWindup {
    /// The word a study file uses.
    pub fn word(self) -> &'static str {
        ANTI_WINDUP_WORDS[self as usize]
    }

    /// From its word (one of [`ANTI_WINDUP_WORDS`]; anything else is the default).
    pub fn from_word(w: &str) -> Self {
        match w {
            "conditional" => AntiWindup::Conditional,
            "none" => AntiWindup::Off,
            _ => AntiWindup::Clamp,
        }
    }
}

/// The leaky integrator's factors over one period `dt` with the error held:
/// `I_{k+1} = ρ I_k + c e_k`, the exact solution of `İ = e − λ I` from `I_k` over `dt`
/// for constant `e`:
///
/// ```text
/// ρ = e^{−λΔt},     c = (1 − ρ)/λ = Δt (1 − e^{−x})/x,   x = λΔt
/// ```
///
/// `c` is formed from its series `Δt (1 − x/2 + x²/6 − x³/24 + x⁴/120 − x⁵/720)` where
/// that series' remainder (below `x⁶/5040`) is under the precision's epsilon — x below
/// 0.29 in f32, 0.010 in f64 — and from `(1 − ρ)/λ` above, where the cancellation in
/// `1 − ρ` costs at most `ε/x` relative (4·10⁻⁷ in f32, 2·10⁻¹⁴ in f64). As λ → 0,
/// `ρ → 1` and `c → Δt`, the plain integrator.
#[inline(always)]
pub fn leak_factors<T: Real>(leak_per_s: T, dt: T) -> (T, T) {
    let x = leak_per_s * dt;
    let rho = (-x).exp_k();
    let limit = T::c((5040.0 * T::epsilon().f64()).powf(1.0 / 6.0));
    let c = if x < limit {
        let series = T::c(1.0 / 720.0);
        let series = T::c(1.0 / 120.0) - x * series;
        let series = T::c(1.0 / 24.0) - x * series;
        let series = T::c(1.0 / 6.0) - x * series;
        let series = T::c(0.5) - x * series;
        dt * (T::one() - x * series)
    } else {
        (T::one() - rho) / leak_per_s
    };
    (rho, c)
}

/// PI gains in SI: duty per metre and per metre-second, and the firmware's form.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PiGains<T> {
    pub p_per_m: T,
    pub i_per_m_s: T,
    pub anti_windup: AntiWindup,
    /// No integration while `|e|` is below it (m).
    pub deadband_m: T,
    /// The integrator's leak λ (1/s).
    pub leak_per_s: T,
    /// A command below it is sent as 0 (fraction of full duty).
    pub output_deadband: T,
}

impl<T: Real> PiGains<T> {
    /// From the gains as the study file gives them (per mm, per mm·s), with the
    /// default form: the clamp, no deadbands, no leak.
    pub fn from_mm(p_per_mm: f64, i_per_mm_s: f64) -> Self {
        PiGains {
            p_per_m: T::c(p_per_mm * 1e3),
            i_per_m_s: T::c(i_per_mm_s * 1e3),
            anti_windup: AntiWindup::Clamp,
            deadband_m: T::zero(),
            leak_per_s: T::zero(),
            output_deadband: T::zero(),
        }
    }

    /// From the values of [`KEYS`].
    pub fn build(v: &dyn Values) -> Self {
        PiGains {
            anti_windup: AntiWindup::from_word(v.choice("anti_windup")),
            deadband_m: T::c(v.number("integrator_deadband_mm") * 1e-3),
            leak_per_s: T::c(v.number("integral_leak_per_s")),
            output_deadband: T::c(v.number("output_deadband")),
            ..PiGains::from_mm(v.number("p_per_mm"), v.number("i_per_mm_s"))
        }
    }

    /// The same gains at another precision.
    pub fn cast<U: Real>(&self) -> PiGains<U> {
        PiGains {
            p_per_m: U::c(self.p_per_m.f64()),
            i_per_m_s: U::c(self.i_per_m_s.f64()),
            anti_windup: self.anti_windup,
            deadband_m: U::c(self.deadband_m.f64()),
            leak_per_s: U::c(self.leak_per_s.f64()),
            output_deadband: U::c(self.output_deadband.f64()),
        }
    }

    /// The law in a report, with its gains in the study's units.
    pub fn describe(&self, mark: &dyn Fn(&str) -> String) -> Vec<Text> {
        let leak = self.leak_per_s.f64();
        let integral = if leak > 0.0 {
            "I_c, with İ_c = e_c − λ I_c"
        } else {
            "I ∫ e_c dt"
        };
        let law = if leak > 0.0 {
            "e_c = x_d − x̂,    İ_c = e_c − λ I_c,    d = P e_c + I I_c,    d_c = sat(d)"
        } else {
            "e_c = x_d − x̂,    d = P e_c + I ∫ e_c dt,    d_c = sat(d)"
        };
        let mut form = vec![match self.anti_windup {
            AntiWindup::Clamp => format!(
                "Anti-windup{}: the integral is clamped so that its contribution alone never exceeds full duty.",
                mark("anti_windup")
            ),
            AntiWindup::Conditional => format!(
                "Anti-windup{}: conditional integration — the integrator does not integrate while the command is saturated and the error would drive it further into saturation.",
                mark("anti_windup")
            ),
            AntiWindup::Off => format!(
                "No anti-windup{}: the integral winds up while the command saturates (held finite only by a guard at {} times full duty, which no run reaches).",
                mark("anti_windup"),
                shown(WINDUP_GUARD_DUTY)
            ),
        }];
        if leak > 0.0 {
            form.push(format!(
                "The integrator leaks: λ = {} /s{} (it forgets old error with the time constant 1/λ = {} s), discretised exactly for the error held over a control period.",
                shown(leak),
                mark("integral_leak_per_s"),
                shown(1.0 / leak),
            ));
        }
        if self.deadband_m.f64() > 0.0 {
            form.push(format!(
                "The integrator does not integrate while |e_c| < {} mm{}.",
                shown(self.deadband_m.f64() * 1e3),
                mark("integrator_deadband_mm"),
            ));
        }
        if self.output_deadband.f64() > 0.0 {
            form.push(format!(
                "A command with |d| < {}{} of full duty is sent as 0.",
                shown(self.output_deadband.f64()),
                mark("output_deadband"),
            ));
        }
        vec![
            Text::Para("PI, the vendor's (Table 1):".into()),
            Text::Eq(law.into()),
            Text::Para(format!(
                "The paper prints no units for the gains; hexrobust reads them as duty per millimetre of error and per millimetre-second of its integral: P = {} /mm{}, I = {} /(mm·s){}; the integral part is {integral}. {}",
                shown(self.p_per_m.f64() * 1e-3),
                mark("p_per_mm"),
                shown(self.i_per_m_s.f64() * 1e-3),
                mark("i_per_mm_s"),
                form.join(" "),
            )),
        ]
    }

    #[inline(always)]
    pub fn step(&self, st: &mut ControllerState<T>, obs: &Observation<T>, dt: T) -> Command<T> {
        let e = obs.x_d - obs.x;
        // the integral as the leak leaves it, and the weight of this sample's error
        let (kept, weight) = if self.leak_per_s > T::zero() {
            let (rho, c) = leak_factors(self.leak_per_s, dt);
            (rho * st.integral, c)
        } else {
            (st.integral, dt)
        };
        let integrates = e.abs() >= self.deadband_m;
        let mut next = if integrates { kept + e * weight } else { kept };
        match self.anti_windup {
            AntiWindup::Clamp => {
                let limit = T::one() / self.i_per_m_s;
                next = next.max(-limit).min(limit);
            }
            AntiWindup::Conditional => {
                let u = self.p_per_m * e + self.i_per_m_s * next;
                if integrates && u.abs() > T::one() && u * e > T::zero() {
                    next = kept;
                }
            }
            AntiWindup::Off => {
                let guard = T::c(WINDUP_GUARD_DUTY) / self.i_per_m_s;
                next = next.max(-guard).min(guard);
            }
        }
        st.integral = next;
        let mut u = self.p_per_m * e + self.i_per_m_s * st.integral;
        if u.abs() < self.output_deadband {
            u = T::zero();
        }
        Command {
            duty: saturate(u),
            unsaturated: u,
            s: T::zero(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proportional_and_integral_parts_and_the_clamp() {
        let g = PiGains::<f64>::from_mm(0.04, 0.02);
        let mut st = ControllerState::default();
        let obs = Observation {
            x: 0.100,
            v: 0.0,
            x_d: 0.102,
            v_d: 0.0,
            a_d: 0.0,
            p_est: 0.0,
        };
        let c = g.step(&mut st, &obs, 1e-3);
        // 2 mm error: P part 0.08, I part 0.02 · 2 mm · 1 ms = 4e-5
        assert!((c.unsaturated - (0.08 + 4e-5)).abs() < 1e-12, "{}", c.unsaturated);
        for _ in 0..100_000 {
            g.step(&mut st, &obs, 1e-3);
        }
        assert!(
            (g.i_per_m_s * st.integral - 1.0).abs() < 1e-12,
            "integral clamped at full duty"
        );
        assert_eq!(g.step(&mut st, &obs, 1e-3).duty, 1.0);
    }

    /// The leg at 0 and the set-point at `e`, so that the law's error is `e` exactly.
    fn at(e: f64) -> Observation<f64> {
        Observation {
            x: 0.0,
            v: 0.0,
            x_d: e,
            v_d: 0.0,
            a_d: 0.0,
            p_est: 0.0,
        }
    }

    /// The law as it ran before the firmware's form could be chosen, written out: the
    /// default form must give its bits exactly, so that every study that does not name
    /// the form keeps its numbers.
    fn clamped<T: Real>(g: &PiGains<T>, st: &mut ControllerState<T>, obs: &Observation<T>, dt: T) -> T {
        let e = obs.x_d - obs.x;
        let limit = T::one() / g.i_per_m_s;
        st.integral = (st.integral + e * dt).max(-limit).min(limit);
        g.p_per_m * e + g.i_per_m_s * st.integral
    }

    #[test]
    fn the_default_form_is_the_clamped_law_bit_for_bit() {
        fn check<T: Real>() {
            let g = PiGains::<T>::from_mm(0.04, 0.02);
            let (mut a, mut b) = (ControllerState::default(), ControllerState::default());
            let dt = T::c(1e-3);
            // errors of both signs over five decades, long enough to reach the clamp
            for k in 0..20_000 {
                let e = 1e-2 * ((k as f64) * 0.0137).sin() * 10f64.powi(-(k % 5));
                let obs = Observation {
                    x: T::c(0.1),
                    v: T::zero(),
                    x_d: T::c(0.1 + e),
                    v_d: T::zero(),
                    a_d: T::zero(),
                    p_est: T::zero(),
                };
                let c = g.step(&mut a, &obs, dt);
                let want = clamped(&g, &mut b, &obs, dt);
                assert_eq!(c.unsaturated.f64().to_bits(), want.f64().to_bits(), "{k}");
                assert_eq!(a.integral.f64().to_bits(), b.integral.f64().to_bits(), "{k}");
            }
            assert!(b.integral.abs() > T::zero());
        }
        check::<f32>();
        check::<f64>();
    }

    /// A constant error inside the integrator's deadband leaves the integral at zero
    /// for ever, the command the proportional part alone; just outside it the integral
    /// grows by `e Δt` each sample, as without a deadband.
    #[test]
    fn a_constant_error_inside_the_deadband_leaves_the_integral_at_zero() {
        let g = PiGains::<f64> {
            deadband_m: 0.5e-3,
            ..PiGains::from_mm(0.04, 0.02)
        };
        let mut st = ControllerState::default();
        for e in [0.4e-3, -0.4e-3, 0.4999e-3] {
            for _ in 0..10_000 {
                let c = g.step(&mut st, &at(e), 1e-3);
                assert_eq!(st.integral, 0.0);
                assert_eq!(c.unsaturated, g.p_per_m * e);
            }
        }
        let plain = PiGains::<f64>::from_mm(0.04, 0.02);
        let (mut a, mut b) = (ControllerState::default(), ControllerState::default());
        for _ in 0..1000 {
            let c = g.step(&mut a, &at(0.5e-3), 1e-3);
            assert_eq!(c, plain.step(&mut b, &at(0.5e-3), 1e-3));
        }
        assert!(
            (a.integral - 1000.0 * 0.5e-3 * 1e-3).abs() < 1e-15,
            "{}",
            a.integral
        );
    }

    /// The leak's update is the exact solution of `İ = e − λI` for the error held over a
    /// period: from `I₀` with no error it decays as `I₀ e^{−λt}` at every sample (a
    /// geometric sequence of ratio `e^{−λΔt}`), and under a constant error it follows
    /// `I₀ e^{−λt} + (e/λ)(1 − e^{−λt})` to its equilibrium `e/λ` — 1e-12 relative in
    /// f64 over 10⁴ samples, each with the step sizes 1 ms and 0.1 ms.
    #[test]
    fn the_leak_gives_the_geometric_decay_of_the_continuous_integrator() {
        let lambda = 2.0;
        let g = PiGains::<f64> {
            leak_per_s: lambda,
            anti_windup: AntiWindup::Off,
            ..PiGains::from_mm(0.0, 0.02)
        };
        for dt in [1e-3, 1e-4] {
            let i0 = 0.01;
            let mut st = ControllerState { integral: i0, w: 0.0 };
            let (rho, _) = leak_factors(lambda, dt);
            for k in 1..=10_000 {
                let before = st.integral;
                g.step(&mut st, &at(0.0), dt);
                assert_eq!(st.integral, rho * before, "geometric");
                let want = i0 * (-lambda * k as f64 * dt).exp();
                assert!(
                    (st.integral - want).abs() <= 1e-12 * want,
                    "{k}: {} vs {want}",
                    st.integral
                );
            }
            let e = 3e-3;
            let mut st = ControllerState { integral: i0, w: 0.0 };
            for k in 1..=10_000 {
                g.step(&mut st, &at(e), dt);
                let t = k as f64 * dt;
                let want = i0 * (-lambda * t).exp() + e / lambda * (1.0 - (-lambda * t).exp());
                assert!(
                    (st.integral - want).abs() <= 1e-12 * want,
                    "{k}: {} vs {want}",
                    st.integral
                );
            }
        }
    }

    /// `leak_factors` against `(1 − e^{−x})/x` in f64 across the switch between its
    /// series and its closed form, in both precisions: the f64 one within 1e-13
    /// relative, the f32 one within 1e-6 (a few ulps); and λ → 0 gives the plain
    /// integrator's `(1, Δt)`.
    #[test]
    fn the_leak_factors_are_accurate_on_both_sides_of_the_series() {
        let dt = 1e-3;
        for k in 0..=400 {
            let x = 10f64.powf(-8.0 + 9.0 * k as f64 / 400.0);
            let lambda = x / dt;
            let want = -(-x).exp_m1() / x * dt;
            let (rho, c) = leak_factors(lambda, dt);
            assert!((c - want).abs() <= 1e-13 * want, "f64 x = {x}: {c} vs {want}");
            assert!((rho - (-x).exp()).abs() <= 1e-15, "f64 x = {x}");
            let (rho, c) = leak_factors(lambda as f32, dt as f32);
            assert!(
                (c as f64 - want).abs() <= 1e-6 * want,
                "f32 x = {x}: {c} vs {want}"
            );
            assert!((rho as f64 - (-x).exp()).abs() <= 2e-7, "f32 x = {x}");
        }
        assert_eq!(leak_factors(0.0, dt), (1.0, dt));
        assert_eq!(leak_factors(0.0f32, 1e-3f32), (1.0, 1e-3f32));
    }

    /// Conditional integration: under a constant 10 mm error (P e = 0.4) the integral
    /// grows until the command saturates, `P e + I ∫e > 1`, and then stays there —
    /// within one sample's increment of `(1 − P e)/I` — while the clamp lets it reach
    /// full duty's `1/I` and no anti-windup lets it grow by `e Δt` every sample. When
    /// the error reverses, the conditional integral falls at once, by `e Δt` a sample,
    /// and the command leaves saturation; the clamped integral holds 0.4 of duty more
    /// than the saturation needed, and pushes that much harder against the reversed
    /// error. Under a saturating error of the other sign the conditional integral
    /// stops, likewise, where the command reaches −1.
    #[test]
    fn conditional_integration_stops_at_saturation_and_resumes_when_the_error_reverses() {
        let dt = 1e-3;
        let base = PiGains::<f64>::from_mm(0.04, 0.02);
        let form = |anti_windup| PiGains { anti_windup, ..base };
        let (cond, clamp, off) = (
            form(AntiWindup::Conditional),
            form(AntiWindup::Clamp),
            form(AntiWindup::Off),
        );
        let e = 10e-3;
        let mut s = [ControllerState::default(); 3];
        let n = 5000;
        for _ in 0..n {
            cond.step(&mut s[0], &at(e), dt);
            clamp.step(&mut s[1], &at(e), dt);
            off.step(&mut s[2], &at(e), dt);
        }
        let stop = (1.0 - base.p_per_m * e) / base.i_per_m_s;
        assert!(
            s[0].integral <= stop + e * dt && s[0].integral > stop - e * dt,
            "{} vs {stop}",
            s[0].integral
        );
        let held = s[0].integral;
        for _ in 0..1000 {
            let c = cond.step(&mut s[0], &at(e), dt);
            assert_eq!(s[0].integral, held, "no integration while saturated further");
            // the integral stops at the last sample that keeps the command within full
            // duty: one more increment would saturate it
            assert!(
                c.duty <= 1.0 && c.duty + base.i_per_m_s * e * dt > 1.0,
                "{}",
                c.duty
            );
        }
        assert!((s[1].integral - 1.0 / base.i_per_m_s).abs() < 1e-15);
        assert!(
            (s[2].integral - n as f64 * e * dt).abs() < 1e-12,
            "{}",
            s[2].integral
        );
        // the error reverses
        let back = -1e-3;
        let c = cond.step(&mut s[0], &at(back), dt);
        assert!((s[0].integral - (held + back * dt)).abs() < 1e-15);
        assert!(c.duty < 1.0 && c.duty > 0.0, "{}", c.duty);
        // the clamped integral holds full duty's worth, 0.4 more than the saturation
        // needed, and so drives 0.4 harder against the reversed error
        let k = clamp.step(&mut s[1], &at(back), dt);
        assert!((k.duty - c.duty - base.p_per_m * e).abs() < 2.0 * base.i_per_m_s * e * dt);
        // a saturating error of the other sign: the integral falls while the command
        // is inside the limits and stops where it saturates at −1
        for _ in 0..20_000 {
            cond.step(&mut s[0], &at(-e), dt);
        }
        let stop = (-1.0 + base.p_per_m * e) / base.i_per_m_s;
        assert!(
            s[0].integral >= stop - e * dt && s[0].integral < stop + e * dt,
            "{} vs {stop}",
            s[0].integral
        );
    }

    /// Without anti-windup the integral winds up until the guard, `WINDUP_GUARD_DUTY`
    /// times full duty's integral, and no further.
    #[test]
    fn without_anti_windup_the_integral_stops_only_at_the_guard() {
        let g = PiGains::<f64> {
            anti_windup: AntiWindup::Off,
            ..PiGains::from_mm(0.04, 0.02)
        };
        let guard = WINDUP_GUARD_DUTY / g.i_per_m_s;
        let mut st = ControllerState {
            integral: guard - 1e-4,
            w: 0.0,
        };
        for _ in 0..100 {
            g.step(&mut st, &at(0.2), 1e-3);
        }
        assert_eq!(st.integral, guard);
        let c = g.step(&mut st, &at(-0.2), 1e-3);
        assert!(st.integral < guard && c.duty == 1.0);
    }

    /// The output deadband sends a command below it as 0, and one at or above it as
    /// computed; the integrator is not affected.
    #[test]
    fn the_output_deadband_sends_small_commands_as_zero() {
        let g = PiGains::<f64> {
            output_deadband: 0.05,
            ..PiGains::from_mm(0.04, 0.0001)
        };
        let plain = PiGains::<f64> {
            output_deadband: 0.0,
            ..g
        };
        for e in [1e-3, -1e-3, 1.2e-3, -1.24e-3, 1.26e-3, -2e-3, 30e-3] {
            let (mut a, mut b) = (ControllerState::default(), ControllerState::default());
            let c = g.step(&mut a, &at(e), 1e-3);
            let p = plain.step(&mut b, &at(e), 1e-3);
            assert_eq!(a, b);
            if p.unsaturated.abs() < 0.05 {
                assert_eq!((c.duty, c.unsaturated), (0.0, 0.0), "{e}");
            } else {
                assert_eq!(c, p, "{e}");
            }
        }
    }

    /// `describe` names each form the law has, and only those.
    #[test]
    fn the_description_names_the_firmware_form() {
        let text = |g: &PiGains<f64>| {
            g.describe(&|_| String::new())
                .into_iter()
                .map(|t| match t {
                    Text::Para(s) | Text::Eq(s) => s,
                })
                .collect::<Vec<_>>()
                .join("\n")
        };
        let plain = text(&PiGains::from_mm(0.04, 0.02));
        assert!(plain.contains("clamped so that its contribution alone never exceeds full duty"));
        for word in ["leak", "deadband", "sent as 0", "conditional"] {
            assert!(!plain.contains(word), "{word}: {plain}");
        }
        let all = text(&PiGains {
            anti_windup: AntiWindup::Conditional,
            deadband_m: 0.2e-3,
            leak_per_s: 0.5,
            output_deadband: 0.03,
            ..PiGains::from_mm(0.04, 0.02)
        });
        for want in [
            "conditional integration",
            "λ = 0.5 /s",
            "1/λ = 2 s",
            "|e_c| < 0.2 mm",
            "|d| < 0.03 of full duty",
            "İ_c = e_c − λ I_c",
        ] {
            assert!(all.contains(want), "{want}: {all}");
        }
        assert!(text(&PiGains {
            anti_windup: AntiWindup::Off,
            ..PiGains::from_mm(0.04, 0.02)
        })
        .contains("No anti-windup"));
        for w in ANTI_WINDUP_WORDS {
            assert_eq!(AntiWindup::from_word(w).word(), *w);
        }
    }
}
