//! The rare-event report ([`crate::analysis::rare`]): `summary.json` (the
//! [`RareSummary`]: each controller's subset-simulation [`Estimate`] with its levels,
//! plain sampling beside it when asked, and the verdict), the levels figure
//! (`figures/levels.png|svg`: each level's threshold with the spec's marked, and the
//! probability of exceeding it) and `report.html`, every number read from the
//! summary. [`run_and_write`] runs the estimates and writes the report whole.
//!
//! The page opens with the verdict box (each estimate, its coefficient of variation
//! and rough interval against the spec's `max_probability`), then the levels as a
//! table and a figure, the plain Monte Carlo comparison, and the implementation notes.

use super::chart::{figure_html, hline, log_range, sig, Axis, Chart, Mark, McFigure};
use super::figures::GREY;
use super::html::esc;
use super::worst_case::SpecInfo;
use super::{ReportDir, ReportError, SUMMARY_JSON};
use crate::analysis::montecarlo::RunInfo;
use crate::analysis::rare::{self, Estimate, Plain, Settings};
use crate::analysis::verdict::{self, Verdict};
use crate::analysis::Progress;
use crate::engine::BackendChoice;
use crate::model::trajectory::Setpoints;
use crate::study::uncertainty::{MonteCarlo, Spec};
use crate::study::Study;
use plotters::style::RGBColor;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The figure's file name.
pub const LEVELS: &str = "levels";

/// One controller's estimate.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct RareResult {
    pub controller: String,
    pub subset: Estimate,
    /// The rough 95 % interval of the estimate ([`rare::interval`]).
    pub interval95: Option<[f64; 2]>,
    pub plain: Option<Plain>,
}

/// `summary.json` of a subset simulation.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct RareSummary {
    pub study: String,
    pub source: String,
    pub spec: SpecInfo,
    pub settings: Settings,
    /// The plain instances run beside the estimates (`--plain`), if any.
    pub plain_instances: Option<u64>,
    pub verdict: Verdict,
    pub results: Vec<RareResult>,
    pub run: RunInfo,
}

/// What [`run_and_write`] did.
#[derive(Debug)]
pub struct Outcome {
    pub summary: RareSummary,
    pub notices: Vec<String>,
    /// Where the report was installed.
    pub out: PathBuf,
}

/// Estimates `spec`'s failure probability under each of `controllers` (positions in
/// the study's list) by [`rare::estimate`], with `plain` instances of plain sampling
/// beside them when given, and writes the report into `dir`, installed whole or not at
/// all. `progress` gets the plain run's instances (`"plain sampling"`) and each
/// estimate's levels, prefixed with the controller's label.
#[allow(clippy::too_many_arguments)]
pub fn run_and_write(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    spec: &Spec,
    controllers: &[usize],
    settings: &Settings,
    plain: Option<u64>,
    choice: BackendChoice,
    adapter: Option<&str>,
    dir: ReportDir,
    mut progress: impl FnMut(Progress),
) -> Result<Outcome, ReportError> {
    let started = Instant::now();
    let mut engines: Vec<String> = Vec::new();
    let mut notices = Vec::new();
    // plain sampling is tallied as it runs, so any count runs in one batch's memory
    let plain_run = match plain {
        Some(n) => {
            let (tallies, ns, run) = rare::plain_sampling(study, mc, sp, spec, n, choice, adapter, |done| {
                progress(Progress::new("plain sampling", done, n))
            })?;
            engines.push(run.engine.clone());
            notices.extend(ns);
            Some(tallies)
        }
        None => None,
    };
    let mut results = Vec::new();
    let mut rows = Vec::new();
    for &c in controllers {
        let label = study.controllers[c].label();
        let e = rare::estimate(study, mc, sp, spec, c, settings, choice, adapter, &mut |p| {
            progress(Progress::new(format!("{label}: {}", p.stage), p.done, p.total))
        })?;
        if let Some(x) = e
            .engine
            .as_ref()
            .filter(|x| !x.is_empty() && !engines.contains(x))
        {
            engines.push(x.clone());
        }
        let p = plain_run.as_ref().map(|t| t[c].clone());
        let name = study.controllers[c].name.clone();
        rows.push(verdict::rare_row(spec, &name, &e, p.clone()));
        results.push(RareResult {
            controller: name,
            interval95: rare::interval(e.probability, e.cov),
            subset: e,
            plain: p,
        });
    }
    let summary = RareSummary {
        study: study.name.clone(),
        source: study.source.display().to_string(),
        spec: SpecInfo::of(spec),
        settings: *settings,
        plain_instances: plain,
        verdict: verdict::of_rare(rows),
        results,
        run: RunInfo::of(&engines, None, started.elapsed().as_secs_f64(), sp, study.dt_s),
    };
    write(dir.path(), study, &summary)?;
    let out = dir.out().to_path_buf();
    dir.commit()?;
    Ok(Outcome {
        summary,
        notices,
        out,
    })
}

/// Writes the report of `summary` into `dir`: `summary.json`, the figure and
/// `report.html`.
pub fn write(dir: &Path, study: &Study, summary: &RareSummary) -> Result<(), ReportError> {
    super::write_single_figure_report(dir, study, summary, levels_figure(study, summary), |fig, png| {
        page(study, summary, fig, png)
    })
}

fn label_of(study: &Study, name: &str) -> String {
    super::controller_label(study, name)
}

fn color_of(study: &Study, name: &str) -> RGBColor {
    super::controller_colour(study, name)
}

/// The metric's value at a threshold `margin` on the margin, where the spec has one
/// bound (`above + b` or `below − b`); with two bounds the margin is the larger of two
/// distances and maps to no single value.
pub fn metric_threshold(spec: &SpecInfo, margin: f64) -> Option<f64> {
    match (spec.above, spec.below) {
        (Some(a), None) => Some(a + margin),
        (None, Some(b)) => Some(b - margin),
        _ => None,
    }
}

/// `P(Y > b_j)` after each level: the running product of the conditional fractions.
pub fn exceedance(e: &Estimate) -> Vec<f64> {
    let mut p = 1.0;
    e.levels
        .iter()
        .map(|l| {
            p *= l.probability;
            p
        })
        .collect()
}

fn unit_words(u: &str) -> Option<&str> {
    (!(u.is_empty() || u == "count" || u.starts_with("fraction"))).then_some(u)
}

fn sci(p: f64) -> String {
    if !p.is_finite() {
        "—".into()
    } else if p == 0.0 {
        "0".into()
    } else {
        format!("{p:.3e}")
    }
}

/// The levels figure: per controller, the thresholds and the probability of exceeding
/// them.
fn levels_figure(study: &Study, s: &RareSummary) -> McFigure {
    let in_metric = metric_threshold(&s.spec, 0.0).is_some();
    let unit = unit_words(&s.spec.unit);
    let y_label = match (in_metric, unit) {
        (true, Some(u)) => format!("{} threshold ({u})", s.spec.metric),
        (true, None) => format!("{} threshold", s.spec.metric),
        (false, Some(u)) => format!("threshold on the margin ({u})"),
        (false, None) => "threshold on the margin".into(),
    };
    let spec_line = metric_threshold(&s.spec, 0.0).unwrap_or(0.0);
    let mut charts = Vec::new();
    for r in &s.results {
        let color = color_of(study, &r.controller);
        let e = &r.subset;
        let lmax = (e.levels.len().saturating_sub(1)).max(1) as f64;
        let x = (-0.3, lmax + 0.3);
        let th: Vec<(f64, f64)> = e
            .levels
            .iter()
            .enumerate()
            .map(|(j, l)| {
                (
                    j as f64,
                    metric_threshold(&s.spec, l.threshold).unwrap_or(l.threshold),
                )
            })
            .filter(|p| p.1.is_finite())
            .collect();
        let (mut lo, mut hi) = (spec_line, spec_line);
        for p in &th {
            lo = lo.min(p.1);
            hi = hi.max(p.1);
        }
        let pad = ((hi - lo) * 0.1).max(1e-6 * hi.abs().max(1e-3));
        let who = label_of(study, &r.controller);
        charts.push(Chart {
            title: format!("{who}: threshold per level"),
            x: Axis::counts("level (0: plain sampling)", x),
            y: Axis::linear(y_label.clone(), (lo - pad, hi + pad)),
            marks: vec![
                Mark::Line {
                    label: String::new(),
                    color,
                    points: th.clone(),
                    dashed: false,
                    width: 2,
                },
                Mark::Dots {
                    label: "level threshold b_j".into(),
                    color,
                    points: th,
                    radius: 5,
                },
                hline("the spec's threshold", RGBColor(207, 34, 46), spec_line, x),
            ],
        });
        let ex: Vec<(f64, f64)> = exceedance(e)
            .iter()
            .enumerate()
            .map(|(j, p)| (j as f64, *p))
            .filter(|p| p.1 > 0.0)
            .collect();
        let mut ps: Vec<f64> = ex.iter().map(|p| p.1).collect();
        ps.extend(s.spec.max_probability.filter(|p| *p > 0.0));
        ps.extend(r.plain.as_ref().map(|p| p.probability).filter(|p| *p > 0.0));
        let range = ps.iter().copied().fold(None, |acc: Option<(f64, f64)>, p| {
            Some(acc.map_or((p, p), |(a, b)| (a.min(p), b.max(p))))
        });
        let mut marks = vec![
            Mark::Line {
                label: String::new(),
                color,
                points: ex.clone(),
                dashed: false,
                width: 2,
            },
            Mark::Dots {
                label: "P(margin > b_j)".into(),
                color,
                points: ex,
                radius: 5,
            },
        ];
        if let Some(m) = s.spec.max_probability.filter(|p| *p > 0.0) {
            marks.push(hline("allowed probability", RGBColor(207, 34, 46), m, x));
        }
        if let Some(p) = r.plain.as_ref().filter(|p| p.probability > 0.0) {
            marks.push(hline("plain sampling's estimate", GREY, p.probability, x));
        }
        charts.push(Chart {
            title: format!("{who}: probability of exceeding each threshold"),
            x: Axis::counts("level (0: plain sampling)", x),
            y: Axis::log("probability", log_range(range)),
            marks,
        });
    }
    let rows = s.results.len().max(1);
    McFigure {
        name: LEVELS.into(),
        title: "Subset simulation's levels".into(),
        caption: format!(
            "Left: each level's threshold b_j, the (1 − p₀) quantile of the level's margins ({}), with the spec's threshold ({}, red dashed): the levels climb towards it and the last one is the spec's own when it is reached. Right: the probability of exceeding each level's threshold, the product of the conditional fractions so far (log scale){}{}.",
            if in_metric {
                format!("shown as the value of {} it corresponds to", s.spec.metric)
            } else {
                "on the margin, the spec having two bounds".to_string()
            },
            s.spec.criterion,
            if s.spec.max_probability.is_some() {
                ", with the allowed probability (red dashed)"
            } else {
                ""
            },
            if s.plain_instances.is_some() {
                " and plain sampling's estimate where it found a failure (grey dashed)"
            } else {
                ""
            }
        ),
        charts,
        cols: 2,
        height: (400 * rows as u32).clamp(400, 1800),
    }
}

fn levels_table(s: &RareSummary, r: &RareResult) -> String {
    let in_metric = metric_threshold(&s.spec, 0.0).is_some();
    let unit = unit_words(&s.spec.unit).map_or(String::new(), |u| format!(" ({u})"));
    let mut h = format!(
        "<table class=\"rare-levels\"><tr><th>level</th><th>threshold on the margin{unit}</th>{}<th>conditional probability p_j</th><th>P(margin &gt; b_j)</th><th>chain correlation γ_j</th><th>δ_j</th><th>acceptance</th></tr>\n",
        if in_metric {
            format!("<th>{}{unit} at the threshold</th>", esc(&s.spec.metric))
        } else {
            String::new()
        }
    );
    for (j, (l, p)) in r.subset.levels.iter().zip(exceedance(&r.subset)).enumerate() {
        let _ = write!(
            h,
            "<tr><td class=\"num\">{j}</td><td class=\"num\">{}</td>",
            sig(l.threshold)
        );
        if in_metric {
            let _ = write!(
                h,
                "<td class=\"num\">{}</td>",
                metric_threshold(&s.spec, l.threshold).map_or("—".into(), sig)
            );
        }
        let _ = writeln!(
            h,
            "<td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{:.2}</td><td class=\"num\">{:.3}</td><td class=\"num\">{}</td></tr>",
            sig(l.probability),
            sci(p),
            l.gamma,
            l.cov,
            l.acceptance.map_or("—".into(), |a| format!("{:.1} %", 100.0 * a))
        );
    }
    h.push_str("</table>\n");
    h
}

fn plain_table(study: &Study, s: &RareSummary) -> String {
    let mut h = String::from("<table class=\"rare-plain\"><tr><th>controller</th><th>failures k/n</th><th>P(fail) [95 % Clopper–Pearson]</th><th>subset simulation</th><th>subset runs</th><th>what the sample resolves</th></tr>\n");
    for r in &s.results {
        let Some(p) = &r.plain else {
            continue;
        };
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td class=\"num\">{}/{}</td><td class=\"num\">{}{}</td><td class=\"num\">{}{}</td><td class=\"num\">{}</td><td>{}</td></tr>",
            esc(&label_of(study, &r.controller)),
            p.failures,
            p.instances,
            sci(p.probability),
            p.ci95.map_or(String::new(), |[a, b]| format!(" [{}, {}]", sci(a), sci(b))),
            if r.subset.reached { "" } else { "≤ " },
            sci(r.subset.probability),
            r.subset.runs,
            esc(p.resolution.as_deref().unwrap_or("resolved: at least 5 failures"))
        );
    }
    h.push_str("</table>\n<p class=\"note\">Plain sampling runs the study's first n instances (its sampler built for n instances, as <code>hexrobust run --instances n</code> would); subset simulation's level 0 is the study's first N (its sampler built for N). A diverged run fails.</p>\n");
    h
}

fn page(study: &Study, s: &RareSummary, fig: &McFigure, png: &[u8]) -> String {
    let label = |n: &str| label_of(study, n);
    let mut h = format!(
        "<h1>{name}: a failure too rare to sample — spec “{spec}”</h1>",
        name = esc(&study.name),
        spec = esc(&s.spec.name),
    );
    let mut notes = vec![format!(
        "The spec fails where {} (a diverged run fails).",
        s.spec.criterion
    )];
    if s.spec.max_probability.is_none() {
        notes.push("The spec gives no max_probability, so there is no limit to judge against.".into());
    }
    h.push_str(&super::verdict::html(&s.verdict, &label, &notes));
    if !study.description.is_empty() {
        let _ = writeln!(h, "<p class=\"meta\">{}</p>", esc(&study.description));
    }
    let _ = writeln!(
        h,
        "<p class=\"meta\">Subset simulation: N = {} samples per level, p₀ = {}, at most {} levels, proposal σ = {}, seed {}; over {:.3} s of the path.</p>",
        s.settings.per_level,
        s.settings.p0,
        s.settings.max_levels,
        s.settings.proposal_sd,
        s.settings.seed,
        s.run.duration_s
    );
    h.push_str("<h2 id=\"levels\">Levels</h2>\n");
    for r in &s.results {
        let e = &r.subset;
        let _ = writeln!(
            h,
            "<h3>{}</h3><p>P(fail) = <b>{}{}</b> (δ {:.2}) after {} levels and {} runs{}.</p>",
            esc(&label(&r.controller)),
            if e.reached { "" } else { "≤ " },
            sci(e.probability),
            e.cov,
            e.levels.len(),
            e.runs,
            if e.reached {
                String::new()
            } else {
                format!(
                    "; the last threshold, {} on the margin, did not reach the spec's: the estimate is the probability of exceeding it, an upper bound of P(fail)",
                    e.levels.last().map_or("—".into(), |l| sig(l.threshold))
                )
            }
        );
        h.push_str(&levels_table(s, r));
    }
    h.push_str(&figure_html(fig, "R1", png));
    if s.plain_instances.is_some() {
        h.push_str("<h2 id=\"plain\">Plain Monte Carlo</h2>\n");
        h.push_str(&plain_table(study, s));
    }
    h.push_str("<h2 id=\"implementation\">Implementation notes</h2>\n");
    let _ = writeln!(
        h,
        "<p class=\"meta\">Engine: {}; {:.1} s in all, {} control steps ({:.3} s of the path). Study file: <code>{}</code>. Written by hexrobust {}.</p>",
        esc(&s.run.engine),
        s.run.seconds,
        s.run.control_steps,
        s.run.duration_s,
        esc(&s.source),
        env!("CARGO_PKG_VERSION")
    );
    h.push_str(
        "<p class=\"note\">Au and Beck (2001): level 0 is plain sampling of the study's first N instances; each threshold b_j is the (1 − p₀) quantile of the level's margins, and the N p₀ samples above it seed Markov chains of 1/p₀ states that sample the platforms beyond it by the modified Metropolis algorithm in the standard normal image of the sampler's cube, the noise draw proposed afresh at each step. \
         P(fail) is the product of the levels' fractions; δ² = Σ (1 − p_j)/(N p_j) (1 + γ_j), γ_j from the chains' correlation (Au and Beck's eqs 25–29), which takes the levels as uncorrelated. \
         Ties in the margin are broken by the accumulated leg error so the levels can move across a flat margin. Source: <code>src/analysis/rare.rs</code>.</p>\n",
    );
    let _ = writeln!(
        h,
        "<p class=\"note\">Every number is in <code>{SUMMARY_JSON}</code> (each estimate's levels as <code>results[].subset.levels</code>).</p>"
    );
    super::html::document(&format!("{} — rare failures", study.name), &h)
}

/// The terminal's lines: per controller, the estimate, its levels and plain sampling.
pub fn table(study: &Study, s: &RareSummary) -> String {
    let mut t = String::new();
    for r in &s.results {
        let e = &r.subset;
        let _ = writeln!(
            t,
            "{} under {}: P(fail) = {:.3e} by subset simulation (coefficient of variation {:.2}; {} levels of {} runs, {} runs){}",
            s.spec.name,
            label_of(study, &r.controller),
            e.probability,
            e.cov,
            e.levels.len(),
            e.settings.per_level,
            e.runs,
            if e.reached {
                String::new()
            } else {
                format!(
                    "; the last threshold {:.4} did not reach the spec's: an upper bound",
                    e.levels.last().map_or(f64::NAN, |l| l.threshold)
                )
            }
        );
        let lv: Vec<String> = e
            .levels
            .iter()
            .map(|l| format!("{:.4} ({:.3}, γ {:.2})", l.threshold, l.probability, l.gamma))
            .collect();
        let _ = writeln!(
            t,
            "  thresholds on the margin (conditional probability, chain correlation): {}",
            lv.join(", ")
        );
        if let Some(p) = &r.plain {
            let ci = p
                .ci95
                .map_or(String::new(), |[lo, hi]| format!(" [{lo:.2e}, {hi:.2e}]"));
            let _ = writeln!(
                t,
                "  plain sampling: {}/{} = {:.3e}{ci}{}",
                p.failures,
                p.instances,
                p.probability,
                p.resolution.as_ref().map_or(String::new(), |r| format!("; {r}"))
            );
        }
    }
    t
}
