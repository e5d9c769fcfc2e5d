//! Where each Monte Carlo instance sits in the unit hypercube, and how a coordinate
//! becomes the value of an uncertain parameter.
//!
//! # The mathematics
//!
//! A study with `s` uncertain parameters gives instance `i` a point `u(i) = (u_0, …,
//! u_{s−1}) ∈ (0,1)^s` and turns each coordinate into a parameter value by the inverse of
//! that parameter's distribution function, `x_d = F_d⁻¹(u_d)` (inverse transform
//! sampling: if `u_d ~ U(0,1)` then `x_d ~ F_d`). One uniform gives one value, so a
//! parameter's value depends on its own coordinate only, and the whole instance is a pure
//! function of `u(i)`.
//!
//! The estimate of a mean `E g(x)` is the average of `f(u(i)) = g(F⁻¹(u(i)))` over the
//! instances. With independent uniform points its error is `σ_f / √N`; points that fill
//! the cube more evenly do better, by the Koksma–Hlawka inequality `|(1/N) Σ f(u(i)) − ∫
//! f| ≤ V(f) · D*_N`, where `V(f)` is the variation of `f` and `D*_N` the star
//! discrepancy of the points. The three [`SamplerKind`]s:
//!
//! * **Random** — independent uniforms from the project's counter-based generator
//!   ([`crate::model::rng`]): `u_d = uniform(hash4(seed, i as u32, 50_000 + d, (i >> 32) as
//!   u32))` for the 0-based dimension index `d` (23 random bits per coordinate).
//! * **Latin hypercube** — for each dimension `d` a pseudo-random permutation `π_d` of
//!   `{0, …, N−1}` and `u_d = (π_d(i) + v_d(i)) / N` with a uniform jitter `v_d(i) =
//!   uniform(hash4(seed, i as u32, 60_000 + d, (i >> 32) as u32))`. Every one-dimensional
//!   projection then holds exactly one point in each stratum `[k/N, (k+1)/N)`, which
//!   removes, as `N` grows, the variance of the additive (main-effect) part of `f` (Stein
//!   1987); each point is still uniform in the cube, so the estimate stays unbiased.
//!   `π_d` is computed on the fly, never stored: a keyed Feistel network on `{0, …, 2^k −
//!   1}`, `2^k` the smallest power of two ≥ `N`, with cycle walking (apply the bijection
//!   again until the value falls below `N`; this restricts a bijection of `2^k` elements
//!   to a bijection of `N` elements, and the expected number of applications is below 2).
//! * **Sobol** — the digital `(t, s)`-sequence in base 2 of Sobol (1967) with the
//!   direction numbers of Joe & Kuo (2008, file `new-joe-kuo-6.21201`), 32-bit. With
//!   `v_{d,k}` (`k = 0…31`) the direction numbers of dimension `d`, written as 32-bit
//!   integers (`v_{d,k} = m_{d,k+1} · 2^{31−k}`), the integer coordinate of point `i` is
//!   the XOR of the `v_{d,k}` over the set bits `k` of the Gray code `g(i) = i ⊕ (i >>
//!   1)` — the order of Antonov & Saleev, of Joe & Kuo's own generator and of scipy's
//!   `Sobol(scramble=False)`; any first `2^m` points are the same set as in natural
//!   order. Dimensions are numbered from 1 here, as in Joe & Kuo's table; the code's
//!   0-based index `d` is dimension `d + 1`. The first dimension is the van der Corput
//!   sequence (`m_k = 1`); dimension `d > 1` takes `m_{d,1…s}` from the table and
//!   continues by the recurrence of the primitive polynomial `x^s + a_1 x^{s−1} + … +
//!   a_{s−1} x + 1`: `v_k = v_{k−s} ⊕ (v_{k−s} >> s) ⊕ a_1 v_{k−1} ⊕ … ⊕ a_{s−1}
//!   v_{k−s+1}`. Each dimension is a `(0,1)`-sequence and dimensions 1–2 together a
//!   `(0,2)`-sequence: among the first `2^m` points every elementary interval `[a/2^p,
//!   (a+1)/2^p) × [b/2^q, (b+1)/2^q)` with `p + q = m` holds exactly one.
//!
//!   *Scrambling* is a random digital shift: each dimension's 32-bit integer is XORed
//!   with a key `hash4(seed, d, 80_000, 0)` (`d` the 0-based index). A digital shift maps
//!   elementary intervals onto elementary intervals, so it keeps every net and sequence
//!   property above, and it makes each point uniform (at 2^-32 resolution) so the
//!   estimate is unbiased; it is **not** Owen's nested scrambling, which also permutes
//!   the digits below each prefix and can lower the variance for smooth integrands. All
//!   points share one shift, so an error bar for a Sobol estimate needs several seeds
//!   (randomised QMC), not the spread within one run. Integer `x` maps to `(x + 0.5) /
//!   2^32`, which keeps off 0 and 1 and stays inside `x`'s cell of width 2^-32, so no net
//!   property is lost.
//!
//!   *Owen's nested scrambling* ([`OwenSobol`], the design of
//!   [`crate::analysis::sobol`]; not a study sampler) permutes digits recursively:
//!   with `x = 0.x_1 x_2 … x_32` in base 2, digit `k` becomes `x_k ⊕ π_k(x_1 … x_{k−1})`,
//!   where each `π_k(prefix)` is an independent fair bit (here the top bit of
//!   `hash_step(hash_prefix(seed, d, 90 000 + k − 1), prefix)`). Within every
//!   elementary interval the two halves are swapped or not independently, so
//!   elementary intervals go to elementary intervals of the same size (the nets
//!   stay nets) and each point is uniform on the cube (Owen 1995); unlike a digital
//!   shift, the differences between points are randomised too, and for smooth
//!   integrands the variance of the estimate falls as `O(N^{−3} (log N)^{s−1})`
//!   (Owen 1997).
//!
//! The distributions ([`Distribution`]), with `F⁻¹`, mean and variance:
//!
//! * `Uniform[lo, hi]`: `F⁻¹(u) = lo + u (hi − lo)`, mean `(lo + hi)/2`, variance `(hi −
//!   lo)²/12`.
//! * `LogUniform[lo, hi]` (`ln X` uniform): `F⁻¹(u) = exp(ln lo + u ln(hi/lo))`, `E X =
//!   (hi − lo)/ln(hi/lo)`, `E X² = (hi² − lo²)/(2 ln(hi/lo))`.
//! * `Normal(μ, σ)`, optionally truncated to `[a, b]`: with `α = (a − μ)/σ`, `β = (b −
//!   μ)/σ`, `Z = Φ(β) − Φ(α)` and the standard normal pdf `φ` and cdf `Φ`, `F⁻¹(u) = μ +
//!   σ Φ⁻¹(Φ(α) + u Z)` (evaluated on the survival side `1 − Φ` when `α > 0`, so the
//!   upper tail keeps its precision), `E X = μ + σ (φ(α) − φ(β))/Z` and `Var X = σ² [1 +
//!   (α φ(α) − β φ(β))/Z − ((φ(α) − φ(β))/Z)²]`. `Φ` is computed as `Q(½, z²/2)/2` with
//!   statrs' regularised incomplete gamma function (statrs 0.18's `erfc` is off by about
//!   1e-10 relative, enough to spoil the tail moments), and `Φ⁻¹` is statrs' `erfc_inv`
//!   polished by Newton steps on that `Φ`. Where the closed-form variance would lose its
//!   digits to cancellation — a window narrow for its distance from `μ`, such as `[μ +
//!   3σ, μ + 3.01σ]`, or far in a tail — mean and variance come instead from composite
//!   Gauss–Legendre quadrature of the density (see `Window::moments`); both agree with
//!   50-digit values to about 1e-12.
//!
//! # Reproducibility
//!
//! Nothing is drawn in sequence: [`Sampler::point`] is a pure function of `(kind, seed,
//! dims, n, i)`, so any shard, thread or backend that knows the study's seed and size
//! reproduces instance `i` alone. The generator streams used here (the third word of
//! [`hash4`]) are 50 000 + d (random), 60 000 + d (Latin hypercube jitter), 70 000 + r
//! (Feistel round r, with `d` in the instance word), 80 000 (Sobol shift, `d` in the
//! instance word) and 90 000 + k (Owen's scramble, digit k, `d` in the instance word);
//! the simulation's own streams are below 2 000, and [`MAX_DIMS`] keeps the ranges
//! apart.

use crate::model::rng::{hash4, hash_prefix, hash_step, uniform};
use statrs::function::erf::erfc_inv;
use statrs::function::gamma::gamma_ur;
use thiserror::Error;

/// The most dimensions any sampler takes (it keeps the generator streams of the
/// dimensions, `50_000 + d` and `60_000 + d`, from running into each other).
pub const MAX_DIMS: usize = 10_000;

/// The least probability a study accepts in the truncation window of a truncated
/// normal (relative to the untruncated normal): below it the window is so far in a
/// tail that every instance draws (numerically) the same value.
pub const MIN_TRUNCATION_MASS: f64 = 1e-9;

/// The dimensions the Sobol table holds: the van der Corput dimension and Joe & Kuo's
/// dimensions 2–161 (every primitive polynomial of degree 1 to 10). A Saltelli design
/// ([`crate::analysis::sobol`]) takes two dimensions per sampled column, so it reaches
/// 80 columns, every per-leg parameter of a study.
pub const SOBOL_MAX_DIMS: usize = 161;

/// The most instances the 32-bit Sobol sequence has: `2^32`.
pub const SOBOL_MAX_POINTS: u64 = 1 << 32;

const RANDOM_STREAM: u32 = 50_000;
const LHS_JITTER_STREAM: u32 = 60_000;
const LHS_ROUND_STREAM: u32 = 70_000;
const SOBOL_SHIFT_STREAM: u32 = 80_000;
/// Owen's scramble: `90 000 + level` for the 32 digit levels.
const OWEN_STREAM: u32 = 90_000;
/// Feistel rounds of the Latin hypercube permutation (each half is rewritten four
/// times).
const LHS_ROUNDS: u32 = 8;

/// What can go wrong in building a sampler, asking it for a point, or with a
/// distribution's parameters.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum SamplingError {
    /// `n == 0`: a sampler is built for at least one instance.
    #[error("a sampler needs at least one instance (n = 0)")]
    NoInstances,
    /// `dims == 0`: a sampler is built for at least one dimension.
    #[error("a sampler needs at least one dimension (dims = 0)")]
    NoDimensions,
    /// More dimensions than the sampler holds ([`MAX_DIMS`], or [`SOBOL_MAX_DIMS`] for
    /// Sobol).
    #[error("{dims} dimensions asked of the {kind:?} sampler, which holds at most {max}")]
    TooManyDimensions {
        /// The sampler asked for.
        kind: SamplerKind,
        /// The dimensions asked for.
        dims: usize,
        /// The most it holds.
        max: usize,
    },
    /// More instances than the 32-bit Sobol sequence has ([`SOBOL_MAX_POINTS`]).
    #[error("{n} instances asked of the Sobol sampler, whose 32-bit sequence has at most 2^32 points")]
    TooManyInstances {
        /// The instances asked for.
        n: u64,
    },
    /// An instance index past the sampler's range (`n` for a Latin hypercube, `2^32`
    /// for Sobol).
    #[error("instance {i} is outside the sampler's range 0..{len}")]
    InstanceOutOfRange {
        /// The index asked for.
        i: u64,
        /// The number of instances the sampler has.
        len: u64,
    },
    /// A distribution whose parameters describe no distribution (see
    /// [`Distribution::validate`]).
    #[error("invalid distribution {0}")]
    InvalidDistribution(String),
}

/// A distribution of one uncertain parameter. Serialised as data, its kind in `kind`
/// and its parameters beside it in the parameter's unit: `{"kind": "uniform", "low":
/// …, "high": …}`, `{"kind": "normal", "mean": …, "sd": …, "truncate": [low, high] or
/// null}`, `{"kind": "log_uniform", "low": …, "high": …}`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Distribution {
    /// Uniform in [lo, hi].
    Uniform {
        /// Lower end.
        #[serde(rename = "low")]
        lo: f64,
        /// Upper end (`lo ≤ hi`; `lo == hi` is a fixed value).
        #[serde(rename = "high")]
        hi: f64,
    },
    /// Normal(mean, sd), optionally truncated to [lo, hi] (sampled by inverse CDF
    /// restricted to the truncation interval, so one uniform gives one value).
    Normal {
        /// Mean of the untruncated normal.
        mean: f64,
        /// Standard deviation of the untruncated normal (> 0).
        sd: f64,
        /// `[lo, hi]` to truncate to; either end may be infinite (one-sided).
        truncate: Option<[f64; 2]>,
    },
    /// log X uniform in [ln lo, ln hi], 0 < lo < hi.
    LogUniform {
        /// Lower end (> 0).
        #[serde(rename = "low")]
        lo: f64,
        /// Upper end (> lo).
        #[serde(rename = "high")]
        hi: f64,
    },
}

impl Distribution {
    /// `Ok` when the parameters describe a distribution: finite `lo ≤ hi` for a
    /// uniform; finite `0 < lo < hi` for a log-uniform; finite mean and finite
    /// `sd > 0` for a normal, and for its truncation `lo < hi` (not NaN, either may be
    /// infinite) with a probability `Φ(β) − Φ(α)` that is a normal (not zero or
    /// subnormal) `f64`. The other methods assume a valid distribution.
    pub fn validate(&self) -> Result<(), SamplingError> {
        let bad = |why: String| Err(SamplingError::InvalidDistribution(format!("{self:?}: {why}")));
        match *self {
            Distribution::Uniform { lo, hi } => {
                if !(lo.is_finite() && hi.is_finite()) {
                    return bad("the ends must be finite".into());
                }
                if lo > hi {
                    return bad("lo must not exceed hi".into());
                }
            }
            Distribution::LogUniform { lo, hi } => {
                if !(lo.is_finite() && hi.is_finite()) {
                    return bad("the ends must be finite".into());
                }
                if lo <= 0.0 || lo >= hi {
                    return bad("needs 0 < lo < hi".into());
                }
            }
            Distribution::Normal { mean, sd, truncate } => {
                if !mean.is_finite() {
                    return bad("the mean must be finite".into());
                }
                if !(sd.is_finite() && sd > 0.0) {
                    return bad("the standard deviation must be finite and positive".into());
                }
                if let Some([lo, hi]) = truncate {
                    if lo.is_nan() || hi.is_nan() || lo >= hi {
                        return bad("the truncation needs lo < hi".into());
                    }
                    let mass = Window::new(mean, sd, lo, hi).mass;
                    if !mass.is_normal() {
                        return bad(format!(
                            "the truncation interval holds probability {mass:e}, too little to sample"
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The probability `Φ(β) − Φ(α)` the truncation window of a truncated normal
    /// holds under the untruncated normal; `None` for any other distribution. A study
    /// rejects a window below [`MIN_TRUNCATION_MASS`]: its quantiles would all round to
    /// one value.
    pub fn truncation_mass(&self) -> Option<f64> {
        match *self {
            Distribution::Normal {
                mean,
                sd,
                truncate: Some([lo, hi]),
            } => Some(Window::new(mean, sd, lo, hi).mass),
            _ => None,
        }
    }

    /// The value at probability u in (0,1) (inverse CDF).
    ///
    /// Non-decreasing in `u` and always inside [`support`](Self::support) (the result
    /// is clamped there against rounding); `u ≤ 0` and `u ≥ 1` give the ends of the
    /// support, NaN gives NaN.
    pub fn quantile(&self, u: f64) -> f64 {
        if u <= 0.0 {
            return self.support().0;
        }
        if u >= 1.0 {
            return self.support().1;
        }
        match *self {
            Distribution::Uniform { lo, hi } => clamp(lo + u * (hi - lo), lo, hi),
            Distribution::LogUniform { lo, hi } => clamp((lo.ln() + u * (hi / lo).ln()).exp(), lo, hi),
            Distribution::Normal {
                mean,
                sd,
                truncate: None,
            } => mean + sd * std_normal_quantile(u),
            Distribution::Normal {
                mean,
                sd,
                truncate: Some([lo, hi]),
            } => {
                let w = Window::new(mean, sd, lo, hi);
                clamp(mean + sd * w.quantile(u), lo, hi)
            }
        }
    }

    /// The exact mean (truncated normal: the closed form with the normal pdf and cdf,
    /// or, for a window too narrow for it to be well conditioned, quadrature; both to
    /// about 1e-12 relative).
    pub fn mean(&self) -> f64 {
        match *self {
            Distribution::Uniform { lo, hi } => 0.5 * (lo + hi),
            Distribution::LogUniform { lo, hi } => (hi - lo) / (hi / lo).ln(),
            Distribution::Normal {
                mean, truncate: None, ..
            } => mean,
            Distribution::Normal {
                mean,
                sd,
                truncate: Some([lo, hi]),
            } => mean + sd * Window::new(mean, sd, lo, hi).moments().0,
        }
    }

    /// The exact variance (as [`mean`](Self::mean)).
    pub fn variance(&self) -> f64 {
        match *self {
            Distribution::Uniform { lo, hi } => (hi - lo) * (hi - lo) / 12.0,
            Distribution::LogUniform { lo, hi } => {
                let l = (hi / lo).ln();
                let m = (hi - lo) / l;
                (hi * hi - lo * lo) / (2.0 * l) - m * m
            }
            Distribution::Normal {
                sd, truncate: None, ..
            } => sd * sd,
            Distribution::Normal {
                mean,
                sd,
                truncate: Some([lo, hi]),
            } => sd * sd * Window::new(mean, sd, lo, hi).moments().1,
        }
    }

    /// Smallest and largest value it can give (±inf for an untruncated normal).
    pub fn support(&self) -> (f64, f64) {
        match *self {
            Distribution::Uniform { lo, hi } | Distribution::LogUniform { lo, hi } => (lo, hi),
            Distribution::Normal { truncate: None, .. } => (f64::NEG_INFINITY, f64::INFINITY),
            Distribution::Normal {
                truncate: Some([lo, hi]),
                ..
            } => (lo, hi),
        }
    }
}

/// `x` limited to `[lo, hi]`, without `f64::clamp`'s panic on a NaN or reversed range.
fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    x.max(lo).min(hi)
}

/// Standard normal pdf `φ`, zero at ±∞.
fn std_normal_pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// `1 − Φ(z)` for `z ≥ 0`: `Q(½, z²/2)/2`, the regularised upper incomplete gamma
/// function, which statrs computes to about 1e-15 relative (its `erfc` is only good
/// to about 1e-10); zero beyond `z ≈ 37.5`, where the tail is subnormal.
fn upper_tail(z: f64) -> f64 {
    let x = 0.5 * z * z;
    if x == 0.0 {
        0.5
    } else if x.is_infinite() {
        0.0
    } else {
        0.5 * gamma_ur(0.5, x)
    }
}

/// Standard normal cdf `Φ(z)`, precise (relatively) in the lower tail.
fn std_normal_cdf(z: f64) -> f64 {
    if z <= 0.0 {
        upper_tail(-z)
    } else {
        1.0 - upper_tail(z)
    }
}

/// Standard normal survival function `1 − Φ(z)`, precise in the upper tail.
fn std_normal_sf(z: f64) -> f64 {
    if z >= 0.0 {
        upper_tail(z)
    } else {
        1.0 - upper_tail(-z)
    }
}

/// Standard normal quantile `Φ⁻¹(p)`: statrs' `−√2 erfc⁻¹(2p)` (about 1e-10
/// relative) polished by two Newton steps on the lower tail, `z ← z − (Φ(z) − p)/φ(z)`,
/// on `min(p, 1 − p)` (`1 − p` is exact for `p ≥ ½`).
fn std_normal_quantile(p: f64) -> f64 {
    if p.is_nan() {
        return f64::NAN;
    }
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    let lower = |p: f64| {
        let mut z = -std::f64::consts::SQRT_2 * erfc_inv(2.0 * p);
        for _ in 0..2 {
            let density = std_normal_pdf(z);
            if density > 0.0 && z.is_finite() {
                z -= (upper_tail(-z) - p) / density;
            }
        }
        z.min(0.0)
    };
    if p > 0.5 {
        -lower(1.0 - p)
    } else {
        lower(p)
    }
}

/// A normal's truncation window `[α, β]` in standard units, with its probability.
struct Window {
    alpha: f64,
    beta: f64,
    /// The window lies in the upper half (`α > 0`): probabilities are kept as
    /// survival values `1 − Φ`, which do not round to 1 in the tail.
    upper: bool,
    /// `Φ(α)`, or `1 − Φ(α)` on the upper side.
    p_alpha: f64,
    /// `Z = Φ(β) − Φ(α)`.
    mass: f64,
}

impl Window {
    fn new(mean: f64, sd: f64, lo: f64, hi: f64) -> Window {
        let alpha = (lo - mean) / sd;
        let beta = (hi - mean) / sd;
        let upper = alpha > 0.0;
        let (p_alpha, mass) = if upper {
            let p = std_normal_sf(alpha);
            (p, p - std_normal_sf(beta))
        } else {
            let p = std_normal_cdf(alpha);
            (p, std_normal_cdf(beta) - p)
        };
        Window {
            alpha,
            beta,
            upper,
            p_alpha,
            mass,
        }
    }

    /// The standardised value at probability `u` within the window.
    fn quantile(&self, u: f64) -> f64 {
        let z = if self.upper {
            -std_normal_quantile(self.p_alpha - u * self.mass)
        } else {
            std_normal_quantile(self.p_alpha + u * self.mass)
        };
        clamp(z, self.alpha, self.beta)
    }

    /// Standardised mean and variance of the truncated normal: the closed form where
    /// it is well conditioned, quadrature where it is not.
    ///
    /// The closed form's variance is a difference of terms of size up to
    /// `S = 1 + |αφ(α)/Z| + |βφ(β)/Z| + (E Z)²`, each known to about 1e-14 relative
    /// (the accuracy of `Φ`), so it keeps about `14 − log₁₀(S / Var Z)` digits. That
    /// is fine for the windows one meets (about 1e-12 for `[0, ∞)` or `[μ − σ, μ + σ]`)
    /// but not for a window much narrower than its distance from the mean allows,
    /// where `Var Z ≈ w²/12` while `S ≈ 1 + α²`. When `S / Var Z > 10³` both moments
    /// come from [`moments_by_quadrature`](Self::moments_by_quadrature) instead.
    fn moments(&self) -> (f64, f64) {
        let (m, v, scale) = self.moments_closed_form();
        if v > 0.0 && scale < 1e3 * v {
            (m, v)
        } else {
            self.moments_by_quadrature()
        }
    }

    /// `E Z = (φ(α) − φ(β))/Z`, `Var Z = 1 + (αφ(α) − βφ(β))/Z − (E Z)²`, and the
    /// size `S` of the terms the variance is the difference of.
    fn moments_closed_form(&self) -> (f64, f64, f64) {
        let (pa, pb) = (std_normal_pdf(self.alpha), std_normal_pdf(self.beta));
        // α φ(α) → 0 as α → ±∞ (∞ · 0 would be NaN)
        let apa = if self.alpha.is_finite() {
            self.alpha * pa
        } else {
            0.0
        };
        let bpb = if self.beta.is_finite() {
            self.beta * pb
        } else {
            0.0
        };
        let m = (pa - pb) / self.mass;
        let v = 1.0 + (apa - bpb) / self.mass - m * m;
        (m, v, 1.0 + (apa.abs() + bpb.abs()) / self.mass + m * m)
    }

    /// Composite eight-point Gauss–Legendre quadrature of the density on the window,
    /// with the weight `exp(−(z² − p²)/2)` relative to the window's highest point
    /// `p = clamp(0, α, β)`, so nothing underflows in the far tails.
    ///
    /// Where that weight is below `e^-40` (≈ 4e-18) the window is cut, which leaves a
    /// finite interval `[a, b]` however far the window reaches; it is split into
    /// panels of width at most `2/λ`, `λ = max(|a|, |b|) + 1` the largest rate at which
    /// the log-density changes there, so that on each panel the integrand is
    /// `exp` of an argument varying by at most about 2, which the 8-point rule
    /// integrates to about 1e-17 relative. Moments are taken about `p`, the variance
    /// in a second pass, so a narrow window's small variance does not cancel.
    fn moments_by_quadrature(&self) -> (f64, f64) {
        let peak = clamp(0.0, self.alpha, self.beta);
        let reach = (peak * peak + 80.0).sqrt();
        let (a, b) = (self.alpha.max(-reach), self.beta.min(reach));
        let lambda = a.abs().max(b.abs()) + 1.0;
        let panels = ((lambda * (b - a) / 2.0).ceil() as usize).max(1);
        let half = 0.5 * (b - a) / panels as f64;
        let nodes: Vec<(f64, f64)> = (0..panels)
            .flat_map(|k| {
                let centre = a + (2 * k + 1) as f64 * half;
                GAUSS_LEGENDRE_8.iter().map(move |(x, w)| {
                    let z = centre + half * x;
                    (z - peak, w * (-0.5 * (z - peak) * (z + peak)).exp())
                })
            })
            .collect();
        let total: f64 = nodes.iter().map(|(_, w)| w).sum();
        let mt = nodes.iter().map(|(t, w)| t * w).sum::<f64>() / total;
        let var = nodes.iter().map(|(t, w)| (t - mt) * (t - mt) * w).sum::<f64>() / total;
        (peak + mt, var)
    }
}

/// Gauss–Legendre nodes and weights on [−1, 1], eight points (exact for polynomials
/// of degree ≤ 15).
const GAUSS_LEGENDRE_8: [(f64, f64); 8] = [
    (-0.960_289_856_497_536_3, 0.101_228_536_290_376_3),
    (-0.796_666_477_413_626_7, 0.222_381_034_453_374_5),
    (-0.525_532_409_916_329, 0.313_706_645_877_887_3),
    (-0.183_434_642_495_649_8, 0.362_683_783_378_362),
    (0.183_434_642_495_649_8, 0.362_683_783_378_362),
    (0.525_532_409_916_329, 0.313_706_645_877_887_3),
    (0.796_666_477_413_626_7, 0.222_381_034_453_374_5),
    (0.960_289_856_497_536_3, 0.101_228_536_290_376_3),
];

/// How instances are spread over the unit hypercube.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SamplerKind {
    /// Independent uniforms from the counter-based generator.
    Random,
    /// Latin hypercube: one point per stratum `[k/n, (k+1)/n)` in every dimension.
    LatinHypercube,
    /// Sobol' sequence (Joe & Kuo direction numbers) with a random digital shift.
    Sobol,
}

/// A sampler for `dims` dimensions and `n` instances in all (LHS needs n; others ignore it).
#[derive(Clone, Debug)]
pub struct Sampler {
    kind: SamplerKind,
    seed: u32,
    dims: usize,
    n: u64,
    /// Latin hypercube: the bits `k` of the Feistel domain `2^k ≥ n`.
    domain_bits: u32,
    /// Sobol: each dimension's digital-shift key (zero when unscrambled).
    shifts: Vec<u32>,
}

impl Sampler {
    /// A sampler of `kind` keyed by `seed`, for `dims` dimensions and `n` instances.
    ///
    /// Errors: `n == 0`, `dims == 0`, `dims` over [`MAX_DIMS`] (or
    /// [`SOBOL_MAX_DIMS`] for Sobol), and for Sobol `n` over [`SOBOL_MAX_POINTS`].
    pub fn new(kind: SamplerKind, seed: u32, dims: usize, n: u64) -> Result<Sampler, SamplingError> {
        if n == 0 {
            return Err(SamplingError::NoInstances);
        }
        if dims == 0 {
            return Err(SamplingError::NoDimensions);
        }
        let max = if kind == SamplerKind::Sobol {
            SOBOL_MAX_DIMS
        } else {
            MAX_DIMS
        };
        if dims > max {
            return Err(SamplingError::TooManyDimensions { kind, dims, max });
        }
        if kind == SamplerKind::Sobol && n > SOBOL_MAX_POINTS {
            return Err(SamplingError::TooManyInstances { n });
        }
        let shifts = if kind == SamplerKind::Sobol {
            (0..dims as u32)
                .map(|d| hash4(seed, d, SOBOL_SHIFT_STREAM, 0))
                .collect()
        } else {
            Vec::new()
        };
        Ok(Sampler {
            kind,
            seed,
            dims,
            n,
            domain_bits: 64 - (n - 1).leading_zeros(),
            shifts,
        })
    }

    /// The sampler's kind.
    pub fn kind(&self) -> SamplerKind {
        self.kind
    }

    /// The seed it was keyed by.
    pub fn seed(&self) -> u32 {
        self.seed
    }

    /// The dimensions of each point.
    pub fn dims(&self) -> usize {
        self.dims
    }

    /// The instances it was built for.
    pub fn n(&self) -> u64 {
        self.n
    }

    /// The point of instance i in (0,1)^dims — a pure function of (kind, seed, dims, n, i).
    ///
    /// # Panics
    /// Where [`try_point`](Self::try_point) returns an error: `i ≥ n` for a Latin
    /// hypercube, `i ≥ 2^32` for Sobol (random points take any `i`).
    pub fn point(&self, i: u64) -> Vec<f64> {
        self.try_point(i).unwrap_or_else(|e| panic!("{e}"))
    }

    /// [`point`](Self::point), with an index out of range as an error value.
    pub fn try_point(&self, i: u64) -> Result<Vec<f64>, SamplingError> {
        let len = match self.kind {
            SamplerKind::Random => u64::MAX,
            SamplerKind::LatinHypercube => self.n,
            SamplerKind::Sobol => SOBOL_MAX_POINTS,
        };
        if self.kind != SamplerKind::Random && i >= len {
            return Err(SamplingError::InstanceOutOfRange { i, len });
        }
        Ok((0..self.dims).map(|d| self.coordinate(i, d)).collect())
    }

    /// Coordinate `d` of point `i` (index already checked).
    fn coordinate(&self, i: u64, d: usize) -> f64 {
        let (lo, hi) = (i as u32, (i >> 32) as u32);
        match self.kind {
            SamplerKind::Random => uniform(hash4(self.seed, lo, RANDOM_STREAM + d as u32, hi)),
            SamplerKind::LatinHypercube => {
                let v: f64 = uniform(hash4(self.seed, lo, LHS_JITTER_STREAM + d as u32, hi));
                let u = (self.lhs_permute(d as u32, i) as f64 + v) / self.n as f64;
                // exact arithmetic keeps u < 1; rounding could reach 1 for n ≳ 2^30
                u.min(1.0 - f64::EPSILON / 2.0)
            }
            SamplerKind::Sobol => (self.sobol_u32(i, d) as f64 + 0.5) * (1.0 / SOBOL_MAX_POINTS as f64),
        }
    }

    /// `π_d(i)`: the keyed Feistel bijection of `{0, …, 2^k − 1}`, walked until it
    /// falls below `n` (the walk ends: `i < n` lies on the bijection's cycle, which
    /// returns to `i`).
    fn lhs_permute(&self, d: u32, i: u64) -> u64 {
        let mut x = i;
        loop {
            x = self.feistel(d, x);
            if x < self.n {
                return x;
            }
        }
    }

    /// An unbalanced Feistel network on `k` bits: the word is split into a left part
    /// of `k − r` bits and a right part of `r` bits; a round maps `(L, R)` to
    /// `(R, L ⊕ F(R))`, so the parts swap sizes each round. `F` is
    /// `hash4(seed, d, 70 000 + round, R)` cut to the left part's width. Each round is
    /// a bijection (`L = new_right ⊕ F(new_left)`), so the network is one.
    fn feistel(&self, d: u32, x: u64) -> u64 {
        let k = self.domain_bits;
        let mut right_bits = k / 2;
        let mut x = x;
        for round in 0..LHS_ROUNDS {
            let left_bits = k - right_bits;
            let left = x >> right_bits;
            let right = x & low_mask(right_bits);
            let f = hash4(self.seed, d, LHS_ROUND_STREAM + round, right as u32) as u64 & low_mask(left_bits);
            x = (right << left_bits) | (left ^ f);
            right_bits = left_bits;
        }
        x
    }

    /// The 32-bit integer coordinate of Sobol point `i < 2^32` in dimension `d`:
    /// the XOR of the direction numbers over the set bits of the Gray code of `i`,
    /// then the dimension's digital shift.
    fn sobol_u32(&self, i: u64, d: usize) -> u32 {
        sobol_unscrambled(i, d) ^ self.shifts[d]
    }

    /// The unscrambled Sobol sequence (zero shift), to compare with published points.
    #[cfg(test)]
    fn unscrambled_sobol(dims: usize) -> Sampler {
        let mut s = Sampler::new(SamplerKind::Sobol, 0, dims, SOBOL_MAX_POINTS).unwrap();
        s.shifts.iter_mut().for_each(|x| *x = 0);
        s
    }
}

/// The `bits` low bits set (`bits ≤ 32`).
fn low_mask(bits: u32) -> u64 {
    (1u64 << bits) - 1
}

/// The unscrambled 32-bit coordinate of Sobol point `i < 2^32` in dimension `d`
/// (Gray-code order).
fn sobol_unscrambled(i: u64, d: usize) -> u32 {
    let v = &SOBOL_DIRECTIONS[d];
    let mut g = (i ^ (i >> 1)) as u32;
    let mut x = 0;
    while g != 0 {
        x ^= v[g.trailing_zeros() as usize];
        g &= g - 1;
    }
    x
}

/// Sobol' points under Owen's nested uniform scrambling (see the module docs): the
/// design of a variance-based sensitivity analysis ([`crate::analysis::sobol`]).
/// Separate from [`Sampler`], whose `sobol` kind keeps its digital shift, so that a
/// study's instances do not change.
///
/// ```
/// use hexrobust::study::sampling::OwenSobol;
/// let s = OwenSobol::new(7, 3).unwrap();
/// // the first 2^m points put one point in each 1/2^m of every dimension
/// let mut cells: Vec<usize> = (0..8).map(|i| (s.point(i).unwrap()[2] * 8.0) as usize).collect();
/// cells.sort_unstable();
/// assert_eq!(cells, (0..8).collect::<Vec<_>>());
/// ```
#[derive(Clone, Debug)]
pub struct OwenSobol {
    dims: usize,
    /// Per dimension and digit: `hash_prefix(seed, d, 90 000 + level)`, the key of the
    /// flips at that level.
    keys: Vec<[u32; 32]>,
}

impl OwenSobol {
    /// The scrambled sequence keyed by `seed`, in `dims` dimensions (at most
    /// [`SOBOL_MAX_DIMS`]).
    pub fn new(seed: u32, dims: usize) -> Result<OwenSobol, SamplingError> {
        if dims == 0 {
            return Err(SamplingError::NoDimensions);
        }
        if dims > SOBOL_MAX_DIMS {
            return Err(SamplingError::TooManyDimensions {
                kind: SamplerKind::Sobol,
                dims,
                max: SOBOL_MAX_DIMS,
            });
        }
        let keys = (0..dims as u32)
            .map(|d| std::array::from_fn(|level| hash_prefix(seed, d, OWEN_STREAM + level as u32)))
            .collect();
        Ok(OwenSobol { dims, keys })
    }

    /// The dimensions of each point.
    pub fn dims(&self) -> usize {
        self.dims
    }

    /// Point `i` in (0,1)^dims, a pure function of `(seed, dims, i)`; `i` below 2^32.
    pub fn point(&self, i: u64) -> Result<Vec<f64>, SamplingError> {
        if i >= SOBOL_MAX_POINTS {
            return Err(SamplingError::InstanceOutOfRange {
                i,
                len: SOBOL_MAX_POINTS,
            });
        }
        Ok((0..self.dims)
            .map(|d| (self.coordinate_u32(i, d) as f64 + 0.5) * (1.0 / SOBOL_MAX_POINTS as f64))
            .collect())
    }

    /// The scrambled 32-bit integer coordinate of point `i` in dimension `d`.
    fn coordinate_u32(&self, i: u64, d: usize) -> u32 {
        owen_scramble(sobol_unscrambled(i, d), &self.keys[d])
    }
}

/// Owen's nested uniform scramble of a 32-bit coordinate: digit `level` (0 the most
/// significant) is flipped by the top bit of `hash_step(keys[level], prefix)`, where
/// `prefix` is the `level` digits above it. The flip depends on those digits only, so
/// the map permutes each elementary interval's two halves independently of every
/// other interval (a bijection of the 2^32 cells that maps elementary intervals onto
/// elementary intervals).
fn owen_scramble(x: u32, keys: &[u32; 32]) -> u32 {
    let mut out = x;
    for (level, &key) in keys.iter().enumerate() {
        let prefix = x.checked_shr(32 - level as u32).unwrap_or(0);
        let flip = hash_step(key, prefix) >> 31;
        out ^= flip << (31 - level);
    }
    out
}

/// Joe & Kuo's `new-joe-kuo-6.21201`, dimensions 2–161: `(s, a, m_1 … m_s)` with `s`
/// the degree of the primitive polynomial, `a` its inner coefficients `a_1 … a_{s−1}`
/// as a binary number (`a_1` the most significant bit) and `m_k` the initial
/// direction numbers (odd, `< 2^k`; unused entries 0).
const JOE_KUO: [(u32, u32, [u32; 10]); SOBOL_MAX_DIMS - 1] = [
    (1, 0, [1, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
    (2, 1, [1, 3, 0, 0, 0, 0, 0, 0, 0, 0]),
    (3, 1, [1, 3, 1, 0, 0, 0, 0, 0, 0, 0]),
    (3, 2, [1, 1, 1, 0, 0, 0, 0, 0, 0, 0]),
    (4, 1, [1, 1, 3, 3, 0, 0, 0, 0, 0, 0]),
    (4, 4, [1, 3, 5, 13, 0, 0, 0, 0, 0, 0]),
    (5, 2, [1, 1, 5, 5, 17, 0, 0, 0, 0, 0]),
    (5, 4, [1, 1, 5, 5, 5, 0, 0, 0, 0, 0]),
    (5, 7, [1, 1, 7, 11, 19, 0, 0, 0, 0, 0]),
    (5, 11, [1, 1, 5, 1, 1, 0, 0, 0, 0, 0]),
    (5, 13, [1, 1, 1, 3, 11, 0, 0, 0, 0, 0]),
    (5, 14, [1, 3, 5, 5, 31, 0, 0, 0, 0, 0]),
    (6, 1, [1, 3, 3, 9, 7, 49, 0, 0, 0, 0]),
    (6, 13, [1, 1, 1, 15, 21, 21, 0, 0, 0, 0]),
    (6, 16, [1, 3, 1, 13, 27, 49, 0, 0, 0, 0]),
    (6, 19, [1, 1, 1, 15, 7, 5, 0, 0, 0, 0]),
    (6, 22, [1, 3, 1, 15, 13, 25, 0, 0, 0, 0]),
    (6, 25, [1, 1, 5, 5, 19, 61, 0, 0, 0, 0]),
    (7, 1, [1, 3, 7, 11, 23, 15, 103, 0, 0, 0]),
    (7, 4, [1, 3, 7, 13, 13, 15, 69, 0, 0, 0]),
    (7, 7, [1, 1, 3, 13, 7, 35, 63, 0, 0, 0]),
    (7, 8, [1, 3, 5, 9, 1, 25, 53, 0, 0, 0]),
    (7, 14, [1, 3, 1, 13, 9, 35, 107, 0, 0, 0]),
    (7, 19, [1, 3, 1, 5, 27, 61, 31, 0, 0, 0]),
    (7, 21, [1, 1, 5, 11, 19, 41, 61, 0, 0, 0]),
    (7, 28, [1, 3, 5, 3, 3, 13, 69, 0, 0, 0]),
    (7, 31, [1, 1, 7, 13, 1, 19, 1, 0, 0, 0]),
    (7, 32, [1, 3, 7, 5, 13, 19, 59, 0, 0, 0]),
    (7, 37, [1, 1, 3, 9, 25, 29, 41, 0, 0, 0]),
    (7, 41, [1, 3, 5, 13, 23, 1, 55, 0, 0, 0]),
    (7, 42, [1, 3, 7, 3, 13, 59, 17, 0, 0, 0]),
    (7, 50, [1, 3, 1, 3, 5, 53, 69, 0, 0, 0]),
    (7, 55, [1, 1, 5, 5, 23, 33, 13, 0, 0, 0]),
    (7, 56, [1, 1, 7, 7, 1, 61, 123, 0, 0, 0]),
    (7, 59, [1, 1, 7, 9, 13, 61, 49, 0, 0, 0]),
    (7, 62, [1, 3, 3, 5, 3, 55, 33, 0, 0, 0]),
    (8, 14, [1, 3, 1, 15, 31, 13, 49, 245, 0, 0]),
    (8, 21, [1, 3, 5, 15, 31, 59, 63, 97, 0, 0]),
    (8, 22, [1, 3, 1, 11, 11, 11, 77, 249, 0, 0]),
    (8, 38, [1, 3, 1, 11, 27, 43, 71, 9, 0, 0]),
    (8, 47, [1, 1, 7, 15, 21, 11, 81, 45, 0, 0]),
    (8, 49, [1, 3, 7, 3, 25, 31, 65, 79, 0, 0]),
    (8, 50, [1, 3, 1, 1, 19, 11, 3, 205, 0, 0]),
    (8, 52, [1, 1, 5, 9, 19, 21, 29, 157, 0, 0]),
    (8, 56, [1, 3, 7, 11, 1, 33, 89, 185, 0, 0]),
    (8, 67, [1, 3, 3, 3, 15, 9, 79, 71, 0, 0]),
    (8, 70, [1, 3, 7, 11, 15, 39, 119, 27, 0, 0]),
    (8, 84, [1, 1, 3, 1, 11, 31, 97, 225, 0, 0]),
    (8, 97, [1, 1, 1, 3, 23, 43, 57, 177, 0, 0]),
    (8, 103, [1, 3, 7, 7, 17, 17, 37, 71, 0, 0]),
    (8, 115, [1, 3, 1, 5, 27, 63, 123, 213, 0, 0]),
    (8, 122, [1, 1, 3, 5, 11, 43, 53, 133, 0, 0]),
    (9, 8, [1, 3, 5, 5, 29, 17, 47, 173, 479, 0]),
    (9, 13, [1, 3, 3, 11, 3, 1, 109, 9, 69, 0]),
    (9, 16, [1, 1, 1, 5, 17, 39, 23, 5, 343, 0]),
    (9, 22, [1, 3, 1, 5, 25, 15, 31, 103, 499, 0]),
    (9, 25, [1, 1, 1, 11, 11, 17, 63, 105, 183, 0]),
    (9, 44, [1, 1, 5, 11, 9, 29, 97, 231, 363, 0]),
    (9, 47, [1, 1, 5, 15, 19, 45, 41, 7, 383, 0]),
    (9, 52, [1, 3, 7, 7, 31, 19, 83, 137, 221, 0]),
    (9, 55, [1, 1, 1, 3, 23, 15, 111, 223, 83, 0]),
    (9, 59, [1, 1, 5, 13, 31, 15, 55, 25, 161, 0]),
    (9, 62, [1, 1, 3, 13, 25, 47, 39, 87, 257, 0]),
    (9, 67, [1, 1, 1, 11, 21, 53, 125, 249, 293, 0]),
    (9, 74, [1, 1, 7, 11, 11, 7, 57, 79, 323, 0]),
    (9, 81, [1, 1, 5, 5, 17, 13, 81, 3, 131, 0]),
    (9, 82, [1, 1, 7, 13, 23, 7, 65, 251, 475, 0]),
    (9, 87, [1, 3, 5, 1, 9, 43, 3, 149, 11, 0]),
    (9, 91, [1, 1, 3, 13, 31, 13, 13, 255, 487, 0]),
    (9, 94, [1, 3, 3, 1, 5, 63, 89, 91, 127, 0]),
    (9, 103, [1, 1, 3, 3, 1, 19, 123, 127, 237, 0]),
    (9, 104, [1, 1, 5, 7, 23, 31, 37, 243, 289, 0]),
    (9, 109, [1, 1, 5, 11, 17, 53, 117, 183, 491, 0]),
    (9, 122, [1, 1, 1, 5, 1, 13, 13, 209, 345, 0]),
    (9, 124, [1, 1, 3, 15, 1, 57, 115, 7, 33, 0]),
    (9, 137, [1, 3, 1, 11, 7, 43, 81, 207, 175, 0]),
    (9, 138, [1, 3, 1, 1, 15, 27, 63, 255, 49, 0]),
    (9, 143, [1, 3, 5, 3, 27, 61, 105, 171, 305, 0]),
    (9, 145, [1, 1, 5, 3, 1, 3, 57, 249, 149, 0]),
    (9, 152, [1, 1, 3, 5, 5, 57, 15, 13, 159, 0]),
    (9, 157, [1, 1, 1, 11, 7, 11, 105, 141, 225, 0]),
    (9, 167, [1, 3, 3, 5, 27, 59, 121, 101, 271, 0]),
    (9, 173, [1, 3, 5, 9, 11, 49, 51, 59, 115, 0]),
    (9, 176, [1, 1, 7, 1, 23, 45, 125, 71, 419, 0]),
    (9, 181, [1, 1, 3, 5, 23, 5, 105, 109, 75, 0]),
    (9, 182, [1, 1, 7, 15, 7, 11, 67, 121, 453, 0]),
    (9, 185, [1, 3, 7, 3, 9, 13, 31, 27, 449, 0]),
    (9, 191, [1, 3, 1, 15, 19, 39, 39, 89, 15, 0]),
    (9, 194, [1, 1, 1, 1, 1, 33, 73, 145, 379, 0]),
    (9, 199, [1, 3, 1, 15, 15, 43, 29, 13, 483, 0]),
    (9, 218, [1, 1, 7, 3, 19, 27, 85, 131, 431, 0]),
    (9, 220, [1, 3, 3, 3, 5, 35, 23, 195, 349, 0]),
    (9, 227, [1, 3, 3, 7, 9, 27, 39, 59, 297, 0]),
    (9, 229, [1, 1, 3, 9, 11, 17, 13, 241, 157, 0]),
    (9, 230, [1, 3, 7, 15, 25, 57, 33, 189, 213, 0]),
    (9, 234, [1, 1, 7, 1, 9, 55, 73, 83, 217, 0]),
    (9, 236, [1, 3, 3, 13, 19, 27, 23, 113, 249, 0]),
    (9, 241, [1, 3, 5, 3, 23, 43, 3, 253, 479, 0]),
    (9, 244, [1, 1, 5, 5, 11, 5, 45, 117, 217, 0]),
    (9, 253, [1, 3, 3, 7, 29, 37, 33, 123, 147, 0]),
    (10, 4, [1, 3, 1, 15, 5, 5, 37, 227, 223, 459]),
    (10, 13, [1, 1, 7, 5, 5, 39, 63, 255, 135, 487]),
    (10, 19, [1, 3, 1, 7, 9, 7, 87, 249, 217, 599]),
    (10, 22, [1, 1, 3, 13, 9, 47, 7, 225, 363, 247]),
    (10, 50, [1, 3, 7, 13, 19, 13, 9, 67, 9, 737]),
    (10, 55, [1, 3, 5, 5, 19, 59, 7, 41, 319, 677]),
    (10, 64, [1, 1, 5, 3, 31, 63, 15, 43, 207, 789]),
    (10, 69, [1, 1, 7, 9, 13, 39, 3, 47, 497, 169]),
    (10, 98, [1, 3, 1, 7, 21, 17, 97, 19, 415, 905]),
    (10, 107, [1, 3, 7, 1, 3, 31, 71, 111, 165, 127]),
    (10, 115, [1, 1, 5, 11, 1, 61, 83, 119, 203, 847]),
    (10, 121, [1, 3, 3, 13, 9, 61, 19, 97, 47, 35]),
    (10, 127, [1, 1, 7, 7, 15, 29, 63, 95, 417, 469]),
    (10, 134, [1, 3, 1, 9, 25, 9, 71, 57, 213, 385]),
    (10, 140, [1, 3, 5, 13, 31, 47, 101, 57, 39, 341]),
    (10, 145, [1, 1, 3, 3, 31, 57, 125, 173, 365, 551]),
    (10, 152, [1, 3, 7, 1, 13, 57, 67, 157, 451, 707]),
    (10, 158, [1, 1, 1, 7, 21, 13, 105, 89, 429, 965]),
    (10, 161, [1, 1, 5, 9, 17, 51, 45, 119, 157, 141]),
    (10, 171, [1, 3, 7, 7, 13, 45, 91, 9, 129, 741]),
    (10, 181, [1, 3, 7, 1, 23, 57, 67, 141, 151, 571]),
    (10, 194, [1, 1, 3, 11, 17, 47, 93, 107, 375, 157]),
    (10, 199, [1, 3, 3, 5, 11, 21, 43, 51, 169, 915]),
    (10, 203, [1, 1, 5, 3, 15, 55, 101, 67, 455, 625]),
    (10, 208, [1, 3, 5, 9, 1, 23, 29, 47, 345, 595]),
    (10, 227, [1, 3, 7, 7, 5, 49, 29, 155, 323, 589]),
    (10, 242, [1, 3, 3, 7, 5, 41, 127, 61, 261, 717]),
    (10, 251, [1, 3, 7, 7, 17, 23, 117, 67, 129, 1009]),
    (10, 253, [1, 1, 3, 13, 11, 39, 21, 207, 123, 305]),
    (10, 265, [1, 1, 3, 9, 29, 3, 95, 47, 231, 73]),
    (10, 266, [1, 3, 1, 9, 1, 29, 117, 21, 441, 259]),
    (10, 274, [1, 3, 1, 13, 21, 39, 125, 211, 439, 723]),
    (10, 283, [1, 1, 7, 3, 17, 63, 115, 89, 49, 773]),
    (10, 289, [1, 3, 7, 13, 11, 33, 101, 107, 63, 73]),
    (10, 295, [1, 1, 5, 5, 13, 57, 63, 135, 437, 177]),
    (10, 301, [1, 1, 3, 7, 27, 63, 93, 47, 417, 483]),
    (10, 316, [1, 1, 3, 1, 23, 29, 1, 191, 49, 23]),
    (10, 319, [1, 1, 3, 15, 25, 55, 9, 101, 219, 607]),
    (10, 324, [1, 3, 1, 7, 7, 19, 51, 251, 393, 307]),
    (10, 346, [1, 3, 3, 3, 25, 55, 17, 75, 337, 3]),
    (10, 352, [1, 1, 1, 13, 25, 17, 65, 45, 479, 413]),
    (10, 361, [1, 1, 7, 7, 27, 49, 99, 161, 213, 727]),
    (10, 367, [1, 3, 5, 1, 23, 5, 43, 41, 251, 857]),
    (10, 382, [1, 3, 3, 7, 11, 61, 39, 87, 383, 835]),
    (10, 395, [1, 1, 3, 15, 13, 7, 29, 7, 505, 923]),
    (10, 398, [1, 3, 7, 1, 5, 31, 47, 157, 445, 501]),
    (10, 400, [1, 1, 3, 7, 1, 43, 9, 147, 115, 605]),
    (10, 412, [1, 3, 3, 13, 5, 1, 119, 211, 455, 1001]),
    (10, 419, [1, 1, 3, 5, 13, 19, 3, 243, 75, 843]),
    (10, 422, [1, 3, 7, 7, 1, 19, 91, 249, 357, 589]),
    (10, 426, [1, 1, 1, 9, 1, 25, 109, 197, 279, 411]),
    (10, 428, [1, 3, 1, 15, 23, 57, 59, 135, 191, 75]),
    (10, 433, [1, 1, 5, 15, 29, 21, 39, 253, 383, 349]),
    (10, 446, [1, 3, 3, 5, 19, 45, 61, 151, 199, 981]),
    (10, 454, [1, 3, 5, 13, 9, 61, 107, 141, 141, 1]),
    (10, 457, [1, 3, 1, 11, 27, 25, 85, 105, 309, 979]),
    (10, 472, [1, 3, 3, 11, 19, 7, 115, 223, 349, 43]),
    (10, 493, [1, 1, 7, 9, 21, 39, 123, 21, 275, 927]),
    (10, 505, [1, 1, 7, 13, 15, 41, 47, 243, 303, 437]),
    (10, 508, [1, 1, 1, 7, 7, 3, 15, 99, 409, 719]),
];

/// The 32 direction numbers `v_{d,k}` of each dimension, as 32-bit integers
/// (`v_{d,k} / 2^32` is the direction number), built at compile time.
static SOBOL_DIRECTIONS: [[u32; 32]; SOBOL_MAX_DIMS] = sobol_directions();

/// Dimension 1: `v_k = 2^{31−k}`. Dimension `d ≥ 2`: `v_k = m_{k+1} 2^{31−k}` for
/// `k < s`, then the recurrence of the module docs.
const fn sobol_directions() -> [[u32; 32]; SOBOL_MAX_DIMS] {
    let mut v = [[0u32; 32]; SOBOL_MAX_DIMS];
    let mut k = 0;
    while k < 32 {
        v[0][k] = 1 << (31 - k);
        k += 1;
    }
    let mut d = 1;
    while d < SOBOL_MAX_DIMS {
        let (s, a, m) = JOE_KUO[d - 1];
        let s = s as usize;
        let mut k = 0;
        while k < 32 {
            v[d][k] = if k < s {
                m[k] << (31 - k)
            } else {
                let mut x = v[d][k - s] ^ (v[d][k - s] >> s);
                let mut j = 1;
                while j < s {
                    if (a >> (s - 1 - j)) & 1 == 1 {
                        x ^= v[d][k - j];
                    }
                    j += 1;
                }
                x
            };
            k += 1;
        }
        d += 1;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    // ---------------------------------------------------------------- distributions

    fn truncated(mean: f64, sd: f64, lo: f64, hi: f64) -> Distribution {
        Distribution::Normal {
            mean,
            sd,
            truncate: Some([lo, hi]),
        }
    }

    /// Mean and variance of `quantile(u)` over the midpoint grid `u = (k + ½)/K`:
    /// the midpoint rule for `E X = ∫₀¹ F⁻¹(u) du` and `E X² = ∫₀¹ F⁻¹(u)² du`.
    fn grid_moments(dist: &Distribution, k: usize) -> (f64, f64) {
        let xs: Vec<f64> = (0..k)
            .map(|j| dist.quantile((j as f64 + 0.5) / k as f64))
            .collect();
        let m = xs.iter().sum::<f64>() / k as f64;
        // two passes: a narrow window's variance is far below m²
        (m, xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / k as f64)
    }

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    /// Mean and variance of a normal(μ, σ) truncated to `[a, b]` by Simpson's rule on
    /// its density, independently of the closed forms and the quadrature: an infinite
    /// end is cut 14 σ beyond the window's highest point (density below 1e-42 of it),
    /// moments are taken about that point.
    fn simpson_moments(mean: f64, sd: f64, a: f64, b: f64) -> (f64, f64) {
        let peak = clamp(mean, a, b);
        let a = a.max(peak - 14.0 * sd);
        let b = b.min(peak + 14.0 * sd);
        let n = 200_000;
        let h = (b - a) / n as f64;
        let (mut z, mut s1, mut s2) = (0.0, 0.0, 0.0);
        for j in 0..=n {
            let x = a + j as f64 * h;
            let w = if j == 0 || j == n {
                1.0
            } else if j % 2 == 1 {
                4.0
            } else {
                2.0
            };
            let (t, r) = ((x - peak) / sd, (peak - mean) / sd);
            // exp(−((x−μ)² − (peak−μ)²)/(2σ²)), relative to the peak
            let p = w * (-0.5 * t * (t + 2.0 * r)).exp();
            let t = x - peak;
            z += p;
            s1 += p * t;
            s2 += p * t * t;
        }
        let mt = s1 / z;
        (peak + mt, s2 / z - mt * mt)
    }

    #[test]
    fn normal_cdf_and_quantile_match_reference_values() {
        // mpmath at 30 digits
        for (z, cdf) in [
            (1.0, 0.841_344_746_068_542_9),
            (-3.0, 1.349_898_031_630_094_5e-3),
            (0.0, 0.5),
        ] {
            assert!(
                rel(std_normal_cdf(z), cdf) < 1e-14,
                "Φ({z}) = {}",
                std_normal_cdf(z)
            );
        }
        for (z, sf) in [
            (4.5, 3.397_673_124_730_060_4e-6),
            (8.0, 6.220_960_574_271_784e-16),
            (37.0, 5.725_571_222_524_577e-300),
        ] {
            assert!(
                rel(std_normal_sf(z), sf) < 1e-12,
                "1 − Φ({z}) = {}",
                std_normal_sf(z)
            );
        }
        for (p, z) in [
            (0.975, 1.959_963_984_540_054_2),
            (1e-10, -6.361_340_902_404_056),
            (1e-300, -37.047_096_299_361_2),
            (0.5, 0.0),
        ] {
            let q = std_normal_quantile(p);
            assert!(
                (q - z).abs() <= 1e-14 * z.abs().max(1.0),
                "Φ⁻¹({p}) = {q}, not {z}"
            );
        }
        for j in 1..1000 {
            let p = j as f64 / 1000.0;
            let q = std_normal_quantile(p);
            // Φ itself is good to a few 1e-15, with noise of ~1e-14 near z = ±1.4
            assert!(rel(std_normal_cdf(q), p) < 5e-14, "Φ(Φ⁻¹({p}))");
        }
    }

    #[test]
    fn uniform_closed_forms_and_quantile_grid() {
        let d = Distribution::Uniform { lo: 2.0, hi: 5.0 };
        d.validate().unwrap();
        assert_eq!((d.mean(), d.variance()), (3.5, 0.75));
        assert_eq!(d.support(), (2.0, 5.0));
        assert_eq!(d.quantile(0.25), 2.75);
        let (m, v) = grid_moments(&d, 100_000);
        // midpoint rule: exact for the mean, O(1/K²) for E X²
        assert!(rel(m, d.mean()) < 1e-12, "{m}");
        assert!(rel(v, d.variance()) < 1e-8, "{v}");
    }

    #[test]
    fn log_uniform_closed_forms_and_quantile_grid() {
        // lo = 1, hi = e: mean e − 1, E X² = (e² − 1)/2
        let e = std::f64::consts::E;
        let d = Distribution::LogUniform { lo: 1.0, hi: e };
        d.validate().unwrap();
        assert!((d.mean() - (e - 1.0)).abs() < 1e-14);
        assert!((d.variance() - ((e * e - 1.0) / 2.0 - (e - 1.0) * (e - 1.0))).abs() < 1e-14);
        assert!((d.variance() - 0.242_035_607_452_765_4).abs() < 1e-14);
        assert!((d.quantile(0.5) - e.sqrt()).abs() < 1e-14);
        for d in [
            Distribution::LogUniform { lo: 1.0, hi: e },
            Distribution::LogUniform { lo: 1e-3, hi: 10.0 },
            Distribution::LogUniform { lo: 0.8, hi: 1.25 },
        ] {
            let Distribution::LogUniform { lo, hi } = d else {
                unreachable!()
            };
            assert!(rel(d.mean(), (hi - lo) / (hi / lo).ln()) < 1e-15);
            let (m, v) = grid_moments(&d, 100_000);
            assert!(rel(m, d.mean()) < 1e-6, "{d:?}: {m} vs {}", d.mean());
            assert!(rel(v, d.variance()) < 1e-6, "{d:?}: {v} vs {}", d.variance());
            assert_eq!(d.support(), (lo, hi));
            assert_eq!(d.quantile(0.0), lo);
            assert_eq!(d.quantile(1.0), hi);
        }
    }

    #[test]
    fn normal_quantile_grid_matches_mean_and_variance() {
        let d = Distribution::Normal {
            mean: 3.0,
            sd: 0.5,
            truncate: None,
        };
        d.validate().unwrap();
        assert_eq!((d.mean(), d.variance()), (3.0, 0.25));
        assert_eq!(d.support(), (f64::NEG_INFINITY, f64::INFINITY));
        // known quantiles: Φ⁻¹(0.975) = 1.959963985
        assert!((d.quantile(0.5) - 3.0).abs() < 1e-15);
        assert!((d.quantile(0.975) - (3.0 + 0.5 * 1.959_963_985)).abs() < 1e-9);
        let (m, v) = grid_moments(&d, 200_000);
        // the grid misses the tails beyond u = 1/(2K): about 1e-5 of the variance
        assert!(rel(m, 3.0) < 1e-12, "{m}");
        assert!(rel(v, 0.25) < 1e-4, "{v}");
    }

    #[test]
    fn truncated_normal_known_values() {
        // half-normal: mean √(2/π), variance 1 − 2/π
        let half = truncated(0.0, 1.0, 0.0, f64::INFINITY);
        let pi = std::f64::consts::PI;
        assert!((half.mean() - (2.0 / pi).sqrt()).abs() < 1e-14);
        assert!((half.variance() - (1.0 - 2.0 / pi)).abs() < 1e-14);
        // [−1, 1]: variance 1 − 2φ(1)/(Φ(1) − Φ(−1)) = 0.29112509477279321 (mpmath)
        let sym = truncated(0.0, 1.0, -1.0, 1.0);
        assert!(sym.mean().abs() < 1e-15);
        assert!(
            (sym.variance() - 0.291_125_094_772_793_2).abs() < 1e-14,
            "{}",
            sym.variance()
        );
        // shifted and scaled: the moments follow μ + σ Z
        let d = truncated(10.0, 2.0, 10.0, f64::INFINITY);
        assert!((d.mean() - (10.0 + 2.0 * (2.0 / pi).sqrt())).abs() < 1e-13);
        assert!((d.variance() - 4.0 * (1.0 - 2.0 / pi)).abs() < 1e-13);
    }

    const WINDOWS: [(f64, f64, f64, f64); 13] = [
        (1.0, 2.0, -1.0, 4.0),
        (1.0, 2.0, 1.0, f64::INFINITY),
        (1.0, 2.0, f64::NEG_INFINITY, 0.0),
        (1.0, 2.0, 5.0, 9.0),     // upper tail, α = 2
        (1.0, 2.0, 10.0, 12.0),   // far upper tail, α = 4.5
        (1.0, 2.0, -15.0, -11.0), // far lower tail, β = −6
        (0.0, 1.0, -3.0, 3.5),    // nearly untruncated
        (0.0, 1.0, 5.0, f64::INFINITY),
        (0.0, 1.0, 20.0, f64::INFINITY),
        (0.0, 1.0, 37.0, 38.0), // about the last window that holds a normal f64 of mass
        (0.0, 1.0, 3.0, 3.01),  // narrow in the tail
        (0.0, 1.0, 1.2, 1.200_05), // narrower
        (5.0, 1.0, 4.9995, 5.0005), // narrow about the mean
    ];

    #[test]
    fn truncated_normal_closed_forms_match_numeric_integration() {
        for (mean, sd, lo, hi) in WINDOWS {
            let d = truncated(mean, sd, lo, hi);
            d.validate().unwrap();
            let (m, v) = simpson_moments(mean, sd, lo, hi);
            assert!(rel(d.mean(), m) < 1e-10, "{d:?}: mean {} vs {m}", d.mean());
            assert!(
                rel(d.variance(), v) < 1e-8,
                "{d:?}: variance {} vs {v}",
                d.variance()
            );
            assert_eq!(d.support(), (lo, hi));
        }
    }

    #[test]
    fn truncated_normal_quantile_grid_matches_mean_and_variance() {
        for (mean, sd, lo, hi) in WINDOWS {
            let d = truncated(mean, sd, lo, hi);
            let (m, v) = grid_moments(&d, 200_000);
            assert!(rel(m, d.mean()) < 1e-6, "{d:?}: {m} vs {}", d.mean());
            assert!(rel(v, d.variance()) < 1e-4, "{d:?}: {v} vs {}", d.variance());
        }
    }

    #[test]
    fn hard_windows_match_high_precision_values() {
        // mpmath, 50 digits: standardised mean and variance
        for (lo, hi, m, v) in [
            (3.0, 3.01, 3.004_974_958_793_672, 8.332_929_321_611_67e-6),
            (
                20.0,
                f64::INFINITY,
                20.049_753_068_527_85,
                2.463_261_615_052_163_6e-3,
            ),
            (37.0, 38.0, 37.026_987_686_126_99, 7.272_780_988_774_63e-4),
            (
                5.0,
                f64::INFINITY,
                5.186_503_967_125_842,
                3.269_643_461_711_222_5e-2,
            ),
        ] {
            let d = truncated(0.0, 1.0, lo, hi);
            assert!(rel(d.mean(), m) < 1e-14, "[{lo}, {hi}]: mean {} vs {m}", d.mean());
            assert!(
                rel(d.variance(), v) < 1e-12,
                "[{lo}, {hi}]: variance {} vs {v}",
                d.variance()
            );
        }
    }

    #[test]
    fn quadrature_agrees_with_the_closed_form_where_that_is_well_conditioned() {
        for (lo, hi) in [
            (-1.0, 1.0),
            (0.0, f64::INFINITY),
            (f64::NEG_INFINITY, 0.5),
            (-2.0, -1.0),
            (1.0, 4.0),
            (-3.0, 3.5),
            (f64::NEG_INFINITY, f64::INFINITY),
        ] {
            let w = Window::new(0.0, 1.0, lo, hi);
            let (m1, v1, scale) = w.moments_closed_form();
            assert!(scale < 1e3 * v1, "[{lo}, {hi}] is meant to be well conditioned");
            let (m2, v2) = w.moments_by_quadrature();
            assert!(
                (m2 - m1).abs() < 1e-13 * m1.abs().max(1.0),
                "[{lo}, {hi}]: mean {m2} vs {m1}"
            );
            assert!(rel(v2, v1) < 1e-12, "[{lo}, {hi}]: variance {v2} vs {v1}");
        }
        // and where it is not, the switch takes the quadrature
        for (lo, hi) in [(3.0, 3.01), (20.0, f64::INFINITY), (-0.000_5, 0.000_5)] {
            let (_, v, scale) = Window::new(0.0, 1.0, lo, hi).moments_closed_form();
            assert!(scale >= 1e3 * v, "[{lo}, {hi}]");
        }
        // Gauss–Legendre: weights sum to 2, x¹⁴ integrates to 2/15
        let s0: f64 = GAUSS_LEGENDRE_8.iter().map(|(_, w)| w).sum();
        let s14: f64 = GAUSS_LEGENDRE_8.iter().map(|(x, w)| w * x.powi(14)).sum();
        assert!(
            (s0 - 2.0).abs() < 1e-15 && (s14 - 2.0 / 15.0).abs() < 1e-15,
            "{s0} {s14}"
        );
    }

    #[test]
    fn truncated_normal_never_leaves_its_interval() {
        let mut us: Vec<f64> = (0..10_000).map(|i| uniform::<f64>(hash4(3, i, 7, 0))).collect();
        us.extend([
            0.0,
            1e-300,
            1e-17,
            2.0f64.powi(-24),
            0.5,
            1.0 - 2.0f64.powi(-24),
            1.0 - 1e-16,
            1.0,
        ]);
        for (mean, sd, lo, hi) in WINDOWS
            .into_iter()
            .chain([(0.0, 1.0, 8.0, 8.0001), (0.0, 1.0, -37.5, -37.0)])
        {
            let d = truncated(mean, sd, lo, hi);
            d.validate().unwrap();
            for &u in &us {
                let x = d.quantile(u);
                assert!(x >= lo && x <= hi, "{d:?}: quantile({u}) = {x}");
            }
            // non-decreasing in u
            let xs: Vec<f64> = (0..=1000).map(|j| d.quantile(j as f64 / 1000.0)).collect();
            assert!(xs.windows(2).all(|p| p[0] <= p[1]), "{d:?}");
        }
    }

    #[test]
    fn invalid_distributions_are_refused() {
        let inf = f64::INFINITY;
        for d in [
            Distribution::Uniform { lo: 2.0, hi: 1.0 },
            Distribution::Uniform { lo: 0.0, hi: inf },
            Distribution::Uniform {
                lo: f64::NAN,
                hi: 1.0,
            },
            Distribution::LogUniform { lo: 0.0, hi: 1.0 },
            Distribution::LogUniform { lo: 1.0, hi: 1.0 },
            Distribution::LogUniform { lo: -1.0, hi: 1.0 },
            Distribution::Normal {
                mean: 0.0,
                sd: 0.0,
                truncate: None,
            },
            Distribution::Normal {
                mean: 0.0,
                sd: -1.0,
                truncate: None,
            },
            Distribution::Normal {
                mean: inf,
                sd: 1.0,
                truncate: None,
            },
            truncated(0.0, 1.0, 1.0, 1.0),
            truncated(0.0, 1.0, 1.0, f64::NAN),
            truncated(0.0, 1.0, 40.0, 50.0), // probability below the smallest normal f64
        ] {
            assert!(
                matches!(d.validate(), Err(SamplingError::InvalidDistribution(_))),
                "{d:?}"
            );
        }
        Distribution::Uniform { lo: 1.0, hi: 1.0 }.validate().unwrap();
        truncated(0.0, 1.0, f64::NEG_INFINITY, inf).validate().unwrap();
    }

    // ---------------------------------------------------------------- samplers

    const KINDS: [SamplerKind; 3] = [
        SamplerKind::Random,
        SamplerKind::LatinHypercube,
        SamplerKind::Sobol,
    ];

    /// Per-dimension mean and variance of the first `n` points.
    fn point_moments(s: &Sampler, n: u64) -> Vec<(f64, f64)> {
        let mut sums = vec![(0.0, 0.0); s.dims()];
        for i in 0..n {
            for (d, u) in s.point(i).into_iter().enumerate() {
                assert!(u > 0.0 && u < 1.0, "{:?} point {i} dim {d}: {u}", s.kind());
                sums[d].0 += u;
                sums[d].1 += u * u;
            }
        }
        let nf = n as f64;
        sums.into_iter()
            .map(|(s1, s2)| (s1 / nf, s2 / nf - (s1 / nf) * (s1 / nf)))
            .collect()
    }

    #[test]
    fn every_sampler_has_uniform_moments_in_the_open_cube() {
        let n = 10_000u64;
        let nf = n as f64;
        for kind in KINDS {
            let s = Sampler::new(kind, 2024, 5, n).unwrap();
            // Tolerances:
            // random: 4 standard errors, σ(mean) = √(1/12)/√n = 2.9e-3 and
            //   σ(var) = √((1/80 − 1/144)/n) = 7.45e-4;
            // LHS: deterministic bounds, one point per stratum of width 1/n:
            //   |mean − ½| ≤ 1/(2n), |E u² − ⅓| ≤ 1/(2n) + O(1/n²), so |var − 1/12| ≤ 1/n;
            // Sobol, n = 10 000: the first n points are popcount(n) = 5 blocks that are
            //   each a (0,k,1)-net, so n·D*_n < 5, and by Koksma–Hlawka (V(u) = V(u²) = 1)
            //   |mean − ½| < 5/n, |var − 1/12| < 10/n + (5/n)².
            let (tm, tv) = match kind {
                SamplerKind::Random => (
                    4.0 * (1.0f64 / 12.0).sqrt() / nf.sqrt(),
                    4.0 * 7.45e-2 / nf.sqrt(),
                ),
                SamplerKind::LatinHypercube => (0.5 / nf, 1.0 / nf + 2.0 / (nf * nf)),
                SamplerKind::Sobol => (5.0 / nf, 10.0 / nf + 25.0 / (nf * nf)),
            };
            for (d, (m, v)) in point_moments(&s, n).into_iter().enumerate() {
                assert!((m - 0.5).abs() < tm, "{kind:?} dim {d}: mean {m}, tolerance {tm}");
                assert!(
                    (v - 1.0 / 12.0).abs() < tv,
                    "{kind:?} dim {d}: variance {v}, tolerance {tv}"
                );
            }
        }
    }

    #[test]
    fn sobol_power_of_two_prefix_has_net_tight_moments() {
        // 2^13 points: each dimension is a (0,13,1)-net, one point per 1/n cell, so the
        // same bounds as a Latin hypercube hold
        let n = 1u64 << 13;
        let nf = n as f64;
        let s = Sampler::new(SamplerKind::Sobol, 99, SOBOL_MAX_DIMS, n).unwrap();
        for (d, (m, v)) in point_moments(&s, n).into_iter().enumerate() {
            assert!((m - 0.5).abs() < 0.5 / nf, "dim {d}: mean {m}");
            assert!(
                (v - 1.0 / 12.0).abs() < 1.0 / nf + 2.0 / (nf * nf),
                "dim {d}: variance {v}"
            );
        }
    }

    #[test]
    fn points_are_pure_functions_of_seed_and_index() {
        for kind in KINDS {
            let n = 3_000u64;
            let s = Sampler::new(kind, 77, 5, n).unwrap();
            let forward: Vec<Vec<f64>> = (0..n).map(|i| s.point(i)).collect();
            // a sampler built anew, asked in reverse order
            let t = Sampler::new(kind, 77, 5, n).unwrap();
            for i in (0..n).rev() {
                assert_eq!(t.point(i), forward[i as usize], "{kind:?} {i}");
            }
            // two shards on two threads, interleaved indices
            let shards: Vec<Vec<(u64, Vec<f64>)>> = std::thread::scope(|scope| {
                let handles: Vec<_> = (0..2u64)
                    .map(|shard| {
                        scope.spawn(move || {
                            let s = Sampler::new(kind, 77, 5, n).unwrap();
                            (shard..n).step_by(2).map(|i| (i, s.point(i))).collect()
                        })
                    })
                    .collect();
                handles.into_iter().map(|h| h.join().unwrap()).collect()
            });
            for (i, p) in shards.into_iter().flatten() {
                assert_eq!(p, forward[i as usize], "{kind:?} {i}");
            }
        }
    }

    #[test]
    fn different_seeds_give_different_points() {
        for kind in KINDS {
            let a = Sampler::new(kind, 1, 5, 1000).unwrap();
            let b = Sampler::new(kind, 2, 5, 1000).unwrap();
            let same = (0..1000)
                .map(|i| a.point(i).iter().zip(b.point(i)).filter(|(x, y)| *x == y).count())
                .sum::<usize>();
            assert_eq!(same, 0, "{kind:?}");
        }
    }

    #[test]
    fn random_points_follow_the_documented_formula() {
        let s = Sampler::new(SamplerKind::Random, 5, 3, 1).unwrap();
        for i in [0u64, 1, 12_345, (7 << 32) + 3] {
            let p = s.point(i);
            for (d, &u) in p.iter().enumerate() {
                let h = hash4(5, i as u32, 50_000 + d as u32, (i >> 32) as u32);
                assert_eq!(u, uniform::<f64>(h));
            }
        }
    }

    #[test]
    fn latin_hypercube_has_one_point_per_stratum() {
        for n in [1u64, 2, 3, 7, 64, 100, 1000, 4097, 10_000] {
            let s = Sampler::new(SamplerKind::LatinHypercube, 11, 5, n).unwrap();
            let mut seen = vec![vec![false; n as usize]; 5];
            for i in 0..n {
                for (d, u) in s.point(i).into_iter().enumerate() {
                    assert!(u > 0.0 && u < 1.0);
                    let k = (u * n as f64) as usize;
                    assert!(!seen[d][k], "n = {n}: stratum {k} of dim {d} hit twice");
                    seen[d][k] = true;
                }
            }
            assert!(seen.iter().all(|dim| dim.iter().all(|&b| b)), "n = {n}");
        }
    }

    #[test]
    fn latin_hypercube_permutations_are_scrambled_and_differ() {
        let n = 1000u64;
        let s = Sampler::new(SamplerKind::LatinHypercube, 11, 3, n).unwrap();
        let t = Sampler::new(SamplerKind::LatinHypercube, 12, 3, n).unwrap();
        let perm = |s: &Sampler, d: u32| (0..n).map(|i| s.lhs_permute(d, i)).collect::<Vec<_>>();
        let (p0, p1, q0) = (perm(&s, 0), perm(&s, 1), perm(&t, 0));
        // a random permutation has on average one fixed point and one agreement with
        // another; allow a handful
        let agree = |a: &[u64], b: &[u64]| a.iter().zip(b).filter(|(x, y)| x == y).count();
        let identity: Vec<u64> = (0..n).collect();
        assert!(agree(&p0, &identity) < 8);
        assert!(agree(&p0, &p1) < 8);
        assert!(agree(&p0, &q0) < 8);
        // the rank correlation between two dimensions is small (σ ≈ 1/√n ≈ 0.03)
        let rho = {
            let m = (n - 1) as f64 / 2.0;
            let cov: f64 = p0
                .iter()
                .zip(&p1)
                .map(|(&a, &b)| (a as f64 - m) * (b as f64 - m))
                .sum();
            cov / p0.iter().map(|&a| (a as f64 - m).powi(2)).sum::<f64>()
        };
        assert!(rho.abs() < 0.13, "{rho}");
    }

    #[test]
    fn sobol_first_points_match_the_published_sequence() {
        // scipy.stats.qmc.Sobol(d=3, scramble=False).random(8)
        let expect = [
            [0.0, 0.0, 0.0],
            [0.5, 0.5, 0.5],
            [0.75, 0.25, 0.25],
            [0.25, 0.75, 0.75],
            [0.375, 0.375, 0.625],
            [0.875, 0.875, 0.125],
            [0.625, 0.125, 0.875],
            [0.125, 0.625, 0.375],
        ];
        let s = Sampler::unscrambled_sobol(3);
        let half = 0.5 / SOBOL_MAX_POINTS as f64;
        for (i, row) in expect.iter().enumerate() {
            let p = s.point(i as u64);
            for d in 0..3 {
                assert_eq!(
                    s.sobol_u32(i as u64, d) as f64,
                    row[d] * SOBOL_MAX_POINTS as f64,
                    "{i} {d}"
                );
                assert_eq!(p[d], row[d] + half, "{i} {d}");
            }
        }
        // scipy, 32 bits, dims 1–8, points 1000 and 777 777 (as integers · 2^32)
        let s = Sampler::unscrambled_sobol(8);
        let at_1000: [u32; 8] = [
            943718400, 415236096, 2227175424, 2906652672, 1203765248, 3896508416, 197132288, 3862953984,
        ];
        let at_777777: [u32; 8] = [
            2492231680, 3905196032, 1933848576, 1878020096, 2530390016, 2892763136, 1893314560, 593588224,
        ];
        for d in 0..8 {
            assert_eq!(s.sobol_u32(1000, d), at_1000[d], "dim {}", d + 1);
            assert_eq!(s.sobol_u32(777_777, d), at_777777[d], "dim {}", d + 1);
        }
        // scipy, dims 65–72 and 153–161 of point 1000: the extended table
        let s = Sampler::unscrambled_sobol(SOBOL_MAX_DIMS);
        let dims_65: [u32; 8] = [
            557842432, 2134900736, 2403336192, 255852544, 826277888, 3678404608, 658505728, 1094713344,
        ];
        let dims_153: [u32; 9] = [
            2059403264, 4013948928, 1564475392, 943718400, 3166699520, 1119879168, 1069547520, 624951296,
            3686793216,
        ];
        for (k, &x) in dims_65.iter().enumerate() {
            assert_eq!(s.sobol_u32(1000, 64 + k), x, "dim {}", 65 + k);
        }
        for (k, &x) in dims_153.iter().enumerate() {
            assert_eq!(s.sobol_u32(1000, 152 + k), x, "dim {}", 153 + k);
        }
    }

    #[test]
    fn sobol_direction_numbers_match_scipy() {
        // Σ_k (k+1) v_{d,k} of scipy 1.17's `Sobol(d=161, bits=32)._sv` (Joe & Kuo's
        // new-joe-kuo-6.21201; dimensions 38–128 of the table also agree with a second,
        // independently transcribed copy); any single wrong direction number changes
        // the sum
        const FINGERPRINT: [u64; SOBOL_MAX_DIMS] = [
            8589934558,
            1675475290854,
            1349132030306,
            1203066856910,
            1222407654886,
            1229658884746,
            1172897464938,
            1294436938110,
            1181934353214,
            1162876464894,
            1350536366342,
            1281087967862,
            1166351509942,
            964938349966,
            1143265548230,
            1205744335242,
            1105482918426,
            1078517764970,
            1095802106754,
            1216847123778,
            801139392514,
            929185403930,
            1171239884230,
            1307562066830,
            1271036498126,
            1119048788374,
            1169664106246,
            1062156934930,
            1134785481634,
            1038523174970,
            1069896906150,
            1127617096930,
            1248510205678,
            1200866456886,
            1287120771442,
            996113706290,
            1060059994666,
            1274789476526,
            1247708261106,
            1055146262326,
            1007306203594,
            1125016640902,
            1233440921334,
            1142996575314,
            1262936267102,
            1026637294006,
            1202253882198,
            1087838547790,
            1223337753810,
            1299622413498,
            1039326517722,
            1045468006078,
            1063129152050,
            1177956764934,
            907731894794,
            1188446012982,
            1261125706630,
            1471491010346,
            1298211704762,
            942999269234,
            1166045950466,
            1043220837098,
            1381716660246,
            973040799462,
            1096003759170,
            1255347540306,
            1059341116830,
            1274329305918,
            1175246206166,
            1028775627614,
            1170470743910,
            1135827127218,
            1092198418282,
            1297395829810,
            1279320947310,
            1154062031978,
            1123113756606,
            1176424669898,
            1026556681182,
            1201122944238,
            1403019768618,
            996323334414,
            999555265802,
            1087946046682,
            1228651625986,
            1225392783514,
            1191410164670,
            1187081460758,
            1273560165478,
            955903010738,
            910727711182,
            1076611480190,
            1044973834862,
            1103945616726,
            1071526367178,
            1084870826294,
            1057558730474,
            1211167767234,
            1242764906294,
            1273628471738,
            1007154605302,
            1043516414462,
            1196952548446,
            1213149159342,
            1102744184254,
            1184616578430,
            893512315982,
            1173554929278,
            1199699832302,
            1101123105790,
            1000010733438,
            1213535427822,
            966223623758,
            1107855678894,
            1270334757302,
            1095056528598,
            1397487591686,
            1256981409894,
            1035880736662,
            1133144673142,
            1304414079926,
            1240963618182,
            1010427584070,
            1020987939062,
            1160254965158,
            981423231478,
            1201478384358,
            1109659385574,
            1260033059622,
            1143150711686,
            1192083870418,
            1303845193770,
            1109160129706,
            1113438001410,
            1421417384562,
            979444852178,
            1218302724810,
            852506358490,
            1326027476890,
            1188791717242,
            1051035555002,
            945196982546,
            1381686776746,
            977680256770,
            1215302393402,
            1241326020322,
            1139474536394,
            840542331482,
            972061756074,
            1242889291858,
            999607091018,
            1169687132338,
            1207507803634,
            966053105178,
            1137107922618,
            1215376492458,
            1188282230226,
            1320992875346,
            1265292742770,
            1184387592234,
            1241355870530,
        ];
        for d in 0..SOBOL_MAX_DIMS {
            let fp: u64 = SOBOL_DIRECTIONS[d]
                .iter()
                .enumerate()
                .map(|(k, &v)| (k as u64 + 1) * v as u64)
                .sum();
            assert_eq!(fp, FINGERPRINT[d], "dimension {}", d + 1);
        }
    }

    /// `x^k mod p` over GF(2) returns to 1 first at `k = 2^s − 1`.
    fn is_primitive(s: u32, a: u32) -> bool {
        // p(x) = x^s + a_1 x^{s−1} + … + a_{s−1} x + 1
        let p = (1u32 << s) | (a << 1) | 1;
        let order = (1u32 << s) - 1;
        let mut x = 1u32;
        for k in 1..=order {
            x <<= 1;
            if x & (1 << s) != 0 {
                x ^= p;
            }
            if x == 1 {
                return k == order;
            }
        }
        false
    }

    #[test]
    fn sobol_table_is_well_formed() {
        // degrees 1–10 complete, in order of a, with the number of primitive
        // polynomials φ(2^s − 1)/s of each degree
        let mut per_degree = [0usize; 11];
        let mut last = (0, 0);
        for (row, &(s, a, m)) in JOE_KUO.iter().enumerate() {
            assert!(is_primitive(s, a), "dimension {}: s = {s}, a = {a}", row + 2);
            assert!(a < 1 << (s - 1), "dimension {}", row + 2);
            assert!((s, a) > last, "dimension {}", row + 2);
            last = (s, a);
            per_degree[s as usize] += 1;
            for k in 0..10 {
                if k < s as usize {
                    assert!(
                        m[k] % 2 == 1 && m[k] < 1 << (k + 1),
                        "dimension {} m_{}",
                        row + 2,
                        k + 1
                    );
                } else {
                    assert_eq!(m[k], 0);
                }
            }
        }
        assert_eq!(per_degree[1..11], [1, 1, 2, 2, 6, 6, 18, 16, 48, 60]);
        assert!(
            !is_primitive(2, 0) && !is_primitive(4, 3),
            "the check must be able to fail"
        );
    }

    #[test]
    fn sobol_gray_code_points_equal_the_recursive_construction() {
        // Antonov–Saleev: x_{i+1} = x_i ⊕ v_{c(i)}, c(i) the lowest zero bit of i
        let s = Sampler::new(SamplerKind::Sobol, 5, SOBOL_MAX_DIMS, 1 << 12).unwrap();
        let mut x: Vec<u32> = s.shifts.clone();
        for i in 0..(1u64 << 12) {
            for d in 0..SOBOL_MAX_DIMS {
                assert_eq!(s.sobol_u32(i, d), x[d], "{i} {d}");
                x[d] ^= SOBOL_DIRECTIONS[d][(!i).trailing_zeros() as usize];
            }
        }
    }

    #[test]
    fn scrambled_sobol_keeps_its_net_properties() {
        for seed in [0u32, 1, 2024] {
            let s = Sampler::new(SamplerKind::Sobol, seed, SOBOL_MAX_DIMS, SOBOL_MAX_POINTS).unwrap();
            // the example of the brief: 16 first points, one in each 1/16 of dim 1
            let mut cells: Vec<usize> = (0..16).map(|i| (s.point(i)[0] * 16.0) as usize).collect();
            cells.sort_unstable();
            assert_eq!(cells, (0..16).collect::<Vec<_>>());
            // (0,m,2)-net of dims 1–2: every elementary box 2^-p × 2^-q, p + q = m, holds
            // exactly one of the points j·2^m … (j+1)·2^m − 1
            for m in 1..=10u32 {
                for j in [0u64, 1, 37] {
                    let pts: Vec<(u32, u32)> = (j << m..(j + 1) << m)
                        .map(|i| (s.sobol_u32(i, 0), s.sobol_u32(i, 1)))
                        .collect();
                    for p in 0..=m {
                        let q = m - p;
                        let mut boxes: Vec<u32> = pts
                            .iter()
                            .map(|&(x, y)| {
                                (x.checked_shr(32 - p).unwrap_or(0) << q) | y.checked_shr(32 - q).unwrap_or(0)
                            })
                            .collect();
                        boxes.sort_unstable();
                        assert!(
                            boxes.iter().enumerate().all(|(k, &b)| b == k as u32),
                            "seed {seed} m {m} block {j} boxes 2^-{p} × 2^-{q}"
                        );
                    }
                }
            }
            // every dimension alone is a (0,m,1)-net for the first 2^m points
            for d in 0..SOBOL_MAX_DIMS {
                let m = 12;
                let mut cells: Vec<u32> = (0..1u64 << m).map(|i| s.sobol_u32(i, d) >> (32 - m)).collect();
                cells.sort_unstable();
                assert!(
                    cells.iter().enumerate().all(|(k, &c)| c == k as u32),
                    "seed {seed} dim {}",
                    d + 1
                );
            }
        }
    }

    #[test]
    fn pairs_of_sobol_dimensions_are_not_all_nets() {
        // the net test above must be able to fail: dims 1 and 3 are not a (0,m,2)-net
        // for every m (Joe & Kuo's pairs have t > 0), and shuffling breaks dim 1
        let s = Sampler::unscrambled_sobol(3);
        let is_net = |m: u32, a: usize, b: usize| {
            (0..=m).all(|p| {
                let q = m - p;
                let mut boxes: Vec<u32> = (0..1u64 << m)
                    .map(|i| {
                        let (x, y) = (s.sobol_u32(i, a), s.sobol_u32(i, b));
                        (x.checked_shr(32 - p).unwrap_or(0) << q) | y.checked_shr(32 - q).unwrap_or(0)
                    })
                    .collect();
                boxes.sort_unstable();
                boxes.dedup();
                boxes.len() == 1 << m
            })
        };
        assert!((1..=8).all(|m| is_net(m, 0, 1)));
        assert!(!(1..=8).all(|m| is_net(m, 0, 2)));
    }

    /// Elementary boxes `2^-p × 2^-q` (`p + q = m`) of dims `a`, `b` hit by the points
    /// `j·2^m … (j+1)·2^m − 1` of `coord`: a (0,m,2)-net has each exactly once.
    fn is_net_block(coord: &dyn Fn(u64, usize) -> u32, m: u32, j: u64, a: usize, b: usize) -> bool {
        let pts: Vec<(u32, u32)> = (j << m..(j + 1) << m)
            .map(|i| (coord(i, a), coord(i, b)))
            .collect();
        (0..=m).all(|p| {
            let q = m - p;
            let mut boxes: Vec<u32> = pts
                .iter()
                .map(|&(x, y)| (x.checked_shr(32 - p).unwrap_or(0) << q) | y.checked_shr(32 - q).unwrap_or(0))
                .collect();
            boxes.sort_unstable();
            boxes.iter().enumerate().all(|(k, &b)| b == k as u32)
        })
    }

    #[test]
    fn owen_scrambled_sobol_keeps_every_net_property() {
        for seed in [0u32, 1, 2024] {
            let s = OwenSobol::new(seed, SOBOL_MAX_DIMS).unwrap();
            let coord = |i: u64, d: usize| s.coordinate_u32(i, d);
            // dims 1–2: a (0,2)-sequence, kept by the scramble
            for m in 1..=10u32 {
                for j in [0u64, 1, 37] {
                    assert!(is_net_block(&coord, m, j, 0, 1), "seed {seed} m {m} block {j}");
                }
            }
            // every dimension alone: one point per 1/2^m for the first 2^m points
            for d in 0..SOBOL_MAX_DIMS {
                let m = 12;
                let mut cells: Vec<u32> = (0..1u64 << m).map(|i| coord(i, d) >> (32 - m)).collect();
                cells.sort_unstable();
                assert!(
                    cells.iter().enumerate().all(|(k, &c)| c == k as u32),
                    "seed {seed} dim {}",
                    d + 1
                );
            }
            // and every point is inside (0, 1)
            assert!((0..64).all(|i| s.point(i).unwrap().iter().all(|&u| u > 0.0 && u < 1.0)));
        }
        assert!(matches!(
            OwenSobol::new(0, SOBOL_MAX_DIMS + 1),
            Err(SamplingError::TooManyDimensions { .. })
        ));
        assert!(OwenSobol::new(0, 2).unwrap().point(SOBOL_MAX_POINTS).is_err());
    }

    /// Over seeds, a scrambled point is uniform on (0,1): the Kolmogorov–Smirnov
    /// distance of 4000 seeds' values of one coordinate stays below 1.95/√n (the 0.1 %
    /// critical value; the seeds are fixed, so the test is deterministic), for the
    /// first point (all of whose digits are flipped at random) and a later one.
    #[test]
    fn owen_scrambled_points_are_uniform_over_seeds() {
        let n = 4000usize;
        for (i, d) in [(0u64, 0usize), (0, 70), (5, 3), (1000, 150)] {
            let mut us: Vec<f64> = (0..n as u32)
                .map(|seed| OwenSobol::new(seed, d + 1).unwrap().point(i).unwrap()[d])
                .collect();
            us.sort_by(f64::total_cmp);
            let ks = us
                .iter()
                .enumerate()
                .map(|(k, &u)| {
                    (u - k as f64 / n as f64)
                        .abs()
                        .max(((k + 1) as f64 / n as f64 - u).abs())
                })
                .fold(0.0, f64::max);
            assert!(
                ks < 1.95 / (n as f64).sqrt(),
                "point {i} dim {d}: KS distance {ks}"
            );
        }
        // the check can fail: the unscrambled coordinate is the same for every seed
        let fixed: Vec<f64> = (0..n)
            .map(|_| sobol_unscrambled(5, 3) as f64 / 2f64.powi(32))
            .collect();
        assert!(fixed.iter().all(|&u| u == fixed[0]));
    }

    /// A digital shift keeps the XOR difference of two points for every seed; Owen's
    /// scramble randomises it (the nested part of the scramble is there).
    #[test]
    fn owen_scrambling_is_not_a_digital_shift() {
        let diff = |seed: u32| {
            let s = OwenSobol::new(seed, 2).unwrap();
            s.coordinate_u32(3, 1) ^ s.coordinate_u32(6, 1)
        };
        let shifted = |seed: u32| {
            let s = Sampler::new(SamplerKind::Sobol, seed, 2, 16).unwrap();
            s.sobol_u32(3, 1) ^ s.sobol_u32(6, 1)
        };
        let owen: std::collections::BTreeSet<u32> = (0..50).map(diff).collect();
        let shift: std::collections::BTreeSet<u32> = (0..50).map(shifted).collect();
        assert_eq!(shift.len(), 1, "a digital shift keeps differences");
        assert!(owen.len() > 40, "{} distinct differences in 50 seeds", owen.len());
    }

    /// Randomised QMC: the mean of the smooth `f(u) = u_1 u_2 u_3` (integral 1/8) over
    /// 256 scrambled points is unbiased over seeds, and its spread over seeds is far
    /// below plain Monte Carlo's `σ_f/√N = 0.0092` (σ_f² = 1/27 − 1/64).
    #[test]
    fn owen_scrambled_means_are_unbiased_and_tight() {
        let n = 256u64;
        let means: Vec<f64> = (0..200u32)
            .map(|seed| {
                let s = OwenSobol::new(seed, 3).unwrap();
                (0..n)
                    .map(|i| s.point(i).unwrap().iter().product::<f64>())
                    .sum::<f64>()
                    / n as f64
            })
            .collect();
        let m = means.iter().sum::<f64>() / means.len() as f64;
        let sd = (means.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (means.len() - 1) as f64).sqrt();
        let mc = ((1.0 / 27.0 - 1.0 / 64.0) / n as f64).sqrt();
        // the mean of 200 seeds: within 4 standard errors of 1/8
        assert!(
            (m - 0.125).abs() < 4.0 * sd / (200f64).sqrt() + 1e-12,
            "mean {m}, sd {sd}"
        );
        assert!(
            sd < mc / 10.0,
            "spread over seeds {sd} against Monte Carlo's {mc}"
        );
    }

    #[test]
    fn bad_samplers_and_indices_are_errors() {
        use SamplingError::*;
        assert_eq!(
            Sampler::new(SamplerKind::Random, 0, 3, 0).unwrap_err(),
            NoInstances
        );
        assert_eq!(
            Sampler::new(SamplerKind::LatinHypercube, 0, 0, 5).unwrap_err(),
            NoDimensions
        );
        assert_eq!(
            Sampler::new(SamplerKind::Sobol, 0, 162, 5).unwrap_err(),
            TooManyDimensions {
                kind: SamplerKind::Sobol,
                dims: 162,
                max: SOBOL_MAX_DIMS
            }
        );
        assert!(matches!(
            Sampler::new(SamplerKind::Random, 0, MAX_DIMS + 1, 5),
            Err(TooManyDimensions { .. })
        ));
        assert_eq!(
            Sampler::new(SamplerKind::Sobol, 0, 2, SOBOL_MAX_POINTS + 1).unwrap_err(),
            TooManyInstances {
                n: SOBOL_MAX_POINTS + 1
            }
        );
        let lhs = Sampler::new(SamplerKind::LatinHypercube, 0, 2, 10).unwrap();
        assert_eq!(
            lhs.try_point(10).unwrap_err(),
            InstanceOutOfRange { i: 10, len: 10 }
        );
        let sobol = Sampler::new(SamplerKind::Sobol, 0, 2, 10).unwrap();
        assert!(sobol.try_point(SOBOL_MAX_POINTS - 1).is_ok());
        assert!(sobol.try_point(SOBOL_MAX_POINTS).is_err());
        let random = Sampler::new(SamplerKind::Random, 0, 2, 10).unwrap();
        assert!(random.try_point(u64::MAX).is_ok());
        // the biggest Latin hypercube still permutes (64-bit Feistel domain)
        let big = Sampler::new(SamplerKind::LatinHypercube, 0, 2, u64::MAX).unwrap();
        assert!(big.point(u64::MAX - 1).iter().all(|&u| u > 0.0 && u < 1.0));
    }

    #[test]
    #[should_panic(expected = "outside the sampler's range")]
    fn point_past_a_latin_hypercube_panics() {
        Sampler::new(SamplerKind::LatinHypercube, 0, 2, 10)
            .unwrap()
            .point(10);
    }

    #[test]
    fn sampler_kind_serialises_in_snake_case() {
        assert_eq!(
            serde_json::to_string(&SamplerKind::LatinHypercube).unwrap(),
            "\"latin_hypercube\""
        );
        assert_eq!(
            serde_json::from_str::<SamplerKind>("\"sobol\"").unwrap(),
            SamplerKind::Sobol
        );
    }
}
