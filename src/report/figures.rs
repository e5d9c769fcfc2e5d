//! The report's figures, after the paper's Section 4: the path (Fig. 7), the leg and
//! pose errors (Fig. 8), the accumulated absolute error (Fig. 9) and the power
//! (Fig. 10). Each figure is built as data ([`Figure`]: panels of line series) and
//! drawn by one routine onto a PNG bitmap (at twice its layout size, with hexrobust's
//! own text rasteriser: [`super::raster`]) and an SVG drawing.
//!
//! Text is set in DejaVu Sans, embedded in the binary and registered with plotters
//! under the family "sans-serif", so PNGs get their labels on machines without fonts.
//! Series are decimated to at most [`MAX_POINTS`] points, keeping each bucket's
//! minimum and maximum so that spikes survive.

use super::{ordered, ControllerResult, ReportError, Staging, FIGURES_DIR};
use crate::kernel::{Trace, TraceStep};
use crate::model::controller::Law;
use crate::study::Study;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

pub(crate) use super::raster::{ensure_font, FONT_FAMILY};

/// Most points drawn per series.
pub(crate) const MAX_POINTS: usize = 2000;

/// The figures' file names (without extension), in report order.
#[cfg(test)]
pub(crate) const NAMES: [&str; 8] = [
    "fig7a_trajectory",
    "fig7b_leg_setpoints",
    "fig8a_leg_errors_pi",
    "fig8b_leg_errors_smc",
    "fig8c_pose_errors_pi",
    "fig8d_pose_errors_smc",
    "fig9_accumulated_error",
    "fig10_power",
];

const WIDTH: u32 = 1000;
/// Figure height for one, two and three panels.
const HEIGHTS: [u32; 3] = [600, 720, 900];
const LEGEND_WIDTH: i32 = 170;

/// One colour per leg, l1..l6.
pub(crate) const LEG_COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
/// x, y, z (and α, β, γ).
const AXIS_COLORS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
];
pub(crate) const GREY: RGBColor = RGBColor(110, 110, 110);

/// The colour of the study's `index`-th controller (the paper's PI first: blue, its
/// SMC second: red), cycling after eight.
pub(crate) fn controller_color(index: usize) -> RGBColor {
    const PALETTE: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    PALETTE[index % PALETTE.len()]
}

/// One line of a panel.
#[derive(Clone, Debug)]
pub(crate) struct Series {
    /// Legend text; empty for none.
    pub label: String,
    pub color: RGBColor,
    pub points: Vec<(f64, f64)>,
    pub dashed: bool,
    pub width: u32,
}

/// One chart: axes, labels and lines.
#[derive(Clone, Debug)]
pub(crate) struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Fixed y-range; from the data when `None`.
    pub y_range: Option<(f64, f64)>,
}

/// A figure: one or two panels stacked.
#[derive(Clone, Debug)]
pub(crate) struct Figure {
    /// File name without extension: one of [`NAMES`] for the paper's figures,
    /// `fig8_leg_errors_<name>` and `fig8_pose_errors_<name>` for another controller.
    pub name: String,
    /// "Fig. 7a" etc.
    pub number: String,
    pub title: String,
    /// What the figure shows, for the page.
    pub caption: String,
    pub panels: Vec<Panel>,
}

impl Figure {
    /// Width and height in layout pixels (the PNG has twice as many each way).
    pub(crate) fn size(&self) -> (u32, u32) {
        (WIDTH, HEIGHTS[self.panels.len().clamp(1, HEIGHTS.len()) - 1])
    }
    pub(crate) fn png(&self) -> PathBuf {
        Path::new(FIGURES_DIR).join(format!("{}.png", self.name))
    }
    pub(crate) fn svg(&self) -> PathBuf {
        Path::new(FIGURES_DIR).join(format!("{}.svg", self.name))
    }
}

/// Reduces `points` to at most `max` finite points: in order, each bucket's minimum
/// and maximum (by y). Non-finite points are dropped.
pub(crate) fn decimate(points: Vec<(f64, f64)>, max: usize) -> Vec<(f64, f64)> {
    let points: Vec<(f64, f64)> = points
        .into_iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    if points.len() <= max || max < 2 {
        return points;
    }
    let size = points.len().div_ceil(max / 2);
    let mut out = Vec::with_capacity(max);
    for chunk in points.chunks(size) {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let (a, b) = (lo.min(hi), lo.max(hi));
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out
}

fn line(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Series {
    // One pixel wide: plotters joins thicker polylines with miters, which shoot far out
    // of the chart at the sharp reversals of a chattering signal.
    Series {
        label: label.into(),
        color,
        points: decimate(points, MAX_POINTS),
        dashed: false,
        width: 1,
    }
}

/// A dashed horizontal line at `y` across `x`.
fn hline(label: impl Into<String>, color: RGBColor, y: f64, x: (f64, f64)) -> Series {
    let points = if y.is_finite() {
        vec![(x.0, y), (x.1, y)]
    } else {
        Vec::new()
    };
    Series {
        label: label.into(),
        color,
        points,
        dashed: true,
        width: 2,
    }
}

fn of(trace: &Trace, f: impl Fn(&TraceStep) -> Option<f64>) -> Vec<(f64, f64)> {
    trace
        .steps
        .iter()
        .filter_map(|s| f(s).map(|v| (s.t_s, v)))
        .collect()
}

fn time_span(trace: &Trace) -> (f64, f64) {
    let t0 = trace.steps.first().map_or(0.0, |s| s.t_s);
    let t1 = trace.steps.last().map_or(1.0, |s| s.t_s);
    (t0, t1)
}

/// Smallest and largest finite value, or `None`.
pub(crate) fn extent(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.filter(|v| v.is_finite()).fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// The largest magnitude an axis reaches. Plotters' tick placement does not finish on
/// ranges near the largest doubles, and no physical quantity of a run is near this.
pub(crate) const AXIS_LIMIT: f64 = 1e12;

/// A drawable range: padded by 5 %, never empty, within ±[`AXIS_LIMIT`].
pub(crate) fn padded(r: Option<(f64, f64)>) -> (f64, f64) {
    let (lo, hi) = padded_unclamped(r);
    let c = |v: f64| v.clamp(-AXIS_LIMIT, AXIS_LIMIT);
    if c(lo) < c(hi) {
        (c(lo), c(hi))
    } else {
        // both beyond one end: the last stretch before the limit
        (c(lo).min(c(hi) - 1.0), c(hi).max(c(lo) + 1.0))
    }
}

fn padded_unclamped(r: Option<(f64, f64)>) -> (f64, f64) {
    match r {
        None => (-1.0, 1.0),
        Some((lo, hi)) if hi - lo <= f64::EPSILON * hi.abs().max(lo.abs()).max(1e-300) => {
            let d = if lo == 0.0 { 1.0 } else { 0.05 * lo.abs() };
            (lo - d, hi + d)
        }
        Some((lo, hi)) => {
            // 0.05 (hi − lo) written so that it stays finite for any finite lo and hi
            // (0.1 and 0.5 make it the same number whenever hi − lo does not overflow)
            let d = 0.1 * (0.5 * hi - 0.5 * lo);
            ((lo - d).max(-f64::MAX), (hi + d).min(f64::MAX))
        }
    }
}

impl Panel {
    fn new(title: impl Into<String>, y_label: impl Into<String>, series: Vec<Series>) -> Panel {
        Panel {
            title: title.into(),
            x_label: "time t (s)".into(),
            y_label: y_label.into(),
            series,
            y_range: None,
        }
    }
    fn data_y(&self) -> Option<(f64, f64)> {
        extent(self.series.iter().flat_map(|s| s.points.iter().map(|p| p.1)))
    }
    fn x_range(&self) -> (f64, f64) {
        let r = extent(self.series.iter().flat_map(|s| s.points.iter().map(|p| p.0)));
        match r {
            Some((lo, hi)) if hi > lo => (lo, hi),
            other => padded(other),
        }
    }
    fn y_range(&self) -> (f64, f64) {
        self.y_range.unwrap_or_else(|| padded(self.data_y()))
    }
}

/// Gives the panels the same y-range: the union of their data.
fn share_y(panels: &mut [&mut Panel]) {
    let r = extent(panels.iter().filter_map(|p| p.data_y()).flat_map(|(a, b)| [a, b]));
    let r = padded(r);
    for p in panels.iter_mut() {
        p.y_range = Some(r);
    }
}

const POS: [&str; 3] = ["x", "y", "z"];
const ANG: [&str; 3] = ["α", "β", "γ"];

/// Pose error of a frame row: pose − pose_d, angles wrapped into [−180°, 180°).
fn pose_error(s: &TraceStep) -> Option<[f64; 6]> {
    let p = s.pose?;
    Some(std::array::from_fn(|c| {
        let d = p[c] - s.pose_d[c];
        if c >= 3 {
            (d + 180.0).rem_euclid(360.0) - 180.0
        } else {
            d
        }
    }))
}

fn rows_note(trace: &Trace) -> String {
    let n = trace.steps.len();
    let frames_only = trace.steps.iter().all(|s| s.pose.is_some());
    let kind = if frames_only {
        "50 Hz frames"
    } else {
        "recorded control steps"
    };
    if n > MAX_POINTS {
        format!("{n} {kind}, drawn as a min/max envelope of at most {MAX_POINTS} points per line")
    } else {
        format!("{n} {kind}")
    }
}

/// Legs whose error curve differs from a lower-numbered leg's by an RMS of at most 1 %
/// of the chart's range, and so is (nearly) hidden under it: on a path symmetric about the x–z plane
/// the mirror pairs 1↔6, 2↔5 and 3↔4 move almost alike.
fn hidden_legs(trace: &Trace) -> String {
    let Some((lo, hi)) = extent(trace.steps.iter().flat_map(|s| s.e_mm)) else {
        return String::new();
    };
    let tol = 0.01 * (hi - lo);
    let n = trace.steps.len().max(1) as f64;
    let rms = |i: usize, j: usize| {
        (trace
            .steps
            .iter()
            .map(|s| (s.e_mm[i] - s.e_mm[j]).powi(2))
            .sum::<f64>()
            / n)
            .sqrt()
    };
    let same = |i: usize, j: usize| rms(i, j) <= tol;
    let pairs: Vec<String> = (1..6)
        .filter_map(|j| {
            (0..j)
                .find(|&i| same(i, j))
                .map(|i| format!("l{} ≈ l{}", j + 1, i + 1))
        })
        .collect();
    if pairs.is_empty() {
        String::new()
    } else {
        format!(
            " Nearly coinciding curves (RMS difference ≤ 1 % of the range) hide one another: {}.",
            pairs.join(", ")
        )
    }
}

/// File name, figure number and the number of the figure it pairs with: the paper's
/// for its PI and SMC (named `pi` and `smc`), `fig8_<what>_<name>` for any other.
fn per_controller(
    r: &ControllerResult,
    pi: [&str; 3],
    smc: [&str; 3],
    what: &str,
) -> (String, String, String) {
    let c = &r.controller;
    let paper = match c.law {
        Law::Pi if c.name == "pi" => Some(pi),
        Law::Smc if c.name == "smc" => Some(smc),
        _ => None,
    };
    match paper {
        Some([n, num, other]) => (n.into(), num.into(), other.into()),
        None => (
            format!("fig8_{what}_{}", c.name),
            format!("Fig. 8 ({})", c.name),
            "the other controllers' figures".into(),
        ),
    }
}

fn leg_errors(r: &ControllerResult) -> Figure {
    let (name, number, other) = per_controller(
        r,
        ["fig8a_leg_errors_pi", "Fig. 8a", "Fig. 8b"],
        ["fig8b_leg_errors_smc", "Fig. 8b", "Fig. 8a"],
        "leg_errors",
    );
    let series = (0..6)
        .map(|i| {
            line(
                format!("l{}", i + 1),
                LEG_COLORS[i],
                of(&r.trace, |s| Some(s.e_mm[i])),
            )
        })
        .collect();
    Figure {
        name,
        number,
        title: format!("Leg length errors under {}", r.controller.label()),
        caption: format!(
            "Leg length error e = l − l_d (true minus desired leg length, mm) of the six legs under {} against time (s); same y-range as {other}. Peak |e| {} mm. From {}.{}",
            r.controller.label(),
            super::summary::fmt_num(r.metrics.peak_leg_error_mm, 2),
            rows_note(&r.trace),
            hidden_legs(&r.trace)
        ),
        panels: vec![Panel::new("", "leg error e = l − l_d (mm)", series)],
    }
}

fn pose_errors(study: &Study, r: &ControllerResult) -> Figure {
    let (name, number, other) = per_controller(
        r,
        ["fig8c_pose_errors_pi", "Fig. 8c", "Fig. 8d"],
        ["fig8d_pose_errors_smc", "Fig. 8d", "Fig. 8c"],
        "pose_errors",
    );
    let tol = study.focus_tol_mm;
    let frames = Trace {
        steps: r
            .trace
            .steps
            .iter()
            .filter(|s| s.pose.is_some())
            .cloned()
            .collect(),
    };
    let span = time_span(&frames);
    let mut pos: Vec<Series> = (0..3)
        .map(|c| {
            line(
                POS[c],
                AXIS_COLORS[c],
                of(&frames, |s| pose_error(s).map(|e| e[c])),
            )
        })
        .collect();
    pos.push(hline(format!("z focus tol. ±{tol} mm"), GREY, tol, span));
    pos.push(hline("", GREY, -tol, span));
    let ang = (0..3)
        .map(|c| {
            line(
                ANG[c],
                AXIS_COLORS[c],
                of(&frames, |s| pose_error(s).map(|e| e[3 + c])),
            )
        })
        .collect();
    let fk_note = if r.metrics.fk_failures > 0 {
        format!(
            " {} frames where forward kinematics failed are missing.",
            r.metrics.fk_failures
        )
    } else {
        String::new()
    };
    Figure {
        name,
        number,
        title: format!("Platform pose errors under {}", r.controller.label()),
        caption: format!(
            "Pose error under {}: forward kinematics of the true leg lengths minus the desired pose, at the {} 50 Hz frames. Top: position x, y, z (mm) with the ±{tol} mm focus tolerance on z dashed; bottom: orientation α, β, γ (degrees); against time (s). The y-ranges differ from {other}'s; the dashed tolerance gives the scale.{fk_note}",
            r.controller.label(),
            frames.steps.len()
        ),
        panels: vec![Panel::new("position error", "position error (mm)", pos), Panel::new("orientation error", "angle error (deg)", ang)],
    }
}

/// A quantity of both controllers on one chart, with each run's mean dashed.
fn both(
    results: &[ControllerResult],
    value: fn(&TraceStep) -> f64,
    mean: fn(&crate::kernel::metrics::RunMetrics) -> f64,
    unit: &str,
) -> Vec<Series> {
    let mut series = Vec::new();
    for r in ordered(results) {
        series.push(line(
            r.controller.label(),
            controller_color(r.index),
            of(&r.trace, |s| Some(value(s))),
        ));
    }
    for r in ordered(results) {
        let m = mean(&r.metrics);
        let label = format!(
            "{} mean {} {unit}",
            r.controller.label(),
            super::summary::fmt_num(m, 2)
        );
        series.push(hline(label, controller_color(r.index), m, time_span(&r.trace)));
    }
    series
}

fn paper_pair(study: &Study, f: fn(&crate::study::PaperFigures) -> (f64, f64), unit: &str) -> String {
    study.paper.as_ref().map_or_else(String::new, |p| {
        let (a, b) = f(p);
        format!(" The paper reports {a} {unit} (PI) and {b} {unit} (SMC).")
    })
}

fn means_note(
    results: &[ControllerResult],
    mean: fn(&crate::kernel::metrics::RunMetrics) -> f64,
    unit: &str,
) -> String {
    ordered(results)
        .iter()
        .map(|r| {
            format!(
                "{} {} {unit}",
                r.controller.label(),
                super::summary::fmt_num(mean(&r.metrics), 2)
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Where the solid lines come from.
fn lines_note(results: &[ControllerResult]) -> String {
    let parts: Vec<String> = ordered(results)
        .iter()
        .map(|r| format!("{}: {}", r.controller.label(), rows_note(&r.trace)))
        .collect();
    format!("Solid lines: {}.", parts.join("; "))
}

/// Whether the trace row `s` is one of the 50 Hz frames (every `log_every`-th step).
fn is_frame(study: &Study, s: &TraceStep) -> bool {
    let k = (s.t_s / study.dt_s).round() as usize;
    k.is_multiple_of(study.log_every.max(1))
}

/// Fig. 10: the total power at the 50 Hz frames only, as the paper logged it. Drawn at
/// every control step, the SMC's chattering turns into a solid band whose spikes crowd
/// the title; the y-axis runs from 0 to 10 % above the largest value drawn.
fn power_figure(study: &Study, results: &[ControllerResult]) -> Figure {
    let mut series = Vec::new();
    let mut notes = Vec::new();
    for r in ordered(results) {
        let frames: Vec<(f64, f64)> = r
            .trace
            .steps
            .iter()
            .filter(|s| is_frame(study, s))
            .map(|s| (s.t_s, s.total_power_w))
            .collect();
        notes.push(format!(
            "{} {} frames, peak over every control step {} W",
            r.controller.label(),
            frames.len(),
            super::summary::fmt_num(r.metrics.peak_total_power_w, 2)
        ));
        series.push(line(r.controller.label(), controller_color(r.index), frames));
    }
    for r in ordered(results) {
        let m = r.metrics.mean_power_w;
        let label = format!(
            "{} mean {} W",
            r.controller.label(),
            super::summary::fmt_num(m, 2)
        );
        series.push(hline(label, controller_color(r.index), m, time_span(&r.trace)));
    }
    let mut panel = Panel::new("", "total power (W)", series);
    let hi = panel.data_y().map_or(0.0, |(_, hi)| hi.max(0.0));
    let top = if hi > 0.0 { 1.1 * hi } else { 1.0 };
    panel.y_range = Some((-0.02 * top, top));
    Figure {
        name: "fig10_power".into(),
        number: "Fig. 10".into(),
        title: "Total actuator power".into(),
        caption: format!(
            "Total power of the six actuators Σ_i |d_i| · P_max (W), with P_max = {} W at full duty, against time (s). Solid lines: the power at the 50 Hz frames only (one every {} control steps), the rate at which the paper logged its data; the duty's chattering between frames is not drawn ({}). The y-axis runs from 0 to 10 % above the largest value drawn ({} W), so nothing is clipped. Dashed: the average over every 1 kHz control step ({}).{}",
            study.power_max_w,
            study.log_every,
            notes.join("; "),
            super::summary::fmt_num(hi, 2),
            means_note(results, |m| m.mean_power_w, "W"),
            paper_pair(study, |p| (p.pi_mean_power_w, p.smc_mean_power_w), "W"),
        ),
        panels: vec![panel],
    }
}

/// Every figure the results allow, in report order. Figures of a controller that was
/// not run are left out.
pub(crate) fn build(study: &Study, results: &[ControllerResult]) -> Vec<Figure> {
    let mut figs = Vec::new();
    let Some(first) = ordered(results).first().copied() else {
        return figs;
    };
    let t = &first.trace;
    let xy = (0..2)
        .map(|c| line(POS[c], AXIS_COLORS[c], of(t, |s| Some(s.pose_d[c]))))
        .collect();
    let z = vec![line(POS[2], AXIS_COLORS[2], of(t, |s| Some(s.pose_d[2])))];
    let mut panels = vec![
        Panel::new("position x, y", "x, y (mm)", xy),
        Panel::new("height z", "z (mm)", z),
    ];
    let constant = |c: usize| t.steps.iter().all(|s| s.pose_d[c] == t.steps[0].pose_d[c]);
    let orientation = if (3..6).all(constant) {
        let a = t.steps[0].pose_d;
        format!(
            " The orientation is constant, (α, β, γ) = ({}, {}, {})°, and not drawn.",
            a[3], a[4], a[5]
        )
    } else {
        let ang = (0..3)
            .map(|c| line(ANG[c], AXIS_COLORS[c], of(t, |s| Some(s.pose_d[3 + c]))))
            .collect();
        panels.push(Panel::new("orientation α, β, γ", "angle (deg)", ang));
        String::new()
    };
    let parts = if panels.len() == 3 {
        "position x, y (mm, top), height z (mm, middle) and orientation α, β, γ (degrees, bottom)"
    } else {
        "position x, y (mm, top) and height z (mm, bottom)"
    };
    figs.push(Figure {
        name: "fig7a_trajectory".into(),
        number: "Fig. 7a".into(),
        title: "Desired platform trajectory".into(),
        caption: format!("Desired platform pose along the inspection path: {parts} of the platform frame against time (s).{orientation}"),
        panels,
    });
    let legs = (0..6)
        .map(|i| line(format!("l{}", i + 1), LEG_COLORS[i], of(t, |s| Some(s.l_d_mm[i]))))
        .collect();
    figs.push(Figure {
        name: "fig7b_leg_setpoints".into(),
        number: "Fig. 7b".into(),
        title: "Leg length set-points".into(),
        caption: format!(
            "Leg length set-points l_d of the six legs (mm), from inverse kinematics of the desired pose, against time (s); the stroke is {}–{} mm.",
            study.stroke_mm[0], study.stroke_mm[1]
        ),
        panels: vec![Panel::new("", "leg length set-point l_d (mm)", legs)],
    });

    let mut leg_figs: Vec<Figure> = ordered(results).into_iter().map(leg_errors).collect();
    share_y(&mut leg_figs.iter_mut().map(|f| &mut f.panels[0]).collect::<Vec<_>>());
    figs.extend(leg_figs);

    // Each pose figure keeps its own y-ranges: PI's errors would flatten SMC's; the
    // dashed focus tolerance gives the scale.
    figs.extend(ordered(results).into_iter().map(|r| pose_errors(study, r)));

    let acc = both(results, |s| s.abs_error_sum_mm, |m| m.mean_abs_error_sum_mm, "mm");
    figs.push(Figure {
        name: "fig9_accumulated_error".into(),
        number: "Fig. 9".into(),
        title: "Accumulated absolute leg error".into(),
        caption: format!(
            "Accumulated absolute error Σ_i |l_i − l_d,i| over the six legs (mm) against time (s); dashed: its average over every 1 kHz control step ({}).{} {}",
            means_note(results, |m| m.mean_abs_error_sum_mm, "mm"),
            paper_pair(study, |p| (p.pi_mean_abs_error_sum_mm, p.smc_mean_abs_error_sum_mm), "mm"),
            lines_note(results)
        ),
        panels: vec![Panel::new("", "Σ |l − l_d| over six legs (mm)", acc)],
    });
    figs.push(power_figure(study, results));
    figs
}

/// Decimals for tick labels over `lo..hi` (about eight ticks).
pub(crate) fn tick_decimals(lo: f64, hi: f64) -> usize {
    let step = (hi - lo).abs() / 8.0;
    if !(step.is_finite() && step > 0.0) {
        return 1;
    }
    (-step.log10().floor()).clamp(0.0, 9.0) as usize
}

/// A tick label: `decimals` decimals, and no "−0".
pub(crate) fn tick(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

fn style(s: &Series) -> ShapeStyle {
    ShapeStyle {
        color: s.color.to_rgba(),
        filled: false,
        stroke_width: s.width,
    }
}

/// Draws `fig` onto `root`.
fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let body = root.titled(&fig.title, (FONT_FAMILY, 22))?;
    let w = body.dim_in_pixel().0;
    let areas = body.split_evenly((fig.panels.len().max(1), 1));
    for (area, panel) in areas.iter().zip(&fig.panels) {
        let (plot, legend) = area.split_horizontally(w as i32 - LEGEND_WIDTH);
        let (x0, x1) = panel.x_range();
        let (y0, y1) = panel.y_range();
        let mut builder = ChartBuilder::on(&plot);
        builder
            .margin(8)
            .margin_right(20)
            .x_label_area_size(44)
            .y_label_area_size(84);
        if !panel.title.is_empty() {
            builder.caption(&panel.title, (FONT_FAMILY, 16));
        }
        let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1)?;
        let (xd, yd) = (tick_decimals(x0, x1), tick_decimals(y0, y1));
        let x_fmt = move |v: &f64| tick(*v, xd);
        let y_fmt = move |v: &f64| tick(*v, yd);
        chart
            .configure_mesh()
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .max_light_lines(4)
            .x_desc(panel.x_label.as_str())
            .y_desc(panel.y_label.as_str())
            .label_style((FONT_FAMILY, 14))
            .axis_desc_style((FONT_FAMILY, 15))
            .light_line_style(RGBColor(238, 238, 238))
            .bold_line_style(RGBColor(215, 215, 215))
            .x_labels(10)
            .y_labels(8)
            .draw()?;
        // Solid lines in reverse order (the first on top), then the dashed ones over them.
        let solid = panel.series.iter().rev().filter(|s| !s.dashed);
        for s in solid.chain(panel.series.iter().filter(|s| s.dashed)) {
            if s.points.is_empty() {
                continue;
            }
            if s.dashed {
                chart.draw_series(DashedLineSeries::new(s.points.iter().copied(), 10, 6, style(s)))?;
            } else {
                chart.draw_series(LineSeries::new(s.points.iter().copied(), style(s)))?;
            }
        }
        let font = (FONT_FAMILY, 14)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Left, VPos::Center));
        let mut y = 36;
        for s in panel.series.iter().filter(|s| !s.label.is_empty()) {
            let key = ShapeStyle {
                stroke_width: 2,
                ..style(s)
            };
            if s.dashed {
                legend.draw(&PathElement::new(vec![(4, y), (12, y)], key))?;
                legend.draw(&PathElement::new(vec![(18, y), (28, y)], key))?;
            } else {
                legend.draw(&PathElement::new(vec![(4, y), (28, y)], key))?;
            }
            legend.draw(&Text::new(s.label.clone(), (34, y), font.clone()))?;
            y += 22;
        }
    }
    Ok(())
}

fn plot_error(fig: &Figure, e: impl std::fmt::Display) -> ReportError {
    ReportError::Plot {
        figure: fig.name.clone(),
        message: e.to_string(),
    }
}

/// A failed PNG write as the file and its cause in words ("…/fig.png: No space left on
/// device"), not the bitmap backend's debug text.
fn png_error(
    fig: &Figure,
    path: &Path,
    e: plotters::drawing::DrawingAreaErrorKind<plotters_bitmap::BitMapBackendError>,
) -> ReportError {
    use plotters::drawing::DrawingAreaErrorKind as Area;
    use plotters_backend::DrawingErrorKind as Drawing;
    use plotters_bitmap::BitMapBackendError as Bitmap;
    match e {
        Area::BackendError(Drawing::DrawingError(Bitmap::IOError(source))) => ReportError::Io {
            path: path.to_path_buf(),
            source,
        },
        Area::BackendError(Drawing::DrawingError(Bitmap::ImageError(image))) => {
            plot_error(fig, format!("{}: {image}", path.display()))
        }
        Area::BackendError(Drawing::DrawingError(Bitmap::InvalidBuffer)) => plot_error(
            fig,
            format!("{}: the pixel buffer does not fit the figure", path.display()),
        ),
        Area::BackendError(Drawing::FontError(f)) => plot_error(fig, format!("font: {f}")),
        other => plot_error(fig, format!("{}: {other}", path.display())),
    }
}

/// Draws `fig` as PNG and SVG into the staging directory; returns the PNG's path
/// relative to it.
pub(crate) fn render(fig: &Figure, staging: &mut Staging) -> Result<PathBuf, ReportError> {
    ensure_font()?;
    let png = fig.png();
    {
        let path = staging.path(&png);
        let root = super::raster::HiDpi::new(&path, fig.size()).into_drawing_area();
        draw(&root, fig).map_err(|e| plot_error(fig, e))?;
        root.present().map_err(|e| png_error(fig, &path, e))?;
    }
    staging.written(&png)?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, fig.size()).into_drawing_area();
        draw(&root, fig).map_err(|e| plot_error(fig, e))?;
        root.present().map_err(|e| plot_error(fig, e))?;
    }
    staging.write(&fig.svg(), svg.as_bytes())?;
    Ok(png)
}
