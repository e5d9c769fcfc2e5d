//! The worst-case search's report ([`crate::analysis::worst_case`]): `summary.json`
//! (the [`WorstSummary`]: every search's [`WorstCase`] with the box it searched and the
//! verdict), the convergence figure (`figures/convergence.png|svg`: the best margin per
//! generation of each search, with the population's median and interquartile range)
//! and `report.html`, every number read from the summary. [`run_and_write`] runs the
//! searches and writes the report whole.
//!
//! The page opens with the verdict box (each searched spec under each controller:
//! the found platform's metric and margin against the sample's worst, and whether a
//! platform inside the box fails the spec), then the found platforms' parameters with
//! where each sits in its range, the convergence trace, the found platforms under
//! every controller, the noise replicates, and the implementation notes.

use super::chart::{figure_html, hline, sig, unit, Axis, Chart, Mark, McFigure};
use super::figures::GREY;
use super::html::esc;
use super::montecarlo::distribution_words;
use super::{ReportDir, ReportError, SUMMARY_JSON};
use crate::analysis::design::search_box;
use crate::analysis::montecarlo::{Row, RunInfo};
use crate::analysis::verdict::{self, Verdict};
use crate::analysis::worst_case::{self, Settings, WorstCase};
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
pub const CONVERGENCE: &str = "convergence";

/// A failure spec as the reports of `worst` and `rare` state it.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SpecInfo {
    pub name: String,
    pub metric: String,
    /// The metric's unit (empty for a fraction or a count).
    pub unit: String,
    pub above: Option<f64>,
    pub below: Option<f64>,
    pub max_probability: Option<f64>,
    /// The failure condition in words: `peak_leg_error_mm > 0.5 mm`.
    pub criterion: String,
}

impl SpecInfo {
    pub fn of(spec: &Spec) -> SpecInfo {
        let u = unit(&spec.metric);
        let with = |t: f64| {
            if u.is_empty() || u == "count" || u.starts_with("fraction") {
                format!("{t}")
            } else {
                format!("{t} {u}")
            }
        };
        let mut parts = Vec::new();
        if let Some(a) = spec.above {
            parts.push(format!("{} > {}", spec.metric, with(a)));
        }
        if let Some(b) = spec.below {
            parts.push(format!("{} < {}", spec.metric, with(b)));
        }
        SpecInfo {
            name: spec.name.clone(),
            metric: spec.metric.clone(),
            unit: u.to_string(),
            above: spec.above,
            below: spec.below,
            max_probability: spec.max_probability,
            criterion: parts.join(" or "),
        }
    }
}

/// One sampled column's range in the search box, in the study's units.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct BoxRange {
    pub column: String,
    pub unit: String,
    /// The distribution, in words.
    pub distribution: String,
    pub lo: f64,
    pub hi: f64,
    /// Whether the range is the distribution's support (else its 0.135 % and 99.865 %
    /// quantiles, μ ± 3σ for a normal).
    pub support: bool,
    /// The sampler coordinates of `lo` and `hi`.
    pub u: [f64; 2],
}

/// The search box of a study in the study's units: one range per sampled column.
pub fn box_ranges(mc: &MonteCarlo) -> Vec<BoxRange> {
    let b = search_box(mc);
    let mut out = Vec::with_capacity(b.len());
    let mut d = 0;
    for p in &mc.params {
        let words = distribution_words(p);
        for column in p.columns() {
            let [a, z] = b[d];
            out.push(BoxRange {
                unit: unit(&column).to_string(),
                column,
                distribution: words.clone(),
                lo: p.distribution.quantile(a),
                hi: p.distribution.quantile(z),
                support: a == 0.0 && z == 1.0,
                u: [a, z],
            });
            d += 1;
        }
    }
    out
}

/// The run the search started from (`--against`).
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Against {
    /// Its report directory.
    pub dir: String,
    /// Its instance count (the sampler's).
    pub instances: u64,
    /// Its rows read.
    pub rows: usize,
}

/// Why a report directory given to `--against` cannot be compared with the search:
/// the message names the directory, what differs, and the fix.
#[derive(Debug, thiserror::Error)]
#[error("--against {}: {what} (fix: {fix})", dir.display())]
pub struct AgainstError {
    pub dir: PathBuf,
    pub what: String,
    pub fix: String,
}

/// The rows of the run in `dir` (a report directory of `hexrobust run` with
/// `instances.csv`) that a search of `study` over `setpoints` for `spec` starts from,
/// and the instance count its sampler placed them by. The run must be of the same
/// study (its name and its resolved study's SHA-256 in `summary.json`), over the same
/// control steps, with the same seed, controllers and spec; each mismatch is refused
/// naming what differs, and the first row's parameters must be the sampler's.
pub fn read_against(
    dir: &Path,
    study: &Study,
    mc: &MonteCarlo,
    spec: &Spec,
    setpoints: &Setpoints,
) -> Result<(Vec<Row>, u64), AgainstError> {
    let refuse = |what: String, fix: &str| AgainstError {
        dir: dir.to_path_buf(),
        what,
        fix: fix.to_string(),
    };
    let rerun = format!(
        "give the report directory of a `hexrobust run` of {} with the same flags (--set, --duration-s), or run it again into a directory of its own",
        study.source.display()
    );
    let summary_path = dir.join(SUMMARY_JSON);
    // a regular file of bounded size, read without waiting on a FIFO
    let text = crate::study::input::read_input_text(
        &summary_path,
        crate::study::input::MAX_JSON_BYTES,
        "a run's summary.json",
    )
    .map_err(|e| {
        refuse(
            format!("cannot read {}: {}", summary_path.display(), e.reason()),
            "give the report directory of a `hexrobust run` of this study (it holds summary.json and instances.csv)",
        )
    })?;
    let s: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| refuse(format!("{} is not JSON: {e}", summary_path.display()), &rerun))?;
    let field = |k: &str| s.get(k).and_then(|v| v.as_str());
    match field("study") {
        Some(name) if name == study.name => {}
        Some(name) => {
            return Err(refuse(
                format!("is a run of study `{name}`, not of `{}`", study.name),
                &rerun,
            ))
        }
        None => {
            return Err(refuse(
                format!(
                    "{} names no study: it is not a report of `hexrobust run`",
                    summary_path.display()
                ),
                &rerun,
            ))
        }
    }
    if s.get("instances").is_none() || s.get("seed").is_none() {
        return Err(refuse(
            format!(
                "{} is not a Monte Carlo run's (it has no instances and seed)",
                summary_path.display()
            ),
            &rerun,
        ));
    }
    if let Some(seed) = s.get("seed").and_then(|v| v.as_u64()) {
        if seed != u64::from(mc.seed) {
            return Err(refuse(
                format!(
                    "its run used seed {seed}, the search's study has seed {}",
                    mc.seed
                ),
                &format!("give the search --set montecarlo.seed={seed}, or run the study again"),
            ));
        }
    }
    let steps = s.pointer("/run/control_steps").and_then(|v| v.as_u64());
    if steps.is_some_and(|n| n != setpoints.len() as u64) {
        let run_s = s
            .pointer("/run/duration_s")
            .and_then(|v| v.as_f64())
            .unwrap_or(f64::NAN);
        let here_s = (setpoints.len() - 1) as f64 * study.dt_s;
        return Err(refuse(
            format!("its run lasted {run_s} s of the path, the search {here_s} s"),
            &format!("give the search --duration-s {run_s} (or the run's own flags), or run the study again over {here_s} s"),
        ));
    }
    if let Some(list) = s.get("controllers").and_then(|v| v.as_array()) {
        let theirs: Vec<&str> = list.iter().filter_map(|c| c.get("name")?.as_str()).collect();
        let ours: Vec<&str> = study.controllers.iter().map(|c| c.name.as_str()).collect();
        if theirs != ours {
            return Err(refuse(
                format!(
                    "its run compared the controllers {}, the study has {}",
                    theirs.join(", "),
                    ours.join(", ")
                ),
                &rerun,
            ));
        }
        let specs: Vec<&str> = list
            .first()
            .and_then(|c| c.get("failures")?.as_array())
            .map(|f| f.iter().filter_map(|x| x.get("spec")?.as_str()).collect())
            .unwrap_or_default();
        if !specs.contains(&spec.name.as_str()) {
            return Err(refuse(
                format!(
                    "its run has no spec `{}` (it has: {})",
                    spec.name,
                    if specs.is_empty() {
                        "none".to_string()
                    } else {
                        specs.join(", ")
                    }
                ),
                &rerun,
            ));
        }
    }
    let sha = super::provenance::study_sha256(study);
    if field("study_sha256").is_some_and(|h| h != sha) {
        return Err(refuse(
            format!(
                "its run is of another version of study `{}`: the resolved study's SHA-256 differs (a value in the file or a parent, a CSV path or a --set changed)",
                study.name
            ),
            &rerun,
        ));
    }
    let csv = dir.join(crate::analysis::shards::INSTANCES_CSV);
    let rows =
        crate::analysis::montecarlo::read_csv(&csv, study, mc).map_err(|e| refuse(e.to_string(), &rerun))?;
    let n = rows.iter().map(|r| r.index + 1).max().unwrap_or(0);
    let Some(first) = rows.first() else {
        return Err(refuse(format!("{}: no instance rows", csv.display()), &rerun));
    };
    let sampler = mc.sampler(n).map_err(|e| refuse(e.to_string(), &rerun))?;
    let (_, values) = mc.instance_at(
        &sampler.point(first.index),
        &study.nominal_instance(),
        first.index as u32,
    );
    if values != first.values {
        return Err(refuse(
            format!(
                "{}: instance {}'s parameters are not what this study's sampler gives for {n} instances (was the run made with another seed, study or instance count?)",
                csv.display(),
                first.index
            ),
            &rerun,
        ));
    }
    Ok((rows, n))
}

/// One search: what [`worst_case::search`] found, and the sampled worst instance's
/// parameter values (column order) when the search started from a run.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Searched {
    #[serde(flatten)]
    pub found: WorstCase,
    pub sampled_worst_values: Option<Vec<f64>>,
}

/// `summary.json` of a worst-case search.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct WorstSummary {
    pub study: String,
    pub source: String,
    pub spec: SpecInfo,
    pub settings: Settings,
    pub against: Option<Against>,
    /// The box searched, one range per sampled column in [`MonteCarlo::columns`] order.
    #[serde(rename = "box")]
    pub search_box: Vec<BoxRange>,
    pub verdict: Verdict,
    /// One search per controller, in the order searched.
    pub results: Vec<Searched>,
    pub run: RunInfo,
}

/// What [`run_and_write`] did.
#[derive(Debug)]
pub struct Outcome {
    pub summary: WorstSummary,
    /// Where the report was installed.
    pub out: PathBuf,
}

/// Searches the worst platform for `spec` under each of `controllers` (positions in
/// the study's list) by [`worst_case::search`], starting from `sample` (the rows of a
/// run of the same study, its instance count and its directory) when given, and
/// writes the report into `dir`, installed whole or not at all. `progress` gets each
/// search's progress, its stage prefixed with the controller's label.
#[allow(clippy::too_many_arguments)]
pub fn run_and_write(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    spec: &Spec,
    controllers: &[usize],
    settings: &Settings,
    sample: Option<(&[Row], u64, &Path)>,
    choice: BackendChoice,
    adapter: Option<&str>,
    dir: ReportDir,
    mut progress: impl FnMut(Progress),
) -> Result<Outcome, ReportError> {
    let started = Instant::now();
    let mut results = Vec::new();
    let mut engines: Vec<String> = Vec::new();
    for &c in controllers {
        let label = study.controllers[c].label();
        let w = worst_case::search(
            study,
            mc,
            sp,
            spec,
            c,
            settings,
            sample.map(|(r, n, _)| (r, n)),
            choice,
            adapter,
            &mut |p| progress(Progress::new(format!("{label}: {}", p.stage), p.done, p.total)),
        )?;
        if !w.engine.is_empty() && !engines.contains(&w.engine) {
            engines.push(w.engine.clone());
        }
        let sampled_worst_values = w.sampled_worst.as_ref().and_then(|s| {
            sample.and_then(|(rows, _, _)| {
                rows.iter()
                    .find(|r| r.index == s.instance)
                    .map(|r| r.values.clone())
            })
        });
        results.push(Searched {
            found: w,
            sampled_worst_values,
        });
    }
    let found: Vec<WorstCase> = results.iter().map(|s| s.found.clone()).collect();
    let summary = WorstSummary {
        study: study.name.clone(),
        source: study.source.display().to_string(),
        spec: SpecInfo::of(spec),
        settings: *settings,
        against: sample.map(|(rows, n, d)| Against {
            dir: d.display().to_string(),
            instances: n,
            rows: rows.len(),
        }),
        search_box: box_ranges(mc),
        verdict: verdict::of_worst_case(&found),
        results,
        run: RunInfo::of(&engines, None, started.elapsed().as_secs_f64(), sp, study.dt_s),
    };
    write(dir.path(), study, &summary)?;
    let out = dir.out().to_path_buf();
    dir.commit()?;
    Ok(Outcome { summary, out })
}

/// Writes the report of `summary` into `dir`: `summary.json`, the figure and
/// `report.html`.
pub fn write(dir: &Path, study: &Study, summary: &WorstSummary) -> Result<(), ReportError> {
    super::write_single_figure_report(dir, study, summary, convergence(study, summary), |fig, png| {
        page(study, summary, fig, png)
    })
}

fn label_of(study: &Study, name: &str) -> String {
    super::controller_label(study, name)
}

fn color_of(study: &Study, name: &str) -> RGBColor {
    super::controller_colour(study, name)
}

/// A quantity with its unit (none for a fraction or a count).
fn with_unit(v: f64, u: &str) -> String {
    if v == f64::INFINITY {
        return "+∞ (diverged)".into();
    }
    if u.is_empty() || u == "count" || u.starts_with("fraction") {
        sig(v)
    } else {
        format!("{} {u}", sig(v))
    }
}

fn signed(v: f64, u: &str) -> String {
    let t = with_unit(v, u);
    if v.is_finite() && v >= 0.0 {
        format!("+{t}")
    } else {
        t.replacen('-', "−", 1)
    }
}

/// The y range of finite values, with 0 in it, padded by 8 %.
fn y_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (0.0f64, 0.0f64);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    let pad = ((hi - lo) * 0.08).max(1e-6 * hi.abs().max(lo.abs()).max(1e-3));
    (lo - pad, hi + pad)
}

/// The convergence figure: one chart per search.
fn convergence(study: &Study, s: &WorstSummary) -> McFigure {
    let u = &s.spec.unit;
    let y_label = if u.is_empty() || u == "count" || u.starts_with("fraction") {
        format!("margin to the spec ({}; positive fails)", s.spec.metric)
    } else {
        format!("margin to the spec ({u}; positive fails)")
    };
    let mut charts = Vec::new();
    let mut diverged = Vec::new();
    for r in &s.results {
        let w = &r.found;
        let color = color_of(study, &w.controller);
        let gmax = w.trace.last().map_or(1, |g| g.generation).max(1) as f64;
        let finite = |f: fn(&worst_case::Generation) -> f64| -> Vec<(f64, f64)> {
            w.trace
                .iter()
                .map(|g| (g.generation as f64, f(g)))
                .filter(|p| p.1.is_finite())
                .collect()
        };
        let band: Vec<(f64, f64, f64)> = w
            .trace
            .iter()
            .filter(|g| g.lower_quartile.is_finite() && g.upper_quartile.is_finite())
            .map(|g| (g.generation as f64, g.lower_quartile, g.upper_quartile))
            .collect();
        if w.trace.iter().any(|g| !g.best.is_finite()) {
            diverged.push(label_of(study, &w.controller));
        }
        let sampled = w.sampled_worst.as_ref().map(|x| x.margin);
        let y = y_range(
            w.trace
                .iter()
                .flat_map(|g| [g.best, g.median, g.lower_quartile, g.upper_quartile])
                .chain(sampled),
        );
        let mut marks = vec![
            Mark::Band {
                label: "population's interquartile range".into(),
                color,
                points: band,
            },
            Mark::Line {
                label: "population's median".into(),
                color,
                points: finite(|g| g.median),
                dashed: true,
                width: 2,
            },
            Mark::Line {
                label: "best member".into(),
                color,
                points: finite(|g| g.best),
                dashed: false,
                width: 3,
            },
            hline("spec threshold (margin 0)", RGBColor(0, 0, 0), 0.0, (0.0, gmax)),
        ];
        if let Some(m) = sampled.filter(|m| m.is_finite()) {
            marks.push(hline("the sample's worst", GREY, m, (0.0, gmax)));
        }
        charts.push(Chart {
            title: format!("{} under {}", s.spec.name, label_of(study, &w.controller)),
            x: Axis::counts("generation (0: the first population)", (0.0, gmax)),
            y: Axis::linear(y_label.clone(), y),
            marks,
        });
    }
    let n = charts.len().max(1);
    McFigure {
        name: CONVERGENCE.into(),
        title: "Convergence of the worst-case search".into(),
        caption: format!(
            "The spec margin of the best member of the population after each generation (solid; it never decreases), the population's median (dashed) and interquartile range (band), for each controller's search of {} members over {} generations; the black dashed line is the spec's threshold (above it the platform fails){}.{}",
            s.settings.population,
            s.settings.generations,
            if s.against.is_some() {
                ", the grey one the margin of the sample's worst instance, which seeds the first population"
            } else {
                ""
            },
            if diverged.is_empty() {
                String::new()
            } else {
                format!(
                    " Under {} a member diverged (margin +∞): those points are off the chart.",
                    diverged.join(", ")
                )
            }
        ),
        charts,
        cols: n.min(2),
        height: (420 * n.div_ceil(2) as u32).clamp(420, 1800),
    }
}

/// Where `u` sits in `[a, z]`, as a bar and in words.
fn position_cell(u: f64, [a, z]: [f64; 2]) -> String {
    let f = if z > a {
        ((u - a) / (z - a)).clamp(0.0, 1.0)
    } else {
        0.5
    };
    let words = if u <= a + 1e-9 {
        "at lower limit".to_string()
    } else if u >= z - 1e-9 {
        "at upper limit".to_string()
    } else {
        format!("{:.0} % of the range", 100.0 * f)
    };
    format!(
        "<td><span style=\"display:inline-block;width:8em;height:0.8em;background:#eee;border:1px solid #bbb;position:relative;vertical-align:middle\"><span style=\"position:absolute;left:calc({:.1}% - 2px);top:-0.2em;width:4px;height:1.2em;background:#b35900\"></span></span> {}</td>",
        100.0 * f,
        esc(&words)
    )
}

fn parameters_table(s: &WorstSummary, r: &Searched) -> String {
    let w = &r.found;
    let sampled = r.sampled_worst_values.as_ref();
    let mut h = String::from(
        "<table class=\"worst-parameters\"><tr><th>parameter (column)</th><th>unit</th><th>box: low</th><th>box: high</th><th>found</th><th>where in the box</th>",
    );
    if sampled.is_some() {
        h.push_str("<th>the sample's worst</th>");
    }
    h.push_str("</tr>\n");
    for (d, b) in s.search_box.iter().enumerate() {
        let value = w.platform.parameters.get(d).map_or(f64::NAN, |p| p.1);
        let u = w.platform.u.get(d).copied().unwrap_or(f64::NAN);
        let _ = write!(
            h,
            "<tr><td class=\"key\">{}</td><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}{}</td><td class=\"num\">{}</td>{}",
            esc(&b.column),
            esc(if b.unit.is_empty() { "—" } else { &b.unit }),
            sig(b.lo),
            sig(b.hi),
            if b.support { "" } else { " (±3σ)" },
            sig(value),
            position_cell(u, b.u),
        );
        if let Some(v) = sampled {
            let _ = write!(
                h,
                "<td class=\"num\">{}</td>",
                v.get(d).map_or("—".into(), |x| sig(*x))
            );
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n");
    h
}

fn every_controller_table(study: &Study, s: &WorstSummary) -> String {
    let names: Vec<&str> = s
        .results
        .first()
        .map(|r| {
            r.found
                .every_controller
                .iter()
                .map(|u| u.controller.as_str())
                .collect()
        })
        .unwrap_or_default();
    let u = &s.spec.unit;
    let mut h = String::from(
        "<table class=\"worst-every-controller\"><tr><th>platform found by the search under</th>",
    );
    for n in &names {
        let _ = write!(
            h,
            "<th>{}: {} (margin)</th>",
            esc(&label_of(study, n)),
            esc(&s.spec.metric)
        );
    }
    h.push_str("</tr>\n");
    for r in &s.results {
        let _ = write!(h, "<tr><td>{}</td>", esc(&label_of(study, &r.found.controller)));
        for c in &r.found.every_controller {
            let tag = if c.diverged {
                " — diverged"
            } else if c.fails {
                " — fails"
            } else {
                ""
            };
            let bold = c.controller == r.found.controller;
            let _ = write!(
                h,
                "<td class=\"num{}\">{} ({}){}</td>",
                if bold { " strong" } else { "" },
                esc(&with_unit(c.metric, u)),
                esc(&signed(c.margin, u)),
                tag
            );
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n<p class=\"note\">Each row is the platform one search found, run under every controller of the study with the same noise draw; the searched controller's own cell is in bold. A platform that is the worst for one controller need not be for another.</p>\n");
    h
}

fn replicates_table(study: &Study, s: &WorstSummary) -> String {
    let u = &s.spec.unit;
    let sampled = s.results.iter().any(|r| {
        r.found
            .replicates
            .as_ref()
            .is_some_and(|x| x.sampled_mean_margin.is_some())
    });
    let mut h = String::from("<table class=\"worst-replicates\"><tr><th>search under</th><th>other noise draws</th><th>found: mean margin</th><th>found: smallest margin</th>");
    if sampled {
        h.push_str("<th>sample's worst: mean margin</th><th>sample's worst: largest margin</th>");
    }
    h.push_str("</tr>\n");
    for r in &s.results {
        let Some(x) = &r.found.replicates else {
            continue;
        };
        let _ = write!(
            h,
            "<tr><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>",
            esc(&label_of(study, &r.found.controller)),
            x.draws,
            esc(&signed(x.found_mean_margin, u)),
            esc(&signed(x.found_min_margin, u)),
        );
        if sampled {
            let _ = write!(
                h,
                "<td class=\"num\">{}</td><td class=\"num\">{}</td>",
                esc(&x.sampled_mean_margin.map_or("—".into(), |m| signed(m, u))),
                esc(&x.sampled_max_margin.map_or("—".into(), |m| signed(m, u))),
            );
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n<p class=\"note\">The search compares every platform under one noise draw (common random numbers); these rows run the found platform, and the sample's worst beside it, under other draws of the sensor noise and disturbance phase, so that a platform is not called worse for a lucky draw. A found platform whose smallest margin is positive fails under every draw tried.</p>\n");
    h
}

fn page(study: &Study, s: &WorstSummary, fig: &McFigure, png: &[u8]) -> String {
    let label = |n: &str| label_of(study, n);
    let mut h = format!(
        "<h1>{name}: the worst platform in the box — spec “{spec}”</h1>",
        name = esc(&study.name),
        spec = esc(&s.spec.name),
    );
    let mut notes = vec![format!(
        "The spec fails where {}; the margin is the metric's distance past that threshold.",
        s.spec.criterion
    )];
    if let Some(a) = &s.against {
        notes.push(format!(
            "Each search started from the worst of the {} instances of the run in {} (its sampler over {} instances), under that instance's noise draw.",
            a.rows, a.dir, a.instances
        ));
    } else {
        notes.push("No run was given (--against): the searches are not compared with a sample.".into());
    }
    h.push_str(&super::verdict::html(&s.verdict, &label, &notes));
    if !study.description.is_empty() {
        let _ = writeln!(h, "<p class=\"meta\">{}</p>", esc(&study.description));
    }
    let _ = writeln!(
        h,
        "<p class=\"meta\">Differential evolution (DE/rand/1/bin) over the uncertainty box: {} members, {} generations, F = {}, CR = {}, seed {}; {} runs in all over {:.3} s of the path.</p>",
        s.settings.population,
        s.settings.generations,
        s.settings.weight,
        s.settings.crossover,
        s.settings.seed,
        s.results.iter().map(|r| r.found.runs).sum::<u64>(),
        s.run.duration_s
    );
    h.push_str("<h2 id=\"platforms\">The worst platforms found</h2>\n");
    for r in &s.results {
        let w = &r.found;
        let _ = writeln!(
            h,
            "<h3>Under {}</h3><p>{} = <b>{}</b> (margin {}) under noise draw {}{}.</p>",
            esc(&label(&w.controller)),
            esc(&s.spec.metric),
            esc(&with_unit(w.metric_value, &s.spec.unit)),
            esc(&signed(w.margin, &s.spec.unit)),
            w.noise_index,
            w.sampled_worst.as_ref().map_or(String::new(), |x| format!(
                "; the sample's worst, instance {} of {}: {} (margin {})",
                x.instance,
                x.of,
                esc(&with_unit(x.metric_value, &s.spec.unit)),
                esc(&signed(x.margin, &s.spec.unit))
            ))
        );
        h.push_str(&parameters_table(s, r));
    }
    h.push_str("<p class=\"note\">The box is each parameter's support, or its 0.135 % to 99.865 % quantiles (μ ± 3σ) where the distribution is unbounded (marked ±3σ); “where in the box” places the found value between the box's low and high ends in the sampler's coordinate (its quantile), so a limit reached is a vertex or a face of the box.</p>\n");
    h.push_str("<h2 id=\"convergence\">Convergence</h2>\n");
    h.push_str(&figure_html(fig, "W1", png));
    h.push_str("<h2 id=\"every-controller\">The found platforms under every controller</h2>\n");
    h.push_str(&every_controller_table(study, s));
    h.push_str("<h2 id=\"replicates\">Noise replicates</h2>\n");
    if s.settings.noise_replicates == 0 {
        h.push_str("<p>No other noise draws were run (--noise-replicates 0).</p>\n");
    } else {
        h.push_str(&replicates_table(study, s));
    }
    h.push_str("<h2 id=\"implementation\">Implementation notes</h2>\n");
    let _ = writeln!(
        h,
        "<p class=\"meta\">Engine: {}; {:.1} s for every search, {} control steps ({:.3} s of the path). Study file: <code>{}</code>. Written by hexrobust {}.</p>",
        esc(&s.run.engine),
        s.run.seconds,
        s.run.control_steps,
        s.run.duration_s,
        esc(&s.source),
        env!("CARGO_PKG_VERSION")
    );
    h.push_str(
        "<p class=\"note\">The objective of a point of the sampler's cube is the spec margin of the platform there, ties broken by the controller's accumulated leg error so that the search can cross a flat margin (a focus yield of 1). \
         Each trial is clamped to the box, so its faces and vertices are reached exactly; a trial replaces its member when it is no worse, so the best member never gets worse. \
         Every random choice is a hash of the seed, the generation, the member and a counter: the search is the same on every run and thread count. \
         Source: <code>src/analysis/worst_case.rs</code>.</p>\n",
    );
    let _ = writeln!(
        h,
        "<p class=\"note\">Every number is in <code>{SUMMARY_JSON}</code> (each search's convergence trace as <code>results[].trace</code>, its platform as <code>results[].platform</code>).</p>"
    );
    super::html::document(&format!("{} — worst case", study.name), &h)
}

/// The terminal's lines: per search, the found worst against the sample's.
pub fn table(study: &Study, s: &WorstSummary) -> String {
    let u = &s.spec.unit;
    let mut t = String::new();
    for r in &s.results {
        let w = &r.found;
        let _ = writeln!(
            t,
            "{} under {}: worst found {} = {} (margin {}: {}) after {} runs, noise draw {}",
            s.spec.name,
            label_of(study, &w.controller),
            w.metric,
            with_unit(w.metric_value, u),
            signed(w.margin, u),
            if w.margin > 0.0 { "fails" } else { "passes" },
            w.runs,
            w.noise_index
        );
        if let Some(sw) = &w.sampled_worst {
            let _ = writeln!(
                t,
                "  the sample's worst (instance {} of {}): {} (margin {}); the search is {} beyond it",
                sw.instance,
                sw.of,
                with_unit(sw.metric_value, u),
                signed(sw.margin, u),
                signed(w.margin - sw.margin, u)
            );
        }
        if let Some(x) = &w.replicates {
            let sampled = match (x.sampled_mean_margin, x.sampled_max_margin) {
                (Some(m), Some(l)) => format!(
                    "; the sample's worst: mean {}, largest {}",
                    signed(m, u),
                    signed(l, u)
                ),
                _ => String::new(),
            };
            let _ = writeln!(
                t,
                "  under {} other noise draws: margin mean {}, smallest {}{sampled}",
                x.draws,
                signed(x.found_mean_margin, u),
                signed(x.found_min_margin, u)
            );
        }
        let params: Vec<String> = w
            .platform
            .parameters
            .iter()
            .map(|(k, v)| format!("{k} = {v:.6}"))
            .collect();
        let _ = writeln!(t, "  platform: {}", params.join(", "));
        let every: Vec<String> = w
            .every_controller
            .iter()
            .map(|c| {
                format!(
                    "{} {}{}",
                    label_of(study, &c.controller),
                    with_unit(c.metric, u),
                    if c.fails { " (fails)" } else { "" }
                )
            })
            .collect();
        let _ = writeln!(t, "  on that platform: {}", every.join(", "));
        let trace: Vec<String> = w.trace.iter().map(|g| format!("{:+.4}", g.best)).collect();
        let _ = writeln!(t, "  best margin by generation: {}", trace.join(" "));
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The box in the study's units: a uniform parameter's range is its support, a
    /// normal one's μ ± 3σ; one range per sampled column, in column order.
    #[test]
    fn the_box_ranges_are_the_supports_or_three_sigma_in_units() {
        let study = Study::parse(
            include_str!("../../studies/robustness.toml"),
            Path::new("studies/robustness.toml"),
        )
        .unwrap();
        let mc = study.montecarlo.clone().unwrap();
        let b = box_ranges(&mc);
        let columns = mc.columns();
        assert_eq!(b.iter().map(|r| r.column.clone()).collect::<Vec<_>>(), columns);
        let mut d = 0;
        for p in &mc.params {
            let (lo, hi) = p.distribution.support();
            for _ in 0..p.legs.draws() {
                let r = &b[d];
                assert!(r.lo < r.hi, "{}", r.column);
                assert_eq!(r.support, lo.is_finite() && hi.is_finite(), "{}", r.column);
                if lo.is_finite() {
                    assert!((r.lo - lo).abs() <= 1e-9 * lo.abs().max(1.0), "{}", r.column);
                }
                if let crate::study::sampling::Distribution::Normal {
                    mean,
                    sd,
                    truncate: None,
                } = p.distribution
                {
                    assert!((r.lo - (mean - 3.0 * sd)).abs() < 1e-6 * sd, "{}", r.column);
                    assert!((r.hi - (mean + 3.0 * sd)).abs() < 1e-6 * sd, "{}", r.column);
                }
                d += 1;
            }
        }
        assert_eq!(d, b.len());
    }

    #[test]
    fn a_position_in_the_box_is_said_in_words_at_its_limits() {
        assert!(position_cell(0.0, [0.0, 1.0]).contains("at lower limit"));
        assert!(position_cell(1.0, [0.0, 1.0]).contains("at upper limit"));
        assert!(position_cell(0.25, [0.0, 0.5]).contains("50 % of the range"));
        let s = SpecInfo::of(&Spec {
            name: "z".into(),
            metric: "max_pose_error_z_mm".into(),
            above: Some(1.0),
            below: None,
            max_probability: Some(0.01),
            gate: false,
        });
        assert_eq!(s.criterion, "max_pose_error_z_mm > 1 mm");
        assert_eq!(s.unit, "mm");
        assert_eq!(super::super::rare::metric_threshold(&s, -0.25), Some(0.75));
    }
}
