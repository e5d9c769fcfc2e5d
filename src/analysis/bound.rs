//! The a-priori bound on the SMC's switching gain (erratum 5 in docs/model.md).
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
//! **The ultimate bound** (erratum 6). With `σ(s) = tanh(s/φ)`, `ṡ` has the sign of
//! `−s` wherever `tanh(|s|/φ) > |p̃|/(F η)`, so every trajectory ends in, and stays in,
//!
//! ```text
//! |s| ≤ φ · atanh(r / η),      r = max |p̃| / F   (needs η > r).
//! ```
//!
//! **What sampling breaks** ([`Sampled`]). The argument is in continuous time with
//! the true state. The controller instead holds its duty for T = 1 ms and computes
//! it from the 12-bit reading `x̂` and the filtered difference `v̂`. Four effects,
//! each bounded from the study:
//!
//! 1. *Velocity-estimate error* `ε_v = |v̂ − ẋ|`. Quantisation (step `q = stroke/4095`)
//!    through the backward difference and the filter `α` gives at most `α q / T`
//!    (the filter's response to a difference of two errors each within ±q/2 is
//!    `α (n_k − α Σ (1−α)^{j−1} n_{k−j}) / T`, at most `α q / T`); the estimate's lag
//!    `τ_f = T (1/α − 1/2)` (the filter's `T (1−α)/α` on a ramp plus the backward
//!    difference's half period; checked against a simulated ramp in the tests) on the
//!    path's own acceleration adds `τ_f · max|ẍ_d|`.
//!    Gaussian noise of σ counts adds a standard deviation `(α/T) σ q √(2/(2−α))` to
//!    `v̂`: it has no hard bound (a 4σ allowance per sample would make the bound
//!    demand more than the saturation limit allows, though the plant averages the
//!    noise over its ~20 ms time constant), so it is **not** in the bound; its effect
//!    is what the Monte Carlo *measures* (the margin of every instance's max |s|
//!    against its band).
//! 2. The law cancels `(b₀ − m₀λ_P) ẋ + (k₀ − m₀λ_I) x` with the *estimates*, so the
//!    errors enter the perturbation: `|p̃|` grows by
//!    `f (|b₀ − m₀λ_P| ε_v + |k₀ − m₀λ_I| ε_x)`, `ε_x = q/2`. This is the
//!    sampled `η_min` and `r`.
//! 3. The switching acts on `ŝ = s + Δ`, `|Δ| ≤ ε_v + λ_P ε_x + τ_f (|p̃| + F η)/m`
//!    (the last term: the estimate's lag `τ_f` on the acceleration the
//!    switching itself causes near the surface, at most `(|p̃| + F η)/m`; it grows
//!    with η and is what bounds the sign function's limit cycle), and a held duty
//!    lets `s` run on for one period at `|ṡ| ≤ (|p̃| + F η)/m`. The band on the true
//!    `s` is then `φ atanh(r_sampled/η) + Δ + T (|p̃| + F η)/m` (tanh) and
//!    `Δ + T (|p̃| + F η)/m` (sign, whose continuous band is 0).
//! 4. The same lag enters the law's cancellation of term 2: `|p̃|` grows by
//!    `c (|p̃| + F η)` with `c = f |b₀ − m₀λ_P| τ_f / m`, so `|p̃_eff| = (|p̃| + c F η)/(1 − c)`
//!    grows with η. The condition `F η > |p̃_eff| + ε` at every vertex holds when
//!    `η > η_s + c (P + F_hi η) / ((1 − c) F_lo)` (η_s the sampled η_min of term 2,
//!    `P` its largest |p̃|, `F_lo`, `F_hi` the box's force range), which is linear in
//!    η and solved in closed form: [`Analysis::eta_min_sampled`] (infinite when `c`
//!    is too large for any η).
//!    This is the bound the Monte Carlo checks.
//!
//! **Saturation.** The law saturates wherever `|d_eq| + η > 1`; on the path, with the
//! nominal model, `d_eq = (b₀ ẋ_d + k₀ x_d − p_est + m₀ ẍ_d)/F₀`, so `η ≤ η_sat =
//! 1 − max |d_eq| − |b₀ − m₀λ_P| ε_v / F₀` keeps the argument intact; above it the
//! reaching condition can fail, and the check reports saturated instances apart.

use crate::model::controller::Switching;
use crate::model::friction::FrictionParams;
use crate::model::trajectory::Setpoints;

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

/// The friction of one leg's actuator as an interval per parameter (SI units): the
/// study's `[friction]` value, or the uncertain parameter's support. Carried with the
/// box; the bound's p̃ does not use it (the controllers model no friction).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FrictionBox {
    /// Coulomb friction F_c (N).
    pub coulomb_n: Interval,
    /// Breakaway friction F_s (N).
    pub breakaway_n: Interval,
    /// Stribeck velocity v_s (m/s).
    pub stribeck_velocity_m_s: Interval,
    /// Forward efficiency η_f.
    pub forward_efficiency: Interval,
    /// Back-drive efficiency η_b.
    pub backdrive_efficiency: Interval,
}

impl FrictionBox {
    /// Known friction.
    pub fn point(f: &FrictionParams) -> FrictionBox {
        FrictionBox {
            coulomb_n: Interval::point(f.coulomb_n),
            breakaway_n: Interval::point(f.breakaway_n),
            stribeck_velocity_m_s: Interval::point(f.stribeck_velocity_m_s),
            forward_efficiency: Interval::point(f.forward_efficiency),
            backdrive_efficiency: Interval::point(f.backdrive_efficiency),
        }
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
    /// The actuator's friction (not in the bound's p̃).
    pub friction: FrictionBox,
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
    /// `r = max |p̃| / F`: the ratio in the ultimate bound (no ε).
    pub ratio_max: f64,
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

/// The margin ε of the reaching condition (N) when neither the study (`[switching_gain]
/// epsilon_n`, see [`crate::study::Study::epsilon_n`]) nor the command line gives one.
pub use crate::study::gain_study::DEFAULT_EPSILON_N;

/// `epsilon_n` if it is a usable margin ε (finite and > 0), else why not.
pub fn check_epsilon_n(epsilon_n: f64) -> Result<f64, String> {
    if epsilon_n.is_finite() && epsilon_n > 0.0 {
        Ok(epsilon_n)
    } else {
        Err(format!(
            "epsilon_n = {epsilon_n} N: the margin of the reaching condition must be finite and greater than 0 (e.g. 0.5)"
        ))
    }
}

/// The bound for the legs' boxes `legs[i]` along the set-points, with margin `ε` (N).
/// The set-points' load per kilogram is the weight and inertia of the payload; the
/// sign convention of [`crate::model::trajectory`] (`p = M · load_per_kg`) is used.
pub fn eta_min(legs: &[LegBox; 6], s: Surface, sp: &Setpoints, epsilon_n: f64) -> Bound {
    eta_min_sampled(legs, s, sp, epsilon_n, 0.0, 0.0)
}

/// [`eta_min`] with the state-estimate errors `ε_v` (m/s) and `ε_x` (m) added to the
/// perturbation as the law's cancellation carries them (term 2 of the module docs).
pub fn eta_min_sampled(
    legs: &[LegBox; 6],
    s: Surface,
    sp: &Setpoints,
    epsilon_n: f64,
    eps_v: f64,
    eps_x: f64,
) -> Bound {
    let mut best = Bound {
        eta_min: f64::NEG_INFINITY,
        p_tilde_max_n: 0.0,
        ratio_max: 0.0,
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
                let [m0, b0, k0, f0, _] = lb.nominal;
                let estimate =
                    fm / f0 * ((b0 - m0 * s.lambda_p).abs() * eps_v + (k0 - m0 * s.lambda_i).abs() * eps_x);
                let pt = p_tilde(lb, s, m, b, kk, fm, pm, x, v, a, g).abs() + lb.disturbance_n + estimate;
                let eta = (pt + epsilon_n) / fm;
                if eta > best.eta_min {
                    best.eta_min = eta;
                    best.step = k;
                    best.leg = i;
                }
                best.p_tilde_max_n = best.p_tilde_max_n.max(pt);
                best.ratio_max = best.ratio_max.max(pt / fm);
            }
        }
    }
    best
}

/// The legs' boxes of a study: each uncertain parameter's support from its
/// `[uncertainty]` distribution (in SI units), every other parameter at its nominal
/// value, the friction at the study's `[friction]`. An untruncated normal has no
/// finite box and is an error that names it — except on the disturbance phase, which
/// has no box: `w = A sin(ω t + φ)` keeps `|w| ≤ A` for every phase.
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
        friction: FrictionBox::point(&study.friction),
        nominal: [a.m, a.b, a.k, a.f_max, study.payload_kg],
    };
    if let Some(mc) = &study.montecarlo {
        use crate::study::uncertainty::UncertainParam::*;
        for p in mc.params.iter().filter(|p| p.param != DisturbancePhase) {
            let (lo, hi) = p.distribution.support();
            if !(lo.is_finite() && hi.is_finite()) {
                return Err(format!(
                    "uncertainty.{}: an untruncated normal has no finite bound; add `truncate`",
                    p.name
                ));
            }
            let iv = Interval {
                lo: p.param.to_si(lo),
                hi: p.param.to_si(hi),
            };
            let f = &mut b.friction;
            match p.param {
                ActuatorMass => b.m = iv,
                ActuatorDamping => b.b = iv,
                ActuatorStiffness => b.k = iv,
                ActuatorForceMax => b.f_max = iv,
                PayloadMass => b.payload_kg = iv,
                DisturbanceAmplitude => b.disturbance_n = iv.hi,
                FrictionCoulomb => f.coulomb_n = iv,
                FrictionBreakaway => f.breakaway_n = iv,
                FrictionStribeck => f.stribeck_velocity_m_s = iv,
                FrictionForward => f.forward_efficiency = iv,
                FrictionBackdrive => f.backdrive_efficiency = iv,
                // the bound is on the force p̃: power, the disturbance's frequency and
                // phase (|w| ≤ A whatever they are) and the sensor's noise do not enter it
                ActuatorPowerMax | DisturbanceFrequency | DisturbancePhase | SensorNoise => {}
            }
        }
    }
    Ok([b; 6])
}

/// `φ · atanh(r / η)` (m/s), or `None` when `η ≤ r` (no ultimate bound).
///
/// ```
/// use hexrobust::analysis::bound::ultimate_band;
/// // r/η = tanh(1): the band is exactly one boundary layer
/// let b = ultimate_band(0.02, 1.0, 1f64.tanh()).unwrap();
/// assert!((b - 0.02).abs() < 1e-15);
/// // the gain must exceed the perturbation ratio
/// assert_eq!(ultimate_band(0.02, 0.1, 0.1), None);
/// ```
pub fn ultimate_band(phi_m_s: f64, eta: f64, ratio: f64) -> Option<f64> {
    (eta > ratio).then(|| phi_m_s * (ratio / eta).atanh())
}

/// The sensor and sampling terms of the module docs, terms 1–3 (SI units).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Sampled {
    /// Quantisation step q (m).
    pub q_m: f64,
    /// Filter coefficient α.
    pub alpha: f64,
    /// `α q / T`: the velocity estimate's quantisation error (m/s).
    pub velocity_quantisation_m_s: f64,
    /// The standard deviation of the velocity estimate's noise at the study's
    /// largest sensor noise (m/s); not in the bound (see the module docs).
    pub velocity_noise_sd_m_s: f64,
    /// The filter's lag on the path's acceleration (m/s).
    pub velocity_lag_m_s: f64,
    /// ε_v: quantisation and lag (m/s).
    pub velocity_error_m_s: f64,
    /// ε_x = q/2 (m).
    pub position_error_m: f64,
    /// Δ = ε_v + λ_P ε_x: the controller's ŝ against the true s (m/s).
    pub surface_error_m_s: f64,
    /// The smallest true mass (kg) and the largest force (N), for the held-duty term.
    pub m_lo_kg: f64,
    pub f_hi_n: f64,
    pub dt_s: f64,
    /// The velocity estimate's lag τ_f = T (1/α − 1/2) (s).
    pub filter_lag_s: f64,
    /// The smallest force (N).
    pub f_lo_n: f64,
    /// `c = f |b₀ − m₀λ_P| τ_f / m` of term 4.
    pub lag_coupling: f64,
}

impl Sampled {
    /// `T (|p̃| + F η) / m`: how far s runs on during one held period (m/s).
    pub fn held_duty_m_s(&self, p_tilde_max_n: f64, eta: f64) -> f64 {
        self.dt_s * (p_tilde_max_n + self.f_hi_n * eta) / self.m_lo_kg
    }

    /// `τ_f (|p̃| + F η)/m`: the estimate's lag on the switching's own acceleration (m/s).
    pub fn switching_lag_m_s(&self, p_tilde_max_n: f64, eta: f64) -> f64 {
        self.filter_lag_s * (p_tilde_max_n + self.f_hi_n * eta) / self.m_lo_kg
    }
}

/// Which band a run's check uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BandKind {
    /// Above the sampled bound: the ultimate band with the sampling terms.
    Ultimate,
    /// At or below it there is no guaranteed band: the boundary layer itself
    /// (φ for tanh, 0 for sign) with the sampling terms.
    Layer,
}

/// The bound of a study, continuous and sampled, with the saturation limit.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Analysis {
    pub epsilon_n: f64,
    /// The continuous-time bound (η_min of the reaching condition in continuous time).
    pub continuous: Bound,
    /// With the sensor's estimate errors in the perturbation (terms 1–2).
    pub sampled: Bound,
    /// The complete sampled bound, with the lag on the switching (term 4); infinite
    /// when no η satisfies it.
    pub eta_min_sampled: f64,
    pub terms: Sampled,
    /// The largest nominal equivalent duty along the path.
    pub max_equivalent_duty: f64,
    /// η above which the law saturates on the path.
    pub eta_saturation: f64,
}

impl Analysis {
    /// `|p̃_eff|` at η (N): term 4 (infinite when `c ≥ 1`).
    pub fn p_tilde_eff_n(&self, eta: f64) -> f64 {
        let c = self.terms.lag_coupling;
        if c < 1.0 {
            (self.sampled.p_tilde_max_n + c * self.terms.f_hi_n * eta) / (1.0 - c)
        } else {
            f64::INFINITY
        }
    }

    /// `r_eff = max |p̃_eff| / F` at η.
    pub fn ratio_eff(&self, eta: f64) -> f64 {
        self.sampled.ratio_max + (self.p_tilde_eff_n(eta) - self.sampled.p_tilde_max_n) / self.terms.f_lo_n
    }

    /// The band on |s_true| (m/s) that a run at `eta` with boundary layer `phi_m_s`
    /// and `switching` is checked against, and what it is: the ultimate band where
    /// η exceeds `r_eff(η)` (so that the band exists), else the layer. Where the lag
    /// coupling leaves no sampled bound at all, the layer with the un-lagged |p̃|.
    pub fn band(&self, eta: f64, phi_m_s: f64, switching: Switching) -> (f64, BandKind) {
        let (p, ratio) = if self.eta_min_sampled.is_finite() {
            (self.p_tilde_eff_n(eta), self.ratio_eff(eta))
        } else {
            (self.sampled.p_tilde_max_n, f64::INFINITY)
        };
        let run_on = self.terms.surface_error_m_s
            + self.terms.switching_lag_m_s(p, eta)
            + self.terms.held_duty_m_s(p, eta);
        let layer = match switching {
            Switching::Tanh => phi_m_s,
            Switching::Sign => 0.0,
        };
        match switching {
            Switching::Tanh => match ultimate_band(phi_m_s, eta, ratio) {
                Some(b) => (b + run_on, BandKind::Ultimate),
                None => (layer + run_on, BandKind::Layer),
            },
            Switching::Sign if eta > ratio => (run_on, BandKind::Ultimate),
            Switching::Sign => (run_on, BandKind::Layer),
        }
    }
}

/// The bound of the study's SMC `controller` over its uncertainty box ([`study_boxes`]) along the
/// set-points `sp`, with margin ε.
pub fn analyse(
    study: &crate::study::Study,
    controller: &crate::study::NamedController,
    sp: &Setpoints,
    epsilon_n: f64,
) -> Result<Analysis, String> {
    check_epsilon_n(epsilon_n)?;
    let boxes = study_boxes(study)?;
    let crate::model::controller::Controller::Smc(smc) = controller.controller else {
        return Err(format!(
            "the bound is of a first-order SMC's switching gain; controller `{}` is {}",
            controller.name,
            controller.law.label()
        ));
    };
    let surface = Surface {
        lambda_p: smc.lambda_p,
        lambda_i: smc.lambda_i,
    };
    let continuous = eta_min(&boxes, surface, sp, epsilon_n);
    let sensor = crate::model::sensor::Sensor::<f64>::new(
        study.sensor_bits,
        study.geometry.stroke_m(),
        study.velocity_cutoff_hz,
        study.dt_s,
    );
    let q = sensor.stroke / sensor.max_count;
    let alpha = sensor.alpha;
    let t = study.dt_s;
    let mut sigma = study.sensor_noise_counts;
    if let Some(mc) = &study.montecarlo {
        for p in mc.params.iter().filter(|p| p.name == "sensor.noise_counts") {
            sigma = p.distribution.support().1;
        }
    }
    let a_ref = sp.a_d.iter().flatten().fold(0.0f64, |m, a| m.max(a.abs()));
    let quant = alpha * q / t;
    let noise_sd = alpha / t * sigma * q * (2.0 / (2.0 - alpha)).sqrt();
    // the estimate's lag on a ramp: the filter's T (1 − α)/α plus the backward
    // difference's T/2 (the difference is the velocity half a period ago)
    let tau_f = t * (1.0 / alpha - 0.5);
    let lag = tau_f * a_ref;
    let eps_v = quant + lag;
    let eps_x = q / 2.0;
    let sampled = eta_min_sampled(&boxes, surface, sp, epsilon_n, eps_v, eps_x);
    let lb = &boxes[0];
    let [m0, b0, k0, f0, pm0] = lb.nominal;
    let mut max_eq = 0.0f64;
    for k in 0..sp.len() {
        for i in 0..6 {
            let p_est = pm0 * sp.load_per_kg[k][i];
            let d = (b0 * sp.v_d[k][i] + k0 * sp.x_d[k][i] - p_est + m0 * sp.a_d[k][i]) / f0;
            max_eq = max_eq.max(d.abs());
        }
    }
    let terms = Sampled {
        q_m: q,
        alpha,
        velocity_quantisation_m_s: quant,
        velocity_noise_sd_m_s: noise_sd,
        velocity_lag_m_s: lag,
        velocity_error_m_s: eps_v,
        position_error_m: eps_x,
        surface_error_m_s: eps_v + smc.lambda_p * eps_x,
        m_lo_kg: boxes.iter().map(|b| b.m.lo).fold(f64::INFINITY, f64::min),
        f_hi_n: boxes.iter().map(|b| b.f_max.hi).fold(0.0, f64::max),
        dt_s: t,
        filter_lag_s: tau_f,
        f_lo_n: boxes.iter().map(|b| b.f_max.lo).fold(f64::INFINITY, f64::min),
        lag_coupling: 0.0,
    };
    let mut terms = terms;
    let f_ratio = terms.f_hi_n / lb.nominal[3];
    let c =
        f_ratio * (lb.nominal[1] - lb.nominal[0] * smc.lambda_p).abs() * terms.filter_lag_s / terms.m_lo_kg;
    terms.lag_coupling = c;
    // term 4: η > η_s + c (P + F_hi η) / ((1 − c) F_lo), solved for η
    let denominator = 1.0 - c * terms.f_hi_n / ((1.0 - c) * terms.f_lo_n);
    let eta_min_full = if c < 1.0 && denominator > 0.0 {
        (sampled.eta_min + c * sampled.p_tilde_max_n / ((1.0 - c) * terms.f_lo_n)) / denominator
    } else {
        f64::INFINITY
    };
    Ok(Analysis {
        epsilon_n,
        continuous,
        sampled,
        eta_min_sampled: eta_min_full,
        terms,
        max_equivalent_duty: max_eq,
        eta_saturation: 1.0 - max_eq - (b0 - m0 * smc.lambda_p).abs() * eps_v / f0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epsilon_must_be_finite_and_positive() {
        assert_eq!(check_epsilon_n(DEFAULT_EPSILON_N), Ok(0.5));
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = check_epsilon_n(bad).unwrap_err();
            assert!(e.contains("epsilon_n") && e.contains("greater than 0"), "{e}");
        }
    }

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
            friction: FrictionBox::point(&FrictionParams::none()),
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
            include_str!("../../studies/paper.toml"),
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
            friction: FrictionBox::point(&study.friction),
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

    /// The estimate's lag `τ_f = T (1/α − 1/2)`: the real sensor (quantisation made
    /// negligible with 30 bits) on a constant acceleration lags by `τ_f · a`.
    #[test]
    fn the_velocity_estimate_lags_a_ramp_by_tau_f() {
        let study = crate::study::Study::parse(
            include_str!("../../studies/robustness.toml"),
            std::path::Path::new("studies/robustness.toml"),
        )
        .unwrap();
        let sp = study.setpoints().unwrap();
        let a = analyse(
            &study,
            study.only_of_law(crate::model::controller::Law::Smc).unwrap(),
            &sp,
            0.5,
        )
        .unwrap();
        let sensor = crate::model::sensor::Sensor::<f64>::new(
            30,
            study.geometry.stroke_m(),
            study.velocity_cutoff_hz,
            study.dt_s,
        );
        let acc = 0.02; // m/s²: 9 cm in 3 s, inside the stroke
        let t = study.dt_s;
        let mut st = sensor.start(sensor.read(0.01, 0.0));
        let mut v_hat = 0.0;
        let k_end = 3000;
        for k in 1..=k_end {
            let tk = k as f64 * t;
            v_hat = sensor.sample(&mut st, 0.01 + 0.5 * acc * tk * tk, 0.0).1;
        }
        let lag = (acc * k_end as f64 * t - v_hat) / acc;
        assert!(
            (lag - a.terms.filter_lag_s).abs() < 1e-6,
            "measured {lag} s, τ_f {} s",
            a.terms.filter_lag_s
        );
    }

    /// Where the lag coupling leaves no sampled bound, every band is the layer with
    /// the un-lagged perturbation: finite and positive, never a negative atanh.
    #[test]
    fn without_a_sampled_bound_the_band_is_the_layer() {
        let study = crate::study::Study::parse(
            include_str!("../../studies/robustness.toml"),
            std::path::Path::new("studies/robustness.toml"),
        )
        .unwrap();
        let sp = study.setpoints().unwrap().truncated(100);
        let mut a = analyse(
            &study,
            study.only_of_law(crate::model::controller::Law::Smc).unwrap(),
            &sp,
            0.5,
        )
        .unwrap();
        assert!(a.eta_min_sampled.is_finite());
        a.terms.lag_coupling = 1.2;
        a.eta_min_sampled = f64::INFINITY;
        for eta in [0.1, 0.5, 0.9] {
            for sw in [Switching::Tanh, Switching::Sign] {
                let (b, kind) = a.band(eta, 0.02, sw);
                assert!(
                    b.is_finite() && b > 0.0 && kind == BandKind::Layer,
                    "{eta} {sw:?}: {b} {kind:?}"
                );
            }
        }
    }

    /// Uncertain friction widens the box's friction intervals (in SI units) and
    /// leaves the bound as it was; a phase, even from an untruncated normal, has no box.
    #[test]
    fn the_box_carries_the_friction_supports_and_the_phase_stays_out() {
        let base = include_str!("../../studies/robustness.toml");
        let path = std::path::Path::new("studies/robustness.toml");
        let plain = crate::study::Study::parse(base, path).unwrap();
        let text = base.replacen(
            "frequency_hz = { range = [0.2, 2.0], per_leg = true }",
            "frequency_hz = { range = [0.2, 2.0], per_leg = true }\nphase_deg = { normal = [0.0, 90.0], per_leg = true }",
            1,
        ) + "\n[friction]\ncoulomb_n = 6.0\nbreakaway_n = 9.0\nstribeck_velocity_mm_s = 2.0\nforward_efficiency = 0.37\nbackdrive_efficiency = -0.64\n\
             \n[uncertainty.friction]\ncoulomb_n = { range = [4.0, 7.0], per_leg = true }\nstribeck_velocity_mm_s = { range = [1.0, 4.0] }\nbackdrive_efficiency = { range = [-0.8, -0.3] }\n";
        let study = crate::study::Study::parse(&text, path).unwrap();
        let boxes = study_boxes(&study).unwrap();
        let f = boxes[0].friction;
        assert_eq!(f.coulomb_n, Interval { lo: 4.0, hi: 7.0 });
        assert_eq!(f.breakaway_n, Interval::point(9.0));
        assert_eq!(f.stribeck_velocity_m_s, Interval { lo: 1e-3, hi: 4e-3 });
        assert_eq!(f.forward_efficiency, Interval::point(0.37));
        assert_eq!(f.backdrive_efficiency, Interval { lo: -0.8, hi: -0.3 });
        // the rest of the box and the bound are the study's without friction or phase
        let plain_boxes = study_boxes(&plain).unwrap();
        assert_eq!(
            plain_boxes[0].friction,
            FrictionBox::point(&FrictionParams::none())
        );
        for (a, b) in boxes.iter().zip(&plain_boxes) {
            assert_eq!(
                LegBox {
                    friction: b.friction,
                    ..*a
                },
                *b
            );
        }
        let sp = plain.setpoints().unwrap().truncated(400);
        let s = Surface {
            lambda_p: 0.4,
            lambda_i: 0.02,
        };
        assert_eq!(eta_min(&boxes, s, &sp, 0.5), eta_min(&plain_boxes, s, &sp, 0.5));
    }
}
