//! Failure probabilities too small for plain sampling: when a sample resolves one, and
//! subset simulation for when it does not.
//!
//! # What a sample resolves
//!
//! `k` failures in `n` independent instances estimate `P` by `k/n` with the exact
//! (Clopper–Pearson) interval. With `k = 0` the data say only `P < 1 − (α/2)^{1/n}`
//! (about `3.7/n` at 95 %); with a handful of failures the interval spans a factor of
//! several. [`resolution`] says which, in words a report can print.
//!
//! # Subset simulation
//!
//! Au & Beck (2001). The instance is a point `u ∈ (0,1)^s` of the study's cube and a
//! noise draw; write `z = Φ⁻¹(u)`, standard normal, and `Y(z, noise)` for the spec margin
//! (positive: fails; [`crate::analysis::design::spec_margin`]). With thresholds
//! `b₁ < b₂ < … < b_m = 0` chosen adaptively,
//!
//! ```text
//! P(Y > 0) = P(Y > b₁) · Π_{j=2..m} P(Y > b_j | Y > b_{j−1}),
//! ```
//!
//! each factor about `p₀` (0.1), so that a probability of `10⁻³` costs three levels of `N`
//! runs instead of `10⁴ ·` a few. Level 0 is plain sampling: the study's own first `N`
//! instances (sampler point and noise draw `i`), so it is a plain Monte Carlo run of `N`.
//! `b_j` is the `(1 − p₀)` sample quantile of the level's `Y`; its `N p₀` largest are the
//! seeds of `N p₀` Markov chains of `1/p₀` states each that sample the conditional
//! distribution given `Y > b_j` by the modified Metropolis algorithm: each coordinate of
//! `z` proposes `ξ_d = z_d + σ ε` (`ε` standard normal) and keeps it with probability
//! `min(1, φ(ξ_d)/φ(z_d))`; the noise draw is proposed afresh from its own distribution
//! (an independence proposal from the prior, whose acceptance ratio is 1); the candidate
//! is accepted if `Y > b_j`, else the chain stays. All chains step together: one engine
//! batch per step. The last level, where `b_m` reached 0, contributes the fraction of its
//! samples that fail.
//!
//! **Its error.** The coefficient of variation of level `j`'s conditional estimate is
//! `δ_j² = (1 − p_j)/(N p_j) · (1 + γ_j)`, with `γ_j = 2 Σ_{k=1}^{N_s−1} (1 − k/N_s) ρ_j(k)`
//! the chains' correlation factor (`N_s` states per chain, `ρ_j(k)` the correlation of
//! the failure indicator `k` steps apart along a chain, estimated over the chains; 0 for
//! the independent level 0), Au & Beck's eqs 25–29. The estimate's CoV is taken as
//! `δ² = Σ δ_j²`, which assumes the levels' estimates uncorrelated (they are not quite:
//! Au & Beck note it is an approximation, usually a slight underestimate). The estimator
//! is asymptotically unbiased; with `N` in the hundreds its bias is small next to `δ`.

use crate::analysis::design::{score, score_order, Evaluator};
use crate::analysis::montecarlo::{metric_index, McError, Row};
use crate::analysis::{stats, Progress};
use crate::engine::BackendChoice;
use crate::model::rng;
use crate::model::trajectory::Setpoints;
use crate::study::uncertainty::{MonteCarlo, Spec};
use crate::study::Study;
use serde::Serialize;
use statrs::distribution::{ContinuousCDF, Normal};

type Result<T> = std::result::Result<T, McError>;

/// What `k` failures in `n` instances resolve, in words; `None` when the estimate is
/// resolved (at least 5 failures, so its 95 % interval spans less than a factor of
/// about 5).
///
/// ```
/// use hexrobust::analysis::rare::resolution;
/// let w = resolution(0, 3000).unwrap();
/// assert!(w.contains("P(fail) < 0.00123"), "{w}");
/// assert!(resolution(2, 3000).unwrap().contains("2 failures"));
/// assert_eq!(resolution(12, 3000), None);
/// ```
pub fn resolution(k: u64, n: u64) -> Option<String> {
    let [lo, hi] = stats::clopper_pearson(k, n, 0.95)?;
    // three significant digits in decimal: 0.109, 0.00123
    let digits = (2 - hi.log10().floor() as i32).max(0) as usize;
    match k {
        0 => Some(format!(
            "no failure in {n} instances: P(fail) < {hi:.digits$} (95 % Clopper–Pearson upper bound); the sample does not resolve a smaller probability (`hexrobust rare` estimates one)"
        )),
        1..=4 => Some(format!(
            "only {k} failure{} in {n} instances: P(fail) is between {lo:.2e} and {hi:.2e} (95 %), a factor of {:.0}",
            if k == 1 { "" } else { "s" },
            hi / lo
        )),
        _ => None,
    }
}

/// Subset simulation's settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Settings {
    /// Samples per level `N` (a multiple of `1/p₀`).
    pub per_level: usize,
    /// The conditional probability per level `p₀`.
    pub p0: f64,
    /// Levels at most (after which the estimate is only an upper bound's worth).
    pub max_levels: usize,
    /// The proposal's standard deviation σ in the standard normal space.
    pub proposal_sd: f64,
    pub seed: u32,
}

impl Default for Settings {
    /// N = 500, p₀ = 0.1, σ = 1 (Au & Beck's and Zuev et al.'s usual choices), at most
    /// 6 levels (down to about 10⁻⁶).
    fn default() -> Self {
        Settings {
            per_level: 500,
            p0: 0.1,
            max_levels: 6,
            proposal_sd: 1.0,
            seed: 1,
        }
    }
}

impl Settings {
    pub fn check(&self) -> std::result::Result<(), String> {
        if !(self.p0 > 0.0 && self.p0 < 0.5) {
            return Err(format!(
                "--p0 {}: the conditional probability per level must be in (0, 0.5); give e.g. 0.1",
                self.p0
            ));
        }
        let chains = self.per_level as f64 * self.p0;
        if chains < 2.0
            || (chains - chains.round()).abs() > 1e-9
            || ((1.0 / self.p0) - (1.0 / self.p0).round()).abs() > 1e-9
        {
            return Err(format!(
                "--per-level {} with --p0 {}: N p0 must be a whole number of chains (at least 2) and 1/p0 a whole number of states per chain (e.g. N = 500, p0 = 0.1)",
                self.per_level, self.p0
            ));
        }
        if !(self.proposal_sd > 0.0 && self.proposal_sd.is_finite()) {
            return Err(format!("proposal_sd = {}: must be > 0", self.proposal_sd));
        }
        if self.max_levels == 0 {
            return Err("--max-levels 0: give at least 1".into());
        }
        if self.max_levels > MAX_LEVELS {
            return Err(format!(
                "--max-levels {}: more than the {MAX_LEVELS} levels allowed (p0^{MAX_LEVELS} is far below any probability a study needs); give at most {MAX_LEVELS}",
                self.max_levels
            ));
        }
        if self.per_level as u64 > crate::study::uncertainty::MAX_INSTANCES {
            return Err(format!(
                "--per-level {}: more than the 4,294,967,295 samples a level may have (its samples are keyed by a 32-bit index)",
                self.per_level
            ));
        }
        Ok(())
    }

    /// Checks `per_level` against the memory budget for a study of `mc`'s dimensions:
    /// a level holds every sample's point in the cube and in the normal space, the
    /// next level's, the margins and the engine's batch of them
    /// ([`SAMPLE_BYTES_BASE`] + [`SAMPLE_BYTES_PER_DIM`] per dimension).
    pub fn check_memory(
        &self,
        mc: &MonteCarlo,
    ) -> std::result::Result<(), crate::study::budget::BudgetError> {
        crate::study::budget::check(self.memory_need(mc))
    }

    /// What [`Settings::check_memory`] checks: the estimate for a study of `mc`'s
    /// dimensions.
    pub fn memory_need(&self, mc: &MonteCarlo) -> crate::study::budget::Need {
        crate::study::budget::Need::new(
            format!("--per-level {}", self.per_level),
            self.per_level as u64,
            "sample",
            SAMPLE_BYTES_BASE + SAMPLE_BYTES_PER_DIM * mc.dims() as u64,
        )
        .plus_fixed(self.max_levels as u64 * std::mem::size_of::<Level>() as u64)
        .in_batches()
    }

    /// The runs an estimate may take: `per_level` at each of `max_levels` levels.
    pub fn runs(&self) -> u64 {
        (self.per_level as u64).saturating_mul(self.max_levels as u64)
    }
}

/// The most levels an estimate may take: 50 (down to p₀⁵⁰, 10⁻⁵⁰ at p₀ = 0.1).
pub const MAX_LEVELS: usize = 50;

/// Bytes a sample of a level holds besides its dimensions: its margin, noise draw,
/// order and chain bookkeeping, its vectors' headers and the engine's instance and
/// metrics while its batch runs. With [`SAMPLE_BYTES_PER_DIM`], an upper bound of what
/// the peak resident set shows: `rare studies/robustness.toml --spec "power over 12 W"
/// --controller pi --max-levels 3` over 50 ms of the path (38 dimensions) at 500
/// against 5,000 samples per level peaks 1,430 bytes higher per sample (level 0
/// alone: 964); the bound gives 2,944 there.
pub const SAMPLE_BYTES_BASE: u64 = 512;

/// Bytes a sample of a level holds per dimension of the study (see [`SAMPLE_BYTES_BASE`]).
pub const SAMPLE_BYTES_PER_DIM: u64 = 64;

/// One level of a subset simulation.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Level {
    /// The level's threshold `b_j` on the margin (the metric's unit); 0 at the last.
    pub threshold: f64,
    /// The conditional probability `P(Y > b_j | Y > b_{j−1})` (the fraction at level 0).
    pub probability: f64,
    /// The chains' correlation factor `γ_j` (0 at level 0).
    pub gamma: f64,
    /// `δ_j`, this factor's coefficient of variation.
    /// Null in JSON where it is not finite (no failure seen).
    #[schemars(with = "Option<f64>")]
    pub cov: f64,
    /// Of the chains' proposals, the fraction accepted.
    pub acceptance: Option<f64>,
}

/// A subset simulation's estimate.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Estimate {
    pub probability: f64,
    /// The estimate's coefficient of variation `δ` (module docs).
    #[schemars(with = "Option<f64>")]
    pub cov: f64,
    pub levels: Vec<Level>,
    /// Runs in all.
    pub runs: usize,
    /// Whether the last level reached the failure threshold; if not, `probability` is
    /// the probability of exceeding the last threshold, an upper bound.
    pub reached: bool,
    pub settings: Settings,
    /// The backends the runs were made on (through the engine only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub engine: Option<String>,
}

/// A rough 95 % interval of a subset-simulation estimate `p` with coefficient of
/// variation `cov`: the estimate taken as lognormal with that coefficient of variation,
/// `p · exp(∓1.96 s)` with `s² = ln(1 + δ²)`, then divided by `√(1 + δ²)` so that its
/// median sits below the mean `p` as a lognormal's does. The estimate is a product of
/// the levels' fractions, so its logarithm is a sum and near normal; the interval is
/// as rough as `δ` itself (module docs), and `None` where `p` is 0 or `δ` not finite.
///
/// ```
/// use hexrobust::analysis::rare::interval;
/// // small δ: about p (1 ± 1.96 δ)
/// let [lo, hi] = interval(1e-3, 0.01).unwrap();
/// assert!((lo - 0.9804e-3).abs() < 2e-7 && (hi - 1.0196e-3).abs() < 2e-7, "{lo} {hi}");
/// assert!(interval(0.0, 0.3).is_none());
/// ```
pub fn interval(p: f64, cov: f64) -> Option<[f64; 2]> {
    if !(p > 0.0 && p.is_finite() && cov.is_finite() && cov >= 0.0) {
        return None;
    }
    let v = (1.0 + cov * cov).ln();
    let median = p / (1.0 + cov * cov).sqrt();
    let w = 1.96 * v.sqrt();
    Some([median * (-w).exp(), (median * w.exp()).min(1.0)])
}

/// Plain sampling of the same spec and controller, for comparison: `failures` of
/// `instances` (a diverged run fails), the exact 95 % interval, and what the sample
/// resolves in words ([`resolution`]).
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Plain {
    pub instances: u64,
    pub failures: u64,
    pub probability: f64,
    pub ci95: Option<[f64; 2]>,
    pub resolution: Option<String>,
}

/// The plain-sampling tally of `spec` under controller `controller` (its position in
/// the study's list) over the rows of a Monte Carlo run.
pub fn plain(rows: &[Row], spec: &Spec, controller: usize) -> Result<Plain> {
    let m = metric_index(&spec.metric)
        .ok_or_else(|| McError::Study(format!("spec `{}`: `{}` is not a metric", spec.name, spec.metric)))?;
    let n = rows.len() as u64;
    let k = rows
        .iter()
        .filter(|r| r.runs[controller].diverged || spec.fails(r.metric(controller, m)))
        .count() as u64;
    Ok(Plain {
        instances: n,
        failures: k,
        probability: if n == 0 { f64::NAN } else { k as f64 / n as f64 },
        ci95: stats::clopper_pearson(k, n, 0.95),
        resolution: resolution(k, n),
    })
}

/// Plain sampling of `n` instances of the study (its sampler's first `n` points, as a
/// Monte Carlo run of `n` draws them), tallied for `spec` under every controller as
/// the batches finish: memory is one batch's whatever `n` (no row is kept). Returns
/// one [`Plain`] per controller of the study, in its order, the notices and the run's
/// record.
#[allow(clippy::too_many_arguments)]
pub fn plain_sampling(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    spec: &Spec,
    n: u64,
    choice: BackendChoice,
    adapter: Option<&str>,
    progress: impl FnMut(u64),
) -> Result<(Vec<Plain>, Vec<String>, crate::analysis::montecarlo::RunInfo)> {
    let m = metric_index(&spec.metric)
        .ok_or_else(|| McError::Study(format!("spec `{}`: `{}` is not a metric", spec.name, spec.metric)))?;
    let sampler = mc.sampler(n)?;
    let nominal = study.nominal_instance();
    let mut failures = vec![0u64; study.controllers.len()];
    let mut instances = 0u64;
    let (notices, run) = crate::analysis::montecarlo::simulate_each(
        study,
        mc,
        sp,
        0..n,
        choice,
        adapter,
        progress,
        |k| mc.instance(&sampler, &nominal, k),
        |row| {
            instances += 1;
            for (c, f) in failures.iter_mut().enumerate() {
                *f += (row.runs[c].diverged || spec.fails(row.metric(c, m))) as u64;
            }
        },
    )?;
    let plains = failures
        .into_iter()
        .map(|k| Plain {
            instances,
            failures: k,
            probability: if instances == 0 {
                f64::NAN
            } else {
                k as f64 / instances as f64
            },
            ci95: stats::clopper_pearson(k, instances, 0.95),
            resolution: resolution(k, instances),
        })
        .collect();
    Ok((plains, notices, run))
}

/// The correlation factor γ of one level: `chains[c][l]` the failure indicator of state
/// `l` of chain `c` (Au & Beck 2001, eqs 27–29).
fn gamma(chains: &[Vec<bool>], p: f64) -> f64 {
    let nc = chains.len();
    let ns = chains.first().map_or(0, |c| c.len());
    let n = (nc * ns) as f64;
    let r0 = p * (1.0 - p);
    if r0 <= 0.0 || ns < 2 {
        return 0.0;
    }
    let mut g = 0.0;
    for k in 1..ns {
        let mut sum = 0.0;
        for c in chains {
            for l in 0..ns - k {
                if c[l] && c[l + k] {
                    sum += 1.0;
                }
            }
        }
        let rk = sum / (n - (k * nc) as f64) - p * p;
        g += 2.0 * (1.0 - k as f64 / ns as f64) * rk / r0;
    }
    g.max(0.0)
}

/// Runs subset simulation on a margin `y(points, noise)`: `points` in the cube, one
/// noise draw each; `level0` gives the first level's points and draws.
pub fn subset_simulation<E>(
    dims: usize,
    settings: &Settings,
    level0: &dyn Fn(usize) -> (Vec<f64>, u32),
    mut y: impl FnMut(&[Vec<f64>], &[u32]) -> std::result::Result<Vec<[f64; 2]>, E>,
) -> std::result::Result<Estimate, E> {
    // scores [margin, tie-break] in lexicographic order: a total order, so the events
    // {score > b_j} are nested even where the margin is flat (a focus yield of 1)
    let gt = |a: [f64; 2], b: [f64; 2]| score_order(a, b) == std::cmp::Ordering::Greater;
    let n = settings.per_level;
    let normal = Normal::standard();
    let to_u = |z: &[f64]| -> Vec<f64> {
        z.iter()
            .map(|&x| normal.cdf(x).clamp(1e-300, 1.0 - 1e-16))
            .collect()
    };
    let draw = |a: u32, b: u32, c: u32| rng::uniform::<f64>(rng::hash4(settings.seed, a, b, c));
    let gauss = |a: u32, b: u32, c: u32| normal.inverse_cdf(draw(a, b, c).clamp(1e-300, 1.0 - 1e-16));
    // level 0: plain sampling
    let (us, noise): (Vec<Vec<f64>>, Vec<u32>) = (0..n).map(level0).unzip();
    let mut zs: Vec<Vec<f64>> = us
        .iter()
        .map(|u| u.iter().map(|&x| normal.inverse_cdf(x)).collect())
        .collect();
    let mut noises = noise;
    let mut ys = y(&us, &noises)?;
    let mut runs = n;
    let nc = (n as f64 * settings.p0).round() as usize;
    let ns = n / nc;
    let mut levels = Vec::new();
    let mut product = 1.0;
    let mut cov2 = 0.0;
    // noise draws the chains propose: far from the study's own instance indices
    let mut next_noise: u32 = 0x8000_0000;
    // whether the level's samples are chains (every level after the first)
    let mut from_chains = false;
    let mut acceptance = None;
    for level in 0..settings.max_levels {
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| score_order(ys[b], ys[a]).then(a.cmp(&b)));
        // the threshold: the (nc+1)-th largest score, so that nc samples exceed it
        let b = ys[order[nc]];
        let failing = ys.iter().filter(|v| v[0] > 0.0).count();
        let reached_now = b[0] >= 0.0;
        let last = reached_now || level + 1 == settings.max_levels;
        // the final event is the spec's, margin > 0, whatever the tie-break
        let exceeds = |v: [f64; 2]| if reached_now { v[0] > 0.0 } else { gt(v, b) };
        let threshold = if reached_now { 0.0 } else { b[0] };
        let exceed = if reached_now {
            failing
        } else {
            ys.iter().filter(|&&v| gt(v, b)).count()
        };
        let p = exceed as f64 / n as f64;
        // γ of this level's indicator I(Y > threshold) along the chains that made it
        let gamma_j = if from_chains {
            let chains: Vec<Vec<bool>> = (0..nc)
                .map(|c| (0..ns).map(|l| exceeds(ys[c * ns + l])).collect())
                .collect();
            gamma(&chains, p)
        } else {
            0.0
        };
        let delta2 = if p > 0.0 {
            (1.0 - p) / (n as f64 * p) * (1.0 + gamma_j)
        } else {
            f64::INFINITY
        };
        cov2 += delta2;
        product *= p;
        levels.push(Level {
            threshold,
            probability: p,
            gamma: gamma_j,
            cov: delta2.sqrt(),
            acceptance,
        });
        if last || p == 0.0 {
            return Ok(Estimate {
                probability: product,
                cov: cov2.sqrt(),
                levels,
                runs,
                reached: reached_now,
                settings: *settings,
                engine: None,
            });
        }
        // grow nc chains of ns states from the nc largest, conditional on Y > threshold;
        // chain c's states are stored at c·ns … c·ns + ns − 1, its seed first
        let seeds: Vec<usize> = order[..nc].to_vec();
        let mut cz: Vec<Vec<f64>> = seeds.iter().map(|&i| zs[i].clone()).collect();
        let mut cn: Vec<u32> = seeds.iter().map(|&i| noises[i]).collect();
        let mut cy: Vec<[f64; 2]> = seeds.iter().map(|&i| ys[i]).collect();
        let mut new_z = vec![Vec::new(); n];
        let mut new_n = vec![0u32; n];
        let mut new_y = vec![[0.0; 2]; n];
        for c in 0..nc {
            new_z[c * ns] = cz[c].clone();
            new_n[c * ns] = cn[c];
            new_y[c * ns] = cy[c];
        }
        let mut accepted = 0usize;
        for step in 1..ns {
            let key = (level * 1000 + step) as u32;
            let cand: Vec<Vec<f64>> = (0..nc)
                .map(|c| {
                    (0..dims)
                        .map(|d| {
                            let cur = cz[c][d];
                            let xi = cur + settings.proposal_sd * gauss(key, c as u32, 2 * d as u32);
                            let ratio = (-(xi * xi - cur * cur) / 2.0).exp();
                            if draw(key, c as u32, 2 * d as u32 + 1) < ratio {
                                xi
                            } else {
                                cur
                            }
                        })
                        .collect()
                })
                .collect();
            let cand_noise: Vec<u32> = (0..nc)
                .map(|_| {
                    next_noise = next_noise.wrapping_add(1);
                    next_noise
                })
                .collect();
            let cu: Vec<Vec<f64>> = cand.iter().map(|z| to_u(z)).collect();
            let cyv = y(&cu, &cand_noise)?;
            runs += nc;
            for c in 0..nc {
                if gt(cyv[c], b) {
                    cz[c] = cand[c].clone();
                    cn[c] = cand_noise[c];
                    cy[c] = cyv[c];
                    accepted += 1;
                }
                new_z[c * ns + step] = cz[c].clone();
                new_n[c * ns + step] = cn[c];
                new_y[c * ns + step] = cy[c];
            }
        }
        acceptance = Some(accepted as f64 / (nc * (ns - 1)) as f64);
        zs = new_z;
        noises = new_n;
        ys = new_y;
        from_chains = true;
    }
    unreachable!("the last level returns")
}

/// Subset simulation of `spec`'s failure probability under controller `controller` of a
/// Monte Carlo study, every run through the engine. `progress` is called after each
/// batch with the runs of the current level so far (`"level 0"`, `"level 1"`, …, of
/// `per_level` each).
#[allow(clippy::too_many_arguments)]
pub fn estimate(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    spec: &Spec,
    controller: usize,
    settings: &Settings,
    choice: BackendChoice,
    adapter: Option<&str>,
    progress: &mut dyn FnMut(Progress),
) -> Result<Estimate> {
    settings.check().map_err(McError::Study)?;
    let dims = mc.dims();
    if dims == 0 {
        return Err(McError::Study(format!(
            "{}: the study has no uncertain parameter to sample",
            study.source.display()
        )));
    }
    let sampler = mc.sampler(settings.per_level as u64)?;
    let mut ev = Evaluator::new(study, mc, sp, &[controller], choice, adapter)?;
    let level0 = |i: usize| (sampler.point(i as u64), i as u32);
    // the level of each batch: the first is level 0 (N points), then each level is
    // 1/p₀ − 1 chain steps of N p₀ points (its seeds, carried over, are not rerun)
    let n = settings.per_level as u64;
    let chains = (settings.per_level as f64 * settings.p0).round() as u64;
    let steps = n / chains - 1;
    let mut batches = 0u64;
    // ties in the margin are broken by the accumulated leg error (design::score)
    let mut e = subset_simulation(dims, settings, &level0, |pts, noise| -> Result<Vec<[f64; 2]>> {
        let scores = ev
            .evaluate_each(pts, noise)?
            .iter()
            .map(|e| score(spec, &e.runs[0]))
            .collect();
        let (level, done) = match batches {
            0 => (0, n),
            b => (1 + (b - 1) / steps, chains * (1 + (b - 1) % steps + 1)),
        };
        batches += 1;
        progress(Progress::new(format!("level {level}"), done, n));
        scores
    })?;
    e.engine = Some(ev.engines().join(", then "));
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn level0(seed: u32, dims: usize) -> impl Fn(usize) -> (Vec<f64>, u32) {
        move |i| {
            let u = (0..dims)
                .map(|d| rng::uniform::<f64>(rng::hash4(seed, i as u32, d as u32, 77)))
                .collect();
            (u, i as u32)
        }
    }

    /// The linear limit state `Σ z_d / √d − β` in 10 standard normal dimensions has
    /// `P = Φ(−β)`; at β = 3.09, P = 1.00e-3. Over 40 independent runs of N = 500 per
    /// level: every estimate within 4 of its own δ of the truth, the mean within 3
    /// standard errors, and the reported δ within a factor of 1.6 of the spread the runs
    /// show (Au & Beck's δ neglects the levels' correlation, so it may read low, not by
    /// that much at this P).
    #[test]
    fn subset_simulation_recovers_a_known_small_probability() {
        let dims = 10;
        let beta = 3.09;
        let truth = Normal::standard().cdf(-beta);
        let n = Normal::standard();
        let mut estimates = Vec::new();
        let mut covs = Vec::new();
        for seed in 1..=40u32 {
            let settings = Settings {
                seed,
                ..Settings::default()
            };
            let e = subset_simulation(
                dims,
                &settings,
                &level0(seed, dims),
                |pts, _| -> std::result::Result<Vec<[f64; 2]>, ()> {
                    Ok(pts
                        .iter()
                        .map(|u| {
                            [
                                u.iter().map(|&x| n.inverse_cdf(x)).sum::<f64>() / (dims as f64).sqrt()
                                    - beta,
                                0.0,
                            ]
                        })
                        .collect())
                },
            )
            .unwrap();
            assert!(e.reached, "seed {seed}: {e:?}");
            assert!(
                (e.probability - truth).abs() < 4.0 * e.cov * truth,
                "seed {seed}: {} against {truth} with δ {}",
                e.probability,
                e.cov
            );
            // 10⁻³ = 0.1³: the last threshold reaches 0 at the third or fourth level
            assert!(
                (3..=4).contains(&e.levels.len()),
                "seed {seed}: {} levels",
                e.levels.len()
            );
            estimates.push(e.probability);
            covs.push(e.cov);
        }
        let m = estimates.iter().sum::<f64>() / 40.0;
        let sd = (estimates.iter().map(|p| (p - m) * (p - m)).sum::<f64>() / 39.0).sqrt();
        assert!(
            (m - truth).abs() < 3.0 * sd / 40f64.sqrt(),
            "mean {m} against {truth}, sd {sd}"
        );
        let reported = covs.iter().sum::<f64>() / 40.0;
        let observed = sd / m;
        assert!(
            reported / observed < 1.6 && observed / reported < 1.6,
            "reported δ {reported:.3} against observed {observed:.3}"
        );
    }

    /// A margin that is flat except in the failure region (a yield of 1 nearly
    /// everywhere) gives the levels nothing to climb; its tie-break does. With the
    /// margin −0.01 unless z₁ > 3.09 (then +1) and z₁ as the tie-break, P = Φ(−3.09):
    /// recovered within 4 δ, where without the tie-break the first level would hold no
    /// sample above its threshold.
    #[test]
    fn a_flat_margin_is_climbed_by_its_tie_break() {
        let n = Normal::standard();
        let truth = n.cdf(-3.09);
        for seed in [1u32, 2, 3] {
            let settings = Settings {
                seed,
                ..Settings::default()
            };
            let e = subset_simulation(
                4,
                &settings,
                &level0(seed, 4),
                |pts, _| -> std::result::Result<Vec<[f64; 2]>, ()> {
                    Ok(pts
                        .iter()
                        .map(|u| {
                            let z = n.inverse_cdf(u[0]);
                            [if z > 3.09 { 1.0 } else { -0.01 }, z]
                        })
                        .collect())
                },
            )
            .unwrap();
            assert!(e.reached, "seed {seed}: {e:?}");
            assert!(
                (e.probability - truth).abs() < 4.0 * e.cov * truth,
                "seed {seed}: {} against {truth} (δ {})",
                e.probability,
                e.cov
            );
        }
    }

    /// A probability above p₀ needs no conditional level: the estimate is plain
    /// sampling's fraction of the first level.
    #[test]
    fn a_common_failure_is_plain_sampling() {
        let e = subset_simulation(
            2,
            &Settings::default(),
            &level0(3, 2),
            |pts, _| -> std::result::Result<Vec<[f64; 2]>, ()> {
                Ok(pts.iter().map(|u| [u[0] - 0.7, 0.0]).collect())
            },
        )
        .unwrap();
        assert_eq!(e.levels.len(), 1);
        let plain = (0..500).filter(|&i| level0(3, 2)(i).0[0] > 0.7).count() as f64 / 500.0;
        assert_eq!(e.probability, plain);
        assert_eq!(e.runs, 500);
        assert!(Settings {
            per_level: 55,
            ..Settings::default()
        }
        .check()
        .is_err());
        assert!(Settings {
            p0: 0.6,
            ..Settings::default()
        }
        .check()
        .is_err());
    }

    /// Through the engine: a spec on the PI's accumulated error, set so that a few per
    /// cent of the robustness study's platforms fail it over the first second, estimated
    /// by subset simulation (N = 100 per level) and by plain sampling of 1000 instances:
    /// the two agree within three of their combined standard errors.
    #[test]
    fn subset_simulation_through_the_engine_agrees_with_plain_sampling() {
        let study = Study::parse(
            include_str!("../../studies/robustness.toml"),
            std::path::Path::new("studies/robustness.toml"),
        )
        .unwrap();
        let mc = study.montecarlo.clone().unwrap();
        let sp = study.setpoints().unwrap().truncated(1000);
        let pi = study.controllers.iter().position(|c| c.name == "pi").unwrap();
        let m = crate::analysis::montecarlo::metric_index("mean_abs_error_sum_mm").unwrap();
        let plain = crate::analysis::montecarlo::simulate(
            &study,
            &mc,
            &sp,
            1000,
            0..1000,
            BackendChoice::Cpu,
            None,
            |_| {},
        )
        .unwrap();
        let mut errs: Vec<f64> = plain.rows.iter().map(|r| r.metric(pi, m)).collect();
        errs.sort_by(|a, b| a.total_cmp(b));
        // the 97th percentile: P(fail) ≈ 0.03, below p₀, so one conditional level runs
        let spec = Spec {
            name: "error".into(),
            metric: "mean_abs_error_sum_mm".into(),
            above: Some(errs[970]),
            below: None,
            max_probability: None,
            gate: false,
        };
        let k = errs.iter().filter(|&&e| spec.fails(e)).count() as f64;
        let p_plain = k / 1000.0;
        let se_plain = (p_plain * (1.0 - p_plain) / 1000.0).sqrt();
        let settings = Settings {
            per_level: 100,
            ..Settings::default()
        };
        let mut calls = Vec::new();
        let e = estimate(
            &study,
            &mc,
            &sp,
            &spec,
            pi,
            &settings,
            BackendChoice::Cpu,
            None,
            &mut |p| calls.push(p),
        )
        .unwrap();
        // level 0 in one call, then each level's nine chain steps of ten chains
        assert_eq!(calls[0], Progress::new("level 0", 100, 100));
        assert_eq!(calls[1], Progress::new("level 1", 20, 100));
        assert_eq!(calls[9], Progress::new("level 1", 100, 100));
        assert_eq!(calls.len(), 1 + 9 * (e.levels.len() - 1));
        assert_eq!(e.runs, 100 + 90 * (e.levels.len() - 1));
        assert!(e.reached && e.levels.len() >= 2, "{e:?}");
        let se = e.cov * e.probability;
        assert!(
            (e.probability - p_plain).abs() < 3.0 * (se * se + se_plain * se_plain).sqrt(),
            "subset {} (δ {}) against plain {p_plain} ± {se_plain}",
            e.probability,
            e.cov
        );
    }
}
