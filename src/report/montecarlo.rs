//! The Monte Carlo robustness report: the figures (PNG and SVG) and the self-contained
//! `report.html` of a randomised study, written into a directory that already holds
//! `instances.csv` and `summary.json` (see [`write`]).
//!
//! Every number on the page comes from `summary.json` (as [`crate::analysis::montecarlo::analyse`]
//! builds it) or is recomputed from the rows with the same functions of [`crate::analysis::stats`];
//! the figures are built as data ([`McFigure`]: charts of marks) and drawn by one routine
//! onto a PNG bitmap and an SVG drawing, with the paper report's font and colours.
//!
//! Figures, by file name (without extension):
//!
//! - `failures` — failure and divergence probabilities with Clopper–Pearson intervals;
//! - `hist_<metric>`, `ecdf_<metric>` — every controller's distribution of each
//!   headline metric;
//! - `paired_<metric>` — the paired difference b − a of the study's one comparison,
//!   or `paired_<metric>_<b>_minus_<a>` for each of several;
//! - `convergence` — the running mean and its 95 % band against N, per controller;
//! - `scatter_<parameter>` — the error against each uncertain parameter (per-leg
//!   parameters as small multiples, one panel per leg);
//! - `worst_<name>` — each controller's worst instance's time series (`worst_pi`,
//!   `worst_smc` for the paper's pair);
//! - `spec<i>_worst_<name>` — spec i's (from 1) worst instance under each controller:
//!   the duty, the sliding variable (surface laws) and the z error against the focus
//!   band over time;
//! - `bands` — the p5–p95 band and median over time of the largest leg error and of
//!   the z error across the first [`BAND_INSTANCES`] instances.
//!
//! Every time series is the instance replayed as the batch ran it
//! ([`crate::analysis::replay`]). The page opens with the verdict
//! ([`crate::analysis::verdict`]); how the run was made closes it.
//! - `margins_bode_<name>`, `margins_nyquist_<name>` — each controller's linearised
//!   leg loop ([`super::margins`]).
//!
//! Controllers are drawn in the study's order, each in its colour
//! ([`controller_color`] of its place in the list).

use super::chart::*;
use super::figures::{controller_color, extent, padded, GREY, LEG_COLORS, MAX_POINTS};
use super::html::{document, esc, flatten, is_calibrated, CALIBRATION_BADGE};
use super::{io_error, ReportError, Staging, FIGURES_DIR, REPORT_HTML};
use crate::analysis::montecarlo::{
    metric_index, Comparison, McSummary, Row, RunInfo, WorstTrace, HEADLINE, METRICS,
};
use crate::analysis::replay::{Bands, SpecWorst, BAND_INSTANCES};
use crate::analysis::stats::{self, Summary};
use crate::kernel::Trace;
use crate::study::sampling::Distribution;
use crate::study::uncertainty::{Legs, MonteCarlo, Spec, Uncertain, UncertainParam};
use crate::study::Study;
use plotters::prelude::*;
use serde_json::Value;
use std::fmt::Write as _;
use std::path::Path;

/// The metric of the paired, convergence, scatter and worst-instance figures.
const ERROR_METRIC: &str = "mean_abs_error_sum_mm";
/// Metrics with a paired-difference figure.
const PAIRED: [&str; 2] = ["mean_abs_error_sum_mm", "peak_leg_error_mm"];

/// The paired difference's colour (neither controller's).
const DIFF_COLOR: RGBColor = RGBColor(148, 103, 189);
/// Failure thresholds, one colour per spec on a metric.
const SPEC_COLORS: [RGBColor; 4] = [
    RGBColor(30, 30, 30),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
];
/// Most instances drawn per controller in one scatter panel.
const MAX_DOTS: usize = 5000;
/// Most steps of an ECDF curve.
const MAX_ECDF_STEPS: usize = 2000;

/// The names of [`controller_color`]'s colours, for captions.
const COLOR_WORDS: [&str; 8] = [
    "blue", "red", "green", "purple", "orange", "brown", "pink", "cyan",
];

fn color_word(c: usize) -> &'static str {
    COLOR_WORDS[c % COLOR_WORDS.len()]
}

/// `a`, `a and b`, `a, b and c`.
fn and_list(items: &[String]) -> String {
    match items {
        [] => String::new(),
        [one] => one.clone(),
        [init @ .., last] => format!("{} and {last}", init.join(", ")),
    }
}

// ---------------------------------------------------------------------------------------
// The study's data, as the figures and the page read it
// ---------------------------------------------------------------------------------------

struct Ctx<'a> {
    study: &'a Study,
    mc: &'a MonteCarlo,
    summary: &'a McSummary,
    rows: &'a [Row],
    columns: Vec<String>,
    /// Each controller's label, in the study's order.
    labels: Vec<String>,
}

impl<'a> Ctx<'a> {
    fn new(study: &'a Study, mc: &'a MonteCarlo, summary: &'a McSummary, rows: &'a [Row]) -> Ctx<'a> {
        Ctx {
            study,
            mc,
            summary,
            rows,
            columns: mc.columns(),
            labels: study.controllers.iter().map(|c| c.label()).collect(),
        }
    }
    fn n(&self) -> usize {
        self.rows.len()
    }
    /// How many controllers ran.
    fn k(&self) -> usize {
        self.labels.len()
    }
    fn label(&self, c: usize) -> &str {
        &self.labels[c]
    }
    /// The place of the controller named `name`.
    fn index(&self, name: &str) -> Option<usize> {
        self.study.controllers.iter().position(|c| c.name == name)
    }
    fn comparison_label(&self, cmp: &Comparison) -> (String, String) {
        let l = |name: &str| {
            self.index(name)
                .map_or_else(|| name.to_string(), |c| self.labels[c].clone())
        };
        (l(&cmp.a), l(&cmp.b))
    }
    /// Every controller's label with its colour: `PI (blue) and SMC (red)`.
    fn who(&self) -> String {
        let parts: Vec<String> = (0..self.k())
            .map(|c| format!("{} ({})", self.label(c), color_word(c)))
            .collect();
        and_list(&parts)
    }
    fn metric_summary(&self, c: usize, metric: &str) -> Option<&Summary> {
        self.summary.controllers.get(c)?.metric(metric)
    }
    /// The finite values of `metric` under controller `c`, in row order.
    fn finite(&self, c: usize, m: usize) -> Vec<f64> {
        self.rows
            .iter()
            .map(|r| r.metric(c, m))
            .filter(|v| v.is_finite())
            .collect()
    }
    fn diverged(&self, c: usize) -> usize {
        self.rows.iter().filter(|r| r.runs[c].diverged).count()
    }
    /// The failure entry of spec `i` (or the divergence entry for `None`) of controller `c`:
    /// `(k, n, probability, ci95)`.
    fn failure(&self, c: usize, i: Option<usize>) -> Option<(u64, u64, f64, Option<[f64; 2]>)> {
        let s = self.summary.controllers.get(c)?;
        match i {
            Some(i) => s
                .failures
                .get(i)
                .map(|f| (f.failures, f.instances, f.probability, f.ci95)),
            None => Some((
                s.diverged.count,
                s.diverged.instances,
                s.diverged.probability,
                s.diverged.ci95,
            )),
        }
    }
    fn rho(&self, c: usize, metric: &str, column: &str) -> Option<f64> {
        self.summary.controllers.get(c)?.rho(metric, column)
    }
    fn specs_on(&self, metric: &str) -> Vec<(usize, &Spec)> {
        self.mc
            .specs
            .iter()
            .enumerate()
            .filter(|(_, s)| s.metric == metric)
            .collect()
    }
    /// "PI k/n = p, SMC k/n = p" of spec `i`.
    fn failure_note(&self, i: usize) -> String {
        let parts: Vec<String> = (0..self.k())
            .filter_map(|c| {
                self.failure(c, Some(i))
                    .map(|(k, n, p, _)| format!("{} {k}/{n} = {}", self.label(c), sig(p)))
            })
            .collect();
        parts.join(", ")
    }
    /// The file name of comparison `j`'s paired figure of `metric`.
    fn paired_name(&self, j: usize, metric: &str) -> String {
        paired_name(&self.summary.comparisons, j, metric)
    }
}

/// `paired_<metric>` when there is one comparison, else `paired_<metric>_<b>_minus_<a>`.
fn paired_name(comparisons: &[Comparison], j: usize, metric: &str) -> String {
    if comparisons.len() == 1 {
        format!("paired_{metric}")
    } else {
        let c = &comparisons[j];
        format!("paired_{metric}_{}_minus_{}", c.b, c.a)
    }
}

// ---------------------------------------------------------------------------------------
// Figure builders
// ---------------------------------------------------------------------------------------

/// Freedman–Diaconis bins shared by the samples: `(lo, width, count)` over `[lo, hi]`.
pub(crate) fn shared_bins(samples: &[&[f64]], lo: f64, hi: f64) -> (f64, f64, usize) {
    let span = hi - lo;
    if span <= f64::EPSILON * hi.abs().max(lo.abs()).max(1e-300) {
        let d = if lo == 0.0 { 0.5 } else { 0.025 * lo.abs() };
        return (lo - d, 2.0 * d, 1);
    }
    let mut width = f64::INFINITY;
    for s in samples.iter().filter(|s| s.len() >= 4) {
        let mut sorted = s.to_vec();
        sorted.sort_unstable_by(f64::total_cmp);
        let iqr = stats::quantile_sorted(&sorted, 0.75) - stats::quantile_sorted(&sorted, 0.25);
        let w = 2.0 * iqr / (sorted.len() as f64).cbrt();
        if w > 0.0 {
            width = width.min(w);
        }
    }
    let count = if width.is_finite() {
        ((span / width).ceil() as usize).clamp(8, 80)
    } else {
        20
    };
    (lo, span / count as f64, count)
}

pub(crate) fn histogram(values: &[f64], (lo, width, count): (f64, f64, usize)) -> Vec<(f64, f64, f64)> {
    let mut counts = vec![0usize; count];
    for v in values {
        let i = ((v - lo) / width).floor();
        let i = if i.is_finite() { i.max(0.0) as usize } else { 0 };
        counts[i.min(count - 1)] += 1;
    }
    counts
        .iter()
        .enumerate()
        .map(|(i, k)| (lo + i as f64 * width, lo + (i + 1) as f64 * width, *k as f64))
        .collect()
}

/// The x-range of a distribution figure: the data, and the thresholds near enough to it
/// (within twice the data's span) not to squash it; the thresholds left out are returned.
fn with_thresholds(data: Option<(f64, f64)>, thresholds: &[f64]) -> ((f64, f64), Vec<f64>) {
    let Some((lo, hi)) = data else {
        return (padded(extent(thresholds.iter().copied())), Vec::new());
    };
    let reach = 2.0 * (hi - lo).max(0.05 * hi.abs().max(lo.abs())).max(1e-12);
    let (near, far): (Vec<f64>, Vec<f64>) = thresholds
        .iter()
        .partition(|t| **t >= lo - reach && **t <= hi + reach);
    let all = extent([lo, hi].into_iter().chain(near));
    (padded(all), far)
}

fn threshold_marks(ctx: &Ctx, metric: &str, keep: &dyn Fn(f64) -> bool) -> (Vec<Mark>, Vec<String>) {
    let mut marks = Vec::new();
    let mut notes = Vec::new();
    for (n, (i, s)) in ctx.specs_on(metric).into_iter().enumerate() {
        let Some((t, above)) = threshold(s) else {
            continue;
        };
        let color = SPEC_COLORS[n % SPEC_COLORS.len()];
        if keep(t) {
            marks.push(Mark::VLine {
                label: format!("spec “{}”: {} {t}", s.name, if above { ">" } else { "<" }),
                color,
                x: t,
                dashed: true,
                tag: format!("{}{t}", if above { ">" } else { "<" }),
            });
            notes.push(format!(
                "“{}” fails {} {t}{} (fails: {})",
                s.name,
                if above { "above" } else { "below" },
                with_unit(metric),
                ctx.failure_note(i)
            ));
        } else {
            notes.push(format!(
                "“{}” fails {} {t}{}, outside the plotted range (fails: {})",
                s.name,
                if above { "above" } else { "below" },
                with_unit(metric),
                ctx.failure_note(i)
            ));
        }
    }
    (marks, notes)
}

fn thresholds_sentence(notes: &[String]) -> String {
    if notes.is_empty() {
        " No failure specification is on this metric.".into()
    } else {
        format!(
            " Dashed vertical lines: failure thresholds — {}.",
            notes.join("; ")
        )
    }
}

fn diverged_sentence(ctx: &Ctx) -> String {
    let d: Vec<usize> = (0..ctx.k()).map(|c| ctx.diverged(c)).collect();
    if d.iter().all(|k| *k == 0) {
        " No run diverged.".into()
    } else {
        let parts: Vec<String> = d
            .iter()
            .enumerate()
            .map(|(c, k)| format!("{} {k}", ctx.label(c)))
            .collect();
        format!(
            " Diverged runs have no metrics and are left out: {} of {}.",
            parts.join(", "),
            ctx.n()
        )
    }
}

fn stats_sentence(ctx: &Ctx, metric: &str) -> String {
    let u = with_unit(metric);
    let parts: Vec<String> = (0..ctx.k())
        .filter_map(|c| {
            let s = ctx.metric_summary(c, metric)?;
            let p95 = s.quantiles.iter().find(|q| (q.p - 0.95).abs() < 1e-9);
            Some(format!(
                "{} mean {}{u}{}, p95 {}{u}",
                ctx.label(c),
                sig(s.mean),
                interval(Some(s.mean_ci95)),
                sig_opt(p95.map(|q| q.value))
            ))
        })
        .collect();
    if parts.is_empty() {
        String::new()
    } else {
        format!(" {}.", parts.join("; "))
    }
}

/// Every controller's finite values of metric `m`, their extent, and the x range that
/// shows them and the thresholds of the specs on that metric.
#[allow(clippy::type_complexity)]
fn metric_samples(ctx: &Ctx, metric: &str, m: usize) -> (Vec<Vec<f64>>, Option<(f64, f64)>, (f64, f64)) {
    let samples: Vec<Vec<f64>> = (0..ctx.k()).map(|c| ctx.finite(c, m)).collect();
    let data = extent(samples.iter().flatten().copied());
    let thresholds: Vec<f64> = ctx
        .specs_on(metric)
        .iter()
        .filter_map(|(_, s)| threshold(s).map(|t| t.0))
        .collect();
    let (x_range, _) = with_thresholds(data, &thresholds);
    (samples, data, x_range)
}

fn hist_figure(ctx: &Ctx, metric: &str, m: usize) -> McFigure {
    let (samples, data, x_range) = metric_samples(ctx, metric, m);
    let bins = match data {
        Some((lo, hi)) => {
            let refs: Vec<&[f64]> = samples.iter().map(Vec::as_slice).collect();
            shared_bins(&refs, lo, hi)
        }
        None => (x_range.0, x_range.1 - x_range.0, 1),
    };
    let mut marks = Vec::new();
    for (c, s) in samples.iter().enumerate() {
        marks.push(Mark::Bars {
            label: format!("{} (n = {})", ctx.label(c), s.len()),
            color: controller_color(c),
            bins: histogram(s, bins),
        });
    }
    let (lo, hi) = x_range;
    let (t_marks, notes) = threshold_marks(ctx, metric, &|t| t >= lo && t <= hi);
    marks.extend(t_marks);
    let top = marks
        .iter()
        .filter_map(|mk| match mk {
            Mark::Bars { bins, .. } => bins.iter().map(|b| b.2).reduce(f64::max),
            _ => None,
        })
        .fold(1.0, f64::max);
    let x_range = (lo.min(bins.0), hi.max(bins.0 + bins.1 * bins.2 as f64));
    McFigure {
        name: format!("hist_{metric}"),
        title: format!("Distribution of {metric}"),
        caption: format!(
            "Histogram of {} over the {} instances, {} on shared bins of width {}{}; the bars are semi-transparent so that overlaps show, with solid outlines.{}{}{}",
            axis_label(metric),
            ctx.n(),
            ctx.who(),
            sig(bins.1),
            with_unit(metric),
            stats_sentence(ctx, metric),
            diverged_sentence(ctx),
            thresholds_sentence(&notes)
        ),
        charts: vec![Chart {
            title: String::new(),
            x: Axis::linear(axis_label(metric), x_range),
            y: Axis::counts(
                format!("instances per bin (width {}{})", sig(bins.1), with_unit(metric)),
                (0.0, top * 1.08),
            ),
            marks,
        }],
        cols: 1,
        height: 560,
    }
}

/// The empirical CDF of `values` as a step line over `(x0, x1)`, as a fraction of `n`.
fn ecdf(values: &[f64], n: usize, (x0, x1): (f64, f64)) -> Vec<(f64, f64)> {
    let mut sorted = values.to_vec();
    sorted.sort_unstable_by(f64::total_cmp);
    let k = sorted.len();
    let n = n.max(1) as f64;
    let mut pts = vec![(x0, 0.0)];
    // Above MAX_ECDF_STEPS values, steps at evenly spaced order statistics.
    let idx: Vec<usize> = if k <= MAX_ECDF_STEPS {
        (0..k).collect()
    } else {
        (0..MAX_ECDF_STEPS)
            .map(|j| ((j as f64 + 1.0) * k as f64 / MAX_ECDF_STEPS as f64).ceil() as usize - 1)
            .collect()
    };
    let mut prev = 0.0;
    for i in idx {
        let x = sorted[i];
        let y = (i + 1) as f64 / n;
        pts.push((x, prev));
        pts.push((x, y));
        prev = y;
    }
    pts.push((x1, prev));
    pts
}

fn ecdf_figure(ctx: &Ctx, metric: &str, m: usize) -> McFigure {
    let (samples, _, x_range) = metric_samples(ctx, metric, m);
    let mut marks: Vec<Mark> = samples
        .iter()
        .enumerate()
        .map(|(c, s)| Mark::Line {
            label: format!("{} (n = {})", ctx.label(c), s.len()),
            color: controller_color(c),
            points: ecdf(s, ctx.n(), x_range),
            dashed: false,
            width: 2,
        })
        .collect();
    let (t_marks, notes) = threshold_marks(ctx, metric, &|t| t >= x_range.0 && t <= x_range.1);
    marks.extend(t_marks);
    McFigure {
        name: format!("ecdf_{metric}"),
        title: format!("Empirical distribution function of {metric}"),
        caption: format!(
            "Empirical cumulative distribution of {} under {}: the fraction of all {} instances whose value is at most x. A diverged run never reaches any x, so its controller's curve ends below 1 by the divergence fraction. Read a spec off the curves: the fraction above a threshold is 1 minus the curve there.{}{}{}",
            axis_label(metric),
            ctx.who(),
            ctx.n(),
            stats_sentence(ctx, metric),
            diverged_sentence(ctx),
            thresholds_sentence(&notes)
        ),
        charts: vec![Chart {
            title: String::new(),
            x: Axis::linear(axis_label(metric), x_range),
            y: Axis::linear(
                format!("cumulative fraction of the {} instances", ctx.n()),
                (-0.02, 1.04),
            ),
            marks,
        }],
        cols: 1,
        height: 560,
    }
}

/// Wins of comparison `cmp` on metric `m` (`b` below `a`), pairs with both values
/// finite, and the win rate's 95 % interval: summary.json's for its metric, else
/// counted from the rows.
fn win_rate(ctx: &Ctx, cmp: &Comparison, metric: &str, m: usize) -> (u64, u64, Option<[f64; 2]>) {
    let w = &cmp.b_win_rate;
    if w.metric == metric {
        return (w.wins, w.instances, w.ci95);
    }
    let (Some(a), Some(b)) = (ctx.index(&cmp.a), ctx.index(&cmp.b)) else {
        return (0, 0, None);
    };
    let pairs: Vec<&Row> = ctx
        .rows
        .iter()
        .filter(|r| r.metric(a, m).is_finite() && r.metric(b, m).is_finite())
        .collect();
    let k = pairs.iter().filter(|r| r.metric(b, m) < r.metric(a, m)).count() as u64;
    let n = pairs.len() as u64;
    (k, n, stats::clopper_pearson(k, n, 0.95))
}

fn win_sentence(k: u64, n: u64, ci: Option<[f64; 2]>) -> String {
    if n == 0 {
        return "no instance where both runs finished".into();
    }
    format!(
        "{k} of {n} = {}{}",
        sig(k as f64 / n as f64),
        ci.map_or_else(String::new, |[a, b]| format!(
            " (95 % Clopper–Pearson interval [{}, {}])",
            sig(a),
            sig(b)
        ))
    )
}

/// The paired difference `b − a` of comparison `j` on `metric`.
fn paired_figure(ctx: &Ctx, j: usize, metric: &str, m: usize) -> McFigure {
    let cmp = &ctx.summary.comparisons[j];
    let (la, lb) = ctx.comparison_label(cmp);
    let d: Vec<f64> = match (ctx.index(&cmp.a), ctx.index(&cmp.b)) {
        (Some(a), Some(b)) => ctx
            .rows
            .iter()
            .map(|r| r.metric(b, m) - r.metric(a, m))
            .filter(|v| v.is_finite())
            .collect(),
        _ => Vec::new(),
    };
    let data = extent(d.iter().copied().chain([0.0]));
    let bins = match extent(d.iter().copied()) {
        Some((lo, hi)) => shared_bins(&[&d], lo, hi),
        None => (-0.5, 1.0, 1),
    };
    let x_range = padded(data.map(|(lo, hi)| (lo.min(bins.0), hi.max(bins.0 + bins.1 * bins.2 as f64))));
    let bars = histogram(&d, bins);
    let top = bars.iter().map(|b| b.2).fold(1.0, f64::max) * 1.08;
    let s = cmp.difference(metric);
    let mean = s.map_or(f64::NAN, |s| s.mean);
    let (k, n, ci) = win_rate(ctx, cmp, metric, m);
    let u = with_unit(metric);
    let marks = vec![
        Mark::Bars {
            label: format!("{lb} − {la} (n = {})", d.len()),
            color: DIFF_COLOR,
            bins: bars,
        },
        Mark::VLine {
            label: "no difference".into(),
            color: RGBColor(0, 0, 0),
            x: 0.0,
            dashed: false,
            tag: "0".into(),
        },
        Mark::VLine {
            label: format!("mean {}{u}", sig(mean)),
            color: DIFF_COLOR,
            x: mean,
            dashed: true,
            tag: "mean".into(),
        },
    ];
    let mean_text = s.map_or_else(String::new, |s| {
        format!(
            " Mean difference {}{u} (95 % t interval{}), median {}{u}.",
            sig(s.mean),
            interval(Some(s.mean_ci95)),
            sig_opt(
                s.quantiles
                    .iter()
                    .find(|q| (q.p - 0.5).abs() < 1e-9)
                    .map(|q| q.value)
            )
        )
    });
    McFigure {
        name: ctx.paired_name(j, metric),
        title: format!("Paired difference {lb} − {la} of {metric}"),
        caption: format!(
            "Histogram of the paired difference {lb} − {la} of {} over the {} instances where both runs finished: each sampled platform runs under every controller, so the difference is free of the platform-to-platform spread. Solid black line at 0 (no difference); left of it {lb} did better. Dashed: the mean difference.{mean_text} {lb} win rate ({lb} below {la}): {}.",
            axis_label(metric),
            d.len(),
            win_sentence(k, n, ci)
        ),
        charts: vec![Chart {
            title: String::new(),
            x: Axis::linear(format!("{lb} − {la} difference of {}", axis_label(metric)), x_range),
            y: Axis::counts(
                format!("instances per bin (width {}{u})", sig(bins.1)),
                (0.0, top),
            ),
            marks,
        }],
        cols: 1,
        height: 560,
    }
}

/// Every `step`-th row (at most `MAX_DOTS`) as `(x, y)` with both finite.
fn dots(rows: &[Row], x: impl Fn(&Row) -> f64, y: impl Fn(&Row) -> f64) -> Vec<(f64, f64)> {
    let step = rows.len().div_ceil(MAX_DOTS).max(1);
    rows.iter()
        .step_by(step)
        .map(|r| (x(r), y(r)))
        .filter(|(a, b)| a.is_finite() && b.is_finite() && *b > 0.0)
        .collect()
}

fn scatter_figure(ctx: &Ctx, p: &Uncertain, first_col: usize, m: usize) -> McFigure {
    let cols = p.columns();
    // a panel per leg (or mirror pair) for a parameter drawn per leg (or pair)
    let per_leg = cols.len() > 1;
    let y_data = extent(
        ctx.rows
            .iter()
            .flat_map(|r| r.runs.iter().map(move |run| run.metrics[m]))
            .filter(|v| *v > 0.0),
    );
    let y_log = y_data.is_some_and(|(lo, hi)| hi / lo > 3.0);
    let y_axis = if y_log {
        Axis::log(
            format!("{ERROR_METRIC} ({}, log scale)", unit(ERROR_METRIC)),
            log_range(y_data),
        )
    } else {
        Axis::linear(axis_label(ERROR_METRIC), padded(y_data))
    };
    let mut charts = Vec::new();
    let mut rhos = Vec::new();
    for (j, col) in cols.iter().enumerate() {
        let d = first_col + j;
        let x_data = extent(ctx.rows.iter().map(|r| r.values[d]));
        let marks = (0..ctx.k())
            .map(|c| Mark::Dots {
                label: ctx.label(c).into(),
                color: controller_color(c),
                points: dots(ctx.rows, |r| r.values[d], |r| r.metric(c, m)),
                radius: if per_leg { 2 } else { 3 },
            })
            .collect();
        let rho = (0..ctx.k())
            .map(|c| format!("{} {}", ctx.label(c), signed(ctx.rho(c, ERROR_METRIC, col))))
            .collect::<Vec<_>>()
            .join(", ");
        let title = if per_leg {
            format!("{}: ρ {rho}", p.legs.label(j))
        } else {
            format!("ρ {rho}")
        };
        rhos.push(format!("{col} {rho}"));
        charts.push(Chart {
            title,
            x: Axis::linear(axis_label(col), padded(x_data)),
            y: y_axis.clone(),
            marks,
        });
    }
    let step = ctx.rows.len().div_ceil(MAX_DOTS).max(1);
    let thinned = if step > 1 {
        format!(" Every {step}th instance is drawn (at most {MAX_DOTS} per controller and panel).")
    } else {
        String::new()
    };
    McFigure {
        name: format!("scatter_{}", slug(&p.name)),
        title: format!("{ERROR_METRIC} against {}", p.name),
        caption: format!(
            "{} of each instance against its sampled {} ({}){}, {}{}. Spearman rank correlation ρ over the instances whose run finished (from summary.json): {}. ρ near 0 means no monotone influence of this parameter; near ±1, a strong one.{thinned}{}",
            axis_label(ERROR_METRIC),
            p.name,
            distribution_words(p),
            match p.legs {
                Legs::PerLeg => ", one value per leg: one panel per leg (legs 1–6), the y-axes shared",
                Legs::PerPair => ", one value per mirror pair (legs 1 and 6, 2 and 5, 3 and 4): one panel per pair, the y-axes shared",
                Legs::Shared => ", one value shared by all six legs",
            },
            ctx.who(),
            if y_log { "; log y-axis, so that both controllers' spreads show" } else { "" },
            rhos.join("; "),
            diverged_sentence(ctx)
        ),
        charts,
        cols: if per_leg { 3 } else { 1 },
        // two rows of panels for six legs, one for three pairs
        height: if cols.len() > 3 { 760 } else { 560 },
    }
}

/// About 60 log-spaced instance counts from 2 to `n`, and [`stats::checkpoints`].
fn fine_checkpoints(n: usize) -> Vec<usize> {
    let mut c = stats::checkpoints(n);
    if n >= 2 {
        let steps = 60;
        let ln = (n as f64).ln();
        for i in 0..=steps {
            let v = ((ln - 2f64.ln()) * i as f64 / steps as f64 + 2f64.ln())
                .exp()
                .round() as usize;
            c.push(v.clamp(2, n));
        }
    }
    c.sort_unstable();
    c.dedup();
    c
}

fn convergence_figure(ctx: &Ctx, m: usize) -> McFigure {
    let u = with_unit(ERROR_METRIC);
    let mut charts = Vec::new();
    let mut notes = Vec::new();
    let n_max = ctx.n().max(2) as f64;
    let target = ctx
        .mc
        .target
        .as_ref()
        .filter(|t| t.metric == ERROR_METRIC)
        .and_then(|t| {
            Some((
                t,
                crate::analysis::montecarlo::target_index(ctx.study, &t.controller)?,
            ))
        });
    for c in 0..ctx.k() {
        let label = ctx.label(c).to_string();
        let color = controller_color(c);
        let ys = ctx.finite(c, m);
        let pts = stats::convergence(&ys, &fine_checkpoints(ys.len()));
        let band: Vec<(f64, f64, f64)> = pts
            .iter()
            .map(|p| (p.n as f64, p.mean - p.ci_half_width, p.mean + p.ci_half_width))
            .collect();
        let mean_line: Vec<(f64, f64)> = pts.iter().map(|p| (p.n as f64, p.mean)).collect();
        let x_range = (pts.first().map_or(1.0, |p| p.n as f64).min(n_max / 2.0), n_max);
        let mut marks = vec![
            Mark::Band {
                label: format!("{label} 95 % interval"),
                color,
                points: band.clone(),
            },
            Mark::Line {
                label: format!("{label} running mean"),
                color,
                points: mean_line,
                dashed: false,
                width: 2,
            },
        ];
        if let Some(last) = pts.last() {
            marks.push(hline(
                format!("{label} mean at N = {}", last.n),
                GREY,
                last.mean,
                x_range,
            ));
            notes.push(format!(
                "{label} {} ± {}{u} at N = {}",
                sig(last.mean),
                sig(last.ci_half_width),
                last.n
            ));
        }
        if let Some((t, _)) = target.filter(|(_, tc)| *tc == c) {
            if let Some(last) = pts.last() {
                let goal = t
                    .ci_half_width
                    .unwrap_or_else(|| t.relative_ci_half_width.unwrap_or(0.0) * last.mean.abs());
                marks.push(hline(
                    "target half-width",
                    RGBColor(0, 0, 0),
                    last.mean + goal,
                    x_range,
                ));
                marks.push(hline("", RGBColor(0, 0, 0), last.mean - goal, x_range));
                notes.push(format!(
                    "early-stopping target on {label}: half-width ≤ {}{u} (dotted black around the final mean)",
                    sig(goal)
                ));
            }
        }
        // Early running means of a few instances swing widely: the y-range covers the
        // means and the band from N = 10 on (or the last few points when fewer).
        let from = pts
            .iter()
            .position(|p| p.n >= 10)
            .unwrap_or(0)
            .min(pts.len().saturating_sub(3));
        let y = extent(band[from.min(band.len())..].iter().flat_map(|b| [b.1, b.2]));
        charts.push(Chart {
            title: label.clone(),
            x: Axis::log("instances N (log scale)", x_range),
            y: Axis::linear(format!("running mean of {}", axis_label(ERROR_METRIC)), padded(y)),
            marks,
        });
    }
    McFigure {
        name: "convergence".into(),
        title: format!("Convergence of the mean of {ERROR_METRIC}"),
        caption: format!(
            "Running mean of {} over the first N instances (log x-axis), with its 95 % Student-t half-width shaded; one panel per controller, from the top {}, each with its own y-range, which covers the band from N = 10 on (earlier points may leave it). Dashed grey: the mean over all instances; {}. The band treats the instances as independent; for a Latin hypercube sample it is conservative for the full N (Owen 1997: the variance of the LHS mean is at most N/(N − 1) times that of independent sampling), and the first N < n points of a Latin hypercube of n are not themselves stratified.{}",
            axis_label(ERROR_METRIC),
            and_list(&ctx.labels),
            notes.join("; "),
            diverged_sentence(ctx)
        ),
        charts,
        cols: 1,
        height: (380 * ctx.k() as u32).max(760),
    }
}

/// `name = v unit` for the sampled values of instance `row`, per-leg values as lists.
fn sampled_values(ctx: &Ctx, row: &Row) -> String {
    let mut d = 0;
    let mut parts = Vec::new();
    for p in &ctx.mc.params {
        let k = p.columns().len();
        let vals: Vec<String> = row.values[d..d + k].iter().map(|v| sig(*v)).collect();
        d += k;
        let u = with_unit(&p.name);
        match p.legs {
            Legs::Shared => parts.push(format!("{} = {}{u}", p.name, vals[0])),
            Legs::PerLeg => parts.push(format!("{} (legs 1–6) = [{}]{u}", p.name, vals.join(", "))),
            Legs::PerPair => parts.push(format!(
                "{} (legs 1 and 6, 2 and 5, 3 and 4) = [{}]{u}",
                p.name,
                vals.join(", ")
            )),
        }
    }
    parts.join("; ")
}

fn trace_note(trace: &Trace) -> String {
    let n = trace.steps.len();
    let dt = if n >= 2 {
        trace.steps[1].t_s - trace.steps[0].t_s
    } else {
        0.0
    };
    let rate = if dt > 0.0 {
        format!(" ({} Hz)", short(1.0 / dt))
    } else {
        String::new()
    };
    if n > MAX_POINTS {
        format!(
            "{n} recorded steps{rate}, drawn as a min/max envelope of at most {MAX_POINTS} points per line"
        )
    } else {
        format!("{n} recorded steps{rate}")
    }
}

fn worst_figure(ctx: &Ctx, c: usize, index: u64, trace: &Trace) -> McFigure {
    let color = controller_color(c);
    let label = ctx.label(c);
    let of = |f: &dyn Fn(&crate::kernel::TraceStep) -> f64| -> Vec<(f64, f64)> {
        trace.steps.iter().map(|s| (s.t_s, f(s))).collect()
    };
    let t_range = padded(extent(trace.steps.iter().map(|s| s.t_s))).0;
    let t_range = (
        t_range.max(trace.steps.first().map_or(0.0, |s| s.t_s)),
        trace.steps.last().map_or(1.0, |s| s.t_s),
    );
    let t_range = if t_range.1 > t_range.0 {
        t_range
    } else {
        padded(Some(t_range))
    };
    let acc = of(&|s| s.abs_error_sum_mm);
    let legs: Vec<Mark> = (0..6)
        .map(|i| {
            line(
                format!("leg {} e (bottom)", i + 1),
                LEG_COLORS[i],
                of(&|s| s.e_mm[i]),
            )
        })
        .collect();
    let acc_y = padded(extent(acc.iter().map(|p| p.1).chain([0.0])));
    let leg_y = padded(extent(trace.steps.iter().flat_map(|s| s.e_mm)));
    let value = ctx.summary.controllers[c]
        .worst_instance
        .as_ref()
        .map(|w| w.mean_abs_error_sum_mm);
    let row = ctx.rows.iter().find(|r| r.index == index);
    let values = row.map_or_else(
        || " Its sampled values are not among the rows.".to_string(),
        |r| format!(" Its sampled values: {}.", sampled_values(ctx, r)),
    );
    let name = format!("worst_{}", ctx.study.controllers[c].name);
    McFigure {
        title: format!("Worst instance under {label}: #{index}"),
        caption: format!(
            "Instance #{index}, the one with the largest {} under {label} ({}{}), replayed as the batch ran it (the same sampled platform and noise stream, the CPU backend's f32 kernel) and recorded at {}. Top: the accumulated absolute leg error Σ_i |l_i − l_d,i| over the six legs (mm); bottom: the six leg errors e = l − l_d (mm); both against time (s).{values}",
            ERROR_METRIC,
            sig_opt(value),
            with_unit(ERROR_METRIC),
            trace_note(trace)
        ),
        charts: vec![
            Chart {
                title: "accumulated absolute error".into(),
                x: Axis::linear("time t (s)", t_range),
                y: Axis::linear("Σ |l − l_d| over six legs (mm)", acc_y),
                marks: vec![line(format!("{label} Σ |l − l_d| (top)"), color, acc)],
            },
            Chart {
                title: "leg errors".into(),
                x: Axis::linear("time t (s)", t_range),
                y: Axis::linear("leg error e = l − l_d (mm)", leg_y),
                marks: legs,
            },
        ],
        cols: 1,
        height: 760,
        name,
    }
}

fn failures_figure(ctx: &Ctx) -> McFigure {
    let mut names: Vec<String> = ctx.mc.specs.iter().map(|s| s.name.clone()).collect();
    names.push("diverged".into());
    let n_cat = names.len();
    let mut marks = Vec::new();
    let mut zero_notes: Vec<String> = Vec::new();
    // each category's controllers side by side, the first at the top
    let k = ctx.k();
    let span = 0.16 * 2.0_f64.max(k as f64);
    let span = span.min(0.7);
    let offset = |c: usize| {
        if k <= 1 {
            0.0
        } else {
            span / 2.0 - c as f64 * span / (k - 1) as f64
        }
    };
    for c in 0..k {
        let mut items = Vec::new();
        for i in 0..n_cat {
            let spec = (i < ctx.mc.specs.len()).then_some(i);
            let Some((k, n, p, ci)) = ctx.failure(c, spec) else {
                continue;
            };
            let [lo, hi] = ci.unwrap_or([0.0, 1.0]);
            let note = if k == 0 {
                let z = format!("0 of {n} gives [0, {}]", sig(hi));
                if !zero_notes.contains(&z) {
                    zero_notes.push(z);
                }
                format!("0/{n}, p ≤ {}", sig(hi))
            } else {
                format!("{k}/{n}")
            };
            // The first category at the top, the controllers in the study's order.
            let y = (n_cat - 1 - i) as f64 + offset(c);
            items.push(Interval {
                y,
                lo,
                hi,
                value: p,
                note,
            });
        }
        marks.push(Mark::Intervals {
            label: format!("{} k/n with 95 % CI", ctx.label(c)),
            color: controller_color(c),
            items,
        });
    }
    let top = marks
        .iter()
        .flat_map(|m| match m {
            Mark::Intervals { items, .. } => items.iter().map(|it| it.hi).collect(),
            _ => Vec::new(),
        })
        .fold(0.0, f64::max);
    let x_hi = (top * 1.3).clamp(0.05, 1.0);
    let specs: Vec<String> = ctx
        .mc
        .specs
        .iter()
        .map(|s| format!("“{}”: {}", s.name, criterion(s)))
        .collect();
    McFigure {
        name: "failures".into(),
        title: "Failure probabilities".into(),
        caption: format!(
            "Probability that an instance fails each specification ({}), and that its run diverges, under {} (from the top of each group down): the dot is the observed fraction k/n (labelled), the bar its exact 95 % Clopper–Pearson interval. A diverged run fails every spec. With no failure the dot sits at 0 and the bar runs from 0 to the upper bound, the largest failure probability the data do not rule out at 95 % ({}). The x-axis is linear from 0.",
            specs.join("; "),
            ctx.who(),
            if zero_notes.is_empty() {
                "no spec has zero failures here".to_string()
            } else {
                zero_notes.join("; ")
            }
        ),
        charts: vec![Chart {
            title: String::new(),
            x: Axis::linear("failure probability (fraction of instances)", (0.0, x_hi)),
            y: Axis {
                label: "failure criterion".into(),
                lo: -0.6,
                hi: n_cat as f64 - 0.4,
                scale: Scale::Categories(names),
            },
            marks,
        }],
        cols: 1,
        height: (220 + 45 * k.max(2) as u32 * n_cat as u32).clamp(420, 900),
    }
}

/// The file name of the worst-instance figure of spec `i` under controller `c`.
fn spec_worst_name(ctx: &Ctx, i: usize, c: usize) -> String {
    format!("spec{}_worst_{}", i + 1, ctx.study.controllers[c].name)
}

fn has_surface(law: crate::model::controller::Law) -> bool {
    !matches!(law, crate::model::controller::Law::Pi)
}

/// The time range of a series, from its first to its last sample.
fn time_range(t: &[f64]) -> (f64, f64) {
    match (t.first(), t.last()) {
        (Some(a), Some(b)) if b > a => (*a, *b),
        _ => padded(extent(t.iter().copied())),
    }
}

fn spec_worst_figure(ctx: &Ctx, w: &SpecWorst) -> McFigure {
    let spec = &ctx.mc.specs[w.spec];
    let c = w.controller;
    let label = ctx.label(c).to_string();
    let law = ctx.study.controllers[c].law;
    let sr = &w.series;
    let t_range = time_range(&sr.t_s);
    // one legend entry per leg colour, on the first chart
    let per_leg = |f: &dyn Fn(usize, usize) -> f64, legend: bool| -> Vec<Mark> {
        (0..6)
            .map(|i| {
                line(
                    if legend {
                        format!("leg {}", i + 1)
                    } else {
                        String::new()
                    },
                    LEG_COLORS[i],
                    sr.t_s.iter().enumerate().map(|(k, t)| (*t, f(k, i))).collect(),
                )
            })
            .collect()
    };
    let duty = per_leg(&|k, i| sr.duty[k][i], true);
    let duty_y = padded(extent(sr.duty.iter().flatten().copied().chain([0.0])));
    let mut charts = vec![Chart {
        title: "duty".into(),
        x: Axis::linear("time t (s)", t_range),
        y: Axis::linear("duty d (fraction of full duty)", duty_y),
        marks: duty,
    }];
    if has_surface(law) {
        let s_y = padded(extent(sr.s_mm_s.iter().flatten().copied()));
        charts.push(Chart {
            title: "sliding variable".into(),
            x: Axis::linear("time t (s)", t_range),
            y: Axis::linear("sliding variable s (mm/s)", s_y),
            marks: per_leg(&|k, i| sr.s_mm_s[k][i], false),
        });
    }
    let tol = ctx.study.focus_tol_mm;
    let z_y = padded(extent(sr.z_error_mm.iter().map(|p| p.1).chain([tol, -tol])));
    charts.push(Chart {
        title: "platform height error".into(),
        x: Axis::linear("time t (s)", t_range),
        y: Axis::linear("z error z − z_d (mm)", z_y),
        marks: vec![
            line(
                format!("{label} z − z_d"),
                controller_color(c),
                sr.z_error_mm.clone(),
            ),
            hline(format!("focus band ±{} mm", short(tol)), GREY, tol, t_range),
            hline("", GREY, -tol, t_range),
        ],
    });
    let row = ctx.rows.iter().find(|r| r.index == w.instance);
    let values = row.map_or_else(String::new, |r| {
        format!(" Its sampled values: {}.", sampled_values(ctx, r))
    });
    let fails = if spec.fails(w.value) { "fails" } else { "passes" };
    let frames_missing = if sr.z_error_mm.len() * ctx.study.log_every + ctx.study.log_every < sr.t_s.len() {
        " (frames where forward kinematics did not converge are left out)"
    } else {
        ""
    };
    let n = ctx
        .rows
        .iter()
        .filter(|r| r.metric(c, metric_index(&spec.metric).unwrap_or(0)).is_finite())
        .count();
    McFigure {
        name: spec_worst_name(ctx, w.spec, c),
        title: format!("Worst instance for “{}” under {label}: #{}", spec.name, w.instance),
        caption: format!(
            "Instance #{}, the one furthest on the failing side of “{}” ({}) under {label} of the {n} whose run finished: {} = {}{}, so it {fails} the spec. Replayed as the batch ran it (the same sampled platform and noise stream, the CPU backend's f32 kernel: `hexrobust trace --instance {}` writes the same run). From the top: each leg's duty (fraction of full duty){} at every 1 kHz control step ({}), and the platform's height error z − z_d (mm) at the 50 Hz frames{frames_missing} against the ±{} mm focus band (dashed grey); all against time (s).{values}",
            w.instance,
            spec.name,
            criterion(spec),
            spec.metric,
            sig(w.value),
            with_unit(&spec.metric),
            w.instance,
            if has_surface(law) { " and its sliding variable s (mm/s)" } else { "" },
            if sr.t_s.len() > MAX_POINTS {
                format!("{} steps, drawn as a min/max envelope of at most {MAX_POINTS} points per line", sr.t_s.len())
            } else {
                format!("{} steps", sr.t_s.len())
            },
            short(tol),
        ),
        height: 300 * charts.len() as u32 + 100,
        charts,
        cols: 1,
    }
}

fn bands_figure(ctx: &Ctx, bands: &[Bands]) -> McFigure {
    let tol = ctx.study.focus_tol_mm;
    let t_all: Vec<f64> = bands.iter().flat_map(|b| b.t_s.iter().copied()).collect();
    let t_range = time_range(&t_all);
    let mut leg_marks = Vec::new();
    let mut z_marks = Vec::new();
    let mut covers = Vec::new();
    for b in bands {
        let c = b.controller;
        let label = ctx.label(c).to_string();
        let color = controller_color(c);
        let band = |v: &[[f64; 3]]| -> Vec<(f64, f64, f64)> {
            b.t_s
                .iter()
                .zip(v)
                .filter(|(_, q)| q[0].is_finite() && q[2].is_finite())
                .map(|(t, q)| (*t, q[0], q[2]))
                .collect()
        };
        let mid = |v: &[[f64; 3]]| -> Vec<(f64, f64)> {
            b.t_s
                .iter()
                .zip(v)
                .filter(|(_, q)| q[1].is_finite())
                .map(|(t, q)| (*t, q[1]))
                .collect()
        };
        leg_marks.push(Mark::Band {
            label: format!("{label} p5–p95"),
            color,
            points: band(&b.leg_error_mm),
        });
        leg_marks.push(line(format!("{label} median"), color, mid(&b.leg_error_mm)));
        z_marks.push(Mark::Band {
            label: format!("{label} p5–p95"),
            color,
            points: band(&b.z_error_mm),
        });
        z_marks.push(line(format!("{label} median"), color, mid(&b.z_error_mm)));
        let mut cover = format!("{label}: {} instances", b.instances.len());
        if let (Some(a), Some(z)) = (b.instances.first(), b.instances.last()) {
            cover += &format!(" (#{a}–#{z})");
        }
        if b.diverged > 0 {
            cover += &format!(", {} diverged left out", b.diverged);
        }
        if b.fk_missing > 0 {
            cover += &format!(
                ", {} frame values without a converged pose left out of the z band",
                b.fk_missing
            );
        }
        covers.push(cover);
    }
    z_marks.push(hline(
        format!("focus band ±{} mm", short(tol)),
        GREY,
        tol,
        t_range,
    ));
    z_marks.push(hline("", GREY, -tol, t_range));
    let y_of = |v: &dyn Fn(&Bands) -> Vec<f64>, extra: &[f64]| {
        padded(extent(
            bands
                .iter()
                .flat_map(v)
                .filter(|x| x.is_finite())
                .chain(extra.iter().copied()),
        ))
    };
    let leg_y = y_of(
        &|b| b.leg_error_mm.iter().flat_map(|q| [q[0], q[2]]).collect(),
        &[0.0],
    );
    let z_y = y_of(
        &|b| b.z_error_mm.iter().flat_map(|q| [q[0], q[2]]).collect(),
        &[tol, -tol],
    );
    let shown = bands
        .iter()
        .map(|b| b.instances.len() + b.diverged)
        .max()
        .unwrap_or(0);
    McFigure {
        name: "bands".into(),
        title: "The ensemble over time: leg error and z error".into(),
        caption: format!(
            "Frame by frame (50 Hz), the 5th to 95th percentile (shaded) and the median (line) across the first {shown} of the {} instances, replayed as the batch ran them (the CPU backend's f32 kernel), under {}. Top: the largest leg error max_i |l_i − l_d,i| over the six legs (mm); bottom: the platform's height error z − z_d (mm) against the ±{} mm focus band (dashed grey); both against time (s). The bands cover {}. Percentiles of a sample of this size are rough at the tails (the p5 and p95 of 64 values are their 4th and 61st order statistics).",
            ctx.n(),
            ctx.who(),
            short(tol),
            covers.join("; ")
        ),
        charts: vec![
            Chart {
                title: "largest leg error".into(),
                x: Axis::linear("time t (s)", t_range),
                y: Axis::linear("max over legs |l − l_d| (mm)", leg_y),
                marks: leg_marks,
            },
            Chart {
                title: "platform height error".into(),
                x: Axis::linear("time t (s)", t_range),
                y: Axis::linear("z error z − z_d (mm)", z_y),
                marks: z_marks,
            },
        ],
        cols: 1,
        height: 760,
    }
}

/// The instances replayed for the report beyond each controller's worst: each spec's
/// worst instance under each controller, and the ensemble bands.
#[derive(Clone, Debug, Default)]
pub struct Replayed {
    pub spec_worst: Vec<SpecWorst>,
    pub bands: Vec<Bands>,
}

impl Replayed {
    /// Replays what the report draws from the run's `rows`
    /// ([`crate::analysis::replay::spec_worst`], [`crate::analysis::replay::ensemble_bands`]
    /// over the first [`BAND_INSTANCES`] rows).
    pub fn of(
        study: &Study,
        mc: &MonteCarlo,
        setpoints: &crate::model::trajectory::Setpoints,
        rows: &[Row],
    ) -> Result<Replayed, ReportError> {
        Ok(Replayed {
            spec_worst: crate::analysis::replay::spec_worst(study, mc, rows, setpoints)?,
            bands: crate::analysis::replay::ensemble_bands(study, mc, rows, setpoints, BAND_INSTANCES)?,
        })
    }
}

/// Every figure, in page order.
fn build(ctx: &Ctx, worst: &[WorstTrace], replayed: &Replayed) -> Vec<McFigure> {
    let mut figs = vec![failures_figure(ctx)];
    for metric in HEADLINE {
        let Some(m) = metric_index(metric) else {
            continue;
        };
        figs.push(hist_figure(ctx, metric, m));
        figs.push(ecdf_figure(ctx, metric, m));
    }
    for j in 0..ctx.summary.comparisons.len() {
        for metric in PAIRED {
            if let Some(m) = metric_index(metric) {
                figs.push(paired_figure(ctx, j, metric, m));
            }
        }
    }
    if let Some(m) = metric_index(ERROR_METRIC) {
        figs.push(convergence_figure(ctx, m));
        let mut d = 0;
        for p in &ctx.mc.params {
            figs.push(scatter_figure(ctx, p, d, m));
            d += p.columns().len();
        }
    }
    for c in 0..ctx.k() {
        if let Some(w) = worst.iter().find(|w| w.controller == c) {
            figs.push(worst_figure(ctx, c, w.instance, &w.trace));
        }
    }
    for w in &replayed.spec_worst {
        figs.push(spec_worst_figure(ctx, w));
    }
    if replayed.bands.iter().any(|b| !b.t_s.is_empty()) {
        figs.push(bands_figure(ctx, &replayed.bands));
    }
    figs.extend(super::margins::figures(
        ctx.study,
        &ctx.summary.classical_margins.nominal,
    ));
    figs
}

/// The file names (without extension) of the figures [`write`] draws for `study`
/// and its `summary`, in page order; each `worst_<name>` is drawn only for the traces
/// given.
pub fn figure_names(study: &Study, mc: &MonteCarlo, summary: &McSummary) -> Vec<String> {
    let mut names = vec!["failures".to_string()];
    for m in HEADLINE {
        names.push(format!("hist_{m}"));
        names.push(format!("ecdf_{m}"));
    }
    for j in 0..summary.comparisons.len() {
        names.extend(PAIRED.iter().map(|m| paired_name(&summary.comparisons, j, m)));
    }
    names.push("convergence".into());
    names.extend(mc.params.iter().map(|p| format!("scatter_{}", slug(&p.name))));
    names.extend(study.controllers.iter().map(|c| format!("worst_{}", c.name)));
    names.extend(super::margins::figure_names(study));
    names
}

/// The file names of the figures [`write_with`] adds for `replayed`, in page order:
/// `spec<i>_worst_<name>` for spec i (from 1) under each controller, then `bands`.
pub fn replayed_figure_names(study: &Study, replayed: &Replayed) -> Vec<String> {
    let mut names: Vec<String> = replayed
        .spec_worst
        .iter()
        .map(|w| {
            format!(
                "spec{}_worst_{}",
                w.spec + 1,
                study.controllers[w.controller].name
            )
        })
        .collect();
    if replayed.bands.iter().any(|b| !b.t_s.is_empty()) {
        names.push("bands".into());
    }
    names
}

// ---------------------------------------------------------------------------------------
// The page
// ---------------------------------------------------------------------------------------

fn td(s: &str) -> String {
    format!("<td>{}</td>", esc(s))
}

fn td_num(s: &str) -> String {
    format!("<td class=\"num\">{}</td>", esc(s))
}

/// A value that may wrap (a list, a sentence): not kept on one line as a number is.
fn td_value(s: &str) -> String {
    format!("<td class=\"value\">{}</td>", esc(s))
}

fn td_key(s: &str) -> String {
    format!("<td class=\"key\">{}</td>", esc(s))
}

fn header(cells: &[&str]) -> String {
    let mut h = String::from("<tr>");
    for c in cells {
        let _ = write!(h, "<th>{}</th>", esc(c));
    }
    h.push_str("</tr>\n");
    h
}

/// A distribution's word description with the units of its parameter.
pub(crate) fn distribution_words(p: &Uncertain) -> String {
    let u = with_unit(&p.name);
    match p.distribution {
        Distribution::Uniform { lo, hi } => match p.raw.percent {
            Some(pc) => format!(
                "uniform, nominal {}{u} ± {pc} % ({} to {}{u})",
                short(p.nominal),
                short(lo),
                short(hi)
            ),
            None => format!("uniform on [{}, {}]{u}", short(lo), short(hi)),
        },
        Distribution::Normal { mean, sd, truncate } => {
            let t = truncate.map_or_else(String::new, |[a, b]| {
                format!(", truncated to [{}, {}]{u}", short(a), short(b))
            });
            format!(
                "normal, mean {}{u}, standard deviation {}{u}{t}",
                short(mean),
                short(sd)
            )
        }
        Distribution::LogUniform { lo, hi } => {
            format!(
                "log-uniform on [{}, {}]{u} (uniform in the logarithm)",
                short(lo),
                short(hi)
            )
        }
    }
}

fn uncertain_html(mc: &MonteCarlo) -> String {
    let mut h = String::from("<table class=\"uncertain\">\n");
    h.push_str(&header(&[
        "parameter",
        "distribution",
        "legs",
        "nominal",
        "columns in instances.csv",
    ]));
    for p in &mc.params {
        let cols = p.columns();
        let _ = writeln!(
            h,
            "<tr>{}{}{}{}{}</tr>",
            td_key(&p.name),
            td(&distribution_words(p)),
            td(match p.legs {
                Legs::PerLeg => "per leg: six independent values",
                Legs::PerPair =>
                    "per mirror pair: three values, legs 1 and 6, 2 and 5, 3 and 4 sharing one each",
                Legs::Shared => "shared: one value for all six legs",
            }),
            td_value(&if p.param == UncertainParam::DisturbancePhase {
                // the nominal platform's phases are one per mirror pair
                "0, 120, 240 deg (legs 1 and 6, 2 and 5, 3 and 4)".to_string()
            } else {
                format!("{}{}", short(p.nominal), with_unit(&p.name))
            }),
            td_key(&if cols.len() > 1 {
                format!("{} … {}", cols[0], cols[cols.len() - 1])
            } else {
                cols[0].clone()
            }),
        );
    }
    if mc.params.is_empty() {
        h.push_str("<tr><td colspan=\"5\">No parameter is uncertain: every instance is the nominal platform.</td></tr>\n");
    }
    h.push_str("</table>\n");
    h
}

/// The study's parameters (every section but `[montecarlo]` and `[uncertainty]`, which
/// have their own tables), calibrations marked as in the paper report and uncertain
/// parameters marked.
fn parameters_html(study: &Study, mc: &MonteCarlo) -> String {
    let raw = study.written_json();
    let mut h = String::from(
        "<p class=\"note\">The validated study, every section and key but the Monte Carlo ones; units are in the key names. Rows shaded blue are uncertain: the value shown is the nominal, the controllers' model; the plants are drawn as in “Uncertain parameters”.",
    );
    if !study.calibrated.is_empty() {
        let _ = write!(
            h,
            " Rows marked {CALIBRATION_BADGE} are calibrations (the study's <code>study.calibrated</code> list): {}.",
            if study.paper.is_some() {
                "fitted so that the nominal runs land near the paper's figures"
            } else {
                "fitted rather than measured or sourced"
            }
        );
    }
    h.push_str("</p>\n<table class=\"parameters\">\n<tr><th>section</th><th>key (unit in the name)</th><th>value</th></tr>\n");
    if let Value::Object(sections) = &raw {
        for (section, body) in sections {
            if section == "montecarlo" || section == "uncertainty" {
                continue;
            }
            let mut leaves = Vec::new();
            flatten("", body, &mut leaves);
            for (key, value) in leaves {
                let field = if key.is_empty() {
                    section.clone()
                } else {
                    format!("{section}.{key}")
                };
                let calibrated = is_calibrated(study, &field);
                let uncertain = mc.params.iter().any(|p| p.name == field);
                let class = if uncertain {
                    " class=\"uncertain\""
                } else if calibrated {
                    " class=\"calibrated\""
                } else {
                    ""
                };
                let _ = writeln!(
                    h,
                    "<tr{class}><td>[{}]</td><td class=\"key\">{}{}</td><td class=\"value\">{}{}</td></tr>",
                    esc(section),
                    esc(if key.is_empty() { "—" } else { &key }),
                    if calibrated { CALIBRATION_BADGE } else { "" },
                    esc(&value),
                    if uncertain { " (nominal; uncertain)" } else { "" }
                );
            }
        }
    }
    h.push_str("</table>\n");
    h
}

/// A number cell with its 95 % interval under it (a narrower column than both on one
/// line: the twelve columns of a summary fit the page).
fn td_ci(value: &str, ci: Option<[f64; 2]>) -> String {
    match ci {
        Some([a, b]) => format!(
            "<td class=\"num\">{}<span class=\"ci\">[{}, {}]</span></td>",
            esc(value),
            esc(&sig(a)),
            esc(&sig(b))
        ),
        None => td_num(value),
    }
}

fn quantile_cell(s: &Summary, p: f64) -> String {
    s.quantiles
        .iter()
        .find(|q| (q.p - p).abs() < 1e-9)
        .map_or_else(|| td_num("—"), |q| td_ci(&sig(q.value), q.ci95))
}

const SUMMARY_HEADER: [&str; 12] = [
    "metric",
    "unit",
    "n",
    "non-finite",
    "mean [95 % CI]",
    "sd",
    "min",
    "p5 [95 % CI]",
    "p50 [95 % CI]",
    "p95 [95 % CI]",
    "p99 [95 % CI]",
    "max",
];

fn summary_row(metric: &str, s: Option<&Summary>) -> String {
    // the metric's name may break after its underscores: the twelve columns then fit
    let name = format!("<td class=\"key\">{}</td>", esc(metric).replace('_', "_<wbr>"));
    let mut h = format!("<tr>{name}{}", td(unit(metric)));
    match s {
        Some(s) => {
            h.push_str(&td_num(&s.n.to_string()));
            h.push_str(&td_num(&s.nan_count.to_string()));
            h.push_str(&td_ci(&sig(s.mean), Some(s.mean_ci95)));
            h.push_str(&td_num(&sig(s.sd)));
            h.push_str(&td_num(&sig(s.min)));
            for p in [0.05, 0.5, 0.95, 0.99] {
                h.push_str(&quantile_cell(s, p));
            }
            h.push_str(&td_num(&sig(s.max)));
        }
        None => h.push_str("<td colspan=\"10\">no finite value</td>"),
    }
    h.push_str("</tr>\n");
    h
}

fn summary_table(rows: impl Iterator<Item = (String, Option<Summary>)>) -> String {
    let mut h = String::from("<div class=\"scroll\"><table class=\"summary\">\n");
    h.push_str(&header(&SUMMARY_HEADER));
    for (metric, s) in rows {
        h.push_str(&summary_row(&metric, s.as_ref()));
    }
    h.push_str("</table></div>\n");
    h
}

fn probability_cell(f: Option<(u64, u64, f64, Option<[f64; 2]>)>) -> [String; 2] {
    match f {
        Some((k, n, p, ci)) => [format!("{k}/{n}"), format!("{}{}", sig(p), interval(ci))],
        None => ["—".into(), "—".into()],
    }
}

fn failures_html(ctx: &Ctx) -> String {
    let mut h = String::from("<div class=\"scroll\"><table class=\"failures\">\n");
    let mut cells = vec!["specification".to_string(), "fails when".to_string()];
    for c in 0..ctx.k() {
        cells.push(format!("{} failures k/n", ctx.label(c)));
        cells.push(format!("{} probability [95 % CI]", ctx.label(c)));
    }
    h.push_str(&header(&cells.iter().map(String::as_str).collect::<Vec<_>>()));
    let n_specs = ctx.mc.specs.len();
    for i in (0..n_specs).map(Some).chain([None]) {
        let (name, when) = match i {
            Some(i) => (ctx.mc.specs[i].name.clone(), criterion(&ctx.mc.specs[i])),
            None => (
                "diverged".to_string(),
                "the run diverges (counted as failing every spec)".to_string(),
            ),
        };
        let _ = write!(h, "<tr>{}{}", td(&name), td_key(&when));
        for c in 0..ctx.k() {
            let [k, p] = probability_cell(ctx.failure(c, i));
            let _ = write!(h, "{}{}", td_num(&k), td_num(&p));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table></div>\n<p class=\"note\">k of n instances fail; the interval is the exact (Clopper–Pearson) 95 % interval of the failure probability. With k = 0 it is [0, 1 − 0.025^(1/n)]: the data bound the probability from above only.</p>\n");
    // what the sample does not resolve, spec by spec
    let mut unresolved = Vec::new();
    for (c, st) in ctx.summary.controllers.iter().enumerate() {
        for f in &st.failures {
            if let Some(r) = &f.resolution {
                unresolved.push(format!(
                    "<li>{}, {}: {}</li>",
                    esc(ctx.label(c)),
                    esc(&f.spec),
                    esc(r)
                ));
            }
        }
    }
    if !unresolved.is_empty() {
        let _ = write!(
            h,
            "<p><b>Not resolved by this sample</b> (fewer than 5 failures):</p><ul>{}</ul>",
            unresolved.join("")
        );
    }
    h
}

fn rank_html(ctx: &Ctx) -> String {
    let mut h = String::new();
    for c in 0..ctx.k() {
        let _ = writeln!(h, "<h3>{}</h3>", esc(ctx.label(c)));
        h.push_str("<div class=\"scroll\"><table class=\"rank\">\n<tr><th>sampled column</th>");
        for m in HEADLINE {
            let _ = write!(h, "<th>ρ with {}</th>", esc(m));
        }
        h.push_str("</tr>\n");
        for col in &ctx.columns {
            let _ = write!(h, "<tr>{}", td_key(col));
            for m in HEADLINE {
                let r = ctx.rho(c, m, col);
                let strong = r.is_some_and(|r| r.abs() >= 0.3);
                let _ = write!(
                    h,
                    "<td class=\"num{}\">{}</td>",
                    if strong { " strong" } else { "" },
                    esc(&signed(r))
                );
            }
            h.push_str("</tr>\n");
        }
        h.push_str("</table></div>\n");
    }
    h.push_str("<p class=\"note\">Spearman rank correlation between each sampled value and each headline metric, over the instances whose run finished; bold where |ρ| ≥ 0.3. — where it is undefined (a constant column or metric, or fewer than three values).</p>\n");
    h
}

fn run_html(ctx: &Ctx) -> String {
    let s = ctx.summary;
    let run: Option<&RunInfo> = s.run.as_ref();
    let n = s.instances;
    let mut parts = vec![format!("{n} instances")];
    if let (Some(a), Some(b)) = (
        ctx.rows.iter().map(|r| r.index).min(),
        ctx.rows.iter().map(|r| r.index).max(),
    ) {
        if b - a + 1 == ctx.n() as u64 {
            parts[0].push_str(&format!(" (indices {a}–{b})"));
        } else {
            parts[0].push_str(&format!(" (indices {a}–{b}, not contiguous)"));
        }
    }
    if let Some(r) = run {
        parts.push(format!("engine {}", r.engine));
        parts.push(format!("{} s of computing", sig(r.seconds)));
    }
    parts.push(format!(
        "sampler {} with seed {}",
        sampler_words(ctx.mc.sampler),
        ctx.mc.seed
    ));
    if let Some(r) = run {
        parts.push(format!(
            "each run {} control steps ({} s simulated)",
            r.control_steps,
            sig(r.duration_s)
        ));
    }
    let shards = run.and_then(|r| r.merged_from.as_ref()).map_or(0, Vec::len);
    let early = match run.and_then(|r| r.stopped_early_at) {
        Some(k) => format!(
            "stopped early at {k} instances: the target half-width was reached (the study asked for {})",
            ctx.mc.instances
        ),
        None if shards > 0 => format!(
            "merged from {shards} shard{} (any early stop was decided per shard)",
            if shards == 1 { "" } else { "s" }
        ),
        None if run.is_some() => "not stopped early".to_string(),
        None => "the run's details (engine, time, early stop) are not recorded in summary.json".to_string(),
    };
    parts.push(early);
    let mut h = format!(
        "<p class=\"meta\" id=\"run\">Run: {}.</p>\n",
        esc(&parts.join(" · "))
    );
    if let Some(t) = &ctx.mc.target {
        let goal = match (t.ci_half_width, t.relative_ci_half_width) {
            (Some(a), _) => format!("{}{}", sig(a), with_unit(&t.metric)),
            (None, Some(r)) => format!("{} % of the mean", sig(100.0 * r)),
            _ => "—".into(),
        };
        let _ = writeln!(
            h,
            "<p class=\"meta\">Early-stopping target: the 95 % half-width of the mean of <code>{}</code> under {} at most {}, checked every {} instances.</p>",
            esc(&t.metric),
            esc(
                &crate::analysis::montecarlo::target_index(ctx.study, &t.controller)
                    .map_or_else(|| t.controller.clone(), |c| ctx.label(c).to_string())
            ),
            esc(&goal),
            ctx.mc.check_every
        );
    }
    h
}

fn warnings(ctx: &Ctx) -> Vec<String> {
    let mut w = Vec::new();
    for c in 0..ctx.k() {
        let d = ctx.diverged(c);
        if d > 0 {
            w.push(format!(
                "{d} of {} {} runs diverged: they have no metrics (NaN in instances.csv), are left out of the distributions and count as failing every spec.",
                ctx.n(),
                ctx.label(c)
            ));
        }
    }
    w
}

/// The verdict box of a Monte Carlo report.
fn verdict_html(ctx: &Ctx) -> String {
    let label = |name: &str| {
        ctx.index(name)
            .map_or_else(|| name.to_string(), |c| ctx.labels[c].clone())
    };
    let criteria: Vec<String> = ctx
        .mc
        .specs
        .iter()
        .map(|s| format!("“{}”: {}", s.name, criterion(s)))
        .collect();
    let mut notes = Vec::new();
    if !criteria.is_empty() {
        notes.push(format!(
            "Over the {} instances of this run. The specs fail when {}. The worst instance of each spec under each controller is drawn in “Worst instance of each spec” below.",
            ctx.n(),
            criteria.join("; ")
        ));
    }
    super::verdict::html(&ctx.summary.verdict, &label, &notes)
}

fn render_page(ctx: &Ctx, figs: &[McFigure], pngs: &[Vec<u8>]) -> String {
    let study = ctx.study;
    let mut h = String::new();
    let _ = writeln!(
        h,
        "<h1>Monte Carlo robustness of {} — study “{}”</h1>",
        esc(&and_list(&ctx.labels)),
        esc(&study.name)
    );
    h.push_str(&verdict_html(ctx));
    if !study.description.is_empty() {
        let _ = writeln!(h, "<p class=\"meta\">{}</p>", esc(&study.description));
    }
    let _ = writeln!(
        h,
        "<p class=\"meta\">Study file: <code>{}</code>. Written by hexrobust {}. Data: <a href=\"instances.csv\">instances.csv</a> (one row per instance and controller), <a href=\"summary.json\">summary.json</a> (every statistic below). How it was run: <a href=\"#implementation\">Implementation notes</a> at the end.</p>",
        esc(&study.source.display().to_string()),
        env!("CARGO_PKG_VERSION")
    );
    let warns = warnings(ctx);
    if !warns.is_empty() {
        h.push_str("<div class=\"warn\">\n");
        for w in warns {
            let _ = writeln!(h, "<p>{}</p>", esc(&w));
        }
        h.push_str("</div>\n");
    }
    if !study.notices.is_empty() {
        h.push_str("<div class=\"note\">\n<p>Nominal values outside their documented physical ranges (docs/model.md, Physical ranges; notices, not errors):</p>\n<ul class=\"notices\">\n");
        for n in &study.notices {
            let _ = writeln!(h, "<li>{}</li>", esc(n));
        }
        h.push_str("</ul>\n</div>\n");
    }
    let _ = writeln!(
        h,
        "<p class=\"note\">Every instance is one platform drawn from the uncertain parameters below, run under each of the study's {} controllers — {} — (paired); the controllers keep the study's nominal model. Units are in the metric and parameter names (_mm, _w, _deg, _s, _per_s …).</p>",
        ctx.k(),
        esc(&and_list(&ctx.labels))
    );

    let mut number = 0;
    let figures_where = |h: &mut String, number: &mut usize, pred: &dyn Fn(&str) -> bool| {
        for (f, png) in figs.iter().zip(pngs) {
            if pred(&f.name) {
                *number += 1;
                h.push_str(&figure_html(f, &format!("MC{number}"), png));
            }
        }
    };

    h.push_str("<h2 id=\"uncertain\">Uncertain parameters</h2>\n");
    let _ = writeln!(
        h,
        "<p class=\"note\">{} sampled columns in all, each a dimension of the sampler's unit hypercube; instance i's values are the distributions' quantiles at the sampler's point i.</p>",
        ctx.columns.len()
    );
    h.push_str(&uncertain_html(ctx.mc));

    h.push_str("<h2 id=\"failures\">Failure probabilities</h2>\n");
    h.push_str(&failures_html(ctx));
    figures_where(&mut h, &mut number, &|n| n == "failures");

    h.push_str("<h2 id=\"paired\">Paired comparisons</h2>\n");
    if ctx.summary.comparisons.is_empty() {
        h.push_str("<p class=\"note\">The study has one controller: there is nothing to compare.</p>\n");
    }
    let e = metric_index(ERROR_METRIC).unwrap_or(0);
    for (j, cmp) in ctx.summary.comparisons.iter().enumerate() {
        let (la, lb) = ctx.comparison_label(cmp);
        let _ = writeln!(h, "<h3>{} − {}</h3>", esc(&lb), esc(&la));
        let (k, n, ci) = win_rate(ctx, cmp, ERROR_METRIC, e);
        let _ = writeln!(
            h,
            "<p id=\"win-rate-{}-{}\"><b>{} win rate over {}</b> on <code>{ERROR_METRIC}</code> (instances where {}'s value is below {}'s, of those where both runs finished): {}.</p>",
            esc(&cmp.a),
            esc(&cmp.b),
            esc(&lb),
            esc(&la),
            esc(&lb),
            esc(&la),
            esc(&win_sentence(k, n, ci))
        );
        let _ = writeln!(
            h,
            "<p class=\"note\">The difference {} − {} of every metric, instance by instance (negative: {} lower).</p>",
            esc(&lb),
            esc(&la),
            esc(&lb)
        );
        h.push_str(&summary_table(
            METRICS
                .iter()
                .map(|m| (m.to_string(), cmp.difference(m).cloned())),
        ));
        let names: Vec<String> = PAIRED.iter().map(|m| ctx.paired_name(j, m)).collect();
        figures_where(&mut h, &mut number, &|n| names.iter().any(|x| x == n));
    }

    h.push_str("<h2 id=\"distributions\">Distributions of the metrics</h2>\n");
    h.push_str("<p class=\"note\">Per controller, over the instances whose run finished: the mean with its 95 % Student-t interval, the standard deviation, the extremes, and the type-7 quantiles p5, p50, p95 and p99 with their distribution-free (order-statistic) 95 % intervals where the sample is large enough to have one.</p>\n");
    for c in 0..ctx.k() {
        let _ = writeln!(h, "<h3>{}</h3>", esc(ctx.label(c)));
        h.push_str(&summary_table(
            METRICS
                .iter()
                .map(|m| (m.to_string(), ctx.metric_summary(c, m).cloned())),
        ));
    }
    h.push_str("<p class=\"note\">The <code>sliding_*</code> metrics are the sliding variable s of the laws that have one (SMC, super-twisting); PI has none: its rows of them are empty (no statistic, n = 0), and no paired difference is formed from them.</p>\n");
    figures_where(&mut h, &mut number, &|n| {
        n.starts_with("hist_") || n.starts_with("ecdf_")
    });

    h.push_str("<h2 id=\"convergence\">Convergence</h2>\n");
    figures_where(&mut h, &mut number, &|n| n == "convergence");

    h.push_str("<h2 id=\"sensitivity\">Sensitivity: rank correlations</h2>\n");
    h.push_str(&rank_html(ctx));
    figures_where(&mut h, &mut number, &|n| n.starts_with("scatter_"));

    h.push_str("<h2 id=\"worst\">Worst instances</h2>\n");
    let before = number;
    figures_where(&mut h, &mut number, &|n| n.starts_with("worst_"));
    if number == before {
        h.push_str("<p class=\"note\">The worst instances were not re-simulated for this report.</p>\n");
    }

    if !ctx.mc.specs.is_empty() {
        h.push_str("<h2 id=\"spec-worst\">Worst instance of each spec</h2>\n");
        let before = number;
        figures_where(&mut h, &mut number, &|n| {
            n.starts_with("spec") && n.contains("_worst_")
        });
        if number == before {
            h.push_str(
                "<p class=\"note\">The specs' worst instances were not replayed for this report.</p>\n",
            );
        }
    }

    h.push_str("<h2 id=\"bands\">The ensemble over time</h2>\n");
    let before = number;
    figures_where(&mut h, &mut number, &|n| n == "bands");
    if number == before {
        h.push_str("<p class=\"note\">The ensemble bands were not replayed for this report.</p>\n");
    }
    let (margin_figs, margin_pngs): (Vec<McFigure>, Vec<Vec<u8>>) = figs
        .iter()
        .zip(pngs)
        .filter(|(f, _)| f.name.starts_with("margins_"))
        .map(|(f, p)| (f.clone(), p.clone()))
        .unzip();
    h.push_str(&super::margins::html(
        study,
        &ctx.summary.classical_margins.nominal,
        &ctx.summary.classical_margins.platforms,
        &margin_figs,
        &margin_pngs,
        ("MC", number + 1),
    ));
    h.push_str(&super::coupling::platforms_html(study, &ctx.summary.coupling_gap));

    h.push_str("<h2 id=\"parameters\">Study parameters</h2>\n");
    let _ = writeln!(
        h,
        "<p class=\"note\">Monte Carlo settings: {} instances asked for, sampler {}, seed {}, {} failure specification{}, target checked every {} instances.</p>",
        ctx.mc.instances,
        esc(sampler_words(ctx.mc.sampler)),
        ctx.mc.seed,
        ctx.mc.specs.len(),
        if ctx.mc.specs.len() == 1 { "" } else { "s" },
        ctx.mc.check_every
    );
    h.push_str(&parameters_html(study, ctx.mc));
    h.push_str("<h2 id=\"implementation\">Implementation notes</h2>\n");
    h.push_str(&run_html(ctx));
    h.push_str(
        "<div class=\"exact\"><p><b>Exact under <code>merge</code>.</b> Every statistic on this page and in summary.json — means with their Student-t intervals, standard deviations, extremes, quantiles with their distribution-free intervals, failure and divergence probabilities with their Clopper–Pearson intervals, the paired differences, the win rates, the rank correlations and the convergence curves — is exact when shards are merged: <code>merge</code> recomputes all of them from the merged instances.csv, whose values are written with shortest round-trip formatting, so a merged study reports bit for bit what one run over the same instances would. Early stopping is the exception: when a study is sharded, the target is checked per shard, on that shard's instances only, so a merged study can hold more instances than one unsharded run would have needed.</p></div>\n",
    );
    document(&format!("hexrobust Monte Carlo report: {}", study.name), &h)
}

fn check(
    study: &Study,
    mc: &MonteCarlo,
    summary: &McSummary,
    rows: &[Row],
    worst: &[WorstTrace],
) -> Result<(), ReportError> {
    let fail = |message: String| Err(ReportError::Results { message });
    if rows.is_empty() {
        return fail("there are no instances to report".into());
    }
    let names: Vec<&str> = study.controllers.iter().map(|c| c.name.as_str()).collect();
    let in_summary: Vec<&str> = summary.controllers.iter().map(|c| c.name.as_str()).collect();
    if names != in_summary {
        return fail(format!(
            "the summary's controllers ({}) are not the study's ({})",
            in_summary.join(", "),
            names.join(", ")
        ));
    }
    for cmp in &summary.comparisons {
        for n in [&cmp.a, &cmp.b] {
            if !names.contains(&n.as_str()) {
                return fail(format!(
                    "the comparison {} − {} names no controller of the study",
                    cmp.b, cmp.a
                ));
            }
        }
    }
    let dims = mc.columns().len();
    for r in rows {
        if r.values.len() != dims {
            return fail(format!(
                "instance {} has {} sampled values, the study {} columns",
                r.index,
                r.values.len(),
                dims
            ));
        }
        if r.runs.len() != names.len() {
            return fail(format!(
                "instance {} has runs of {} controllers, the study {}",
                r.index,
                r.runs.len(),
                names.len()
            ));
        }
        if r.runs.iter().any(|run| run.metrics.len() != METRICS.len()) {
            return fail(format!(
                "instance {} does not have all {} metrics",
                r.index,
                METRICS.len()
            ));
        }
    }
    for w in worst {
        let Some(c) = study.controllers.get(w.controller) else {
            return fail(format!(
                "a worst-instance trace (#{}) is of controller {}, the study has {}",
                w.instance,
                w.controller,
                names.len()
            ));
        };
        if w.trace.steps.is_empty() {
            return fail(format!(
                "the worst {} instance (#{}) has no trace: simulate it with Record::Frames or Record::Every",
                c.label(),
                w.instance
            ));
        }
    }
    Ok(())
}

/// The whole report of a Monte Carlo run into `dir` (a prepared report directory's
/// staging path): `instances.csv`, `summary.json` (with `run`), the figures and
/// `report.html`, the worst instance of each controller simulated again for its time
/// series; `coupling_gap` is the coupled reference's gap on the first sampled platforms
/// ([`crate::analysis::coupled::platforms_gap`]; empty: the table is left out).
/// Returns the summary.
pub fn write_run(
    dir: &Path,
    study: &Study,
    mc: &MonteCarlo,
    setpoints: &crate::model::trajectory::Setpoints,
    rows: &[Row],
    run: &RunInfo,
    coupling_gap: Vec<crate::analysis::coupled::PlatformGap>,
) -> Result<McSummary, ReportError> {
    let mut summary = crate::analysis::montecarlo::analyse(study, mc, rows);
    summary.run = Some(run.clone());
    summary.coupling_gap = coupling_gap;
    write_analysed(dir, study, mc, setpoints, rows, &summary)?;
    Ok(summary)
}

/// [`write_run`] with the summary already computed (and its `run` recorded).
pub fn write_analysed(
    dir: &Path,
    study: &Study,
    mc: &MonteCarlo,
    setpoints: &crate::model::trajectory::Setpoints,
    rows: &[Row],
    summary: &McSummary,
) -> Result<(), ReportError> {
    use crate::analysis::montecarlo;
    check(study, mc, summary, rows, &[])?;
    let worst = montecarlo::worst_traces(study, mc, setpoints, summary)?;
    let replayed = Replayed::of(study, mc, setpoints, rows)?;
    montecarlo::write_csv(&dir.join(crate::analysis::shards::INSTANCES_CSV), study, mc, rows)?;
    write_summary_json(&dir.join(super::SUMMARY_JSON), study, summary)?;
    write_with(dir, study, mc, summary, rows, &worst, &replayed)
}

/// Writes `summary` of a run of `study` to `path` as `summary.json`, with its
/// provenance ([`super::provenance`]).
pub fn write_summary_json(path: &Path, study: &Study, summary: &McSummary) -> Result<(), ReportError> {
    let text = super::provenance::stamped_json(summary, study)?;
    std::fs::write(path, text).map_err(io_error(path))
}

/// The run in one line: instances, time, engine, each comparison's win rate and the
/// first spec's failure probabilities, and where the report is.
pub fn one_line(study: &Study, s: &McSummary, out: &Path) -> String {
    let ci = |v: Option<[f64; 2]>| {
        let [a, b] = v.unwrap_or([f64::NAN; 2]);
        format!("[{a:.3}, {b:.3}]")
    };
    let labels: Vec<String> = study.controllers.iter().map(|c| c.label()).collect();
    let label = |name: &str| {
        study
            .controller(name)
            .map_or_else(|| name.to_string(), |c| c.label())
    };
    let mut line = format!(
        "{}: {} instances × {} in {:.1} s on {}",
        study.name,
        s.instances,
        and_list(&labels),
        s.run.as_ref().map_or(0.0, |r| r.seconds),
        s.run.as_ref().map_or("?", |r| r.engine.as_str()),
    );
    let wins: Vec<String> = s
        .comparisons
        .iter()
        .map(|c| {
            let w = &c.b_win_rate;
            let than = if s.comparisons.len() == 1 {
                String::new()
            } else {
                format!(" than {}", label(&c.a))
            };
            format!(
                "{} has the smaller error{than} in {:.1} % {} of them",
                label(&c.b),
                100.0 * w.rate,
                ci(w.ci95)
            )
        })
        .collect();
    if !wins.is_empty() {
        line += &format!("; {}", wins.join("; "));
    }
    if let Some(f) = s.controllers.first().and_then(|c| c.failures.first()) {
        let parts: Vec<String> = s
            .controllers
            .iter()
            .filter_map(|c| {
                let g = c.failures.first()?;
                Some(format!("{} {:.3} {}", label(&c.name), g.probability, ci(g.ci95)))
            })
            .collect();
        line += &format!("; P({}): {}", f.spec, parts.join(", "));
    }
    line + &format!("; report in {}", out.join(REPORT_HTML).display())
}

/// Writes the Monte Carlo figures (PNG and SVG, `dir/figures/`) and `dir/report.html` into `dir`
/// (a fresh temporary directory; the caller has already written instances.csv and summary.json there
/// and swaps the directory in afterwards — so just write files, any error aborts the whole report).
pub fn write(
    dir: &Path,
    study: &Study,
    mc: &MonteCarlo,
    summary: &McSummary,
    rows: &[Row],
    worst: &[WorstTrace],
) -> Result<(), ReportError> {
    write_with(dir, study, mc, summary, rows, worst, &Replayed::default())
}

/// [`write`] with the instances replayed beyond each controller's worst: each spec's
/// worst instance under each controller and the ensemble bands ([`Replayed::of`]).
pub fn write_with(
    dir: &Path,
    study: &Study,
    mc: &MonteCarlo,
    summary: &McSummary,
    rows: &[Row],
    worst: &[WorstTrace],
    replayed: &Replayed,
) -> Result<(), ReportError> {
    check(study, mc, summary, rows, worst)?;
    let fig_dir = dir.join(FIGURES_DIR);
    std::fs::create_dir_all(&fig_dir).map_err(io_error(&fig_dir))?;
    let ctx = Ctx::new(study, mc, summary, rows);
    let figs = build(&ctx, worst, replayed);
    let mut staging = Staging {
        dir: dir.to_path_buf(),
        files: Vec::new(),
    };
    let mut pngs = Vec::with_capacity(figs.len());
    for f in &figs {
        pngs.push(render(f, &mut staging)?);
    }
    let html = render_page(&ctx, &figs, &pngs);
    staging.write(Path::new(REPORT_HTML), html.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::BackendChoice;
    use crate::kernel;
    use std::path::PathBuf;

    const ROBUST: &str = include_str!("../../studies/robustness.toml");

    type Fixture = (Study, MonteCarlo, McSummary, Vec<Row>, Vec<WorstTrace>);

    /// A 24-instance run of the robustness study over its first 300 control steps.
    /// `HEXROBUST_MC_TEST_STEPS` and `HEXROBUST_MC_TEST_INSTANCES` enlarge it, and
    /// `HEXROBUST_MC_TEST_DIR` keeps the report there, to look at.
    fn run() -> Fixture {
        let env = |k: &str, d: u64| std::env::var(k).ok().and_then(|v| v.parse().ok()).unwrap_or(d);
        let (steps, n) = (
            env("HEXROBUST_MC_TEST_STEPS", 300),
            env("HEXROBUST_MC_TEST_INSTANCES", 24),
        );
        let study = Study::parse(ROBUST, Path::new("studies/robustness.toml")).unwrap();
        let mut mc = study.montecarlo.clone().unwrap();
        mc.instances = n;
        let sp = study.setpoints().unwrap().truncated(steps as usize);
        let out = crate::analysis::montecarlo::simulate(
            &study,
            &mc,
            &sp,
            n,
            0..n,
            BackendChoice::Cpu,
            None,
            |_| {},
        )
        .unwrap();
        let mut summary = crate::analysis::montecarlo::analyse(&study, &mc, &out.rows);
        summary.run = Some(RunInfo {
            engine: "cpu (f64)".into(),
            seconds: 1.25,
            stopped_early_at: None,
            control_steps: sp.len(),
            duration_s: sp.len() as f64 * sp.dt_s,
            merged_from: None,
        });
        let sampler = mc.sampler(n).unwrap();
        let nominal = study.nominal_instance();
        let worst = study
            .controllers
            .iter()
            .enumerate()
            .map(|(c, controller)| {
                let i = summary.controllers[c].worst_instance.as_ref().unwrap().instance;
                let instance = mc.instance(&sampler, &nominal, i).0;
                let scenario = kernel::Scenario {
                    run: study.run_spec(controller),
                    instance,
                };
                let (_, trace) = kernel::simulate::<f64>(&scenario, &sp, kernel::Record::Frames);
                WorstTrace {
                    controller: c,
                    instance: i,
                    trace,
                }
            })
            .collect();
        (study, mc, summary, out.rows, worst)
    }

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hexrobust-mc-report-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn writes_every_figure_as_png_and_svg_and_a_self_contained_page() {
        let (study, mc, summary, rows, worst) = run();
        let keep = std::env::var("HEXROBUST_MC_TEST_DIR").ok().map(PathBuf::from);
        let dir = match &keep {
            Some(d) => {
                let _ = std::fs::remove_dir_all(d);
                std::fs::create_dir_all(d).unwrap();
                d.clone()
            }
            None => scratch("all"),
        };
        write(&dir, &study, &mc, &summary, &rows, &worst).unwrap();
        let names = figure_names(&study, &mc, &summary);
        // 1 + 2·5 headline + 2 paired + convergence + 7 parameters + 2 worst + 2·2 margins
        assert_eq!(
            names.len(),
            1 + 2 * HEADLINE.len() + 2 + 1 + mc.params.len() + 2 + 4
        );
        assert!(names.iter().any(|x| x == "margins_nyquist_smc"));
        for n in [
            "hist_mean_abs_error_sum_mm",
            "ecdf_peak_leg_error_mm",
            "paired_peak_leg_error_mm",
            "worst_pi",
            "worst_smc",
        ] {
            assert!(names.iter().any(|x| x == n), "{n}");
        }
        assert!(names.iter().any(|x| x == "scatter_actuator_mass_kg"));
        assert!(names.iter().any(|x| x == "scatter_payload_mass_kg"));
        let html = std::fs::read_to_string(dir.join(REPORT_HTML)).unwrap();
        for n in &names {
            let png = std::fs::read(dir.join(FIGURES_DIR).join(format!("{n}.png"))).unwrap();
            assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{n}.png");
            let svg = std::fs::read_to_string(dir.join(FIGURES_DIR).join(format!("{n}.svg"))).unwrap();
            assert!(svg.contains("<svg"), "{n}.svg");
            assert!(
                html.contains(&format!("<figure id=\"fig-{n}\">")),
                "{n} not on the page"
            );
            assert!(
                html.contains(&format!("href=\"figures/{n}.svg\"")),
                "{n}.svg not linked"
            );
        }
        // exactly the figures, nothing else, in figures/
        assert_eq!(
            std::fs::read_dir(dir.join(FIGURES_DIR)).unwrap().count(),
            2 * names.len()
        );
        assert_eq!(html.matches("src=\"data:image/png;base64,").count(), names.len());
        for needle in [
            "<table class=\"uncertain\">",
            "<table class=\"failures\">",
            "<table class=\"summary\">",
            "<table class=\"rank\">",
            "<table class=\"parameters\">",
            "id=\"win-rate-pi-smc\"",
            "SMC win rate over PI",
            "Exact under <code>merge</code>",
            "checked per shard",
            "engine cpu (f64)",
            "Latin hypercube",
            "not stopped early",
            "log-uniform on [0.5, 4] N",
            "normal, mean 3 kg, standard deviation 0.3 kg, truncated to [2, 4.5] kg",
            "uniform, nominal 5 kg ± 15 % (4.25 to 5.75 kg)",
            "per leg: six independent values",
            "shared: one value for all six legs",
            "leg error over 0.5 mm",
            "peak_leg_error_mm &gt; 0.5 mm",
            "diverged",
            "actuator.damping_n_s_per_m[6]",
            "Fig. MC1.",
            "<h2 id=\"margins\">Classical margins of the leg loop</h2>",
            "Over the sampled platforms",
        ] {
            assert!(html.contains(needle), "the page lacks {needle:?}");
        }
        let n = rows.len();
        assert!(html.contains(&format!("{n} instances (indices 0–{})", n - 1)));
        // the summary tables: three (PI, SMC, SMC − PI) of every metric
        assert_eq!(html.matches("<table class=\"summary\">").count(), 3);
        for m in METRICS {
            assert!(
                html.matches(&format!("<td class=\"key\">{}</td>", m.replace('_', "_<wbr>")))
                    .count()
                    >= 3,
                "{m}"
            );
        }
        // the win rate's numbers are summary.json's
        let w = &summary.comparison("pi", "smc").unwrap().b_win_rate;
        let wins = format!("{} of {}", w.wins, w.instances);
        assert!(html.contains(&wins), "{wins}");
        assert!(!html.contains("NaN"), "a NaN reached the page");
        if keep.is_none() {
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }

    #[test]
    fn bad_inputs_are_refused_before_anything_is_drawn() {
        let (study, mc, summary, rows, worst) = run();
        let dir = scratch("bad");
        let e = write(&dir, &study, &mc, &summary, &[], &worst).unwrap_err();
        assert!(e.to_string().contains("no instances"), "{e}");
        let mut short = rows.clone();
        short[3].values.pop();
        let e = write(&dir, &study, &mc, &summary, &short, &worst).unwrap_err();
        assert!(e.to_string().contains("instance 3 has 37 sampled values"), "{e}");
        let mut empty = worst.clone();
        empty[1].trace.steps.clear();
        let e = write(&dir, &study, &mc, &summary, &rows, &empty).unwrap_err();
        assert!(e.to_string().contains("worst SMC instance"), "{e}");
        assert!(!dir.join(REPORT_HTML).exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_run_line_says_how_the_run_ended() {
        let (study, mc, mut summary, rows, _) = run();
        let line = |summary: &McSummary| run_html(&Ctx::new(&study, &mc, summary, &rows));
        assert!(line(&summary).contains("not stopped early"));
        let run = summary.run.as_mut().unwrap();
        run.stopped_early_at = Some(16);
        assert!(line(&summary).contains("stopped early at 16 instances"));
        let run = summary.run.as_mut().unwrap();
        run.stopped_early_at = None;
        run.merged_from = Some(vec!["a".into(), "b".into(), "c".into()]);
        assert!(line(&summary).contains("merged from 3 shards (any early stop was decided per shard)"));
        summary.run = None;
        assert!(line(&summary).contains("not recorded"));
    }

    #[test]
    fn a_failed_file_aborts_the_report() {
        let (study, mc, summary, rows, worst) = run();
        let dir = scratch("fail");
        super::super::FAIL_AFTER_FILES.set(Some(3));
        let e = write(&dir, &study, &mc, &summary, &rows, &worst);
        super::super::FAIL_AFTER_FILES.set(None);
        assert!(e.unwrap_err().to_string().contains("failure injected"));
        assert!(!dir.join(REPORT_HTML).exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn units_come_from_the_names() {
        assert_eq!(unit("mean_abs_error_sum_mm"), "mm");
        assert_eq!(unit("mean_power_w"), "W");
        assert_eq!(unit("max_pose_error_alpha_deg"), "deg");
        assert_eq!(unit("chattering_duty_sign_reversals_per_s"), "1/s");
        assert_eq!(unit("sliding_rms_s_mm_s"), "mm/s");
        assert_eq!(unit("actuator.damping_n_s_per_m[3]"), "N·s/m");
        assert_eq!(unit("actuator.stiffness_n_per_m"), "N/m");
        assert_eq!(unit("disturbance.amplitude_n[1]"), "N");
        assert_eq!(unit("disturbance.frequency_hz"), "Hz");
        assert_eq!(unit("sensor.noise_counts"), "counts");
        assert_eq!(unit("payload.mass_kg"), "kg");
        assert_eq!(unit("focus_yield_fraction"), "fraction of frames in focus");
        for m in METRICS {
            assert!(!unit(m).is_empty(), "{m} has no unit");
        }
        assert_eq!(axis_label("peak_leg_error_mm"), "peak_leg_error_mm (mm)");
    }

    #[test]
    fn numbers_ticks_and_bins() {
        assert_eq!(sig(1.23456), "1.235");
        assert_eq!(sig(0.012345), "0.01235");
        assert_eq!(sig(-1234.5), "-1234");
        assert_eq!(sig(0.0), "0");
        assert_eq!(sig(1.5e-5), "1.500e-5");
        assert_eq!(sig(f64::NAN), "NaN");
        assert_eq!(
            log_ticks(1.0, 2000.0),
            vec![1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0]
        );
        assert_eq!(log_ticks(0.5, 3.0), vec![0.5, 1.0, 2.0]);
        assert_eq!(log_ticks(0.6, 1.5), vec![0.6, 0.7, 0.8, 0.9, 1.0]);
        let bins = shared_bins(&[&[1.0, 2.0, 3.0, 4.0, 5.0]], 1.0, 5.0);
        let h = histogram(&[1.0, 2.0, 3.0, 4.0, 5.0], bins);
        assert_eq!(h.iter().map(|b| b.2).sum::<f64>(), 5.0);
        assert_eq!(h.last().unwrap().1, 5.0);
        // a constant sample still gets one bin around its value
        let b = shared_bins(&[&[2.0, 2.0]], 2.0, 2.0);
        assert_eq!(b.2, 1);
        assert!(b.0 < 2.0 && b.0 + b.1 > 2.0);
        let e = ecdf(&[3.0, 1.0, 2.0], 4, (0.0, 4.0));
        assert_eq!(e.first(), Some(&(0.0, 0.0)));
        assert_eq!(e.last(), Some(&(4.0, 0.75)));
        assert_eq!(
            wrap("spec “out of focus”: < 0.99", 16),
            vec!["spec “out of", "focus”: < 0.99"]
        );
    }
}
