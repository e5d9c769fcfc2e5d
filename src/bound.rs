//! The a-priori bound on the SMC's switching gain (MODEL.md erratum 5).
//!
//! For a leg whose true plant is `m ẍ + b ẋ + k x = F d + p` with `p = −M g(t) + w(t)`
//! (the payload's load, `g` the load per kilogram from the trajectory, and a bounded
//! disturbance `|w| ≤ A`), and a controller built on the nominal `m₀, b₀, k₀, F₀, M₀`
//! (eq 31, `p_est = −M₀ g`), the sliding variable `s = ė + λ_P e + λ_I ∫e` obeys
//!
//! ```text
//! m ṡ = −F η σ(s) + p̃,
//! p̃ = f (b₀ − m₀λ_P) ẋ − (b − mλ_P) ẋ + f (k₀ − m₀λ_I) x − (k − mλ_I) x
//!     − (M − f M₀) g + w + (f m₀ − m) Q,        f = F / F₀,  Q = ẍ_d + λ_P ẋ_d + λ_I x_d .
//! ```
//!
//! With the exact model (`f = 1`, `m = m₀`, …) this is `m ṡ = p − p_est − F η σ(s)`,
//! the paper's eq 24. The Lyapunov function `V = m s² / 2` then has
//! `V̇ = s (p̃ − F η σ(s)) ≤ −ε |s|` for the sign function whenever `F η ≥ |p̃| + ε`,
//! so the switching gain must satisfy
//!
//! ```text
//! η  >  η_min = max over the uncertainty box and the trajectory of (|p̃| + ε) / F .
//! ```
//!
//! (The printed eq 25 has the sign of ε wrong.) The bound is evaluated on the desired
//! trajectory (`x ≈ x_d`, `ẋ ≈ ẋ_d`: on the sliding surface the error is small);
//! `p̃ / F` is affine in `1/F` and in each of `b, k, m, M`, so its extremes over a box
//! lie at the box's vertices, which are enumerated; the disturbance adds `A / F`.
//!
//! This is the continuous-time argument. Sampling at 1 kHz, 12-bit quantisation, the
//! filtered velocity estimate and duty saturation are not in it; issue 5 asks for
//! them to be accounted for (a bound that includes them, or a measured margin).

use crate::trajectory::Setpoints;

/// An interval `[lo, hi]` of one plant parameter.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

impl Interval {
    /// A known value.
    pub fn point(v: f64) -> Interval {
        Interval { lo: v, hi: v }
    }
}

/// The uncertainty box of one leg and the controller's nominal model.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct LegBox {
    pub m: Interval,
    pub b: Interval,
    pub k: Interval,
    pub f_max: Interval,
    /// True payload mass (kg).
    pub payload_kg: Interval,
    /// Largest disturbance amplitude (N).
    pub disturbance_n: f64,
    /// The controller's m₀, b₀, k₀, F₀ and payload M₀.
    pub nominal: [f64; 5],
}

/// The surface gains of the SMC.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Surface {
    pub lambda_p: f64,
    pub lambda_i: f64,
}

/// The bound and where it is reached.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Bound {
    /// `max (|p̃| + ε) / F` (dimensionless, a fraction of full duty).
    pub eta_min: f64,
    /// The largest mismatch `|p̃|` (N) over the box and the trajectory.
    pub p_tilde_max_n: f64,
    /// Where `eta_min` is reached: control step and leg (0-based).
    pub step: usize,
    pub leg: usize,
}

/// `p̃ / F` at one vertex and one set-point.
#[allow(clippy::too_many_arguments)]
fn p_tilde(
    lb: &LegBox,
    s: Surface,
    m: f64,
    b: f64,
    k: f64,
    f_max: f64,
    payload: f64,
    x: f64,
    v: f64,
    a: f64,
    g: f64,
) -> f64 {
    let [m0, b0, k0, f0, pm0] = lb.nominal;
    let f = f_max / f0;
    let q = a + s.lambda_p * v + s.lambda_i * x;
    f * (b0 - m0 * s.lambda_p) * v - (b - m * s.lambda_p) * v + f * (k0 - m0 * s.lambda_i) * x
        - (k - m * s.lambda_i) * x
        - (payload - f * pm0) * g
        + (f * m0 - m) * q
}

/// The bound for the legs' boxes `legs[i]` along the set-points, with margin `ε` (N).
/// The set-points' load per kilogram is the weight and inertia of the payload; the
/// sign convention of [`crate::trajectory`] (`p = M · load_per_kg`) is used.
pub fn eta_min(legs: &[LegBox; 6], s: Surface, sp: &Setpoints, epsilon_n: f64) -> Bound {
    let mut best = Bound {
        eta_min: f64::NEG_INFINITY,
        p_tilde_max_n: 0.0,
        step: 0,
        leg: 0,
    };
    for k in 0..sp.len() {
        for (i, lb) in legs.iter().enumerate() {
            let (x, v, a) = (sp.x_d[k][i], sp.v_d[k][i], sp.a_d[k][i]);
            // p = M·load (load < 0 under gravity); the formula above uses p = −M g
            let g = -sp.load_per_kg[k][i];
            for vertex in 0..32u32 {
                let pick = |bit: u32, iv: Interval| if vertex & (1 << bit) == 0 { iv.lo } else { iv.hi };
                let (m, b, kk, fm, pm) = (
                    pick(0, lb.m),
                    pick(1, lb.b),
                    pick(2, lb.k),
                    pick(3, lb.f_max),
                    pick(4, lb.payload_kg),
                );
                let pt = p_tilde(lb, s, m, b, kk, fm, pm, x, v, a, g).abs() + lb.disturbance_n;
                let eta = (pt + epsilon_n) / fm;
                if eta > best.eta_min {
                    best = Bound {
                        eta_min: eta,
                        p_tilde_max_n: best.p_tilde_max_n.max(pt),
                        step: k,
                        leg: i,
                    };
                }
                best.p_tilde_max_n = best.p_tilde_max_n.max(pt);
            }
        }
    }
    best
}

/// The legs' boxes of a study: each uncertain parameter's support from its
/// `[uncertainty]` distribution, every other parameter at its nominal value. An
/// untruncated normal has no finite box and is an error that names it.
pub fn study_boxes(study: &crate::study::Study) -> Result<[LegBox; 6], String> {
    let a = study.actuator;
    let point = Interval::point;
    let mut b = LegBox {
        m: point(a.m),
        b: point(a.b),
        k: point(a.k),
        f_max: point(a.f_max),
        payload_kg: point(study.payload_kg),
        disturbance_n: study.disturbance_amplitude_n,
        nominal: [a.m, a.b, a.k, a.f_max, study.payload_kg],
    };
    if let Some(mc) = &study.montecarlo {
        for p in &mc.params {
            let (lo, hi) = p.distribution.support();
            if !(lo.is_finite() && hi.is_finite()) {
                return Err(format!(
                    "uncertainty.{}: an untruncated normal has no finite bound; add `truncate`",
                    p.name
                ));
            }
            let iv = Interval { lo, hi };
            match p.name.as_str() {
                "actuator.mass_kg" => b.m = iv,
                "actuator.damping_n_s_per_m" => b.b = iv,
                "actuator.stiffness_n_per_m" => b.k = iv,
                "actuator.force_max_n" => b.f_max = iv,
                "payload.mass_kg" => b.payload_kg = iv,
                "disturbance.amplitude_n" => b.disturbance_n = hi,
                _ => {} // power, frequency and noise do not enter p̃
            }
        }
    }
    Ok([b; 6])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One leg held still at x = 0.1 m with a known mismatch, solved by hand.
    ///
    /// Nominal m₀ = 40 kg, b₀ = 1500 N·s/m, k₀ = 0, F₀ = 150 N, M₀ = 3 kg; true
    /// m = 40, b = 1500, k = 200 N/m (an unmodelled spring), F = 120 N, M = 3.3 kg;
    /// load per kg −1.6 N/kg (g = 1.6); λ_P = 0.4, λ_I = 0.02; disturbance 1 N; ε = 0.5 N.
    /// At rest on the set-point (v = a = 0): f = 0.8, Q = λ_I x = 0.002,
    /// p̃ = f (k₀ − m₀λ_I) x − (k − mλ_I) x − (M − f M₀) g + (f m₀ − m) Q
    ///    = 0.8·(−0.8)·0.1 − (200 − 0.8)·0.1 − (3.3 − 2.4)·1.6 + (32 − 40)·0.002
    ///    = −0.064 − 19.92 − 1.44 − 0.016 = −21.44 N;
    /// η_min = (21.44 + 1 + 0.5) / 120 = 0.19116…
    #[test]
    fn a_hand_solved_leg() {
        let lb = LegBox {
            m: Interval::point(40.0),
            b: Interval::point(1500.0),
            k: Interval::point(200.0),
            f_max: Interval::point(120.0),
            payload_kg: Interval::point(3.3),
            disturbance_n: 1.0,
            nominal: [40.0, 1500.0, 0.0, 150.0, 3.0],
        };
        let sp = Setpoints {
            dt_s: 1e-3,
            x_d: vec![[0.1; 6]],
            v_d: vec![[0.0; 6]],
            a_d: vec![[0.0; 6]],
            load_per_kg: vec![[-1.6; 6]],
            pose: vec![[0.0; 6]],
        };
        let b = eta_min(
            &[lb; 6],
            Surface {
                lambda_p: 0.4,
                lambda_i: 0.02,
            },
            &sp,
            0.5,
        );
        assert!((b.p_tilde_max_n - 22.44).abs() < 1e-12, "{}", b.p_tilde_max_n);
        assert!((b.eta_min - 22.94 / 120.0).abs() < 1e-12, "{}", b.eta_min);
    }

    /// The exact model with no disturbance needs only ε; widening any interval raises
    /// the bound, and the worst vertex has the smallest force.
    #[test]
    fn the_exact_model_needs_only_epsilon_and_boxes_only_raise_it() {
        let study = crate::study::Study::parse(
            include_str!("../studies/paper.toml"),
            std::path::Path::new("paper.toml"),
        )
        .unwrap();
        let sp = study.setpoints().unwrap();
        let a = study.actuator;
        let exact = LegBox {
            m: Interval::point(a.m),
            b: Interval::point(a.b),
            k: Interval::point(a.k),
            f_max: Interval::point(a.f_max),
            payload_kg: Interval::point(study.payload_kg),
            disturbance_n: 0.0,
            nominal: [a.m, a.b, a.k, a.f_max, study.payload_kg],
        };
        let s = Surface {
            lambda_p: 0.4,
            lambda_i: 0.02,
        };
        let b0 = eta_min(&[exact; 6], s, &sp, 0.5);
        assert!(b0.p_tilde_max_n < 1e-9, "exact model: p̃ = {}", b0.p_tilde_max_n);
        assert!((b0.eta_min - 0.5 / a.f_max).abs() < 1e-12);
        let mut wide = exact;
        wide.b = Interval {
            lo: 0.8 * a.b,
            hi: 1.2 * a.b,
        };
        wide.f_max = Interval {
            lo: 0.9 * a.f_max,
            hi: 1.1 * a.f_max,
        };
        wide.disturbance_n = 1.35;
        let b1 = eta_min(&[wide; 6], s, &sp, 0.5);
        assert!(b1.eta_min > b0.eta_min);
        let mut wider = wide;
        wider.payload_kg = Interval { lo: 2.0, hi: 4.5 };
        assert!(eta_min(&[wider; 6], s, &sp, 0.5).eta_min > b1.eta_min);
    }
}
