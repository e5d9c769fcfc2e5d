//! The verdict of a study: what a reader needs first, and what a CI pipeline gates on.
//!
//! For a failure spec with `k` failing instances of `n` (a diverged run fails every
//! spec), the failure probability is estimated by `p̂ = k / n` with the exact 95 %
//! Clopper–Pearson interval `[p_lo, p_hi]`,
//!
//! ```text
//! p_lo = B⁻¹(0.025; k, n − k + 1)      (0 when k = 0)
//! p_hi = B⁻¹(0.975; k + 1, n − k)      (1 when k = n)
//! ```
//!
//! where `B⁻¹(q; a, b)` is the q-quantile of the Beta(a, b) distribution
//! ([`crate::analysis::stats::clopper_pearson`]). With `k = 0`, `p_hi = 1 − 0.025^{1/n}`.
//! `p_hi` is a one-sided 97.5 % upper confidence bound: whatever the true probability
//! `p`, `P(p_hi < p) ≤ 0.025`.
//!
//! A spec with an allowed probability `p_max` (`max_probability`) is judged
//! ([`Status::judge`]):
//!
//! - **met** when `p_hi ≤ p_max`: the run shows the probability within the limit;
//! - **not shown** when `p̂ ≤ p_max < p_hi`: the estimate is within the limit, but the
//!   instances are too few to show it (more instances narrow `[p_lo, p_hi]`);
//! - **exceeded** when `p̂ > p_max`.
//!
//! A spec with `gate = true` **fails its gate** under a controller when it is not
//! met there: `p_hi > p_max` (or there were no instances to judge). The gate is over
//! every controller the study runs, and in a sweep over every point; in a gain study
//! over the points at each controller's own gains (the grid's own-gains points and
//! the reference points). A study passes its gate when no gated spec fails it.
//!
//! The verdict also carries the paired win rates (how often `b`'s accumulated error
//! is below `a`'s on the same platform, with its Clopper–Pearson interval), for a
//! switching-gain study whether the study's own η is above the sampled bound η_min and
//! whether any run above that bound violated its band (with the study's tallies above
//! and below the bound, the keys `summary.json` has always had under `verdict`), for
//! the paper's study how many of the paper's calibration targets the model meets, for a
//! worst-case search ([`of_worst_case`]) whether a platform inside the box fails each
//! searched spec and by how much beyond the sample's worst, and for a subset simulation
//! ([`of_rare`]) each estimate with its rough interval against the allowed probability.
//!
//! ```
//! use hexrobust::analysis::verdict::Status;
//! // 2 failures of 1000: p̂ = 0.002, p_hi ≈ 0.0072
//! let ci = hexrobust::analysis::stats::clopper_pearson(2, 1000, 0.95);
//! assert_eq!(Status::judge(0.002, ci, Some(0.01)), Status::Met);
//! assert_eq!(Status::judge(0.002, ci, Some(0.005)), Status::NotShown);
//! assert_eq!(Status::judge(0.002, ci, Some(0.001)), Status::Exceeded);
//! assert_eq!(Status::judge(0.002, ci, None), Status::NoLimit);
//! ```

use crate::analysis::calibration::Calibration;
use crate::analysis::gain_study::{self, Results, StudyRun};
use crate::analysis::montecarlo::{metric_index, Comparison, ControllerStats, ERROR_METRIC};
use crate::analysis::rare::{self, Estimate, Plain};
use crate::analysis::stats::clopper_pearson;
use crate::analysis::sweep::SweepPoint;
use crate::analysis::worst_case::{SampledWorst, WorstCase};
use crate::model::controller::Controller;
use crate::study::uncertainty::Spec;
use crate::study::Study;
use serde::Serialize;

/// How a failure spec fares against its allowed probability (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// `p_hi ≤ p_max`.
    Met,
    /// `p̂ ≤ p_max < p_hi`, or no instances.
    NotShown,
    /// `p̂ > p_max`.
    Exceeded,
    /// The spec gives no `max_probability`.
    NoLimit,
}

impl Status {
    /// The status of an estimate `probability` with its 95 % interval `ci95` against
    /// the allowed probability `max` (see the module docs). An interval of `None` (no
    /// instances) shows nothing.
    pub fn judge(probability: f64, ci95: Option<[f64; 2]>, max: Option<f64>) -> Status {
        let Some(max) = max else {
            return Status::NoLimit;
        };
        match ci95 {
            Some([_, hi]) if hi <= max => Status::Met,
            Some(_) if probability > max => Status::Exceeded,
            _ => Status::NotShown,
        }
    }

    /// The status in words, for tables and pages.
    pub fn words(self) -> &'static str {
        match self {
            Status::Met => "met",
            Status::NotShown => "not shown",
            Status::Exceeded => "exceeded",
            Status::NoLimit => "no limit",
        }
    }
}

/// One failure spec under one controller (at one point of a sweep or gain study).
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SpecVerdict {
    pub spec: String,
    /// The controller's name in the study.
    pub controller: String,
    /// The sweep's or gain study's point (its `point` in the report's files).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub point: Option<usize>,
    /// Failing instances (a diverged run fails every spec), of `instances`.
    pub failures: u64,
    pub instances: u64,
    pub probability: f64,
    /// The exact (Clopper–Pearson) 95 % interval of the probability.
    pub ci95: Option<[f64; 2]>,
    pub max_probability: Option<f64>,
    pub gate: bool,
    pub status: Status,
}

impl SpecVerdict {
    /// Whether this row fails its gate: gated and not met.
    pub fn fails_gate(&self) -> bool {
        self.gate && self.status != Status::Met
    }
}

/// One paired comparison: how often `b`'s accumulated error is below `a`'s.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct PairVerdict {
    pub a: String,
    pub b: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub point: Option<usize>,
    pub metric: String,
    pub wins: u64,
    pub instances: u64,
    pub rate: f64,
    pub ci95: Option<[f64; 2]>,
}

/// A switching-gain study's answer: is the study's own η above the sampled bound, and
/// did any run above the bound leave its band?
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SwitchingGainVerdict {
    /// The SMC studied.
    pub controller: String,
    /// The study's own switching gain (fraction of full duty).
    pub eta: f64,
    pub eta_min_sampled: f64,
    pub eta_over_eta_min_sampled: f64,
    pub eta_above_eta_min_sampled: bool,
    /// No admissible η for the box: the bound is at or above the saturation limit.
    pub bound_admissible: bool,
    /// What the study says of its bound; a gate on the study fails unless it is `held`.
    pub status: gain_study::BoundStatus,
    /// The same in words, the line the verdict opens with.
    pub status_line: String,
    /// Counted runs (started outside their band) at the grid points above η_min
    /// (sampled) and below saturation, and those that violated.
    pub runs_above_bound: u64,
    pub violations_above_bound: u64,
    /// Runs at those points that started inside their band: not counted, shown apart.
    pub started_inside_band_above_bound: gain_study::Apart,
}

/// The paper's calibration targets: how many the model meets.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct CalibrationVerdict {
    pub met: usize,
    pub targets: usize,
    /// The targets not met, in words.
    pub unmet: Vec<String>,
}

/// The gate over every gated spec row, and a switching-gain study's bound.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Gate {
    /// Rows of gated specs (spec × controller × point), and a switching-gain study's
    /// bound (one row).
    pub gated: usize,
    /// Of those, the rows that fail their gate.
    pub failed: usize,
    pub passed: bool,
    /// Why gated rows other than specs failed: a switching-gain bound that is not
    /// admissible, untested or violated ([`gain_study::BoundStatus`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub reasons: Vec<String>,
}

/// A study's verdict: `summary.json`'s `verdict`, the box that opens every report page
/// and the table `hexrobust run` prints.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Verdict {
    /// Every failure spec under every controller (and point), in the study's order.
    pub specs: Vec<SpecVerdict>,
    /// Every compared pair's win rate.
    pub win_rates: Vec<PairVerdict>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub switching_gain: Option<SwitchingGainVerdict>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration: Option<CalibrationVerdict>,
    pub gate: Gate,
    /// A switching-gain study's tallies above and below the bound, at the top level of
    /// `verdict` as `summary.json` has always had them.
    #[serde(flatten)]
    pub bound_tallies: Option<gain_study::Verdict>,
    /// A worst-case search's rows: each searched spec under each controller.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub worst_case: Vec<WorstCaseRow>,
    /// A subset simulation's rows: each estimated spec under each controller.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rare: Vec<RareRow>,
}

/// One spec under one controller of a worst-case search: the platform found and the
/// sample's worst, by the same margin (the metric's distance past the spec's
/// threshold, positive: fails; `+∞`, written `null`, for a diverged run).
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct WorstCaseRow {
    pub spec: String,
    pub controller: String,
    pub metric: String,
    /// The found platform's metric and margin, under the search's noise draw.
    pub metric_value: f64,
    pub margin: f64,
    /// Whether the found platform, a point of the box, fails the spec.
    pub fails_in_box: bool,
    /// The sample's worst instance, when the search started from a run.
    pub sampled_worst: Option<SampledWorst>,
    /// `margin` less the sample's worst margin: how much further past the threshold the
    /// search went than the sample did.
    pub beyond_sample: Option<f64>,
    /// The found platform's smallest margin under the other noise draws, and whether it
    /// fails under every one of them.
    pub replicate_min_margin: Option<f64>,
    pub fails_under_every_draw: Option<bool>,
}

/// One spec under one controller of a subset simulation.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct RareRow {
    pub spec: String,
    pub controller: String,
    /// The estimate of P(fail); where `reached` is false, of P(margin > the last
    /// threshold), an upper bound of P(fail).
    pub probability: f64,
    /// Its coefficient of variation δ.
    /// Null in JSON where it is not finite (no failure seen).
    #[schemars(with = "Option<f64>")]
    pub cov: f64,
    /// The rough 95 % interval ([`rare::interval`]); from 0 where `reached` is false.
    pub interval95: Option<[f64; 2]>,
    pub reached: bool,
    pub levels: usize,
    pub runs: usize,
    pub max_probability: Option<f64>,
    /// The estimate against `max_probability` by [`Status::judge`] on the rough
    /// interval; an upper bound above the limit is `not_shown`, never `exceeded`.
    pub status: Status,
    /// Plain sampling beside it, when it was run.
    pub plain: Option<Plain>,
}

fn gate_of(specs: &[SpecVerdict]) -> Gate {
    let gated = specs.iter().filter(|s| s.gate).count();
    let failed = specs.iter().filter(|s| s.fails_gate()).count();
    Gate {
        gated,
        failed,
        passed: failed == 0,
        reasons: Vec::new(),
    }
}

impl Verdict {
    fn new(specs: Vec<SpecVerdict>, win_rates: Vec<PairVerdict>) -> Verdict {
        Verdict {
            gate: gate_of(&specs),
            specs,
            win_rates,
            switching_gain: None,
            calibration: None,
            bound_tallies: None,
            worst_case: Vec::new(),
            rare: Vec::new(),
        }
    }

    /// The rows that fail their gate.
    pub fn gate_failures(&self) -> Vec<&SpecVerdict> {
        self.specs.iter().filter(|s| s.fails_gate()).collect()
    }

    /// Whether the study names any gated spec.
    pub fn has_gate(&self) -> bool {
        self.gate.gated > 0
    }
}

/// The row of `spec` with `k` failures of `n`.
pub fn spec_row(spec: &Spec, controller: &str, point: Option<usize>, k: u64, n: u64) -> SpecVerdict {
    let probability = if n == 0 { f64::NAN } else { k as f64 / n as f64 };
    let ci95 = clopper_pearson(k, n, 0.95);
    SpecVerdict {
        spec: spec.name.clone(),
        controller: controller.to_string(),
        point,
        failures: k,
        instances: n,
        probability,
        ci95,
        max_probability: spec.max_probability,
        gate: spec.gate,
        status: Status::judge(probability, ci95, spec.max_probability),
    }
}

fn rows_of(specs: &[Spec], controllers: &[ControllerStats], point: Option<usize>) -> Vec<SpecVerdict> {
    let mut out = Vec::new();
    for spec in specs {
        for c in controllers {
            if let Some(f) = c.failures.iter().find(|f| f.spec == spec.name) {
                out.push(spec_row(spec, &c.name, point, f.failures, f.instances));
            }
        }
    }
    out
}

fn pair_of(a: &str, b: &str, point: Option<usize>, w: &crate::analysis::montecarlo::WinRate) -> PairVerdict {
    PairVerdict {
        a: a.to_string(),
        b: b.to_string(),
        point,
        metric: w.metric.clone(),
        wins: w.wins,
        instances: w.instances,
        rate: w.rate,
        ci95: w.ci95,
    }
}

/// The verdict of a Monte Carlo study from its statistics: the failure counts of
/// every spec under every controller, and every comparison's win rate.
pub fn of_montecarlo(specs: &[Spec], controllers: &[ControllerStats], comparisons: &[Comparison]) -> Verdict {
    Verdict::new(
        rows_of(specs, controllers, None),
        comparisons
            .iter()
            .map(|c| pair_of(&c.a, &c.b, None, &c.b_win_rate))
            .collect(),
    )
}

/// The verdict of a sweep: every point's rows and win rates.
pub fn of_sweep(specs: &[Spec], points: &[SweepPoint]) -> Verdict {
    let mut rows = Vec::new();
    for spec in specs {
        for p in points {
            for c in &p.controllers {
                if let Some(f) = c.failures.iter().find(|f| f.spec == spec.name) {
                    rows.push(spec_row(spec, &c.name, Some(p.point), f.failures, f.instances));
                }
            }
        }
    }
    let pairs = points
        .iter()
        .flat_map(|p| {
            p.comparisons
                .iter()
                .map(|c| pair_of(&c.a, &c.b, Some(p.point), &c.b_win_rate))
        })
        .collect();
    Verdict::new(rows, pairs)
}

/// The verdict of the paper's study: the calibration targets met.
pub fn of_paper(calibration: Option<&Calibration>) -> Verdict {
    let mut v = Verdict::new(Vec::new(), Vec::new());
    v.calibration = calibration.map(|c| CalibrationVerdict {
        met: c.targets.iter().filter(|t| t.met).count(),
        targets: c.targets.len(),
        unmet: c
            .targets
            .iter()
            .filter(|t| !t.met)
            .map(|t| t.target.clone())
            .collect(),
    });
    v
}

/// The win rate of `b` over `a` on paired records: instances where both finished and
/// `b`'s [`ERROR_METRIC`] is below `a`'s.
fn paired_wins(a: &[gain_study::Record], b: &[gain_study::Record]) -> (u64, u64) {
    let e = metric_index(ERROR_METRIC).expect("the error metric exists");
    let mut wins = 0;
    let mut both = 0;
    for (x, y) in a.iter().zip(b) {
        debug_assert_eq!(x.index, y.index, "records are paired by instance");
        let (ea, eb) = (x.metrics[e], y.metrics[e]);
        if ea.is_finite() && eb.is_finite() {
            both += 1;
            wins += u64::from(eb < ea);
        }
    }
    (wins, both)
}

/// The verdict of a gain study from its run and summary: each spec's rows at the
/// points at each controller's own gains (the grid's own-gains points and the
/// reference points), the win rates between those points, and for a switching-gain
/// study the bound's answer and tallies.
pub fn of_gain_study(study: &Study, summary: &gain_study::Summary, run: &StudyRun) -> Verdict {
    let specs = study.montecarlo.as_ref().map_or(&[][..], |m| &m.specs[..]);
    let own: Vec<(usize, &gain_study::PointResult)> = run
        .points
        .iter()
        .enumerate()
        .filter(|(_, p)| p.point.paper || p.point.reference)
        .collect();
    let mut rows = Vec::new();
    for spec in specs {
        let Some(m) = metric_index(&spec.metric) else {
            continue;
        };
        for (k, p) in &own {
            let n = p.records.len() as u64;
            let fails = p
                .records
                .iter()
                .filter(|r| r.diverged || spec.fails(r.metrics[m]))
                .count() as u64;
            rows.push(spec_row(spec, &p.point.controller, Some(*k), fails, n));
        }
    }
    let mut pairs = Vec::new();
    // each controller has at most one point at its own gains: pairs are named by
    // their controllers
    for (i, (_, a)) in own.iter().enumerate() {
        for (_, b) in &own[i + 1..] {
            let (wins, n) = paired_wins(&a.records, &b.records);
            let w = crate::analysis::montecarlo::WinRate {
                metric: ERROR_METRIC.to_string(),
                wins,
                instances: n,
                rate: wins as f64 / n.max(1) as f64,
                ci95: clopper_pearson(wins, n, 0.95),
            };
            pairs.push(pair_of(&a.point.controller, &b.point.controller, None, &w));
        }
    }
    let mut v = Verdict::new(rows, pairs);
    if let Results::SwitchingGain(r) = &summary.results {
        let name = match &summary.settings {
            gain_study::GainStudy::SwitchingGain { controller, .. } => controller.clone(),
            _ => String::new(),
        };
        let eta = match study.controller(&name).map(|c| &c.controller) {
            Some(Controller::Smc(p)) => p.eta,
            _ => f64::NAN,
        };
        let t = r.verdict.above_eta_min_sampled_unsaturated_path;
        v.switching_gain = Some(SwitchingGainVerdict {
            controller: name,
            eta,
            eta_min_sampled: r.eta_min_sampled,
            eta_over_eta_min_sampled: eta / r.eta_min_sampled,
            eta_above_eta_min_sampled: eta > r.eta_min_sampled,
            bound_admissible: r.bound.admissible.is_none(),
            status: r.status,
            status_line: r.status_line.clone(),
            runs_above_bound: t.instances,
            violations_above_bound: t.violations,
            started_inside_band_above_bound: t.started_inside_band,
        });
        v.bound_tallies = Some(r.verdict);
        // the bound is a gated row of its own: a study that shows nothing, or shows it
        // wrong, fails
        v.gate.gated += 1;
        if !r.status.passes() {
            v.gate.failed += 1;
            v.gate.passed = false;
            v.gate
                .reasons
                .push(format!("switching-gain bound: {}", r.status_line));
        }
    }
    v
}

/// The verdict of a worst-case search: one row per search (spec × controller).
pub fn of_worst_case(cases: &[WorstCase]) -> Verdict {
    let mut v = Verdict::new(Vec::new(), Vec::new());
    v.worst_case = cases
        .iter()
        .map(|w| WorstCaseRow {
            spec: w.spec.clone(),
            controller: w.controller.clone(),
            metric: w.metric.clone(),
            metric_value: w.metric_value,
            margin: w.margin,
            fails_in_box: w.margin > 0.0,
            sampled_worst: w.sampled_worst.clone(),
            beyond_sample: w.sampled_worst.as_ref().map(|s| w.margin - s.margin),
            replicate_min_margin: w.replicates.as_ref().map(|r| r.found_min_margin),
            fails_under_every_draw: w.replicates.as_ref().map(|r| r.found_min_margin > 0.0),
        })
        .collect();
    v
}

/// The row of a subset-simulation estimate of `spec` under `controller`.
pub fn rare_row(spec: &Spec, controller: &str, e: &Estimate, plain: Option<Plain>) -> RareRow {
    let rough = rare::interval(e.probability, e.cov);
    let (interval95, status) = if e.reached {
        (rough, Status::judge(e.probability, rough, spec.max_probability))
    } else {
        // an upper bound: P(fail) is anywhere from 0 to it
        let bound = rough.map(|[_, hi]| [0.0, hi]);
        let s = match Status::judge(e.probability, bound, spec.max_probability) {
            Status::Exceeded => Status::NotShown,
            s => s,
        };
        (bound, s)
    };
    RareRow {
        spec: spec.name.clone(),
        controller: controller.to_string(),
        probability: e.probability,
        cov: e.cov,
        interval95,
        reached: e.reached,
        levels: e.levels.len(),
        runs: e.runs,
        max_probability: spec.max_probability,
        status,
        plain,
    }
}

/// The verdict of a subset simulation: its rows.
pub fn of_rare(rows: Vec<RareRow>) -> Verdict {
    let mut v = Verdict::new(Vec::new(), Vec::new());
    v.rare = rows;
    v
}

fn pct(p: f64) -> String {
    if p.is_finite() {
        format!("{:.2} %", 100.0 * p)
    } else {
        "—".into()
    }
}

fn interval(ci: Option<[f64; 2]>) -> String {
    match ci {
        Some([a, b]) => format!("[{}, {}]", pct(a), pct(b)),
        None => "—".into(),
    }
}

/// A plain-text table, columns padded to their widest cell.
fn text_table(header: &[&str], rows: &[Vec<String>]) -> String {
    let width = |s: &str| s.chars().count();
    let mut widths: Vec<usize> = header.iter().map(|h| width(h)).collect();
    for r in rows {
        for (w, c) in widths.iter_mut().zip(r) {
            *w = (*w).max(width(c));
        }
    }
    let line = |cells: Vec<&str>| {
        let mut s = String::new();
        for (i, (c, w)) in cells.iter().zip(&widths).enumerate() {
            let pad = " ".repeat(w - width(c));
            if i > 0 {
                s.push_str(" | ");
            }
            s.push_str(c);
            s.push_str(&pad);
        }
        s.trim_end().to_string() + "\n"
    };
    let mut out = line(header.to_vec());
    out += &widths
        .iter()
        .map(|w| "-".repeat(*w))
        .collect::<Vec<_>>()
        .join("-|-");
    out.push('\n');
    for r in rows {
        out += &line(r.iter().map(String::as_str).collect());
    }
    out
}

impl Verdict {
    /// The verdict as the short table `hexrobust run` prints; `label` turns a
    /// controller's name into its label.
    pub fn table(&self, label: &dyn Fn(&str) -> String) -> String {
        let mut out = String::from("Verdict\n");
        if let Some(c) = &self.calibration {
            out += &format!(
                "paper's calibration targets met: {} of {}{}\n",
                c.met,
                c.targets,
                if c.unmet.is_empty() {
                    String::new()
                } else {
                    format!(" (not met: {})", c.unmet.join("; "))
                }
            );
        }
        if let Some(s) = &self.switching_gain {
            out += &format!("{}\n", s.status_line);
            out += &format!(
                "switching gain of {}: eta = {:.4} is {:.2} x eta_min (sampled) = {:.4}: {}; counted runs (started outside their band) above the sampled bound and below saturation: {}, violations among them: {}{}\n",
                label(&s.controller),
                s.eta,
                s.eta_over_eta_min_sampled,
                s.eta_min_sampled,
                if !s.bound_admissible {
                    "no admissible eta for the box"
                } else if s.eta_above_eta_min_sampled {
                    "above the bound"
                } else {
                    "NOT above the bound"
                },
                s.runs_above_bound,
                s.violations_above_bound,
                if s.started_inside_band_above_bound.runs > 0 {
                    format!(
                        "; not counted, started inside their band: {} runs, {} violations",
                        s.started_inside_band_above_bound.runs, s.started_inside_band_above_bound.violations
                    )
                } else {
                    String::new()
                }
            );
        }
        if !self.specs.is_empty() {
            let with_point = self.specs.iter().any(|s| s.point.is_some());
            let mut header = vec!["spec"];
            if with_point {
                header.push("point");
            }
            header.extend(["controller", "failures", "P(fail) [95 % CI]", "allowed", "status"]);
            let rows: Vec<Vec<String>> = self
                .specs
                .iter()
                .map(|s| {
                    let mut r = vec![s.spec.clone()];
                    if with_point {
                        r.push(s.point.map_or(String::new(), |p| p.to_string()));
                    }
                    r.extend([
                        label(&s.controller),
                        format!("{}/{}", s.failures, s.instances),
                        format!("{} {}", pct(s.probability), interval(s.ci95)),
                        s.max_probability.map_or("—".into(), pct),
                        format!(
                            "{}{}",
                            s.status.words(),
                            if s.fails_gate() {
                                " (GATE FAILS)"
                            } else if s.gate {
                                " (gate passes)"
                            } else {
                                ""
                            }
                        ),
                    ]);
                    r
                })
                .collect();
            out += &text_table(&header, &rows);
        }
        if !self.win_rates.is_empty() {
            let with_point = self.win_rates.iter().any(|s| s.point.is_some());
            let mut header = vec!["comparison"];
            if with_point {
                header.push("point");
            }
            header.extend(["wins", "win rate [95 % CI]"]);
            let rows: Vec<Vec<String>> = self
                .win_rates
                .iter()
                .map(|w| {
                    let mut r = vec![format!(
                        "{} has the smaller {} than {}",
                        label(&w.b),
                        w.metric,
                        label(&w.a)
                    )];
                    if with_point {
                        r.push(w.point.map_or(String::new(), |p| p.to_string()));
                    }
                    r.extend([
                        format!("{}/{}", w.wins, w.instances),
                        format!("{} {}", pct(w.rate), interval(w.ci95)),
                    ]);
                    r
                })
                .collect();
            out += &text_table(&header, &rows);
        }
        if self.specs.is_empty()
            && self.win_rates.is_empty()
            && self.calibration.is_none()
            && self.switching_gain.is_none()
        {
            out += "nothing to judge: no failure specs, no paired comparison, no calibration targets\n";
        }
        if self.has_gate() {
            out += &format!(
                "gate: {} of {} gated rows fail{}\n",
                self.gate.failed,
                self.gate.gated,
                if self.gate.passed { " (passed)" } else { "" }
            );
        }
        out
    }

    /// One line per row that fails its gate: the spec, the controller (and point), the
    /// interval's upper end against the allowed probability.
    pub fn gate_message(&self, label: &dyn Fn(&str) -> String) -> String {
        self.gate
            .reasons
            .iter()
            .cloned()
            .chain(self.gate_failures().iter().map(|s| {
                format!(
                    "spec \"{}\" under {}{}: {} failures of {}, P(fail) = {} with 95 % upper bound {}, allowed {} ({})",
                    s.spec,
                    label(&s.controller),
                    s.point.map_or(String::new(), |p| format!(" at point {p}")),
                    s.failures,
                    s.instances,
                    pct(s.probability),
                    s.ci95.map_or("—".into(), |c| pct(c[1])),
                    s.max_probability.map_or("—".into(), pct),
                    s.status.words()
                )
            }))
            .collect::<Vec<_>>()
            .join("\n")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(max: Option<f64>, gate: bool) -> Spec {
        Spec {
            name: "leg error over 0.5 mm".into(),
            metric: "peak_leg_error_mm".into(),
            above: Some(0.5),
            below: None,
            max_probability: max,
            gate,
        }
    }

    /// The status follows the interval's upper end against the limit, and the point
    /// estimate for "exceeded"; checked against Clopper–Pearson bounds computed here
    /// from their closed forms.
    #[test]
    fn the_status_is_judged_by_the_upper_confidence_bound() {
        // k = 0 of n: p_hi = 1 − 0.025^{1/n} in closed form
        for n in [1u64, 10, 100, 1000, 100_000] {
            let hi = 1.0 - 0.025f64.powf(1.0 / n as f64);
            let ci = clopper_pearson(0, n, 0.95).unwrap();
            assert!(
                (ci[1] - hi).abs() <= 1e-12 * hi.max(1e-300),
                "n = {n}: {} vs {hi}",
                ci[1]
            );
            // just above and just below the bound
            let s = spec(Some(hi * (1.0 + 1e-9)), true);
            let r = spec_row(&s, "smc", None, 0, n);
            assert_eq!(r.status, Status::Met, "n = {n}: limit above p_hi = {hi}");
            assert!(!r.fails_gate());
            let s = spec(Some(hi * (1.0 - 1e-9)), true);
            let r = spec_row(&s, "smc", None, 0, n);
            assert_eq!(r.status, Status::NotShown, "n = {n}: limit below p_hi = {hi}");
            assert!(r.fails_gate(), "n = {n}");
        }
        // k = n: p_lo = 0.025^{1/n}, p̂ = 1 above any limit below 1
        let r = spec_row(&spec(Some(0.5), true), "pi", None, 10, 10);
        assert_eq!(r.status, Status::Exceeded);
        assert!((r.ci95.unwrap()[0] - 0.025f64.powf(0.1)).abs() < 1e-12);
        // p̂ = 0.05 exactly at the limit: not exceeded, but not shown (p_hi > 0.05)
        let r = spec_row(&spec(Some(0.05), false), "pi", None, 5, 100);
        assert_eq!(r.status, Status::NotShown);
        assert!(!r.fails_gate(), "an ungated spec never fails the gate");
        // no instances: nothing shown
        let r = spec_row(&spec(Some(0.05), true), "pi", None, 0, 0);
        assert_eq!(r.status, Status::NotShown);
        assert!(r.probability.is_nan() && r.ci95.is_none());
        assert!(r.fails_gate());
        // no limit
        assert_eq!(
            spec_row(&spec(None, false), "pi", None, 3, 10).status,
            Status::NoLimit
        );
    }

    /// The gate counts gated rows and fails when any of them is not met.
    #[test]
    fn the_gate_fails_when_any_gated_row_is_not_met() {
        let met = spec_row(&spec(Some(0.5), true), "smc", None, 0, 100);
        let bad = spec_row(&spec(Some(0.01), true), "pi", None, 50, 100);
        let free = spec_row(&spec(Some(0.01), false), "pi", None, 50, 100);
        let v = Verdict::new(vec![met.clone(), free.clone()], Vec::new());
        assert_eq!(
            v.gate,
            Gate {
                gated: 1,
                failed: 0,
                passed: true,
                reasons: Vec::new()
            }
        );
        let v = Verdict::new(vec![met, bad, free], Vec::new());
        assert_eq!(
            v.gate,
            Gate {
                gated: 2,
                failed: 1,
                passed: false,
                reasons: Vec::new()
            }
        );
        assert_eq!(v.gate_failures().len(), 1);
        let msg = v.gate_message(&|n| n.to_uppercase());
        assert!(msg.contains("under PI: 50 failures of 100"), "{msg}");
        assert!(msg.contains("allowed 1.00 % (exceeded)"), "{msg}");
        let table = v.table(&|n| n.to_string());
        assert!(
            table.contains("GATE FAILS") && table.contains("gate passes"),
            "{table}"
        );
        assert!(table.contains("gate: 1 of 2 gated rows fail"), "{table}");
        // no gated spec: no gate line, and it passes
        let v = Verdict::new(Vec::new(), Vec::new());
        assert!(v.gate.passed && !v.has_gate());
        assert!(v.table(&|n| n.to_string()).contains("nothing to judge"));
    }

    fn estimate(probability: f64, cov: f64, reached: bool) -> Estimate {
        Estimate {
            probability,
            cov,
            levels: Vec::new(),
            runs: 1000,
            reached,
            settings: rare::Settings::default(),
            engine: None,
        }
    }

    /// A subset-simulation row is judged on its rough interval; an estimate that is only
    /// an upper bound runs from 0 and is never called exceeded.
    #[test]
    fn a_rare_estimate_is_judged_on_its_rough_interval() {
        let s = spec(Some(1e-3), false);
        // δ = 0.3: the interval [0.54, 1.70] × p
        let r = rare_row(&s, "pi", &estimate(2e-4, 0.3, true), None);
        let [lo, hi] = r.interval95.unwrap();
        assert!(lo < 2e-4 && 2e-4 < hi && hi < 1e-3, "{lo} {hi}");
        assert_eq!(r.status, Status::Met);
        assert_eq!(
            rare_row(&s, "pi", &estimate(8e-4, 0.3, true), None).status,
            Status::NotShown
        );
        assert_eq!(
            rare_row(&s, "pi", &estimate(3e-3, 0.3, true), None).status,
            Status::Exceeded
        );
        // an upper bound above the limit shows nothing; below it, with room, it is met
        let r = rare_row(&s, "pi", &estimate(3e-3, 0.3, false), None);
        assert_eq!(r.status, Status::NotShown);
        assert_eq!(r.interval95.unwrap()[0], 0.0);
        assert_eq!(
            rare_row(&s, "pi", &estimate(1e-5, 0.3, false), None).status,
            Status::Met
        );
        assert_eq!(
            rare_row(&spec(None, false), "pi", &estimate(1e-5, 0.3, true), None).status,
            Status::NoLimit
        );
        // the rows sit in the verdict beside no spec rows: no gate
        let v = of_rare(vec![r]);
        assert!(v.gate.passed && !v.has_gate());
        let j = serde_json::to_value(&v).unwrap();
        assert_eq!(j["rare"][0]["status"], "not_shown");
        assert!(j.get("worst_case").is_none(), "{j}");
    }

    /// The serialised verdict carries a switching-gain study's tallies at its top
    /// level, beside the new keys.
    #[test]
    fn the_bound_tallies_stay_at_the_top_of_the_verdict() {
        let t = gain_study::Tally {
            instances: 9,
            violations: 0,
            started_inside_band: gain_study::Apart::default(),
            not_reached: 1,
            platforms: 3,
            platforms_violating: 0,
            ci95_platforms: clopper_pearson(0, 3, 0.95),
        };
        let mut v = Verdict::new(Vec::new(), Vec::new());
        v.bound_tallies = Some(gain_study::Verdict {
            above_eta_min: t,
            above_eta_min_sampled: t,
            above_eta_min_sampled_unsaturated_path: t,
            below_eta_min: t,
        });
        let j = serde_json::to_value(&v).unwrap();
        assert_eq!(j["above_eta_min_sampled"]["violations"], 0);
        assert_eq!(j["above_eta_min"]["instances"], 9);
        assert_eq!(j["gate"]["passed"], true);
        assert!(j["specs"].as_array().unwrap().is_empty());
        let v = Verdict::new(Vec::new(), Vec::new());
        let j = serde_json::to_value(&v).unwrap();
        assert!(j.get("above_eta_min").is_none(), "{j}");
    }
}
