//! The a-priori bound on the SMC's switching gain, and the band it promises.
//!
//! # The perturbation
//!
//! For a leg whose true plant is `m ẍ + b ẋ + k x = F d + p + w − F_fr` — `p = −M g(t)`
//! the payload's load (`g` the load per kilogram from the trajectory), `|w| ≤ A` a
//! bounded disturbance, `F_fr` the actuator's friction ([`crate::model::friction`]) — and
//! a controller built on the nominal `m₀, b₀, k₀, F₀, M₀` with no friction in its model
//! (eq 31, `p_est = −M₀ g`), the sliding variable `s = ė + λ_P e + λ_I ∫e` obeys
//!
//! ```text
//! m ṡ = −F η σ(ŝ) + p̃,
//! p̃ = [f (b₀ − m₀λ_P) − (b − mλ_P)] ẋ + [f (k₀ − m₀λ_I) − (k − mλ_I)] x
//!     − (M − f M₀) g + (f m₀ − m) Q + w − F_fr + f [(b₀ − m₀λ_P)(v̂ − ẋ) + (k₀ − m₀λ_I)(x̂ − x)],
//! f = F / F₀,   Q = ẍ_d + λ_P ẋ_d + λ_I x_d .
//! ```
//!
//! `x`, `ẋ` are the *true* state, not the path: during the reaching phase the leg is off
//! its set-point and the mismatch acts on the velocity error too. The last bracket is
//! what the law's cancellation carries from the sensor's estimates `x̂`, `v̂`.
//!
//! With the exact model, exact sensing and no friction this is `m ṡ = p − p_est − F η
//! σ(s)`, the paper's eq 24. `V = m s² / 2` has `V̇ = s (p̃ − F η σ(s)) ≤ −ε |s|` for the
//! sign function wherever `F η ≥ |p̃| + ε`, so
//!
//! ```text
//! η  >  η_min = max (|p̃| + ε) / F   over the box, the path and the allowances below.
//! ```
//!
//! (The printed eq 25 has the sign of ε wrong.) `p̃ / F` is affine in `1/F`, in each of
//! `b, k, m, M` and in the state errors, so its extremes lie at vertices, which are
//! enumerated at every control step and leg.
//!
//! # The allowances
//!
//! - **Reaching phase.** A run starts at `s(0) = s₀` (an initial velocity error, `e = 0`).
//!   While `|s|` does not grow beyond `s₀` (which the reaching condition ensures), the
//!   errors are the surface's filters of `s`: `z = ∫e` obeys `z̈ + λ_P ż + λ_I z = s`, so
//!   `|ė| ≤ ‖G_v‖₁ s₀` and `|e| ≤ ‖G_x‖₁ s₀` with `G_v(p) = p²/(p² + λ_P p + λ_I)`,
//!   `G_x(p) = p/(p² + λ_P p + λ_I)` and `‖·‖₁` the L1 norm of the impulse response
//!   ([`surface_gains`]; `‖G_v‖₁ = 2`, `‖G_x‖₁ = 1/λ_P` when `λ_I = 0`).
//! - **Friction.** A law with no Coulomb term leaves all of it in `p̃`: at most
//!   `F_s + max(c_d, c_b) |F_L|max` ([`crate::model::friction::FrictionParams::max_force`]),
//!   the breakaway force (the velocity range holds zero) plus the screw's load-dependent
//!   loss at the largest thread load, over the friction box. A law with a nominal
//!   Coulomb term `F̂_c tanh(v̂/w)` leaves the residual of [`residual_friction`]: the
//!   breakaway excess and the thread loss stay, and near rest, where `v̂` may have the
//!   wrong sign, the term adds up to `f F̂_c tanh(ε_v/w)`; the saturation limit loses
//!   `F̂_c / F₀`.
//! - **Quantisation and the filter.** The step `q = stroke/(2^bits − 1)` gives
//!   `|x̂ − x| ≤ q/2` and, through the backward difference and the filter `α`, at most
//!   `α q / T` in `v̂`; the filter's lag `τ_f = T (1/α − 1/2)` on the path's acceleration
//!   adds `τ_f · max|ẍ_d|`.
//! - **Sensor noise**, explicitly: Gaussian noise of σ counts adds `σ q` to `x̂` and
//!   `σ_v = (α/T) σ q √(2/(2−α))` to `v̂`, both without a hard bound. The bound allows
//!   `k σ` with `k = Φ⁻¹(1 − P/(2 n))` for the `n` samples of a run (every step and leg),
//!   so that by the union bound a run's noise exceeds the allowance anywhere with
//!   probability at most `P` ([`DEFAULT_NOISE_PROBABILITY`]): **the bound holds with
//!   probability at least `1 − P` per run**. [`Analysis::void_noise_counts`] is the noise
//!   level beyond which no admissible η remains.
//!
//! # The band
//!
//! With `σ = tanh(s/φ)`, `ṡ` has the sign of `−s` wherever `tanh(|s|/φ) > r/η`, `r =
//! max |p̃| / F`, so the true `s` ends in and keeps to `|s| ≤ φ atanh(r/η)`, widened by
//! what sampling adds: the switching acts on `ŝ = s + Δ`, `|Δ| ≤ ε_v + λ_P ε_x`; the
//! held duty lets `s` run on for one period at `|ṡ| ≤ (|p̃| + F η)/m`; the filter's lag
//! `τ_f` on that same acceleration. For the sign function the continuous band is 0.
//!
//! One definition at every η, continuous in η ([`Analysis::band`]): above the bound the
//! band is the one above; at and below it, the band **at the bound**, `φ atanh(r/η_min)`
//! plus the sampling terms at the run's own η. Below the bound the theory promises
//! nothing, so a run that keeps to the band there measures how conservative the bound
//! is, and one that leaves it shows that a gain that small was not enough.
//!
//! # Saturation
//!
//! The law saturates wherever `|d_eq| + η > 1`; `d_eq` is evaluated with the nominal
//! model over the path and the reaching-phase errors, and `η ≤ η_sat = 1 − max |d_eq|
//! − f |b₀ − m₀λ_P| ε_v / F₀` keeps the argument intact. A bound above `η_sat` is **no
//! admissible η** for the box ([`Analysis::admissible`]), with the vertex responsible.

use crate::model::controller::Switching;
use crate::model::friction::FrictionParams;
use crate::model::trajectory::Setpoints;
use statrs::distribution::{ContinuousCDF, Normal};

pub mod certify;

/// An interval `[lo, hi]` of one plant parameter.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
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
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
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
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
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
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
pub struct Surface {
    pub lambda_p: f64,
    pub lambda_i: f64,
}

/// The bound and where it is reached.
#[derive(Clone, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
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
    /// The vertex of the box (and the sign of the state errors) that reaches it.
    pub vertex: String,
    /// `eta_min` term by term at the point that reaches it: each allowance's force
    /// (N) and its share of `eta_min` (force / F); the shares add up to `eta_min`.
    pub terms: Vec<BoundTerm>,
}

/// One term of the bound at its worst point.
#[derive(Clone, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
pub struct BoundTerm {
    /// What the term allows for.
    pub term: String,
    /// Its force at the worst point (N; the model terms signed so that they add up
    /// to `|p̃|`).
    pub force_n: f64,
    /// Its share of η_min: `force_n / F` at the worst point.
    pub eta: f64,
}

/// What the perturbation covers besides the box and the path (SI units).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, schemars::JsonSchema)]
pub struct Allowances {
    /// `|ẋ − ẋ_d|` during the reaching phase (m/s).
    pub velocity_error_m_s: f64,
    /// `|x − x_d|` during the reaching phase (m).
    pub position_error_m: f64,
    /// A friction force added as it is at every point (N; the box's own friction is
    /// [`Allowances::box_friction`]).
    pub friction_n: f64,
    /// The sensor's errors in the cancellation: `|v̂ − ẋ|` (m/s) and `|x̂ − x|` (m).
    pub estimate_velocity_m_s: f64,
    pub estimate_position_m: f64,
    /// The box's friction at every point ([`FrictionTerm`]), at the thread load of that
    /// step with that vertex's payload and spring; `None`: no friction from the box.
    pub box_friction: Option<FrictionTerm>,
    /// `estimate_velocity_m_s` split into quantisation, filter lag and noise (m/s), for
    /// the bound's terms; all zero: reported as one term.
    pub estimate_velocity_parts_m_s: [f64; 3],
}

/// How the bound counts a leg's friction at one point: the box's friction at its worst
/// (largest breakaway force `F_s`, largest load coefficient `c = max(1/η_f − 1, 1 − η_b)`)
/// at the thread load `|F_L| ≤ |M ℓ − k x| + A` of the point (`ℓ` the path's load per
/// kilogram, `x` the true extension), less what a nominal Coulomb term `f F̂_c tanh(v̂/w)`
/// of the law cancels ([`residual_friction`], with the point's own force ratio `f`).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, schemars::JsonSchema)]
pub struct FrictionTerm {
    /// The law's nominal Coulomb force `F̂_c` (N; 0: none).
    pub coulomb_model_n: f64,
    /// Its width `w` (m/s).
    pub coulomb_width_m_s: f64,
    /// The velocity estimate's error `ε_v` near rest (m/s; 0 with exact sensing).
    pub velocity_error_m_s: f64,
}

/// The friction of a leg's box at its worst: `(F_s, c, F_c,lo)`, the breakaway force
/// (at least the Coulomb force), the larger load coefficient and the smallest Coulomb
/// force.
pub fn friction_worst(fb: &FrictionBox) -> (f64, f64, f64) {
    let fs = fb.breakaway_n.hi.max(fb.coulomb_n.hi);
    let c = (1.0 / fb.forward_efficiency.lo - 1.0).max(1.0 - fb.backdrive_efficiency.lo);
    (fs, c.max(0.0), fb.coulomb_n.lo)
}

/// The parts of [`FrictionTerm`]'s allowance at one point (N): the breakaway force,
/// the thread loss `c |F_L|`, and what the Coulomb term adds to them (its residual
/// less the two).
fn friction_parts(fb: &FrictionBox, ft: &FrictionTerm, force_ratio: f64, load_n: f64) -> [f64; 3] {
    let (fs, c, fc_lo) = friction_worst(fb);
    let uncompensated = fs + c * load_n;
    let r = residual_friction(
        uncompensated,
        fc_lo,
        force_ratio * ft.coulomb_model_n,
        ft.coulomb_width_m_s,
        ft.velocity_error_m_s,
    );
    [fs, c * load_n, r - uncompensated]
}

/// The thread load bound `|M ℓ − k x| + A` (N) at a point: payload `M`, spring `k`,
/// true extension `x`, the path's load per kilogram `ℓ` (`p = M ℓ`) and the
/// disturbance's amplitude `A`.
fn thread_load(payload_kg: f64, k: f64, x: f64, load_per_kg: f64, disturbance_n: f64) -> f64 {
    (payload_kg * load_per_kg - k * x).abs() + disturbance_n
}

/// `p̃` at one vertex: the true state `x = x_d + dx`, `ẋ = v_d + dv`.
#[allow(clippy::too_many_arguments)]
fn p_tilde(
    lb: &LegBox,
    s: Surface,
    [m, b, k, f_max, payload]: [f64; 5],
    [x_d, v_d, a_d, g]: [f64; 4],
    dx: f64,
    dv: f64,
) -> f64 {
    let [m0, b0, k0, f0, pm0] = lb.nominal;
    let f = f_max / f0;
    let q = a_d + s.lambda_p * v_d + s.lambda_i * x_d;
    let (x, v) = (x_d + dx, v_d + dv);
    (f * (b0 - m0 * s.lambda_p) - (b - m * s.lambda_p)) * v
        + (f * (k0 - m0 * s.lambda_i) - (k - m * s.lambda_i)) * x
        - (payload - f * pm0) * g
        + (f * m0 - m) * q
}

const VERTEX_NAMES: [&str; 5] = ["m", "b", "k", "F_max", "payload"];

fn vertex_name(vertex: u32, dv: f64, dx: f64) -> String {
    let mut parts: Vec<String> = VERTEX_NAMES
        .iter()
        .enumerate()
        .map(|(bit, n)| format!("{n} {}", if vertex & (1 << bit) == 0 { "low" } else { "high" }))
        .collect();
    if dv != 0.0 {
        parts.push(format!("velocity error {}", if dv > 0.0 { "+" } else { "−" }));
    }
    if dx != 0.0 {
        parts.push(format!("position error {}", if dx > 0.0 { "+" } else { "−" }));
    }
    parts.join(", ")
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

/// The continuous-time bound for the legs' boxes along the set-points with margin `ε`
/// (N) and nothing else: on the path, exact sensing, no friction. The set-points' load
/// per kilogram is the weight and inertia of the payload; the sign convention of
/// [`crate::model::trajectory`] (`p = M · load_per_kg`) is used.
pub fn eta_min(legs: &[LegBox; 6], s: Surface, sp: &Setpoints, epsilon_n: f64) -> Bound {
    eta_min_with(legs, s, sp, epsilon_n, &Allowances::default())
}

/// The parts of `|p̃| + extras` at one point (N) and the point's force `F` (N).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Parts {
    /// p̃'s model terms: on the path, on the velocity error, on the position error.
    model: [f64; 3],
    disturbance_n: f64,
    /// Breakaway, thread loss, the Coulomb term's residual.
    friction: [f64; 3],
    fixed_friction_n: f64,
    estimate_velocity_n: f64,
    estimate_position_n: f64,
    force_n: f64,
}

impl Parts {
    fn p_tilde_abs(&self) -> f64 {
        self.model.iter().sum::<f64>().abs()
            + self.disturbance_n
            + self.friction.iter().sum::<f64>()
            + self.fixed_friction_n
            + self.estimate_velocity_n
            + self.estimate_position_n
    }
}

/// [`Parts`] of leg box `lb` at parameters `params` (m, b, k, F, M), the path's
/// `[x_d, v_d, a_d, g]` and the state errors `dx`, `dv`.
fn parts_at(
    lb: &LegBox,
    s: Surface,
    params: [f64; 5],
    path: [f64; 4],
    dx: f64,
    dv: f64,
    al: &Allowances,
) -> Parts {
    let [m0, b0, k0, f0, _] = lb.nominal;
    let base = p_tilde(lb, s, params, path, 0.0, 0.0);
    let with_v = p_tilde(lb, s, params, path, 0.0, dv);
    let with_both = p_tilde(lb, s, params, path, dx, dv);
    let f = params[3] / f0;
    let friction = match &al.box_friction {
        Some(ft) => {
            let load = thread_load(params[4], params[2], path[0] + dx, -path[3], lb.disturbance_n);
            friction_parts(&lb.friction, ft, f, load)
        }
        None => [0.0; 3],
    };
    Parts {
        model: [base, with_v - base, with_both - with_v],
        disturbance_n: lb.disturbance_n,
        friction,
        fixed_friction_n: al.friction_n,
        estimate_velocity_n: f * (b0 - m0 * s.lambda_p).abs() * al.estimate_velocity_m_s,
        estimate_position_n: f * (k0 - m0 * s.lambda_i).abs() * al.estimate_position_m,
        force_n: params[3],
    }
}

/// The vertex `vertex` (bit 0 m, 1 b, 2 k, 3 F, 4 M: 0 low, 1 high) of a leg's box.
fn vertex_params(lb: &LegBox, vertex: u32) -> [f64; 5] {
    let pick = |bit: u32, iv: Interval| if vertex & (1 << bit) == 0 { iv.lo } else { iv.hi };
    [
        pick(0, lb.m),
        pick(1, lb.b),
        pick(2, lb.k),
        pick(3, lb.f_max),
        pick(4, lb.payload_kg),
    ]
}

/// The path at step `k` of leg `i` as [`p_tilde`] takes it: `[x_d, v_d, a_d, g]`.
fn path_at(sp: &Setpoints, k: usize, i: usize) -> [f64; 4] {
    [sp.x_d[k][i], sp.v_d[k][i], sp.a_d[k][i], -sp.load_per_kg[k][i]]
}

/// The terms of the bound at the worst point's parts, in the order of the module docs.
fn terms_of(p: &Parts, al: &Allowances, epsilon_n: f64) -> Vec<BoundTerm> {
    let sign = if p.model.iter().sum::<f64>() < 0.0 {
        -1.0
    } else {
        1.0
    };
    let mut t: Vec<(&str, f64)> = vec![
        (
            "model mismatch on the path (parameters, payload, inertia)",
            sign * p.model[0],
        ),
        (
            "model mismatch on the reaching phase's velocity error",
            sign * p.model[1],
        ),
        (
            "model mismatch on the reaching phase's position error",
            sign * p.model[2],
        ),
        ("disturbance amplitude A", p.disturbance_n),
        ("friction: breakaway force F_s", p.friction[0]),
        ("friction: thread loss c |F_L|", p.friction[1]),
        ("friction: what the law's Coulomb term adds", p.friction[2]),
    ];
    if al.friction_n != 0.0 {
        t.push(("friction: fixed allowance", p.fixed_friction_n));
    }
    let split = al.estimate_velocity_parts_m_s;
    let total: f64 = split.iter().sum();
    if total > 0.0 && al.estimate_velocity_m_s > 0.0 {
        for (name, part) in [
            "velocity estimate: quantisation",
            "velocity estimate: filter lag",
            "velocity estimate: sensor noise",
        ]
        .iter()
        .zip(split)
        {
            t.push((name, p.estimate_velocity_n * part / total));
        }
    } else {
        t.push(("velocity estimate", p.estimate_velocity_n));
    }
    t.push((
        "position estimate (quantisation and noise)",
        p.estimate_position_n,
    ));
    t.push(("margin ε", epsilon_n));
    t.into_iter()
        .map(|(term, force_n)| BoundTerm {
            term: term.to_string(),
            force_n,
            eta: force_n / p.force_n,
        })
        .collect()
}

/// [`eta_min`] with the allowances of the module docs.
pub fn eta_min_with(
    legs: &[LegBox; 6],
    s: Surface,
    sp: &Setpoints,
    epsilon_n: f64,
    al: &Allowances,
) -> Bound {
    // the steps in chunks on the thread pool; each chunk keeps its first maximum and
    // the chunks' are taken in step order, so the point found is the first maximum
    // whatever the thread count
    #[derive(Clone, Copy)]
    struct Best {
        eta: f64,
        at: (usize, usize, u32, f64, f64),
        parts: Parts,
        pt_max: f64,
        ratio_max: f64,
    }
    let dvs = [-al.velocity_error_m_s, al.velocity_error_m_s];
    let dxs = [-al.position_error_m, al.position_error_m];
    let chunk = |ks: std::ops::Range<usize>| {
        let mut b = Best {
            eta: f64::NEG_INFINITY,
            at: (0, 0, 0, 0.0, 0.0),
            parts: Parts::default(),
            pt_max: 0.0,
            ratio_max: 0.0,
        };
        for k in ks {
            for (i, lb) in legs.iter().enumerate() {
                let path = path_at(sp, k, i);
                for vertex in 0..32u32 {
                    let params = vertex_params(lb, vertex);
                    let fm = params[3];
                    // the terms are affine in the state errors, or convex through the
                    // thread load: the extremes are at their ends
                    for dv in dvs {
                        for dx in dxs {
                            let parts = parts_at(lb, s, params, path, dx, dv, al);
                            let pt = parts.p_tilde_abs();
                            let eta = (pt + epsilon_n) / fm;
                            if eta > b.eta {
                                b.eta = eta;
                                b.at = (k, i, vertex, dv, dx);
                                b.parts = parts;
                            }
                            b.pt_max = b.pt_max.max(pt);
                            b.ratio_max = b.ratio_max.max(pt / fm);
                        }
                    }
                }
            }
        }
        b
    };
    use rayon::prelude::*;
    const CHUNK: usize = 512;
    let chunks: Vec<Best> = (0..sp.len().div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| chunk(c * CHUNK..((c + 1) * CHUNK).min(sp.len())))
        .collect();
    let mut top = chunk(0..0);
    for c in &chunks {
        if c.eta > top.eta {
            top = Best {
                pt_max: top.pt_max,
                ratio_max: top.ratio_max,
                ..*c
            };
        }
        top.pt_max = top.pt_max.max(c.pt_max);
        top.ratio_max = top.ratio_max.max(c.ratio_max);
    }
    let mut best = Bound {
        eta_min: top.eta,
        p_tilde_max_n: top.pt_max,
        ratio_max: top.ratio_max,
        step: top.at.0,
        leg: top.at.1,
        vertex: String::new(),
        terms: Vec::new(),
    };
    let (best_at, best_parts) = ((top.at.2, top.at.3, top.at.4), top.parts);
    best.vertex = vertex_name(best_at.0, best_at.1, best_at.2);
    best.terms = terms_of(&best_parts, al, epsilon_n);
    best
}

/// The L1 norms `(‖G_v‖₁, ‖G_x‖₁)` of the surface's filters from `s` to `ė` and to `e`
/// (module docs): how large the velocity and position errors can be for `|s| ≤ 1`.
/// Infinite when the surface is not asymptotically stable (`λ_P ≤ 0`, or `λ_I < 0`).
///
/// ```
/// use hexrobust::analysis::bound::surface_gains;
/// // λ_I = 0: ė = s − λ_P e, e = e^{−λ_P t} * s: ‖G_v‖₁ = 1 + 1, ‖G_x‖₁ = 1/λ_P
/// let (gv, gx) = surface_gains(400.0, 0.0);
/// assert!((gv - 2.0).abs() < 1e-3 && (gx - 1.0 / 400.0).abs() < 1e-6);
/// ```
pub fn surface_gains(lambda_p: f64, lambda_i: f64) -> (f64, f64) {
    let Some(h) = Homogeneous::new(lambda_p, lambda_i) else {
        return (f64::INFINITY, f64::INFINITY);
    };
    let (mut ie, mut ide) = (0.0, 0.0);
    let (mut e0, mut d0) = (h.e(0.0).abs(), h.de(0.0).abs());
    h.scan(|dt, t1| {
        let (e1, d1) = (h.e(t1).abs(), h.de(t1).abs());
        ie += 0.5 * dt * (e0 + e1);
        ide += 0.5 * dt * (d0 + d1);
        (e0, d0) = (e1, d1);
    });
    (1.0 + ide, ie)
}

/// The peaks `(sup |ė_h|, sup |e_h|)` (1/s, dimensionless) of the surface's free
/// response from a unit position error, `e_h(0) = 1`, `z_h(0) = 0`: a leg started `e₀`
/// off its set-point carries `e₀ e_h(t)` on top of the response to `s`, so its errors
/// grow by at most `|e₀| sup |ė_h|` and `|e₀| sup |e_h|` (module docs). Infinite when
/// the surface is not asymptotically stable.
///
/// ```
/// use hexrobust::analysis::bound::offset_gains;
/// // λ_I = 0: e_h = e^{−λ_P t}, ė_h = −λ_P e^{−λ_P t}, both largest at t = 0
/// let (gv, gx) = offset_gains(40.0, 0.0);
/// assert!((gv - 40.0).abs() < 1e-9 && (gx - 1.0).abs() < 1e-12);
/// ```
pub fn offset_gains(lambda_p: f64, lambda_i: f64) -> (f64, f64) {
    let Some(h) = Homogeneous::new(lambda_p, lambda_i) else {
        return (f64::INFINITY, f64::INFINITY);
    };
    let (mut pe, mut pde) = (h.e(0.0).abs(), h.de(0.0).abs());
    h.scan(|_, t1| {
        pe = pe.max(h.e(t1).abs());
        pde = pde.max(h.de(t1).abs());
    });
    (pde, pe)
}

/// The free response of the surface's filter `z̈ + λ_P ż + λ_I z = 0` from `e = ż = 1`,
/// `z = 0`, in closed form, with the time scales that a scan of it must resolve.
struct Homogeneous {
    /// `e(t)` and `ė(t)` (the latter without the impulse a unit `s` would add).
    e_at: Box<dyn Fn(f64) -> f64>,
    de_at: Box<dyn Fn(f64) -> f64>,
    slow: f64,
    fast: f64,
    period: f64,
}

impl Homogeneous {
    fn new(lambda_p: f64, lambda_i: f64) -> Option<Homogeneous> {
        if !(lambda_p > 0.0 && lambda_i >= 0.0) {
            return None;
        }
        // roots of p² + λ_P p + λ_I, nudged apart when repeated
        let disc = lambda_p * lambda_p - 4.0 * lambda_i;
        let sq = disc.abs().sqrt().max(1e-9 * lambda_p);
        // e(t), and ė(t) = −λ_P e − λ_I z
        Some(if disc >= 0.0 {
            let (p1, p2) = ((-lambda_p + sq) / 2.0, (-lambda_p - sq) / 2.0);
            Homogeneous {
                e_at: Box::new(move |t| (p1 * (p1 * t).exp() - p2 * (p2 * t).exp()) / (p1 - p2)),
                de_at: Box::new(move |t| (p1 * p1 * (p1 * t).exp() - p2 * p2 * (p2 * t).exp()) / (p1 - p2)),
                // z = (e^{p1 t} − e^{p2 t})/(p1 − p2) decays at p1; with λ_I = 0, p1 = 0
                // and only e (at p2) matters
                slow: if lambda_i > 0.0 { -p1 } else { -p2 },
                fast: -p2,
                period: f64::INFINITY,
            }
        } else {
            let (re, w) = (-lambda_p / 2.0, sq / 2.0);
            // e = e^{re t} (cos wt + (re/w) sin wt), ė = d/dt of it
            Homogeneous {
                e_at: Box::new(move |t| (re * t).exp() * ((w * t).cos() + re / w * (w * t).sin())),
                de_at: Box::new(move |t| {
                    (re * t).exp() * ((re * re / w - w) * (w * t).sin() + 2.0 * re * (w * t).cos())
                }),
                slow: -re,
                fast: (re * re + w * w).sqrt(),
                period: 2.0 * std::f64::consts::PI / w,
            }
        })
    }

    fn e(&self, t: f64) -> f64 {
        (self.e_at)(t)
    }

    fn de(&self, t: f64) -> f64 {
        (self.de_at)(t)
    }

    /// Calls `visit(dt, t)` at each point of a grid from 0 that resolves the fast
    /// decay, the slow one and any oscillation: log-spaced early, then at most a 200th
    /// of a period, to 40 slow time constants.
    fn scan(&self, mut visit: impl FnMut(f64, f64)) {
        let t_end = 40.0 / self.slow;
        let mut t = 0.0;
        let mut dt = 1e-4 / self.fast;
        while t < t_end {
            let t1 = t + dt;
            visit(dt, t1);
            t = t1;
            dt = (dt * 1.01)
                .min(self.period / 200.0)
                .min(t_end / 2000.0)
                .max(1e-4 / self.fast);
        }
    }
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
                // a drawn screw enters through its efficiencies, bounded below
                ScrewLead
                | ScrewMeanDiameter
                | ScrewLeadAngle
                | ScrewFrictionCoefficient
                | ScrewFrictionAngle => {}
                // the bound is on the force p̃: power, the disturbance's frequency and
                // phase (|w| ≤ A whatever they are) and the sensor's noise do not enter it
                ActuatorPowerMax | DisturbanceFrequency | DisturbancePhase | SensorNoise => {}
                // a position error at t = 0 is a reaching phase, which the bound's
                // reaching allowance (a velocity error) does not cover
                InitialLegOffset => {}
                // the drive's elements are not in the bound's plant: a study that has
                // them gets a bound for the plant without them
                ActuatorPwmDeadband | ActuatorElectricalTimeConstant | ActuatorBacklash => {}
            }
        }
        if let Some((fw, bk)) = mc.efficiency_box() {
            b.friction.forward_efficiency = Interval { lo: fw[0], hi: fw[1] };
            b.friction.backdrive_efficiency = Interval { lo: bk[0], hi: bk[1] };
        }
    }
    Ok([b; 6])
}

/// The friction the controller's model leaves out, at most (N), with the thread load at
/// most `load_max_n`: the study's `[friction]` with each uncertain friction parameter
/// at its worst end (largest breakaway force, smallest efficiencies).
pub fn friction_allowance(study: &crate::study::Study, load_max_n: f64) -> f64 {
    let mut f: FrictionParams = study.friction;
    if f == FrictionParams::none() {
        let uncertain = study
            .montecarlo
            .as_ref()
            .is_some_and(|mc| mc.params.iter().any(|p| p.name.starts_with("friction.")));
        if !uncertain {
            return 0.0;
        }
    }
    if let Some(mc) = &study.montecarlo {
        for p in &mc.params {
            let (_, hi) = p.distribution.support();
            match p.name.as_str() {
                "friction.coulomb_n" => f.coulomb_n = f.coulomb_n.max(hi),
                "friction.breakaway_n" => f.breakaway_n = f.breakaway_n.max(hi),
                _ => {}
            }
        }
        if let Some((fw, bk)) = mc.efficiency_box() {
            f.forward_efficiency = f.forward_efficiency.min(fw[0]);
            f.backdrive_efficiency = f.backdrive_efficiency.min(bk[0]);
        }
    }
    f.breakaway_n = f.breakaway_n.max(f.coulomb_n);
    f.max_force(-1.0, 1.0, load_max_n)
}

/// What a law's nominal Coulomb term leaves of the friction, at most (N).
///
/// The law adds `f F̂_c tanh(v̂/w)` of force (`f = F/F₀` the force ratio, at most
/// `force_ratio_hi`) against a friction `σ_v (F₀(|v|) + c|F_L|)` while sliding, and the
/// static force (at most `uncompensated_n = F_s + c L`) at rest; `|v̂ − v| ≤ ε_v`. The
/// residual is largest either as the leg starts or stops, where the term may point
/// either way, `F_s + c L + f F̂_c tanh(ε_v/w)` (sliding, `F₀ + c|F_L| − f F̂_c
/// tanh((|v| − ε_v)/w)` falls with `|v|` towards that value at `v → 0`), or at speed and
/// no load, where the term exceeds a weaker plant's Coulomb friction, `f F̂_c − F_c,lo`.
/// With no term this is `uncompensated_n`.
///
/// ```
/// use hexrobust::analysis::bound::residual_friction;
/// // no term: the friction as it is
/// assert_eq!(residual_friction(12.0, 3.0, 0.0, 1e-3, 5e-3), 12.0);
/// // exact sensing: the term costs nothing at rest and cancels nothing there either
/// assert_eq!(residual_friction(12.0, 3.0, 3.0, 1e-3, 0.0), 12.0);
/// // a frictionless plant: the term is all perturbation
/// assert_eq!(residual_friction(0.0, 0.0, 3.0, 1e-3, 0.0), 3.0);
/// ```
pub fn residual_friction(
    uncompensated_n: f64,
    coulomb_lo_n: f64,
    compensation_n: f64,
    width_m_s: f64,
    velocity_error_m_s: f64,
) -> f64 {
    if compensation_n <= 0.0 {
        return uncompensated_n;
    }
    let near_rest = uncompensated_n + compensation_n * (velocity_error_m_s / width_m_s).tanh();
    near_rest.max(compensation_n - coulomb_lo_n)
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

/// The probability per run with which the bound may be exceeded by the sensor's noise
/// (the noise allowance `k σ`, module docs) when the study does not say.
pub use crate::study::gain_study::DEFAULT_NOISE_PROBABILITY;

/// The sensor and sampling terms of the module docs (SI units).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
pub struct Sampled {
    /// Quantisation step q (m).
    pub q_m: f64,
    /// Filter coefficient α.
    pub alpha: f64,
    /// `α q / T`: the velocity estimate's quantisation error (m/s).
    pub velocity_quantisation_m_s: f64,
    /// The standard deviation of the velocity estimate's noise at the box's largest
    /// sensor noise (m/s).
    pub velocity_noise_sd_m_s: f64,
    /// The largest sensor noise of the box (counts).
    pub noise_counts: f64,
    /// The probability per run that the noise exceeds its allowance somewhere.
    pub noise_probability: f64,
    /// The allowance's multiple `k` of each noise standard deviation.
    pub noise_k: f64,
    /// The filter's lag on the path's acceleration (m/s).
    pub velocity_lag_m_s: f64,
    /// ε_v: quantisation, lag and the noise allowance (m/s).
    pub velocity_error_m_s: f64,
    /// ε_x = q/2 + k σ q (m).
    pub position_error_m: f64,
    /// Δ = ε_v + λ_P ε_x: the controller's ŝ against the true s (m/s).
    pub surface_error_m_s: f64,
    /// The smallest true mass (kg) and the largest and smallest force (N).
    pub m_lo_kg: f64,
    pub f_hi_n: f64,
    pub f_lo_n: f64,
    pub dt_s: f64,
    /// The velocity estimate's lag τ_f = T (1/α − 1/2) (s).
    pub filter_lag_s: f64,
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

/// Which side of the bound a run's band is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum BandKind {
    /// Above the sampled bound: the ultimate band at the run's η.
    Ultimate,
    /// At or below it: the band at the bound (no guarantee; the check measures).
    AtBound,
}

/// The reaching phase the bound allows for.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
pub struct Reaching {
    /// `|s(0)|` of every run (m/s).
    pub initial_s_m_s: f64,
    /// `‖G_v‖₁`, `‖G_x‖₁` (module docs; the second in s).
    pub velocity_gain: f64,
    pub position_gain_s: f64,
    /// The largest start offset `E₀` (m; 0: every leg starts on its set-point). A leg
    /// started `e₀` off carries the velocity error `σ s₀ − λ_P e₀`, so `|s(0)| = s₀`
    /// whatever its offset.
    pub offset_m: f64,
    /// The peaks of the surface's free response from a unit offset, `sup |ė_h|` (1/s)
    /// and `sup |e_h|` ([`offset_gains`]).
    pub offset_velocity_gain_per_s: f64,
    pub offset_position_gain: f64,
    /// The allowances they give: `‖G_v‖₁ s₀ + sup|ė_h| E₀` (m/s) and
    /// `‖G_x‖₁ s₀ + sup|e_h| E₀` (m).
    pub velocity_error_m_s: f64,
    pub position_error_m: f64,
}

/// The bound of a study, continuous and sampled, with the saturation limit.
#[derive(Clone, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
pub struct Analysis {
    pub epsilon_n: f64,
    pub reaching: Reaching,
    /// The friction the controller's model leaves out, at most (N), with exact sensing
    /// (the continuous bound's).
    pub friction_n: f64,
    /// The same with the estimate's velocity error `ε_v` (the sampled bounds'); larger
    /// than `friction_n` only when the law has a Coulomb term, whose direction near rest
    /// is then the estimate's ([`residual_friction`]).
    pub friction_sampled_n: f64,
    /// The friction itself at its worst, `F_s + c L` (N): what a law with no Coulomb
    /// term leaves out.
    pub friction_uncompensated_n: f64,
    /// The law's nominal Coulomb force `F̂_c` (N; 0: none).
    pub coulomb_model_n: f64,
    /// The largest thread load the friction allowance assumes (N).
    pub thread_load_max_n: f64,
    /// The continuous-time bound: the box, the reaching phase and friction, with exact
    /// sensing.
    pub continuous: Bound,
    /// With the sensor's errors (quantisation, filter lag, noise allowance) too.
    pub sampled: Bound,
    /// [`Analysis::sampled`] with no velocity error: the perturbation once the errors
    /// have settled, from which the band's perturbation is interpolated.
    pub settled: Bound,
    /// The complete bound, `sampled.eta_min`.
    pub eta_min_sampled: f64,
    pub terms: Sampled,
    /// The largest nominal equivalent duty along the path and the reaching errors.
    pub max_equivalent_duty: f64,
    /// η above which the law saturates.
    pub eta_saturation: f64,
    /// `None` when the bound is below saturation; else why no η is admissible.
    pub admissible: Option<String>,
    /// The sensor noise (counts) beyond which no η is admissible, by the same
    /// computation as the bound (the start raised by [`Analysis::start`] at every
    /// noise level); `None` when it never is below 100 counts or is past already.
    pub void_noise_counts: Option<f64>,
    /// How the runs' start `|s(0)|` was chosen, when it was chosen by a rule.
    pub start: Option<StartRule>,
    /// The sampled bound's maximum by interval branch and bound ([`certify`]), with
    /// the vertex enumeration's beside it; `None` in quick analyses.
    pub certified: Option<certify::Certified>,
}

/// The rule that sets the runs' start `|s(0)|` (m/s): at least `min_s_m_s`, and
/// `factor` × the widest band of any η from 0 up to `eta_cap`
/// ([`Analysis::widest_band`]) for the given switching functions, at the least
/// such start (the least fixed point: the bands grow with the start through the
/// reaching allowance). It does not depend on which η a study tests.
#[derive(Clone, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
pub struct StartRule {
    pub min_s_m_s: f64,
    pub factor: f64,
    pub phi_m_s: f64,
    pub switching: Vec<Switching>,
    /// The largest η whose band the start must clear: the saturation limit of the
    /// box with no sensor noise from the least start, the largest any noise level
    /// and start can have.
    pub eta_cap: f64,
}

/// How [`analyse_started`] ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StartOutcome {
    /// Every band at or below the cap is below the start.
    Found,
    /// No η is admissible from the start reached (the analysis says why).
    Inadmissible,
    /// The start keeps growing: no start clears every band.
    NoStart,
}

impl Analysis {
    /// The widest band (m/s) of any η in `(0, eta_cap]` for the given switching
    /// functions and boundary layer: below the bound the band grows with η (only its
    /// sampling terms change), so the scan runs from the bound to the cap, 97 points
    /// spaced evenly in log η, both ends included. It does not depend on any grid a
    /// study tests.
    pub fn widest_band(&self, phi_m_s: f64, switching: &[Switching], eta_cap: f64) -> f64 {
        let lo = self.eta_min_sampled;
        let hi = eta_cap.max(lo);
        let n = 96;
        let mut widest = 0.0f64;
        for &sw in switching {
            for j in 0..=n {
                let eta = lo * (hi / lo).powf(j as f64 / n as f64);
                widest = widest.max(self.band(eta, phi_m_s, sw).0);
            }
        }
        widest
    }

    /// The band on |s_true| (m/s) that a run at `eta` with boundary layer `phi_m_s`
    /// and `switching` is checked against, and which side of the bound it is on: above
    /// the bound the ultimate band at η; at and below it the band at the bound, with the
    /// sampling terms at the run's own η. Continuous in η.
    pub fn band(&self, eta: f64, phi_m_s: f64, switching: Switching) -> (f64, BandKind) {
        let at = eta.max(self.eta_min_sampled);
        let (p0, pr) = (self.settled.p_tilde_max_n, self.sampled.p_tilde_max_n);
        let (r0, rr) = (self.settled.ratio_max, self.sampled.ratio_max);
        let ur = self.reaching.velocity_error_m_s;
        let re = &self.reaching;
        // the perturbation per unit of velocity error (convex in it, so the chord from
        // no error to the reaching allowance bounds it in between)
        let slope = if ur > 0.0 { (pr - p0) / ur } else { 0.0 };
        // the position error the reaching phase leaves at entry, at most its allowance
        // (‖G_x‖₁ s₀ from a velocity start), decays through the surface's filters;
        // what it adds to p̃ moves s by at most slope · ‖G_v‖₁ · |e| / m after entry
        let overshoot = (slope * re.velocity_gain * re.position_gain_s * re.initial_s_m_s
            + slope * re.velocity_gain * re.offset_position_gain * re.offset_m)
            / self.terms.m_lo_kg;
        let mut b = 0.0f64;
        for _ in 0..200 {
            // inside the band |ė| ≤ ‖G_v‖₁ |s|: the band's own perturbation
            let frac = if ur > 0.0 {
                (re.velocity_gain * b / ur).min(1.0)
            } else {
                0.0
            };
            let p = p0 + (pr - p0) * frac;
            let r = r0 + (rr - r0) * frac;
            let run_on = self.terms.surface_error_m_s
                + self.terms.switching_lag_m_s(p, eta)
                + self.terms.held_duty_m_s(p, eta);
            let core = match switching {
                Switching::Tanh => ultimate_band(phi_m_s, at, r).unwrap_or(f64::INFINITY),
                Switching::Sign => 0.0,
            };
            let next = core + run_on + overshoot;
            let done = (next - b).abs() <= 1e-12 * next.max(1e-12);
            b = next;
            if done || !b.is_finite() {
                break;
            }
        }
        let kind = if eta > self.eta_min_sampled {
            BandKind::Ultimate
        } else {
            BandKind::AtBound
        };
        (b, kind)
    }
}

/// What [`analyse_at`] takes in place of the study's own values.
#[derive(Clone, Copy, Debug, Default)]
struct Overrides {
    /// The sensor noise (counts).
    noise_counts: Option<f64>,
    /// The legs' boxes.
    boxes: Option<[LegBox; 6]>,
}

/// The bound of the study's SMC `controller` over its uncertainty box ([`study_boxes`])
/// along the set-points `sp`, with margin ε, for runs that start at `|s| =
/// initial_s_m_s`, allowing the noise to exceed its allowance with probability
/// `noise_probability` per run; with its certified maximum and the noise level that
/// voids it at this start.
pub fn analyse(
    study: &crate::study::Study,
    controller: &crate::study::NamedController,
    sp: &Setpoints,
    epsilon_n: f64,
    initial_s_m_s: f64,
    noise_probability: f64,
) -> Result<Analysis, String> {
    let a = analyse_quick(study, controller, sp, epsilon_n, initial_s_m_s, noise_probability)?;
    Ok(with_void_noise(study, controller, sp, a))
}

/// An analysis of [`analyse_quick`] or [`analyse_started`] completed with
/// [`Analysis::void_noise_counts`] (with the start rule of the analysis, if any, at
/// every noise level) and [`Analysis::certified`], for the same study, controller and
/// set-points.
pub fn with_void_noise(
    study: &crate::study::Study,
    controller: &crate::study::NamedController,
    sp: &Setpoints,
    mut a: Analysis,
) -> Analysis {
    a.void_noise_counts = void_noise(study, controller, sp, &a);
    if let Ok(boxes) = study_boxes(study) {
        if let crate::model::controller::Controller::Smc(smc) = controller.controller {
            let al = sampled_allowances(&a, &smc);
            let s = Surface {
                lambda_p: smc.lambda_p,
                lambda_i: smc.lambda_i,
            };
            a.certified = Some(certify::certify(&boxes, s, sp, a.epsilon_n, &al, &a.sampled));
        }
    }
    a
}

/// The allowances of an analysis's sampled bound, rebuilt from what it reports.
fn sampled_allowances(a: &Analysis, smc: &crate::model::controller::smc::SmcParams<f64>) -> Allowances {
    Allowances {
        velocity_error_m_s: a.reaching.velocity_error_m_s,
        position_error_m: a.reaching.position_error_m,
        friction_n: 0.0,
        estimate_velocity_m_s: a.terms.velocity_error_m_s,
        estimate_position_m: a.terms.position_error_m,
        box_friction: Some(FrictionTerm {
            coulomb_model_n: smc.coulomb.force,
            coulomb_width_m_s: smc.coulomb.width,
            velocity_error_m_s: a.terms.velocity_error_m_s,
        }),
        estimate_velocity_parts_m_s: [
            a.terms.velocity_quantisation_m_s,
            a.terms.velocity_lag_m_s,
            a.terms.noise_k * a.terms.velocity_noise_sd_m_s,
        ],
    }
}

/// [`analyse`] without [`Analysis::void_noise_counts`] (a bisection of a dozen more
/// analyses) or the certified maximum, for iterations that need only the bound and
/// the bands.
pub fn analyse_quick(
    study: &crate::study::Study,
    controller: &crate::study::NamedController,
    sp: &Setpoints,
    epsilon_n: f64,
    initial_s_m_s: f64,
    noise_probability: f64,
) -> Result<Analysis, String> {
    analyse_at(
        study,
        controller,
        sp,
        epsilon_n,
        initial_s_m_s,
        noise_probability,
        Overrides::default(),
    )
}

/// The bound for runs that start where `rule` says (with `noise_counts` in place of
/// the study's largest sensor noise, if given), and how the search for that start
/// ended. The start is the least fixed point of `s ↦ max(min, factor · widest band at
/// s)`, reached from below (`start_from`, at least `rule.min_s_m_s`, which must not be
/// above it), so it is the same whatever grid of η a study tests.
#[allow(clippy::too_many_arguments)]
pub fn analyse_started(
    study: &crate::study::Study,
    controller: &crate::study::NamedController,
    sp: &Setpoints,
    epsilon_n: f64,
    noise_probability: f64,
    rule: &StartRule,
    noise_counts: Option<f64>,
    start_from: f64,
) -> Result<(Analysis, StartOutcome), String> {
    let over = Overrides {
        noise_counts,
        boxes: None,
    };
    let mut s0 = start_from.max(rule.min_s_m_s);
    for _ in 0..400 {
        let mut a = analyse_at(study, controller, sp, epsilon_n, s0, noise_probability, over)?;
        a.start = Some(rule.clone());
        if a.admissible.is_some() {
            return Ok((a, StartOutcome::Inadmissible));
        }
        let need =
            (rule.factor * a.widest_band(rule.phi_m_s, &rule.switching, rule.eta_cap)).max(rule.min_s_m_s);
        if need <= s0 {
            return Ok((a, StartOutcome::Found));
        }
        if !need.is_finite() || need > 1e3 {
            return Ok((a, StartOutcome::NoStart));
        }
        // a little above the next iterate, so that a converging iteration ends
        s0 = need * (1.0 + 1e-4);
    }
    let mut a = analyse_at(study, controller, sp, epsilon_n, s0, noise_probability, over)?;
    a.start = Some(rule.clone());
    Ok((a, StartOutcome::NoStart))
}

/// The start rule of a study whose runs start `factor` × above every band of its
/// SMC (boundary layer `phi_m_s`, `switching` functions) and at least at `min_s_m_s`:
/// its cap is the box's saturation limit with no noise from `min_s_m_s`.
#[allow(clippy::too_many_arguments)]
pub fn start_rule(
    study: &crate::study::Study,
    controller: &crate::study::NamedController,
    sp: &Setpoints,
    epsilon_n: f64,
    noise_probability: f64,
    min_s_m_s: f64,
    factor: f64,
    phi_m_s: f64,
    switching: &[Switching],
) -> Result<StartRule, String> {
    let quiet = analyse_at(
        study,
        controller,
        sp,
        epsilon_n,
        min_s_m_s,
        noise_probability,
        Overrides {
            noise_counts: Some(0.0),
            boxes: None,
        },
    )?;
    Ok(StartRule {
        min_s_m_s,
        factor,
        phi_m_s,
        switching: switching.to_vec(),
        eta_cap: quiet.eta_saturation,
    })
}

/// The smallest noise (counts) at which no η is admissible, by bisection to 0.5 %:
/// at the analysis's own start, or, when it has a start rule, at the start the rule
/// gives at each noise level.
fn void_noise(
    study: &crate::study::Study,
    controller: &crate::study::NamedController,
    sp: &Setpoints,
    a: &Analysis,
) -> Option<f64> {
    let (epsilon_n, s0, p) = (a.epsilon_n, a.reaching.initial_s_m_s, a.terms.noise_probability);
    if a.admissible.is_some() {
        return None;
    }
    // the least start found so far at a noise level known to be admissible: the
    // least fixed point grows with the noise, so each search may start from it
    let mut from = s0;
    let void = |sigma: f64, from: &mut f64| match &a.start {
        Some(rule) => match analyse_started(study, controller, sp, epsilon_n, p, rule, Some(sigma), *from) {
            Ok((x, StartOutcome::Found)) => {
                *from = x.reaching.initial_s_m_s;
                false
            }
            _ => true,
        },
        None => analyse_at(
            study,
            controller,
            sp,
            epsilon_n,
            s0,
            p,
            Overrides {
                noise_counts: Some(sigma),
                boxes: None,
            },
        )
        .map(|x| x.admissible.is_some())
        .unwrap_or(true),
    };
    let mut lo = a.terms.noise_counts;
    let mut hi = (2.0 * lo).max(0.05);
    while !void(hi, &mut from) {
        lo = hi;
        hi *= 2.0;
        if hi > 100.0 {
            return None;
        }
    }
    while hi - lo > 5e-3 * hi {
        let mid = 0.5 * (lo + hi);
        let mut trial = from;
        if void(mid, &mut trial) {
            hi = mid;
        } else {
            lo = mid;
            from = trial;
        }
    }
    Some(hi)
}

/// The bound of one instance: the study's bound with the box shrunk to the instance's
/// own parameters (its legs' masses, damping, stiffness, force, disturbance amplitude
/// and friction, its payload and sensor noise), for runs from `|s(0)| =
/// initial_s_m_s`. Its `sampled` bound is what this instance needs; above it the
/// instance's own run must keep to its band (with probability `1 − P` for the noise).
pub fn instance_bound(
    study: &crate::study::Study,
    controller: &crate::study::NamedController,
    sp: &Setpoints,
    instance: &crate::kernel::InstanceSpec,
    epsilon_n: f64,
    initial_s_m_s: f64,
    noise_probability: f64,
) -> Result<Analysis, String> {
    let nominal = study_boxes(study)?[0].nominal;
    let point = Interval::point;
    let boxes: [LegBox; 6] = std::array::from_fn(|i| {
        let leg = &instance.legs[i];
        LegBox {
            m: point(leg.actuator.m),
            b: point(leg.actuator.b),
            k: point(leg.actuator.k),
            f_max: point(leg.actuator.f_max),
            payload_kg: point(instance.payload_kg),
            disturbance_n: leg.disturbance_amplitude_n,
            friction: FrictionBox::point(&leg.friction),
            nominal: [
                nominal[0],
                nominal[1],
                nominal[2],
                nominal[3],
                instance.payload_nominal_kg,
            ],
        }
    });
    analyse_at(
        study,
        controller,
        sp,
        epsilon_n,
        initial_s_m_s,
        noise_probability,
        Overrides {
            noise_counts: Some(instance.noise_counts),
            boxes: Some(boxes),
        },
    )
}

#[allow(clippy::too_many_arguments)]
fn analyse_at(
    study: &crate::study::Study,
    controller: &crate::study::NamedController,
    sp: &Setpoints,
    epsilon_n: f64,
    initial_s_m_s: f64,
    noise_probability: f64,
    over: Overrides,
) -> Result<Analysis, String> {
    check_epsilon_n(epsilon_n)?;
    if !(initial_s_m_s.is_finite() && initial_s_m_s >= 0.0) {
        return Err(format!(
            "the initial |s| must be finite and ≥ 0, got {initial_s_m_s} m/s"
        ));
    }
    if !(noise_probability > 0.0 && noise_probability < 1.0) {
        return Err(format!(
            "noise_probability = {noise_probability}: the probability per run must be in (0, 1), e.g. 0.01"
        ));
    }
    let boxes = match over.boxes {
        Some(b) => b,
        None => study_boxes(study)?,
    };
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
    let (gv, gx) = surface_gains(smc.lambda_p, smc.lambda_i);
    // a start offset: |s(0)| is still s₀, and the offset's free response adds to the
    // errors that the reaching phase's s leaves
    let offset_m = study.start_offset_m();
    let (ov, ox) = if offset_m > 0.0 {
        offset_gains(smc.lambda_p, smc.lambda_i)
    } else {
        (0.0, 0.0)
    };
    let reaching = Reaching {
        initial_s_m_s,
        velocity_gain: gv,
        position_gain_s: gx,
        offset_m,
        offset_velocity_gain_per_s: ov,
        offset_position_gain: ox,
        velocity_error_m_s: gv * initial_s_m_s + ov * offset_m,
        position_error_m: gx * initial_s_m_s + ox * offset_m,
    };
    if !(reaching.velocity_error_m_s.is_finite() && reaching.position_error_m.is_finite()) {
        return Err(format!(
            "controller `{}`: the sliding surface with λ_P = {} 1/s, λ_I = {} 1/s² is not asymptotically stable, so the reaching phase has no bound",
            controller.name, smc.lambda_p, smc.lambda_i
        ));
    }
    // the largest thread load: payload and disturbance, and the spring at the largest
    // extension the reaching phase allows
    let mut load_max = 0.0f64;
    for k in 0..sp.len() {
        for (i, lb) in boxes.iter().enumerate() {
            let l = lb.payload_kg.hi * sp.load_per_kg[k][i].abs()
                + lb.k.hi * (sp.x_d[k][i] + reaching.position_error_m).abs()
                + lb.disturbance_n;
            load_max = load_max.max(l);
        }
    }
    let [_, _, _, f0, _] = boxes[0].nominal;
    let f_hi = boxes.iter().map(|b| b.f_max.hi).fold(0.0, f64::max);
    let friction_uncompensated_n = boxes
        .iter()
        .map(|b| {
            let (fs, c, _) = friction_worst(&b.friction);
            fs + c * load_max
        })
        .fold(0.0, f64::max);
    let term = |eps_v: f64| FrictionTerm {
        coulomb_model_n: smc.coulomb.force,
        coulomb_width_m_s: smc.coulomb.width,
        velocity_error_m_s: eps_v,
    };
    let base = Allowances {
        velocity_error_m_s: reaching.velocity_error_m_s,
        position_error_m: reaching.position_error_m,
        friction_n: 0.0,
        estimate_velocity_m_s: 0.0,
        estimate_position_m: 0.0,
        box_friction: Some(term(0.0)),
        estimate_velocity_parts_m_s: [0.0; 3],
    };
    let continuous = eta_min_with(&boxes, surface, sp, epsilon_n, &base);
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
    if let Some(s) = over.noise_counts {
        sigma = s;
    }
    // union bound over every sample of a run: P(any |n| > k σ) ≤ n · 2 (1 − Φ(k)) = P
    let samples = (sp.len() * 6) as f64;
    let k_noise = if sigma > 0.0 {
        Normal::standard().inverse_cdf(1.0 - noise_probability / (2.0 * samples))
    } else {
        0.0
    };
    let a_ref = sp.a_d.iter().flatten().fold(0.0f64, |m, a| m.max(a.abs()));
    let quant = alpha * q / t;
    let noise_sd = alpha / t * sigma * q * (2.0 / (2.0 - alpha)).sqrt();
    // the estimate's lag on a ramp: the filter's T (1 − α)/α plus the backward
    // difference's T/2 (the difference is the velocity half a period ago)
    let tau_f = t * (1.0 / alpha - 0.5);
    let lag = tau_f * a_ref;
    let eps_v = quant + lag + k_noise * noise_sd;
    let eps_x = q / 2.0 + k_noise * sigma * q;
    let with_sensing = Allowances {
        estimate_velocity_m_s: eps_v,
        estimate_position_m: eps_x,
        box_friction: Some(term(eps_v)),
        estimate_velocity_parts_m_s: [quant, lag, k_noise * noise_sd],
        ..base
    };
    let sampled = eta_min_with(&boxes, surface, sp, epsilon_n, &with_sensing);
    let friction_of = |b: &Bound| {
        b.terms
            .iter()
            .filter(|t| t.term.starts_with("friction"))
            .map(|t| t.force_n)
            .sum::<f64>()
    };
    let (friction_n, friction_sampled_n) = (friction_of(&continuous), friction_of(&sampled));
    let settled = eta_min_with(
        &boxes,
        surface,
        sp,
        epsilon_n,
        &Allowances {
            velocity_error_m_s: 0.0,
            ..with_sensing
        },
    );
    let lb = &boxes[0];
    let [m0, b0, k0, _, pm0] = lb.nominal;
    // the Coulomb term's duty, at most F̂_c / F₀ (|tanh| ≤ 1)
    let coulomb_duty = smc.coulomb.force / f0;
    let mut max_eq = 0.0f64;
    for k in 0..sp.len() {
        for i in 0..6 {
            let p_est = pm0 * sp.load_per_kg[k][i];
            for dv in [-1.0, 1.0].map(|s| s * reaching.velocity_error_m_s) {
                for dx in [-1.0, 1.0].map(|s| s * reaching.position_error_m) {
                    let d = (m0 * (sp.a_d[k][i] - smc.lambda_p * dv - smc.lambda_i * dx)
                        + b0 * (sp.v_d[k][i] + dv)
                        + k0 * (sp.x_d[k][i] + dx)
                        - p_est)
                        / f0;
                    max_eq = max_eq.max(d.abs() + coulomb_duty);
                }
            }
        }
    }
    // the estimate's errors move the law's cancellation, in duty (the duty does not
    // depend on the true force)
    let eta_saturation =
        1.0 - max_eq - ((b0 - m0 * smc.lambda_p).abs() * eps_v + (k0 - m0 * smc.lambda_i).abs() * eps_x) / f0;
    let terms = Sampled {
        q_m: q,
        alpha,
        velocity_quantisation_m_s: quant,
        velocity_noise_sd_m_s: noise_sd,
        noise_counts: sigma,
        noise_probability,
        noise_k: k_noise,
        velocity_lag_m_s: lag,
        velocity_error_m_s: eps_v,
        position_error_m: eps_x,
        surface_error_m_s: eps_v + smc.lambda_p * eps_x,
        m_lo_kg: boxes.iter().map(|b| b.m.lo).fold(f64::INFINITY, f64::min),
        f_hi_n: f_hi,
        f_lo_n: boxes.iter().map(|b| b.f_max.lo).fold(f64::INFINITY, f64::min),
        dt_s: t,
        filter_lag_s: tau_f,
    };
    let admissible = (sampled.eta_min >= eta_saturation).then(|| {
        format!(
            "no admissible η for this box: the bound {:.3} is at or above the saturation limit {:.3}; it is reached at leg {}, step {} (t = {:.3} s), vertex {}",
            sampled.eta_min,
            eta_saturation,
            sampled.leg + 1,
            sampled.step,
            sampled.step as f64 * t,
            sampled.vertex
        )
    });
    Ok(Analysis {
        epsilon_n,
        reaching,
        friction_n,
        friction_sampled_n,
        friction_uncompensated_n,
        coulomb_model_n: smc.coulomb.force,
        thread_load_max_n: load_max,
        eta_min_sampled: sampled.eta_min,
        continuous,
        sampled,
        settled,
        terms,
        max_equivalent_duty: max_eq,
        eta_saturation,
        admissible,
        void_noise_counts: None,
        start: None,
        certified: None,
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
        let a = analyse_quick(
            &study,
            study.only_of_law(crate::model::controller::Law::Smc).unwrap(),
            &sp,
            0.5,
            0.0,
            DEFAULT_NOISE_PROBABILITY,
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

    /// The switching-gain study's bound (truncated path, for speed).
    fn switching_analysis(s0: f64) -> (crate::study::Study, Analysis) {
        let study = crate::study::Study::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/studies/switching_gain.toml"
        )))
        .unwrap();
        let sp = study.setpoints().unwrap().truncated(2000);
        let smc = study
            .only_of_law(crate::model::controller::Law::Smc)
            .unwrap()
            .clone();
        let a = analyse_quick(&study, &smc, &sp, 2.0, s0, DEFAULT_NOISE_PROBABILITY).unwrap();
        (study, a)
    }

    /// One band at every η: continuous across the bound (the left and right limits
    /// agree), the band at the bound below it, and never below the sampling terms.
    #[test]
    fn the_band_is_continuous_in_eta_across_the_bound() {
        let (_, a) = switching_analysis(0.05);
        let e = a.eta_min_sampled;
        for sw in [Switching::Tanh, Switching::Sign] {
            let (below, kb) = a.band(e * (1.0 - 1e-9), 0.005, sw);
            let (above, ka) = a.band(e * (1.0 + 1e-9), 0.005, sw);
            assert_eq!((kb, ka), (BandKind::AtBound, BandKind::Ultimate));
            assert!((below - above).abs() <= 1e-6 * above, "{sw:?}: {below} | {above}");
            // below the bound only the sampling terms change with η, and they grow with it
            let (lo, _) = a.band(0.25 * e, 0.005, sw);
            assert!(
                lo < below && lo >= a.terms.surface_error_m_s,
                "{sw:?}: {lo} vs {below}"
            );
            // above it the tanh band narrows towards the sampling terms as η grows
            if sw == Switching::Tanh {
                let (b2, _) = a.band(2.0 * e, 0.005, sw);
                let (b4, _) = a.band(4.0 * e, 0.005, sw);
                let (_, k) = a.band(4.0 * e, 0.0, sw);
                assert!(b2 < above && k == BandKind::Ultimate, "{b2} vs {above}");
                assert!(b4.is_finite());
            }
        }
    }

    /// A static set-point with the exact model but the damping in `b₀ ± δ`: the
    /// mismatch is `−(b − b₀) u` on a velocity error `u`, so a reaching allowance `U`
    /// raises the bound by exactly `δ U / F`.
    #[test]
    fn the_reaching_allowance_acts_through_the_mismatch_on_the_velocity_error() {
        let delta = 150.0;
        let lb = LegBox {
            m: Interval::point(40.0),
            b: Interval {
                lo: 1500.0 - delta,
                hi: 1500.0 + delta,
            },
            k: Interval::point(0.0),
            f_max: Interval::point(150.0),
            payload_kg: Interval::point(3.0),
            disturbance_n: 0.0,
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
        let s = Surface {
            lambda_p: 40.0,
            lambda_i: 0.0,
        };
        let still = eta_min(&[lb; 6], s, &sp, 0.5);
        assert!((still.eta_min - 0.5 / 150.0).abs() < 1e-12, "{}", still.eta_min);
        let u = 0.08;
        let moving = eta_min_with(
            &[lb; 6],
            s,
            &sp,
            0.5,
            &Allowances {
                velocity_error_m_s: u,
                ..Allowances::default()
            },
        );
        assert!(
            (moving.eta_min - (delta * u + 0.5) / 150.0).abs() < 1e-12,
            "{} vs {}",
            moving.eta_min,
            (delta * u + 0.5) / 150.0
        );
        assert!(moving.vertex.contains("velocity error"), "{}", moving.vertex);
    }

    /// RK4 steps of `h` of the surface's free response `z̈ + λ_P ż + λ_I z = 0` from
    /// `z = 0`, `ż = e = 1`, calling `visit(z, e)` before each of the `n` steps (at most
    /// 2·10⁸).
    fn free_response_rk4(lp: f64, li: f64, h: f64, n: usize, mut visit: impl FnMut(f64, f64)) {
        let f = |z: f64, e: f64| (e, -lp * e - li * z);
        let (mut z, mut e) = (0.0f64, 1.0f64);
        for _ in 0..n.min(200_000_000) {
            visit(z, e);
            let (a1, b1) = f(z, e);
            let (a2, b2) = f(z + 0.5 * h * a1, e + 0.5 * h * b1);
            let (a3, b3) = f(z + 0.5 * h * a2, e + 0.5 * h * b2);
            let (a4, b4) = f(z + h * a3, e + h * b3);
            z += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
            e += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
        }
    }

    /// The surface's L1 gains against a direct integration of `z̈ + λ_P ż + λ_I z = s`
    /// driven by a unit pulse, for a fast overdamped, a slow underdamped and a
    /// critically damped surface.
    #[test]
    fn the_surface_gains_match_a_direct_integration() {
        for (lp, li) in [(400.0, 20.0), (0.4, 0.02), (40.0, 400.0), (40.0, 0.2)] {
            let (gv, gx) = surface_gains(lp, li);
            // the homogeneous response from e = 1, z = 0 by RK4, |e| and |ė| integrated
            let slow = if lp * lp >= 4.0 * li {
                (lp - (lp * lp - 4.0 * li).sqrt()) / 2.0
            } else {
                lp / 2.0
            };
            let slow = if li > 0.0 { slow } else { lp };
            let fast = lp.max(li.sqrt());
            let h = 0.01 / fast;
            let n = (40.0 / slow / h) as usize;
            let (mut ie, mut ide) = (0.0, 0.0);
            free_response_rk4(lp, li, h, n, |z, e| {
                let de = -lp * e - li * z;
                ie += e.abs() * h;
                ide += de.abs() * h;
            });
            assert!(
                (gx - ie).abs() < 1e-2 * ie,
                "λ = ({lp}, {li}): ‖G_x‖ {gx} vs {ie}"
            );
            assert!(
                (gv - 1.0 - ide).abs() < 1e-2 * ide,
                "λ = ({lp}, {li}): ‖G_v‖ {gv} vs 1 + {ide}"
            );
        }
        assert_eq!(surface_gains(0.0, 1.0).0, f64::INFINITY);
    }

    /// The peaks of the free response from a unit offset against a direct RK4
    /// integration of `z̈ + λ_P ż + λ_I z = 0` from `z = 0`, `ż = 1`, on the same four
    /// surfaces: `sup |e_h| = 1` (at t = 0) where the surface is overdamped, above it
    /// where it rings; `sup |ė_h| ≥ λ_P` (its value at t = 0).
    #[test]
    fn the_offset_gains_match_a_direct_integration() {
        for (lp, li) in [(400.0, 20.0), (0.4, 0.02), (40.0, 400.0), (40.0, 0.2)] {
            let (ov, ox) = offset_gains(lp, li);
            let slow = if lp * lp >= 4.0 * li {
                (lp - (lp * lp - 4.0 * li).sqrt()) / 2.0
            } else {
                lp / 2.0
            };
            let fast = lp.max(li.sqrt());
            let h = 0.002 / fast;
            let n = ((40.0 / slow) / h) as usize;
            let (mut pe, mut pde) = (0.0f64, 0.0f64);
            free_response_rk4(lp, li, h, n, |z, e| {
                pe = pe.max(e.abs());
                pde = pde.max((-lp * e - li * z).abs());
            });
            assert!(
                (ox - pe).abs() < 1e-3 * pe,
                "λ = ({lp}, {li}): sup|e_h| {ox} vs {pe}"
            );
            assert!(
                (ov - pde).abs() < 1e-3 * pde,
                "λ = ({lp}, {li}): sup|ė_h| {ov} vs {pde}"
            );
            assert!(ov >= lp * (1.0 - 1e-12) && ox >= 1.0 - 1e-12);
            if lp * lp >= 4.0 * li {
                assert!((ox - 1.0).abs() < 1e-12, "overdamped: {ox}");
            } else {
                assert!(ox > 1.0, "underdamped rings: {ox}");
            }
        }
        assert_eq!(offset_gains(-1.0, 0.0).0, f64::INFINITY);
    }

    /// A switching-gain study with start offsets up to E₀ keeps its `|s(0)|` and
    /// widens the reaching allowances by exactly `sup|ė_h| E₀` and `sup|e_h| E₀`; with
    /// none it is the analysis it was.
    #[test]
    fn a_start_offset_widens_the_reaching_allowances_by_its_free_response() {
        let plain = crate::study::Study::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/studies/switching_gain.toml"
        )))
        .unwrap();
        let mut offset = plain.clone();
        let Some(crate::study::gain_study::GainStudy::SwitchingGain {
            initial_offset_stroke_fraction: f,
            ..
        }) = &mut offset.gain_study
        else {
            unreachable!()
        };
        *f = 0.001;
        let e0 = offset.start_offset_m();
        assert!((e0 - 0.001 * 0.2032).abs() < 1e-12, "{e0}");
        let sp = plain.setpoints().unwrap().truncated(400);
        let c = plain.controllers.iter().find(|c| c.name == "smc").unwrap();
        let s0 = 0.03;
        let a = analyse_quick(&plain, c, &sp, 2.0, s0, 0.01).unwrap();
        let b = analyse_quick(&offset, c, &sp, 2.0, s0, 0.01).unwrap();
        let crate::model::controller::Controller::Smc(smc) = c.controller else {
            unreachable!()
        };
        let (ov, ox) = offset_gains(smc.lambda_p, smc.lambda_i);
        assert_eq!(a.reaching.offset_m, 0.0);
        assert_eq!(b.reaching.offset_m, e0);
        assert_eq!(a.reaching.initial_s_m_s, b.reaching.initial_s_m_s);
        assert!((b.reaching.velocity_error_m_s - a.reaching.velocity_error_m_s - ov * e0).abs() < 1e-15);
        assert!((b.reaching.position_error_m - a.reaching.position_error_m - ox * e0).abs() < 1e-18);
        assert!(b.eta_min_sampled > a.eta_min_sampled && b.eta_saturation < a.eta_saturation);
    }

    /// The noise allowance: `k` solves `n · 2 (1 − Φ(k)) = P` for the run's samples,
    /// and the bound grows with the noise until it passes saturation, where it is void.
    #[test]
    fn the_noise_allowance_holds_with_the_stated_probability_per_run() {
        let noise = |n: f64| Overrides {
            noise_counts: Some(n),
            boxes: None,
        };
        let (study, a) = switching_analysis(0.05);
        let n = (2000 * 6) as f64;
        let tail = 1.0 - Normal::standard().cdf(a.terms.noise_k);
        assert!(
            (n * 2.0 * tail - DEFAULT_NOISE_PROBABILITY).abs() < 1e-9,
            "k = {}: {}",
            a.terms.noise_k,
            n * 2.0 * tail
        );
        let sp = study.setpoints().unwrap().truncated(2000);
        let smc = study
            .only_of_law(crate::model::controller::Law::Smc)
            .unwrap()
            .clone();
        let noisy = analyse_at(
            &study,
            &smc,
            &sp,
            2.0,
            0.05,
            DEFAULT_NOISE_PROBABILITY,
            noise(1.0),
        )
        .unwrap();
        assert!(noisy.eta_min_sampled > a.eta_min_sampled);
        let full = analyse(&study, &smc, &sp, 2.0, 0.05, DEFAULT_NOISE_PROBABILITY).unwrap();
        let void = full
            .void_noise_counts
            .expect("the bound passes saturation at some noise");
        let at = analyse_at(
            &study,
            &smc,
            &sp,
            2.0,
            0.05,
            DEFAULT_NOISE_PROBABILITY,
            noise(void),
        )
        .unwrap();
        assert!(at.admissible.is_some(), "void at {void} counts");
        let below = analyse_at(
            &study,
            &smc,
            &sp,
            2.0,
            0.05,
            DEFAULT_NOISE_PROBABILITY,
            noise(0.95 * void),
        )
        .unwrap();
        assert!(below.admissible.is_none(), "admissible below {void} counts");
    }

    /// [`residual_friction`] bounds what a law's Coulomb term `f F̂_c tanh(v̂/w)` leaves
    /// of the friction, and is attained: dense samples of the true velocity (zero
    /// included), of the estimate within `ε_v` of it, and of the thread load, against
    /// the sliding friction `σ (F₀(|v|) + c|F_L|)` (or, at rest, any static force up to
    /// the capacity), on cases where the near-rest residual dominates and one (a large
    /// term on a lightly loaded screw) where overcompensation at speed does.
    #[test]
    fn the_residual_friction_bounds_what_a_coulomb_term_leaves() {
        use crate::model::friction::Friction;
        let fr64 = FrictionParams::typical_acme_12v();
        let fr = Friction::<f64>::new(&fr64);
        for (comp, width, eps, load_max) in [
            (6.0, 1e-3, 0.0, 25.0),
            (6.0, 1e-3, 2e-3, 25.0),
            (3.0, 5e-4, 1e-3, 25.0),
            (9.0, 2e-3, 5e-4, 10.0),
            (20.0, 1e-3, 0.0, 0.5),
            (20.0, 1e-3, 3e-4, 0.5),
        ] {
            let uncompensated = fr64.max_force(-1.0, 1.0, load_max);
            let bound = residual_friction(uncompensated, fr64.coulomb_n, comp, width, eps);
            let mut worst: f64 = 0.0;
            for i in 0..=800 {
                let v = -0.1 + 0.2 * i as f64 / 800.0;
                let v = if i == 400 { 0.0 } else { v };
                for j in 0..=20 {
                    let fl = -load_max + 2.0 * load_max * j as f64 / 20.0;
                    for k in 0..=10 {
                        let v_hat = v - eps + 2.0 * eps * k as f64 / 10.0;
                        let term = comp * (v_hat / width).tanh();
                        let r = if v == 0.0 {
                            fr.static_capacity(1.0, fl).max(fr.static_capacity(-1.0, fl)) + term.abs()
                        } else {
                            (term - fr.sliding(v.signum(), v, fl)).abs()
                        };
                        worst = worst.max(r);
                    }
                }
            }
            assert!(
                worst <= bound * (1.0 + 1e-12),
                "F̂ {comp}, w {width}, ε {eps}, L {load_max}: sampled {worst} > bound {bound}"
            );
            assert!(
                worst >= bound * (1.0 - 1e-9),
                "F̂ {comp}, w {width}, ε {eps}, L {load_max}: bound {bound} not attained ({worst})"
            );
        }
    }

    /// A Coulomb term in the study's SMC: the exact-sensing allowance is the friction
    /// itself (at rest the term is zero and at speed it cancels no more than F_c),
    /// the sampled one adds `f F̂_c tanh(ε_v/w)`, and the saturation limit loses
    /// `F̂_c/F₀`; with no term all three are as before.
    #[test]
    fn a_coulomb_term_enters_the_bound_as_its_residual() {
        let study = crate::study::Study::parse(
            include_str!("../../studies/paper.toml"),
            std::path::Path::new("studies/paper.toml"),
        )
        .unwrap();
        let smc = study
            .controllers
            .iter()
            .find(|c| c.law == crate::model::controller::Law::Smc)
            .unwrap()
            .clone();
        let sp = study.setpoints().unwrap();
        let quick =
            |c| analyse_quick(&study, c, &sp, DEFAULT_EPSILON_N, 0.05, DEFAULT_NOISE_PROBABILITY).unwrap();
        let plain = quick(&smc);
        assert_eq!(plain.coulomb_model_n, 0.0);
        assert_eq!(plain.friction_n, plain.friction_uncompensated_n);
        assert_eq!(plain.friction_sampled_n, plain.friction_n);
        let mut comp = smc.clone();
        let width = 1e-3;
        let f_c = study.friction.coulomb_n;
        let crate::model::controller::Controller::Smc(p) = &mut comp.controller else {
            panic!("smc")
        };
        p.coulomb = crate::model::controller::smc::CoulombModel { force: f_c, width };
        let a = quick(&comp);
        assert_eq!(a.coulomb_model_n, f_c);
        assert_eq!(a.friction_uncompensated_n, plain.friction_uncompensated_n);
        assert_eq!(
            a.friction_n, plain.friction_n,
            "exact sensing: nothing gained, nothing lost"
        );
        let eps_v = a.terms.velocity_error_m_s;
        assert!(eps_v > 0.0);
        // the term's share at the worst point: f F̂_c tanh(ε_v/w), f = F/F₀ of that point
        let term = |b: &Bound, name: &str| b.terms.iter().find(|t| t.term.contains(name)).unwrap().clone();
        let added = term(&a.sampled, "Coulomb term adds");
        let force = added.force_n / added.eta;
        let f = force / study.actuator.f_max;
        let want = f * f_c * (eps_v / width).tanh();
        assert!(
            (added.force_n - want).abs() < 1e-12,
            "{} vs {want}",
            added.force_n
        );
        assert!(a.eta_min_sampled > plain.eta_min_sampled);
        let f0 = study.actuator.f_max;
        assert!(
            (plain.eta_saturation - a.eta_saturation - f_c / f0).abs() < 1e-12,
            "{} − {} vs {}",
            plain.eta_saturation,
            a.eta_saturation,
            f_c / f0
        );
    }

    /// The friction allowance of a study with a `[friction]` and no uncertain friction:
    /// the breakaway force plus the larger load coefficient times the thread load.
    #[test]
    fn the_friction_allowance_is_breakaway_plus_the_screw_loss() {
        let study = crate::study::Study::parse(
            include_str!("../../studies/paper.toml"),
            std::path::Path::new("studies/paper.toml"),
        )
        .unwrap();
        let f = study.friction;
        let c = f.drive_coefficient().max(f.backdrive_coefficient());
        let got = friction_allowance(&study, 10.0);
        assert!((got - (f.breakaway_n + 10.0 * c)).abs() < 1e-12, "{got}");
        let mut none = study.clone();
        none.friction = FrictionParams::none();
        none.montecarlo = None;
        assert_eq!(friction_allowance(&none, 10.0), 0.0);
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
        ) + "\n[friction]\ncoulomb_n = 6.0\nbreakaway_n = 9.0\nstribeck_velocity_mm_s = 2.0\n\
             [friction.screw]\nlead_mm = 2.0\nmean_diameter_mm = 7.0\nfriction_coefficient = 0.15\nthread_half_angle_deg = 0.0\n\
             \n[uncertainty.friction]\ncoulomb_n = { range = [4.0, 7.0], per_leg = true }\nstribeck_velocity_mm_s = { range = [1.0, 4.0] }\n\
             [uncertainty.friction.screw]\nfriction_coefficient = { range = [0.1, 0.2] }\n";
        let study = crate::study::Study::parse(&text, path).unwrap();
        let boxes = study_boxes(&study).unwrap();
        let f = boxes[0].friction;
        assert_eq!(f.coulomb_n, Interval { lo: 4.0, hi: 7.0 });
        assert_eq!(f.breakaway_n, Interval::point(9.0));
        assert_eq!(f.stribeck_velocity_m_s, Interval { lo: 1e-3, hi: 4e-3 });
        // the drawn screw's efficiencies, in closed form: one lead angle, the friction
        // angle from atan 0.1 to atan 0.2 (square thread), both falling with it
        let lam = (2.0 / (std::f64::consts::PI * 7.0)).atan();
        let ef = |mu: f64| lam.tan() / (lam + f64::atan(mu)).tan();
        let eb = |mu: f64| (lam - f64::atan(mu)).tan() / lam.tan();
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(
            close(f.forward_efficiency.lo, ef(0.2)) && close(f.forward_efficiency.hi, ef(0.1)),
            "{f:?}"
        );
        assert!(
            close(f.backdrive_efficiency.lo, eb(0.2)) && close(f.backdrive_efficiency.hi, eb(0.1)),
            "{f:?}"
        );
        // the rest of the box and the bound are the study's without the friction
        // override or the phase: its nominal friction (the paper study's) as a point
        let plain_boxes = study_boxes(&plain).unwrap();
        assert_ne!(plain.friction, FrictionParams::none());
        assert_eq!(plain_boxes[0].friction, FrictionBox::point(&plain.friction));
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
        // the study's SMC surface
        let s = Surface {
            lambda_p: 400.0,
            lambda_i: 20.0,
        };
        assert_eq!(eta_min(&boxes, s, &sp, 0.5), eta_min(&plain_boxes, s, &sp, 0.5));
    }

    /// A small deterministic generator for the random boxes below.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.next()
        }
    }

    /// A path of `n` steps: a sinusoid per leg with a load per kilogram around the
    /// weight's share.
    fn wavy_path(n: usize, rng: &mut Lcg) -> Setpoints {
        let (amp, w) = (rng.range(0.005, 0.03), rng.range(1.0, 8.0));
        let t = |k: usize| k as f64 * 1e-2;
        let ph = |i: usize| i as f64 * 0.7;
        Setpoints {
            dt_s: 1e-2,
            x_d: (0..n)
                .map(|k| std::array::from_fn(|i| 0.05 + amp * (w * t(k) + ph(i)).sin()))
                .collect(),
            v_d: (0..n)
                .map(|k| std::array::from_fn(|i| amp * w * (w * t(k) + ph(i)).cos()))
                .collect(),
            a_d: (0..n)
                .map(|k| std::array::from_fn(|i| -amp * w * w * (w * t(k) + ph(i)).sin()))
                .collect(),
            load_per_kg: (0..n)
                .map(|k| std::array::from_fn(|i| -1.6 + 0.3 * (0.5 * w * t(k) + ph(i)).cos()))
                .collect(),
            pose: vec![[0.0; 6]; n],
        }
    }

    fn random_box(rng: &mut Lcg) -> LegBox {
        let mut iv = |v: f64, frac: f64| {
            let (a, b) = (rng.range(0.0, frac), rng.range(0.0, frac));
            Interval {
                lo: v * (1.0 - a),
                hi: v * (1.0 + b),
            }
        };
        let friction = FrictionBox {
            coulomb_n: iv(1.0, 0.3),
            breakaway_n: iv(1.6, 0.3),
            stribeck_velocity_m_s: Interval::point(2e-3),
            forward_efficiency: iv(0.4, 0.2),
            backdrive_efficiency: Interval { lo: -0.6, hi: -0.4 },
        };
        LegBox {
            m: iv(40.0, 0.1),
            b: iv(1020.0, 0.1),
            k: iv(50.0, 0.5),
            f_max: iv(150.0, 0.05),
            payload_kg: iv(3.0, 0.15),
            disturbance_n: rng.range(0.0, 2.0),
            friction,
            nominal: [40.0, 1020.0, 20.0, 150.0, 3.0],
        }
    }

    /// On random boxes and paths, with reaching errors, friction, a Coulomb term and the
    /// estimate's errors: the vertex enumeration never exceeds the certified upper
    /// bound, which comes within the search's tolerance of it (the enumeration is
    /// exact at each step, p̃ being convex in each parameter), or within 5 % where
    /// the search stopped at its cell budget; and a brute-force grid
    /// over every dimension (three levels per parameter and state error) at every
    /// step stays below both.
    #[test]
    fn the_certified_maximum_contains_the_sampled_and_brute_force_maxima() {
        let mut rng = Lcg(7);
        for case in 0..12 {
            let legs: [LegBox; 6] = std::array::from_fn(|_| random_box(&mut rng));
            let sp = wavy_path(40, &mut rng);
            let s = Surface {
                lambda_p: rng.range(5.0, 60.0),
                lambda_i: rng.range(0.0, 5.0),
            };
            let al = Allowances {
                velocity_error_m_s: rng.range(0.0, 0.1),
                position_error_m: rng.range(0.0, 2e-3),
                friction_n: 0.0,
                estimate_velocity_m_s: rng.range(0.0, 5e-3),
                estimate_position_m: rng.range(0.0, 2e-5),
                box_friction: Some(FrictionTerm {
                    coulomb_model_n: if case % 2 == 0 { 0.0 } else { rng.range(0.5, 3.0) },
                    coulomb_width_m_s: 1e-3,
                    velocity_error_m_s: rng.range(0.0, 3e-3),
                }),
                estimate_velocity_parts_m_s: [0.0; 3],
            };
            let eps = 0.5;
            let sampled = eta_min_with(&legs, s, &sp, eps, &al);
            let c = certify::certify(&legs, s, &sp, eps, &al, &sampled);
            assert!(
                sampled.eta_min <= c.upper,
                "case {case}: {} > {}",
                sampled.eta_min,
                c.upper
            );
            assert!(c.lower <= sampled.eta_min * (1.0 + 1e-12), "case {case}: {c:?}");
            // converged to its tolerance, or, stopped at its cell budget, close
            let tol = if c.converged { 2e-6 } else { 5e-2 };
            assert!(
                c.upper <= sampled.eta_min * (1.0 + tol),
                "case {case}: certified {} far above the enumeration {} ({c:?})",
                c.upper,
                sampled.eta_min
            );
            let mut brute = f64::NEG_INFINITY;
            let level = |iv: Interval, j: usize| iv.lo + (iv.hi - iv.lo) * j as f64 / 2.0;
            for k in 0..sp.len() {
                for (i, lb) in legs.iter().enumerate() {
                    let path = path_at(&sp, k, i);
                    for code in 0..3usize.pow(7) {
                        let d = |q: u32| (code / 3usize.pow(q)) % 3;
                        let params = [
                            level(lb.m, d(0)),
                            level(lb.b, d(1)),
                            level(lb.k, d(2)),
                            level(lb.f_max, d(3)),
                            level(lb.payload_kg, d(4)),
                        ];
                        let dv = (d(5) as f64 - 1.0) * al.velocity_error_m_s;
                        let dx = (d(6) as f64 - 1.0) * al.position_error_m;
                        let p = parts_at(lb, s, params, path, dx, dv, &al);
                        brute = brute.max((p.p_tilde_abs() + eps) / params[3]);
                    }
                }
            }
            assert!(brute <= c.upper, "case {case}: brute force {brute} > {}", c.upper);
            assert!(
                brute <= sampled.eta_min * (1.0 + 1e-12),
                "case {case}: {brute} > {}",
                sampled.eta_min
            );
        }
    }

    /// Where p̃ is monotone in each parameter — a leg held still (v = a = 0, λ_I = 0,
    /// no spring), only the payload and the force uncertain, no friction — the bound
    /// has a closed form: `p̃ = −(M − f M₀) g`, largest at one of the corners of
    /// `(M, F)`, `η_min = max (|M − (F/F₀) M₀| g + A + ε)/F`.
    #[test]
    fn the_certified_maximum_matches_a_closed_form_where_p_tilde_is_monotone() {
        let (m_lo, m_hi, f_lo, f_hi, g, a, eps) = (2.6, 3.5, 140.0, 156.0, 1.7, 0.8, 0.5);
        let lb = LegBox {
            m: Interval::point(40.0),
            b: Interval::point(1020.0),
            k: Interval::point(0.0),
            f_max: Interval { lo: f_lo, hi: f_hi },
            payload_kg: Interval { lo: m_lo, hi: m_hi },
            disturbance_n: a,
            friction: FrictionBox::point(&FrictionParams::none()),
            nominal: [40.0, 1020.0, 0.0, 150.0, 3.0],
        };
        let sp = Setpoints {
            dt_s: 1e-3,
            x_d: vec![[0.05; 6]; 3],
            v_d: vec![[0.0; 6]; 3],
            a_d: vec![[0.0; 6]; 3],
            load_per_kg: vec![[-g; 6]; 3],
            pose: vec![[0.0; 6]; 3],
        };
        let s = Surface {
            lambda_p: 40.0,
            lambda_i: 0.0,
        };
        let mut closed: f64 = 0.0;
        for mm in [m_lo, m_hi] {
            for ff in [f_lo, f_hi] {
                closed = closed.max(((mm - ff / 150.0 * 3.0).abs() * g + a + eps) / ff);
            }
        }
        let al = Allowances::default();
        let sampled = eta_min_with(&[lb; 6], s, &sp, eps, &al);
        let c = certify::certify(&[lb; 6], s, &sp, eps, &al, &sampled);
        assert!(
            (sampled.eta_min - closed).abs() < 1e-14,
            "{} vs {closed}",
            sampled.eta_min
        );
        assert!(
            c.upper >= closed && c.upper <= closed * (1.0 + 1e-6),
            "{c:?} vs {closed}"
        );
    }

    /// The bound's terms add up to it, each force over the worst point's F.
    #[test]
    fn the_terms_add_up_to_the_bound() {
        let (_, a) = switching_analysis(0.05);
        for b in [&a.continuous, &a.sampled, &a.settled] {
            let sum: f64 = b.terms.iter().map(|t| t.eta).sum();
            assert!(
                (sum - b.eta_min).abs() < 1e-12 * b.eta_min,
                "{sum} vs {}",
                b.eta_min
            );
            let force = b.terms[0].force_n / b.terms[0].eta;
            let pt: f64 = b
                .terms
                .iter()
                .filter(|t| t.term != "margin ε")
                .map(|t| t.force_n)
                .sum();
            assert!((pt + 2.0 - b.eta_min * force).abs() < 1e-9, "{pt} at F = {force}");
            assert!(b.terms.iter().all(|t| t.force_n >= -1e-12), "{:?}", b.terms);
        }
    }

    fn switching_study() -> (crate::study::Study, Setpoints) {
        let study = crate::study::Study::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/studies/switching_gain.toml"
        )))
        .unwrap();
        let sp = study.setpoints().unwrap().truncated(2000);
        (study, sp)
    }

    /// The start, and with it the bound, depend on the box and the band alone: two
    /// grids of η give the same start and bound (the grids' widest bands differ).
    #[test]
    fn the_bound_does_not_depend_on_the_eta_grid() {
        let (study, sp) = switching_study();
        let gs = |ratios: Vec<f64>| {
            let mut gs = study.gain_study.clone().unwrap();
            let crate::study::gain_study::GainStudy::SwitchingGain { ratios: r, .. } = &mut gs else {
                panic!("a switching-gain study")
            };
            *r = ratios;
            gs
        };
        let a = crate::analysis::gain_study::analysis(&study, &gs(vec![0.25, 0.5, 1.0, 1.5]), &sp)
            .unwrap()
            .unwrap();
        let b = crate::analysis::gain_study::analysis(&study, &gs(vec![0.3, 0.9, 1.1, 2.0]), &sp)
            .unwrap()
            .unwrap();
        assert_eq!(a.reaching.initial_s_m_s, b.reaching.initial_s_m_s);
        assert_eq!(a.eta_min_sampled, b.eta_min_sampled);
        assert_eq!(a.continuous.eta_min, b.continuous.eta_min);
        // and the start clears every band up to the cap
        let rule = a.start.clone().unwrap();
        let widest = a.widest_band(rule.phi_m_s, &rule.switching, rule.eta_cap);
        assert!(a.reaching.initial_s_m_s >= rule.factor * widest, "{a:?}");
    }

    /// The noise limit is where the bound, with its start found again at every noise
    /// level, stops being admissible: admissible just below it, not at it. And with
    /// rising noise the saturation limit falls and the bound rises (each start the
    /// least that clears every band, which grows with the noise).
    #[test]
    fn the_noise_limit_and_the_saturation_limit_follow_the_started_bound() {
        let (study, sp) = switching_study();
        let smc = study
            .only_of_law(crate::model::controller::Law::Smc)
            .unwrap()
            .clone();
        let gs = study.gain_study.clone().unwrap();
        let a = crate::analysis::gain_study::analysis(&study, &gs, &sp)
            .unwrap()
            .unwrap();
        let rule = a.start.clone().unwrap();
        let void = a.void_noise_counts.expect("a noise level voids the bound");
        let at = |sigma: f64| {
            analyse_started(&study, &smc, &sp, 2.0, 0.01, &rule, Some(sigma), rule.min_s_m_s).unwrap()
        };
        assert_ne!(at(void).1, StartOutcome::Found, "void at {void}");
        assert_eq!(at(0.99 * void).1, StartOutcome::Found, "admissible below {void}");
        let mut last: Option<Analysis> = None;
        for j in 0..=8 {
            let sigma = void * j as f64 / 8.0 * 0.99;
            let (x, _) = at(sigma);
            if let Some(p) = &last {
                assert!(
                    x.eta_saturation <= p.eta_saturation + 1e-9,
                    "σ {sigma}: η_sat {} after {}",
                    x.eta_saturation,
                    p.eta_saturation
                );
                assert!(x.eta_min_sampled >= p.eta_min_sampled - 1e-9, "σ {sigma}");
                assert!(x.reaching.initial_s_m_s >= p.reaching.initial_s_m_s * (1.0 - 1e-9));
            }
            last = Some(x);
        }
    }

    /// An instance's bound is the bound of its own parameters: the box bound covers
    /// every instance the study draws, and an instance at the box's worst corner would
    /// reach it.
    #[test]
    fn an_instance_bound_lies_below_its_box_bound() {
        let (study, sp) = switching_study();
        let smc = study
            .only_of_law(crate::model::controller::Law::Smc)
            .unwrap()
            .clone();
        let s0 = 0.05;
        let boxed = analyse_quick(&study, &smc, &sp, 2.0, s0, 0.01).unwrap();
        let mc = study.montecarlo.as_ref().unwrap();
        let sampler = mc.sampler(16).unwrap();
        let nominal = study.nominal_instance();
        let mut spread = Vec::new();
        for i in 0..16 {
            let (inst, _) = mc.instance(&sampler, &nominal, i);
            let own = instance_bound(&study, &smc, &sp, &inst, 2.0, s0, 0.01).unwrap();
            assert!(own.eta_min_sampled <= boxed.eta_min_sampled, "instance {i}");
            assert!(own.continuous.eta_min <= boxed.continuous.eta_min, "instance {i}");
            spread.push(own.eta_min_sampled);
        }
        let lo = spread.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = spread.iter().copied().fold(0.0, f64::max);
        assert!(hi > lo, "the instances' bounds differ: {spread:?}");
        // the nominal instance with the box's worst corner put in
        let worst = boxed.sampled.vertex.clone();
        let b = study_boxes(&study).unwrap()[0];
        let mut corner = nominal;
        let end = |name: &str, iv: Interval| {
            if worst.contains(&format!("{name} high")) {
                iv.hi
            } else {
                iv.lo
            }
        };
        for leg in corner.legs.iter_mut() {
            leg.actuator.m = end("m", b.m);
            leg.actuator.b = end("b", b.b);
            leg.actuator.f_max = end("F_max", b.f_max);
            leg.disturbance_amplitude_n = b.disturbance_n;
            leg.friction.breakaway_n = b.friction.breakaway_n.hi;
            leg.friction.coulomb_n = b.friction.coulomb_n.lo;
        }
        corner.payload_kg = end("payload", b.payload_kg);
        corner.noise_counts = boxed.terms.noise_counts;
        let own = instance_bound(&study, &smc, &sp, &corner, 2.0, s0, 0.01).unwrap();
        assert!(
            (own.eta_min_sampled - boxed.eta_min_sampled).abs() < 1e-12,
            "{} vs {}",
            own.eta_min_sampled,
            boxed.eta_min_sampled
        );
    }

    /// The Coulomb term's friction allowance as `docs/model.md` writes it for the
    /// `coulomb_model` box, `F_s + c |F_L| + f F̂_c tanh(ε_v/w)`, with the numbers it
    /// prints, is the code's at the bound's worst point.
    #[test]
    fn the_documented_coulomb_allowance_is_the_codes() {
        let study = crate::study::Study::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/studies/switching_gain_boxes/coulomb_model.toml"
        )))
        .unwrap();
        let sp = study.setpoints().unwrap();
        let smc = study
            .only_of_law(crate::model::controller::Law::Smc)
            .unwrap()
            .clone();
        let crate::model::controller::Controller::Smc(p) = smc.controller else {
            panic!("smc")
        };
        let a = analyse_quick(&study, &smc, &sp, 2.0, 0.02, 0.01).unwrap();
        let b = &a.sampled;
        let term = |name: &str| b.terms.iter().find(|t| t.term.contains(name)).unwrap().force_n;
        let force = b.terms[0].force_n / b.terms[0].eta;
        let f = force / study.actuator.f_max;
        let (fs, c, _) = friction_worst(&study_boxes(&study).unwrap()[b.leg].friction);
        let load = term("thread loss") / c;
        let eps_v = a.terms.velocity_error_m_s;
        // the document's formula, evaluated here
        let added = f * p.coulomb.force * (eps_v / p.coulomb.width).tanh();
        let total = fs + c * load + added;
        assert!((term("breakaway") - fs).abs() < 1e-12);
        assert!((term("Coulomb term adds") - added).abs() < 1e-12, "{added}");
        assert!(
            (a.friction_sampled_n - total).abs() < 1e-9,
            "{} vs {total}",
            a.friction_sampled_n
        );
        let line = format!(
            "{fs:.3} + {c:.4} × {load:.3} + {f:.4} × {:.1} × tanh({:.3}/{:.3}) = {total:.3} N",
            p.coulomb.force,
            eps_v * 1e3,
            p.coulomb.width * 1e3
        );
        let doc = include_str!("../../docs/model.md");
        assert!(doc.contains(&line), "docs/model.md should state: {line}");
        let eta_line = format!("η_min = {:.4}", b.eta_min);
        assert!(doc.contains(&eta_line), "docs/model.md should state: {eta_line}");
    }
}
