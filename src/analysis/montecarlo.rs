//! Monte Carlo robustness studies: sampled platforms, each under every controller of
//! the study (paired), their per-instance metrics, and the statistics a design review
//! needs.
//!
//! Instance i's plant is drawn from the study's `[uncertainty]` at the sampler's point
//! i (a pure function of the seed and i), and runs under each of the study's named
//! controllers, so every comparison is paired. The rows are kept (sampled values and
//! metrics, 8 bytes each: about `(columns + controllers · metrics) · 8` bytes per
//! instance) because quantiles, rank correlations and the merge of shards need them;
//! they are written to `instances.csv` with shortest round-trip formatting, so
//! statistics computed from the file are the statistics of the run, bit for bit.
//!
//! [`analyse`] turns the rows into an [`McSummary`]: per controller ([`ControllerStats`])
//! the metric distributions, failure and divergence probabilities with Clopper–Pearson
//! intervals, rank correlations, convergence and the worst instance; per pair of
//! controllers ([`Comparison`]) the paired differences and the win rate; and each
//! controller's classical loop margins over the sampled platforms
//! ([`crate::analysis::margins`]). `summary.json` is that struct serialised.

use crate::analysis::columns;
use crate::analysis::stats::{self, ConvergencePoint, Summary};
use crate::engine::{self, BackendChoice};
use crate::kernel::metrics::RunMetrics;
use crate::model::controller::Law;
use crate::model::trajectory::Setpoints;
use crate::study::budget::{self, Need};
use crate::study::sampling::SamplerKind;
use crate::study::uncertainty::{MonteCarlo, Uncertain};
use crate::study::{NamedController, Study};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Why a Monte Carlo run or its files failed.
#[derive(Debug, thiserror::Error)]
pub enum McError {
    #[error(transparent)]
    Sampling(#[from] crate::study::sampling::SamplingError),
    #[error(transparent)]
    Gpu(#[from] crate::engine::gpu::GpuError),
    #[error(transparent)]
    Engine(#[from] engine::EngineError),
    /// A study that cannot be run as asked (the message names the file and field).
    #[error("{0}")]
    Study(String),
    /// A count that does not fit the memory budget.
    #[error("{0}")]
    Budget(#[from] crate::study::budget::BudgetError),
    /// An input file that is not a regular file of bounded size.
    #[error("{0}")]
    Input(#[from] crate::study::input::InputError),
    #[error("{}: {message}", path.display())]
    File {
        path: std::path::PathBuf,
        message: String,
    },
}

type Result<T> = std::result::Result<T, McError>;

fn file_err(path: &Path, message: impl std::fmt::Display) -> McError {
    McError::File {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

use crate::kernel::metrics::Metric;
pub use crate::kernel::metrics::METRICS;

/// Metrics that get convergence curves and rank correlations in the report.
pub const HEADLINE: &[&str] = &[
    "mean_abs_error_sum_mm",
    "peak_leg_error_mm",
    "mean_power_w",
    "focus_yield_fraction",
    "max_pose_error_z_mm",
];

/// The metrics of one run in [`METRICS`] order; NaN throughout for a diverged run,
/// whose partial sums would mislead.
pub fn metric_values(m: &RunMetrics) -> Vec<f64> {
    crate::kernel::metrics::Metric::ALL
        .iter()
        .map(|k| k.read(m))
        .collect()
}

/// The position of `name` in [`METRICS`].
pub fn metric_index(name: &str) -> Option<usize> {
    METRICS.iter().position(|m| *m == name)
}

/// What one controller made of one sampled platform.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerRow {
    /// [`METRICS`], in that order (NaN throughout for a diverged run).
    pub metrics: Vec<f64>,
    pub diverged: bool,
}

impl ControllerRow {
    /// The row of one run's metrics.
    pub fn of(m: &RunMetrics) -> ControllerRow {
        ControllerRow {
            metrics: metric_values(m),
            diverged: m.diverged,
        }
    }
}

/// One sampled platform and what every controller made of it.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub index: u64,
    /// Sampled values, in [`MonteCarlo::columns`] order.
    pub values: Vec<f64>,
    /// One per controller, in the study's order of its controllers.
    pub runs: Vec<ControllerRow>,
}

impl Row {
    /// Metric `m` (its [`METRICS`] position) under controller `c`.
    pub fn metric(&self, c: usize, m: usize) -> f64 {
        self.runs[c].metrics[m]
    }
}

/// What one [`Row`] holds: the struct, its sampled values, its per-controller runs and
/// each run's metrics, with 16 bytes of allocator overhead per heap block.
pub fn row_bytes(columns: usize, controllers: usize) -> u64 {
    let block = 16;
    let run = std::mem::size_of::<ControllerRow>() as u64 + block + 8 * METRICS.len() as u64;
    std::mem::size_of::<Row>() as u64 + block + 8 * columns as u64 + block + controllers as u64 * run
}

/// The peak memory of a Monte Carlo run and its report per instance, as a multiple of
/// [`row_bytes`]: the rows, the sorted copies the statistics and figures take of each
/// metric, and the report's page (which embeds the figures) all at once. Measured with
/// VmHWM on `studies/robustness.toml` (38 sampled columns, 2 controllers, 4 specs:
/// 840-byte rows), 1,000 against 20,000 instances over 10 ms of the path: 2,470 bytes
/// more per instance, 2.9 rows; over 50 ms, 5,000 against 10,000: 1,400 bytes. Below
/// a few thousand instances the peak grows faster (the engine's batches, the
/// replayed traces and the figures' fixed costs), all of it within
/// [`crate::study::budget::BASE_BYTES`]. 4 rows leaves room for the other studies'
/// layouts; `tests/cli/memory.rs` checks the bound against the measured peak.
pub const RUN_BYTES_PER_ROW: u64 = 4;

/// Bytes a gain study holds per instance and grid point, with its report: the run's
/// record, its share of the points' statistics and of `instances.csv` and the page.
/// Measured with VmHWM on `studies/switching_gain.toml` (14 points, 38 sampled
/// columns) at 50 against 500 instances over 10 ms of the path: 100 kB more per
/// instance, 7.1 kB per instance and point; 10 kB is the bound.
pub const GAIN_RUN_BYTES: u64 = 10_000;

/// Bytes a Monte Carlo run of `study` holds per instance, with its report: a row of
/// the run for a plain study or a point of a `[sweep]` (the points run one after the
/// other), every point's run for a gain study.
pub fn bytes_per_instance(study: &Study, mc: &MonteCarlo) -> u64 {
    let row = RUN_BYTES_PER_ROW * row_bytes(mc.columns().len(), study.controllers.len());
    match &study.gain_study {
        Some(_) => row.saturating_add(study.grid_points().saturating_mul(GAIN_RUN_BYTES)),
        None => row,
    }
}

/// The path's set-points, which every run holds besides its counts.
pub fn path_bytes(sp: &Setpoints) -> u64 {
    sp.len() as u64 * crate::study::PATH_BYTES_PER_STEP
}

/// The memory need of `instances` instances of a Monte Carlo run of `study`, `what`
/// naming the count as the user gave it (`--instances 4000000000`).
pub fn memory_need(study: &Study, mc: &MonteCarlo, instances: u64, what: impl Into<String>) -> Need {
    Need::new(what, instances, "instance", bytes_per_instance(study, mc)).in_batches()
}

/// Names the instance count of a run as the user gave it: the flag, or the study's
/// field.
pub fn instances_words(study: &Study, flag: Option<u64>, n: u64) -> String {
    match flag {
        Some(f) => format!("--instances {f}"),
        None => format!("{}: montecarlo.instances = {n}", study.source.display()),
    }
}

/// How a Monte Carlo run went.
#[derive(Debug)]
pub struct Outcome {
    pub rows: Vec<Row>,
    pub notices: Vec<String>,
    /// Where it ran, how long it took, whether it stopped early.
    pub run: RunInfo,
}

/// How a run went: where it ran, how long it took, whether it stopped early; a merged
/// run also lists the shards it came from. `summary.json` carries it as `run`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct RunInfo {
    /// The backends, in the order they ran (", then " between them).
    pub engine: String,
    pub seconds: f64,
    /// The instance count at which the target half-width was reached, if it was.
    pub stopped_early_at: Option<u64>,
    pub control_steps: usize,
    pub duration_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub merged_from: Option<Vec<String>>,
}

impl RunInfo {
    /// The record of a run on `backends` that took `seconds` over `setpoints`.
    pub fn of(
        backends: &[String],
        stopped_early_at: Option<u64>,
        seconds: f64,
        setpoints: &Setpoints,
        dt_s: f64,
    ) -> RunInfo {
        RunInfo {
            engine: backends.join(", then "),
            seconds,
            stopped_early_at,
            control_steps: setpoints.len(),
            duration_s: (setpoints.len() - 1) as f64 * dt_s,
            merged_from: None,
        }
    }
}

/// The study's Monte Carlo settings with an instance count and a seed given in place
/// of its own (the CLI's `--instances` and `--seed`).
pub fn with_overrides(study: &Study, instances: Option<u64>, seed: Option<u32>) -> Result<MonteCarlo> {
    let mut mc = study.montecarlo.clone().ok_or_else(|| {
        McError::Study(format!(
            "{}: the study has no [montecarlo] table",
            study.source.display()
        ))
    })?;
    if let Some(n) = instances {
        mc.instances = n;
    }
    if let Some(s) = seed {
        mc.seed = s;
    }
    Ok(mc)
}

/// What a run of a Monte Carlo study does: its settings after the overrides, and
/// which instances it runs (all of them, or one shard's).
#[derive(Clone, Debug)]
pub struct Plan {
    pub mc: MonteCarlo,
    /// `(K, N)`: shard K of N, or the whole run.
    pub shard: Option<(u64, u64)>,
    pub range: std::ops::Range<u64>,
}

/// The plan of a run of `study` with `instances` and `seed` in place of the study's
/// own, over shard `shard` (`(K, N)`, see [`crate::analysis::shards`]) or all of it.
pub fn plan(
    study: &Study,
    instances: Option<u64>,
    seed: Option<u32>,
    shard: Option<(u64, u64)>,
) -> Result<Plan> {
    let mc = with_overrides(study, instances, seed)?;
    if let Some(n) = instances {
        study
            .check_workload(n)
            .map_err(|e| McError::Study(format!("--instances {n}: {e}")))?;
    }
    if let Some((k, of)) = shard {
        if of == 0 || k >= of {
            return Err(McError::Study(format!("shard {k}/{of}: K must be below N")));
        }
    }
    let range = match shard {
        Some((k, of)) => crate::analysis::shards::shard_range(mc.instances, k, of),
        None => 0..mc.instances,
    };
    let words = instances_words(study, instances, mc.instances);
    let what = match shard {
        Some((k, of)) => format!("{words} (shard {k}/{of}: {} instances)", range.end - range.start),
        None => words,
    };
    budget::check(memory_need(study, &mc, range.end - range.start, what))?;
    Ok(Plan { mc, shard, range })
}

/// The worst instance of one controller, run again for its time series.
#[derive(Clone, Debug)]
pub struct WorstTrace {
    /// The controller's place in the study's list.
    pub controller: usize,
    pub instance: u64,
    pub trace: crate::kernel::Trace,
}

/// The worst instance of each controller (by [`ControllerStats::worst_instance`]),
/// replayed as the batch ran it ([`crate::analysis::replay`]: the CPU backend's `f32`
/// kernel) for its time series at the 50 Hz frames.
pub fn worst_traces(
    study: &Study,
    mc: &MonteCarlo,
    setpoints: &Setpoints,
    summary: &McSummary,
) -> Result<Vec<WorstTrace>> {
    let sampler = mc.sampler(mc.instances)?;
    let mut worst = Vec::new();
    for (c, stats) in summary.controllers.iter().enumerate() {
        if let Some(w) = &stats.worst_instance {
            let scenario = crate::analysis::replay::scenario_of(study, mc, &sampler, c, w.instance);
            let trace = crate::kernel::simulate::<f32>(&scenario, setpoints, crate::kernel::Record::Frames).1;
            worst.push(WorstTrace {
                controller: c,
                instance: w.instance,
                trace,
            });
        }
    }
    Ok(worst)
}

/// The position in `study.controllers` of the controller `montecarlo.target.controller`
/// names: the controller of that name, else (for a law's name, such as `pi`) the
/// study's controller of that law.
pub fn target_index(study: &Study, name: &str) -> Option<usize> {
    let by_name = study.controllers.iter().position(|c| c.name == name);
    let by_law = || {
        let law = Law::ALL.into_iter().find(|l| l.name() == name)?;
        let c = study.paper_controller(law)?;
        study.controllers.iter().position(|x| x.name == c.name)
    };
    by_name.or_else(by_law)
}

fn target_controller(study: &Study, name: &str) -> Result<usize> {
    target_index(study, name).ok_or_else(|| {
        McError::Study(format!(
            "{}: `montecarlo.target.controller = \"{name}\"`: the study has no controller of that name; give one of {}",
            study.source.display(),
            names(&study.controllers).join(", ")
        ))
    })
}

fn names(controllers: &[NamedController]) -> Vec<String> {
    controllers.iter().map(|c| c.name.clone()).collect()
}

/// Runs instances `range` of an `n`-instance study under every controller of the
/// study, timing the run.
#[allow(clippy::too_many_arguments)]
pub fn simulate(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    n: u64,
    range: std::ops::Range<u64>,
    choice: BackendChoice,
    adapter: Option<&str>,
    progress: impl FnMut(u64),
) -> Result<Outcome> {
    let sampler = mc.sampler(n)?;
    let nominal = study.nominal_instance();
    simulate_with(study, mc, sp, range, choice, adapter, progress, |k| {
        mc.instance(&sampler, &nominal, k)
    })
}

/// [`simulate`] with the instances given by `instance(k)` (the instance and its
/// sampled values in [`MonteCarlo::columns`] order) for `k` in `range`, in place of
/// the study's sampler: the batches, backends, fall-back, early stopping (with
/// `mc.target`) and rows of a Monte Carlo run, for any design of parameter points
/// (the sensitivity analysis's, [`crate::analysis::sobol`]).
#[allow(clippy::too_many_arguments)]
pub fn simulate_with(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    range: std::ops::Range<u64>,
    choice: BackendChoice,
    adapter: Option<&str>,
    progress: impl FnMut(u64),
    instance: impl Fn(u64) -> (crate::kernel::InstanceSpec, Vec<f64>),
) -> Result<Outcome> {
    // the callers check their counts before they take a report directory; this is the
    // last line before the rows are allocated, for every design of points
    let count = range.end - range.start;
    budget::check(memory_need(study, mc, count, format!("{count} instances")).plus_fixed(path_bytes(sp)))?;
    let mut rows = Vec::with_capacity(count as usize);
    let (notices, run) = simulate_each(study, mc, sp, range, choice, adapter, progress, instance, |row| {
        rows.push(row)
    })?;
    Ok(Outcome { rows, notices, run })
}

/// [`simulate_with`] handing each row to `on_row` as its batch finishes instead of
/// keeping it: memory is one batch's, whatever the range (plain sampling beside a
/// rare-event estimate tallies its failures this way). Returns the notices and the
/// run's record.
#[allow(clippy::too_many_arguments)]
pub fn simulate_each(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    range: std::ops::Range<u64>,
    choice: BackendChoice,
    adapter: Option<&str>,
    mut progress: impl FnMut(u64),
    instance: impl Fn(u64) -> (crate::kernel::InstanceSpec, Vec<f64>),
    mut on_row: impl FnMut(Row),
) -> Result<(Vec<String>, RunInfo)> {
    let started = Instant::now();
    if study.controllers.is_empty() {
        return Err(McError::Study(format!(
            "{}: the study has no controller to run",
            study.source.display()
        )));
    }
    let runs: Vec<_> = study.controllers.iter().map(|c| study.run_spec(c)).collect();
    let mut backends: Vec<engine::Fallible> = Vec::new();
    let mut notices = Vec::new();
    let mut selector = engine::Selector::new(choice, adapter);
    for run in &runs {
        let (b, notice) = selector.backend(run, sp)?;
        notices.extend(notice);
        backends.push(engine::Fallible::cpu_under_auto(b, choice, run, sp));
    }
    notices.dedup();
    let target = mc.target.as_ref();
    let target_idx = match target {
        Some(t) => Some((
            metric_index(&t.metric).ok_or_else(|| {
                McError::Study(format!(
                    "{}: `montecarlo.target.metric = \"{}\"` is not a metric",
                    study.source.display(),
                    t.metric
                ))
            })?,
            target_controller(study, &t.controller)?,
        )),
        None => None,
    };
    let mut batch = backends.iter().map(|b| b.batch_size()).min().unwrap() as u64;
    if target.is_some() {
        batch = batch.min(mc.check_every);
    }
    let mut welford = stats::Welford::default();
    let mut next_check = range.start + mc.check_every;
    let mut stopped_early_at = None;
    let mut i = range.start;
    while i < range.end {
        let end = (i + batch).min(range.end);
        let (instances, values): (Vec<_>, Vec<_>) = (i..end).map(&instance).unzip();
        let metrics: Vec<Vec<RunMetrics>> = backends
            .iter_mut()
            .map(|b| b.run_batch(&instances, i - range.start))
            .collect::<std::result::Result<_, _>>()?;
        for (j, v) in values.into_iter().enumerate() {
            let row = Row {
                index: i + j as u64,
                values: v,
                runs: metrics.iter().map(|m| ControllerRow::of(&m[j])).collect(),
            };
            if let Some((m, c)) = target_idx {
                let x = row.metric(c, m);
                if x.is_finite() {
                    welford.add(x);
                }
            }
            on_row(row);
        }
        i = end;
        progress(i - range.start);
        if let (Some(t), true) = (target, i >= next_check) {
            next_check = i + mc.check_every;
            if let Some(hw) = welford.ci_half_width() {
                let goal = t
                    .ci_half_width
                    .unwrap_or_else(|| t.relative_ci_half_width.unwrap_or(0.0) * welford.mean.abs());
                if hw <= goal {
                    stopped_early_at = Some(i);
                    break;
                }
            }
        }
    }
    let mut engines: Vec<String> = Vec::new();
    for b in &backends {
        for n in &b.backends {
            if engines.last() != Some(n) {
                engines.push(n.clone());
            }
        }
        notices.extend(b.notices.iter().cloned());
    }
    engines.dedup();
    let run = RunInfo::of(
        &engines,
        stopped_early_at,
        started.elapsed().as_secs_f64(),
        sp,
        study.dt_s,
    );
    Ok((notices, run))
}

/// The columns of `instances.csv` (the contract of [`crate::analysis::columns`]):
/// `instance`, `controller`, the sampled values ([`MonteCarlo::csv_columns`]), the
/// metrics ([`METRICS`]), one boolean `fails_<spec>` per spec and `diverged`.
pub fn csv_header(mc: &MonteCarlo) -> Vec<String> {
    let mut h = vec!["instance".to_string(), "controller".to_string()];
    h.extend(mc.csv_columns());
    h.extend(METRICS.iter().map(|m| m.to_string()));
    h.extend(mc.specs.iter().map(|s| fails_column(&s.name)));
    h.push("diverged".into());
    h
}

/// The boolean column of a failure spec in `instances.csv`: `fails_<slug of its name>`.
pub fn fails_column(spec: &str) -> String {
    format!("{}{}", columns::FAILS_PREFIX, columns::slug(spec))
}

/// The metric cells of one run of a controller of `law`, in [`METRICS`] order: empty
/// for a diverged run and for a metric the law does not have
/// ([`Metric::applies_to`]), counts as integers, the rest shortest round-trip.
pub fn metric_cells(law: Law, metrics: &[f64]) -> Vec<String> {
    Metric::ALL
        .iter()
        .zip(metrics)
        .map(|(m, &v)| {
            if !m.applies_to(law) {
                String::new()
            } else if m.is_count() {
                columns::count_f64(v)
            } else {
                columns::real(v)
            }
        })
        .collect()
}

/// Reads back a metric cell [`metric_cells`] wrote for a run of `law`: what
/// [`Metric::read`] gave, NaN for every metric of a diverged run, 0 for a metric the
/// law does not have.
pub fn parse_metric_cell(m: Metric, law: Law, diverged: bool, cell: &str) -> Option<f64> {
    if !m.applies_to(law) {
        return cell.is_empty().then_some(if diverged { f64::NAN } else { 0.0 });
    }
    columns::parse_real(cell)
}

/// Writes `instances.csv`: one row per instance and controller (the controller's name
/// in the `controller` column, the study's controllers in its order), loadable by
/// pandas or polars as is: empty fields for the metrics of a diverged run and for
/// those a controller does not have, `true`/`false` for the booleans.
pub fn write_csv(path: &Path, study: &Study, mc: &MonteCarlo, rows: &[Row]) -> Result<()> {
    let mut w = csv::Writer::from_path(path).map_err(|e| file_err(path, format!("cannot create: {e}")))?;
    w.write_record(csv_header(mc)).map_err(|e| file_err(path, e))?;
    for r in rows {
        if r.runs.len() != study.controllers.len() {
            return Err(file_err(
                path,
                format!(
                    "instance {} has {} controllers' runs, the study {} controllers",
                    r.index,
                    r.runs.len(),
                    study.controllers.len()
                ),
            ));
        }
        for (run, controller) in r.runs.iter().zip(&study.controllers) {
            let mut rec = vec![r.index.to_string(), controller.name.clone()];
            rec.extend(r.values.iter().map(|&v| columns::real(v)));
            rec.extend(metric_cells(controller.controller.law(), &run.metrics));
            for s in &mc.specs {
                let k = metric_index(&s.metric).unwrap();
                rec.push(columns::flag(run.diverged || s.fails(run.metrics[k])));
            }
            rec.push(columns::flag(run.diverged));
            w.write_record(&rec).map_err(|e| file_err(path, e))?;
        }
    }
    w.flush().map_err(|e| file_err(path, e))?;
    Ok(())
}

/// Reads `instances.csv` back into rows (for `merge`): every instance must have one
/// row per controller of the study, in the study's order; a missing one is an error
/// naming the instance and the controller.
pub fn read_csv(path: &Path, study: &Study, mc: &MonteCarlo) -> Result<Vec<Row>> {
    // the run may have had any --instances: the cap is the most a study may run, and
    // the budget bounds what is read by the file's size
    let cap = csv_cap(study, mc, crate::study::uncertainty::MAX_INSTANCES);
    let size = std::fs::metadata(path).map_or(0, |m| m.len());
    budget::check(Need::new(
        path.display().to_string(),
        size,
        "byte of the file",
        CSV_BYTES_PER_BYTE,
    ))?;
    let bytes = crate::study::input::read_input(path, cap, "an instances.csv of this study")?;
    read_csv_bytes(&bytes, path, study, mc)
}

/// Memory per byte of an `instances.csv` while it is read into rows: the text, and
/// the rows parsed from it, whose 8-byte values and headers take at most twice the
/// text their cells take (a value is written in 6 to 24 characters and a comma).
pub const CSV_BYTES_PER_BYTE: u64 = 3;

/// The most bytes a cell of `instances.csv` takes: a number in the shortest form that
/// reads back to it (at most 24 characters) or a controller name, with its comma and
/// room to spare.
const CSV_CELL_BYTES: u64 = 64;

/// The largest `instances.csv` of `instances` instances of `study` that
/// [`read_csv`] reads: the header and one row per instance and controller, each
/// [`CSV_CELL_BYTES`] per column (names and numbers are far shorter), so that a file
/// that is not such a table is refused by its size before it is read.
pub fn csv_cap(study: &Study, mc: &MonteCarlo, instances: u64) -> u64 {
    let cells = csv_header(mc).len() as u64;
    let name = study
        .controllers
        .iter()
        .map(|c| c.name.len() as u64)
        .max()
        .unwrap_or(0);
    let row = cells * CSV_CELL_BYTES + name;
    row.saturating_mul(
        instances
            .saturating_mul(study.controllers.len() as u64)
            .saturating_add(1),
    )
}

/// [`read_csv`] of the file's bytes, already read (`path` names it in errors).
pub fn read_csv_bytes(bytes: &[u8], path: &Path, study: &Study, mc: &MonteCarlo) -> Result<Vec<Row>> {
    let mut r = csv::Reader::from_reader(bytes);
    let header: Vec<String> = r
        .headers()
        .map_err(|e| file_err(path, e))?
        .iter()
        .map(String::from)
        .collect();
    let want = csv_header(mc);
    if header != want {
        // the first column that differs, and whether a character that cannot be seen
        // is why
        let at = header
            .iter()
            .zip(&want)
            .position(|(h, w)| h != w)
            .unwrap_or(header.len().min(want.len()));
        let what = match (header.get(at), want.get(at)) {
            (Some(h), _) if crate::model::csv_text::invisible(h).is_some() => format!(
                "line 1: {} (fix: {})",
                crate::model::csv_text::invisible(h).expect("checked"),
                crate::model::csv_text::INVISIBLE_FIX
            ),
            (Some(h), Some(w)) => format!(
                "line 1, column {}: `{}` where this study's instances.csv has `{w}`: its columns are not this study's (fix: give a file written by a run of this study and version)",
                at + 1,
                crate::model::csv_text::shown(h)
            ),
            (None, Some(w)) => format!(
                "line 1: {} columns, this study's instances.csv has {} (from `{w}` on missing) (fix: give a file written by a run of this study and version)",
                header.len(),
                want.len()
            ),
            (Some(h), None) => format!(
                "line 1: column {} `{}` is not one of this study's {} columns (fix: give a file written by a run of this study and version)",
                at + 1,
                crate::model::csv_text::shown(h),
                want.len()
            ),
            (None, None) => "its columns are not this study's".to_string(),
        };
        return Err(file_err(path, what));
    }
    let controllers = &study.controllers;
    let missing = |row: &Row| {
        format!(
            "instance {} has no row for controller `{}`",
            row.index,
            controllers[row.runs.len()].name
        )
    };
    let nv = mc.columns().len();
    let mut rows: Vec<Row> = Vec::new();
    for (line, rec) in r.records().enumerate() {
        let row = line + 2;
        let rec = rec.map_err(|e| file_err(path, format!("row {row}: {e}")))?;
        let num = |s: &str| -> Result<f64> {
            s.parse::<f64>()
                .map_err(|_| file_err(path, format!("row {row}: sampled value `{s}` is not a number")))
        };
        let index: u64 = rec[0]
            .parse()
            .map_err(|_| file_err(path, format!("row {row}: bad instance number")))?;
        let Some(c) = controllers.iter().position(|x| x.name == rec[1]) else {
            return Err(file_err(
                path,
                format!(
                    "row {row}: unknown controller `{}` (the study's: {})",
                    &rec[1],
                    names(controllers).join(", ")
                ),
            ));
        };
        let values: Vec<f64> = (0..nv).map(|k| num(&rec[2 + k])).collect::<Result<_>>()?;
        let last = &rec[rec.len() - 1];
        let diverged = columns::parse_flag(last).ok_or_else(|| {
            file_err(
                path,
                format!("row {row}, column `diverged`: `{last}` is not `true` or `false`"),
            )
        })?;
        let law = controllers[c].controller.law();
        let metrics: Vec<f64> = Metric::ALL
            .iter()
            .enumerate()
            .map(|(k, &m)| {
                let cell = &rec[2 + nv + k];
                parse_metric_cell(m, law, diverged, cell).ok_or_else(|| {
                    file_err(
                        path,
                        format!(
                            "row {row}, column `{}`: `{cell}` is not a number (or, for a metric `{}` does not have, empty)",
                            m.name(),
                            controllers[c].name
                        ),
                    )
                })
            })
            .collect::<Result<_>>()?;
        let run = ControllerRow { metrics, diverged };
        let open = rows.last_mut().filter(|r| r.runs.len() < controllers.len());
        match open {
            Some(last) if last.index == index && last.runs.len() == c => {
                if last.values != values {
                    return Err(file_err(
                        path,
                        format!(
                            "row {row}: instance {index}'s sampled values differ from those in its `{}` row",
                            controllers[0].name
                        ),
                    ));
                }
                last.runs.push(run);
            }
            Some(last) => return Err(file_err(path, format!("row {row}: {}", missing(last)))),
            None if c != 0 => {
                return Err(file_err(
                    path,
                    format!(
                        "row {row}: instance {index} has no row for controller `{}` before its `{}` row",
                        controllers[0].name, controllers[c].name
                    ),
                ))
            }
            None => rows.push(Row {
                index,
                values,
                runs: vec![run],
            }),
        }
    }
    if let Some(last) = rows.last().filter(|r| r.runs.len() < controllers.len()) {
        return Err(file_err(
            path,
            format!("{}: the file is cut short", missing(last)),
        ));
    }
    Ok(rows)
}

// ---------------------------------------------------------------------------------------
// The statistics: `summary.json`
// ---------------------------------------------------------------------------------------

/// The metric the win rate and the worst instance are judged by.
pub const ERROR_METRIC: &str = "mean_abs_error_sum_mm";

/// One failure specification under one controller.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Failure {
    pub spec: String,
    pub metric: String,
    pub above: Option<f64>,
    pub below: Option<f64>,
    /// Instances that fail it (a diverged run fails every spec), of `instances`.
    pub failures: u64,
    pub instances: u64,
    pub probability: f64,
    /// The exact (Clopper–Pearson) 95 % interval of the probability.
    pub ci95: Option<[f64; 2]>,
    /// When the sample does not resolve the probability (fewer than 5 failures), what
    /// it does say ([`crate::analysis::rare::resolution`]).
    pub resolution: Option<String>,
}

/// The runs of one controller that diverged.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Divergence {
    pub count: u64,
    pub instances: u64,
    pub probability: f64,
    /// The exact (Clopper–Pearson) 95 % interval of the probability.
    pub ci95: Option<[f64; 2]>,
}

/// The instance with the largest [`ERROR_METRIC`] under one controller.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct WorstInstance {
    pub instance: u64,
    pub mean_abs_error_sum_mm: f64,
}

/// Every statistic of one controller.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct ControllerStats {
    /// Its name in the study.
    pub name: String,
    pub law: Law,
    /// By metric name: the distribution over the runs that finished (`None` when none did).
    pub metrics: BTreeMap<String, Option<Summary>>,
    /// One per failure specification, in the study's order.
    pub failures: Vec<Failure>,
    pub diverged: Divergence,
    /// Headline metric → sampled column → Spearman ρ over the runs that finished.
    pub rank_correlation: BTreeMap<String, BTreeMap<String, Option<f64>>>,
    /// Headline metric → the running mean and its 95 % half-width at checkpoints.
    pub convergence: BTreeMap<String, Vec<ConvergencePoint>>,
    /// By [`ERROR_METRIC`]; `None` when no run finished.
    pub worst_instance: Option<WorstInstance>,
}

impl ControllerStats {
    /// The distribution of `metric`, if the metric exists and a run finished.
    pub fn metric(&self, metric: &str) -> Option<&Summary> {
        self.metrics.get(metric).and_then(Option::as_ref)
    }
    /// ρ between `metric` and the sampled `column`.
    pub fn rho(&self, metric: &str, column: &str) -> Option<f64> {
        self.rank_correlation.get(metric)?.get(column).copied().flatten()
    }
}

/// How often `b`'s value of `metric` is below `a`'s, over the instances where both
/// runs finished.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct WinRate {
    pub metric: String,
    pub wins: u64,
    pub instances: u64,
    pub rate: f64,
    /// The exact (Clopper–Pearson) 95 % interval of the rate.
    pub ci95: Option<[f64; 2]>,
}

/// Two controllers compared instance by instance: `b` against `a`.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Comparison {
    /// The controllers' names.
    pub a: String,
    pub b: String,
    /// By metric name: the distribution of `b − a` over the instances.
    pub paired_difference_b_minus_a: BTreeMap<String, Option<Summary>>,
    /// `b` below `a` on [`ERROR_METRIC`].
    pub b_win_rate: WinRate,
}

impl Comparison {
    /// The distribution of `b − a` of `metric`.
    pub fn difference(&self, metric: &str) -> Option<&Summary> {
        self.paired_difference_b_minus_a
            .get(metric)
            .and_then(Option::as_ref)
    }
}

/// Every statistic of a Monte Carlo study: `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct McSummary {
    pub study: String,
    pub source: PathBuf,
    pub instances: u64,
    pub sampler: SamplerKind,
    pub seed: u32,
    pub parameters: Vec<Uncertain>,
    pub columns: Vec<String>,
    /// One per controller, in the study's order.
    pub controllers: Vec<ControllerStats>,
    /// One per compared pair (by default every pair, the earlier controller as `a`).
    pub comparisons: Vec<Comparison>,
    /// How the run went; `None` until the caller records it.
    pub run: Option<RunInfo>,
    /// The specs' failure probabilities against their limits, the win rates and the
    /// gate ([`crate::analysis::verdict`]).
    pub verdict: crate::analysis::verdict::Verdict,
    /// Each controller's linearised leg loop: its classical margins on the nominal
    /// actuator and over the sampled platforms ([`crate::analysis::margins`]).
    pub classical_margins: crate::analysis::margins::ClassicalMargins,
    /// How far the decoupled kernel is from the coupled rigid-body reference on the
    /// first sampled platforms ([`crate::analysis::coupled::platforms_gap`]); empty
    /// when not measured (a merged or swept summary).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub coupling_gap: Vec<crate::analysis::coupled::PlatformGap>,
}

impl McSummary {
    /// The statistics of the controller named `name`.
    pub fn controller(&self, name: &str) -> Option<&ControllerStats> {
        self.controllers.iter().find(|c| c.name == name)
    }
    /// The comparison of `b` against `a`.
    pub fn comparison(&self, a: &str, b: &str) -> Option<&Comparison> {
        self.comparisons.iter().find(|x| x.a == a && x.b == b)
    }
}

/// Every pair `(a, b)` of `n` controllers with `a` before `b`, in order.
pub fn all_pairs(n: usize) -> Vec<(usize, usize)> {
    (0..n).flat_map(|a| (a + 1..n).map(move |b| (a, b))).collect()
}

fn column(rows: &[Row], c: usize, m: usize) -> Vec<f64> {
    rows.iter().map(|r| r.metric(c, m)).collect()
}

/// Whether a controller of `law` has metric `m` (its [`METRICS`] position)
/// ([`Metric::applies_to`]): the one test by which every statistic of `summary.json`
/// leaves out a metric a law does not have (the sliding variable of a PI), so that it
/// is absent (`null`), never a distribution of the zeros [`Metric::read`] stands in
/// for it, and no paired difference is formed from it.
pub fn has_metric(law: Law, m: usize) -> bool {
    Metric::ALL.get(m).is_some_and(|k| k.applies_to(law))
}

/// The statistics of controller `c` (its place in `study.controllers`) over `rows`.
pub fn controller_stats(study: &Study, mc: &MonteCarlo, rows: &[Row], c: usize) -> ControllerStats {
    let n = rows.len() as u64;
    let controller = &study.controllers[c];
    let metrics = METRICS
        .iter()
        .enumerate()
        .map(|(m, name)| {
            let s = has_metric(controller.law, m)
                .then(|| stats::summarize(&column(rows, c, m)))
                .flatten();
            (name.to_string(), s)
        })
        .collect();
    let diverged = rows.iter().filter(|r| r.runs[c].diverged).count() as u64;
    let failures = mc
        .specs
        .iter()
        .map(|s| {
            let m = metric_index(&s.metric).unwrap();
            // a spec on a metric the law does not have judges nothing (0 of 0), rather
            // than passing on the zeros that stand in for it
            let n = if has_metric(controller.law, m) { n } else { 0 };
            let k = if n == 0 {
                0
            } else {
                rows.iter()
                    .filter(|r| r.runs[c].diverged || s.fails(r.metric(c, m)))
                    .count() as u64
            };
            Failure {
                spec: s.name.clone(),
                metric: s.metric.clone(),
                above: s.above,
                below: s.below,
                failures: k,
                instances: n,
                probability: if n > 0 { k as f64 / n as f64 } else { f64::NAN },
                ci95: stats::clopper_pearson(k, n, 0.95),
                resolution: crate::analysis::rare::resolution(k, n),
            }
        })
        .collect();
    let columns = mc.columns();
    let mut rank_correlation = BTreeMap::new();
    let mut convergence = BTreeMap::new();
    for name in HEADLINE {
        let m = metric_index(name).unwrap();
        let ys = column(rows, c, m);
        let mut per = BTreeMap::new();
        for (d, col) in columns.iter().enumerate() {
            let (xs, yv): (Vec<f64>, Vec<f64>) = rows
                .iter()
                .zip(&ys)
                .filter(|(_, y)| y.is_finite())
                .map(|(r, y)| (r.values[d], *y))
                .unzip();
            per.insert(col.clone(), stats::spearman(&xs, &yv));
        }
        rank_correlation.insert(name.to_string(), per);
        let finite: Vec<f64> = ys.into_iter().filter(|v| v.is_finite()).collect();
        convergence.insert(
            name.to_string(),
            stats::convergence(&finite, &stats::checkpoints(finite.len())),
        );
    }
    let e = metric_index(ERROR_METRIC).unwrap();
    let worst_instance = rows
        .iter()
        .filter(|r| r.metric(c, e).is_finite())
        .max_by(|a, b| a.metric(c, e).total_cmp(&b.metric(c, e)))
        .map(|r| WorstInstance {
            instance: r.index,
            mean_abs_error_sum_mm: r.metric(c, e),
        });
    ControllerStats {
        name: controller.name.clone(),
        law: controller.law,
        metrics,
        failures,
        diverged: Divergence {
            count: diverged,
            instances: n,
            probability: diverged as f64 / n.max(1) as f64,
            ci95: stats::clopper_pearson(diverged, n, 0.95),
        },
        rank_correlation,
        convergence,
        worst_instance,
    }
}

/// Controller `b` against controller `a` (places in `study.controllers`), instance by
/// instance over `rows`.
pub fn compare(study: &Study, rows: &[Row], a: usize, b: usize) -> Comparison {
    let paired = METRICS
        .iter()
        .enumerate()
        .map(|(m, name)| {
            let both = has_metric(study.controllers[a].law, m) && has_metric(study.controllers[b].law, m);
            let d: Vec<f64> = rows.iter().map(|r| r.metric(b, m) - r.metric(a, m)).collect();
            (name.to_string(), both.then(|| stats::summarize(&d)).flatten())
        })
        .collect();
    let e = metric_index(ERROR_METRIC).unwrap();
    let both: Vec<&Row> = rows
        .iter()
        .filter(|r| r.metric(a, e).is_finite() && r.metric(b, e).is_finite())
        .collect();
    let wins = both.iter().filter(|r| r.metric(b, e) < r.metric(a, e)).count() as u64;
    Comparison {
        a: study.controllers[a].name.clone(),
        b: study.controllers[b].name.clone(),
        paired_difference_b_minus_a: paired,
        b_win_rate: WinRate {
            metric: ERROR_METRIC.to_string(),
            wins,
            instances: both.len() as u64,
            rate: wins as f64 / (both.len().max(1)) as f64,
            ci95: stats::clopper_pearson(wins, both.len() as u64, 0.95),
        },
    }
}

/// Every statistic of the study, as `summary.json` holds it (without `run`, which the
/// caller records): each controller's, and every pair's comparison ([`all_pairs`]).
pub fn analyse(study: &Study, mc: &MonteCarlo, rows: &[Row]) -> McSummary {
    analyse_pairs(study, mc, rows, &all_pairs(study.controllers.len()))
}

/// [`analyse`] with the comparisons `pairs` (places in `study.controllers`, `b − a`).
pub fn analyse_pairs(study: &Study, mc: &MonteCarlo, rows: &[Row], pairs: &[(usize, usize)]) -> McSummary {
    let controllers: Vec<ControllerStats> = (0..study.controllers.len())
        .map(|c| controller_stats(study, mc, rows, c))
        .collect();
    let comparisons: Vec<Comparison> = pairs.iter().map(|&(a, b)| compare(study, rows, a, b)).collect();
    McSummary {
        study: study.name.clone(),
        source: study.source.clone(),
        instances: rows.len() as u64,
        sampler: mc.sampler,
        seed: mc.seed,
        parameters: mc.params.clone(),
        columns: mc.columns(),
        verdict: crate::analysis::verdict::of_montecarlo(&mc.specs, &controllers, &comparisons),
        controllers,
        comparisons,
        run: None,
        classical_margins: crate::analysis::margins::ClassicalMargins {
            nominal: crate::analysis::margins::nominal(study),
            platforms: crate::analysis::margins::over_platforms(
                study,
                mc,
                &rows
                    .iter()
                    .map(|r| (r.index, r.values.as_slice()))
                    .collect::<Vec<_>>(),
            ),
        },
        coupling_gap: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::sampling::Distribution;
    use std::path::Path;

    fn robustness() -> (Study, MonteCarlo) {
        let s = Study::parse(
            include_str!("../../studies/robustness.toml"),
            Path::new("studies/robustness.toml"),
        )
        .unwrap();
        let mc = s.montecarlo.clone().unwrap();
        (s, mc)
    }

    /// Diverging instances are flagged, count as failures and in their own column,
    /// and the run goes on to the end.
    #[test]
    fn diverging_instances_are_flagged_counted_and_do_not_end_the_run() {
        let (study, mut mc) = robustness();
        // bypass validation on purpose: a damping that can be negative runs away
        let p = mc
            .params
            .iter_mut()
            .find(|p| p.name == "actuator.damping_n_s_per_m")
            .unwrap();
        p.distribution = Distribution::Uniform {
            lo: -2.0e5,
            hi: 2.0e5,
        };
        p.legs = crate::study::uncertainty::Legs::Shared; // one value for all legs: about half the platforms run away
        mc.instances = 16;
        // through the first 0.5 s of the sweep: over the 0.5 s hold before it the legs
        // stay stuck (the duty is under the breakaway force and the self-locking screw
        // carries the payload), so a negative damping has no speed to amplify until the
        // path moves the legs (measured: 8 of the 16 run away under the PI)
        let sp = study.setpoints().unwrap().truncated(1000);
        let out = simulate(&study, &mc, &sp, 16, 0..16, BackendChoice::Cpu, None, |_| {}).unwrap();
        assert_eq!(out.rows.len(), 16, "every instance reported");
        let diverged = out.rows.iter().filter(|r| r.runs[0].diverged).count();
        assert!(diverged > 0 && diverged < 16, "{diverged} of 16 diverged");
        for r in out.rows.iter().filter(|r| r.runs[0].diverged) {
            assert!(r.runs[0].metrics.iter().all(|v| v.is_nan()));
        }
        let s = analyse(&study, &mc, &out.rows);
        let pi = s.controller("pi").unwrap();
        assert_eq!(pi.diverged.count, diverged as u64);
        assert!(
            pi.failures[0].failures >= diverged as u64,
            "diverged runs fail every spec"
        );
        let dir = std::env::temp_dir().join(format!("hexrobust-mc-div-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("instances.csv");
        write_csv(&csv, &study, &mc, &out.rows).unwrap();
        let back = read_csv(&csv, &study, &mc).unwrap();
        // NaN != NaN, so compare through the bits
        for (a, b) in back.iter().zip(&out.rows) {
            assert_eq!(a.index, b.index);
            assert_eq!(a.runs.len(), 2);
            for (p, q) in a.runs.iter().zip(&b.runs) {
                assert_eq!(p.diverged, q.diverged);
                assert_eq!(p.metrics.len(), q.metrics.len());
                for (x, y) in p.metrics.iter().zip(&q.metrics) {
                    assert!(x == y || (x.is_nan() && y.is_nan()));
                }
            }
            assert_eq!(a.values, b.values, "sampled values round-trip exactly");
        }
        // cut at a row boundary, with the last instance's smc row or a middle one gone:
        // an error naming the instance, never a half row
        let text = std::fs::read_to_string(&csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let without = |skip: usize| {
            let kept: Vec<&str> = lines
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != skip)
                .map(|(_, l)| *l)
                .collect();
            std::fs::write(&csv, kept.join("\n") + "\n").unwrap();
            read_csv(&csv, &study, &mc).unwrap_err().to_string()
        };
        let e = without(lines.len() - 1);
        assert!(
            e.contains("instance 15 has no row for controller `smc`: the file is cut short"),
            "{e}"
        );
        let e = without(4); // instance 1's smc row
        assert!(e.contains("instance 1 has no row for controller `smc`"), "{e}");
        let e = without(3); // instance 1's pi row
        assert!(
            e.contains("instance 1 has no row for controller `pi` before its `smc` row"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(dir);
    }

    /// With a target half-width the run stops at the first check that reaches it.
    #[test]
    fn a_reached_target_stops_the_run_early() {
        let (study, mut mc) = robustness();
        mc.instances = 400;
        mc.check_every = 16;
        mc.target = Some(crate::study::uncertainty::Target {
            metric: "mean_power_w".into(),
            controller: "pi".into(),
            ci_half_width: None,
            relative_ci_half_width: Some(0.05),
        });
        let sp = study.setpoints().unwrap().truncated(200);
        let out = simulate(&study, &mc, &sp, 400, 0..400, BackendChoice::Cpu, None, |_| {}).unwrap();
        let n = out
            .run
            .stopped_early_at
            .expect("a 5 % interval on the mean power is reached long before 400");
        assert_eq!(n % 16, 0);
        assert_eq!(out.rows.len() as u64, n);
        let xs: Vec<f64> = out.rows.iter().map(|r| r.metric(0, 4)).collect();
        let w: stats::Welford = xs.iter().copied().collect();
        let mean = w.mean;
        assert!(w.ci_half_width().unwrap() <= 0.05 * mean);
        // and not one check earlier
        let prev: stats::Welford = xs[..xs.len() - 16].iter().copied().collect();
        assert!(n == 16 || prev.ci_half_width().unwrap() > 0.05 * prev.mean);
    }

    /// A third controller runs on every instance, is keyed by its name in the rows'
    /// file and is compared with both others; the paper pair's numbers are those of the
    /// study without it.
    #[test]
    fn every_named_controller_runs_and_every_pair_is_compared() {
        let (two, _) = robustness();
        let three = Study::load(Path::new("tests/fixtures/three_controllers.toml")).unwrap();
        let names: Vec<&str> = three.controllers.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["pi", "smc", "pi_fast"]);
        let mut mc = three.montecarlo.clone().unwrap();
        mc.instances = 6;
        let sp = three.setpoints().unwrap().truncated(150);
        let run = |study: &Study| {
            simulate(study, &mc, &sp, 6, 0..6, BackendChoice::Cpu, None, |_| {})
                .unwrap()
                .rows
        };
        let rows = run(&three);
        assert!(rows.iter().all(|r| r.runs.len() == 3));
        let s = analyse(&three, &mc, &rows);
        let pairs: Vec<(&str, &str)> = s
            .comparisons
            .iter()
            .map(|c| (c.a.as_str(), c.b.as_str()))
            .collect();
        assert_eq!(pairs, [("pi", "smc"), ("pi", "pi_fast"), ("smc", "pi_fast")]);
        assert_eq!(s.controllers[2].law, Law::Pi);
        // the paper pair without the third controller: the same rows and statistics
        let paper = run(&two);
        for (r, p) in rows.iter().zip(&paper) {
            assert_eq!(r.values, p.values);
            assert_eq!(r.runs[..2], p.runs[..]);
        }
        let s2 = analyse(&two, &mc, &paper);
        assert_eq!(s.controllers[..2], s2.controllers[..]);
        assert_eq!(s.comparisons[0], s2.comparisons[0]);
        // rows by name, read back; a missing controller's row is named
        let dir = std::env::temp_dir().join(format!("hexrobust-mc-three-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("instances.csv");
        write_csv(&csv, &three, &mc, &rows).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1 + 6 * 3);
        assert!(lines[9].starts_with("2,pi_fast,"), "{}", lines[9]);
        assert_eq!(read_csv(&csv, &three, &mc).unwrap(), rows);
        let kept: Vec<&str> = lines
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != 9)
            .map(|(_, l)| *l)
            .collect();
        std::fs::write(&csv, kept.join("\n") + "\n").unwrap();
        let e = read_csv(&csv, &three, &mc).unwrap_err().to_string();
        assert!(
            e.contains("instance 2 has no row for controller `pi_fast`"),
            "{e}"
        );
        // a file of the two-controller study is not this study's
        write_csv(&csv, &two, &mc, &paper).unwrap();
        let e = read_csv(&csv, &three, &mc).unwrap_err().to_string();
        assert!(
            e.contains("instance 0 has no row for controller `pi_fast`"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(dir);
    }

    /// A metric a law does not have (the PI's sliding variable) is absent from its
    /// statistics — no distribution of the zeros that stand in for it, no paired
    /// difference with a law that has it, no failure count of a spec on it — while the
    /// SMC's are its runs' own values and every metric both have is still compared.
    #[test]
    fn a_metric_a_law_does_not_have_is_absent_not_zero() {
        let (study, mut mc) = robustness();
        mc.instances = 4;
        mc.specs.push(crate::study::uncertainty::Spec {
            name: "sliding over 1 mm/s".into(),
            metric: "sliding_max_abs_s_mm_s".into(),
            above: Some(1.0),
            below: None,
            max_probability: None,
            gate: false,
        });
        let sp = study.setpoints().unwrap().truncated(120);
        let rows = simulate(&study, &mc, &sp, 4, 0..4, BackendChoice::Cpu, None, |_| {})
            .unwrap()
            .rows;
        let names: Vec<(&str, Law)> = study
            .controllers
            .iter()
            .map(|c| (c.name.as_str(), c.law))
            .collect();
        assert_eq!(names, [("pi", Law::Pi), ("smc", Law::Smc)]);
        let s = analyse(&study, &mc, &rows);
        let sliding = ["sliding_rms_s_mm_s", "sliding_max_abs_s_mm_s"];
        for m in sliding {
            assert!(
                s.controllers[0].metrics[m].is_none(),
                "PI {m}: {:?}",
                s.controllers[0].metrics[m]
            );
            let smc = s.controllers[1]
                .metric(m)
                .expect("the SMC has a sliding variable");
            assert_eq!(smc.n, 4);
            let i = metric_index(m).unwrap();
            let own: f64 = rows.iter().map(|r| r.metric(1, i)).fold(0.0, f64::max);
            assert!(
                own > 0.0 && smc.max == own,
                "SMC {m}: {} against its runs' {own}",
                smc.max
            );
            assert!(s.comparisons[0].paired_difference_b_minus_a[m].is_none(), "{m}");
        }
        // what both laws have is summarised and compared as before
        for m in [
            "mean_abs_error_sum_mm",
            "chattering_mean_abs_duty_change_per_step",
        ] {
            assert_eq!(s.controllers[0].metric(m).unwrap().n, 4, "{m}");
            assert_eq!(s.comparisons[0].difference(m).unwrap().n, 4, "{m}");
        }
        let spec = |c: usize| {
            s.controllers[c]
                .failures
                .iter()
                .find(|f| f.spec == "sliding over 1 mm/s")
                .unwrap()
                .clone()
        };
        assert_eq!((spec(0).failures, spec(0).instances), (0, 0));
        assert!(spec(0).probability.is_nan());
        assert_eq!(spec(1).instances, 4);
        // the JSON has null where the PI's statistics would be
        let j = serde_json::to_value(&s).unwrap();
        assert!(j["controllers"][0]["metrics"]["sliding_rms_s_mm_s"].is_null());
        assert!(j["comparisons"][0]["paired_difference_b_minus_a"]["sliding_rms_s_mm_s"].is_null());
        assert!(j["controllers"][1]["metrics"]["sliding_rms_s_mm_s"]["n"] == 4);
    }

    /// Instances and their metrics do not depend on the shard split or the backend batch.
    #[test]
    fn a_split_run_gives_the_same_rows() {
        let (study, mut mc) = robustness();
        mc.instances = 30;
        let sp = study.setpoints().unwrap().truncated(200);
        let whole = simulate(&study, &mc, &sp, 30, 0..30, BackendChoice::Cpu, None, |_| {})
            .unwrap()
            .rows;
        let mut parts = Vec::new();
        for r in [0..7, 7..19, 19..30] {
            parts.extend(
                simulate(&study, &mc, &sp, 30, r, BackendChoice::Cpu, None, |_| {})
                    .unwrap()
                    .rows,
            );
        }
        assert_eq!(whole, parts);
    }
}
