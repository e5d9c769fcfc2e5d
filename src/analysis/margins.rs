//! Classical stability margins of one leg's loop, linearised as the kernel implements it.
//!
//! **The loop.** One leg about an operating point, with what is not linear left out:
//! friction, the duty's saturation, the end-stops and the anti-windup clamps (all
//! inactive for small signals), the quantiser taken as unity gain. Within control step
//! `k` the kernel samples `x(t_k)`, computes the duty `d_k` from that sample and holds
//! it over `[t_k, t_{k+1})` ([`crate::kernel`]): the duty computed from sample `k` acts
//! in the same period, so the loop has no computation delay beyond the hold itself.
//! Everything below is per control period `T`, in SI units (duty, m, m/s).
//!
//! **Plant** (the true actuator `m, b, k, F`, paper eqs 15–16, friction off):
//! `ẋ = A x + B d`, `A = [[0, 1], [−k/m, −b/m]]`, `B = [0, F/m]ᵀ`. Its exact zero-order-hold
//! discretisation `Φ = e^{AT}`, `Γ = ∫₀ᵀ e^{Aτ} dτ B` is read off one exponential,
//!
//! ```text
//! exp([[A, B], [0, 0]] T) = [[Φ, Γ], [0, 1]],
//! G(z) = [1 0] (zI − Φ)⁻¹ Γ = (Γ₁ z + Φ₁₂Γ₂ − Φ₂₂Γ₁) / (z² − (Φ₁₁ + Φ₂₂) z + det Φ)
//! ```
//!
//! (indices from 1). The kernel integrates the same equation by RK4 in `substeps`
//! steps per period; at the paper's 2 substeps it departs from the exact hold by about
//! 10⁻⁶ of a period's response (a test measures it), far below anything a margin shows.
//!
//! **Sensor** ([`crate::model::sensor`]): `x̂ = x`, and the velocity estimate
//! `v̂_k = v̂_{k−1} + α ((x̂_k − x̂_{k−1})/T − v̂_{k−1})` is
//! `H_v(z) = v̂/x̂ = α (z − 1) / (T (z − β))`, `β = 1 − α`, `α = 1 − e^{−2π f_c T}`.
//! The error integral is updated before the law uses it (`I_k = I_{k−1} + e_k T`):
//! `T z / (z − 1)`.
//!
//! **Laws**, written `d = −K(z) x̂` (the set-point, its derivatives and `p_est` enter from
//! outside the loop), all of one form:
//!
//! ```text
//! K(z) = a_v H_v(z) + a_x + a_i T z / (z − 1)
//! PI                    a_v = 0                     a_x = P                     a_i = I
//! SMC, tanh(s/φ)        a_v = (m₀λ_P − b₀)/F₀ + g    a_x = (m₀λ_I − k₀)/F₀ + gλ_P   a_i = gλ_I,   g = η/φ
//! SMC sgn, super-tw.    a_v = (m₀λ_P − b₀)/F₀        a_x = (m₀λ_I − k₀)/F₀          a_i = 0
//! ```
//!
//! with the controller's nominal `m₀, b₀, k₀, F₀`: the equivalent control's feedback of
//! `v̂` and `x̂`, and the switching term `−η tanh(s/φ)` by its slope at `s = 0`,
//! `−(η/φ) s` with `s = v̂ + λ_P x̂ + λ_I ∫x̂`. **`sgn(s)` and super-twisting have no
//! linearisation**: the describing function of `η sgn(s)` for a sinusoid of amplitude
//! `A` in `s` is `4η/(πA)`, every gain from ∞ to 0 as `A` grows, and `|s|^½ sgn(s)` and
//! `∫sgn(s)` have an infinite slope at 0, so the whole loop has no gain or phase margin
//! (what it has near `s = 0` is a chattering limit cycle, where `−1/N(A)` meets the
//! Nyquist curve). For those laws this module analyses the **equivalent-control loop
//! alone**, the law's linear part that acts whatever the switching does, and labels it
//! so ([`Linearisation::EquivalentControlOnly`]): its margins say how far the model
//! cancellation may be perturbed before it destabilises the leg by itself, not how
//! robust the switching is.
//!
//! **Closed loop.** `L(z) = K(z) G(z)` with negative feedback; the closed-loop poles are
//! the roots of `D_K D_G + N_K N_G` with the factors as built (nothing cancelled, so a
//! mode hidden by a cancellation still counts). The loop is stable when every pole lies
//! strictly inside the unit circle; for an unstable loop no margin is reported.
//!
//! **Margins**, on `z = e^{jθ}`, `θ = ωT ∈ (0, π]`:
//!
//! - *Gain margin.* Where `L(e^{jθ_c})` is real and negative, the gain `g_c = −1/L(e^{jθ_c})`
//!   puts a closed-loop pole at `e^{jθ_c}`. As the poles move continuously with a loop
//!   gain `g`, the loop first loses stability at the least `g_c > 1` (the upper gain
//!   margin) or the largest `g_c < 1` (the lower one), in dB `20 log₁₀ g_c`.
//! - *Phase margin.* At each `θ_g` with `|L| = 1`, `PM = 180° + ∠L` wrapped into
//!   (−180°, 180°]; reported at the crossover with the smallest `|PM|`. A delay `τ`
//!   multiplies `L` by `e^{−jωτ}`, so the *delay margin* is the least `(180° + ∠L mod 360°)/ω_g`
//!   over the crossovers (exact for whole control periods, `z^{−n}`; for fractions of a
//!   period the sampled delay is not exactly `e^{−jωτ}`).
//! - *Disk margin* (balanced, skew σ = 0; Seiler, Packard and Gahinet, "An introduction
//!   to disk margins", IEEE Control Systems 2020). The loop gain is perturbed by
//!   `f ∈ D(α) = {(1 + δ/2)/(1 − δ/2) : |δ| < α}`, gain and phase at once. Then
//!
//!   ```text
//!   1 + f L = 0  ⇔  (1 − δ/2) + (1 + δ/2) L = 0  ⇔  1 + L + δ (L − 1)/2 = 0  ⇔  δ = 2 / (S − T),
//!   S = 1/(1 + L),  T = L/(1 + L),  S − T = (1 − L)/(1 + L),
//!   ```
//!
//!   so the smallest destabilising `|δ|` — with the nominal loop stable and the poles
//!   continuous in `δ` — is `α_max = 2 / max_θ |S − T| = 1 / ‖S − ½‖∞`. Real `δ ∈ (−α, α)`
//!   gives the gains `((2 − α)/(2 + α), (2 + α)/(2 − α))` and `|f| = 1` the phases
//!   `±2 atan(α/2)`: the disk's gain and phase margins, never more than the classical
//!   ones (a test checks both). For `α ≥ 2` the disk holds every positive gain.
//!
//! **Numerics.** `θ` runs over 3000 log-spaced points from `π·10⁻⁶` to `π`; every sign
//! change of `Im L` (with `Re L < 0`) or of `|L|² − 1` is refined by bisection to the
//! rounding floor, `θ = π` (where `L` is real) and `θ = 0` (when `L(1)` is finite) are
//! checked exactly, and the largest `|S − T|` on the grid is refined by golden-section
//! search between its neighbours. The closed-loop poles are the roots of the
//! characteristic polynomial by the Aberth–Ehrlich iteration, polished by Newton steps.

use crate::kernel::InstanceSpec;
use crate::model::controller::{Controller, Law, Switching};
use crate::model::friction::FrictionParams;
use crate::model::kinematics::{self, Pose};
use crate::model::plant::Actuator;
use crate::model::platform_dynamics::{self, RigidBody};
use crate::model::sensor::Sensor;
use crate::study::uncertainty::MonteCarlo;
use crate::study::{NamedController, Study};
use rayon::prelude::*;
use serde::Serialize;
use std::f64::consts::PI;
use std::ops::{Add, Div, Mul, Neg, Sub};

// ---------------------------------------------------------------------------------------
// Complex numbers, polynomials and rational functions in z
// ---------------------------------------------------------------------------------------

/// A complex number.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct C64 {
    pub re: f64,
    pub im: f64,
}

impl C64 {
    pub const ZERO: C64 = C64 { re: 0.0, im: 0.0 };
    pub const ONE: C64 = C64 { re: 1.0, im: 0.0 };
    pub fn new(re: f64, im: f64) -> C64 {
        C64 { re, im }
    }
    /// `r e^{jθ}`.
    pub fn polar(r: f64, theta: f64) -> C64 {
        let (s, c) = theta.sin_cos();
        C64 { re: r * c, im: r * s }
    }
    /// `|z|` (as `√(re² + im²)`: the margins' values stay far from overflow).
    pub fn abs(self) -> f64 {
        self.norm_sqr().sqrt()
    }
    pub fn norm_sqr(self) -> f64 {
        self.re * self.re + self.im * self.im
    }
    /// The argument in (−π, π].
    pub fn arg(self) -> f64 {
        self.im.atan2(self.re)
    }
    pub fn recip(self) -> C64 {
        C64::ONE / self
    }
}

impl From<f64> for C64 {
    fn from(re: f64) -> C64 {
        C64 { re, im: 0.0 }
    }
}

impl Add for C64 {
    type Output = C64;
    fn add(self, o: C64) -> C64 {
        C64::new(self.re + o.re, self.im + o.im)
    }
}
impl Sub for C64 {
    type Output = C64;
    fn sub(self, o: C64) -> C64 {
        C64::new(self.re - o.re, self.im - o.im)
    }
}
impl Mul for C64 {
    type Output = C64;
    fn mul(self, o: C64) -> C64 {
        C64::new(self.re * o.re - self.im * o.im, self.re * o.im + self.im * o.re)
    }
}
impl Mul<f64> for C64 {
    type Output = C64;
    fn mul(self, k: f64) -> C64 {
        C64::new(self.re * k, self.im * k)
    }
}
impl Div for C64 {
    type Output = C64;
    /// Smith's algorithm: no overflow for large parts.
    fn div(self, o: C64) -> C64 {
        if o.re.abs() >= o.im.abs() {
            let r = o.im / o.re;
            let d = o.re + o.im * r;
            C64::new((self.re + self.im * r) / d, (self.im - self.re * r) / d)
        } else {
            let r = o.re / o.im;
            let d = o.re * r + o.im;
            C64::new((self.re * r + self.im) / d, (self.im * r - self.re) / d)
        }
    }
}
impl Neg for C64 {
    type Output = C64;
    fn neg(self) -> C64 {
        C64::new(-self.re, -self.im)
    }
}

/// A real polynomial in `z`, coefficients in ascending powers: `Σ cᵢ zⁱ`.
#[derive(Clone, Debug, PartialEq)]
pub struct Poly(pub Vec<f64>);

impl Poly {
    /// The constant `c`.
    pub fn constant(c: f64) -> Poly {
        Poly(vec![c])
    }

    /// `z − r`.
    pub fn root_factor(r: f64) -> Poly {
        Poly(vec![-r, 1.0])
    }

    /// The value at `z` (Horner).
    pub fn eval(&self, z: C64) -> C64 {
        self.0
            .iter()
            .rev()
            .fold(C64::ZERO, |acc, &c| acc * z + C64::from(c))
    }

    /// The value at a real `x`.
    pub fn eval_real(&self, x: f64) -> f64 {
        self.0.iter().rev().fold(0.0, |acc, &c| acc * x + c)
    }

    pub fn mul(&self, o: &Poly) -> Poly {
        if self.0.is_empty() || o.0.is_empty() {
            return Poly(Vec::new());
        }
        let mut out = vec![0.0; self.0.len() + o.0.len() - 1];
        for (i, a) in self.0.iter().enumerate() {
            for (j, b) in o.0.iter().enumerate() {
                out[i + j] += a * b;
            }
        }
        Poly(out)
    }

    pub fn add(&self, o: &Poly) -> Poly {
        let n = self.0.len().max(o.0.len());
        Poly(
            (0..n)
                .map(|i| self.0.get(i).copied().unwrap_or(0.0) + o.0.get(i).copied().unwrap_or(0.0))
                .collect(),
        )
    }

    pub fn scale(&self, k: f64) -> Poly {
        Poly(self.0.iter().map(|c| c * k).collect())
    }

    /// The coefficients without the highest powers that are exactly zero.
    fn trimmed(&self) -> &[f64] {
        let n = self.0.iter().rposition(|c| *c != 0.0).map_or(0, |i| i + 1);
        &self.0[..n]
    }

    /// The degree (0 for a constant or the zero polynomial).
    pub fn degree(&self) -> usize {
        self.trimmed().len().saturating_sub(1)
    }

    /// Every root, with multiplicity: the Aberth–Ehrlich simultaneous iteration from
    /// points on a circle that bounds the roots, then two Newton steps on each root; a
    /// root whose imaginary part is below 10⁻¹² of its magnitude is returned real.
    ///
    /// ```
    /// use hexrobust::analysis::margins::Poly;
    /// // (z − 0.5)(z + 2) = z² + 1.5 z − 1
    /// let mut r: Vec<f64> = Poly(vec![-1.0, 1.5, 1.0]).roots().iter().map(|z| z.re).collect();
    /// r.sort_by(f64::total_cmp);
    /// assert!((r[0] + 2.0).abs() < 1e-14 && (r[1] - 0.5).abs() < 1e-14);
    /// ```
    pub fn roots(&self) -> Vec<C64> {
        let c = self.trimmed();
        if c.len() < 2 {
            return Vec::new();
        }
        let n = c.len() - 1;
        let a: Vec<f64> = c.iter().map(|x| x / c[n]).collect();
        let monic = Poly(a);
        let d = monic.derivative();
        // Fujiwara's bound: every root has |z| ≤ 2 max |a_{n−i}|^{1/i}
        let bound = (1..=n)
            .map(|i| monic.0[n - i].abs().powf(1.0 / i as f64))
            .fold(0.0, f64::max)
            .max(1e-12);
        let mut z: Vec<C64> = (0..n)
            .map(|k| C64::polar(bound, 2.0 * PI * k as f64 / n as f64 + 0.4))
            .collect();
        // a root is done once its correction is at the rounding floor of its magnitude
        let mut done = vec![false; n];
        for _ in 0..500 {
            for i in 0..n {
                if done[i] {
                    continue;
                }
                let p = monic.eval(z[i]);
                if p == C64::ZERO {
                    done[i] = true;
                    continue;
                }
                let ratio = p / d.eval(z[i]);
                let mut s = C64::ZERO;
                for j in 0..n {
                    if j != i {
                        s = s + (z[i] - z[j]).recip();
                    }
                }
                let w = ratio / (C64::ONE - ratio * s);
                if w.re.is_finite() && w.im.is_finite() {
                    z[i] = z[i] - w;
                    done[i] = w.abs() <= 1e-14 * z[i].abs().max(1e-300);
                } else {
                    done[i] = true;
                }
            }
            if done.iter().all(|d| *d) {
                break;
            }
        }
        for r in &mut z {
            for _ in 0..2 {
                let step = monic.eval(*r) / d.eval(*r);
                if step.re.is_finite() && step.im.is_finite() {
                    *r = *r - step;
                }
            }
            // a real root, to rounding: its imaginary part is noise of the iteration
            if r.im.abs() <= 1e-12 * r.abs() {
                r.im = 0.0;
            }
        }
        z
    }

    fn derivative(&self) -> Poly {
        Poly(
            self.0
                .iter()
                .enumerate()
                .skip(1)
                .map(|(i, c)| i as f64 * c)
                .collect(),
        )
    }
}

/// A rational function `N(z) / D(z)`, the two factors kept as built.
#[derive(Clone, Debug, PartialEq)]
pub struct Rational {
    pub num: Poly,
    pub den: Poly,
}

impl Rational {
    pub fn eval(&self, z: C64) -> C64 {
        self.num.eval(z) / self.den.eval(z)
    }

    /// The product, with nothing cancelled.
    pub fn mul(&self, o: &Rational) -> Rational {
        Rational {
            num: self.num.mul(&o.num),
            den: self.den.mul(&o.den),
        }
    }

    /// The characteristic polynomial of the loop `gain · self` closed with negative
    /// feedback: `D + gain · N`.
    pub fn characteristic(&self, gain: f64) -> Poly {
        self.den.add(&self.num.scale(gain))
    }
}

// ---------------------------------------------------------------------------------------
// The plant under a zero-order hold
// ---------------------------------------------------------------------------------------

type M3 = [[f64; 3]; 3];

fn mat_mul(a: &M3, b: &M3) -> M3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// `e^M` of a 3×3 matrix: scaled by 2^{−s} until its ∞-norm is at most ½, summed by
/// its Taylor series to the 20th power (the remainder is below 0.5²¹/21! ≈ 10⁻²⁶
/// relative), then squared s times.
pub fn expm3(m: &M3) -> M3 {
    let norm = m
        .iter()
        .map(|r| r.iter().map(|x| x.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let s = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as i32
    } else {
        0
    };
    let k = 0.5f64.powi(s);
    let a: M3 = std::array::from_fn(|i| std::array::from_fn(|j| m[i][j] * k));
    let id: M3 = std::array::from_fn(|i| std::array::from_fn(|j| f64::from(u8::from(i == j))));
    let (mut term, mut sum) = (id, id);
    for n in 1..=20 {
        term = mat_mul(&term, &a);
        for row in term.iter_mut() {
            for x in row.iter_mut() {
                *x /= n as f64;
            }
        }
        for i in 0..3 {
            for j in 0..3 {
                sum[i][j] += term[i][j];
            }
        }
    }
    for _ in 0..s {
        sum = mat_mul(&sum, &sum);
    }
    sum
}

/// The exact zero-order-hold discretisation of the actuator `m ẍ + b ẋ + k x = F d`
/// over one period `dt_s`: `(Φ, Γ)` of `[x, ẋ]_{k+1} = Φ [x, ẋ]_k + Γ d_k`.
pub fn zoh_state_space(a: &Actuator<f64>, dt_s: f64) -> ([[f64; 2]; 2], [f64; 2]) {
    let t = dt_s;
    let m: M3 = [
        [0.0, t, 0.0],
        [-a.k / a.m * t, -a.b / a.m * t, a.f_max / a.m * t],
        [0.0, 0.0, 0.0],
    ];
    let e = expm3(&m);
    ([[e[0][0], e[0][1]], [e[1][0], e[1][1]]], [e[0][2], e[1][2]])
}

/// The plant from duty to extension (m per unit duty) under the zero-order hold,
/// `G(z) = [1 0](zI − Φ)⁻¹Γ`.
///
/// ```
/// use hexrobust::analysis::margins::zoh_plant;
/// use hexrobust::model::plant::Actuator;
/// // a pure mass F/(m s²): G(z) = F T² (z + 1) / (2 m (z − 1)²)
/// let g = zoh_plant(&Actuator { m: 2.0, b: 0.0, k: 0.0, f_max: 4.0 }, 0.1);
/// let want = [0.01, 0.01]; // F T² / (2 m) for z⁰ and z¹
/// for (got, want) in g.num.0.iter().zip(want) {
///     assert!((got - want).abs() < 1e-15, "{got} vs {want}");
/// }
/// assert_eq!(g.den.0, vec![1.0, -2.0, 1.0]);
/// ```
pub fn zoh_plant(a: &Actuator<f64>, dt_s: f64) -> Rational {
    let (p, g) = zoh_state_space(a, dt_s);
    Rational {
        num: Poly(vec![p[0][1] * g[1] - p[1][1] * g[0], g[0]]),
        den: Poly(vec![
            p[0][0] * p[1][1] - p[0][1] * p[1][0],
            -(p[0][0] + p[1][1]),
            1.0,
        ]),
    }
}

// ---------------------------------------------------------------------------------------
// The laws, linearised
// ---------------------------------------------------------------------------------------

/// What part of a law the linear loop holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Linearisation {
    /// The whole law: PI, or the SMC with `tanh(s/φ)` by its slope `1/φ` at `s = 0`.
    WholeLaw,
    /// The equivalent control's feedback of `x̂` and `v̂` alone: the law's switching
    /// (`sgn(s)`, or super-twisting's `|s|^½ sgn(s)` and `∫sgn(s)`) has no slope at
    /// `s = 0` and so no linearisation.
    EquivalentControlOnly,
}

impl Linearisation {
    /// One sentence for a report.
    pub fn describe(self) -> &'static str {
        match self {
            Linearisation::WholeLaw => "the whole law, linearised about zero error",
            Linearisation::EquivalentControlOnly => {
                "the equivalent control's feedback alone: the switching term has no linearisation (its describing function takes every gain), so these are not margins of the whole loop"
            }
        }
    }
}

/// The gains of `K(z) = a_v H_v(z) + a_x + a_i c z/(z − ρ)` (duty per m/s, per m,
/// per m·s), with the integrator's leak λ: `(ρ, c)` its factors over a period
/// ([`crate::model::controller::pi::leak_factors`]), `(1, T)` without a leak.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearLaw {
    pub a_v: f64,
    pub a_x: f64,
    pub a_i: f64,
    /// The integrator's leak λ (1/s; 0: a pure integrator).
    pub leak_per_s: f64,
    pub linearisation: Linearisation,
}

impl LinearLaw {
    /// The law `c` linearised about zero error (see the module documentation).
    pub fn of(c: &Controller<f64>) -> LinearLaw {
        // the nominal Coulomb term F̂_c tanh(v̂/w), linearised at rest, adds F̂_c/w of
        // velocity feedback of the opposite sign to the damping's
        let equivalent =
            |m: &Actuator<f64>, c: &crate::model::controller::smc::CoulombModel<f64>, lp: f64, li: f64| {
                let coulomb = if c.force > 0.0 { c.force / c.width } else { 0.0 };
                ((m.m * lp - m.b - coulomb) / m.f_max, (m.m * li - m.k) / m.f_max)
            };
        match c {
            // The PI's deadbands are nonlinear, and its anti-windup acts only in
            // saturation: the linear loop is the law outside the deadbands and inside
            // the limits, where every form is P e + I ∫e. The leak moves the
            // integrator's pole from 1 to e^{−λT}, which the loop keeps.
            Controller::Pi(g) => LinearLaw {
                a_v: 0.0,
                a_x: g.p_per_m,
                a_i: g.i_per_m_s,
                leak_per_s: g.leak_per_s,
                linearisation: Linearisation::WholeLaw,
            },
            Controller::Smc(p) => {
                let (ev, ex) = equivalent(&p.model, &p.coulomb, p.lambda_p, p.lambda_i);
                match p.switching {
                    Switching::Tanh => {
                        let g = p.eta / p.phi;
                        LinearLaw {
                            a_v: ev + g,
                            a_x: ex + g * p.lambda_p,
                            a_i: g * p.lambda_i,
                            leak_per_s: 0.0,
                            linearisation: Linearisation::WholeLaw,
                        }
                    }
                    Switching::Sign => LinearLaw {
                        a_v: ev,
                        a_x: ex,
                        a_i: 0.0,
                        leak_per_s: 0.0,
                        linearisation: Linearisation::EquivalentControlOnly,
                    },
                }
            }
            Controller::SuperTwisting(p) => {
                let (ev, ex) = equivalent(&p.model, &p.coulomb, p.lambda_p, p.lambda_i);
                LinearLaw {
                    a_v: ev,
                    a_x: ex,
                    a_i: 0.0,
                    leak_per_s: 0.0,
                    linearisation: Linearisation::EquivalentControlOnly,
                }
            }
        }
    }

    /// `K(z)` with the velocity filter `α` and period `dt_s`. A factor enters the
    /// denominator only for a term that is there (`z − β` for `a_v ≠ 0`, `z − ρ` for
    /// `a_i ≠ 0`), so the loop has no pole that the law does not.
    pub fn transfer(&self, alpha: f64, dt_s: f64) -> Rational {
        let beta = 1.0 - alpha;
        let (rho, weight) = crate::model::controller::pi::leak_factors(self.leak_per_s, dt_s);
        let one = Poly::constant(1.0);
        let dv = if self.a_v != 0.0 {
            Poly::root_factor(beta)
        } else {
            one.clone()
        };
        let di = if self.a_i != 0.0 {
            Poly::root_factor(rho)
        } else {
            one.clone()
        };
        // a_v α (z − 1)/T, a_i c z
        let nv = Poly(vec![-self.a_v * alpha / dt_s, self.a_v * alpha / dt_s]);
        let ni = Poly(vec![0.0, self.a_i * weight]);
        let mut num = dv.mul(&di).scale(self.a_x);
        if self.a_v != 0.0 {
            num = num.add(&nv.mul(&di));
        }
        if self.a_i != 0.0 {
            num = num.add(&ni.mul(&dv));
        }
        Rational {
            num,
            den: dv.mul(&di),
        }
    }
}

/// One leg's linear loop: the plant under the hold and the linearised law.
#[derive(Clone, Debug, PartialEq)]
pub struct LegLoop {
    pub dt_s: f64,
    /// `G(z)`, duty → extension (m).
    pub plant: Rational,
    /// `K(z)`, extension (m) → −duty.
    pub controller: Rational,
    pub linearisation: Linearisation,
}

impl LegLoop {
    /// The loop of controller `c` on the actuator `plant`, with the velocity filter
    /// coefficient `alpha` and control period `dt_s`.
    pub fn new(c: &Controller<f64>, plant: &Actuator<f64>, alpha: f64, dt_s: f64) -> LegLoop {
        let law = LinearLaw::of(c);
        LegLoop {
            dt_s,
            plant: zoh_plant(plant, dt_s),
            controller: law.transfer(alpha, dt_s),
            linearisation: law.linearisation,
        }
    }

    /// The loop of the study's controller `c` on the actuator `plant`, with the
    /// study's sensor and control period.
    pub fn of_study(study: &Study, c: &NamedController, plant: &Actuator<f64>) -> LegLoop {
        let sensor = Sensor::<f64>::new(
            study.sensor_bits,
            study.geometry.stroke_m(),
            study.velocity_cutoff_hz,
            study.dt_s,
        );
        LegLoop::new(&c.controller, plant, sensor.alpha, study.dt_s)
    }

    /// `L(z) = K(z) G(z)`.
    pub fn open_loop(&self) -> Rational {
        self.controller.mul(&self.plant)
    }

    /// The analysis of [`analyse`] of this loop.
    pub fn analyse(&self) -> LoopAnalysis {
        analyse(&self.open_loop(), self.dt_s)
    }
}

// ---------------------------------------------------------------------------------------
// Margins of a discrete loop
// ---------------------------------------------------------------------------------------

/// Points of the frequency grid.
pub const GRID_POINTS: usize = 3000;
/// Decades the grid spans below the Nyquist frequency.
pub const GRID_DECADES: f64 = 6.0;

/// The grid of `θ = ωT` (rad per sample): [`GRID_POINTS`] log-spaced points from
/// `π·10^{−GRID_DECADES}` to `π`, the last exactly `π`.
pub fn grid() -> Vec<f64> {
    let n = GRID_POINTS;
    (0..n)
        .map(|i| {
            if i + 1 == n {
                PI
            } else {
                PI * 10f64.powf(-GRID_DECADES * (1.0 - i as f64 / (n - 1) as f64))
            }
        })
        .collect()
}

/// `L(e^{jθ})`.
fn at(l: &Rational, theta: f64) -> C64 {
    l.eval(C64::polar(1.0, theta))
}

/// The grid's `θ` and `e^{jθ}`, computed once.
fn unit_grid() -> &'static (Vec<f64>, Vec<C64>) {
    static GRID: std::sync::OnceLock<(Vec<f64>, Vec<C64>)> = std::sync::OnceLock::new();
    GRID.get_or_init(|| {
        let t = grid();
        let z = t.iter().map(|t| C64::polar(1.0, *t)).collect();
        (t, z)
    })
}

/// `L` on the grid.
fn on_grid(l: &Rational) -> Vec<C64> {
    unit_grid().1.iter().map(|z| l.eval(*z)).collect()
}

/// A root of `f` in `[a, b]`, where `f(a)` and `f(b)` differ in sign, by bisection to
/// the rounding floor.
fn bisect(f: &dyn Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let fa = f(a);
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if m <= a || m >= b {
            break;
        }
        if (f(m) > 0.0) == (fa > 0.0) {
            a = m;
        } else {
            b = m;
        }
    }
    0.5 * (a + b)
}

/// The roots of `f` on the grid's cells (each sign change refined by [`bisect`]),
/// with `values` its values on the grid, up to `θ = π (1 − 10⁻⁶)`: `Im L` is odd about
/// `π`, so a root above that is `π` itself, which the callers check exactly.
fn grid_roots(f: &dyn Fn(f64) -> f64, values: &[f64]) -> Vec<f64> {
    let top = PI * (1.0 - 1e-6);
    let thetas = &unit_grid().0;
    let below = thetas.iter().take_while(|t| **t < top).count();
    let mut pts: Vec<(f64, f64)> = thetas[..below]
        .iter()
        .copied()
        .zip(values[..below].iter().copied())
        .collect();
    pts.push((top, f(top)));
    let mut out = Vec::new();
    for w in pts.windows(2) {
        let ((a, u), (b, v)) = (w[0], w[1]);
        if u == 0.0 {
            out.push(a);
        } else if u.is_finite() && v.is_finite() && (u > 0.0) != (v > 0.0) && v != 0.0 {
            out.push(bisect(f, a, b));
        }
    }
    out
}

/// The largest of `f` on `[a, b]` near a grid maximum, by golden-section search.
fn golden_max(f: &dyn Fn(f64) -> f64, mut a: f64, mut b: f64) -> (f64, f64) {
    let r = 0.5 * (5f64.sqrt() - 1.0);
    let (mut c, mut d) = (b - r * (b - a), a + r * (b - a));
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..200 {
        if b - a <= 1e-15 * b.abs() {
            break;
        }
        if fc > fd {
            b = d;
            d = c;
            fd = fc;
            c = b - r * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + r * (b - a);
            fd = f(d);
        }
    }
    if fc > fd {
        (c, fc)
    } else {
        (d, fd)
    }
}

/// Whether `p(1)` is zero to rounding: `L` has a pole at `z = 1` (an integrator).
fn vanishes_at_one(p: &Poly) -> bool {
    let scale: f64 = p.0.iter().map(|c| c.abs()).sum();
    p.eval_real(1.0).abs() <= 1e-12 * scale
}

fn db(g: f64) -> f64 {
    20.0 * g.log10()
}

fn hz(theta: f64, dt_s: f64) -> f64 {
    theta / (2.0 * PI * dt_s)
}

/// The classical and disk margins of a stable loop.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Margins {
    /// The upper gain margin, `20 log₁₀` of the least critical gain above 1; `None`
    /// when `L` crosses the negative real axis nowhere inside the unit circle (no
    /// upper limit).
    pub gain_margin_db: Option<f64>,
    pub phase_crossover_hz: Option<f64>,
    /// The lower gain margin (negative dB): the largest critical gain below 1; `None`
    /// when the loop stays stable down to a vanishing gain.
    pub lower_gain_margin_db: Option<f64>,
    pub lower_phase_crossover_hz: Option<f64>,
    /// `180° + ∠L` at the gain crossover with the smallest `|PM|`; `None` when `|L|`
    /// never crosses 1.
    pub phase_margin_deg: Option<f64>,
    pub gain_crossover_hz: Option<f64>,
    /// The least delay that destabilises the loop, over every gain crossover.
    pub delay_margin_s: Option<f64>,
    /// The balanced disk margin `α_max = 2 / max |S − T|`.
    pub disk_margin: f64,
    /// Where `|S − T|` peaks.
    pub disk_margin_hz: f64,
    /// The disk's gain margins `20 log₁₀ ((2 ∓ α)/(2 ± α))` (lower, upper); `None` for
    /// `α ≥ 2`, a disk that holds every positive gain.
    pub disk_gain_margin_db: Option<[f64; 2]>,
    /// The disk's phase margin `2 atan(α/2)`.
    pub disk_phase_margin_deg: f64,
}

/// A loop's closed-loop stability and, when it is stable, its margins.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct LoopAnalysis {
    /// Every closed-loop pole strictly inside the unit circle.
    pub stable: bool,
    /// The largest closed-loop pole magnitude.
    pub largest_pole_magnitude: f64,
    /// The closed-loop poles, `[re, im]` in `z`.
    pub closed_loop_poles: Vec<[f64; 2]>,
    /// `None` for an unstable loop, which has no margins.
    pub margins: Option<Margins>,
}

/// The closed-loop stability and margins of the discrete loop `l` (negative feedback)
/// sampled every `dt_s`.
///
/// ```
/// use hexrobust::analysis::margins::{analyse, Poly, Rational};
/// // an integrator under a proportional gain: L(z) = a / (z − 1), a = 0.5
/// let l = Rational { num: Poly(vec![0.5]), den: Poly(vec![-1.0, 1.0]) };
/// let m = analyse(&l, 1e-3).margins.unwrap();
/// // the critical gain is 2/a at z = −1 (Nyquist, 500 Hz); PM = 90° − asin(a/2)
/// assert!((m.gain_margin_db.unwrap() - 20.0 * 4f64.log10()).abs() < 1e-9);
/// assert!((m.phase_crossover_hz.unwrap() - 500.0).abs() < 1e-9);
/// assert!((m.phase_margin_deg.unwrap() - (90.0 - 0.25f64.asin().to_degrees())).abs() < 1e-9);
/// ```
pub fn analyse(l: &Rational, dt_s: f64) -> LoopAnalysis {
    let poles = l.characteristic(1.0).roots();
    let largest = poles.iter().map(|p| p.abs()).fold(0.0, f64::max);
    let stable = largest < 1.0;
    LoopAnalysis {
        stable,
        largest_pole_magnitude: largest,
        closed_loop_poles: poles.iter().map(|p| [p.re, p.im]).collect(),
        margins: stable.then(|| margins(l, dt_s)),
    }
}

/// The critical gains `g_c = −1/L` where `L` is real and negative, with their `θ`.
pub fn critical_gains(l: &Rational) -> Vec<(f64, f64)> {
    critical_gains_on(l, &on_grid(l))
}

/// [`critical_gains`] with `L` on the grid given.
fn critical_gains_on(l: &Rational, values: &[C64]) -> Vec<(f64, f64)> {
    let im = |t: f64| at(l, t).im;
    let ims: Vec<f64> = values.iter().map(|v| v.im).collect();
    let mut out: Vec<(f64, f64)> = grid_roots(&im, &ims)
        .into_iter()
        .filter_map(|t| {
            let v = at(l, t);
            (v.re < 0.0).then(|| (-1.0 / v.re, t))
        })
        .collect();
    // θ = π: z = −1, where L is real
    let nyquist = l.num.eval_real(-1.0) / l.den.eval_real(-1.0);
    if nyquist.is_finite() && nyquist < 0.0 {
        out.push((-1.0 / nyquist, PI));
    }
    // θ = 0, unless L has a pole there
    if !vanishes_at_one(&l.den) {
        let dc = l.num.eval_real(1.0) / l.den.eval_real(1.0);
        if dc.is_finite() && dc < 0.0 {
            out.push((-1.0 / dc, 0.0));
        }
    }
    out
}

fn margins(l: &Rational, dt_s: f64) -> Margins {
    let thetas = &unit_grid().0;
    let values = on_grid(l);
    let crit = critical_gains_on(l, &values);
    let upper = crit
        .iter()
        .filter(|(g, _)| *g > 1.0)
        .min_by(|a, b| a.0.total_cmp(&b.0));
    let lower = crit
        .iter()
        .filter(|(g, _)| *g < 1.0)
        .max_by(|a, b| a.0.total_cmp(&b.0));

    // |L|² − 1 changes sign where ln |L| does
    let mag = |t: f64| at(l, t).norm_sqr() - 1.0;
    let mags: Vec<f64> = values.iter().map(|v| v.norm_sqr() - 1.0).collect();
    let crossings: Vec<(f64, f64)> = grid_roots(&mag, &mags)
        .into_iter()
        .map(|t| {
            let pm = at(l, t).arg() + PI; // in (0, 2π]
            (t, pm)
        })
        .collect();
    let wrap = |pm: f64| if pm > PI { pm - 2.0 * PI } else { pm };
    let phase = crossings
        .iter()
        .min_by(|a, b| wrap(a.1).abs().total_cmp(&wrap(b.1).abs()));
    let delay = crossings
        .iter()
        .map(|(t, pm)| pm / (t / dt_s))
        .fold(None, |acc: Option<f64>, d| Some(acc.map_or(d, |a| a.min(d))));

    let separation = |v: C64| (C64::ONE - v).abs() / (C64::ONE + v).abs();
    let sep = |t: f64| separation(at(l, t));
    let vals: Vec<f64> = values.iter().map(|v| separation(*v)).collect();
    let (mut i_max, mut peak) = (0, f64::NEG_INFINITY);
    for (i, v) in vals.iter().enumerate() {
        if *v > peak {
            (i_max, peak) = (i, *v);
        }
    }
    let (t_ref, v_ref) = golden_max(
        &sep,
        thetas[i_max.saturating_sub(1)],
        thetas[(i_max + 1).min(thetas.len() - 1)],
    );
    let (mut theta_peak, mut peak) = if v_ref >= peak {
        (t_ref, v_ref)
    } else {
        (thetas[i_max], peak)
    };
    // the limit θ → 0: |S − T| → 1 at a pole of L there, else its value at z = 1
    let dc = if vanishes_at_one(&l.den) {
        1.0
    } else {
        let v = l.num.eval_real(1.0) / l.den.eval_real(1.0);
        ((1.0 - v) / (1.0 + v)).abs()
    };
    if dc > peak {
        (theta_peak, peak) = (0.0, dc);
    }
    let alpha = 2.0 / peak;
    Margins {
        gain_margin_db: upper.map(|u| db(u.0)),
        phase_crossover_hz: upper.map(|u| hz(u.1, dt_s)),
        lower_gain_margin_db: lower.map(|u| db(u.0)),
        lower_phase_crossover_hz: lower.map(|u| hz(u.1, dt_s)),
        phase_margin_deg: phase.map(|p| wrap(p.1).to_degrees()),
        gain_crossover_hz: phase.map(|p| hz(p.0, dt_s)),
        delay_margin_s: delay,
        disk_margin: alpha,
        disk_margin_hz: hz(theta_peak, dt_s),
        disk_gain_margin_db: (alpha < 2.0).then(|| {
            [
                db((2.0 - alpha) / (2.0 + alpha)),
                db((2.0 + alpha) / (2.0 - alpha)),
            ]
        }),
        disk_phase_margin_deg: 2.0 * (alpha / 2.0).atan().to_degrees(),
    }
}

/// `L(e^{jωT})` at the frequencies of [`grid`], as `(Hz, L)`.
pub fn frequency_response(l: &Rational, dt_s: f64) -> Vec<(f64, C64)> {
    unit_grid()
        .0
        .iter()
        .zip(on_grid(l))
        .map(|(t, v)| (hz(*t, dt_s), v))
        .collect()
}

// ---------------------------------------------------------------------------------------
// A study's controllers: nominal margins, and their spread over sampled platforms
// ---------------------------------------------------------------------------------------

/// Where along the path a leg's loop is linearised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum OperatingPose {
    /// The path's first pose (the first hold), where every leg is at rest.
    PathStart,
    /// The pose, among the path's logged frames, where this leg's reflected mass from
    /// the payload is largest.
    LargestReflectedMass,
}

impl OperatingPose {
    pub fn words(self) -> &'static str {
        match self {
            OperatingPose::PathStart => "path start",
            OperatingPose::LargestReflectedMass => "largest reflected mass",
        }
    }
}

/// One leg at one operating pose: what one kilogram of payload adds to the leg's mass
/// there, and the leg's speed along the path there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OperatingPoint {
    pub pose: OperatingPose,
    /// 0-based.
    pub leg: usize,
    /// When the path passes the pose (s).
    pub time_s: f64,
    /// `(M_l)_ii` of a 1 kg point mass at the study's centre of mass (kg per kg): the
    /// reflected mass scales with the payload's mass.
    pub reflected_mass_per_kg: f64,
    /// The set-point leg rate `l̇_d,i` there (m/s).
    pub leg_speed_m_s: f64,
}

/// Every leg's operating points along a study's path: the path start and the frame
/// with the largest reflected mass, leg by leg (12 points, legs in order, the start
/// first). They depend on the geometry, the centre of mass and the path only, so they
/// are computed once for all sampled platforms.
#[derive(Clone, Debug, PartialEq)]
pub struct OperatingPoints {
    pub points: Vec<OperatingPoint>,
}

/// `(M_l)_ii` per kilogram and the leg rates at `pose` moving at `rate` (`[ẋ ẏ ż α̇ β̇ γ̇]`).
fn reflected_per_kg(study: &Study, pose: &Pose<f64>, rate: &[f64; 6]) -> Option<([f64; 6], [f64; 6])> {
    let joints = study.geometry.joints();
    let body = unit_payload(study);
    let ml = platform_dynamics::leg_space_mass(&joints, &body, pose).ok()?;
    let (e, _) = platform_dynamics::euler_map(pose[3], pose[4], [rate[3], rate[4], rate[5]]);
    let w: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| e[i][j] * rate[3 + j]).sum());
    let nu = [rate[0], rate[1], rate[2], w[0], w[1], w[2]];
    let jac = kinematics::jacobian(&joints, pose);
    let speeds = std::array::from_fn(|i| (0..6).map(|c| jac[i][c] * nu[c]).sum());
    Some((std::array::from_fn(|i| ml[i][i]), speeds))
}

/// The body the study's payload is: a point mass of 1 kg at the study's centre of mass
/// (the study gives no inertia tensor; the decoupled load assumes the same body).
pub fn unit_payload(study: &Study) -> RigidBody {
    RigidBody {
        mass_kg: 1.0,
        com_m: study.com_offset_m,
        inertia_kg_m2: [[0.0; 3]; 3],
    }
}

/// The operating points of `study`'s path: its start and, per leg, the logged frame
/// (every `log_every` control steps) with the largest reflected mass, the first such
/// frame on ties.
pub fn operating_points(study: &Study) -> OperatingPoints {
    let path = study.path.trajectory();
    let frame_s = study.dt_s * study.log_every as f64;
    let frames = (path.duration_s() / frame_s).floor() as usize;
    let mut start = None;
    let mut best: [Option<(f64, f64, f64)>; 6] = [None; 6];
    for f in 0..=frames {
        let t = f as f64 * frame_s;
        let (pose, rate, _) = path.eval(t);
        let Some((per_kg, speeds)) = reflected_per_kg(study, &pose, &rate) else {
            continue;
        };
        if start.is_none() {
            start = Some((t, per_kg, speeds));
        }
        for i in 0..6 {
            if best[i].is_none_or(|b| per_kg[i] > b.1) {
                best[i] = Some((t, per_kg[i], speeds[i]));
            }
        }
    }
    let mut points = Vec::with_capacity(12);
    for leg in 0..6 {
        if let Some((t, per_kg, speeds)) = start {
            points.push(OperatingPoint {
                pose: OperatingPose::PathStart,
                leg,
                time_s: t,
                reflected_mass_per_kg: per_kg[leg],
                leg_speed_m_s: speeds[leg],
            });
        }
        if let Some((t, per_kg, speed)) = best[leg] {
            points.push(OperatingPoint {
                pose: OperatingPose::LargestReflectedMass,
                leg,
                time_s: t,
                reflected_mass_per_kg: per_kg,
                leg_speed_m_s: speed,
            });
        }
    }
    OperatingPoints { points }
}

/// The slope of the Stribeck curve `F₀(|v|) = F_c + (F_s − F_c) exp(−(v/v_s)²)` at the
/// speed `|v|`, `dF₀/d|v| = −2 (F_s − F_c) |v| / v_s² · exp(−(v/v_s)²)` (N·s/m): the
/// sliding friction `−sgn v F₀(|v|)` linearised about `v` is this much viscous
/// damping, `−(dF₀/d|v|) δv`, added to `b`. It is ≤ 0 (the friction falls as the leg
/// speeds up) and 0 at rest and far above `v_s`.
pub fn stribeck_damping_n_s_per_m(p: &FrictionParams, speed_m_s: f64) -> f64 {
    let vs = p.stribeck_velocity_m_s;
    let u = speed_m_s.abs() / vs;
    let slope = -2.0 * (p.breakaway_n - p.coulomb_n) * u / vs * (-(u * u)).exp();
    // an exact 0 where F_s = F_c or the leg is at rest, so that the loop is bit for bit
    // the actuator's own there
    if slope == 0.0 {
        0.0
    } else {
        slope
    }
}

/// One leg's loop at one operating point: the plant it is linearised with and its
/// analysis.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct LegMargins {
    /// 1-based, as `instances.csv` numbers legs.
    pub leg: usize,
    pub operating_pose: OperatingPose,
    /// When the path passes the pose (s).
    pub time_s: f64,
    /// The set-point leg speed there (mm/s).
    pub leg_speed_mm_s: f64,
    /// The actuator's own moving mass `m` (kg).
    pub actuator_mass_kg: f64,
    /// `(M_l)_ii`, the payload's mass reflected onto this leg with the others held (kg).
    pub reflected_mass_kg: f64,
    /// `m + (M_l)_ii` (kg): the loop's mass.
    pub effective_mass_kg: f64,
    /// The actuator's `b` (N·s/m).
    pub actuator_damping_n_s_per_m: f64,
    /// The Stribeck curve's slope at the leg speed (N·s/m, ≤ 0).
    pub friction_damping_n_s_per_m: f64,
    /// `b + dF₀/d|v|` (N·s/m): the loop's damping.
    pub effective_damping_n_s_per_m: f64,
    pub analysis: LoopAnalysis,
}

impl LegMargins {
    /// The actuator the loop was linearised with.
    pub fn effective_actuator(&self, k_n_per_m: f64, f_max_n: f64) -> Actuator<f64> {
        Actuator {
            m: self.effective_mass_kg,
            b: self.effective_damping_n_s_per_m,
            k: k_n_per_m,
            f_max: f_max_n,
        }
    }
}

/// The actuator leg `leg` of `instance` presents to its loop at `op`: its own `m` plus
/// the payload's reflected mass, its `b` plus the Stribeck slope at the leg speed
/// (its `k` and `F_max` as they are), and the two added terms.
pub fn effective_actuator(instance: &InstanceSpec, op: &OperatingPoint) -> (Actuator<f64>, f64, f64) {
    let spec = &instance.legs[op.leg];
    let reflected = instance.payload_kg * op.reflected_mass_per_kg;
    let friction = stribeck_damping_n_s_per_m(&spec.friction, op.leg_speed_m_s);
    let a = spec.actuator;
    (
        Actuator {
            m: a.m + reflected,
            b: a.b + friction,
            k: a.k,
            f_max: a.f_max,
        },
        reflected,
        friction,
    )
}

/// The ordering of loops by robustness: an unstable loop first, then the least disk
/// margin.
fn weakness(a: &LoopAnalysis) -> f64 {
    a.margins.map_or(f64::NEG_INFINITY, |m| m.disk_margin)
}

/// One controller's loop on the nominal platform.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct NominalMargins {
    /// The controller's name in the study.
    pub controller: String,
    pub law: Law,
    pub linearisation: Linearisation,
    /// The weakest leg's loop (the least disk margin over legs and operating poses;
    /// an unstable loop before any stable one).
    #[serde(flatten)]
    pub analysis: LoopAnalysis,
    /// Which leg and operating pose that is (1-based leg).
    pub weakest_leg: usize,
    pub weakest_pose: OperatingPose,
    /// Every leg at every operating pose, legs in order.
    pub legs: Vec<LegMargins>,
}

impl NominalMargins {
    /// The weakest leg's loop as [`LegMargins`].
    pub fn weakest(&self) -> Option<&LegMargins> {
        self.legs
            .iter()
            .find(|l| l.leg == self.weakest_leg && l.operating_pose == self.weakest_pose)
    }
}

/// Every leg's loop of controller `c` on `instance` at the operating points `ops`.
pub fn leg_margins(
    study: &Study,
    c: &NamedController,
    instance: &InstanceSpec,
    ops: &OperatingPoints,
) -> Vec<LegMargins> {
    let mut done: Vec<(Actuator<f64>, LoopAnalysis)> = Vec::with_capacity(12);
    ops.points
        .iter()
        .map(|op| {
            let (a, reflected, friction) = effective_actuator(instance, op);
            let analysis = match done.iter().find(|(b, _)| *b == a) {
                Some((_, an)) => an.clone(),
                None => {
                    let an = LegLoop::of_study(study, c, &a).analyse();
                    done.push((a, an.clone()));
                    an
                }
            };
            let own = instance.legs[op.leg].actuator;
            LegMargins {
                leg: op.leg + 1,
                operating_pose: op.pose,
                time_s: op.time_s,
                leg_speed_mm_s: op.leg_speed_m_s * 1e3,
                actuator_mass_kg: own.m,
                reflected_mass_kg: reflected,
                effective_mass_kg: a.m,
                actuator_damping_n_s_per_m: own.b,
                friction_damping_n_s_per_m: friction,
                effective_damping_n_s_per_m: a.b,
                analysis,
            }
        })
        .collect()
}

/// The loop of every controller of `study` on its nominal platform (the plant equals
/// the controllers' model), leg by leg at each operating pose, in the study's order.
///
/// ```
/// use hexrobust::analysis::margins::nominal;
/// use hexrobust::study::Study;
/// let study = Study::load(std::path::Path::new("studies/paper.toml")).unwrap();
/// let pi = nominal(&study).into_iter().find(|c| c.controller == "pi").unwrap();
/// assert!(pi.analysis.stable);
/// // crossing −180° near 100 Hz, where the continuous loop F(P s + I)/(s² (m s + b))
/// // with the hold's half-period lag has |L| ≈ 0.0029 (a 50.7 dB margin with the
/// // actuator's 5 kg alone); the payload's reflected mass lowers it a little
/// let m = pi.analysis.margins.unwrap();
/// assert!(m.gain_margin_db.unwrap() < 50.9 && m.gain_margin_db.unwrap() > 49.0);
/// ```
pub fn nominal(study: &Study) -> Vec<NominalMargins> {
    let ops = operating_points(study);
    let instance = study.nominal_instance();
    study
        .controllers
        .iter()
        .map(|c| {
            let legs = leg_margins(study, c, &instance, &ops);
            let weakest = legs
                .iter()
                .min_by(|a, b| weakness(&a.analysis).total_cmp(&weakness(&b.analysis)))
                .cloned();
            let law = LinearLaw::of(&c.controller);
            match weakest {
                Some(w) => NominalMargins {
                    controller: c.name.clone(),
                    law: c.law,
                    linearisation: law.linearisation,
                    analysis: w.analysis.clone(),
                    weakest_leg: w.leg,
                    weakest_pose: w.operating_pose,
                    legs,
                },
                // a path with no pose the Jacobian can invert: the actuator alone
                None => {
                    let lp = LegLoop::of_study(study, c, &study.actuator);
                    NominalMargins {
                        controller: c.name.clone(),
                        law: c.law,
                        linearisation: lp.linearisation,
                        analysis: lp.analyse(),
                        weakest_leg: 1,
                        weakest_pose: OperatingPose::PathStart,
                        legs,
                    }
                }
            }
        })
        .collect()
}

/// A platform's margins under one controller: each over its six legs, the weakest
/// leg's (a platform is as robust as its least robust leg).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlatformMargins {
    /// Every leg's loop stable.
    pub stable: bool,
    /// The least upper gain margin of the legs (dB; +∞ where no leg has one).
    pub gain_margin_db: f64,
    /// The least phase margin of the legs (degrees; +∞ where no leg has a crossover).
    pub phase_margin_deg: f64,
    /// The least disk margin α of the legs.
    pub disk_margin: f64,
    /// The leg (0-based) with the least disk margin.
    pub weakest_leg: usize,
    /// The largest reflected payload mass over the legs and operating poses (kg).
    pub reflected_mass_kg: f64,
    /// The most negative friction damping over the legs and operating poses (N·s/m).
    pub friction_damping_n_s_per_m: f64,
}

/// The margins of the study's controller `c` on the platform `instance` (its per-leg
/// actuators and friction, its payload; the controller keeps its nominal model) at the
/// operating points `ops`.
pub fn platform(
    study: &Study,
    c: &NamedController,
    instance: &InstanceSpec,
    ops: &OperatingPoints,
) -> PlatformMargins {
    let mut out = PlatformMargins {
        stable: true,
        gain_margin_db: f64::INFINITY,
        phase_margin_deg: f64::INFINITY,
        disk_margin: f64::INFINITY,
        weakest_leg: 0,
        reflected_mass_kg: 0.0,
        friction_damping_n_s_per_m: 0.0,
    };
    for lm in leg_margins(study, c, instance, ops) {
        out.reflected_mass_kg = out.reflected_mass_kg.max(lm.reflected_mass_kg);
        out.friction_damping_n_s_per_m = out.friction_damping_n_s_per_m.min(lm.friction_damping_n_s_per_m);
        match lm.analysis.margins {
            None => out.stable = false,
            Some(m) => {
                out.gain_margin_db = out.gain_margin_db.min(m.gain_margin_db.unwrap_or(f64::INFINITY));
                out.phase_margin_deg = out
                    .phase_margin_deg
                    .min(m.phase_margin_deg.unwrap_or(f64::INFINITY));
                if m.disk_margin < out.disk_margin {
                    out.disk_margin = m.disk_margin;
                    out.weakest_leg = lm.leg - 1;
                }
            }
        }
    }
    out
}

/// Type-7 quantiles and the least value of a margin over the stable platforms;
/// `None` for a value that is unbounded (+∞: no crossover) or over no platform.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct MarginQuantiles {
    pub min: Option<f64>,
    pub p5: Option<f64>,
    pub p50: Option<f64>,
    pub p95: Option<f64>,
}

/// The type-7 `p`-quantile of `sorted` (ascending, no NaN, +∞ allowed): `None` for
/// an empty sample or an unbounded quantile.
pub fn quantile_with_infinity(sorted: &[f64], p: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    let h = (n - 1) as f64 * p;
    let lo = h.floor() as usize;
    let frac = h - lo as f64;
    let a = sorted[lo];
    let v = if frac == 0.0 || lo + 1 >= n {
        a
    } else {
        let b = sorted[lo + 1];
        if b.is_infinite() {
            f64::INFINITY
        } else {
            a + frac * (b - a)
        }
    };
    v.is_finite().then_some(v)
}

impl MarginQuantiles {
    fn of(mut v: Vec<f64>) -> MarginQuantiles {
        v.sort_by(f64::total_cmp);
        let q = |p: f64| quantile_with_infinity(&v, p);
        MarginQuantiles {
            min: q(0.0),
            p5: q(0.05),
            p50: q(0.5),
            p95: q(0.95),
        }
    }
}

/// The platform with the least disk margin under one controller.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct WeakestPlatform {
    pub instance: u64,
    /// 1-based, as `instances.csv` numbers legs.
    pub leg: usize,
    pub disk_margin: f64,
}

/// One controller's margins over the sampled platforms (each platform's weakest leg).
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct MarginDistribution {
    /// The controller's name in the study.
    pub controller: String,
    pub law: Law,
    pub linearisation: Linearisation,
    pub platforms: u64,
    /// Platforms with a leg whose linear loop is unstable (left out of the quantiles).
    pub unstable: u64,
    pub gain_margin_db: MarginQuantiles,
    pub phase_margin_deg: MarginQuantiles,
    pub disk_margin: MarginQuantiles,
    /// Each platform's largest reflected payload mass over its legs and operating
    /// poses (kg), over every platform.
    pub reflected_mass_kg: MarginQuantiles,
    /// Each platform's most negative friction damping (the Stribeck slope at the
    /// operating speeds, N·s/m), over every platform.
    pub friction_damping_n_s_per_m: MarginQuantiles,
    /// `None` when no platform is stable.
    pub weakest: Option<WeakestPlatform>,
}

/// The classical margins of a study: on the nominal platform, and over the sampled
/// platforms of a Monte Carlo study.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct ClassicalMargins {
    pub nominal: Vec<NominalMargins>,
    /// Empty for a study without sampled platforms.
    pub platforms: Vec<MarginDistribution>,
}

/// The margins of every controller over the platforms `instances` `(index, sampled
/// values in column order)` of the Monte Carlo study `mc`: each platform is the
/// nominal instance with its values put in ([`MonteCarlo::instance_of_values`]).
/// Platforms are analysed in parallel and gathered in order, so the result does not
/// depend on the thread count.
pub fn over_platforms(
    study: &Study,
    mc: &MonteCarlo,
    instances: &[(u64, &[f64])],
) -> Vec<MarginDistribution> {
    let nominal = study.nominal_instance();
    let ops = operating_points(study);
    let per: Vec<Vec<PlatformMargins>> = instances
        .par_iter()
        .map(|(i, values)| {
            let inst = mc.instance_of_values(&nominal, *i, values);
            study
                .controllers
                .iter()
                .map(|c| platform(study, c, &inst, &ops))
                .collect()
        })
        .collect();
    study
        .controllers
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let stable: Vec<(u64, PlatformMargins)> = per
                .iter()
                .zip(instances)
                .filter(|(p, _)| p[k].stable)
                .map(|(p, (i, _))| (*i, p[k]))
                .collect();
            let weakest = stable
                .iter()
                .min_by(|a, b| a.1.disk_margin.total_cmp(&b.1.disk_margin))
                .map(|(i, p)| WeakestPlatform {
                    instance: *i,
                    leg: p.weakest_leg + 1,
                    disk_margin: p.disk_margin,
                });
            MarginDistribution {
                controller: c.name.clone(),
                law: c.law,
                linearisation: LinearLaw::of(&c.controller).linearisation,
                platforms: instances.len() as u64,
                unstable: (instances.len() - stable.len()) as u64,
                gain_margin_db: MarginQuantiles::of(stable.iter().map(|p| p.1.gain_margin_db).collect()),
                phase_margin_deg: MarginQuantiles::of(stable.iter().map(|p| p.1.phase_margin_deg).collect()),
                disk_margin: MarginQuantiles::of(stable.iter().map(|p| p.1.disk_margin).collect()),
                reflected_mass_kg: MarginQuantiles::of(per.iter().map(|p| p[k].reflected_mass_kg).collect()),
                friction_damping_n_s_per_m: MarginQuantiles::of(
                    per.iter().map(|p| p[k].friction_damping_n_s_per_m).collect(),
                ),
                weakest,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::controller::{ControllerState, Observation, PiGains, SmcParams, SuperTwistingParams};
    use crate::model::plant::{advance, Disturbance, LegState};
    use proptest::prelude::*;

    const T: f64 = 1e-3;

    fn rat(num: &[f64], den: &[f64]) -> Rational {
        Rational {
            num: Poly(num.to_vec()),
            den: Poly(den.to_vec()),
        }
    }

    /// The paper's nominal actuator (studies/paper.toml).
    fn paper_actuator() -> Actuator<f64> {
        Actuator {
            m: 5.0,
            b: 1020.0,
            k: 0.0,
            f_max: 150.0,
        }
    }

    /// An integrator `K T/(z − 1)` (the ZOH of K/s) under a proportional gain: with
    /// `a = k_p K T`, `L = a/(z − 1)`, the closed-loop pole is `1 − a`, so the critical
    /// gain is `2/a` at `z = −1`; `|L| = 1` at `θ_g = 2 asin(a/2)` where `∠L = −90° − θ_g/2`,
    /// so `PM = 90° − asin(a/2)`; `|S − T| = |z − 1 − a| / |z − 1 + a|` is monotone in
    /// `cos θ` and largest at `z = −1`, `(2 + a)/(2 − a)`, so `α = 2 (2 − a)/(2 + a)` and
    /// the disk's upper gain margin `(2 + α)/(2 − α) = 2/a` equals the classical one.
    /// Tolerances: 1e-9 relative, the grid refinement's floor is far below it.
    #[test]
    fn an_integrator_under_a_proportional_gain_has_its_closed_form_margins() {
        for a in [0.01, 0.1, 0.5, 1.0, 1.5, 1.9] {
            let l = rat(&[a], &[-1.0, 1.0]);
            let an = analyse(&l, T);
            assert!(an.stable, "a = {a}");
            assert!(
                (an.largest_pole_magnitude - (1.0 - a).abs()).abs() < 1e-12,
                "a = {a}"
            );
            let m = an.margins.unwrap();
            let close = |got: f64, want: f64, what: &str| {
                assert!(
                    (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                    "a = {a}: {what} {got} vs closed form {want}"
                )
            };
            close(m.gain_margin_db.unwrap(), db(2.0 / a), "GM (dB)");
            close(m.phase_crossover_hz.unwrap(), 0.5 / T, "phase crossover (Hz)");
            assert_eq!(m.lower_gain_margin_db, None, "a = {a}: no lower gain margin");
            close(
                m.phase_margin_deg.unwrap(),
                90.0 - (a / 2.0).asin().to_degrees(),
                "PM (deg)",
            );
            close(
                m.gain_crossover_hz.unwrap(),
                2.0 * (a / 2.0).asin() / (2.0 * PI * T),
                "gain crossover (Hz)",
            );
            let alpha = 2.0 * (2.0 - a) / (2.0 + a);
            close(m.disk_margin, alpha, "disk margin α");
            close(m.disk_gain_margin_db.unwrap()[1], db(2.0 / a), "disk GM (dB)");
            close(
                m.disk_phase_margin_deg,
                2.0 * (alpha / 2.0).atan().to_degrees(),
                "disk PM",
            );
        }
    }

    /// A first-order plant `K/(τ s + 1)` under a hold: `G(z) = K (1 − e)/(z − e)`,
    /// `e = e^{−T/τ}`; with a proportional gain `c = k_p K (1 − e)`, `L = c/(z − e)`, the
    /// pole is `e − c`: critical gain `(1 + e)/c` at `z = −1`; `|L| = 1` where
    /// `cos θ = (1 + e² − c²)/(2e)`, `PM = 180° − ∠(e^{jθ} − e)`; `|S − T|` is monotone
    /// in `cos θ` between `|1 − e − c|/|1 − e + c|` (θ = 0) and `(1 + e + c)/(1 + e − c)`.
    #[test]
    fn a_first_order_plant_has_its_closed_form_margins() {
        for (tau, kp) in [(5e-3, 3.0), (2e-3, 3.0), (1e-2, 12.0), (1e-3, 1.2), (5e-3, 0.5)] {
            let e = (-T / tau).exp();
            let c = kp * (1.0 - e);
            let l = rat(&[c], &[-e, 1.0]);
            let an = analyse(&l, T);
            assert!(an.stable);
            let m = an.margins.unwrap();
            let close = |got: f64, want: f64, what: &str| {
                assert!(
                    (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                    "τ = {tau}, kp = {kp}: {what} {got} vs closed form {want}"
                )
            };
            close(m.gain_margin_db.unwrap(), db((1.0 + e) / c), "GM (dB)");
            let cos = (1.0 + e * e - c * c) / (2.0 * e);
            if c > 1.0 - e {
                let th = cos.acos();
                let pm = 180.0 - (C64::polar(1.0, th) - C64::from(e)).arg().to_degrees();
                close(m.phase_margin_deg.unwrap(), pm, "PM (deg)");
                close(
                    m.gain_crossover_hz.unwrap(),
                    th / (2.0 * PI * T),
                    "gain crossover (Hz)",
                );
            } else {
                assert_eq!(m.phase_margin_deg, None, "|L| < 1 everywhere");
            }
            let dc = ((1.0 - e - c) / (1.0 - e + c)).abs();
            let ny = (1.0 + e + c) / (1.0 + e - c);
            close(m.disk_margin, 2.0 / dc.max(ny), "disk margin α");
        }
    }

    /// `zoh_plant` for `F/(s (m s + b))` against its closed form: with `p = b/m`,
    /// `E = e^{−pT}`, `Φ = [[1, (1 − E)/p], [0, E]]`, `Γ = (F/m)[T/p − (1 − E)/p², (1 − E)/p]`.
    /// Tolerance 1e-13 relative: the series sums to rounding.
    #[test]
    fn the_hold_of_the_paper_actuator_has_its_closed_form() {
        for a in [
            paper_actuator(),
            Actuator {
                m: 40.0,
                b: 300.0,
                k: 0.0,
                f_max: 150.0,
            },
            Actuator {
                m: 0.05,
                b: 2000.0,
                k: 0.0,
                f_max: 10.0,
            },
        ] {
            let (phi, gamma) = zoh_state_space(&a, T);
            let p = a.b / a.m;
            let e = (-p * T).exp();
            let want_phi = [[1.0, (1.0 - e) / p], [0.0, e]];
            let want_gamma = [
                a.f_max / a.m * (T / p - (1.0 - e) / (p * p)),
                a.f_max / a.m * (1.0 - e) / p,
            ];
            for i in 0..2 {
                for j in 0..2 {
                    let (g, w) = (phi[i][j], want_phi[i][j]);
                    assert!(
                        (g - w).abs() <= 1e-13 * w.abs().max(1e-300) + 1e-300,
                        "Φ[{i}][{j}] {g} vs {w}"
                    );
                }
                let (g, w) = (gamma[i], want_gamma[i]);
                assert!((g - w).abs() <= 1e-12 * w.abs(), "Γ[{i}] {g} vs {w}");
            }
        }
    }

    /// `expm3` against nalgebra's matrix exponential (an independent Padé
    /// implementation) on matrices of every size of norm; 1e-12 relative.
    #[test]
    fn the_matrix_exponential_agrees_with_nalgebra() {
        let mut x = 0.3_f64;
        let mut next = || {
            x = (x * 3.7 + 0.11).fract();
            2.0 * x - 1.0
        };
        for scale in [1e-3, 0.1, 1.0, 5.0, 40.0] {
            let m: M3 = std::array::from_fn(|_| std::array::from_fn(|_| scale * next()));
            let got = expm3(&m);
            let want = nalgebra::Matrix3::from_fn(|i, j| m[i][j]).exp();
            let norm = want.amax();
            for i in 0..3 {
                for j in 0..3 {
                    assert!(
                        (got[i][j] - want[(i, j)]).abs() <= 1e-12 * norm,
                        "scale {scale}: [{i}][{j}] {} vs nalgebra {}",
                        got[i][j],
                        want[(i, j)]
                    );
                }
            }
        }
    }

    /// The plant as the kernel integrates it (`plant::advance`, RK4 in substeps, duty
    /// held) against the exact hold, over 200 periods of a varying duty, relative to
    /// the largest motion. At 64 substeps they agree to 1e-10 (RK4's local error at
    /// h = T/64 is ~(h b/m)⁵/120 ≈ 10⁻¹⁴); at the paper's 2 substeps to 2e-6, the size
    /// this module's documentation quotes.
    #[test]
    fn the_kernels_plant_follows_the_exact_hold() {
        let a = Actuator {
            m: 5.0,
            b: 1020.0,
            k: 300.0,
            f_max: 150.0,
        };
        let (phi, gamma) = zoh_state_space(&a, T);
        let duties: Vec<f64> = (0..200).map(|k| ((k as f64) * 0.37).sin() * 0.5).collect();
        for (n_sub, tol) in [(64, 1e-10), (2, 2e-6)] {
            let mut leg = LegState {
                x: 0.1,
                v: 0.0,
                in_contact: false,
            };
            let mut s = [0.1, 0.0];
            let (mut xs, mut vs) = (0.0_f64, 0.0_f64);
            let (mut x_scale, mut v_scale) = (0.0_f64, 0.0_f64);
            for (k, d) in duties.iter().enumerate() {
                advance(
                    &a,
                    &mut leg,
                    *d,
                    0.0,
                    &Disturbance::none(),
                    k as f64 * T,
                    T,
                    n_sub,
                    0.2,
                );
                s = [
                    phi[0][0] * s[0] + phi[0][1] * s[1] + gamma[0] * d,
                    phi[1][0] * s[0] + phi[1][1] * s[1] + gamma[1] * d,
                ];
                xs = xs.max((leg.x - s[0]).abs());
                vs = vs.max((leg.v - s[1]).abs());
                x_scale = x_scale.max((s[0] - 0.1).abs());
                v_scale = v_scale.max(s[1].abs());
            }
            eprintln!(
                "{n_sub} substeps: x off by {:.3e}, v by {:.3e} of the motion",
                xs / x_scale,
                vs / v_scale
            );
            assert!(
                xs <= tol * x_scale,
                "{n_sub} substeps: x off by {xs} m (motion {x_scale} m)"
            );
            assert!(
                vs <= tol * v_scale,
                "{n_sub} substeps: v off by {vs} m/s (motion {v_scale} m/s)"
            );
        }
    }

    /// A sequence through a rational filter `N/D` (zero initial state): the difference
    /// equation `Σ D_i y_{k−n+i} = Σ N_i u_{k−n+i}`.
    fn filter(r: &Rational, u: &[f64]) -> Vec<f64> {
        let n = r.den.0.len() - 1;
        let mut y = vec![0.0; u.len()];
        for k in 0..u.len() {
            let mut acc = 0.0;
            for (i, c) in r.num.0.iter().enumerate() {
                if k + i >= n {
                    acc += c * u[k + i - n];
                }
            }
            for i in 0..n {
                if k + i >= n {
                    acc -= r.den.0[i] * y[k + i - n];
                }
            }
            y[k] = acc / r.den.0[n];
        }
        y
    }

    /// A nominal Coulomb term F̂_c tanh(v̂/w) enters the linearised law as −F̂_c/(w F_max)
    /// of velocity gain (its slope at rest), on both surface laws; none leaves the law
    /// as it was.
    #[test]
    fn a_coulomb_term_enters_the_velocity_gain() {
        let coulomb = crate::model::controller::smc::CoulombModel {
            force: 1.5,
            width: 2e-3,
        };
        for c in paper_controllers().into_iter().skip(1) {
            let with = match c {
                Controller::Smc(p) => Controller::Smc(SmcParams { coulomb, ..p }),
                Controller::SuperTwisting(p) => {
                    Controller::SuperTwisting(SuperTwistingParams { coulomb, ..p })
                }
                Controller::Pi(_) => unreachable!(),
            };
            let f_max = match c {
                Controller::Smc(p) => p.model.f_max,
                Controller::SuperTwisting(p) => p.model.f_max,
                Controller::Pi(_) => unreachable!(),
            };
            let (a, b) = (LinearLaw::of(&c), LinearLaw::of(&with));
            assert!((b.a_v - a.a_v + 1.5 / 2e-3 / f_max).abs() < 1e-12, "{a:?} {b:?}");
            assert_eq!((a.a_x, a.a_i), (b.a_x, b.a_i));
        }
    }

    /// The PI's firmware form in the linear loop: the leak moves the integrator's pole
    /// to `e^{−λT}` and weights the error by `(1 − e^{−λT})/λ` (the loop's gain at
    /// z = 1, the integrator's DC gain, is `a_i/λ` instead of infinite), and λ = 0
    /// gives the pure integrator's transfer exactly; the deadbands and the anti-windup,
    /// which act only inside the deadbands or in saturation, leave the linear loop —
    /// and so the margins — as they were.
    #[test]
    fn the_pi_leak_moves_the_integrator_pole_and_the_deadbands_do_not_enter() {
        use crate::model::controller::pi::AntiWindup;
        let plain = PiGains::<f64>::from_mm(0.04, 0.02);
        let alpha = 0.17;
        let k0 = LinearLaw::of(&Controller::Pi(plain)).transfer(alpha, T);
        assert_eq!(k0.den.0, vec![-1.0, 1.0]);
        let lambda = 3.0;
        let leaky = PiGains {
            leak_per_s: lambda,
            ..plain
        };
        let k = LinearLaw::of(&Controller::Pi(leaky)).transfer(alpha, T);
        let rho = (-lambda * T).exp();
        assert!((k.den.0[0] + rho).abs() < 1e-15 && k.den.0[1] == 1.0, "{k:?}");
        // K(1) = P + I c/(1 − ρ) = P + I/λ
        let at_one = k.num.0.iter().sum::<f64>() / k.den.0.iter().sum::<f64>();
        let want = plain.p_per_m + plain.i_per_m_s / lambda;
        assert!((at_one - want).abs() < 1e-9 * want, "{at_one} vs {want}");
        let plant = paper_actuator();
        for form in [
            PiGains {
                deadband_m: 0.3e-3,
                ..plain
            },
            PiGains {
                output_deadband: 0.02,
                ..plain
            },
            PiGains {
                anti_windup: AntiWindup::Conditional,
                ..plain
            },
            PiGains {
                anti_windup: AntiWindup::Off,
                ..plain
            },
        ] {
            let a = LegLoop::new(&Controller::Pi(plain), &plant, alpha, T).analyse();
            let b = LegLoop::new(&Controller::Pi(form), &plant, alpha, T).analyse();
            assert_eq!(a, b, "{form:?}");
        }
        // a leak slower than the loop changes the margins little, and only a little
        let a = LegLoop::new(&Controller::Pi(plain), &plant, alpha, T).analyse();
        let b = LegLoop::new(
            &Controller::Pi(PiGains {
                leak_per_s: 0.1,
                ..plain
            }),
            &plant,
            alpha,
            T,
        )
        .analyse();
        assert_ne!(a, b);
        eprintln!("paper PI: {a:?}\nwith a 0.1 /s leak: {b:?}");
    }

    fn paper_controllers() -> Vec<Controller<f64>> {
        let model = paper_actuator();
        vec![
            Controller::Pi(PiGains::from_mm(0.04, 0.02)),
            Controller::Smc(SmcParams {
                lambda_p: 400.0,
                lambda_i: 20.0,
                eta: 0.13,
                phi: 0.25,
                switching: Switching::Tanh,
                model,
                coulomb: crate::model::controller::smc::CoulombModel::none(),
            }),
            Controller::Smc(SmcParams {
                lambda_p: 400.0,
                lambda_i: 20.0,
                eta: 0.13,
                phi: 0.25,
                switching: Switching::Sign,
                model,
                coulomb: crate::model::controller::smc::CoulombModel::none(),
            }),
            Controller::SuperTwisting(SuperTwistingParams {
                lambda_p: 400.0,
                lambda_i: 20.0,
                k1: 0.1,
                k2: 1.0,
                model: Actuator { k: 250.0, ..model },
                coulomb: crate::model::controller::smc::CoulombModel::none(),
            }),
        ]
    }

    /// `K(z)` is the law as implemented: a small deviation sequence around a held
    /// set-point through the real sensor (`Sensor::sample`, 48 bits so that the
    /// quantiser is unity to 10⁻¹⁴ m) and the real `Controller::step` gives the duty
    /// `−K(z)` gives, less the duty at the set-point itself. For the laws that switch,
    /// the test removes the switching term (η = 0 for sgn; k₁ = k₂ = 0 for
    /// super-twisting), since the linear loop is their equivalent control. Tolerance:
    /// 1e-6 of the largest duty (tanh's cubic term at |s/φ| ≤ 10⁻³ is 3·10⁻⁷ relative).
    #[test]
    fn the_linear_law_is_the_implemented_one() {
        let sensor = Sensor::<f64>::new(48, 0.2032, 30.0, T);
        // and the PI with a leak fast enough to show within the 400 samples (1/λ = 50 ms)
        let leaky = Controller::Pi(PiGains {
            leak_per_s: 20.0,
            ..PiGains::from_mm(0.04, 0.02)
        });
        for c in paper_controllers().into_iter().chain([leaky]) {
            let c = match c {
                Controller::Smc(p) if p.switching == Switching::Sign => {
                    Controller::Smc(SmcParams { eta: 0.0, ..p })
                }
                Controller::SuperTwisting(p) => Controller::SuperTwisting(SuperTwistingParams {
                    k1: 0.0,
                    k2: 0.0,
                    ..p
                }),
                other => other,
            };
            let law = LinearLaw::of(&c).transfer(sensor.alpha, T);
            let x_d = 0.1;
            let dev: Vec<f64> = (0..400)
                .map(|k| {
                    if k < 3 {
                        0.0
                    } else {
                        2e-7 * ((k as f64) * 0.21).sin() + 1e-7 * ((k as f64) * 0.031).cos()
                    }
                })
                .collect();
            let run = |dev: &[f64]| -> Vec<f64> {
                let mut ss = sensor.start(sensor.read(x_d, 0.0));
                let mut cs = ControllerState::default();
                dev.iter()
                    .map(|d| {
                        let (x, v) = sensor.sample(&mut ss, x_d + d, 0.0);
                        let obs = Observation {
                            x,
                            v,
                            x_d,
                            v_d: 0.0,
                            a_d: 0.0,
                            p_est: 0.0,
                        };
                        c.step(&mut cs, &obs, T).unsaturated
                    })
                    .collect()
            };
            let at_rest = run(&vec![0.0; dev.len()]);
            let got: Vec<f64> = run(&dev).iter().zip(&at_rest).map(|(a, b)| a - b).collect();
            let want: Vec<f64> = filter(&law, &dev).iter().map(|y| -y).collect();
            let scale = want.iter().map(|v| v.abs()).fold(0.0, f64::max);
            for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (g - w).abs() <= 1e-6 * scale,
                    "{:?}: step {k}: the law gives {g}, −K(z) {w} (scale {scale})",
                    c.law()
                );
            }
        }
    }

    /// The whole loop, in the kernel's order within a step (sample, control, then the
    /// plant advanced with the duty held, 2 RK4 substeps), against the closed loop of
    /// `K(z)` and the exact `G(z)`. Each starts at rest on the set-point with the leg
    /// moving at 0.1 mm/s (so the sensor and the law start from the zero state the
    /// linear filters assume) and plant parameters off the controller's model. A
    /// computation delay that the linear loop lacked, or one too many, would part them
    /// by the order of the response itself. They agree to about 3e-7 of the largest
    /// deviation, the RK4 error's size at 2 substeps; the bound allows 1e-5.
    #[test]
    fn the_linear_loop_is_the_kernels_loop() {
        let sensor = Sensor::<f64>::new(48, 0.2032, 30.0, T);
        let plant = Actuator {
            m: 5.75,
            b: 900.0,
            k: 0.0,
            f_max: 140.0,
        };
        let (phi, gamma) = zoh_state_space(&plant, T);
        for c in paper_controllers().into_iter().take(2) {
            let lp = LegLoop::new(&c, &plant, sensor.alpha, T);
            let (x_d, v0) = (0.1, 1e-4);
            let mut leg = LegState {
                x: x_d,
                v: v0,
                in_contact: false,
            };
            let mut ss = sensor.start(sensor.read(x_d, 0.0));
            let mut cs = ControllerState::default();
            let mut s = [0.0, v0];
            let mut xin = Vec::new();
            let (mut worst, mut scale) = (0.0_f64, 0.0_f64);
            for k in 0..600 {
                let (x, v) = sensor.sample(&mut ss, leg.x, 0.0);
                let obs = Observation {
                    x,
                    v,
                    x_d,
                    v_d: 0.0,
                    a_d: 0.0,
                    p_est: 0.0,
                };
                let d = c.step(&mut cs, &obs, T).unsaturated;
                advance(
                    &plant,
                    &mut leg,
                    d,
                    0.0,
                    &Disturbance::none(),
                    k as f64 * T,
                    T,
                    2,
                    0.2,
                );
                xin.push(s[0]);
                let dl = -filter(&lp.controller, &xin)[k];
                s = [
                    phi[0][0] * s[0] + phi[0][1] * s[1] + gamma[0] * dl,
                    phi[1][0] * s[0] + phi[1][1] * s[1] + gamma[1] * dl,
                ];
                worst = worst.max((leg.x - x_d - s[0]).abs());
                scale = scale.max(s[0].abs());
            }
            assert!(
                worst <= 1e-5 * scale,
                "{:?}: the loops part by {worst} m (largest deviation {scale} m)",
                c.law()
            );
        }
    }

    /// `roots` against nalgebra's eigenvalues of the companion matrix, on random
    /// polynomials of degree 1–7: every root matched to 1e-8 of the roots' scale
    /// (simple roots; Aberth's error is at the rounding floor times the conditioning).
    #[test]
    fn roots_agree_with_the_companion_matrix() {
        let mut x = 0.123_f64;
        let mut next = || {
            x = (x * 9.77 + 0.31).fract();
            2.0 * x - 1.0
        };
        for n in 1..=7 {
            for _ in 0..20 {
                let mut c: Vec<f64> = (0..=n).map(|_| next()).collect();
                c[n] = 1.0 + next().abs();
                let got = Poly(c.clone()).roots();
                let comp = nalgebra::DMatrix::from_fn(n, n, |i, j| {
                    if i == 0 {
                        -c[n - 1 - j] / c[n]
                    } else if i == j + 1 {
                        1.0
                    } else {
                        0.0
                    }
                });
                let want = comp.complex_eigenvalues();
                let scale = want.iter().map(|w| w.norm()).fold(1.0, f64::max);
                for w in want.iter() {
                    let near = got
                        .iter()
                        .map(|g| (C64::new(w.re, w.im) - *g).abs())
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        near <= 1e-8 * scale,
                        "degree {n}, {c:?}: eigenvalue {w} has no root near ({near})"
                    );
                }
            }
        }
    }

    /// The loop of a second-order plant under a PI (the paper's structure) with
    /// random parameters.
    fn random_loop(m: f64, b: f64, k: f64, p: f64, i: f64, filter_hz: f64, a_v: f64) -> Rational {
        let plant = Actuator {
            m,
            b,
            k,
            f_max: 150.0,
        };
        let law = LinearLaw {
            a_v,
            a_x: p,
            a_i: i,
            leak_per_s: 0.0,
            linearisation: Linearisation::WholeLaw,
        };
        let alpha = 1.0 - (-2.0 * PI * filter_hz * T).exp();
        law.transfer(alpha, T).mul(&zoh_plant(&plant, T))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        /// Scaling a stable loop's gain by its gain margin puts a closed-loop pole on
        /// the unit circle (1e-6), a little less keeps every pole inside and a little
        /// more puts one outside (±0.1 % of the gain); the same at the lower margin.
        /// And the disk margin's gain and phase margins never exceed the classical ones
        /// (1e-9 slack for rounding), and every real gain inside the disk's gain
        /// interval keeps the loop stable.
        #[test]
        fn the_gain_margin_is_where_a_pole_reaches_the_unit_circle(
            m in 0.5f64..50.0,
            b in 10.0f64..3000.0,
            k in prop_oneof![Just(0.0), 0.0f64..5e4],
            p in 1.0f64..400.0,
            i in prop_oneof![Just(0.0), 1.0f64..2e4],
            filter_hz in 5.0f64..200.0,
            a_v in prop_oneof![Just(0.0), -5.0f64..10.0],
        ) {
            let l = random_loop(m, b, k, p, i, filter_hz, a_v);
            let an = analyse(&l, T);
            prop_assume!(an.stable);
            let mg = an.margins.unwrap();
            let largest = |g: f64| l.characteristic(g).roots().iter().map(|r| r.abs()).fold(0.0, f64::max);
            let on_circle = |g: f64| {
                l.characteristic(g).roots().iter().map(|r| (r.abs() - 1.0).abs()).fold(f64::INFINITY, f64::min)
            };
            for gm in [mg.gain_margin_db, mg.lower_gain_margin_db].into_iter().flatten() {
                let g = 10f64.powf(gm / 20.0);
                prop_assert!(on_circle(g) < 1e-6, "GM {gm} dB: nearest pole off the circle by {}", on_circle(g));
                let (inside, outside) = if g > 1.0 { (g * 0.999, g * 1.001) } else { (g * 1.001, g * 0.999) };
                prop_assert!(largest(inside) < 1.0, "GM {gm} dB: gain {inside} already unstable ({})", largest(inside));
                prop_assert!(largest(outside) > 1.0, "GM {gm} dB: gain {outside} still stable ({})", largest(outside));
            }
            let tol = 1e-9;
            if let Some([lo, hi]) = mg.disk_gain_margin_db {
                if let Some(gm) = mg.gain_margin_db {
                    prop_assert!(hi <= gm + tol, "disk GM {hi} dB above the classical {gm} dB");
                }
                if let Some(lgm) = mg.lower_gain_margin_db {
                    prop_assert!(lo >= lgm - tol, "disk lower GM {lo} dB below the classical {lgm} dB");
                }
                for f in [0.99, 0.5, 0.0, -0.5, -0.99] {
                    let g = 10f64.powf(if f > 0.0 { hi * f } else { -lo * f } / 20.0);
                    prop_assert!(largest(g) < 1.0, "gain {g} inside the disk [{lo}, {hi}] dB is unstable");
                }
            }
            if let Some(pm) = mg.phase_margin_deg {
                prop_assert!(mg.disk_phase_margin_deg <= pm.abs() + tol, "disk PM {} above |PM| {pm}", mg.disk_phase_margin_deg);
            }
        }
    }

    /// A phase perturbation of the phase margin puts `L` on −1 at the gain
    /// crossover, and `|L| = 1` there (1e-9).
    #[test]
    fn the_phase_margin_is_the_rotation_onto_minus_one() {
        let l = random_loop(5.0, 1020.0, 0.0, 40.0, 20.0, 30.0, 0.0);
        let m = analyse(&l, T).margins.unwrap();
        let theta = 2.0 * PI * m.gain_crossover_hz.unwrap() * T;
        let v = at(&l, theta) * C64::polar(1.0, -m.phase_margin_deg.unwrap().to_radians());
        assert!((v - C64::from(-1.0)).abs() < 1e-9, "L e^(−j PM) = {v:?}");
    }

    /// The paper's laws on their own model are stable with positive margins. (The
    /// super-twisting law of [`paper_controllers`] assumes a stiffness the plant does
    /// not have: its equivalent control then feeds back `(m₀λ_I − k₀) x̂ < 0`, and the
    /// loop is unstable, as the continuous loop `m s² + m₀λ_P s + m₀λ_I − k₀` is.)
    #[test]
    fn the_paper_controllers_loops_are_stable_with_finite_margins() {
        for c in paper_controllers() {
            let wrong_stiffness = matches!(c, Controller::SuperTwisting(_));
            let lp = LegLoop::new(&c, &paper_actuator(), 1.0 - (-2.0 * PI * 30.0 * T).exp(), T);
            let an = lp.analyse();
            if wrong_stiffness {
                assert!(
                    !an.stable && an.margins.is_none(),
                    "{:?}: poles {:?}",
                    c.law(),
                    an.closed_loop_poles
                );
                let real = an.closed_loop_poles.iter().find(|p| p[1] == 0.0 && p[0] > 1.0);
                // (`roots` returns a real root with a zero imaginary part)
                assert!(real.is_some(), "a real pole outside: {:?}", an.closed_loop_poles);
                continue;
            }
            assert!(an.stable, "{:?}: poles {:?}", c.law(), an.closed_loop_poles);
            let m = an.margins.unwrap();
            assert!(m.gain_margin_db.is_some_and(|g| g > 0.0), "{:?}: {m:?}", c.law());
            assert!(
                m.phase_margin_deg.is_some_and(|p| p > 0.0),
                "{:?}: {m:?}",
                c.law()
            );
        }
    }

    /// An unstable loop reports no margins: `L = 2.5/(z − 1)` has its pole at −1.5.
    #[test]
    fn an_unstable_loop_has_no_margins() {
        let an = analyse(&rat(&[2.5], &[-1.0, 1.0]), T);
        assert!(!an.stable);
        assert!((an.largest_pole_magnitude - 1.5).abs() < 1e-12);
        assert_eq!(an.margins, None);
    }

    /// Over sampled platforms each platform counts by its weakest leg, the quantiles
    /// are the type-7 quantiles of those, the result does not depend on the thread
    /// count, and a platform with a leg wired backwards (F < 0: positive feedback)
    /// counts as unstable and is left out of the quantiles.
    #[test]
    fn platforms_count_by_their_weakest_leg() {
        let study = Study::parse(
            include_str!("../../studies/robustness.toml"),
            std::path::Path::new("studies/robustness.toml"),
        )
        .unwrap();
        let mc = study.montecarlo.clone().unwrap();
        let sampler = mc.sampler(12).unwrap();
        let nominal = study.nominal_instance();
        let mut drawn: Vec<(u64, Vec<f64>)> = (0..12)
            .map(|i| (i, mc.instance(&sampler, &nominal, i).1))
            .collect();
        // instance 11 with leg 3's force reversed: F is a sampled per-leg column
        let col = mc
            .columns()
            .iter()
            .position(|c| c == "actuator.force_max_n[3]")
            .unwrap();
        drawn[11].1[col] = -drawn[11].1[col];
        let rows: Vec<(u64, &[f64])> = drawn.iter().map(|(i, v)| (*i, v.as_slice())).collect();
        let d = over_platforms(&study, &mc, &rows);
        let single = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| over_platforms(&study, &mc, &rows));
        assert_eq!(d, single, "the same on one thread");
        for (k, c) in study.controllers.iter().enumerate() {
            assert_eq!((d[k].platforms, d[k].unstable), (12, 1), "{}", c.name);
            let mut gms = Vec::new();
            let ops = operating_points(&study);
            for (i, v) in &rows[..11] {
                let inst = mc.instance_of_values(&nominal, *i, v);
                let legs: Vec<Margins> = ops
                    .points
                    .iter()
                    .map(|op| {
                        LegLoop::of_study(&study, c, &effective_actuator(&inst, op).0)
                            .analyse()
                            .margins
                            .unwrap()
                    })
                    .collect();
                let gm = legs
                    .iter()
                    .map(|m| m.gain_margin_db.unwrap())
                    .fold(f64::INFINITY, f64::min);
                let p = platform(&study, c, &inst, &ops);
                assert_eq!(p.gain_margin_db, gm, "{} #{i}", c.name);
                let disk = legs.iter().map(|m| m.disk_margin).fold(f64::INFINITY, f64::min);
                assert_eq!(p.disk_margin, disk, "{} #{i}", c.name);
                assert!(ops
                    .points
                    .iter()
                    .zip(&legs)
                    .any(|(op, m)| op.leg == p.weakest_leg && m.disk_margin == disk));
                gms.push(gm);
            }
            gms.sort_by(f64::total_cmp);
            let q = |p: f64| Some(crate::analysis::stats::quantile_sorted(&gms, p));
            let want = MarginQuantiles {
                min: q(0.0),
                p5: q(0.05),
                p50: q(0.5),
                p95: q(0.95),
            };
            assert_eq!(d[k].gain_margin_db, want, "{}", c.name);
        }
        let reversed = mc.instance_of_values(&nominal, 11, &drawn[11].1);
        let ops = operating_points(&study);
        assert!(!platform(&study, &study.controllers[0], &reversed, &ops).stable);
    }

    /// The quantile with +∞ values agrees with the statistics module's type-7 quantile
    /// on finite data, and is unbounded where it reaches an infinite value.
    #[test]
    fn quantiles_with_infinity() {
        let v = [1.0, 2.0, 4.0, 8.0, 9.5];
        for p in [0.0, 0.05, 0.5, 0.95, 1.0] {
            assert_eq!(
                quantile_with_infinity(&v, p),
                Some(crate::analysis::stats::quantile_sorted(&v, p)),
                "p = {p}"
            );
        }
        let w = [1.0, 2.0, f64::INFINITY];
        assert_eq!(quantile_with_infinity(&w, 0.5), Some(2.0));
        assert_eq!(quantile_with_infinity(&w, 0.95), None);
        assert_eq!(quantile_with_infinity(&[], 0.5), None);
    }

    fn paper_study() -> Study {
        Study::parse(
            include_str!("../../studies/paper.toml"),
            std::path::Path::new("studies/paper.toml"),
        )
        .unwrap()
    }

    fn by_name<'a>(m: &'a [NominalMargins], name: &str) -> &'a NominalMargins {
        m.iter().find(|c| c.controller == name).unwrap()
    }

    /// With no payload every leg's loop is the actuator's own at the path start (at
    /// rest: the Stribeck slope is 0 there, and with no reflected mass the largest
    /// one is the first frame's), bit for bit the actuator-only loop.
    #[test]
    fn zero_payload_gives_the_actuator_only_margins_exactly() {
        let mut study = paper_study();
        study.payload_kg = 0.0;
        for nm in nominal(&study) {
            let c = study.controller(&nm.controller).unwrap();
            let alone = LegLoop::of_study(&study, c, &study.actuator).analyse();
            assert_eq!(nm.analysis, alone, "{}", nm.controller);
            assert_eq!(nm.legs.len(), 12);
            for l in &nm.legs {
                assert_eq!(l.reflected_mass_kg, 0.0);
                assert_eq!(l.friction_damping_n_s_per_m, 0.0);
                assert_eq!(l.analysis, alone, "{} leg {}", nm.controller, l.leg);
            }
        }
    }

    /// A heavier payload adds reflected mass to every leg (twice the payload, twice
    /// the reflected mass), the margins change, and they are those of the
    /// actuator-only loop with the leg's mass and damping put in by hand. The phase
    /// margin falls for both laws (more mass, more lag at the gain crossover); the
    /// gain margin moves either way (measured: PI 50.67 → 50.59 dB, SMC 28.71 → 31.63
    /// dB, as the phase crossover moves), so only the phase margin's direction is
    /// asserted.
    #[test]
    fn a_heavier_payload_changes_the_margins_as_a_larger_mass_does() {
        let light = paper_study();
        let mut heavy = paper_study();
        heavy.payload_kg = 2.0 * light.payload_kg;
        let (ml, mh) = (nominal(&light), nominal(&heavy));
        for name in ["pi", "smc"] {
            let (a, b) = (by_name(&ml, name), by_name(&mh, name));
            for (la, lb) in a.legs.iter().zip(&b.legs) {
                assert!(lb.reflected_mass_kg > la.reflected_mass_kg && la.reflected_mass_kg > 0.0);
                assert!((lb.reflected_mass_kg - 2.0 * la.reflected_mass_kg).abs() < 1e-12);
            }
            let (ga, gb) = (a.analysis.margins.unwrap(), b.analysis.margins.unwrap());
            assert_ne!(ga, gb, "{name}: the payload changes the numbers");
            // the direction of each margin is that of the actuator-only loop with the
            // weakest leg's mass and damping put in by hand
            let c = light.controller(name).unwrap();
            let by_hand = |w: &LegMargins| {
                LegLoop::of_study(&light, c, &w.effective_actuator(0.0, 150.0))
                    .analyse()
                    .margins
                    .unwrap()
            };
            let (ha, hb) = (by_hand(a.weakest().unwrap()), by_hand(b.weakest().unwrap()));
            assert_eq!(
                (ha, hb),
                (ga, gb),
                "{name}: the loop is the actuator with the leg's m and b"
            );
            let sign = |x: f64| x.total_cmp(&0.0);
            assert_eq!(
                sign(gb.phase_margin_deg.unwrap() - ga.phase_margin_deg.unwrap()),
                std::cmp::Ordering::Less,
                "{name}: {ga:?} → {gb:?}"
            );
            assert!(gb.disk_margin != ga.disk_margin, "{name}");
            println!(
                "{name}: payload {} → {} kg: GM {:.3} → {:.3} dB, PM {:.3} → {:.3}°, disk {:.4} → {:.4}",
                light.payload_kg,
                heavy.payload_kg,
                ga.gain_margin_db.unwrap(),
                gb.gain_margin_db.unwrap(),
                ga.phase_margin_deg.unwrap(),
                gb.phase_margin_deg.unwrap(),
                ga.disk_margin,
                gb.disk_margin
            );
        }
    }

    /// The paper's geometry is mirror-symmetric in the x–z plane (legs 1–6, 2–5, 3–4),
    /// and so is the path's start pose and a payload centred on the z axis: the pairs
    /// get the same reflected mass and the same margins there.
    #[test]
    fn mirror_symmetric_legs_have_equal_margins() {
        let study = paper_study();
        assert_eq!(study.com_offset_m[1], 0.0);
        for nm in nominal(&study) {
            let start: Vec<&LegMargins> = nm
                .legs
                .iter()
                .filter(|l| l.operating_pose == OperatingPose::PathStart)
                .collect();
            assert_eq!(start.len(), 6);
            for (i, j) in [(0, 5), (1, 4), (2, 3)] {
                let (a, b) = (start[i], start[j]);
                assert!(
                    (a.reflected_mass_kg - b.reflected_mass_kg).abs() < 1e-12 * a.reflected_mass_kg,
                    "{} legs {} and {}: {} vs {}",
                    nm.controller,
                    a.leg,
                    b.leg,
                    a.reflected_mass_kg,
                    b.reflected_mass_kg
                );
                let (ma, mb) = (a.analysis.margins.unwrap(), b.analysis.margins.unwrap());
                assert!((ma.gain_margin_db.unwrap() - mb.gain_margin_db.unwrap()).abs() < 1e-9);
                assert!((ma.phase_margin_deg.unwrap() - mb.phase_margin_deg.unwrap()).abs() < 1e-9);
                assert!((ma.disk_margin - mb.disk_margin).abs() < 1e-9);
            }
            // the legs of different pairs do differ at the start (x = −50 mm)
            assert!((start[0].reflected_mass_kg - start[1].reflected_mass_kg).abs() > 1e-6);
        }
    }

    /// The Stribeck slope is the derivative of the friction's own curve (a central
    /// difference of `FrictionParams::stribeck`, 1e-6 relative), 0 at rest, and
    /// largest in magnitude at `|v| = v_s/√2`, where it is `−√2 (F_s − F_c) e^{−½}/v_s`.
    #[test]
    fn the_stribeck_slope_is_the_curves_derivative() {
        let p = FrictionParams {
            coulomb_n: 1.0,
            breakaway_n: 1.67,
            stribeck_velocity_m_s: 2e-3,
            forward_efficiency: 0.5,
            backdrive_efficiency: -0.1,
        };
        assert_eq!(stribeck_damping_n_s_per_m(&p, 0.0), 0.0);
        assert_eq!(stribeck_damping_n_s_per_m(&FrictionParams::none(), 0.01), 0.0);
        for v in [1e-4f64, 1e-3, 2e-3, 5e-3, -3e-3] {
            let h = 1e-7;
            let fd = (p.stribeck(v.abs() + h) - p.stribeck(v.abs() - h)) / (2.0 * h);
            let got = stribeck_damping_n_s_per_m(&p, v);
            assert!((got - fd).abs() < 1e-6 * fd.abs(), "{v}: {got} vs {fd}");
        }
        let peak = stribeck_damping_n_s_per_m(&p, 2e-3 / 2f64.sqrt());
        let want = -(2f64.sqrt()) * 0.67 * (-0.5f64).exp() / 2e-3;
        assert!((peak - want).abs() < 1e-12 * want.abs());
        for v in [0.5e-3, 1e-3, 1.6e-3, 2e-3] {
            assert!(stribeck_damping_n_s_per_m(&p, v) >= peak);
        }
    }
}
