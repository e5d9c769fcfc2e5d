//! Variance-based global sensitivity: Sobol' indices of every headline metric and
//! failure indicator, by the Saltelli design, with bootstrap intervals.
//!
//! # The mathematics
//!
//! Let `Y = f(X_1, …, X_k)` with independent factors `X_i` (a factor may be a group
//! of inputs, such as the six legs' masses, drawn independently of one another but
//! varied together). Hoeffding's decomposition splits `V = Var Y` into the parts each
//! set of factors explains; the **first-order index** and the **total index** of
//! factor `i` are
//!
//! ```text
//! S_i  = Var(E[Y | X_i]) / V              what X_i explains alone
//! S_Ti = E[Var(Y | X_~i)] / V = 1 − Var(E[Y | X_~i]) / V
//!                                         what X_i explains with all its interactions
//! ```
//!
//! (`X_~i` every factor but `i`). `0 ≤ S_i ≤ S_Ti ≤ 1`; `Σ S_i = 1` exactly for an
//! additive `f`, and the **interaction share** `1 − Σ S_i` is the part of `V` that
//! no factor explains alone. Unlike a rank correlation these see non-monotonic
//! effects: `Y = (X − ½)²` with `X ~ U(0,1)` has Spearman ρ = 0 and `S = 1`.
//!
//! **Design** (Saltelli 2002; Saltelli et al. 2010). Two independent `N × d` sample
//! matrices `A` and `B` of the `d` input columns, and for each factor `i` the matrix
//! `AB_i`: `A` with the columns of factor `i` taken from `B` (a group's columns are
//! swapped together). Here the rows of `A` and `B` are the first and last `d`
//! coordinates of the points `0 … N−1` of a `2d`-dimensional Sobol' sequence under
//! Owen's nested scramble ([`crate::study::sampling::OwenSobol`]), mapped through
//! each parameter's inverse distribution function as in a Monte Carlo study. The
//! model runs at the `N (k + 2)` points, in blocks of `k + 2` rows per base row `j`:
//! `A_j, AB_{1,j}, …, AB_{k,j}, B_j` (the order of SALib's `sobol.sample` without
//! second-order indices).
//!
//! **Estimators**, with `f_A = f(A_j)` etc. and `V` the variance (divisor `2N`) of the
//! `2N` values `f(A_j)`, `f(B_j)`:
//!
//! ```text
//! S_i  ≈ (1/N) Σ_j f(B_j) (f(AB_{i,j}) − f(A_j)) / V          (Saltelli et al. 2010, Table 2 (b))
//! S_Ti ≈ (1/2N) Σ_j (f(A_j) − f(AB_{i,j}))² / V               (Jansen 1999; Table 2 (f))
//! ```
//!
//! Both are unbiased for the numerators as `N → ∞`: `E[f(B)(f(AB_i) − f(A))] =
//! E[f(B) f(AB_i)] − E[f]² = Var E[Y|X_i]` because `B` and `AB_i` share only `X_i`, and
//! `E[(f(A) − f(AB_i))²]/2 = E Var(Y | X_~i)` because `A` and `AB_i` share all but `X_i`.
//! The first-order estimator is not invariant under a shift of `f` for finite `N`, so
//! the outputs are centred first on the mean of all `N (k + 2)` values (SALib does the
//! same; the indices then equal SALib's for the same design and outputs).
//!
//! **Intervals.** The `N` base rows are resampled with replacement (`R` resamples,
//! default [`DEFAULT_RESAMPLES`]; resample `r` takes row
//! `⌊hash4(seed, r, 95 000, j) · N / 2^32⌋` as its `j`-th, so the intervals are a pure
//! function of the seed), every block moves whole, and each index is recomputed; the
//! 95 % interval is the 2.5 % and 97.5 % quantiles (type 7) of the resampled values,
//! the percentile bootstrap. A resample whose `V` is zero (possible for a rare failure)
//! has no indices and is left out; how many were kept is recorded.
//!
//! **Randomness inside a run.** The sensor noise of an instance is drawn from its key
//! (the instance number of a Monte Carlo study). The design treats that key as one
//! more factor, `sensor.noise_realisation`, whenever the study has sensor noise: rows
//! of `A` take key `j`, rows of `B` key `N + j`, and `AB_i` keeps `A`'s key for every
//! sampled factor, with one more matrix `AB_noise` (`A`'s parameters, `B`'s key). The
//! estimators above are then those of a deterministic model of `k + 1` factors: no
//! index is inflated by the noise, and the noise's own indices say how much of the
//! variance is the luck of the draw.
//!
//! **Failure indicators.** For a failure spec the output is `1{fails}` (a diverged run
//! fails); its variance is `p (1 − p)`, and `S_Ti` is the share of it a factor
//! accounts for. A spec that never fails (or always fails) has no variance and no
//! indices. For a metric, a base row with a non-finite value in any row of its block
//! (a diverged run) is left out, and counted.
//!
//! The estimator ([`estimate`]) is separate from the evaluation: it takes the outputs
//! of the `A`, `B` and `AB_i` rows and nothing else, so the same code is tested on
//! closed-form functions (Ishigami, linear models), runs on a study's simulations
//! ([`simulate`], [`analyse`]) and on a design and outputs read from a CSV file
//! ([`read_design`], [`analyse_design`]; the layout is in [`read_design`]).

use crate::analysis::montecarlo::{self, metric_index, McError, Row, RunInfo, HEADLINE};
use crate::analysis::stats;
use crate::engine::BackendChoice;
use crate::kernel::metrics::Metric;
use crate::model::rng::hash4;
use crate::model::trajectory::Setpoints;
use crate::study::sampling::{OwenSobol, SOBOL_MAX_DIMS};
use crate::study::uncertainty::{MonteCarlo, UncertainParam};
use crate::study::Study;
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Bootstrap resamples unless asked otherwise.
pub const DEFAULT_RESAMPLES: usize = 1000;

/// Base rows of a study's design unless asked otherwise.
pub const DEFAULT_BASE_SAMPLES: u64 = 256;

/// The factor of the sensor-noise draws (see the module docs), and its column in a
/// design file.
pub const NOISE_FACTOR: &str = "sensor.noise_realisation";

/// The generator stream of the bootstrap's row draws.
const BOOTSTRAP_STREAM: u32 = 95_000;

/// Why a sensitivity analysis cannot be made as asked.
#[derive(Debug, thiserror::Error)]
pub enum SobolError {
    /// Options or outputs that do not describe a design (the message says which and
    /// the fix).
    #[error("{0}")]
    Design(String),
    /// A design file that does not follow the layout (file, row and column named).
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    #[error(transparent)]
    Run(#[from] McError),
}

type Result<T> = std::result::Result<T, SobolError>;

// ---------------------------------------------------------------------------------------
// The estimator
// ---------------------------------------------------------------------------------------

/// An index and its 95 % percentile-bootstrap interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Estimate {
    pub value: f64,
    /// `[lo, hi]`; `None` when no resample had variance.
    pub ci95: Option<[f64; 2]>,
}

/// The Sobol' indices of one output over `k` factors.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Indices {
    /// Base rows whose whole block was finite, and those left out.
    pub rows_used: usize,
    pub rows_dropped: usize,
    /// Mean and variance (divisor 2N) of the outputs at the rows of `A` and `B`.
    pub mean: f64,
    pub variance: f64,
    /// One per factor, in the factors' order.
    pub first_order: Vec<Estimate>,
    pub total: Vec<Estimate>,
    /// `1 − Σ S_i`.
    pub interaction_share: Estimate,
    /// Resamples with variance (of those drawn).
    pub resamples_used: usize,
    pub resamples: usize,
}

/// The most bootstrap resamples: 1,000,000. The 95 % interval's ends are the 2.5 %
/// and 97.5 % quantiles of the resampled indices, which settle to a few parts in a
/// thousand by 10⁴ resamples; a million costs a million passes over the base rows.
pub const MAX_RESAMPLES: usize = 1_000_000;

/// What the bootstrap holds per resample while one output's intervals are drawn: the
/// resample's first-order and total index of each of `k` factors (two vectors, their
/// headers and allocator blocks) and the sorted copy each interval takes, one index at
/// a time: `2 × (24 + 16) + 16 k + 8` bytes, as the code below allocates them.
pub fn resample_bytes(k: usize) -> u64 {
    2 * (24 + 16) + 16 * k as u64 + 8
}

/// Checks `resamples` against [`MAX_RESAMPLES`] and, with `held` bytes already held
/// (the design's runs), against the memory budget: the resamples of one output of `k`
/// factors over `m` base rows, and each thread's draw of `m` row indices.
pub fn check_bootstrap(resamples: usize, k: usize, m: u64, held: u64) -> std::result::Result<(), String> {
    if resamples > MAX_RESAMPLES {
        return Err(format!(
            "--bootstrap {resamples}: more than the {} resamples allowed; give at most that (1000 already gives intervals to a few parts in a thousand)",
            crate::study::budget::thousands(MAX_RESAMPLES as u64)
        ));
    }
    let threads = rayon::current_num_threads() as u64;
    crate::study::budget::check(
        crate::study::budget::Need::new(
            format!("--bootstrap {resamples}"),
            resamples as u64,
            "resample",
            resample_bytes(k),
        )
        .plus_fixed(held.saturating_add(threads.saturating_mul(m).saturating_mul(8))),
    )
    .map_err(|e| e.to_string())
}

/// The largest design CSV read (`sensitivity --design`): 1 GiB, some 40 million
/// rows of a few factors.
pub const MAX_DESIGN_CSV_BYTES: u64 = 1 << 30;

/// Memory per byte of a design CSV while it is read: the text, and the values parsed
/// from it (a number of a few characters becomes an 8-byte `f64` in a row vector), at
/// most as much again as the text; 3 leaves room for the rows' headers.
pub const DESIGN_BYTES_PER_BYTE: u64 = 3;

/// How the intervals are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, schemars::JsonSchema)]
pub struct Bootstrap {
    pub resamples: usize,
    pub seed: u32,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Bootstrap {
            resamples: DEFAULT_RESAMPLES,
            seed: 0,
        }
    }
}

/// Why an output has no indices.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum NoIndices {
    /// Fewer than two base rows had a finite block.
    #[error(
        "{finite} of {rows} base rows have finite outputs in every row of their block; at least 2 are needed"
    )]
    TooFewRows { finite: usize, rows: usize },
    /// The output takes one value at every row of `A` and `B`.
    #[error("the output does not vary (every run gives {value})")]
    NoVariance { value: f64 },
    /// The outputs do not have the design's shape.
    #[error("{0}")]
    Shape(String),
}

/// The point estimates `(S_i, S_Ti, V)` over the base rows `rows` of centred
/// outputs; `None` when `V = 0`.
fn point(a: &[f64], b: &[f64], ab: &[Vec<f64>], rows: &[usize]) -> Option<(Vec<f64>, Vec<f64>, f64)> {
    let n = rows.len() as f64;
    let mean = rows.iter().map(|&j| a[j] + b[j]).sum::<f64>() / (2.0 * n);
    let var = rows
        .iter()
        .map(|&j| (a[j] - mean).powi(2) + (b[j] - mean).powi(2))
        .sum::<f64>()
        / (2.0 * n);
    // zero, or NaN: no variance to share out
    if var.is_nan() || var <= 0.0 {
        return None;
    }
    let s1 = ab
        .iter()
        .map(|abi| rows.iter().map(|&j| b[j] * (abi[j] - a[j])).sum::<f64>() / n / var)
        .collect();
    let st = ab
        .iter()
        .map(|abi| rows.iter().map(|&j| (a[j] - abi[j]).powi(2)).sum::<f64>() / (2.0 * n) / var)
        .collect();
    Some((s1, st, var))
}

/// The Sobol' indices of one output from its values at the rows of `A` (`a[j]`), `B`
/// (`b[j]`) and each `AB_i` (`ab[i][j]`), with bootstrap intervals (see the module
/// docs).
///
/// ```
/// use hexrobust::analysis::sobol::{estimate, Bootstrap};
/// // Y = X1 + 2 X2 on a small hand-made design: A, B and the swapped rows
/// let (xa, xb) = ([[0.1, 0.7], [0.4, 0.2], [0.8, 0.9], [0.3, 0.5]], [[0.6, 0.3], [0.9, 0.8], [0.2, 0.1], [0.5, 0.6]]);
/// let f = |x: [f64; 2]| x[0] + 2.0 * x[1];
/// let a: Vec<f64> = xa.iter().map(|&x| f(x)).collect();
/// let b: Vec<f64> = xb.iter().map(|&x| f(x)).collect();
/// let ab: Vec<Vec<f64>> = (0..2)
///     .map(|i| (0..4).map(|j| { let mut x = xa[j]; x[i] = xb[j][i]; f(x) }).collect())
///     .collect();
/// let s = estimate(&a, &b, &ab, Bootstrap { resamples: 100, seed: 1 }).unwrap();
/// assert_eq!(s.first_order.len(), 2);
/// assert!(s.total[1].value > s.total[0].value); // X2 has four times X1's share
/// ```
pub fn estimate(
    a: &[f64],
    b: &[f64],
    ab: &[Vec<f64>],
    boot: Bootstrap,
) -> std::result::Result<Indices, NoIndices> {
    let n = a.len();
    if b.len() != n || ab.iter().any(|x| x.len() != n) {
        return Err(NoIndices::Shape(format!(
            "the outputs of A ({n} rows), B ({} rows) and each AB_i ({:?} rows) must have one value per base row",
            b.len(),
            ab.iter().map(Vec::len).collect::<Vec<_>>()
        )));
    }
    if ab.is_empty() {
        return Err(NoIndices::Shape("a design needs at least one factor".into()));
    }
    let rows: Vec<usize> = (0..n)
        .filter(|&j| a[j].is_finite() && b[j].is_finite() && ab.iter().all(|x| x[j].is_finite()))
        .collect();
    if rows.len() < 2 {
        return Err(NoIndices::TooFewRows {
            finite: rows.len(),
            rows: n,
        });
    }
    // centre on the mean of every output of the kept blocks
    let count = rows.len() * (ab.len() + 2);
    let centre = rows
        .iter()
        .map(|&j| a[j] + b[j] + ab.iter().map(|x| x[j]).sum::<f64>())
        .sum::<f64>()
        / count as f64;
    let c = |v: &[f64]| v.iter().map(|x| x - centre).collect::<Vec<f64>>();
    let (a, b) = (c(a), c(b));
    let ab: Vec<Vec<f64>> = ab.iter().map(|x| c(x)).collect();
    let Some((s1, st, var)) = point(&a, &b, &ab, &rows) else {
        return Err(NoIndices::NoVariance {
            value: a[rows[0]] + centre,
        });
    };
    let mean = rows.iter().map(|&j| a[j] + b[j]).sum::<f64>() / (2 * rows.len()) as f64 + centre;
    let m = rows.len() as u64;
    let resampled: Vec<(Vec<f64>, Vec<f64>)> = (0..boot.resamples)
        .into_par_iter()
        .filter_map(|r| {
            let pick: Vec<usize> = (0..m)
                .map(|j| {
                    let h = hash4(boot.seed, r as u32, BOOTSTRAP_STREAM, j as u32) as u64;
                    rows[((h * m) >> 32) as usize]
                })
                .collect();
            point(&a, &b, &ab, &pick).map(|(s1, st, _)| (s1, st))
        })
        .collect();
    let interval = |mut xs: Vec<f64>| {
        if xs.is_empty() {
            return None;
        }
        xs.sort_by(f64::total_cmp);
        Some([
            stats::quantile_sorted(&xs, 0.025),
            stats::quantile_sorted(&xs, 0.975),
        ])
    };
    let k = ab.len();
    let first_order = (0..k)
        .map(|i| Estimate {
            value: s1[i],
            ci95: interval(resampled.iter().map(|r| r.0[i]).collect()),
        })
        .collect();
    let total = (0..k)
        .map(|i| Estimate {
            value: st[i],
            ci95: interval(resampled.iter().map(|r| r.1[i]).collect()),
        })
        .collect();
    let interaction_share = Estimate {
        value: 1.0 - s1.iter().sum::<f64>(),
        ci95: interval(resampled.iter().map(|r| 1.0 - r.0.iter().sum::<f64>()).collect()),
    };
    Ok(Indices {
        rows_used: rows.len(),
        rows_dropped: n - rows.len(),
        mean,
        variance: var,
        first_order,
        total,
        interaction_share,
        resamples_used: resampled.len(),
        resamples: boot.resamples,
    })
}

/// The outputs of one block-ordered evaluation (`A_j, AB_{1,j} … AB_{k,j}, B_j` for
/// each base row `j`) split into `(a, b, ab)` for [`estimate`].
pub fn split_blocks(y: &[f64], k: usize) -> (Vec<f64>, Vec<f64>, Vec<Vec<f64>>) {
    let block = k + 2;
    let n = y.len() / block;
    let a = (0..n).map(|j| y[j * block]).collect();
    let b = (0..n).map(|j| y[j * block + k + 1]).collect();
    let ab = (0..k)
        .map(|i| (0..n).map(|j| y[j * block + 1 + i]).collect())
        .collect();
    (a, b, ab)
}

// ---------------------------------------------------------------------------------------
// Factors and the design of a study
// ---------------------------------------------------------------------------------------

/// One factor: the sampled columns it varies (empty for [`NOISE_FACTOR`], which
/// varies the noise key).
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Factor {
    pub name: String,
    pub columns: Vec<String>,
    /// The columns' positions in the study's column order.
    #[serde(skip)]
    pub dims: Vec<usize>,
}

/// The factors of a study: one per uncertain parameter (a per-leg or per-pair
/// parameter's columns grouped), or with `per_leg` one per sampled column; then
/// [`NOISE_FACTOR`] when the study has sensor noise.
pub fn factors(study: &Study, mc: &MonteCarlo, per_leg: bool) -> Vec<Factor> {
    let mut out = Vec::new();
    let mut d = 0;
    for p in &mc.params {
        let cols = p.columns();
        let dims: Vec<usize> = (d..d + cols.len()).collect();
        d += cols.len();
        if per_leg {
            for (c, dim) in cols.into_iter().zip(dims) {
                out.push(Factor {
                    name: c.clone(),
                    columns: vec![c],
                    dims: vec![dim],
                });
            }
        } else {
            out.push(Factor {
                name: p.name.clone(),
                columns: cols,
                dims,
            });
        }
    }
    if has_noise(study, mc) {
        out.push(Factor {
            name: NOISE_FACTOR.into(),
            columns: Vec::new(),
            dims: Vec::new(),
        });
    }
    out
}

/// Whether any instance can have sensor noise: the nominal noise, or a drawn one
/// whose support reaches above zero.
fn has_noise(study: &Study, mc: &MonteCarlo) -> bool {
    match mc.params.iter().find(|p| p.param == UncertainParam::SensorNoise) {
        Some(p) => p.distribution.support().1 > 0.0,
        None => study.nominal_instance().noise_counts > 0.0,
    }
}

/// Which matrix a row of the design belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    A,
    /// `AB_i`, factor `i`.
    Ab(usize),
    B,
}

/// The Saltelli design of a study: `N` base rows, its factors, and the scrambled
/// Sobol' sequence whose points give `A` and `B`.
#[derive(Clone, Debug)]
pub struct Design {
    pub n: u64,
    pub factors: Vec<Factor>,
    /// The sampled columns (`d`).
    pub columns: Vec<String>,
    pub seed: u32,
    pub per_leg: bool,
    sobol: OwenSobol,
}

impl Design {
    /// The design of `N = base_samples` base rows over the study's factors, keyed by
    /// `seed`. `N` must be a power of two (the scrambled sequence's first `2^m` points
    /// are a net; another `N` loses that balance) and the study at most
    /// `SOBOL_MAX_DIMS / 2` sampled columns.
    pub fn new(
        study: &Study,
        mc: &MonteCarlo,
        base_samples: u64,
        per_leg: bool,
        seed: u32,
    ) -> Result<Design> {
        if base_samples < 4 || !base_samples.is_power_of_two() {
            return Err(SobolError::Design(format!(
                "--base-samples {base_samples}: give a power of two of at least 4 (e.g. 256): the scrambled Sobol' points are balanced in every power-of-two prefix"
            )));
        }
        let factors = factors(study, mc, per_leg);
        let d = mc.dims();
        if d == 0 {
            return Err(SobolError::Design(format!(
                "{}: the study has no uncertain parameter; add an [uncertainty.<section>] table",
                study.source.display()
            )));
        }
        if 2 * d > SOBOL_MAX_DIMS {
            return Err(SobolError::Design(format!(
                "{}: {d} sampled columns need a {}-dimensional Sobol' sequence, which holds {SOBOL_MAX_DIMS}; draw fewer parameters per leg",
                study.source.display(),
                2 * d
            )));
        }
        let evaluations = base_samples * (factors.len() as u64 + 2);
        if 2 * base_samples > u32::MAX as u64 || evaluations > u32::MAX as u64 {
            return Err(SobolError::Design(format!(
                "--base-samples {base_samples}: {evaluations} evaluations exceed the 32-bit instance index; give fewer"
            )));
        }
        study
            .check_workload(evaluations)
            .map_err(|e| SobolError::Design(format!("--base-samples {base_samples}: {e}")))?;
        Ok(Design {
            n: base_samples,
            factors,
            columns: mc.columns(),
            seed,
            per_leg,
            sobol: OwenSobol::new(seed, 2 * d).map_err(|e| SobolError::Design(e.to_string()))?,
        })
    }

    /// Checks the design's runs and `boot`'s resamples against the memory budget
    /// before anything runs: every parameter point is a Monte Carlo row
    /// ([`crate::analysis::montecarlo::bytes_per_instance`]) and one value per output
    /// (each controller's metrics and failure indicators), and the bootstrap holds its
    /// resamples on top ([`check_bootstrap`]).
    pub fn check_memory(&self, study: &Study, mc: &MonteCarlo, boot: Bootstrap) -> Result<()> {
        let outputs = study.controllers.len() as u64
            * (crate::analysis::montecarlo::METRICS.len() + mc.specs.len()) as u64;
        let per_point = crate::analysis::montecarlo::bytes_per_instance(study, mc) + 8 * outputs;
        let need = crate::study::budget::Need::new(
            format!(
                "--base-samples {} ({} parameter points)",
                self.n,
                self.evaluations()
            ),
            self.evaluations(),
            "parameter point",
            per_point,
        )
        .per_flag_unit(self.block(), true)
        .in_batches();
        let held = need.bytes() - crate::study::budget::BASE_BYTES;
        crate::study::budget::check(need).map_err(|e| SobolError::Design(e.to_string()))?;
        check_bootstrap(boot.resamples, self.k(), self.n, held).map_err(SobolError::Design)
    }

    /// Factors `k` (the noise factor included).
    pub fn k(&self) -> usize {
        self.factors.len()
    }

    /// Rows per base row: `k + 2`.
    pub fn block(&self) -> u64 {
        self.k() as u64 + 2
    }

    /// Every row of the design: `N (k + 2)`.
    pub fn evaluations(&self) -> u64 {
        self.n * self.block()
    }

    /// The base row and matrix of design row `p`.
    pub fn role(&self, p: u64) -> (u64, Role) {
        let (j, r) = (p / self.block(), (p % self.block()) as usize);
        let role = match r {
            0 => Role::A,
            r if r == self.k() + 1 => Role::B,
            r => Role::Ab(r - 1),
        };
        (j, role)
    }

    /// Design row `p`: its point in the unit hypercube (the study's column order) and
    /// its noise key.
    pub fn unit_point(&self, p: u64) -> (Vec<f64>, u32) {
        let (j, role) = self.role(p);
        let d = self.columns.len();
        let u = self.sobol.point(j).expect("j < N < 2^32");
        let (ua, ub) = u.split_at(d);
        let (key_a, key_b) = (j as u32, (self.n + j) as u32);
        match role {
            Role::A => (ua.to_vec(), key_a),
            Role::B => (ub.to_vec(), key_b),
            Role::Ab(i) => {
                let f = &self.factors[i];
                let mut x = ua.to_vec();
                for &dim in &f.dims {
                    x[dim] = ub[dim];
                }
                let key = if f.name == NOISE_FACTOR { key_b } else { key_a };
                (x, key)
            }
        }
    }
}

/// The design's simulations: one row per design row (in design order), each with
/// every controller's run.
#[derive(Debug)]
pub struct Evaluated {
    pub rows: Vec<Row>,
    pub notices: Vec<String>,
    pub run: RunInfo,
}

/// Runs every row of `design` under every controller of the study, in engine batches
/// through [`montecarlo::simulate_with`] (the Monte Carlo study's code path, on the
/// backend chosen; no early stopping).
pub fn simulate(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    design: &Design,
    choice: BackendChoice,
    adapter: Option<&str>,
    progress: impl FnMut(u64),
) -> Result<Evaluated> {
    let mut mc = mc.clone();
    mc.target = None;
    let nominal = study.nominal_instance();
    let out = montecarlo::simulate_with(
        study,
        &mc,
        sp,
        0..design.evaluations(),
        choice,
        adapter,
        progress,
        |p| {
            let (u, key) = design.unit_point(p);
            mc.instance_at(&u, &nominal, key)
        },
    )?;
    Ok(Evaluated {
        rows: out.rows,
        notices: out.notices,
        run: out.run,
    })
}

// ---------------------------------------------------------------------------------------
// Outputs and the summary
// ---------------------------------------------------------------------------------------

/// What one output of a study is.
#[derive(Clone, Debug, PartialEq)]
pub enum Quantity {
    /// A headline metric, by its place in [`montecarlo::METRICS`].
    Metric(usize),
    /// The failure indicator of spec `i`.
    Failure(usize),
}

/// One output: a controller and a quantity.
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    pub controller: usize,
    pub quantity: Quantity,
}

/// Every output of a study: for each controller, each headline metric, then each
/// failure spec's indicator.
pub fn outputs(study: &Study, mc: &MonteCarlo) -> Vec<Output> {
    let mut out = Vec::new();
    for c in 0..study.controllers.len() {
        for name in HEADLINE {
            out.push(Output {
                controller: c,
                quantity: Quantity::Metric(metric_index(name).expect("a headline metric is a metric")),
            });
        }
        for i in 0..mc.specs.len() {
            out.push(Output {
                controller: c,
                quantity: Quantity::Failure(i),
            });
        }
    }
    out
}

/// The value of `output` on one design row: the metric (NaN for a diverged run), or
/// 1 for a failure (a diverged run fails every spec) and 0 for a pass.
pub fn value(mc: &MonteCarlo, row: &Row, output: &Output) -> f64 {
    let run = &row.runs[output.controller];
    match output.quantity {
        Quantity::Metric(m) => run.metrics[m],
        Quantity::Failure(i) => {
            let s = &mc.specs[i];
            let m = metric_index(&s.metric).expect("a validated spec names a metric");
            f64::from(u8::from(run.diverged || s.fails(run.metrics[m])))
        }
    }
}

/// What a factor does to one output.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct FactorIndices {
    pub factor: String,
    pub first_order: Estimate,
    pub total: Estimate,
    /// Spearman ρ of the output with the factor's column of largest |ρ| over the `2N`
    /// independent rows of `A` and `B` (for comparison with the Monte Carlo report's
    /// rank correlations); `None` for the noise factor or a constant output.
    pub spearman_rho: Option<f64>,
    pub spearman_column: Option<String>,
}

/// The indices of one output.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct OutputIndices {
    /// The controller's name in the study (empty for a design file).
    pub controller: String,
    /// A metric's name, or `fails: <spec name>` for a failure indicator.
    pub output: String,
    /// The output's unit (`fraction` for an indicator).
    pub unit: String,
    pub rows_used: usize,
    pub rows_dropped: usize,
    pub mean: Option<f64>,
    pub variance: Option<f64>,
    /// In the factors' order.
    pub factors: Vec<FactorIndices>,
    pub interaction_share: Option<Estimate>,
    pub resamples_used: usize,
    /// Why there are no indices, when there are none.
    pub no_indices: Option<String>,
}

impl OutputIndices {
    /// The indices of `factor`.
    pub fn factor(&self, name: &str) -> Option<&FactorIndices> {
        self.factors.iter().find(|f| f.factor == name)
    }
}

/// Spearman ρ of `y` with the input column that has the largest |ρ|, over rows
/// where `y` is finite.
fn strongest_rho(xs: &[Vec<f64>], names: &[String], y: &[f64]) -> (Option<f64>, Option<String>) {
    let mut best: Option<(f64, &String)> = None;
    for (x, name) in xs.iter().zip(names) {
        let (xv, yv): (Vec<f64>, Vec<f64>) = x
            .iter()
            .zip(y)
            .filter(|(_, y)| y.is_finite())
            .map(|(a, b)| (*a, *b))
            .unzip();
        if let Some(r) = stats::spearman(&xv, &yv) {
            if best.is_none_or(|(b, _)| r.abs() > b.abs()) {
                best = Some((r, name));
            }
        }
    }
    (best.map(|b| b.0), best.map(|b| b.1.clone()))
}

/// The indices of one output given its values at every design row in block order,
/// and the input columns at those rows (`x[row][column]`, `None` for outputs without
/// inputs to correlate).
#[allow(clippy::too_many_arguments)]
fn output_indices(
    controller: String,
    output: String,
    unit: String,
    y: &[f64],
    x: &[Vec<f64>],
    factors: &[Factor],
    columns: &[String],
    boot: Bootstrap,
) -> OutputIndices {
    let k = factors.len();
    let (a, b, ab) = split_blocks(y, k);
    let block = k + 2;
    let n = a.len();
    let est = estimate(&a, &b, &ab, boot);
    // inputs and output at the 2N rows of A and B, for the rank correlations
    let ab_rows: Vec<usize> = (0..n).flat_map(|j| [j * block, j * block + k + 1]).collect();
    let yab: Vec<f64> = ab_rows.iter().map(|&r| y[r]).collect();
    let rho = |f: &Factor| -> (Option<f64>, Option<String>) {
        // the noise draw's key is a label, not a magnitude: no rank correlation
        if f.dims.is_empty() || x.is_empty() || f.name == NOISE_FACTOR {
            return (None, None);
        }
        let xs: Vec<Vec<f64>> = f
            .dims
            .iter()
            .map(|&d| ab_rows.iter().map(|&r| x[r][d]).collect())
            .collect();
        let names: Vec<String> = f.dims.iter().map(|&d| columns[d].clone()).collect();
        strongest_rho(&xs, &names, &yab)
    };
    match est {
        Ok(s) => OutputIndices {
            controller,
            output,
            unit,
            rows_used: s.rows_used,
            rows_dropped: s.rows_dropped,
            mean: Some(s.mean),
            variance: Some(s.variance),
            factors: factors
                .iter()
                .enumerate()
                .map(|(i, f)| {
                    let (spearman_rho, spearman_column) = rho(f);
                    FactorIndices {
                        factor: f.name.clone(),
                        first_order: s.first_order[i],
                        total: s.total[i],
                        spearman_rho,
                        spearman_column,
                    }
                })
                .collect(),
            interaction_share: Some(s.interaction_share),
            resamples_used: s.resamples_used,
            no_indices: None,
        },
        Err(e) => {
            let finite = (0..n)
                .filter(|&j| (0..block).all(|r| y[j * block + r].is_finite()))
                .count();
            OutputIndices {
                controller,
                output,
                unit,
                rows_used: finite,
                rows_dropped: n - finite,
                mean: None,
                variance: None,
                factors: Vec::new(),
                interaction_share: None,
                resamples_used: 0,
                no_indices: Some(e.to_string()),
            }
        }
    }
}

/// Every index of a study's sensitivity analysis: `summary.json` of its report.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SensitivitySummary {
    pub study: String,
    pub source: PathBuf,
    /// `N`.
    pub base_samples: u64,
    pub per_leg: bool,
    pub seed: u32,
    pub bootstrap: Bootstrap,
    pub factors: Vec<Factor>,
    pub columns: Vec<String>,
    /// Design rows `N (k + 2)`, each run under every controller.
    pub evaluations: u64,
    /// Per controller, its headline metrics, then its failure indicators.
    pub outputs: Vec<OutputIndices>,
    pub run: Option<RunInfo>,
}

impl SensitivitySummary {
    /// The indices of `output` (a metric name, or `fails: <spec>`) under `controller`.
    pub fn output(&self, controller: &str, output: &str) -> Option<&OutputIndices> {
        self.outputs
            .iter()
            .find(|o| o.controller == controller && o.output == output)
    }
}

/// The name of a failure indicator output.
pub fn failure_output(spec: &str) -> String {
    format!("fails: {spec}")
}

/// The indices of every output of the study from the design's rows (in design
/// order), with the bootstrap `boot`.
pub fn analyse(
    study: &Study,
    mc: &MonteCarlo,
    design: &Design,
    rows: &[Row],
    boot: Bootstrap,
) -> Result<SensitivitySummary> {
    if rows.len() as u64 != design.evaluations() {
        return Err(SobolError::Design(format!(
            "{} rows for a design of {} evaluations",
            rows.len(),
            design.evaluations()
        )));
    }
    let x: Vec<Vec<f64>> = rows.iter().map(|r| r.values.clone()).collect();
    let outs = outputs(study, mc);
    let outputs: Vec<OutputIndices> = outs
        .iter()
        .map(|o| {
            let y: Vec<f64> = rows.iter().map(|r| value(mc, r, o)).collect();
            let (name, unit) = match o.quantity {
                Quantity::Metric(m) => {
                    let metric = Metric::ALL[m];
                    (metric.name().to_string(), metric.unit().to_string())
                }
                Quantity::Failure(i) => (failure_output(&mc.specs[i].name), "fraction".to_string()),
            };
            output_indices(
                study.controllers[o.controller].name.clone(),
                name,
                unit,
                &y,
                &x,
                &design.factors,
                &design.columns,
                boot,
            )
        })
        .collect();
    Ok(SensitivitySummary {
        study: study.name.clone(),
        source: study.source.clone(),
        base_samples: design.n,
        per_leg: design.per_leg,
        seed: design.seed,
        bootstrap: boot,
        factors: design.factors.clone(),
        columns: design.columns.clone(),
        evaluations: design.evaluations(),
        outputs,
        run: None,
    })
}

// ---------------------------------------------------------------------------------------
// Design files
// ---------------------------------------------------------------------------------------

/// The largest magnitude of a design file's output: its square, summed over the
/// rows, stays within `f64` in every estimator (beyond it the variance overflows and
/// every index would read NaN).
pub const MAX_DESIGN_OUTPUT: f64 = 1e150;

/// The column naming each row's matrix.
pub const MATRIX_COLUMN: &str = "matrix";
/// The prefix of an output column.
pub const OUTPUT_PREFIX: &str = "y:";
/// The prefix of a row of `AB_i` in the matrix column.
pub const AB_PREFIX: &str = "AB:";

/// Whether factor `factor` owns input column `column`: the column is the factor's
/// name, or the name followed by `[…]` (`actuator.mass_kg` owns `actuator.mass_kg[3]`).
pub fn owns(factor: &str, column: &str) -> bool {
    column == factor
        || column
            .strip_prefix(factor)
            .is_some_and(|rest| rest.starts_with('[') && rest.ends_with(']'))
}

/// A design and its outputs, read from a file.
#[derive(Clone, Debug, PartialEq)]
pub struct DesignFile {
    pub path: PathBuf,
    /// `N`.
    pub n: usize,
    pub factors: Vec<Factor>,
    pub columns: Vec<String>,
    /// The output columns' names, without the prefix.
    pub outputs: Vec<String>,
    /// `x[row][column]` and `y[output][row]`, rows in block order.
    pub x: Vec<Vec<f64>>,
    pub y: Vec<Vec<f64>>,
}

/// Reads a design and its outputs from a CSV file.
///
/// **Layout.** A header row, then one row per evaluation. Column `matrix` says which
/// matrix the row belongs to: `A`, `B`, or `AB:<factor>`; the columns whose names
/// start with `y:` are outputs; every other column is an input. Rows come in blocks,
/// one per base row: `A`, then one `AB:<factor>` row per factor in the same order in
/// every block, then `B` (SALib's `sobol.sample(problem, N, calc_second_order=False)`
/// order, with the matrix column added). A factor owns the input column of its name
/// and every column `<name>[…]` (a group, such as `actuator.mass_kg[1]` …
/// `actuator.mass_kg[6]`); every input column must belong to one factor. In the
/// `AB:<factor>` row of a block the factor's columns hold the block's `B` values and
/// every other input its `A` value, exactly (as written). Inputs are numbers;
/// outputs are numbers, or empty or `NaN` for a missing one (a base row with a missing
/// output anywhere in its block is left out of that output's indices). `hexrobust
/// sensitivity` writes its own design in this layout (`design.csv`, with empty fields
/// for the missing outputs).
///
/// Errors name the file, the line (1 is the header) and the column.
pub fn read_design(path: &Path) -> Result<DesignFile> {
    let err = |message: String| SobolError::File {
        path: path.to_path_buf(),
        message,
    };
    let size = std::fs::metadata(path).map_or(0, |m| m.len());
    crate::study::budget::check(crate::study::budget::Need::new(
        format!("--design {}", path.display()),
        size,
        "byte of the file",
        DESIGN_BYTES_PER_BYTE,
    ))
    .map_err(|e| {
        err(e
            .to_string()
            .trim_start_matches(&format!("--design {}: ", path.display()))
            .to_string())
    })?;
    let bytes = crate::study::input::read_input(path, MAX_DESIGN_CSV_BYTES, "a design CSV")
        .map_err(|e| err(e.reason()))?;
    let mut r = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(&bytes[..]);
    let header: Vec<String> = r
        .headers()
        .map_err(|e| err(format!("line 1: {e}")))?
        .iter()
        .map(String::from)
        .collect();
    // every name: visible, not empty, each once; outputs named after their prefix
    for (c, h) in header.iter().enumerate() {
        let place = format!("line 1, column {}", c + 1);
        if let Some(what) = crate::model::csv_text::invisible(h) {
            return Err(err(format!(
                "{place}: {what} (fix: {})",
                crate::model::csv_text::INVISIBLE_FIX
            )));
        }
        if h.is_empty() {
            return Err(err(format!(
                "{place}: the column has no name (fix: name it: `{MATRIX_COLUMN}`, an input's factor, or `{OUTPUT_PREFIX}<name>` for an output; or remove the empty column, a trailing comma say)"
            )));
        }
        if let Some(out) = h.strip_prefix(OUTPUT_PREFIX) {
            if out.trim().is_empty() {
                return Err(err(format!(
                    "{place}: output column `{h}` has no name after `{OUTPUT_PREFIX}` (fix: name it `{OUTPUT_PREFIX}<name>`)"
                )));
            }
        }
        if let Some(first) = header[..c].iter().position(|p| p == h) {
            let kind = if h == MATRIX_COLUMN {
                "the matrix column"
            } else if h.starts_with(OUTPUT_PREFIX) {
                "output column"
            } else {
                "input column"
            };
            return Err(err(format!(
                "{place}: {kind} `{h}` appears twice (also column {}) (fix: give each column its own name, or remove the copy)",
                first + 1
            )));
        }
    }
    let Some(mcol) = header.iter().position(|h| h == MATRIX_COLUMN) else {
        return Err(err(format!(
            "line 1: no `{MATRIX_COLUMN}` column; add one naming each row's matrix (A, B or AB:<factor>)"
        )));
    };
    let inputs: Vec<usize> = (0..header.len())
        .filter(|&c| c != mcol && !header[c].starts_with(OUTPUT_PREFIX))
        .collect();
    let outs: Vec<usize> = (0..header.len())
        .filter(|&c| header[c].starts_with(OUTPUT_PREFIX))
        .collect();
    if inputs.is_empty() {
        return Err(err(
            "line 1: no input column (every column but `matrix` starts with `y:`)".into(),
        ));
    }
    if outs.is_empty() {
        return Err(err(format!(
            "line 1: no output column; name each output column `{OUTPUT_PREFIX}<name>`"
        )));
    }
    let records: Vec<csv::StringRecord> = r
        .records()
        .enumerate()
        .map(|(i, rec)| rec.map_err(|e| err(format!("line {}: {e}", i + 2))))
        .collect::<Result<_>>()?;
    // the first block fixes the factors
    let role = |rec: &csv::StringRecord| rec.get(mcol).unwrap_or("").to_string();
    if records.is_empty() {
        return Err(err("no rows after the header".into()));
    }
    if role(&records[0]) != "A" {
        return Err(err(format!(
            "line 2, column `{MATRIX_COLUMN}`: a block starts with an `A` row, found `{}`",
            role(&records[0])
        )));
    }
    let mut factor_names = Vec::new();
    for rec in &records[1..] {
        match role(rec).as_str() {
            "B" => break,
            r => match r.strip_prefix(AB_PREFIX) {
                Some(name) if !name.is_empty() => factor_names.push(name.to_string()),
                _ => {
                    return Err(err(format!(
                        "line {}, column `{MATRIX_COLUMN}`: `{r}` is not `A`, `B` or `AB:<factor>`",
                        factor_names.len() + 3
                    )))
                }
            },
        }
    }
    if factor_names.is_empty() {
        return Err(err(
            "line 3: the first block has no `AB:<factor>` row; a design needs at least one factor".into(),
        ));
    }
    let columns: Vec<String> = inputs.iter().map(|&c| header[c].clone()).collect();
    let mut factors = Vec::new();
    for (i, name) in factor_names.iter().enumerate() {
        if factor_names[..i].contains(name) {
            return Err(err(format!(
                "line {}: factor `{name}` has two AB rows in a block",
                i + 3
            )));
        }
        let dims: Vec<usize> = (0..columns.len()).filter(|&c| owns(name, &columns[c])).collect();
        if dims.is_empty() {
            return Err(err(format!(
                "line {}: factor `{name}` owns no input column; name its column `{name}` (or `{name}[…]` for a group)",
                i + 3
            )));
        }
        factors.push(Factor {
            name: name.clone(),
            columns: dims.iter().map(|&d| columns[d].clone()).collect(),
            dims,
        });
    }
    for (c, col) in columns.iter().enumerate() {
        let owners: Vec<&str> = factors
            .iter()
            .filter(|f| f.dims.contains(&c))
            .map(|f| f.name.as_str())
            .collect();
        match owners.len() {
            1 => {}
            0 => {
                return Err(err(format!(
                    "line 1: input column `{col}` belongs to no factor; add an `AB:{col}` row to every block, or name the column `y:{col}` if it is an output"
                )))
            }
            _ => {
                return Err(err(format!(
                    "line 1: input column `{col}` belongs to factors {}; a column belongs to one",
                    owners.join(" and ")
                )))
            }
        }
    }
    let k = factors.len();
    let block = k + 2;
    if !records.len().is_multiple_of(block) {
        return Err(err(format!(
            "{} rows do not make whole blocks of {block} (A, {k} AB rows, B): the file is cut short or a row is missing",
            records.len()
        )));
    }
    let n = records.len() / block;
    if n < 2 {
        return Err(err("one base row: the indices need at least 2".into()));
    }
    let mut x = Vec::with_capacity(records.len());
    let mut y: Vec<Vec<f64>> = vec![Vec::with_capacity(records.len()); outs.len()];
    for (i, rec) in records.iter().enumerate() {
        let line = i + 2;
        let expect = match i % block {
            0 => "A".to_string(),
            r if r == k + 1 => "B".to_string(),
            r => format!("{AB_PREFIX}{}", factors[r - 1].name),
        };
        if role(rec) != expect {
            return Err(err(format!(
                "line {line}, column `{MATRIX_COLUMN}`: expected `{expect}` (row {} of base row {}'s block: A, {}, B), found `{}`",
                i % block + 1,
                i / block,
                factors
                    .iter()
                    .map(|f| format!("{AB_PREFIX}{}", f.name))
                    .collect::<Vec<_>>()
                    .join(", "),
                role(rec)
            )));
        }
        let num = |c: usize, allow_nan: bool| -> Result<f64> {
            let s = rec.get(c).unwrap_or("");
            // an empty output is missing, as `NaN` is (hexrobust writes empty fields)
            let parsed = if allow_nan && s.is_empty() {
                Ok(f64::NAN)
            } else {
                s.parse::<f64>()
            };
            let place = format!("line {line}, column `{}`", header[c]);
            let missing = if allow_nan {
                ", or leave the field empty for a missing output"
            } else {
                ""
            };
            match parsed {
                Ok(v) if allow_nan && v.is_finite() && v.abs() > MAX_DESIGN_OUTPUT => Err(err(format!(
                    "{place}: `{s}` is beyond ±{MAX_DESIGN_OUTPUT:e}, the largest output whose variance the estimates can hold (fix: give the output in a larger unit, or rescale it: the indices do not change)"
                ))),
                Ok(v) if v.is_finite() || (allow_nan && v.is_nan()) => Ok(v),
                Ok(_) => Err(err(format!(
                    "{place}: `{s}` is not a finite number (fix: give a finite number{missing})"
                ))),
                Err(_) => Err(err(format!(
                    "{place}: `{}` is not a {}number (fix: give a finite number{missing})",
                    crate::model::csv_text::shown(s),
                    if allow_nan { "" } else { "finite " }
                ))),
            }
        };
        x.push(
            inputs
                .iter()
                .map(|&c| num(c, false))
                .collect::<Result<Vec<f64>>>()?,
        );
        for (o, &c) in outs.iter().enumerate() {
            y[o].push(num(c, true)?);
        }
    }
    // each AB row: the factor's columns from B, the rest from A
    for j in 0..n {
        let (ra, rb) = (j * block, j * block + k + 1);
        for (i, f) in factors.iter().enumerate() {
            let r = j * block + 1 + i;
            for (c, col) in columns.iter().enumerate() {
                let (from, src) = if f.dims.contains(&c) { ("B", rb) } else { ("A", ra) };
                if x[r][c] != x[src][c] {
                    return Err(err(format!(
                        "line {}, column `{col}`: the `{AB_PREFIX}{}` row must hold its block's {from} value {} (line {}), but holds {}",
                        r + 2,
                        f.name,
                        x[src][c],
                        src + 2,
                        x[r][c]
                    )));
                }
            }
        }
    }
    Ok(DesignFile {
        path: path.to_path_buf(),
        n,
        factors,
        columns,
        outputs: outs
            .iter()
            .map(|&c| header[c][OUTPUT_PREFIX.len()..].to_string())
            .collect(),
        x,
        y,
    })
}

/// The indices of every output of a design file.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct DesignSummary {
    pub source: PathBuf,
    pub base_samples: usize,
    pub bootstrap: Bootstrap,
    pub factors: Vec<Factor>,
    pub outputs: Vec<OutputIndices>,
}

/// The indices of each output column of `design`.
pub fn analyse_design(design: &DesignFile, boot: Bootstrap) -> DesignSummary {
    DesignSummary {
        source: design.path.clone(),
        base_samples: design.n,
        bootstrap: boot,
        factors: design.factors.clone(),
        outputs: design
            .outputs
            .iter()
            .zip(&design.y)
            .map(|(name, y)| {
                output_indices(
                    String::new(),
                    name.clone(),
                    String::new(),
                    y,
                    &design.x,
                    &design.factors,
                    &design.columns,
                    boot,
                )
            })
            .collect(),
    }
}

/// The output columns of a study's design file: `y:<controller>:<metric>` and
/// `y:<controller>:fails: <spec>`.
pub fn output_column(controller: &str, output: &str) -> String {
    format!("{OUTPUT_PREFIX}{controller}:{output}")
}

/// Writes a study's design and outputs in the layout of [`read_design`]: the matrix,
/// the sampled columns, [`NOISE_FACTOR`]'s key when the design has it, and every
/// output of [`outputs`] (shortest round-trip numbers, an empty field for a diverged
/// run's metric), so that `read_design` and [`analyse_design`] give the same indices.
pub fn write_design(
    path: &Path,
    study: &Study,
    mc: &MonteCarlo,
    design: &Design,
    rows: &[Row],
) -> Result<()> {
    let err = |e: &dyn std::fmt::Display| SobolError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let noise = design.factors.iter().any(|f| f.name == NOISE_FACTOR);
    let outs = outputs(study, mc);
    let mut w = csv::Writer::from_path(path).map_err(|e| err(&e))?;
    let mut header = vec![MATRIX_COLUMN.to_string()];
    header.extend(design.columns.iter().cloned());
    if noise {
        header.push(NOISE_FACTOR.into());
    }
    for o in &outs {
        let name = match o.quantity {
            Quantity::Metric(m) => montecarlo::METRICS[m].to_string(),
            Quantity::Failure(i) => failure_output(&mc.specs[i].name),
        };
        header.push(output_column(&study.controllers[o.controller].name, &name));
    }
    w.write_record(&header).map_err(|e| err(&e))?;
    for (p, row) in rows.iter().enumerate() {
        let (_, role) = design.role(p as u64);
        let mut rec = vec![match role {
            Role::A => "A".to_string(),
            Role::B => "B".to_string(),
            Role::Ab(i) => format!("{AB_PREFIX}{}", design.factors[i].name),
        }];
        rec.extend(row.values.iter().map(|v| format!("{v:?}")));
        if noise {
            rec.push(design.unit_point(p as u64).1.to_string());
        }
        for o in &outs {
            rec.push(crate::analysis::columns::real(value(mc, row, o)));
        }
        w.write_record(&rec).map_err(|e| err(&e))?;
    }
    w.flush().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// A design file built in memory for `f` over `d` inputs uniform on `[lo, hi]`,
    /// the factors owning the columns `groups` (column names `x1` … or `g[1]` …):
    /// `N` base rows from the scrambled Sobol' sequence, as a study's design takes them.
    fn closed_form(
        f: &dyn Fn(&[f64]) -> f64,
        columns: &[&str],
        factor_names: &[&str],
        (lo, hi): (f64, f64),
        n: usize,
        seed: u32,
    ) -> DesignFile {
        let d = columns.len();
        let columns: Vec<String> = columns.iter().map(|c| c.to_string()).collect();
        let factors: Vec<Factor> = factor_names
            .iter()
            .map(|name| {
                let dims: Vec<usize> = (0..d).filter(|&c| owns(name, &columns[c])).collect();
                Factor {
                    name: name.to_string(),
                    columns: dims.iter().map(|&c| columns[c].clone()).collect(),
                    dims,
                }
            })
            .collect();
        let s = OwenSobol::new(seed, 2 * d).unwrap();
        let mut x = Vec::new();
        for j in 0..n {
            let u = s.point(j as u64).unwrap();
            let map = |v: &[f64]| v.iter().map(|u| lo + u * (hi - lo)).collect::<Vec<f64>>();
            let (a, b) = (map(&u[..d]), map(&u[d..]));
            x.push(a.clone());
            for fct in &factors {
                let mut r = a.clone();
                for &c in &fct.dims {
                    r[c] = b[c];
                }
                x.push(r);
            }
            x.push(b);
        }
        let y = vec![x.iter().map(|r| f(r)).collect()];
        DesignFile {
            path: PathBuf::from("closed form"),
            n,
            factors,
            columns,
            outputs: vec!["y".into()],
            x,
            y,
        }
    }

    fn check_within(o: &OutputIndices, truth: &[(f64, f64)], slack: f64) {
        for (f, &(s1, st)) in o.factors.iter().zip(truth) {
            for (what, e, t) in [("S_i", f.first_order, s1), ("S_Ti", f.total, st)] {
                let [lo, hi] = e.ci95.unwrap();
                assert!(
                    lo - slack <= t && t <= hi + slack,
                    "{} {what}: true {t:.4}, estimate {:.4} with interval [{lo:.4}, {hi:.4}]",
                    f.factor,
                    e.value
                );
            }
        }
    }

    /// Ishigami, `a = 7`, `b = 0.1`, `X_i ~ U(−π, π)`: the closed-form partial
    /// variances `V_1 = ½ (1 + bπ⁴/5)²`, `V_2 = a²/8`, `V_13 = 8 b² π⁸ / 225`, `V_3 = 0`
    /// (S = 0.3139, 0.4424, 0; S_T = 0.5576, 0.4424, 0.2437) lie inside the 95 %
    /// bootstrap intervals at N = 2^12 (20 480 evaluations, milliseconds), and the
    /// estimates are within 0.02 of them. The intervals are those of the same code
    /// path a study's outputs take (`output_indices` → `estimate`).
    #[test]
    fn ishigami_indices_agree_with_the_closed_form() {
        let (a, b) = (7.0, 0.1);
        let f = |x: &[f64]| x[0].sin() + a * x[1].sin().powi(2) + b * x[2].powi(4) * x[0].sin();
        let v1 = 0.5 * (1.0 + b * PI.powi(4) / 5.0).powi(2);
        let v2 = a * a / 8.0;
        let v13 = 8.0 * b * b * PI.powi(8) / 225.0;
        let v = v1 + v2 + v13;
        let truth = [(v1 / v, (v1 + v13) / v), (v2 / v, v2 / v), (0.0, v13 / v)];
        // the published four-digit values
        for (t, p) in truth
            .iter()
            .zip([(0.3139, 0.5576), (0.4424, 0.4424), (0.0, 0.2437)])
        {
            assert!(
                (t.0 - p.0).abs() < 1e-4 && (t.1 - p.1).abs() < 1e-4,
                "{t:?} {p:?}"
            );
        }
        let design = closed_form(
            &f,
            &["x1", "x2", "x3"],
            &["x1", "x2", "x3"],
            (-PI, PI),
            1 << 12,
            3,
        );
        let s = analyse_design(
            &design,
            Bootstrap {
                resamples: 1000,
                seed: 9,
            },
        );
        let o = &s.outputs[0];
        check_within(o, &truth, 0.0);
        for (fi, t) in o.factors.iter().zip(&truth) {
            assert!(
                (fi.first_order.value - t.0).abs() < 0.02,
                "{}: S {} vs {}",
                fi.factor,
                fi.first_order.value,
                t.0
            );
            assert!(
                (fi.total.value - t.1).abs() < 0.02,
                "{}: S_T {} vs {}",
                fi.factor,
                fi.total.value,
                t.1
            );
        }
        // 1 − Σ S_i = V_13 / V = 0.2437
        let inter = o.interaction_share.unwrap();
        let [lo, hi] = inter.ci95.unwrap();
        assert!(
            lo <= v13 / v && v13 / v <= hi,
            "interaction {inter:?} vs {}",
            v13 / v
        );
        // x3 acts only with x1: Spearman sees nothing of it, S_T does
        let x3 = o.factor("x3").unwrap();
        assert!(
            x3.spearman_rho.unwrap().abs() < 0.05 && x3.total.value > 0.2,
            "{x3:?}"
        );
    }

    /// A linear model `Y = Σ c_i X_i`, `X_i ~ U(0, 1)`: `S_i = S_Ti = c_i² / Σ c²` and no
    /// interaction; with `x1`, `x2` grouped as `g` (columns `g[1]`, `g[2]`) the group's
    /// index is the sum of its members'.
    #[test]
    fn a_linear_model_has_its_squared_coefficient_shares() {
        let c = [1.0, 2.0, 3.0];
        let f = |x: &[f64]| c.iter().zip(x).map(|(c, x)| c * x).sum::<f64>();
        let total: f64 = c.iter().map(|c| c * c).sum();
        let design = closed_form(
            &f,
            &["x1", "x2", "x3"],
            &["x1", "x2", "x3"],
            (0.0, 1.0),
            1 << 10,
            5,
        );
        let o = &analyse_design(
            &design,
            Bootstrap {
                resamples: 500,
                seed: 1,
            },
        )
        .outputs[0];
        let truth: Vec<(f64, f64)> = c.iter().map(|c| (c * c / total, c * c / total)).collect();
        check_within(o, &truth, 0.0);
        for (fi, t) in o.factors.iter().zip(&truth) {
            // exact for the total index of an additive model up to sampling: 1e-2
            assert!((fi.first_order.value - t.0).abs() < 1e-2, "{fi:?}");
            assert!((fi.total.value - t.1).abs() < 1e-2, "{fi:?}");
        }
        assert!(o.interaction_share.unwrap().value.abs() < 1e-2);
        // grouped: g = {x1, x2}
        let design = closed_form(&f, &["g[1]", "g[2]", "x3"], &["g", "x3"], (0.0, 1.0), 1 << 10, 5);
        let o = &analyse_design(
            &design,
            Bootstrap {
                resamples: 500,
                seed: 1,
            },
        )
        .outputs[0];
        assert_eq!(o.factors[0].factor, "g");
        let g = (c[0] * c[0] + c[1] * c[1]) / total;
        check_within(o, &[(g, g), (c[2] * c[2] / total, c[2] * c[2] / total)], 0.0);
        assert_eq!(
            o.factors[0].spearman_column.as_deref(),
            Some("g[2]"),
            "the larger coefficient"
        );
    }

    /// `Y = (X1 − ½)² + 0.1 X2`: a V-shaped effect of X1 that a rank correlation misses
    /// (ρ ≈ 0) while `S_1 = S_T1 = (1/180)/(1/180 + 1/1200) = 0.870`; and a pure
    /// interaction `(X1 − ½)(X2 − ½)`: `S = 0`, `S_T = 1`, interaction share 1.
    #[test]
    fn non_monotonic_and_pure_interaction_effects() {
        let f = |x: &[f64]| (x[0] - 0.5).powi(2) + 0.1 * x[1];
        let design = closed_form(&f, &["x1", "x2"], &["x1", "x2"], (0.0, 1.0), 1 << 10, 2);
        let o = &analyse_design(
            &design,
            Bootstrap {
                resamples: 500,
                seed: 2,
            },
        )
        .outputs[0];
        let s1 = (1.0 / 180.0) / (1.0 / 180.0 + 1.0 / 1200.0);
        check_within(o, &[(s1, s1), (1.0 - s1, 1.0 - s1)], 0.0);
        let x1 = o.factor("x1").unwrap();
        assert!(x1.spearman_rho.unwrap().abs() < 0.1, "{x1:?}");
        let f = |x: &[f64]| (x[0] - 0.5) * (x[1] - 0.5);
        let design = closed_form(&f, &["x1", "x2"], &["x1", "x2"], (0.0, 1.0), 1 << 10, 2);
        let o = &analyse_design(
            &design,
            Bootstrap {
                resamples: 500,
                seed: 2,
            },
        )
        .outputs[0];
        check_within(o, &[(0.0, 1.0), (0.0, 1.0)], 0.0);
        let i = o.interaction_share.unwrap();
        assert!((i.value - 1.0).abs() < 0.05, "{i:?}");
    }

    /// The estimator agrees with SALib 1.6's `sobol.analyze(calc_second_order=False)`
    /// (Saltelli 2010 first order, Jansen total, output centred) on a design and
    /// outputs SALib made: `tests/fixtures/sobol/ishigami_salib.csv`
    /// (`sobol.sample(problem, 256, calc_second_order=False, seed=1)` of the
    /// Ishigami function, the matrix column added). SALib's point estimates, printed
    /// to 17 digits, agree to 1e-12 (different summation order only).
    #[test]
    fn the_estimator_matches_salib_on_salibs_design() {
        let d = read_design(Path::new("tests/fixtures/sobol/ishigami_salib.csv")).unwrap();
        assert_eq!(d.n, 256);
        let o = &analyse_design(
            &d,
            Bootstrap {
                resamples: 100,
                seed: 0,
            },
        )
        .outputs[0];
        for (f, (s1, st)) in o.factors.iter().zip(SALIB_ISHIGAMI) {
            assert!(
                (f.first_order.value - s1).abs() < 1e-12,
                "{}: S {} SALib {s1}",
                f.factor,
                f.first_order.value
            );
            assert!(
                (f.total.value - st).abs() < 1e-12,
                "{}: S_T {} SALib {st}",
                f.factor,
                f.total.value
            );
        }
    }

    /// SALib's `(S1, ST)` for x1, x2, x3 on the fixture (see the test above).
    const SALIB_ISHIGAMI: [(f64, f64); 3] = include!("../../tests/fixtures/sobol/ishigami_salib_indices.in");

    /// The same seed gives the same intervals bit for bit on 1 and 3 threads; another
    /// seed gives other intervals and the same point estimates.
    #[test]
    fn bootstrap_intervals_are_deterministic_and_thread_independent() {
        let f = |x: &[f64]| x[0].sin() + 7.0 * x[1].sin().powi(2) + 0.1 * x[2].powi(4) * x[0].sin();
        let design = closed_form(&f, &["x1", "x2", "x3"], &["x1", "x2", "x3"], (-PI, PI), 256, 3);
        let on = |threads: usize, seed: u32| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| analyse_design(&design, Bootstrap { resamples: 300, seed }))
        };
        let one = on(1, 4);
        assert_eq!(one, on(3, 4));
        let other = on(3, 5);
        assert_ne!(one, other);
        for (p, q) in one.outputs[0].factors.iter().zip(&other.outputs[0].factors) {
            assert_eq!(p.first_order.value, q.first_order.value);
            assert_ne!(p.first_order.ci95, q.first_order.ci95);
        }
    }

    /// A constant output and a base row with a NaN: no indices (with the reason), and
    /// a dropped block.
    #[test]
    fn constant_outputs_and_non_finite_rows() {
        let n = 8;
        let (a, b) = (vec![2.0; n], vec![2.0; n]);
        let ab = vec![vec![2.0; n]];
        assert_eq!(
            estimate(&a, &b, &ab, Bootstrap::default()).unwrap_err(),
            NoIndices::NoVariance { value: 2.0 }
        );
        let a: Vec<f64> = (0..n).map(|j| j as f64).collect();
        let mut b: Vec<f64> = (0..n).map(|j| (j * 3 % 8) as f64).collect();
        b[2] = f64::NAN;
        let ab = vec![a.iter().map(|x| x + 1.0).collect::<Vec<f64>>()];
        let s = estimate(
            &a,
            &b,
            &ab,
            Bootstrap {
                resamples: 50,
                seed: 0,
            },
        )
        .unwrap();
        assert_eq!((s.rows_used, s.rows_dropped), (7, 1));
        assert!(matches!(
            estimate(&a, &b[..3], &ab, Bootstrap::default()),
            Err(NoIndices::Shape(_))
        ));
    }
}
