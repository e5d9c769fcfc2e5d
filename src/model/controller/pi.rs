//! The vendor's PI controller (Table 1: P = 0.04, I = 0.02).
//!
//! ```text
//! e_c = x_d − x̂,     d = P e_c + I ∫ e_c dt,     d_c = sat(d)
//! ```
//!
//! The paper gives no units for P and I. hexrobust reads them as per millimetre of
//! error and per millimetre-second of integrated error — the vendor's software works
//! in millimetres — and converts them to SI on load. The integral is clamped so that
//! its contribution alone never exceeds full duty (a common anti-windup in vendor
//! firmware; without it an end-stop contact would wind the integrator up without bound).

use super::{saturate, shown, Command, ControllerState, Key, KeyKind, Observation, Text, Values};
use crate::model::real::Real;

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
];

/// The loop gains a gain-margin study scales.
pub const MARGIN_AXES: [&str; 2] = ["p_per_mm", "i_per_mm_s"];

/// PI gains in SI: duty per metre and per metre-second.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PiGains<T> {
    pub p_per_m: T,
    pub i_per_m_s: T,
}

impl<T: Real> PiGains<T> {
    /// From the gains as the study file gives them (per mm, per mm·s).
    pub fn from_mm(p_per_mm: f64, i_per_mm_s: f64) -> Self {
        PiGains {
            p_per_m: T::c(p_per_mm * 1e3),
            i_per_m_s: T::c(i_per_mm_s * 1e3),
        }
    }

    /// From the values of [`KEYS`].
    pub fn build(v: &dyn Values) -> Self {
        PiGains::from_mm(v.number("p_per_mm"), v.number("i_per_mm_s"))
    }

    /// The same gains at another precision.
    pub fn cast<U: Real>(&self) -> PiGains<U> {
        PiGains {
            p_per_m: U::c(self.p_per_m.f64()),
            i_per_m_s: U::c(self.i_per_m_s.f64()),
        }
    }

    /// The law in a report, with its gains in the study's units.
    pub fn describe(&self, mark: &dyn Fn(&str) -> String) -> Vec<Text> {
        vec![
            Text::Para("PI, the vendor's (Table 1):".into()),
            Text::Eq("e_c = x_d − x̂,    d = P e_c + I ∫ e_c dt,    d_c = sat(d)".into()),
            Text::Para(format!(
                "The paper prints no units for the gains; hexrobust reads them as duty per millimetre of error and per millimetre-second of its integral: P = {} /mm{}, I = {} /(mm·s){}. Anti-windup: the integral is clamped so that its contribution alone never exceeds full duty.",
                shown(self.p_per_m.f64() * 1e-3),
                mark("p_per_mm"),
                shown(self.i_per_m_s.f64() * 1e-3),
                mark("i_per_mm_s"),
            )),
        ]
    }

    #[inline(always)]
    pub fn step(&self, st: &mut ControllerState<T>, obs: &Observation<T>, dt: T) -> Command<T> {
        let e = obs.x_d - obs.x;
        let limit = T::one() / self.i_per_m_s;
        st.integral = (st.integral + e * dt).max(-limit).min(limit);
        let u = self.p_per_m * e + self.i_per_m_s * st.integral;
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
}
