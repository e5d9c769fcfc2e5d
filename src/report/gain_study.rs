//! The reports of the gain studies ([`crate::analysis::gain_study`]): figures (PNG and SVG) and a
//! self-contained `report.html`, every number read from the study's `summary.json`
//! (as [`crate::analysis::gain_study::summary`] builds it) or from its instances.
//!
//! Figures, by file name (without extension):
//!
//! - switching gain: `sg_violations`, `sg_reached`, `sg_reach_time`, `sg_p95_error`, `sg_chattering`,
//!   `sg_power` against η/η_min (η_min, the sampled η_min and the saturation limit
//!   marked), and `sg_band_margin`, the histogram of max |s| over its band;
//! - chattering: `ch_chattering`, `ch_error`, `ch_power` (heat maps over η and φ for
//!   tanh), `ch_sign` (sign against tanh along η) and `ch_tradeoff` (error against
//!   chattering, Pareto front and the study's gains);
//! - gain margin: `gm_p95_error`, `gm_failure`, `gm_diverged_or_saturated` (heat maps,
//!   SMC and PI side by side) and `gm_margins` (failure probability along each axis).

use super::figures::{ensure_font, extent, GREY};
use super::montecarlo::{
    figure_html, histogram, hline, interval, line, log_range, render, shared_bins, sig, Axis, Cell, Chart,
    Mark, McFigure, CSS,
};
use super::page::esc;
use super::{io_error, ReportError, Staging, FIGURES_DIR, REPORT_HTML};
use crate::analysis::gain_study::{GainStudy, StudyRun};
use crate::study::Study;
use plotters::style::RGBColor;
use serde_json::Value;
use std::fmt::Write as _;
use std::path::Path;

const TANH: RGBColor = RGBColor(31, 119, 180);
const SIGN: RGBColor = RGBColor(214, 39, 40);
const PI_COLOR: RGBColor = RGBColor(255, 127, 14);
const BOUND: RGBColor = RGBColor(30, 30, 30);
const SAMPLED: RGBColor = RGBColor(44, 160, 44);
const SATURATION: RGBColor = RGBColor(148, 103, 189);

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn points(s: &Value) -> Vec<Value> {
    s["points"].as_array().cloned().unwrap_or_default()
}

fn figure(
    name: &str,
    title: &str,
    caption: String,
    charts: Vec<Chart>,
    cols: usize,
    height: u32,
) -> McFigure {
    McFigure {
        name: name.into(),
        title: title.into(),
        caption,
        charts,
        cols,
        height,
    }
}

/// A linear range from 0 (or the data's negative minimum) to the data's top plus 8 %.
fn from_zero(r: Option<(f64, f64)>) -> (f64, f64) {
    match r {
        Some((a, b)) => {
            let lo = a.min(0.0);
            let span = (b - lo).max(b.abs() * 1e-3).max(1e-12);
            (lo, b + 0.08 * span)
        }
        None => (0.0, 1.0),
    }
}

// ---------------------------------------------------------------------------------------
// Switching gain
// ---------------------------------------------------------------------------------------

fn switching_series(s: &Value) -> Vec<(&'static str, RGBColor, Vec<Value>)> {
    let pts = points(s);
    [("tanh", TANH), ("sign", SIGN)]
        .into_iter()
        .map(|(name, c)| {
            let v: Vec<Value> = pts.iter().filter(|p| p["switching"] == name).cloned().collect();
            (name, c, v)
        })
        .filter(|x| !x.2.is_empty())
        .collect()
}

fn eta_marks(s: &Value) -> Vec<Mark> {
    let eta_min = f(&s["eta_min"]);
    vec![
        Mark::VLine {
            label: "η_min (continuous)".into(),
            color: BOUND,
            x: 1.0,
            dashed: true,
            tag: "η_min".into(),
        },
        Mark::VLine {
            label: "η_min with sampling terms".into(),
            color: SAMPLED,
            x: f(&s["eta_min_sampled"]) / eta_min,
            dashed: true,
            tag: "sampled".into(),
        },
        Mark::VLine {
            label: "saturation limit η_sat".into(),
            color: SATURATION,
            x: f(&s["eta_saturation"]) / eta_min,
            dashed: true,
            tag: "η_sat".into(),
        },
    ]
}

fn sg_figure(
    s: &Value,
    name: &str,
    title: &str,
    ylabel: &str,
    get: &dyn Fn(&Value) -> f64,
    caption: String,
) -> McFigure {
    let series = switching_series(s);
    let xs = extent(points(s).iter().map(|p| f(&p["eta_over_eta_min"])));
    let x = log_range(xs);
    let ys = extent(series.iter().flat_map(|(_, _, v)| v.iter().map(get)));
    let y = from_zero(ys);
    let mut marks = Vec::new();
    for (label, c, v) in &series {
        let pts: Vec<(f64, f64)> = v
            .iter()
            .map(|p| (f(&p["eta_over_eta_min"]), get(p)))
            .filter(|p| p.1.is_finite())
            .collect();
        marks.push(Mark::Dots {
            label: String::new(),
            color: *c,
            points: pts.clone(),
            radius: 4,
        });
        marks.push(line(format!("σ = {label}"), *c, pts));
    }
    marks.extend(eta_marks(s));
    figure(
        name,
        title,
        caption,
        vec![Chart {
            title: String::new(),
            x: Axis::log("η / η_min (continuous-time bound)", x),
            y: Axis::linear(ylabel, y),
            marks,
        }],
        1,
        460,
    )
}

fn sg_figures(s: &Value, run: &StudyRun) -> Vec<McFigure> {
    let n = s["instances_per_point"].as_u64().unwrap_or(0);
    let mut out = Vec::new();
    // violation probability with its Clopper–Pearson band
    let mut fig = sg_figure(
        s,
        "sg_violations",
        "Band violations against the switching gain",
        "violation probability (fraction of instances)",
        &|p| f(&p["violation_probability"]),
        format!(
            "Fraction of the {n} instances per point whose true sliding variable left its band after entering it \
             (or that diverged), with 95 % Clopper–Pearson bands. Where the ultimate bound exists (η above r_eff(η)) \
             the band is φ·atanh(r_eff/η) plus the sampling terms; elsewhere, the boundary layer plus those terms."
        ),
    );
    for (_, c, v) in switching_series(s) {
        let band: Vec<(f64, f64, f64)> = v
            .iter()
            .filter_map(|p| {
                let ci = p["violations_ci95"].as_array()?;
                Some((f(&p["eta_over_eta_min"]), f(&ci[0]), f(&ci[1])))
            })
            .collect();
        fig.charts[0].marks.push(Mark::Band {
            label: String::new(),
            color: c,
            points: band,
        });
    }
    fig.charts[0].y = Axis::linear("violation probability (fraction of instances)", (0.0, 1.05));
    out.push(fig);
    out.push(sg_figure(
        s,
        "sg_reached",
        "Instances whose sliding variable reached its band",
        "fraction reached (all six legs)",
        &|p| f(&p["reached_fraction"]),
        "Fraction of instances on which every leg's true |s| entered the band during the run (they start off the \
         surface by the study's initial velocity error)."
            .into(),
    ));
    out.push(sg_figure(
        s,
        "sg_reach_time",
        "When the sliding variable reached its band",
        "median time to enter the band (s)",
        &|p| f(&p["reach_time_s"]["median"]),
        format!(
            "Median over the instances that entered their band of the time the last of the six legs' true |s| \
             entered it, from the start {} mm/s off the surface (summary.json gives the p95 and the maximum, \
             instances.csv every instance).",
            sig(f(&s["settings"]["initial_velocity_error_m_s"]) * 1e3)
        ),
    ));
    out.push(sg_figure(
        s,
        "sg_p95_error",
        "Tracking error against the switching gain",
        "p95 of the mean accumulated |error| (mm)",
        &|p| f(&p["p95_error_sum_mm"]),
        "95th percentile over the instances of the time-averaged sum of the six legs' |error| (diverged instances \
         count as infinite)."
            .into(),
    ));
    out.push(sg_figure(
        s,
        "sg_chattering",
        "Chattering against the switching gain",
        "mean |Δ duty| per control step",
        &|p| f(&p["chattering"]),
        "Mean over the instances of the mean absolute change of the duty between control steps (a fraction of full \
         duty per 1 ms)."
            .into(),
    ));
    out.push(sg_figure(
        s,
        "sg_power",
        "Power against the switching gain",
        "mean total power (W)",
        &|p| f(&p["mean_power_w"]),
        "Mean over the instances of the six actuators' average total power.".into(),
    ));
    // histogram of max |s| / band, above the sampled bound
    let eta_s = f(&s["eta_min_sampled"]);
    let mut samples: Vec<(&str, RGBColor, Vec<f64>)> = Vec::new();
    for (name, c) in [("tanh", TANH), ("sign", SIGN)] {
        let v: Vec<f64> = run
            .points
            .iter()
            .filter(|p| {
                p.point
                    .switching
                    .map(|s| format!("{s:?}").to_lowercase())
                    .as_deref()
                    == Some(name)
                    && p.point.coord("eta") > eta_s
            })
            .flat_map(|p| {
                let (settle, dt) = (p.point.run.settle_steps, p.point.run.dt_s);
                p.records.iter().filter_map(move |r| r.settled_ratio(settle, dt))
            })
            .filter(|x| x.is_finite())
            .collect();
        if !v.is_empty() {
            samples.push((name, c, v));
        }
    }
    if !samples.is_empty() {
        let refs: Vec<&[f64]> = samples.iter().map(|s| s.2.as_slice()).collect();
        let hi = refs.iter().flat_map(|v| v.iter()).fold(1.0f64, |m, x| m.max(*x));
        let bins = shared_bins(&refs, 0.0, hi * 1.02);
        let mut marks = Vec::new();
        let mut top = 1.0f64;
        for (name, c, v) in &samples {
            let h = histogram(v, bins);
            top = h.iter().fold(top, |m, b| m.max(b.2));
            marks.push(Mark::Bars {
                label: format!("σ = {name} ({} instances)", v.len()),
                color: *c,
                bins: h,
            });
        }
        marks.push(Mark::VLine {
            label: "the band (ratio 1)".into(),
            color: BOUND,
            x: 1.0,
            dashed: true,
            tag: "band".into(),
        });
        out.push(figure(
            "sg_band_margin",
            "How conservative the band is: settled max |s| over its band",
            "For every instance above the sampled η_min that reached its band early enough: the largest true |s| once \
             settled (from five time constants after entering the band, so that the entry value itself, which is \
             near the band, does not count), divided by the band. The gap to 1 is the bound's conservatism. \
             Violations are judged on the maximum from entry on, the entry transient included (the table's \
             violation count), not on this settled value."
                .into(),
            vec![Chart {
                title: String::new(),
                x: Axis::linear("settled max |s| / band (ratio)", (0.0, hi * 1.05)),
                y: Axis::counts("instances", (0.0, top * 1.1)),
                marks,
            }],
            1,
            460,
        ));
    }
    out
}

// ---------------------------------------------------------------------------------------
// Heat maps
// ---------------------------------------------------------------------------------------

/// Cell edges of a log-spaced axis: geometric midpoints, the ends mirrored.
fn log_edges(v: &[f64]) -> Vec<(f64, f64)> {
    let n = v.len();
    (0..n)
        .map(|i| {
            let lo = if i == 0 {
                if n > 1 {
                    v[0] * (v[0] / v[1]).sqrt()
                } else {
                    v[0] / 1.5
                }
            } else {
                (v[i - 1] * v[i]).sqrt()
            };
            let hi = if i + 1 == n {
                if n > 1 {
                    v[n - 1] * (v[n - 1] / v[n - 2]).sqrt()
                } else {
                    v[0] * 1.5
                }
            } else {
                (v[i] * v[i + 1]).sqrt()
            };
            (lo, hi)
        })
        .collect()
}

fn sorted_unique(v: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut out: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    out.sort_by(f64::total_cmp);
    out.dedup_by(|a, b| (*a - *b).abs() <= 1e-12 * b.abs());
    out
}

/// A heat map of `value` over the points' `(xk, yk)` coordinates.
#[allow(clippy::too_many_arguments)]
fn heat_chart(
    pts: &[&Value],
    xk: &str,
    yk: &str,
    xlabel: &str,
    ylabel: &str,
    title: &str,
    value: &dyn Fn(&Value) -> f64,
    fmt: &dyn Fn(f64) -> String,
    range: Option<(f64, f64)>,
    mark: Option<(f64, f64)>,
) -> Chart {
    let xs = sorted_unique(pts.iter().map(|p| f(&p[xk])));
    let ys = sorted_unique(pts.iter().map(|p| f(&p[yk])));
    let (xe, ye) = (log_edges(&xs), log_edges(&ys));
    let find = |v: &[f64], x: f64| v.iter().position(|a| (a - x).abs() <= 1e-9 * a.abs());
    let mut cells = Vec::new();
    for p in pts {
        let (Some(i), Some(j)) = (find(&xs, f(&p[xk])), find(&ys, f(&p[yk]))) else {
            continue;
        };
        let v = value(p);
        cells.push(Cell {
            x: xe[i],
            y: ye[j],
            centre: (xs[i], ys[j]),
            value: v,
            text: if v.is_finite() { fmt(v) } else { "–".into() },
        });
    }
    let (lo, hi) = range.unwrap_or_else(|| extent(cells.iter().map(|c| c.value)).unwrap_or((0.0, 1.0)));
    // the study's own cell gets an outline (a dot would hide its number)
    let outline = mark.and_then(|(mx, my)| {
        let c = cells
            .iter()
            .find(|c| (c.centre.0 - mx).abs() <= 1e-9 * mx && (c.centre.1 - my).abs() <= 1e-9 * my)?;
        let ((x0, x1), (y0, y1)) = (c.x, c.y);
        Some(vec![(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)])
    });
    let mut marks = vec![Mark::Cells {
        label: "cell colour: light low, dark high".into(),
        cells,
        lo,
        hi,
    }];
    if let Some(points) = outline {
        marks.push(Mark::Line {
            label: "outlined: the study's gains".into(),
            color: BOUND,
            points,
            dashed: false,
            width: 3,
        });
    }
    let span = |e: &[(f64, f64)]| (e.first().map_or(0.1, |a| a.0), e.last().map_or(10.0, |a| a.1));
    Chart {
        title: title.into(),
        x: Axis::log(xlabel, span(&xe)),
        y: Axis::log(ylabel, span(&ye)),
        marks,
    }
}

// ---------------------------------------------------------------------------------------
// Chattering
// ---------------------------------------------------------------------------------------

fn ch_figures(s: &Value) -> Vec<McFigure> {
    let pts = points(s);
    let tanh: Vec<&Value> = pts
        .iter()
        .filter(|p| p["switching"] == "tanh" && p["off_grid"] != true)
        .collect();
    let sign: Vec<&Value> = pts.iter().filter(|p| p["switching"] == "sign").collect();
    let own = &s["paper_gains"]["smc"];
    let mark = (own["switching"] == "tanh").then(|| (f(&own["eta"]), f(&own["phi_mm_s"])));
    let n = s["instances_per_point"].as_u64().unwrap_or(0);
    let mut out = Vec::new();
    if !tanh.is_empty() {
        for (name, title, key, fmt) in [
            (
                "ch_chattering",
                "chattering, mean |Δ duty| per step",
                "chattering",
                &(|v: f64| format!("{v:.3}")) as &dyn Fn(f64) -> String,
            ),
            (
                "ch_error",
                "mean accumulated |error| (mm)",
                "mean_error_sum_mm",
                &|v: f64| format!("{v:.2}"),
            ),
            ("ch_power", "mean total power (W)", "mean_power_w", &|v: f64| {
                format!("{v:.1}")
            }),
        ] {
            out.push(figure(
                name,
                &format!("tanh(s/φ): {title} over η and φ"),
                format!(
                    "Each cell: the mean over the same {n} instances at that (η, φ), over those that did not diverge (the \
                     table gives the diverged count); the outlined cell is the study's own gains."
                ),
                vec![heat_chart(
                    &tanh,
                    "eta",
                    "phi_mm_s",
                    "switching gain η (fraction of full duty)",
                    "boundary layer φ (mm/s)",
                    title,
                    &|p| f(&p[key]),
                    fmt,
                    None,
                    mark,
                )],
                1,
                560,
            ));
        }
    }
    if !sign.is_empty() {
        let mut charts = Vec::new();
        let phi0 = f(&own["phi_mm_s"]);
        for (key, label) in [
            ("chattering", "mean |Δ duty| per step"),
            ("mean_error_sum_mm", "mean accumulated |error| (mm)"),
            ("mean_power_w", "mean total power (W)"),
        ] {
            let xy = |v: &[&Value]| -> Vec<(f64, f64)> {
                let mut o: Vec<(f64, f64)> = v.iter().map(|p| (f(&p["eta"]), f(&p[key]))).collect();
                o.sort_by(|a, b| a.0.total_cmp(&b.0));
                o
            };
            let near: Vec<&Value> = {
                let phis = sorted_unique(tanh.iter().map(|p| f(&p["phi_mm_s"])));
                let best = phis
                    .iter()
                    .copied()
                    .min_by(|a, b| (a / phi0).ln().abs().total_cmp(&(b / phi0).ln().abs()));
                tanh.iter()
                    .filter(|p| best.is_some_and(|b| (f(&p["phi_mm_s"]) - b).abs() <= 1e-9 * b))
                    .copied()
                    .collect()
            };
            let phi_near = near.first().map_or(f64::NAN, |p| f(&p["phi_mm_s"]));
            let (a, b) = (xy(&sign), xy(&near));
            let all: Vec<(f64, f64)> = a.iter().chain(&b).copied().collect();
            let mut marks = vec![line("σ = sign", SIGN, a.clone())];
            marks.push(Mark::Dots {
                label: String::new(),
                color: SIGN,
                points: a,
                radius: 4,
            });
            if !b.is_empty() {
                marks.push(line(
                    format!("σ = tanh, φ = {} mm/s", sig(phi_near)),
                    TANH,
                    b.clone(),
                ));
                marks.push(Mark::Dots {
                    label: String::new(),
                    color: TANH,
                    points: b,
                    radius: 4,
                });
            }
            charts.push(Chart {
                title: label.into(),
                x: Axis::log("η", log_range(extent(all.iter().map(|p| p.0)))),
                y: Axis::linear(label, from_zero(extent(all.iter().map(|p| p.1)))),
                marks,
            });
        }
        out.push(figure(
            "ch_sign",
            "sgn(s) against tanh(s/φ) along η",
            "The sign function (eq 21) against the boundary layer at the φ nearest the study's, on the same instances."
                .into(),
            charts,
            1,
            900,
        ));
    }
    // the trade-off
    let front: Vec<usize> = s["pareto_front"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_u64().map(|x| x as usize)).collect())
        .unwrap_or_default();
    let xy = |p: &Value| (f(&p["mean_error_sum_mm"]), f(&p["chattering"]));
    let mut marks = Vec::new();
    for (name, c) in [("tanh", TANH), ("sign", SIGN)] {
        let v: Vec<(f64, f64)> = pts
            .iter()
            .filter(|p| p["switching"] == name)
            .map(xy)
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        if !v.is_empty() {
            marks.push(Mark::Dots {
                label: format!("σ = {name} ({} gain points)", v.len()),
                color: c,
                points: v,
                radius: 4,
            });
        }
    }
    let mut fp: Vec<(f64, f64)> = front.iter().filter_map(|&i| pts.get(i)).map(xy).collect();
    fp.sort_by(|a, b| a.0.total_cmp(&b.0));
    marks.push(line("Pareto front (no point better on both)", BOUND, fp));
    if let Some(p) = pts.iter().find(|p| p["paper_gains"] == true) {
        marks.push(Mark::Dots {
            label: format!(
                "the study's gains (η = {}, φ = {} mm/s, {})",
                sig(f(&own["eta"])),
                sig(f(&own["phi_mm_s"])),
                own["switching"].as_str().unwrap_or("?")
            ),
            color: SATURATION,
            points: vec![xy(p)],
            radius: 8,
        });
    }
    let all: Vec<(f64, f64)> = pts
        .iter()
        .map(xy)
        .filter(|p| p.0.is_finite() && p.1 > 0.0)
        .collect();
    out.push(figure(
        "ch_tradeoff",
        "Tracking error against chattering",
        "Every gain point of the grid (mean over the same instances); the line joins the Pareto-optimal points. A \
         point above and right of the front is dominated: another gain has less error and less chattering."
            .into(),
        vec![Chart {
            title: String::new(),
            x: Axis::log(
                "mean accumulated |error| (mm)",
                log_range(extent(all.iter().map(|p| p.0))),
            ),
            y: Axis::log(
                "chattering, mean |Δ duty| per step",
                log_range(extent(all.iter().map(|p| p.1))),
            ),
            marks,
        }],
        1,
        560,
    ));
    out
}

// ---------------------------------------------------------------------------------------
// Gain margin
// ---------------------------------------------------------------------------------------

fn gm_figures(s: &Value) -> Vec<McFigure> {
    let pts = points(s);
    let smc: Vec<&Value> = pts.iter().filter(|p| p["controller"] == "smc").collect();
    let pi: Vec<&Value> = pts.iter().filter(|p| p["controller"] == "pi").collect();
    let threshold = f(&s["failure_threshold"]);
    let spec = s["failure_spec"].as_str().unwrap_or("?");
    let n = s["instances_per_point"].as_u64().unwrap_or(0);
    let mut out = Vec::new();
    type Get = dyn Fn(&Value) -> f64;
    type Fmt = dyn Fn(f64) -> String;
    type Item<'a> = (&'a str, String, &'a Get, &'a Fmt, Option<(f64, f64)>);
    let items: [Item; 3] = [
        (
            "gm_p95_error",
            "p95 of the mean accumulated |error| (mm)".to_string(),
            &|p| f(&p["p95_error_sum_mm"]),
            &|v| format!("{v:.2}"),
            None,
        ),
        (
            "gm_failure",
            format!("P(fail: {spec} or diverged)"),
            &|p| f(&p["failures"]["probability"]),
            &|v| format!("{v:.2}"),
            Some((0.0, 1.0)),
        ),
        (
            "gm_diverged_or_saturated",
            "fraction diverged or saturating".to_string(),
            &|p| f(&p["diverged_or_saturated"]["probability"]),
            &|v| format!("{v:.2}"),
            Some((0.0, 1.0)),
        ),
    ];
    for (name, title, get, fmt, range) in items {
        let charts = vec![
            heat_chart(
                &smc,
                "lambda_p_scale",
                "lambda_i_scale",
                "λ_P / study's λ_P",
                "λ_I / study's λ_I",
                &format!("SMC: {title}"),
                get,
                fmt,
                range,
                Some((1.0, 1.0)),
            ),
            heat_chart(
                &pi,
                "p_scale",
                "i_scale",
                "P / study's P",
                "I / study's I",
                &format!("PI: {title}"),
                get,
                fmt,
                range,
                Some((1.0, 1.0)),
            ),
        ];
        out.push(figure(
            name,
            &format!("{title} over the gains"),
            format!(
                "Each cell: {n} instances of the randomised plant at the study's gains times the scales on the axes; \
                 the outlined cell is the study's own gains (1, 1). A saturating instance has a leg saturated on more than \
                 the study's fraction of the control steps."
            ),
            charts,
            2,
            560,
        ));
    }
    // failure probability along each axis through (1, 1) and the diagonal
    let mut charts = Vec::new();
    for (kind, label, [a, b], names) in [
        ("smc", "SMC", ["lambda_p_scale", "lambda_i_scale"], ["λ_P", "λ_I"]),
        ("pi", "PI", ["p_scale", "i_scale"], ["P", "I"]),
    ] {
        let sel: Vec<&Value> = pts.iter().filter(|p| p["controller"] == kind).collect();
        let one = |v: f64| (v.ln()).abs() < 1e-9;
        let mut marks = Vec::new();
        let mut all_x = Vec::new();
        for (name, color, keep, xk) in [
            (
                format!("{} scaled", names[0]),
                TANH,
                &(|p: &Value| one(f(&p[b]))) as &dyn Fn(&Value) -> bool,
                a,
            ),
            (
                format!("{} scaled", names[1]),
                SIGN,
                &|p: &Value| one(f(&p[a])),
                b,
            ),
            (
                "both scaled together".into(),
                PI_COLOR,
                &|p: &Value| (f(&p[a]) / f(&p[b])).ln().abs() < 1e-9,
                a,
            ),
        ] {
            let mut v: Vec<(f64, f64)> = sel
                .iter()
                .filter(|p| keep(p))
                .map(|p| (f(&p[xk]), f(&p["failures"]["probability"])))
                .collect();
            v.sort_by(|x, y| x.0.total_cmp(&y.0));
            all_x.extend(v.iter().map(|p| p.0));
            marks.push(Mark::Dots {
                label: String::new(),
                color,
                points: v.clone(),
                radius: 4,
            });
            marks.push(line(name, color, v));
        }
        let x = log_range(extent(all_x.into_iter()));
        marks.push(hline(format!("threshold {threshold}"), GREY, threshold, x));
        charts.push(Chart {
            title: format!("{label}: gain margin"),
            x: Axis::log("scale on the study's gains", x),
            y: Axis::linear(format!("P(fail: {spec} or diverged)"), (0.0, 1.05)),
            marks,
        });
    }
    out.push(figure(
        "gm_margins",
        "Failure probability as each gain is scaled",
        format!(
            "Along the lines of the grid through the study's gains: one gain scaled with the other at its study value, \
             and both together. The gain margin is the range of scales around 1 that stays at or under the threshold \
             {}.",
            sig(threshold)
        ),
        charts,
        2,
        520,
    ));
    out
}

// ---------------------------------------------------------------------------------------
// The page
// ---------------------------------------------------------------------------------------

/// The lines `hexrobust run` prints after a gain study.
pub fn headline(gs: &GainStudy, s: &Value) -> Vec<String> {
    match gs {
        GainStudy::SwitchingGain { .. } => {
            let v = &s["verdict"];
            let part = |k: &str| {
                format!(
                    "{} violations in {} instances",
                    v[k]["violations"], v[k]["instances"]
                )
            };
            vec![
                format!(
                    "eta_min = {:.4} (continuous), {:.4} (with sampling terms); saturation above eta = {:.3}",
                    f(&s["eta_min"]),
                    f(&s["eta_min_sampled"]),
                    f(&s["eta_saturation"])
                ),
                format!("above eta_min: {}", part("above_eta_min")),
                format!("above the sampled eta_min: {}", part("above_eta_min_sampled")),
                format!(
                    "above the sampled eta_min and below saturation: {}",
                    part("above_eta_min_sampled_unsaturated_path")
                ),
                format!("at or below eta_min: {}", part("below_eta_min")),
            ]
        }
        GainStudy::Chattering { .. } => {
            let n = s["pareto_front"].as_array().map_or(0, |a| a.len());
            let own = points(s).into_iter().find(|p| p["paper_gains"] == true);
            let on = own
                .as_ref()
                .and_then(|o| {
                    let pts = points(s);
                    let i = pts.iter().position(|p| p == o)?;
                    Some(
                        s["pareto_front"]
                            .as_array()?
                            .iter()
                            .any(|v| v.as_u64() == Some(i as u64)),
                    )
                })
                .unwrap_or(false);
            vec![format!(
                "{n} points on the error-chattering Pareto front; the study's gains are {}on it",
                if on { "" } else { "not " }
            )]
        }
        GainStudy::GainMargin { .. } => {
            let mut v = Vec::new();
            for (kind, axes) in [
                ("smc", ["lambda_p_scale", "lambda_i_scale", "both"]),
                ("pi", ["p_scale", "i_scale", "both"]),
            ] {
                let m = &s["gain_margins"][kind];
                let parts: Vec<String> = axes
                    .iter()
                    .map(|a| {
                        format!(
                            "{a} {}..{}",
                            m[a]["down_to"].as_f64().map_or("-".into(), sig),
                            m[a]["up_to"].as_f64().map_or("-".into(), sig)
                        )
                    })
                    .collect();
                v.push(format!(
                    "{kind} gain margin (failure probability <= {}): {}",
                    sig(f(&s["failure_threshold"])),
                    parts.join(", ")
                ));
            }
            v
        }
    }
}

fn table(h: &mut String, head: &[&str], rows: Vec<Vec<String>>) {
    h.push_str("<div class=\"scroll\"><table><tr>");
    for c in head {
        let _ = write!(h, "<th>{}</th>", esc(c));
    }
    h.push_str("</tr>");
    for r in rows {
        h.push_str("<tr>");
        for c in r {
            let _ = write!(h, "<td class=\"num\">{}</td>", esc(&c));
        }
        h.push_str("</tr>");
    }
    h.push_str("</table></div>");
}

fn bound_html(study: &Study, s: &Value) -> String {
    let b = &s["bound"];
    let t = &b["terms"];
    let mm = |v: &Value| format!("{:.3}", f(v) * 1e3);
    let mut h = String::new();
    let _ = write!(
        h,
        "<h2>The bound</h2><p>On the sliding surface s = ė + λ<sub>P</sub>e + λ<sub>I</sub>∫e the plant under the law \
         of eq 31 obeys m ṡ = p̃ − F η σ(s), where p̃ collects the mismatch between the true m, b, k, F, payload and \
         the controller's nominal ones along the path, and the disturbance. V = m s²/2 decreases at least as fast as \
         ε|s| when F η ≥ |p̃| + ε, so (docs/model.md erratum 5; the printed eq 25 has the sign of ε wrong)</p>\
         <p class=\"meta\"><b>η_min = max over the uncertainty box and the path of (|p̃| + ε)/F = {:.4}</b> \
         (|p̃|<sub>max</sub> = {:.3} N, ε = {} N; reached {:.3} s into the path on leg {}).</p>\
         <p>With σ = tanh(s/φ) every trajectory ends in |s| ≤ φ·atanh(r/η), r = max |p̃|/F = {:.4} (erratum 6).</p>\
         <p>Sampling breaks the continuous argument in four ways, each bounded from the study: the controller's \
         velocity is the filtered difference of {}-bit readings, wrong by up to ε<sub>v</sub> = {} mm/s \
         (quantisation α q/T = {} mm/s, filter lag on the path {} mm/s; q = {:.4} mm, α = {:.4}), and its position by \
         ε<sub>x</sub> = {:.4} mm; the law cancels the damping and stiffness with these estimates, which adds \
         f(|b₀ − m₀λ<sub>P</sub>| ε<sub>v</sub> + |k₀ − m₀λ<sub>I</sub>| ε<sub>x</sub>) to |p̃|: \
         η_min = {:.4} (r = {:.4}). The switching sees ŝ = s + Δ with |Δ| ≤ {} mm/s plus the filter's lag \
         τ_f = {:.2} ms on the acceleration the switching itself causes, at most τ_f(|p̃| + Fη)/m; the same lag enters \
         the cancellation, so |p̃| grows to (|p̃| + cFη)/(1 − c), c = {:.3}, and F η > |p̃_eff| + ε gives \
         <b>the sampled η_min = {:.4}</b>, the bound this study checks. A held duty lets s run on for one {} ms period \
         at |ṡ| ≤ (|p̃| + F η)/m; the band checked on the true s is the ultimate bound φ·atanh(r_eff/η) plus these \
         terms. Sensor noise (v̂ standard deviation {} mm/s at the study's largest noise) \
         has no hard bound and is not in it: its effect is measured — the margin histogram shows what it leaves of \
         the band.</p>\
         <p>Saturation: with the nominal model the equivalent duty on the path reaches {:.3}, so for η above \
         <b>η_sat = {:.3}</b> the law saturates and the reaching condition can fail.</p>",
        f(&s["eta_min"]),
        f(&b["continuous"]["p_tilde_max_n"]),
        f(&b["epsilon_n"]),
        f(&b["continuous"]["step"]) * study.dt_s,
        b["continuous"]["leg"].as_u64().unwrap_or(0) + 1,
        f(&b["continuous"]["ratio_max"]),
        study.sensor_bits,
        mm(&t["velocity_error_m_s"]),
        mm(&t["velocity_quantisation_m_s"]),
        mm(&t["velocity_lag_m_s"]),
        f(&t["q_m"]) * 1e3,
        f(&t["alpha"]),
        f(&t["position_error_m"]) * 1e3,
        f(&b["sampled"]["eta_min"]),
        f(&b["sampled"]["ratio_max"]),
        mm(&t["surface_error_m_s"]),
        f(&t["filter_lag_s"]) * 1e3,
        f(&t["lag_coupling"]),
        f(&s["eta_min_sampled"]),
        study.dt_s * 1e3,
        mm(&t["velocity_noise_sd_m_s"]),
        f(&b["max_equivalent_duty"]),
        f(&s["eta_saturation"]),
    );
    h
}

fn verdict_html(s: &Value) -> String {
    let v = &s["verdict"];
    let count = |k: &str, f: &str| v[k][f].as_u64().unwrap_or(0);
    let line = |k: &str, what: &str| {
        let ci = v[k]["ci95_platforms"].as_array().map(|a| [f(&a[0]), f(&a[1])]);
        let unreached = count(k, "not_reached");
        format!(
            "<li>{what}: <b>{} violations in {} runs</b>; {} of {} distinct platforms violated at one of these points \
             (95 % interval over platforms {}){}</li>",
            count(k, "violations"),
            count(k, "instances"),
            count(k, "platforms_violating"),
            count(k, "platforms"),
            interval(ci),
            if unreached > 0 {
                format!("; {unreached} runs never entered their band")
            } else {
                String::new()
            }
        )
    };
    let tested = count("above_eta_min_sampled_unsaturated_path", "instances") > 0;
    let held = tested
        && count("above_eta_min_sampled_unsaturated_path", "violations") == 0
        && count("above_eta_min_sampled_unsaturated_path", "not_reached") == 0;
    let cont = count("above_eta_min", "instances") > 0 && count("above_eta_min", "violations") == 0;
    format!(
        "<div class=\"{}\"><p><b>Did the bound hold?</b> {}</p><ul>{}{}{}{}</ul>\
         <p class=\"note\">Every point runs the same platforms, so runs at different points are not independent; \
         the intervals are over distinct platforms (one that violated at any of the points counts once), the \
         conservative reading.</p></div>",
        if held { "exact" } else { "warn" },
        if !tested {
            "Untested: no point of the sweep has η above the sampled η_min and below η_sat; extend the sweep."
        } else if held && cont {
            "Yes: no instance with η above η_min left its band."
        } else if held {
            "The sampled bound held: no instance with η above the sampled η_min (and below saturation) left its band \
             or failed to enter it. The continuous-time η_min alone is not enough in this sampled loop: instances \
             between it and the sampled bound violated."
        } else {
            "No: instances with η above the sampled η_min left their band or never entered it; the table below says \
             where (the sensor noise is not in the a-priori band)."
        },
        line("above_eta_min", "η above η_min (continuous)"),
        line("above_eta_min_sampled", "η above the sampled η_min"),
        line(
            "above_eta_min_sampled_unsaturated_path",
            "η above the sampled η_min and below η_sat"
        ),
        line(
            "below_eta_min",
            "η at or below η_min: how the failure rate behaves without the bound"
        ),
    )
}

fn points_table(gs: &GainStudy, s: &Value) -> String {
    let pts = points(s);
    let g = |p: &Value, k: &str| {
        let v = f(&p[k]);
        if v.is_finite() {
            sig(v)
        } else {
            "–".into()
        }
    };
    let mut h = String::new();
    match gs {
        GainStudy::SwitchingGain { .. } => table(
            &mut h,
            &[
                "σ",
                "η/η_min",
                "η",
                "band (mm/s)",
                "band",
                "reached",
                "violations",
                "95 % interval",
                "median reach (s)",
                "p99 settled max|s|/band",
                "p95 error (mm)",
                "chattering",
                "power (W)",
            ],
            pts.iter()
                .map(|p| {
                    let ci = p["violations_ci95"].as_array().map(|a| [f(&a[0]), f(&a[1])]);
                    vec![
                        p["switching"].as_str().unwrap_or("").into(),
                        g(p, "eta_over_eta_min"),
                        g(p, "eta"),
                        g(p, "band_mm_s"),
                        p["band_kind"].as_str().unwrap_or("").into(),
                        g(p, "reached_fraction"),
                        format!("{}/{}", p["violations"], p["instances"]),
                        interval(ci),
                        g(&p["reach_time_s"], "median"),
                        g(&p["settled_max_s_over_band"], "p99"),
                        g(p, "p95_error_sum_mm"),
                        g(p, "chattering"),
                        g(p, "mean_power_w"),
                    ]
                })
                .collect(),
        ),
        GainStudy::Chattering { .. } => {
            let front: Vec<u64> = s["pareto_front"]
                .as_array()
                .map(|a| a.iter().filter_map(|v| v.as_u64()).collect())
                .unwrap_or_default();
            table(
                &mut h,
                &[
                    "σ",
                    "η",
                    "φ (mm/s)",
                    "mean error (mm)",
                    "p95 error (mm)",
                    "chattering",
                    "reversals/s",
                    "power (W)",
                    "diverged",
                    "Pareto",
                    "study's gains",
                ],
                pts.iter()
                    .enumerate()
                    .map(|(i, p)| {
                        vec![
                            p["switching"].as_str().unwrap_or("").into(),
                            g(p, "eta"),
                            g(p, "phi_mm_s"),
                            g(p, "mean_error_sum_mm"),
                            g(p, "p95_error_sum_mm"),
                            g(p, "chattering"),
                            g(p, "duty_sign_reversals_per_s"),
                            g(p, "mean_power_w"),
                            format!("{}/{}", p["diverged"]["count"], p["instances"]),
                            if front.contains(&(i as u64)) {
                                "●".into()
                            } else {
                                String::new()
                            },
                            if p["paper_gains"] == true {
                                "●".into()
                            } else {
                                String::new()
                            },
                        ]
                    })
                    .collect(),
            )
        }
        GainStudy::GainMargin { .. } => {
            let _ = write!(
                h,
                "<h2>Gain margins</h2><p>The range of scales on the study's gains, around 1, over which the failure \
                 probability stays at or under {} (a range that ends at the grid's edge may extend beyond it).</p>",
                sig(f(&s["failure_threshold"]))
            );
            let mut rows = Vec::new();
            for (kind, axes) in [
                (
                    "SMC",
                    [
                        ("λ_P", "lambda_p_scale"),
                        ("λ_I", "lambda_i_scale"),
                        ("both", "both"),
                    ],
                ),
                ("PI", [("P", "p_scale"), ("I", "i_scale"), ("both", "both")]),
            ] {
                let m = &s["gain_margins"][kind.to_lowercase()];
                let none = |e: &Value| e["note"].as_str().unwrap_or("none").to_string();
                for (label, k) in axes {
                    let e = &m[k];
                    let edge = |i: usize| e["at_grid_edge"][i] == true;
                    rows.push(vec![
                        kind.to_string(),
                        label.to_string(),
                        e["down_to"].as_f64().map_or(none(e), |v| {
                            format!("{}{}", if edge(0) { "≤ " } else { "" }, sig(v))
                        }),
                        e["up_to"].as_f64().map_or(none(e), |v| {
                            format!("{}{}", if edge(1) { "≥ " } else { "" }, sig(v))
                        }),
                    ]);
                }
            }
            table(
                &mut h,
                &["controller", "gain", "scale down to", "scale up to"],
                rows,
            );
            h.push_str("<h2>Points</h2>");
            table(
                &mut h,
                &[
                    "controller",
                    "scale 1",
                    "scale 2",
                    "P(fail)",
                    "diverged or saturating",
                    "p95 error (mm)",
                    "chattering",
                    "power (W)",
                ],
                pts.iter()
                    .map(|p| {
                        let (a, b) = if p["controller"] == "smc" {
                            ("lambda_p_scale", "lambda_i_scale")
                        } else {
                            ("p_scale", "i_scale")
                        };
                        vec![
                            p["controller"].as_str().unwrap_or("").into(),
                            g(p, a),
                            g(p, b),
                            g(&p["failures"], "probability"),
                            g(&p["diverged_or_saturated"], "probability"),
                            g(p, "p95_error_sum_mm"),
                            g(p, "chattering"),
                            g(p, "mean_power_w"),
                        ]
                    })
                    .collect(),
            );
        }
    }
    h
}

fn page(study: &Study, gs: &GainStudy, s: &Value, figs: &[McFigure], pngs: &[Vec<u8>]) -> String {
    let title = match gs {
        GainStudy::SwitchingGain { .. } => "the switching-gain bound, validated",
        GainStudy::Chattering { .. } => "chattering against gain",
        GainStudy::GainMargin { .. } => "gain margins",
    };
    let mut h = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>{name} — {title}</title><style>{CSS}</style></head><body>\
         <h1>{name}: {title}</h1><p>{desc}</p><p class=\"meta\">{pts} gain points × {n} instances ({total} runs), \
         {sampler} sampler, seed {seed}, on {engine} in {secs:.1} s. Every point runs the same sampled platforms. \
         Source: <code>{src}</code>.</p>",
        name = esc(&study.name),
        desc = esc(&study.description),
        pts = points(s).len(),
        n = s["instances_per_point"],
        total = s["instances"],
        sampler = esc(&s["sampler"].as_str().unwrap_or("").replace('_', " ")),
        seed = s["seed"],
        engine = esc(s["engine"].as_str().unwrap_or("")),
        secs = f(&s["seconds"]),
        src = esc(&study.source.display().to_string()),
    );
    if let GainStudy::SwitchingGain { .. } = gs {
        h.push_str(&verdict_html(s));
        h.push_str(&bound_html(study, s));
    }
    if !matches!(gs, GainStudy::GainMargin { .. }) {
        h.push_str("<h2>Points</h2>");
    }
    h.push_str(&points_table(gs, s));
    h.push_str("<h2>Figures</h2>");
    for (i, (fig, png)) in figs.iter().zip(pngs).enumerate() {
        h.push_str(&figure_html(fig, &format!("G{}", i + 1), png));
    }
    h.push_str(
        "<p class=\"note\">Files beside this page: <code>summary.json</code> (every number here), <code>points.csv</code> \
         (one row per gain point), <code>instances.csv</code> (one row per point and instance).</p></body></html>",
    );
    h
}

/// Writes the figures (`dir/figures/`) and `dir/report.html` of a gain study into
/// `dir` (a fresh staging directory the caller swaps in whole).
pub fn write(
    dir: &Path,
    study: &Study,
    gs: &GainStudy,
    summary: &Value,
    run: &StudyRun,
) -> Result<(), ReportError> {
    ensure_font()?;
    let fig_dir = dir.join(FIGURES_DIR);
    std::fs::create_dir_all(&fig_dir).map_err(io_error(&fig_dir))?;
    let figs = match gs {
        GainStudy::SwitchingGain { .. } => sg_figures(summary, run),
        GainStudy::Chattering { .. } => ch_figures(summary),
        GainStudy::GainMargin { .. } => gm_figures(summary),
    };
    let mut staging = Staging {
        dir: dir.to_path_buf(),
        files: Vec::new(),
    };
    let mut pngs = Vec::with_capacity(figs.len());
    for fig in &figs {
        pngs.push(render(fig, &mut staging)?);
    }
    staging.write(
        Path::new(REPORT_HTML),
        page(study, gs, summary, &figs, &pngs).as_bytes(),
    )
}
