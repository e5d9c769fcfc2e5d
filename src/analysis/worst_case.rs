//! The worst platform in the uncertainty box: a derivative-free search for the platform
//! that fails a spec by the most.
//!
//! # The problem
//!
//! For one controller and one failure spec, find `y* = argmax J(y)` over the search box
//! `B = Π [a_d, b_d]` of the sampler's cube ([`crate::analysis::design::search_box`]),
//! `J(y)` the spec margin of the platform at `y` ([`crate::analysis::design::spec_margin`]:
//! how far the metric is past the threshold, `+∞` for a diverged run). `J` is a whole
//! closed-loop simulation: no gradient, possibly discontinuous (sticking, end stops), and
//! its largest values often sit on the box's faces. A sample of `N` instances sees the
//! worst of `N` random points; a search spends its runs where `J` is large.
//!
//! # Differential evolution
//!
//! DE/rand/1/bin (Storn & Price 1997) on a population of `P` points, one engine batch per
//! generation. For each member `x_i`: three other distinct members `r₁, r₂, r₃`, the
//! mutant `v = x_{r₁} + F (x_{r₂} − x_{r₃})`, the trial `t_d = v_d` where a uniform draw is
//! below `CR` (and at one random coordinate always), else `x_{i,d}`, then clamped to `B`
//! (so the faces and vertices, where a monotone `J` peaks, are reached exactly); `t`
//! replaces `x_i` when `J(t) ≥ J(x_i)`. The best member never gets worse. The first
//! population is a Latin hypercube over `B` with the given seed points (the worst sampled
//! instance, when there is one) in place of its first members, so the search starts from
//! the sample's answer and can only improve on it.
//!
//! A spec's margin can be flat over much of the box (a fraction of frames in focus is
//! 1 for most platforms, and moves in steps of one frame), and DE cannot climb a
//! plateau; ties are broken by the controller's accumulated leg error, so the search
//! moves towards worse tracking until the margin itself moves.
//!
//! Every random choice is `uniform(hash4(seed, generation, member, k))`, so a search is a
//! pure function of its settings: the same on every run, thread count and backend (up to
//! the backend's own agreement).
//!
//! **Noise.** Every point runs with the noise draws of one instance (common random
//! numbers): the worst sampled instance's when searching from a sample, so the two are
//! compared under the same noise. The found platform is then run again under other noise
//! draws ([`Settings::noise_replicates`]), beside the sampled worst, so that a platform is
//! not called worse for a lucky draw.

use crate::analysis::design::{row_margin, score, score_order, search_box, Evaluated, Evaluator};
use crate::analysis::montecarlo::{metric_index, McError, Row};
use crate::analysis::Progress;
use crate::engine::BackendChoice;
use crate::model::rng;
use crate::model::trajectory::Setpoints;
use crate::study::sampling::{Sampler, SamplerKind};
use crate::study::uncertainty::{MonteCarlo, Spec};
use crate::study::Study;
use serde::Serialize;

type Result<T> = std::result::Result<T, McError>;

/// The search's settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Settings {
    /// Members of the population (≥ 4): one engine batch per generation.
    pub population: usize,
    /// Generations after the first population.
    pub generations: usize,
    /// The differential weight F.
    pub weight: f64,
    /// The crossover probability CR.
    pub crossover: f64,
    pub seed: u32,
    /// Other noise draws the found and the sampled worst are run under.
    pub noise_replicates: u32,
}

impl Default for Settings {
    /// 24 members over 20 generations (504 runs), F = 0.6, CR = 0.9: Storn and Price's
    /// usual range (F 0.5–1, CR 0.8–1 for dependent parameters), a population about the
    /// box's dimension for the studies here.
    fn default() -> Self {
        Settings {
            population: 24,
            generations: 20,
            weight: 0.6,
            crossover: 0.9,
            seed: 1,
            noise_replicates: 8,
        }
    }
}

impl Settings {
    /// Whether the settings can run, else what to change.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.population < 4 {
            return Err(format!(
                "--population {}: differential evolution needs at least 4 members (give 4 or more)",
                self.population
            ));
        }
        if !(self.weight > 0.0 && self.weight <= 2.0) {
            return Err(format!("weight = {}: F must be in (0, 2]", self.weight));
        }
        if !(0.0..=1.0).contains(&self.crossover) {
            return Err(format!("crossover = {}: CR must be in [0, 1]", self.crossover));
        }
        if self.generations > MAX_GENERATIONS {
            return Err(format!(
                "--generations {}: more than the {} allowed (each is one engine batch of the population, and the report plots every one); give at most that",
                self.generations,
                crate::study::budget::thousands(MAX_GENERATIONS as u64)
            ));
        }
        if self.noise_replicates > MAX_NOISE_REPLICATES {
            return Err(format!(
                "--noise-replicates {}: more than the {} allowed (each is one run of the found and of the sampled worst); give at most that",
                self.noise_replicates,
                crate::study::budget::thousands(MAX_NOISE_REPLICATES as u64)
            ));
        }
        if self.population as u64 > crate::study::uncertainty::MAX_INSTANCES {
            return Err(format!(
                "--population {}: more than the 4,294,967,295 members a batch may key (a 32-bit index)",
                self.population
            ));
        }
        Ok(())
    }

    /// Checks the population against the memory budget for a study of `mc`'s
    /// dimensions: each member's point and its trial's, their scores, and the engine's
    /// instance, metrics and row while the generation's batch runs
    /// ([`MEMBER_BYTES_BASE`] + [`MEMBER_BYTES_PER_DIM`] per dimension); the trace of
    /// the generations on top.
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
            format!("--population {}", self.population),
            self.population as u64,
            "member",
            MEMBER_BYTES_BASE + MEMBER_BYTES_PER_DIM * mc.dims() as u64,
        )
        .plus_fixed((self.generations as u64 + 1) * std::mem::size_of::<Generation>() as u64)
        .in_batches()
    }

    /// The runs the search takes: the population at every generation, the first
    /// included, and the noise replicates of the found and the sampled worst.
    pub fn runs(&self) -> u64 {
        (self.population as u64)
            .saturating_mul(self.generations as u64 + 1)
            .saturating_add(2 * u64::from(self.noise_replicates))
    }
}

/// The most generations a search may run: 100,000.
pub const MAX_GENERATIONS: usize = 100_000;

/// The most noise replicates: 10,000 (the found platform's margin to a fraction of a
/// percent of its spread over the noise).
pub const MAX_NOISE_REPLICATES: u32 = 10_000;

/// Bytes a member holds besides its dimensions (see [`Settings::check_memory`]). With
/// [`MEMBER_BYTES_PER_DIM`], an upper bound of what VmHWM shows: `worst
/// studies/robustness.toml` (38 dimensions) with 1,000 against 10,000 members over one
/// generation peaks 1,007 bytes higher per member; the bound gives 1,728 there.
pub const MEMBER_BYTES_BASE: u64 = 512;

/// Bytes a member holds per dimension: its point, its trial, the sampled values of its
/// instance and row (four `f64`).
pub const MEMBER_BYTES_PER_DIM: u64 = 32;

/// The best member after each generation.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Generation {
    pub generation: usize,
    /// Objective evaluations so far.
    pub evaluations: usize,
    pub best: f64,
    /// The population's median objective.
    pub median: f64,
    /// The population's lower and upper quartiles of the objective (its spread).
    pub lower_quartile: f64,
    pub upper_quartile: f64,
}

/// What a search found: the best point of the cube and its objective, and how it got
/// there.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Found {
    pub u: Vec<f64>,
    pub value: f64,
    pub trace: Vec<Generation>,
    pub evaluations: usize,
}

/// The `q`-quantile of `v` by linear interpolation between order statistics (type 7,
/// R's default): the median at 0.5, the average of the middle two for an even count.
fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s: Vec<f64> = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let h = q * (s.len() - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    if lo == hi || s[lo] == s[hi] {
        return s[lo];
    }
    s[lo] + (h - lo as f64) * (s[hi] - s[lo])
}

fn generation(g: usize, evaluations: usize, best: f64, values: &[f64]) -> Generation {
    Generation {
        generation: g,
        evaluations,
        best,
        median: quantile(values, 0.5),
        lower_quartile: quantile(values, 0.25),
        upper_quartile: quantile(values, 0.75),
    }
}

/// Maximises `objective` over `bounds` by DE/rand/1/bin (module docs); `objective` is
/// called once per generation with the whole population and returns one score each,
/// `[value, tie-break]`, compared by value and then by the tie-break. `seeds` replace
/// the first members of the first population.
///
/// ```
/// use hexrobust::analysis::worst_case::{maximise, Settings};
/// // a linear objective peaks at a vertex: (1, 0, 1)
/// let f = |pts: &[Vec<f64>]| -> Result<Vec<[f64; 2]>, String> {
///     Ok(pts.iter().map(|u| [2.0 * u[0] - u[1] + 0.5 * u[2], 0.0]).collect())
/// };
/// let found = maximise(&[[0.0, 1.0]; 3], &Settings::default(), &[], f).unwrap();
/// assert_eq!(found.u, vec![1.0, 0.0, 1.0]);
/// ```
pub fn maximise<E>(
    bounds: &[[f64; 2]],
    settings: &Settings,
    seeds: &[Vec<f64>],
    mut objective: impl FnMut(&[Vec<f64>]) -> std::result::Result<Vec<[f64; 2]>, E>,
) -> std::result::Result<Found, E> {
    let dims = bounds.len();
    let np = settings.population.max(4);
    let draw = |g: usize, i: usize, k: usize| {
        rng::uniform::<f64>(rng::hash4(settings.seed, g as u32, i as u32, k as u32))
    };
    let clamp = |d: usize, x: f64| x.clamp(bounds[d][0], bounds[d][1]);
    // the first population: a Latin hypercube over the box, the seeds first
    let lhs = Sampler::new(SamplerKind::LatinHypercube, settings.seed, dims.max(1), np as u64)
        .expect("a Latin hypercube of a few dimensions and members");
    let mut pop: Vec<Vec<f64>> = (0..np)
        .map(|i| {
            if let Some(s) = seeds.get(i) {
                return (0..dims).map(|d| clamp(d, s[d])).collect();
            }
            let u = lhs.point(i as u64);
            (0..dims)
                .map(|d| bounds[d][0] + u[d] * (bounds[d][1] - bounds[d][0]))
                .collect()
        })
        .collect();
    let mut fit = objective(&pop)?;
    let mut evaluations = np;
    let best_of = |fit: &[[f64; 2]]| {
        (0..fit.len())
            .max_by(|&a, &b| score_order(fit[a], fit[b]).then(b.cmp(&a)))
            .unwrap()
    };
    let values = |fit: &[[f64; 2]]| fit.iter().map(|f| f[0]).collect::<Vec<f64>>();
    let mut trace = vec![generation(0, evaluations, fit[best_of(&fit)][0], &values(&fit))];
    for g in 1..=settings.generations {
        let trials: Vec<Vec<f64>> = (0..np)
            .map(|i| {
                // three distinct members other than i, by rejection on the hash stream
                let mut picks = [usize::MAX; 3];
                let mut k = 0;
                for slot in 0..3 {
                    loop {
                        let r = ((draw(g, i, k) * np as f64) as usize).min(np - 1);
                        k += 1;
                        if r != i && !picks[..slot].contains(&r) {
                            picks[slot] = r;
                            break;
                        }
                    }
                }
                let [r1, r2, r3] = picks;
                let always = ((draw(g, i, 1000) * dims as f64) as usize).min(dims.saturating_sub(1));
                (0..dims)
                    .map(|d| {
                        if d == always || draw(g, i, 2000 + d) < settings.crossover {
                            clamp(d, pop[r1][d] + settings.weight * (pop[r2][d] - pop[r3][d]))
                        } else {
                            pop[i][d]
                        }
                    })
                    .collect()
            })
            .collect();
        let tf = objective(&trials)?;
        evaluations += np;
        for (i, (t, f)) in trials.into_iter().zip(tf).enumerate() {
            if score_order(f, fit[i]) != std::cmp::Ordering::Less {
                pop[i] = t;
                fit[i] = f;
            }
        }
        trace.push(generation(g, evaluations, fit[best_of(&fit)][0], &values(&fit)));
    }
    let b = best_of(&fit);
    Ok(Found {
        u: pop[b].clone(),
        value: fit[b][0],
        trace,
        evaluations,
    })
}

/// A platform with its parameters and what one controller made of it.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Platform {
    /// The sampler's coordinates.
    pub u: Vec<f64>,
    /// `(column, value)` in [`MonteCarlo::columns`] order, in the study's units.
    pub parameters: Vec<(String, f64)>,
}

/// One controller on the found platform.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct UnderController {
    pub controller: String,
    /// The spec's metric (its unit is the metric's).
    pub metric: f64,
    /// The margin to the spec (positive: fails), under the search's noise draw.
    pub margin: f64,
    pub fails: bool,
    pub diverged: bool,
}

/// The worst platform found for one spec and controller.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct WorstCase {
    pub spec: String,
    pub metric: String,
    pub controller: String,
    pub settings: Settings,
    /// The noise draw (instance index) every point ran with.
    pub noise_index: u32,
    pub platform: Platform,
    /// The spec's metric and margin on the found platform.
    pub metric_value: f64,
    pub margin: f64,
    /// The worst sampled instance (by the same margin), when a sample was given.
    pub sampled_worst: Option<SampledWorst>,
    /// The found platform under every controller of the study (same noise draw).
    pub every_controller: Vec<UnderController>,
    /// The margin of the found platform and of the sampled worst under
    /// `noise_replicates` other noise draws: mean and smallest.
    pub replicates: Option<Replicates>,
    pub trace: Vec<Generation>,
    pub runs: u64,
    /// The backends the runs were made on (`, then ` between them).
    pub engine: String,
}

/// The sample's own worst instance.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SampledWorst {
    pub instance: u64,
    /// Of this many sampled instances.
    pub of: usize,
    pub metric_value: f64,
    pub margin: f64,
}

/// Margins under other noise draws.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Replicates {
    pub draws: u32,
    pub found_mean_margin: f64,
    pub found_min_margin: f64,
    pub sampled_mean_margin: Option<f64>,
    pub sampled_max_margin: Option<f64>,
}

/// Searches the worst platform for `spec` under controller `controller` (its position
/// in the study's list). `sample` (the rows of a Monte Carlo run of the same study,
/// with `mc`'s sampler over `sample_n` instances) seeds the search with its worst
/// instance and is compared against it. `progress` is called after each generation
/// (`"generation"`, of `generations + 1`) and each noise replicate (`"noise draw"`).
#[allow(clippy::too_many_arguments)]
pub fn search(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    spec: &Spec,
    controller: usize,
    settings: &Settings,
    sample: Option<(&[Row], u64)>,
    choice: BackendChoice,
    adapter: Option<&str>,
    progress: &mut dyn FnMut(Progress),
) -> Result<WorstCase> {
    settings.check().map_err(McError::Study)?;
    let m = metric_index(&spec.metric)
        .ok_or_else(|| McError::Study(format!("spec `{}`: `{}` is not a metric", spec.name, spec.metric)))?;
    if mc.dims() == 0 {
        return Err(McError::Study(format!(
            "{}: the study has no uncertain parameter, so there is no box to search",
            study.source.display()
        )));
    }
    let name = study.controllers[controller].name.clone();
    // the sample's worst instance under this controller, by the same margin
    let mut sampled_worst = None;
    let mut seeds = Vec::new();
    let mut noise_index = 0u32;
    if let Some((rows, n)) = sample {
        let sampler = mc.sampler(n)?;
        let mut worst: Option<(usize, f64)> = None;
        for (j, r) in rows.iter().enumerate() {
            let g = row_margin(spec, &r.runs[controller])?;
            if worst.is_none_or(|(_, w)| g > w) {
                worst = Some((j, g));
            }
        }
        if let Some((j, g)) = worst {
            let r = &rows[j];
            noise_index = r.index as u32;
            seeds.push(sampler.point(r.index));
            sampled_worst = Some(SampledWorst {
                instance: r.index,
                of: rows.len(),
                metric_value: r.metric(controller, m),
                margin: g,
            });
        }
    }
    let bounds = search_box(mc);
    let mut ev = Evaluator::new(study, mc, sp, &[controller], choice, adapter)?;
    // ties in the margin are broken by the accumulated error (design::score)
    let generations = settings.generations as u64 + 1;
    let mut evaluated = 0u64;
    let found = maximise(&bounds, settings, &seeds, |pts| -> Result<Vec<[f64; 2]>> {
        let scores = ev
            .evaluate(pts, noise_index)?
            .iter()
            .map(|e| score(spec, &e.runs[0]))
            .collect();
        evaluated += 1;
        progress(Progress::new("generation", evaluated, generations));
        scores
    })?;
    // the found platform under every controller, then under other noise draws
    let mut all = Evaluator::new(study, mc, sp, &[], choice, adapter)?;
    let e: Evaluated = all
        .evaluate(std::slice::from_ref(&found.u), noise_index)?
        .remove(0);
    let every_controller = study
        .controllers
        .iter()
        .zip(&e.runs)
        .map(|(c, r)| {
            let margin = row_margin(spec, r)?;
            Ok(UnderController {
                controller: c.name.clone(),
                metric: r.metrics[m],
                margin,
                fails: margin > 0.0,
                diverged: r.diverged,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let replicates = if settings.noise_replicates > 0 {
        let draws: Vec<u32> = (1..=settings.noise_replicates)
            .map(|k| noise_index.wrapping_add(1_000_003u32.wrapping_mul(k)))
            .collect();
        let total = u64::from(settings.noise_replicates) * (1 + seeds.len().min(1) as u64);
        let mut replicated = 0u64;
        let mut margins = |u: &[f64]| -> Result<Vec<f64>> {
            let mut out = Vec::new();
            for &d in &draws {
                let r = ev.evaluate(&[u.to_vec()], d)?;
                out.push(row_margin(spec, &r[0].runs[0])?);
                replicated += 1;
                progress(Progress::new("noise draw", replicated, total));
            }
            Ok(out)
        };
        let f = margins(&found.u)?;
        let s = match seeds.first() {
            Some(u) => Some(margins(u)?),
            None => None,
        };
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        Some(Replicates {
            draws: settings.noise_replicates,
            found_mean_margin: mean(&f),
            found_min_margin: f.iter().copied().fold(f64::INFINITY, f64::min),
            sampled_mean_margin: s.as_deref().map(mean),
            sampled_max_margin: s
                .as_deref()
                .map(|v| v.iter().copied().fold(f64::NEG_INFINITY, f64::max)),
        })
    } else {
        None
    };
    let runs = ev.runs + all.runs;
    let mut engines = ev.engines();
    for e in all.engines() {
        if !engines.contains(&e) {
            engines.push(e);
        }
    }
    let columns = mc.columns();
    Ok(WorstCase {
        spec: spec.name.clone(),
        metric: spec.metric.clone(),
        controller: name,
        settings: *settings,
        noise_index,
        platform: Platform {
            u: found.u.clone(),
            parameters: columns.into_iter().zip(e.values.iter().copied()).collect(),
        },
        metric_value: e.runs[controller].metrics[m],
        margin: found.value,
        sampled_worst,
        every_controller,
        replicates,
        trace: found.trace,
        runs,
        engine: engines.join(", then "),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A linear objective's maximum is the vertex its signs pick, reached exactly (the
    /// clamp puts trials on the faces), in 10 dimensions and from any seed.
    #[test]
    fn a_linear_objective_is_maximised_at_its_vertex() {
        let w = [1.0, -2.0, 0.5, -0.1, 3.0, -0.7, 0.2, 1.5, -1.0, 0.05];
        let bounds: Vec<[f64; 2]> = (0..10)
            .map(|d| [0.1 * (d % 3) as f64, 0.9 + 0.01 * d as f64])
            .collect();
        let want: Vec<f64> = w
            .iter()
            .zip(&bounds)
            .map(|(w, b)| if *w > 0.0 { b[1] } else { b[0] })
            .collect();
        for seed in [1, 2, 3] {
            let settings = Settings {
                population: 30,
                generations: 300,
                seed,
                ..Settings::default()
            };
            let f = |pts: &[Vec<f64>]| -> std::result::Result<Vec<[f64; 2]>, ()> {
                Ok(pts
                    .iter()
                    .map(|u| [u.iter().zip(&w).map(|(x, w)| x * w).sum(), 0.0])
                    .collect())
            };
            let found = maximise(&bounds, &settings, &[], f).unwrap();
            for d in 0..10 {
                assert!(
                    (found.u[d] - want[d]).abs() < 1e-6,
                    "seed {seed}, coordinate {d}: {} against the vertex's {}",
                    found.u[d],
                    want[d]
                );
            }
            // the best never gets worse
            for g in found.trace.windows(2) {
                assert!(g[1].best >= g[0].best, "{g:?}");
            }
            assert_eq!(found.evaluations, 30 * 301);
        }
    }

    /// An interior maximum with a narrow peak among broad local ones (a Rastrigin-like
    /// landscape): the search ends near the global peak, and a seed at the answer
    /// is kept.
    #[test]
    fn a_multimodal_objective_reaches_its_global_peak() {
        let peak = [0.31, 0.72, 0.55, 0.18];
        let f = |pts: &[Vec<f64>]| -> std::result::Result<Vec<[f64; 2]>, ()> {
            Ok(pts
                .iter()
                .map(|u| {
                    let v = -u
                        .iter()
                        .zip(&peak)
                        .map(|(x, p)| {
                            let z = 10.0 * (x - p);
                            z * z - 3.0 * (2.0 * std::f64::consts::PI * z).cos() + 3.0
                        })
                        .sum::<f64>();
                    [v, 0.0]
                })
                .collect())
        };
        let settings = Settings {
            population: 40,
            generations: 150,
            ..Settings::default()
        };
        let found = maximise(&[[0.0, 1.0]; 4], &settings, &[], f).unwrap();
        for d in 0..4 {
            assert!(
                (found.u[d] - peak[d]).abs() < 1e-3,
                "coordinate {d}: {:?}",
                found.u
            );
        }
        let seeded = maximise(
            &[[0.0, 1.0]; 4],
            &Settings {
                generations: 0,
                ..settings
            },
            &[peak.to_vec()],
            f,
        )
        .unwrap();
        assert_eq!(seeded.u, peak.to_vec());
    }

    /// The quartiles are type-7 quantiles: checked on small samples by hand.
    #[test]
    fn the_population_quantiles_interpolate_order_statistics() {
        assert_eq!(quantile(&[4.0, 1.0, 3.0, 2.0], 0.5), 2.5);
        assert_eq!(quantile(&[4.0, 1.0, 3.0, 2.0], 0.25), 1.75);
        assert_eq!(quantile(&[4.0, 1.0, 3.0, 2.0], 0.75), 3.25);
        assert_eq!(quantile(&[5.0, 1.0, 3.0], 0.5), 3.0);
        assert_eq!(
            quantile(&[2.0, f64::INFINITY, f64::INFINITY], 0.75),
            f64::INFINITY
        );
        let g = generation(0, 5, 9.0, &[1.0, 2.0, 3.0, 4.0, 9.0]);
        assert_eq!((g.lower_quartile, g.median, g.upper_quartile), (2.0, 3.0, 4.0));
    }

    /// The same settings give the same search; another seed another path.
    #[test]
    fn a_search_is_a_pure_function_of_its_settings() {
        let f = |pts: &[Vec<f64>]| -> std::result::Result<Vec<[f64; 2]>, ()> {
            Ok(pts
                .iter()
                .map(|u| [(7.0 * u[0]).sin() * (5.0 * u[1]).cos(), 0.0])
                .collect())
        };
        let s = Settings::default();
        let a = maximise(&[[0.0, 1.0]; 2], &s, &[], f).unwrap();
        let b = maximise(&[[0.0, 1.0]; 2], &s, &[], f).unwrap();
        assert_eq!(a, b);
        let c = maximise(&[[0.0, 1.0]; 2], &Settings { seed: 9, ..s }, &[], f).unwrap();
        assert_ne!(a.trace, c.trace);
        assert!(Settings { population: 3, ..s }.check().is_err());
    }

    /// On a real closed loop with a known worst vertex: the PI on the paper platform
    /// with the actuator's force and the payload uncertain (a weaker actuator carrying
    /// more tracks worse; a grid over the box confirms the corner is the worst there),
    /// the search ends at that corner.
    #[test]
    fn the_search_finds_the_known_worst_vertex_of_a_closed_loop() {
        let text = format!(
            "{}\n[montecarlo]\ninstances = 8\nsampler = \"random\"\nseed = 3\n\
             [[montecarlo.spec]]\nname = \"error\"\nmetric = \"mean_abs_error_sum_mm\"\nabove = 1.0\n\
             [uncertainty.actuator]\nforce_max_n = {{ range = [120.0, 180.0] }}\n\
             [uncertainty.payload]\nmass_kg = {{ range = [2.0, 4.0] }}\n",
            include_str!("../../studies/paper.toml")
        );
        let study = Study::parse(&text, std::path::Path::new("studies/paper.toml")).unwrap();
        let mc = study.montecarlo.clone().unwrap();
        let sp = study.setpoints().unwrap().truncated(1500);
        let spec = mc.specs[0].clone();
        let pi = study.controllers.iter().position(|c| c.name == "pi").unwrap();
        // the grid's worst, as the reference
        let mut ev = Evaluator::new(&study, &mc, &sp, &[pi], BackendChoice::Cpu, None).unwrap();
        let grid: Vec<Vec<f64>> = (0..=4)
            .flat_map(|i| (0..=4).map(move |j| vec![i as f64 / 4.0, j as f64 / 4.0]))
            .collect();
        let got = ev.evaluate(&grid, 0).unwrap();
        let (g_best, g_val) = got
            .iter()
            .map(|e| (e.u.clone(), row_margin(&spec, &e.runs[0]).unwrap()))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert_eq!(
            g_best,
            vec![0.0, 1.0],
            "the grid's worst is the weak, heavy corner"
        );
        let settings = Settings {
            population: 8,
            generations: 6,
            noise_replicates: 0,
            ..Settings::default()
        };
        let mut calls = Vec::new();
        let w = search(
            &study,
            &mc,
            &sp,
            &spec,
            pi,
            &settings,
            None,
            BackendChoice::Cpu,
            None,
            &mut |p| calls.push(p),
        )
        .unwrap();
        // one progress call per generation, the first population included
        let want: Vec<Progress> = (1..=7).map(|g| Progress::new("generation", g, 7)).collect();
        assert_eq!(calls, want);
        assert!(w.margin >= g_val, "search {} below the grid's {g_val}", w.margin);
        assert!(
            w.platform.u[0] < 0.02 && w.platform.u[1] > 0.98,
            "{:?}",
            w.platform.u
        );
        assert_eq!(w.every_controller.len(), study.controllers.len());
        assert_eq!(w.every_controller[pi].margin, w.margin);
    }
}
