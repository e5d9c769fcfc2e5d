//! Summary statistics and confidence intervals for Monte Carlo studies.
//!
//! # Mathematics
//!
//! Let `x_1, …, x_n` be a sample and `x_(1) ≤ … ≤ x_(n)` its order statistics.
//!
//! **Mean and its interval.** The sample mean is `x̄ = (1/n) Σ x_i`, the sum of squared
//! deviations `M₂ = Σ (x_i − x̄)²` and the sample standard deviation `s = √(M₂ / (n − 1))`.
//! The two-sided Student-t interval of level `1 − α` for the mean is
//!
//! ```text
//!     x̄ ± t_{1−α/2, n−1} · s / √n
//! ```
//!
//! with `t_{q, ν}` the `q`-quantile of Student's t with `ν` degrees of freedom. It is exact
//! for normal data and asymptotically right for any distribution with finite variance.
//! Only the 95 % level is used here (`t_{0.975, 4} = 2.776445105…`).
//!
//! **Streaming moments.** Welford's recurrence adds one value at a time,
//!
//! ```text
//!     n ← n + 1,   δ = x − x̄,   x̄ ← x̄ + δ / n,   M₂ ← M₂ + δ · (x − x̄),
//! ```
//!
//! and two accumulators `(n_a, x̄_a, M₂,a)` and `(n_b, x̄_b, M₂,b)` merge as (Chan, Golub and
//! LeVeque, 1979)
//!
//! ```text
//!     n = n_a + n_b,   δ = x̄_b − x̄_a,   x̄ = x̄_a + δ · n_b / n,
//!     M₂ = M₂,a + M₂,b + δ² · n_a · n_b / n,
//! ```
//!
//! so shards of a study (threads, GPU batches, machines) combine exactly as if the values
//! had been accumulated in one pass.
//!
//! **Sample quantiles.** [`quantile_sorted`] is Hyndman and Fan's type 7 (the default of R and
//! of numpy): with `h = (n − 1) p` (0-based) and `j = ⌊h⌋`,
//!
//! ```text
//!     Q(p) = x_(j+1) + (h − j) · (x_(j+2) − x_(j+1)).
//! ```
//!
//! **Distribution-free interval for a quantile.** For a continuous distribution with
//! `p`-quantile `ξ_p`, the number `B` of observations `≤ ξ_p` is Binomial(n, p), and for
//! `l < u`
//!
//! ```text
//!     P(x_(l) ≤ ξ_p ≤ x_(u)) = P(l ≤ B ≤ u − 1) = F(u − 1) − F(l − 1),
//! ```
//!
//! `F` the Binomial(n, p) CDF, whatever the distribution (for discrete distributions the
//! closed interval covers at least this often). [`quantile_ci_sorted`] takes the pair with
//! equal tail budgets: `l` the largest with `P(B < l) ≤ α/2` and `u` the smallest with
//! `P(B ≥ u) ≤ α/2`. For `n = 100`, `p = 0.5` this gives `(x_(40), x_(61))` with coverage
//! 0.9648. When one tail cannot be met inside the sample (extreme `p`, small `n`), that
//! end is pinned to `x_(1)` or `x_(n)` and the other end gets the remaining budget; when
//! even that fails, there is no interval.
//!
//! **Binomial proportions.** The Clopper–Pearson interval for `k` successes in `n` trials
//! inverts the two one-sided binomial tests; by the Beta–Binomial identity
//!
//! ```text
//!     lower = B⁻¹(α/2; k, n − k + 1)       (0 when k = 0),
//!     upper = B⁻¹(1 − α/2; k + 1, n − k)   (1 when k = n),
//! ```
//!
//! `B⁻¹(q; a, b)` the `q`-quantile of Beta(a, b). With no successes the upper bound has the
//! closed form `1 − (α/2)^{1/n}` (and symmetrically the lower bound is `(α/2)^{1/n}` when
//! `k = n`), which is what is computed in those cases.
//!
//! **Rank correlation.** Spearman's ρ is the Pearson correlation of the ranks, ties
//! receiving the average of the ranks they span:
//!
//! ```text
//!     ρ = Σ (r_i − r̄)(q_i − q̄) / √(Σ (r_i − r̄)² · Σ (q_i − q̄)²).
//! ```
//!
//! # Failure as values
//!
//! Nothing here panics on empty or degenerate input: functions return `None` (or NaN where
//! the signature is a bare `f64`, documented per function) when the statistic does not
//! exist. Non-finite values (NaN, ±∞) are excluded by [`summarize`] and [`convergence`] and
//! counted where the result has room for it.

use serde::{Deserialize, Serialize};
use statrs::distribution::{Beta, Binomial, ContinuousCDF, DiscreteCDF, Normal, StudentsT};

/// The probabilities at which [`summarize`] reports quantiles.
pub const SUMMARY_QUANTILES: [f64; 4] = [0.05, 0.5, 0.95, 0.99];

/// The confidence level of every interval that [`summarize`], [`convergence`],
/// [`mean_ci_half_width`] and [`Welford::ci_half_width`] report.
pub const LEVEL: f64 = 0.95;

/// Summary of a sample of f64 values (NaN values are excluded and counted separately).
///
/// Infinite values are excluded too and counted in [`nan_count`](Summary::nan_count): a
/// mean or standard deviation with an infinity in it carries no information.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Summary {
    /// Number of finite values summarised.
    pub n: usize,
    /// Number of excluded non-finite values (NaN or ±∞).
    pub nan_count: usize,
    /// Sample mean `x̄`.
    pub mean: f64,
    /// 95 % Student-t interval of the mean, `x̄ ± t_{0.975, n−1} s / √n`. For `n == 1` the
    /// interval is undefined and is reported as the degenerate `[mean, mean]`; check `n`
    /// before reading it as an uncertainty.
    pub mean_ci95: [f64; 2],
    /// Sample standard deviation with the `n − 1` denominator; 0 for `n == 1`.
    pub sd: f64,
    /// Smallest finite value.
    pub min: f64,
    /// Largest finite value.
    pub max: f64,
    /// Type-7 quantiles at [`SUMMARY_QUANTILES`] (0.05, 0.5, 0.95, 0.99), each with its
    /// distribution-free 95 % interval where the sample is large enough.
    pub quantiles: Vec<QuantileEstimate>,
}

/// A sample quantile with its distribution-free confidence interval.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct QuantileEstimate {
    /// The probability `p`.
    pub p: f64,
    /// The type-7 sample quantile ([`quantile_sorted`]).
    pub value: f64,
    /// Order-statistic interval ([`quantile_ci_sorted`]) at 95 %; `None` when the sample is
    /// too small for any pair of order statistics to reach 95 %.
    pub ci95: Option<[f64; 2]>,
    /// The exact coverage `P(l ≤ B < u)` of `ci95` (≥ 0.95 for continuous distributions).
    pub ci_coverage: Option<f64>,
}

/// Summarises the finite values of `values`: count, mean with its 95 % Student-t interval,
/// standard deviation, extremes and the quantiles at [`SUMMARY_QUANTILES`] with their
/// distribution-free 95 % intervals.
///
/// Returns `None` when there is no finite value.
pub fn summarize(values: &[f64]) -> Option<Summary> {
    let mut sorted: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    let nan_count = values.len() - sorted.len();
    if sorted.is_empty() {
        return None;
    }
    sorted.sort_unstable_by(f64::total_cmp);
    let n = sorted.len();

    // Two passes: the mean, then the squared deviations from it (more accurate than one).
    // Should the plain sum overflow, sum values scaled by the largest magnitude instead.
    let mut mean = sorted.iter().sum::<f64>() / n as f64;
    if !mean.is_finite() {
        let scale = sorted[0].abs().max(sorted[n - 1].abs());
        mean = sorted.iter().map(|x| x / scale).sum::<f64>() / n as f64 * scale;
    }
    let m2: f64 = sorted.iter().map(|x| (x - mean) * (x - mean)).sum();
    let sd = if n >= 2 { (m2 / (n - 1) as f64).sqrt() } else { 0.0 };
    let mean_ci95 = match mean_ci_half_width(n, mean, m2) {
        Some(h) => [mean - h, mean + h],
        None => [mean, mean],
    };

    let quantiles = SUMMARY_QUANTILES
        .iter()
        .map(|&p| {
            let ci = quantile_ci_sorted(&sorted, p, LEVEL);
            QuantileEstimate {
                p,
                value: quantile_sorted(&sorted, p),
                ci95: ci.map(|(iv, _)| iv),
                ci_coverage: ci.map(|(_, c)| c),
            }
        })
        .collect();

    Some(Summary {
        n,
        nan_count,
        mean,
        mean_ci95,
        sd,
        min: sorted[0],
        max: sorted[n - 1],
        quantiles,
    })
}

/// Sample quantile: type 7 (linear interpolation between order statistics, R's default / numpy's default) on sorted data.
///
/// `sorted` must be sorted ascending and free of NaN (not checked). Returns NaN when
/// `sorted` is empty or `p` is outside `[0, 1]` (or NaN); `p = 0` and `p = 1` give the
/// minimum and the maximum.
pub fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    if n == 0 || !(0.0..=1.0).contains(&p) {
        return f64::NAN;
    }
    let h = (n - 1) as f64 * p;
    let j = (h.floor() as usize).min(n - 1);
    let frac = h - j as f64;
    if j + 1 >= n || frac == 0.0 {
        sorted[j]
    } else {
        sorted[j] + frac * (sorted[j + 1] - sorted[j])
    }
}

/// Distribution-free (order-statistic) confidence interval for the p-quantile: the narrowest pair of order statistics (x_(l), x_(u)), l < u, with Binomial(n,p) probability P(l <= B < u) >= level, chosen symmetric in tail probability as is standard (e.g. l = largest with P(B < l) <= alpha/2, u = smallest with P(B >= u) <= alpha/2); None when n is too small for any interval to reach the level. Return the achieved coverage too.
///
/// Precisely, with `α = 1 − level` and `B ~ Binomial(n, p)`:
/// - `l` is the largest index in `1..n` with `P(B < l) ≤ α/2` and `u` the smallest in
///   `2..=n` with `P(B ≥ u) ≤ α/2`;
/// - if the upper tail cannot be met (`pⁿ > α/2`), `u = n` and `l` is the largest with
///   `P(B < l) ≤ α − pⁿ`; symmetrically, if the lower tail cannot be met
///   (`(1 − p)ⁿ > α/2`), `l = 1` and `u` the smallest with `P(B ≥ u) ≤ α − (1 − p)ⁿ`;
/// - otherwise there is no interval: `None`.
///
/// Returns `([x_(l), x_(u)], coverage)` with `coverage = P(l ≤ B < u) ≥ level`, the exact
/// coverage for a continuous distribution (at least that for a discrete one). Also `None`
/// for `n < 2`, `p` not in `(0, 1)` or `level` not in `(0, 1)`. `sorted` must be sorted
/// ascending (not checked).
pub fn quantile_ci_sorted(sorted: &[f64], p: f64, level: f64) -> Option<([f64; 2], f64)> {
    let n = sorted.len() as u64;
    if n < 2 || !(p > 0.0 && p < 1.0) || !(level > 0.0 && level < 1.0) {
        return None;
    }
    let bin = Binomial::new(p, n).ok()?;
    let alpha = 1.0 - level;
    // P(B < l) = F(l − 1); P(B ≥ u) = P(B > u − 1) = sf(u − 1).
    let lower_tail = |l: u64| if l == 0 { 0.0 } else { bin.cdf(l - 1) };
    let upper_tail = |u: u64| bin.sf(u - 1);
    let pick_l = |budget: f64| last_true(1, n - 1, |l| lower_tail(l) <= budget);
    let pick_u = |budget: f64| first_true(2, n, |u| upper_tail(u) <= budget);

    let (l, u) = match (pick_l(alpha / 2.0), pick_u(alpha / 2.0)) {
        (Some(l), Some(u)) => (l, u),
        (Some(_), None) => (pick_l(alpha - upper_tail(n))?, n),
        (None, Some(_)) => (1, pick_u(alpha - lower_tail(1))?),
        (None, None) => return None,
    };
    if l >= u {
        return None;
    }
    let coverage = 1.0 - lower_tail(l) - upper_tail(u);
    // The tails were chosen to sum to at most α; allow only rounding below the level.
    if coverage < level - 1e-12 {
        return None;
    }
    Some(([sorted[(l - 1) as usize], sorted[(u - 1) as usize]], coverage))
}

/// Largest `m` in `lo..=hi` with `pred(m)`, for a predicate that is true up to some point and
/// false after it; `None` when `pred(lo)` is false or the range is empty.
fn last_true(lo: u64, hi: u64, pred: impl Fn(u64) -> bool) -> Option<u64> {
    if lo > hi || !pred(lo) {
        return None;
    }
    let (mut good, mut bad) = (lo, hi + 1);
    while bad - good > 1 {
        let mid = good + (bad - good) / 2;
        if pred(mid) {
            good = mid;
        } else {
            bad = mid;
        }
    }
    Some(good)
}

/// Smallest `m` in `lo..=hi` with `pred(m)`, for a predicate that is false up to some point and
/// true after it; `None` when `pred(hi)` is false or the range is empty.
fn first_true(lo: u64, hi: u64, pred: impl Fn(u64) -> bool) -> Option<u64> {
    if lo > hi || !pred(hi) {
        return None;
    }
    let (mut bad, mut good) = (lo as i128 - 1, hi as i128);
    while good - bad > 1 {
        let mid = bad + (good - bad) / 2;
        if pred(mid as u64) {
            good = mid;
        } else {
            bad = mid;
        }
    }
    Some(good as u64)
}

/// Clopper–Pearson exact interval for a binomial proportion k/n at `level` (e.g. 0.95): lower = Beta(k, n-k+1).inverse_cdf(alpha/2) (0 when k == 0), upper = Beta(k+1, n-k).inverse_cdf(1-alpha/2) (1 when k == n). Zero failures: [0, 1 - (alpha/2)^(1/n)].
///
/// The bound next to an empty count uses its closed form: `k == 0` gives
/// `[0, 1 − (α/2)^{1/n}]` and `k == n` gives `[(α/2)^{1/n}, 1]`. Returns `None` when
/// `n == 0`, `k > n` or `level` is not in `(0, 1)`.
pub fn clopper_pearson(k: u64, n: u64, level: f64) -> Option<[f64; 2]> {
    if n == 0 || k > n || !(level > 0.0 && level < 1.0) {
        return None;
    }
    let half = (1.0 - level) / 2.0;
    let (kf, nf) = (k as f64, n as f64);
    let edge = half.powf(1.0 / nf);
    let lower = if k == 0 {
        0.0
    } else if k == n {
        edge
    } else {
        Beta::new(kf, nf - kf + 1.0).ok()?.inverse_cdf(half)
    };
    let upper = if k == n {
        1.0
    } else if k == 0 {
        1.0 - edge
    } else {
        Beta::new(kf + 1.0, nf - kf).ok()?.inverse_cdf(1.0 - half)
    };
    Some([lower, upper])
}

/// Spearman rank correlation with average ranks for ties; None if fewer than 3 pairs or a constant input.
///
/// Also `None` when the lengths differ or a value is NaN. The result is clamped to
/// `[−1, 1]` against rounding.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.len() < 3 || x.iter().chain(y).any(|v| v.is_nan()) {
        return None;
    }
    let (rx, ry) = (average_ranks(x), average_ranks(y));
    // Average ranks of n items always have mean (n + 1) / 2.
    let mean = (x.len() as f64 + 1.0) / 2.0;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in rx.iter().zip(&ry) {
        let (dx, dy) = (a - mean, b - mean);
        sxy += dx * dy;
        sxx += dx * dx;
        syy += dy * dy;
    }
    if sxx <= 0.0 || syy <= 0.0 {
        return None;
    }
    Some((sxy / (sxx * syy).sqrt()).clamp(-1.0, 1.0))
}

/// 1-based ranks of `v`, ties getting the average of the ranks they span.
fn average_ranks(v: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_unstable_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut ranks = vec![0.0; v.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && v[order[end]] == v[order[start]] {
            end += 1;
        }
        // Positions start..end hold ranks start+1 ..= end; their average:
        let rank = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = rank;
        }
        start = end;
    }
    ranks
}

/// Running mean and 95 % Student-t half-width after each of the checkpoints (e.g. N = 10, 20, 50, 100, 200, 500, ...): for convergence plots.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ConvergencePoint {
    /// Number of leading values consumed (the checkpoint), counting any non-finite ones.
    pub n: usize,
    /// Mean of the finite values among the first `n`.
    pub mean: f64,
    /// Half-width of the 95 % Student-t interval of that mean.
    pub ci_half_width: f64,
}

/// The running mean of `values` and its 95 % half-width after the first `c` values, for each
/// checkpoint `c` (see [`checkpoints`]).
///
/// Checkpoints are taken in increasing order, duplicates once; those that are 0 or beyond
/// `values.len()` are skipped, and so are those where fewer than two finite values have been
/// seen (no half-width exists). Non-finite values are skipped as in [`summarize`], so when
/// the last checkpoint is `values.len()`, the last point's mean is [`Summary::mean`].
pub fn convergence(values: &[f64], checkpoints: &[usize]) -> Vec<ConvergencePoint> {
    let mut cps: Vec<usize> = checkpoints
        .iter()
        .copied()
        .filter(|&c| c >= 1 && c <= values.len())
        .collect();
    cps.sort_unstable();
    cps.dedup();

    let mut acc = Welford::default();
    let mut consumed = 0;
    let mut points = Vec::with_capacity(cps.len());
    for c in cps {
        for &x in &values[consumed..c] {
            if x.is_finite() {
                acc.add(x);
            }
        }
        consumed = c;
        if let Some(h) = acc.ci_half_width() {
            points.push(ConvergencePoint {
                n: c,
                mean: acc.mean,
                ci_half_width: h,
            });
        }
    }
    points
}

/// Checkpoints 1-2-5 per decade up to n, always ending at n.
///
/// `checkpoints(120)` is `[1, 2, 5, 10, 20, 50, 100, 120]`, `checkpoints(100)` ends at 100
/// once, and `checkpoints(0)` is empty.
pub fn checkpoints(n: usize) -> Vec<usize> {
    let mut out = Vec::new();
    let mut decade: usize = 1;
    'decades: loop {
        for m in [1, 2, 5] {
            match decade.checked_mul(m) {
                Some(c) if c <= n => out.push(c),
                _ => break 'decades,
            }
        }
        match decade.checked_mul(10) {
            Some(d) => decade = d,
            None => break,
        }
    }
    if n > 0 && out.last() != Some(&n) {
        out.push(n);
    }
    out
}

/// Half-width of the 95 % Student-t interval of the mean (for early stopping): None for n < 2.
///
/// `m2` is the sum of squared deviations from the mean (Welford's `M₂`); the half-width is
/// `t_{0.975, n−1} · √(M₂ / (n − 1)) / √n`. Also `None` when `mean` or `m2` is not finite or
/// `m2` is negative.
pub fn mean_ci_half_width(n: usize, mean: f64, m2: f64) -> Option<f64> {
    if n < 2 || !mean.is_finite() || !m2.is_finite() || m2 < 0.0 {
        return None;
    }
    let nf = n as f64;
    let t = student_t_quantile(nf - 1.0, 0.5 + LEVEL / 2.0)?;
    Some(t * (m2 / (nf - 1.0)).sqrt() / nf.sqrt())
}

/// The `q`-quantile of Student's t with `df` degrees of freedom; `None` when `df` is not
/// positive (or NaN) or `q` is not in `(0, 1)`. `df = ∞` gives the normal quantile.
pub fn student_t_quantile(df: f64, q: f64) -> Option<f64> {
    if !(q > 0.0 && q < 1.0 && df > 0.0) {
        return None;
    }
    if df <= T_EXPANSION_DF {
        return Some(StudentsT::new(0.0, 1.0, df).ok()?.inverse_cdf(q));
    }
    // statrs' inversion loses accuracy for large ν (1e-5 at ν = 1e5, 0.13 at ν = 1e7);
    // there the Cornish–Fisher expansion (Abramowitz & Stegun 26.7.5) is accurate to
    // rounding: t = z + g₁/ν + g₂/ν² + g₃/ν³ + g₄/ν⁴ with z the normal quantile.
    let z = Normal::new(0.0, 1.0).ok()?.inverse_cdf(q);
    let z2 = z * z;
    let g1 = z * (z2 + 1.0) / 4.0;
    let g2 = z * ((5.0 * z2 + 16.0) * z2 + 3.0) / 96.0;
    let g3 = z * (((3.0 * z2 + 19.0) * z2 + 17.0) * z2 - 15.0) / 384.0;
    let g4 = z * ((((79.0 * z2 + 776.0) * z2 + 1482.0) * z2 - 1920.0) * z2 - 945.0) / 92160.0;
    let v = 1.0 / df;
    Some(z + v * (g1 + v * (g2 + v * (g3 + v * g4))))
}

/// Degrees of freedom above which [`student_t_quantile`] uses the Cornish–Fisher expansion
/// instead of statrs' inversion (the two agree to about 1e-12 from ν = 500 to 10⁴).
const T_EXPANSION_DF: f64 = 1000.0;

/// Welford accumulator (count, mean, m2) with merge (Chan et al.) so shards can be combined.
///
/// `m2` is the sum of squared deviations from `mean`. The accumulator takes every value as
/// given: filter out non-finite values before [`add`](Welford::add), one NaN poisons it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Welford {
    /// Number of values added.
    pub n: u64,
    /// Running mean (0 when empty).
    pub mean: f64,
    /// Sum of squared deviations from the mean.
    pub m2: f64,
}

impl Welford {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one value (Welford's recurrence).
    pub fn add(&mut self, x: f64) {
        self.n += 1;
        let delta = x - self.mean;
        self.mean += delta / self.n as f64;
        self.m2 += delta * (x - self.mean);
    }

    /// Merges another accumulator into this one (Chan et al.); the result is that of
    /// accumulating both samples in one pass, up to rounding.
    pub fn merge(&mut self, other: &Welford) {
        if other.n == 0 {
            return;
        }
        if self.n == 0 {
            *self = *other;
            return;
        }
        let (na, nb) = (self.n as f64, other.n as f64);
        let n = na + nb;
        let delta = other.mean - self.mean;
        self.mean += delta * (nb / n);
        self.m2 += other.m2 + delta * delta * (na * nb / n);
        self.n += other.n;
    }

    /// Sample variance `M₂ / (n − 1)`; `None` for fewer than two values.
    pub fn variance(&self) -> Option<f64> {
        (self.n >= 2).then(|| self.m2 / (self.n - 1) as f64)
    }

    /// Sample standard deviation `√(M₂ / (n − 1))`; 0 for fewer than two values (as in
    /// [`Summary::sd`]).
    pub fn sd(&self) -> f64 {
        self.variance().map_or(0.0, f64::sqrt)
    }

    /// Half-width of the 95 % Student-t interval of the mean ([`mean_ci_half_width`]);
    /// `None` for fewer than two values.
    pub fn ci_half_width(&self) -> Option<f64> {
        mean_ci_half_width(usize::try_from(self.n).ok()?, self.mean, self.m2)
    }
}

impl Extend<f64> for Welford {
    fn extend<I: IntoIterator<Item = f64>>(&mut self, iter: I) {
        for x in iter {
            self.add(x);
        }
    }
}

impl FromIterator<f64> for Welford {
    fn from_iter<I: IntoIterator<Item = f64>>(iter: I) -> Self {
        let mut w = Welford::default();
        w.extend(iter);
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use statrs::distribution::Discrete;

    /// splitmix64: a small deterministic generator for the tests.
    struct SplitMix64(u64);

    impl SplitMix64 {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        }

        /// Uniform in the open interval (0, 1).
        fn uniform(&mut self) -> f64 {
            ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn student_t_interval_of_known_sample() {
        let s = summarize(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        let h = 2.776445105 * 2.5f64.sqrt() / 5f64.sqrt();
        assert_eq!(s.n, 5);
        assert_eq!(s.nan_count, 0);
        assert!(close(s.mean, 3.0, 1e-15));
        assert!(close(s.sd, 2.5f64.sqrt(), 1e-15));
        assert!(close(s.mean_ci95[0], 3.0 - h, 1e-9), "{:?}", s.mean_ci95);
        assert!(close(s.mean_ci95[1], 3.0 + h, 1e-9), "{:?}", s.mean_ci95);
        assert_eq!((s.min, s.max), (1.0, 5.0));
        assert!(close(student_t_quantile(4.0, 0.975).unwrap(), 2.776445105, 1e-9));
    }

    #[test]
    fn student_t_quantiles_published() {
        // Standard t tables (and the normal limit z_0.975 = 1.959963985).
        for (df, t) in [
            (1.0, 12.706204736),
            (2.0, 4.302652730),
            (10.0, 2.228138852),
            (30.0, 2.042272456),
        ] {
            let got = student_t_quantile(df, 0.975).unwrap();
            assert!(close(got, t, 1e-8), "df {df}: {got} vs {t}");
        }
        assert!(close(
            student_t_quantile(1000.0, 0.975).unwrap(),
            1.9623390808,
            1e-9
        ));
        // Large ν: the first-order expansion z + (z³ + z) / (4ν) is exact to ~3e-10 at
        // ν = 1e5 (statrs alone is off by 7e-6 there, and by 0.13 at ν = 1e7).
        let z = 1.959963984540054;
        for df in [1e5, 1e6, 1e7, 1e9] {
            let got = student_t_quantile(df, 0.975).unwrap();
            assert!(
                close(got, z + (z * z * z + z) / (4.0 * df), 1e-9),
                "df {df}: {got}"
            );
        }
        assert!(close(student_t_quantile(f64::INFINITY, 0.975).unwrap(), z, 1e-12));
        // No jump where the method changes.
        let (below, above) = (
            student_t_quantile(1000.0, 0.995),
            student_t_quantile(1000.000001, 0.995),
        );
        assert!(close(below.unwrap(), above.unwrap(), 1e-11));
        assert_eq!(student_t_quantile(f64::NAN, 0.975), None);
        assert_eq!(student_t_quantile(0.0, 0.975), None);
        assert_eq!(student_t_quantile(3.0, 1.0), None);
    }

    #[test]
    fn summary_handles_nan_single_and_empty() {
        assert_eq!(summarize(&[]), None);
        assert_eq!(summarize(&[f64::NAN, f64::INFINITY]), None);

        let s = summarize(&[f64::NAN, 4.0, f64::NEG_INFINITY]).unwrap();
        assert_eq!((s.n, s.nan_count), (1, 2));
        assert_eq!(s.mean, 4.0);
        assert_eq!(s.mean_ci95, [4.0, 4.0]);
        assert_eq!(s.sd, 0.0);
        assert_eq!(s.quantiles.len(), 4);
        assert!(s
            .quantiles
            .iter()
            .all(|q| q.value == 4.0 && q.ci95.is_none() && q.ci_coverage.is_none()));

        let s = summarize(&[2.0, f64::NAN, 1.0, 3.0]).unwrap();
        assert_eq!((s.n, s.nan_count), (3, 1));
        assert_eq!(s.mean, 2.0);
        assert_eq!(s.quantiles[1].value, 2.0);

        // Huge finite values must not overflow the mean.
        let s = summarize(&[f64::MAX, f64::MAX]).unwrap();
        assert_eq!(s.mean, f64::MAX);
        assert_eq!(s.sd, 0.0);

        // Round trip through JSON.
        let s = summarize(&(1..=300).map(f64::from).collect::<Vec<_>>()).unwrap();
        assert_eq!(s.mean, 150.5);
        // serde_json (without its float_roundtrip feature) may move a float by one ulp.
        let back: Summary = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        let ulp = |a: f64, b: f64| close(a, b, 4.0 * f64::EPSILON * a.abs().max(b.abs()));
        assert_eq!(
            (back.n, back.nan_count, back.quantiles.len()),
            (s.n, s.nan_count, s.quantiles.len())
        );
        assert!(ulp(back.mean, s.mean) && ulp(back.sd, s.sd) && ulp(back.mean_ci95[1], s.mean_ci95[1]));
        for (a, b) in back.quantiles.iter().zip(&s.quantiles) {
            assert!(
                ulp(a.p, b.p) && ulp(a.value, b.value) && ulp(a.ci_coverage.unwrap(), b.ci_coverage.unwrap())
            );
        }
        assert!(s.quantiles.iter().all(|q| q.ci95.is_some()), "{:?}", s.quantiles);
    }

    #[test]
    fn quantile_type7_matches_numpy() {
        // numpy.quantile(a, p) with the default method="linear".
        let a = [1.0, 2.0, 3.0, 4.0];
        assert!(close(quantile_sorted(&a, 0.25), 1.75, 1e-15));
        assert!(close(quantile_sorted(&a, 0.5), 2.5, 1e-15));
        assert!(close(quantile_sorted(&a, 0.75), 3.25, 1e-15));
        assert_eq!(quantile_sorted(&a, 0.0), 1.0);
        assert_eq!(quantile_sorted(&a, 1.0), 4.0);
        assert!(close(
            quantile_sorted(&[1.0, 2.0, 3.0, 4.0, 5.0], 0.1),
            1.4,
            1e-15
        ));
        assert!(close(quantile_sorted(&[10.0, 20.0, 30.0], 0.9), 28.0, 1e-12));
        // np.percentile([3, 1, 4, 1, 5, 9, 2, 6], 95) == 7.95
        let mut b = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0];
        b.sort_by(f64::total_cmp);
        assert!(close(quantile_sorted(&b, 0.95), 7.95, 1e-12));
        assert_eq!(quantile_sorted(&[7.0], 0.3), 7.0);
        assert!(quantile_sorted(&[], 0.5).is_nan());
        assert!(quantile_sorted(&a, 1.5).is_nan());
        assert!(quantile_sorted(&a, f64::NAN).is_nan());
    }

    #[test]
    fn quantile_ci_median_of_100() {
        let data: Vec<f64> = (1..=100).map(f64::from).collect();
        let ([lo, hi], coverage) = quantile_ci_sorted(&data, 0.5, 0.95).unwrap();
        // Data are 1..=100, so the values are the 1-based order-statistic indices.
        assert_eq!((lo, hi), (40.0, 61.0));
        // Independent check: sum the Binomial(100, 1/2) pmf over 40..=60.
        let bin = Binomial::new(0.5, 100).unwrap();
        let direct: f64 = (40..=60).map(|k| bin.pmf(k)).sum();
        assert!(close(coverage, direct, 1e-12), "{coverage} vs {direct}");
        assert!(close(coverage, 0.9648, 1e-4), "{coverage}");
        // The choice is the tightest with each tail at most 2.5 %.
        let below = |l: u64| (0..l).map(|k| bin.pmf(k)).sum::<f64>();
        let above = |u: u64| (u..=100).map(|k| bin.pmf(k)).sum::<f64>();
        assert!(below(40) <= 0.025 && below(41) > 0.025);
        assert!(above(61) <= 0.025 && above(60) > 0.025);
    }

    #[test]
    fn quantile_ci_too_small_or_degenerate() {
        let data: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(quantile_ci_sorted(&data, 0.99, 0.95), None);
        assert_eq!(quantile_ci_sorted(&data, 0.01, 0.95), None);
        assert_eq!(quantile_ci_sorted(&[], 0.5, 0.95), None);
        assert_eq!(quantile_ci_sorted(&[1.0], 0.5, 0.95), None);
        assert_eq!(quantile_ci_sorted(&data, 0.0, 0.95), None);
        assert_eq!(quantile_ci_sorted(&data, 0.5, 1.0), None);
        assert_eq!(quantile_ci_sorted(&data, f64::NAN, 0.95), None);
        // n = 10 median: the textbook answer is (x_(2), x_(9)), coverage 0.9785.
        let ([lo, hi], c) = quantile_ci_sorted(&data, 0.5, 0.95).unwrap();
        assert_eq!((lo, hi), (2.0, 9.0));
        assert!(close(c, 1.0 - 2.0 * 11.0 / 1024.0, 1e-12), "{c}");
    }

    #[test]
    fn quantile_ci_pins_an_end_for_extreme_p() {
        // p = 0.99, n = 300: 0.99^300 = 0.049 > 0.025, so the upper end is x_(n) and the lower
        // end gets what is left of α.
        let n = 300u64;
        let data: Vec<f64> = (1..=n).map(|i| i as f64).collect();
        let ([lo, hi], c) = quantile_ci_sorted(&data, 0.99, 0.95).unwrap();
        assert_eq!(hi, n as f64);
        let bin = Binomial::new(0.99, n).unwrap();
        let l = lo as u64;
        let cov = |l: u64| (l..n).map(|k| bin.pmf(k)).sum::<f64>();
        assert!(close(c, cov(l), 1e-10), "{c} vs {}", cov(l));
        assert!(c >= 0.95 && cov(l + 1) < 0.95);
        // Mirror image for p = 0.01.
        let ([lo2, hi2], c2) = quantile_ci_sorted(&data, 0.01, 0.95).unwrap();
        assert_eq!(lo2, 1.0);
        assert_eq!(hi2, (n + 1) as f64 - lo);
        assert!(close(c2, c, 1e-10));
        // p = 0.99, n = 200: even (x_(1), x_(n)) covers only 1 − 0.99^200 − 0.01^200 ≈ 0.866.
        assert_eq!(quantile_ci_sorted(&data[..200], 0.99, 0.95), None);
    }

    #[test]
    fn quantile_ci_coverage_simulation() {
        // Exponential(1) samples of n = 200; the true 0.95-quantile is −ln 0.05.
        let (n, trials, p) = (200, 2000, 0.95);
        let truth = -(0.05f64).ln();
        let mut rng = SplitMix64(0x5eed_1234_abcd_0001);
        let (mut hits, mut nominal) = (0, 0.0);
        let mut sample = vec![0.0; n];
        for _ in 0..trials {
            for x in sample.iter_mut() {
                *x = -rng.uniform().ln();
            }
            sample.sort_by(f64::total_cmp);
            let ([lo, hi], c) = quantile_ci_sorted(&sample, p, 0.95).unwrap();
            nominal = c;
            if lo <= truth && truth <= hi {
                hits += 1;
            }
        }
        let observed = hits as f64 / trials as f64;
        assert!(observed >= 0.93, "coverage {observed}");
        // And it matches the exact coverage within 4 binomial standard errors.
        let se = (nominal * (1.0 - nominal) / trials as f64).sqrt();
        assert!(
            (observed - nominal).abs() < 4.0 * se,
            "observed {observed}, exact {nominal}"
        );
    }

    /// P(B ≥ k) for B ~ Binomial(n, p) by direct summation of the pmf (no statrs).
    fn binom_upper(k: u64, n: u64, p: f64) -> f64 {
        let mut ln_choose = 0.0; // ln C(n, 0)
        let mut total = 0.0;
        for j in 0..=n {
            if j > 0 {
                ln_choose += ((n - j + 1) as f64).ln() - (j as f64).ln();
            }
            if j >= k {
                total += (ln_choose + j as f64 * p.ln() + (n - j) as f64 * (1.0 - p).ln()).exp();
            }
        }
        total
    }

    /// Solves `f(x) = target` for increasing `f` on (0, 1) by bisection.
    fn bisect(f: impl Fn(f64) -> f64, target: f64) -> f64 {
        let (mut a, mut b) = (0.0, 1.0);
        for _ in 0..100 {
            let m = 0.5 * (a + b);
            if f(m) < target {
                a = m;
            } else {
                b = m;
            }
        }
        0.5 * (a + b)
    }

    #[test]
    fn clopper_pearson_published_values() {
        let cases = [
            (0, 10, [0.0, 0.3084971]),
            (5, 10, [0.1870860, 0.8129140]),
            (10, 10, [0.6915029, 1.0]),
            (1, 100, [0.000253146, 0.0544593]),
        ];
        for (k, n, want) in cases {
            let got = clopper_pearson(k, n, 0.95).unwrap();
            assert!(
                close(got[0], want[0], 1e-6) && close(got[1], want[1], 1e-6),
                "{k}/{n}: {got:?}"
            );
            // Independently, by definition: P(B ≥ k | lower) = α/2 and P(B ≤ k | upper) = α/2,
            // solved by bisection on directly summed binomial tails.
            if k > 0 {
                let lower = bisect(|p| binom_upper(k, n, p), 0.025);
                assert!(close(got[0], lower, 1e-9), "{k}/{n}: {} vs {lower}", got[0]);
            }
            if k < n {
                let upper = bisect(|p| binom_upper(k + 1, n, p), 0.975);
                assert!(close(got[1], upper, 1e-9), "{k}/{n}: {} vs {upper}", got[1]);
            }
        }
    }

    #[test]
    fn clopper_pearson_zero_failures_and_edges() {
        for n in [1u64, 3, 10, 59, 100, 1000, 100_000] {
            let [lo, hi] = clopper_pearson(0, n, 0.95).unwrap();
            assert_eq!(lo, 0.0);
            assert!(close(hi, 1.0 - 0.025f64.powf(1.0 / n as f64), 1e-15));
            // Agrees with the Beta quantile it replaces.
            let beta = Beta::new(1.0, n as f64).unwrap().inverse_cdf(0.975);
            assert!(close(hi, beta, 1e-9), "n {n}: {hi} vs {beta}");
            let [lo, hi] = clopper_pearson(n, n, 0.95).unwrap();
            assert!(close(lo, 0.025f64.powf(1.0 / n as f64), 1e-15));
            assert_eq!(hi, 1.0);
        }
        // Rule of three: 0 of 100 gives an upper bound just under 3.7 %.
        assert!(close(clopper_pearson(0, 100, 0.95).unwrap()[1], 0.0362167, 1e-6));
        assert_eq!(clopper_pearson(0, 0, 0.95), None);
        assert_eq!(clopper_pearson(3, 2, 0.95), None);
        assert_eq!(clopper_pearson(1, 2, 0.0), None);
        assert_eq!(clopper_pearson(1, 2, f64::NAN), None);
    }

    #[test]
    fn spearman_known_values() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(spearman(&x, &[2.0, 4.0, 8.0, 16.0, 1000.0]), Some(1.0));
        assert_eq!(spearman(&x, &[5.0, 3.0, 1.0, -1.0, -100.0]), Some(-1.0));
        // By hand: x = [1, 2, 2, 3] → ranks [1, 2.5, 2.5, 4]; y = [1, 3, 2, 4] → ranks
        // [1, 3, 2, 4]. Deviations from 2.5: [−1.5, 0, 0, 1.5] and [−1.5, 0.5, −0.5, 1.5];
        // Σ dx dy = 4.5, Σ dx² = 4.5, Σ dy² = 5, so ρ = 4.5 / √22.5 = √0.9.
        let rho = spearman(&[1.0, 2.0, 2.0, 3.0], &[1.0, 3.0, 2.0, 4.0]).unwrap();
        assert!(close(rho, 0.9f64.sqrt(), 1e-15), "{rho}");
        // Without ties, the classical formula 1 − 6 Σ d² / (n (n² − 1)):
        // ranks y = [2, 1, 4, 3, 5], d² = [1, 1, 1, 1, 0], ρ = 1 − 24 / 120 = 0.8.
        let rho = spearman(&x, &[0.2, 0.1, 0.4, 0.3, 0.5]).unwrap();
        assert!(close(rho, 0.8, 1e-15), "{rho}");
        assert_eq!(spearman(&x, &[1.0; 5]), None);
        assert_eq!(spearman(&[1.0, 2.0], &[1.0, 2.0]), None);
        assert_eq!(spearman(&x, &[1.0, 2.0]), None);
        assert_eq!(spearman(&x, &[1.0, 2.0, f64::NAN, 4.0, 5.0]), None);
    }

    #[test]
    fn average_ranks_of_ties() {
        assert_eq!(
            average_ranks(&[3.0, 1.0, 3.0, 3.0, 2.0]),
            vec![4.0, 1.0, 4.0, 4.0, 2.0]
        );
    }

    #[test]
    fn welford_merge_equals_sequential() {
        let mut rng = SplitMix64(42);
        for _ in 0..50 {
            let len = 2 + (rng.next_u64() % 500) as usize;
            let xs: Vec<f64> = (0..len).map(|_| 100.0 + 10.0 * rng.uniform()).collect();
            let seq: Welford = xs.iter().copied().collect();
            // Split into a random number of shards at random points, merge in order.
            let shards = 1 + (rng.next_u64() % 6) as usize;
            let mut cuts: Vec<usize> = (0..shards - 1)
                .map(|_| (rng.next_u64() % len as u64) as usize)
                .collect();
            cuts.push(0);
            cuts.push(len);
            cuts.sort_unstable();
            let mut merged = Welford::new();
            for w in cuts.windows(2) {
                merged.merge(&xs[w[0]..w[1]].iter().copied().collect());
            }
            assert_eq!(merged.n, seq.n);
            assert!(
                close(merged.mean, seq.mean, 1e-12),
                "{} vs {}",
                merged.mean,
                seq.mean
            );
            assert!(
                close(merged.m2, seq.m2, 1e-12 * seq.m2),
                "{} vs {}",
                merged.m2,
                seq.m2
            );
            // And both match the two-pass values.
            let mean = xs.iter().sum::<f64>() / len as f64;
            let m2: f64 = xs.iter().map(|x| (x - mean) * (x - mean)).sum();
            assert!(close(seq.mean, mean, 1e-12) && close(seq.m2, m2, 1e-10 * m2));
        }
        let mut w = Welford::new();
        assert_eq!(w.sd(), 0.0);
        assert_eq!(w.ci_half_width(), None);
        w.merge(&Welford::new());
        assert_eq!(w, Welford::new());
        w.add(1.0);
        assert_eq!((w.sd(), w.ci_half_width(), w.variance()), (0.0, None, None));
        w.extend([2.0, 3.0, 4.0, 5.0]);
        assert!(close(w.sd(), 2.5f64.sqrt(), 1e-15));
        let h = 2.776445105 * 2.5f64.sqrt() / 5f64.sqrt();
        assert!(close(w.ci_half_width().unwrap(), h, 1e-9));
    }

    #[test]
    fn convergence_ends_at_full_mean() {
        let mut rng = SplitMix64(7);
        let mut xs: Vec<f64> = (0..1234).map(|_| rng.uniform()).collect();
        xs[17] = f64::NAN;
        let cps = checkpoints(xs.len());
        let pts = convergence(&xs, &cps);
        let s = summarize(&xs).unwrap();
        let last = pts.last().unwrap();
        assert_eq!(last.n, xs.len());
        assert!(close(last.mean, s.mean, 1e-12), "{} vs {}", last.mean, s.mean);
        let h = (s.mean_ci95[1] - s.mean_ci95[0]) / 2.0;
        assert!(close(last.ci_half_width, h, 1e-12));
        // n = 1 has no half-width; every other checkpoint gives a point.
        assert_eq!(pts.iter().map(|p| p.n).collect::<Vec<_>>(), cps[1..].to_vec());
        // Prefix of 10 agrees with a direct computation.
        let p10 = pts.iter().find(|p| p.n == 10).unwrap();
        assert!(close(p10.mean, xs[..10].iter().sum::<f64>() / 10.0, 1e-12));
        // Unsorted, duplicated and out-of-range checkpoints.
        let pts = convergence(&xs, &[5000, 20, 0, 10, 20]);
        assert_eq!(pts.iter().map(|p| p.n).collect::<Vec<_>>(), vec![10, 20]);
        assert!(convergence(&[], &[1, 2]).is_empty());
    }

    #[test]
    fn checkpoints_one_two_five() {
        assert_eq!(checkpoints(0), Vec::<usize>::new());
        assert_eq!(checkpoints(1), vec![1]);
        assert_eq!(checkpoints(7), vec![1, 2, 5, 7]);
        assert_eq!(checkpoints(100), vec![1, 2, 5, 10, 20, 50, 100]);
        assert_eq!(
            checkpoints(1234),
            vec![1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 1234]
        );
        let big = checkpoints(usize::MAX);
        assert_eq!(big.last(), Some(&usize::MAX));
        assert!(big.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn mean_ci_half_width_edges() {
        assert_eq!(mean_ci_half_width(0, 0.0, 0.0), None);
        assert_eq!(mean_ci_half_width(1, 3.0, 0.0), None);
        assert_eq!(mean_ci_half_width(5, f64::NAN, 10.0), None);
        assert_eq!(mean_ci_half_width(5, 3.0, -1.0), None);
        assert_eq!(mean_ci_half_width(5, 3.0, 0.0), Some(0.0));
        let h = mean_ci_half_width(5, 3.0, 10.0).unwrap();
        assert!(close(h, 2.776445105 * 2.5f64.sqrt() / 5f64.sqrt(), 1e-9));
    }
}
