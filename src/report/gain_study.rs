//! The reports of the gain studies ([`crate::analysis::gain_study`]): `summary.json`,
//! `points.csv` and `instances.csv`, figures (PNG and SVG) and a self-contained
//! `report.html`, every number read from the study's typed
//! [`Summary`] or from its instances. [`run_study`] runs a study and writes its
//! report whole.
//!
//! Figures, by file name (without extension):
//!
//! - switching gain: `sg_violations`, `sg_reached`, `sg_reach_time`, `sg_p95_error`, `sg_chattering`,
//!   `sg_power` against η/η_min (η_min, the sampled η_min and the saturation limit
//!   marked; the reference controllers at their own gains as dashed lines where they
//!   have the measure), and `sg_band_margin`, the histogram of max |s| over its band;
//! - chattering: `ch_chattering`, `ch_error`, `ch_power` (heat maps over η and φ for
//!   tanh, and over k₁ and k₂ for super-twisting), `ch_sign` (sign against tanh along
//!   η, super-twisting at its own gains as a line) and `ch_tradeoff` (error against
//!   chattering for every law, Pareto front, the study's gains and the reference
//!   controllers);
//! - gain tolerance (the `[gain_margin]` study): `gm_p95_error`, `gm_failure`,
//!   `gm_diverged_or_saturated` (heat maps, one per controller) and
//!   `gm_tolerance_ranges` (failure probability along each axis, with the tolerance
//!   range's edges and their confidence intervals).

use super::chart::{
    colour_scale, figure_html, hline, interval, line, log_range, render, sig, Axis, Cell, Chart, Interval,
    Mark, McFigure,
};
use super::figures::{ensure_font, extent, GREY};
use super::html::esc;
use super::montecarlo::{histogram, shared_bins};
use super::{io_error, ReportDir, ReportError, Staging, FIGURES_DIR, REPORT_HTML, SUMMARY_JSON};
use crate::analysis::columns::{count, flag, opt as onum, real as num};
use crate::analysis::gain_study::{
    execute, ChatteringPoint, ChatteringResults, Coords, EdgeInterval, GainMarginResults, GainStudy,
    MarginPoint, Measures, PointId, ReferencePoint, Results, StudyRun, Summary, SwitchingGainResults,
    SwitchingPoint, ToleranceRange,
};
use crate::analysis::montecarlo;
use crate::engine::BackendChoice;
use crate::kernel::metrics::METRICS;
use crate::model::controller::{Controller, Law, Switching};
use crate::model::trajectory::Setpoints;
use crate::study::Study;
use plotters::style::RGBColor;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

const TANH: RGBColor = RGBColor(31, 119, 180);
const SIGN: RGBColor = RGBColor(214, 39, 40);
const STW: RGBColor = RGBColor(23, 160, 170);
const PI_COLOR: RGBColor = RGBColor(255, 127, 14);
const BOUND: RGBColor = RGBColor(30, 30, 30);
const SAMPLED: RGBColor = RGBColor(44, 160, 44);
const SATURATION: RGBColor = RGBColor(148, 103, 189);

/// The colour of a point's law: tanh, sign, super-twisting, PI.
fn law_color(id: &PointId) -> RGBColor {
    match (id.law, id.switching) {
        (Law::Smc, Some(Switching::Sign)) => SIGN,
        (Law::Smc, _) => TANH,
        (Law::SuperTwisting, _) => STW,
        (Law::Pi, _) => PI_COLOR,
    }
}

/// What the page calls a controller: its name, and its law when the name is not the law's.
fn controller_label(study: &Study, name: &str) -> String {
    study
        .controller(name)
        .map_or_else(|| name.to_string(), |c| c.label())
}

/// Nine-digit equality, for grid coordinates.
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * b.abs()
}

fn or_dash(v: f64) -> String {
    if v.is_finite() {
        sig(v)
    } else {
        "–".into()
    }
}

fn opt(v: Option<f64>) -> f64 {
    v.unwrap_or(f64::NAN)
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

fn switching_series(r: &SwitchingGainResults) -> Vec<(&'static str, RGBColor, Vec<&SwitchingPoint>)> {
    [(Switching::Tanh, "tanh", TANH), (Switching::Sign, "sign", SIGN)]
        .into_iter()
        .map(|(sw, name, c)| {
            let v: Vec<&SwitchingPoint> = r.points.iter().filter(|p| p.id.switching == Some(sw)).collect();
            (name, c, v)
        })
        .filter(|x| !x.2.is_empty())
        .collect()
}

/// The colour of the marks of the study's own gains.
const STUDY_GAIN: RGBColor = RGBColor(0, 0, 0);

/// The switching-gain study's SMC's own η, if the study names it.
fn study_eta(study: &Study, s: &Summary) -> Option<f64> {
    let GainStudy::SwitchingGain { controller, .. } = &s.settings else {
        return None;
    };
    match study.controller(controller).map(|c| c.controller) {
        Some(Controller::Smc(p)) => Some(p.eta),
        _ => None,
    }
}

fn eta_marks(study: &Study, s: &Summary, r: &SwitchingGainResults) -> Vec<Mark> {
    let eta_min = r.eta_min;
    let mut marks = Vec::new();
    if let Some(eta) = study_eta(study, s) {
        marks.push(Mark::VLine {
            label: format!("study gain η = {} ({} η_min)", sig(eta), sig(eta / eta_min)),
            color: STUDY_GAIN,
            x: eta / eta_min,
            dashed: false,
            tag: "study gain".into(),
        });
    }
    marks.extend([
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
            x: r.eta_min_sampled / eta_min,
            dashed: true,
            tag: "sampled".into(),
        },
        Mark::VLine {
            label: "saturation limit η_sat".into(),
            color: SATURATION,
            x: r.eta_saturation / eta_min,
            dashed: true,
            tag: "η_sat".into(),
        },
    ]);
    marks
}

/// One measure against η/η_min for each switching function; `reference` gives the
/// measure of a reference point, drawn as a dashed line across.
#[allow(clippy::too_many_arguments)]
fn sg_figure(
    study: &Study,
    s: &Summary,
    r: &SwitchingGainResults,
    name: &str,
    title: &str,
    ylabel: &str,
    get: &dyn Fn(&SwitchingPoint) -> f64,
    reference: Option<&dyn Fn(&Measures) -> f64>,
    caption: String,
) -> McFigure {
    let series = switching_series(r);
    let xs = extent(r.points.iter().map(SwitchingPoint::ratio));
    let x = log_range(xs);
    let refs: Vec<(&ReferencePoint, f64)> = match reference {
        Some(g) => r
            .references
            .iter()
            .map(|p| (p, g(&p.measures)))
            .filter(|p| p.1.is_finite())
            .collect(),
        None => Vec::new(),
    };
    let ys = extent(
        series
            .iter()
            .flat_map(|(_, _, v)| v.iter().map(|p| get(p)))
            .chain(refs.iter().map(|p| p.1)),
    );
    let y = from_zero(ys);
    let mut marks = Vec::new();
    for (label, c, v) in &series {
        let pts: Vec<(f64, f64)> = v
            .iter()
            .map(|p| (p.ratio(), get(p)))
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
    for (p, v) in &refs {
        marks.push(hline(
            format!("{} at its own gains", controller_label(study, &p.id.controller)),
            law_color(&p.id),
            *v,
            x,
        ));
    }
    marks.extend(eta_marks(study, s, r));
    figure(
        name,
        title,
        caption,
        vec![Chart {
            title: String::new(),
            x: Axis::log("η / η_min (ratio to the continuous-time bound)", x),
            y: Axis::linear(ylabel, y),
            marks,
        }],
        1,
        460,
    )
}

fn sg_figures(study: &Study, s: &Summary, r: &SwitchingGainResults, run: &StudyRun) -> Vec<McFigure> {
    let n = s.instances_per_point;
    let v0 = match &s.settings {
        GainStudy::SwitchingGain {
            initial_velocity_error_m_s,
            ..
        } => *initial_velocity_error_m_s,
        _ => f64::NAN,
    };
    let refs_note = if r.references.is_empty() {
        ""
    } else {
        " Dashed lines across: the study's other controllers at their own gains, from the same start."
    };
    let mut out = Vec::new();
    // violation probability with its Clopper–Pearson band
    let mut fig = sg_figure(
        study,
        s,
        r,
        "sg_violations",
        "Band violations against the switching gain",
        "violation probability (fraction of instances)",
        &|p| p.violation_probability,
        None,
        format!(
            "Fraction of the {n} instances per point whose true sliding variable left its band after entering it \
             (or that diverged), with 95 % Clopper–Pearson bands. Where the ultimate bound exists (η above r_eff(η)) \
             the band is φ·atanh(r_eff/η) plus the sampling terms; elsewhere, the boundary layer plus those terms."
        ),
    );
    for (_, c, v) in switching_series(r) {
        let band: Vec<(f64, f64, f64)> = v
            .iter()
            .filter_map(|p| {
                let [lo, hi] = p.violations_ci95?;
                Some((p.ratio(), lo, hi))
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
        study,
        s,
        r,
        "sg_reached",
        "Instances whose sliding variable reached its band",
        "fraction reached (all six legs)",
        &|p| p.reached_fraction,
        None,
        "Fraction of instances on which every leg's true |s| entered the band during the run (they start off the \
         surface by the study's initial velocity error)."
            .into(),
    ));
    out.push(sg_figure(
        study,
        s,
        r,
        "sg_reach_time",
        "When the sliding variable reached its band",
        "median time to enter the band (s)",
        &|p| opt(p.reach_time_s.median),
        None,
        format!(
            "Median over the instances that entered their band of the time the last of the six legs' true |s| \
             entered it, from the start {} mm/s off the surface (summary.json gives the p95 and the maximum, \
             instances.csv every instance).",
            sig(v0 * 1e3)
        ),
    ));
    out.push(sg_figure(
        study,
        s,
        r,
        "sg_p95_error",
        "Tracking error against the switching gain",
        "p95 of the mean accumulated |error| (mm)",
        &|p| p.measures.p95_error_sum_mm,
        Some(&|m| m.p95_error_sum_mm),
        format!(
            "95th percentile over the instances of the time-averaged sum of the six legs' |error| (diverged instances \
             count as infinite).{refs_note}"
        ),
    ));
    out.push(sg_figure(
        study,
        s,
        r,
        "sg_chattering",
        "Chattering against the switching gain",
        "|Δ duty| per control step (full duty = 1)",
        &|p| p.measures.chattering,
        Some(&|m| m.chattering),
        format!(
            "Mean over the instances of the mean absolute change of the duty between control steps (a fraction of full \
             duty per 1 ms).{refs_note}"
        ),
    ));
    out.push(sg_figure(
        study,
        s,
        r,
        "sg_power",
        "Power against the switching gain",
        "mean total power (W)",
        &|p| p.measures.mean_power_w,
        Some(&|m| m.mean_power_w),
        format!("Mean over the instances of the six actuators' average total power.{refs_note}"),
    ));
    // histogram of max |s| / band, above the sampled bound
    let eta_s = r.eta_min_sampled;
    let mut samples: Vec<(&str, RGBColor, Vec<f64>)> = Vec::new();
    for (sw, name, c) in [(Switching::Tanh, "tanh", TANH), (Switching::Sign, "sign", SIGN)] {
        let v: Vec<f64> = run
            .points
            .iter()
            .filter(|p| {
                !p.point.reference && p.point.switching == Some(sw) && opt(p.point.coords.eta) > eta_s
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
                y: Axis::counts("instances (count)", (0.0, top * 1.1)),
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

/// How the heat maps' captions read their colours.
const HEAT_COLOURS: &str = "Colours: the bar at each panel's right, light low and dark high; on a log scale where the \
     panel's values span more than a decade (all positive, largest over smallest above 10), linear otherwise and \
     for probabilities (0 to 1).";

/// A heat map over `(x, y, value)` cells on log-spaced axes; `mark` outlines the cell
/// at the study's own gains.
#[allow(clippy::too_many_arguments)]
fn heat_chart(
    data: &[(f64, f64, f64)],
    xlabel: &str,
    ylabel: &str,
    title: &str,
    value: &str,
    fmt: &dyn Fn(f64) -> String,
    range: Option<(f64, f64)>,
    mark: Option<(f64, f64)>,
) -> Chart {
    let xs = sorted_unique(data.iter().map(|d| d.0));
    let ys = sorted_unique(data.iter().map(|d| d.1));
    let (xe, ye) = (log_edges(&xs), log_edges(&ys));
    let find = |v: &[f64], x: f64| v.iter().position(|a| (a - x).abs() <= 1e-9 * a.abs());
    let mut cells = Vec::new();
    for &(x, y, v) in data {
        let (Some(i), Some(j)) = (find(&xs, x), find(&ys, y)) else {
            continue;
        };
        cells.push(Cell {
            x: xe[i],
            y: ye[j],
            centre: (xs[i], ys[j]),
            value: v,
            text: if v.is_finite() { fmt(v) } else { "–".into() },
        });
    }
    let (lo, hi, log) = colour_scale(cells.iter().map(|c| c.value), range);
    // the study's own cell gets an outline (a dot would hide its number)
    let outline = mark.and_then(|(mx, my)| {
        let c = cells
            .iter()
            .find(|c| (c.centre.0 - mx).abs() <= 1e-9 * mx && (c.centre.1 - my).abs() <= 1e-9 * my)?;
        let ((x0, x1), (y0, y1)) = (c.x, c.y);
        Some(vec![(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)])
    });
    let mut marks = vec![Mark::Cells {
        label: value.into(),
        cells,
        lo,
        hi,
        log,
    }];
    if let Some(points) = outline {
        marks.push(Mark::Line {
            label: "study gain (outlined cell)".into(),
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

/// The chattering study's SMC and super-twisting controllers' own gains: (η, φ in
/// mm/s when tanh) and (k₁, k₂).
struct OwnGains {
    smc: Option<(f64, Option<f64>, Switching)>,
    stw: Option<(f64, f64)>,
}

fn own_gains(study: &Study, gs: &GainStudy) -> OwnGains {
    let GainStudy::Chattering {
        controller,
        super_twisting,
        ..
    } = gs
    else {
        return OwnGains { smc: None, stw: None };
    };
    let smc = match study.controller(controller).map(|c| c.controller) {
        Some(Controller::Smc(p)) => Some((
            p.eta,
            (p.switching == Switching::Tanh).then_some(p.phi * 1e3),
            p.switching,
        )),
        _ => None,
    };
    let stw =
        super_twisting
            .as_ref()
            .and_then(|g| match study.controller(&g.controller).map(|c| c.controller) {
                Some(Controller::SuperTwisting(p)) => Some((p.k1, p.k2)),
                _ => None,
            });
    OwnGains { smc, stw }
}

type Get<'a> = &'a dyn Fn(&Measures) -> f64;
type Fmt<'a> = &'a dyn Fn(f64) -> String;

fn ch_figures(study: &Study, s: &Summary, r: &ChatteringResults) -> Vec<McFigure> {
    let pts = &r.points;
    let of = |law: Law, sw: Option<Switching>| -> Vec<&ChatteringPoint> {
        pts.iter()
            .filter(|p| p.id.law == law && (sw.is_none() || p.id.switching == sw) && !p.id.off_grid)
            .collect()
    };
    let tanh = of(Law::Smc, Some(Switching::Tanh));
    let sign = of(Law::Smc, Some(Switching::Sign));
    let stw = of(Law::SuperTwisting, None);
    let own = own_gains(study, &s.settings);
    let smc_mark = own.smc.and_then(|(eta, phi, _)| Some((eta, phi?)));
    let n = s.instances_per_point;
    let mut out = Vec::new();
    let items: [(&str, &str, &str, Get, Fmt); 3] = [
        (
            "ch_chattering",
            "chattering, mean |Δ duty| per step",
            "mean |Δ duty| per step (full duty = 1)",
            &|m| m.chattering,
            &|v| format!("{v:.3}"),
        ),
        (
            "ch_error",
            "mean accumulated |error| (mm)",
            "mean accumulated |error| (mm)",
            &|m| m.mean_error_sum_mm,
            &|v| format!("{v:.2}"),
        ),
        (
            "ch_power",
            "mean total power (W)",
            "mean total power (W)",
            &|m| m.mean_power_w,
            &|v| format!("{v:.1}"),
        ),
    ];
    for (name, title, value, get, fmt) in items {
        let mut charts = Vec::new();
        if !tanh.is_empty() {
            let data: Vec<(f64, f64, f64)> = tanh
                .iter()
                .map(|p| (opt(p.coords.eta), opt(p.coords.phi_mm_s), get(&p.measures)))
                .collect();
            charts.push(heat_chart(
                &data,
                "switching gain η (fraction of full duty)",
                "boundary layer φ (mm/s)",
                "tanh(s/φ)",
                value,
                fmt,
                None,
                smc_mark,
            ));
        }
        if !stw.is_empty() {
            let data: Vec<(f64, f64, f64)> = stw
                .iter()
                .map(|p| {
                    (
                        opt(p.coords.k1_per_sqrt_m_s),
                        opt(p.coords.k2_per_s),
                        get(&p.measures),
                    )
                })
                .collect();
            charts.push(heat_chart(
                &data,
                "k₁ (duty per √(m/s))",
                "k₂ (duty per s)",
                "super-twisting",
                value,
                fmt,
                None,
                own.stw,
            ));
        }
        if charts.is_empty() {
            continue;
        }
        let what = match (tanh.is_empty(), stw.is_empty()) {
            (false, false) => "over η and φ for tanh(s/φ), over k₁ and k₂ for super-twisting",
            (false, true) => "over η and φ for tanh(s/φ)",
            _ => "over k₁ and k₂ for super-twisting",
        };
        let cols = charts.len();
        out.push(figure(
            name,
            &format!("{} {what}", capitalised(title)),
            format!(
                "Each cell: the mean over the same {n} instances at those gains, over those that did not diverge (the \
                 table gives the diverged count); the outlined cell is the study's own gains (study gain). {HEAT_COLOURS}"
            ),
            charts,
            cols,
            560,
        ));
    }
    if !sign.is_empty() {
        let mut charts = Vec::new();
        let phi0 = own.smc.and_then(|o| o.1).unwrap_or(f64::NAN);
        let eta0 = own.smc.map(|o| o.0);
        let stw_own = pts
            .iter()
            .find(|p| p.id.law == Law::SuperTwisting && p.id.paper_gains);
        let items: [(Get, &str); 3] = [
            (&|m| m.chattering, "|Δ duty| per step (full duty = 1)"),
            (&|m| m.mean_error_sum_mm, "mean accumulated |error| (mm)"),
            (&|m| m.mean_power_w, "mean total power (W)"),
        ];
        for (get, label) in items {
            let xy = |v: &[&ChatteringPoint]| -> Vec<(f64, f64)> {
                let mut o: Vec<(f64, f64)> =
                    v.iter().map(|p| (opt(p.coords.eta), get(&p.measures))).collect();
                o.sort_by(|a, b| a.0.total_cmp(&b.0));
                o
            };
            let near: Vec<&ChatteringPoint> = {
                let phis = sorted_unique(tanh.iter().map(|p| opt(p.coords.phi_mm_s)));
                let best = phis
                    .iter()
                    .copied()
                    .min_by(|a, b| (a / phi0).ln().abs().total_cmp(&(b / phi0).ln().abs()));
                tanh.iter()
                    .filter(|p| best.is_some_and(|b| same(opt(p.coords.phi_mm_s), b)))
                    .copied()
                    .collect()
            };
            let phi_near = near.first().map_or(f64::NAN, |p| opt(p.coords.phi_mm_s));
            let (a, b) = (xy(&sign), xy(&near));
            let stw_y = stw_own.map(|p| get(&p.measures)).filter(|v| v.is_finite());
            let all: Vec<(f64, f64)> = a.iter().chain(&b).copied().collect();
            let x = log_range(extent(all.iter().map(|p| p.0)));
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
            if let (Some(y), Some(p)) = (stw_y, stw_own) {
                marks.push(hline(
                    format!(
                        "super-twisting at its own gains (k₁ = {}, k₂ = {})",
                        sig(opt(p.coords.k1_per_sqrt_m_s)),
                        sig(opt(p.coords.k2_per_s))
                    ),
                    STW,
                    y,
                    x,
                ));
            }
            if let Some(eta) = eta0 {
                marks.push(Mark::VLine {
                    label: format!("study gain η = {}", sig(eta)),
                    color: STUDY_GAIN,
                    x: eta,
                    dashed: false,
                    tag: "study gain".into(),
                });
            }
            let ys = extent(all.iter().map(|p| p.1).chain(stw_y));
            charts.push(Chart {
                title: label.into(),
                x: Axis::log("switching gain η (fraction of full duty)", x),
                y: Axis::linear(label, from_zero(ys)),
                marks,
            });
        }
        out.push(figure(
            "ch_sign",
            "sgn(s) against tanh(s/φ) along η",
            format!(
                "The sign function (eq 21) against the boundary layer at the φ nearest the study's, on the same \
                 instances.{}",
                if stw_own.is_some() {
                    " The dashed line across: the super-twisting controller at its own gains (its duty is continuous: \
                     the discontinuity acts on the integrator)."
                } else {
                    ""
                }
            ),
            charts,
            1,
            900,
        ));
    }
    // the trade-off
    let xy = |m: &Measures| (m.mean_error_sum_mm, m.chattering);
    let mut marks = Vec::new();
    for (label, c, keep) in [
        (
            "σ = tanh",
            TANH,
            &(|p: &ChatteringPoint| p.id.law == Law::Smc && p.id.switching == Some(Switching::Tanh))
                as &dyn Fn(&ChatteringPoint) -> bool,
        ),
        ("σ = sign", SIGN, &|p: &ChatteringPoint| {
            p.id.law == Law::Smc && p.id.switching == Some(Switching::Sign)
        }),
        ("super-twisting", STW, &|p: &ChatteringPoint| {
            p.id.law == Law::SuperTwisting
        }),
    ] {
        let v: Vec<(f64, f64)> = pts
            .iter()
            .filter(|p| keep(p))
            .map(|p| xy(&p.measures))
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        if !v.is_empty() {
            marks.push(Mark::Dots {
                label: format!("{label} ({} gain points)", v.len()),
                color: c,
                points: v,
                radius: 4,
            });
        }
    }
    let mut fp: Vec<(f64, f64)> = pts.iter().filter(|p| p.pareto).map(|p| xy(&p.measures)).collect();
    fp.sort_by(|a, b| a.0.total_cmp(&b.0));
    marks.push(line("Pareto front (no point better on both)", BOUND, fp));
    for p in pts.iter().filter(|p| p.id.paper_gains) {
        let gains = match p.id.law {
            Law::SuperTwisting => format!(
                "k₁ = {}, k₂ = {}",
                sig(opt(p.coords.k1_per_sqrt_m_s)),
                sig(opt(p.coords.k2_per_s))
            ),
            _ => match p.coords.phi_mm_s {
                Some(phi) => format!("η = {}, φ = {} mm/s, tanh", sig(opt(p.coords.eta)), sig(phi)),
                None => format!("η = {}, sign", sig(opt(p.coords.eta))),
            },
        };
        marks.push(Mark::Dots {
            label: format!(
                "study gain of {}: {gains}",
                controller_label(study, &p.id.controller)
            ),
            color: if p.id.law == Law::SuperTwisting {
                STW
            } else {
                SATURATION
            },
            points: vec![xy(&p.measures)],
            radius: 8,
        });
    }
    for p in &r.references {
        marks.push(Mark::Dots {
            label: format!(
                "reference: {} at its own gains",
                controller_label(study, &p.id.controller)
            ),
            color: law_color(&p.id),
            points: vec![xy(&p.measures)],
            radius: 7,
        });
    }
    let all: Vec<(f64, f64)> = pts
        .iter()
        .map(|p| &p.measures)
        .chain(r.references.iter().map(|p| &p.measures))
        .map(xy)
        .filter(|p| p.0.is_finite() && p.1 > 0.0)
        .collect();
    out.push(figure(
        "ch_tradeoff",
        "Tracking error against chattering",
        "Every gain point of the grids (mean over the same instances), by law; the line joins the Pareto-optimal \
         points of all of them. A point above and right of the front is dominated: another gain (or law) has less \
         error and less chattering. Reference controllers, at their own gains, are drawn but not on the front."
            .into(),
        vec![Chart {
            title: String::new(),
            x: Axis::log(
                "mean accumulated |error| (mm)",
                log_range(extent(all.iter().map(|p| p.0))),
            ),
            y: Axis::log(
                "chattering, mean |Δ duty| per step (full duty = 1)",
                log_range(extent(all.iter().map(|p| p.1))),
            ),
            marks,
        }],
        1,
        560,
    ));
    out
}

fn capitalised(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map_or_else(String::new, |f| f.to_uppercase().collect::<String>() + c.as_str())
}

// ---------------------------------------------------------------------------------------
// Gain tolerance ranges (the `[gain_margin]` study)
// ---------------------------------------------------------------------------------------

/// A gain's symbol on the page.
fn gain_symbol(key: &str) -> &str {
    match key {
        "p_per_mm" => "P",
        "i_per_mm_s" => "I",
        "lambda_p_per_s" => "λ_P",
        "lambda_i_per_s2" => "λ_I",
        other => other,
    }
}

fn gm_figures(study: &Study, s: &Summary, r: &GainMarginResults) -> Vec<McFigure> {
    let threshold = r.failure_threshold;
    let spec = &r.failure_spec;
    let n = s.instances_per_point;
    let of =
        |name: &str| -> Vec<&MarginPoint> { r.points.iter().filter(|p| p.id.controller == name).collect() };
    let cols = r.gain_tolerance_ranges.len().clamp(1, 2);
    let rows = r.gain_tolerance_ranges.len().div_ceil(cols).max(1) as u32;
    let mut out = Vec::new();
    type GetM<'a> = &'a dyn Fn(&MarginPoint) -> f64;
    type Item<'a> = (&'a str, String, GetM<'a>, Fmt<'a>, Option<(f64, f64)>);
    let items: [Item; 3] = [
        (
            "gm_p95_error",
            "p95 of the mean accumulated |error| (mm)".to_string(),
            &|p| p.measures.p95_error_sum_mm,
            &|v| format!("{v:.2}"),
            None,
        ),
        (
            "gm_failure",
            format!("P(fail: {spec} or diverged)"),
            &|p| p.failures.probability,
            &|v| format!("{v:.2}"),
            Some((0.0, 1.0)),
        ),
        (
            "gm_diverged_or_saturated",
            "fraction diverged or saturating".to_string(),
            &|p| p.diverged_or_saturated.probability,
            &|v| format!("{v:.2}"),
            Some((0.0, 1.0)),
        ),
    ];
    for (name, title, get, fmt, range) in items {
        let charts = r
            .gain_tolerance_ranges
            .iter()
            .map(|m| {
                let data: Vec<(f64, f64, f64)> = of(&m.controller)
                    .iter()
                    .map(|p| {
                        let [a, b] = p.scales();
                        (a, b, get(p))
                    })
                    .collect();
                let [a, b] = m.axes.map(gain_symbol);
                heat_chart(
                    &data,
                    &format!("{a} / study's {a} (ratio)"),
                    &format!("{b} / study's {b} (ratio)"),
                    &controller_label(study, &m.controller),
                    &title,
                    fmt,
                    range,
                    Some((1.0, 1.0)),
                )
            })
            .collect();
        out.push(figure(
            name,
            &format!("{title} over the gains"),
            format!(
                "Each cell: {n} instances of the randomised plant at the study's gains times the scales on the axes; \
                 the outlined cell is the study's own gains (1, 1), the study gain. A saturating instance has a leg saturated on more than \
                 the study's fraction of the control steps. {HEAT_COLOURS}"
            ),
            charts,
            cols,
            560 * rows,
        ));
    }
    // failure probability along each axis through (1, 1) and the diagonal
    let mut charts = Vec::new();
    for m in &r.gain_tolerance_ranges {
        let sel = of(&m.controller);
        let one = |v: f64| (v.ln()).abs() < 1e-9;
        let names = m.axes.map(gain_symbol);
        let mut marks = Vec::new();
        let mut all_x = Vec::new();
        type Keep<'a> = &'a dyn Fn([f64; 2]) -> bool;
        let lines: [(String, RGBColor, Keep, usize, &ToleranceRange); 3] = [
            (
                format!("{} scaled", names[0]),
                TANH,
                &|s| one(s[1]),
                0,
                &m.along[0],
            ),
            (
                format!("{} scaled", names[1]),
                SIGN,
                &|s| one(s[0]),
                1,
                &m.along[1],
            ),
            (
                "both scaled together".into(),
                PI_COLOR,
                &|s| (s[0] / s[1]).ln().abs() < 1e-9,
                0,
                &m.both,
            ),
        ];
        for (k, (name, color, keep, axis, range)) in lines.into_iter().enumerate() {
            // the edges' intervals as bars just above the threshold, one row per line
            let y = threshold + 0.035 * (k + 1) as f64;
            let mut items = Vec::new();
            if let (Some(lo), Some(e)) = (range.down_to, range.down_to_interval) {
                items.push(Interval {
                    y,
                    lo: e.outer,
                    hi: e.inner.unwrap_or(1.0),
                    value: lo,
                    note: String::new(),
                });
            }
            if let (Some(hi), Some(e)) = (range.up_to, range.up_to_interval) {
                items.push(Interval {
                    y,
                    lo: e.inner.unwrap_or(1.0),
                    hi: e.outer,
                    value: hi,
                    note: String::new(),
                });
            }
            if !items.is_empty() {
                // unlabelled: the line's colour and the caption say what they are
                marks.push(Mark::Intervals {
                    label: String::new(),
                    color,
                    items,
                });
            }
            let mut v: Vec<(f64, f64)> = sel
                .iter()
                .filter(|p| keep(p.scales()))
                .map(|p| (p.scales()[axis], p.failures.probability))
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
        marks.push(Mark::VLine {
            label: "study gain (scale 1)".into(),
            color: STUDY_GAIN,
            x: 1.0,
            dashed: false,
            tag: "study gain".into(),
        });
        charts.push(Chart {
            title: format!("{}: gain tolerance range", controller_label(study, &m.controller)),
            x: Axis::log("scale on the study's gains (ratio)", x),
            y: Axis::linear(format!("P(fail: {spec} or diverged)"), (0.0, 1.05)),
            marks,
        });
    }
    out.push(figure(
        "gm_tolerance_ranges",
        "Failure probability as each gain is scaled: the gain tolerance ranges",
        format!(
            "Along the lines of the grid through the study's gains: one gain scaled with the other at its study value, \
             and both together. The gain tolerance range is the range of scales around 1 over which the failure \
             probability stays at or under the threshold {} (a performance specification on these platforms, not a \
             classical gain margin: see the classical margins of the robustness report or `hexrobust margins`). Bars \
             just above the threshold, one row per line in its colour: each edge (dot) and where it lies with {} % joint confidence \
             (from the points' Clopper–Pearson intervals; a bar reaching 1 means the study's own gains are not confirmed \
             to pass, and a bar to the grid's end that the edge may lie beyond it).",
            sig(threshold),
            sig(100.0 * r.edge_confidence)
        ),
        charts,
        cols,
        520 * rows,
    ));
    out
}

// ---------------------------------------------------------------------------------------
// The page
// ---------------------------------------------------------------------------------------

/// The lines `hexrobust run` prints after a gain study.
pub fn headline(s: &Summary) -> Vec<String> {
    match &s.results {
        Results::SwitchingGain(r) => {
            let v = &r.verdict;
            let part = |t: &crate::analysis::gain_study::Tally| {
                format!(
                    "{} violations in {} counted runs (started outside their band){}",
                    t.violations,
                    t.instances,
                    if t.started_inside_band.runs > 0 {
                        format!(
                            "; not counted, started inside their band: {} runs, {} violations",
                            t.started_inside_band.runs, t.started_inside_band.violations
                        )
                    } else {
                        String::new()
                    }
                )
            };
            vec![
                r.status_line.clone(),
                format!(
                    "eta_min = {:.4} (continuous), {:.4} (with sampling terms); saturation above eta = {:.3}",
                    r.eta_min, r.eta_min_sampled, r.eta_saturation
                ),
                format!("above eta_min: {}", part(&v.above_eta_min)),
                format!("above the sampled eta_min: {}", part(&v.above_eta_min_sampled)),
                format!(
                    "above the sampled eta_min and below saturation: {}",
                    part(&v.above_eta_min_sampled_unsaturated_path)
                ),
                format!("at or below eta_min: {}", part(&v.below_eta_min)),
            ]
        }
        Results::Chattering(r) => {
            let mut out = vec![format!(
                "{} points on the error-chattering Pareto front",
                r.pareto_front.len()
            )];
            let mut names: Vec<&str> = r.points.iter().map(|p| p.id.controller.as_str()).collect();
            names.dedup();
            for name in names {
                let of: Vec<&ChatteringPoint> = r.points.iter().filter(|p| p.id.controller == name).collect();
                let on = of.iter().filter(|p| p.pareto).count();
                let own = of.iter().find(|p| p.id.paper_gains).is_some_and(|p| p.pareto);
                out.push(format!(
                    "{name}: {on} of {} points on the front; its own gains are {}on it",
                    of.len(),
                    if own { "" } else { "not " }
                ));
            }
            out
        }
        Results::GainMargin(r) => r
            .gain_tolerance_ranges
            .iter()
            .map(|m| {
                let part = |label: &str, e: &ToleranceRange| {
                    format!(
                        "{label} {} {}..{} {}",
                        e.down_to.map_or("-".into(), sig),
                        edge_words(e.down_to_interval, true),
                        e.up_to.map_or("-".into(), sig),
                        edge_words(e.up_to_interval, false)
                    )
                };
                format!(
                    "{} gain tolerance range (scales with failure probability <= {}; each edge's {} % interval in brackets): {}, {}, {}",
                    m.controller,
                    sig(r.failure_threshold),
                    sig(100.0 * r.edge_confidence),
                    part(m.axes[0], &m.along[0]),
                    part(m.axes[1], &m.along[1]),
                    part("both", &m.both)
                )
            })
            .collect(),
    }
}

/// An edge's interval in brackets, low end first: `[outer, inner]` for the lower edge
/// (`down`), `[inner, outer]` for the upper; `≤`/`≥` where the outer end is the grid's
/// and the edge may lie beyond it, `1?` where the study's own gains are not confirmed
/// to pass.
fn edge_words(e: Option<EdgeInterval>, down: bool) -> String {
    let Some(e) = e else {
        return String::new();
    };
    let inner = e.inner.map_or_else(|| "1?".to_string(), sig);
    let outer = match (e.outer_at_grid_edge, down) {
        (true, true) => format!("≤ {}", sig(e.outer)),
        (true, false) => format!("≥ {}", sig(e.outer)),
        (false, _) => sig(e.outer),
    };
    if down {
        format!("[{outer}, {inner}]")
    } else {
        format!("[{inner}, {outer}]")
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

/// The bound's friction allowance in words: the friction itself, or what the law's
/// nominal Coulomb term leaves of it.
fn friction_html(b: &crate::analysis::bound::Analysis) -> String {
    let own = format!(
        "breakaway force plus the screw's load-dependent loss at the largest thread load {:.2} N",
        b.thread_load_max_n
    );
    if b.coulomb_model_n > 0.0 {
        format!(
            "The law cancels a nominal Coulomb force F̂<sub>c</sub> = {} N; the friction ({:.3} N at most: {own})              leaves a residual of at most {:.3} N with exact sensing and {:.3} N with the velocity estimate's error              ε<sub>v</sub>, near rest, where the term's direction is the estimate's.",
            crate::model::controller::shown(b.coulomb_model_n),
            b.friction_uncompensated_n,
            b.friction_n,
            b.friction_sampled_n
        )
    } else {
        format!(
            "At most {:.3} N ({own}); the law's model has no friction term.",
            b.friction_n
        )
    }
}

fn bound_html(study: &Study, r: &SwitchingGainResults) -> String {
    let b = &r.bound;
    let t = &b.terms;
    let re = &b.reaching;
    let mm = |v: f64| format!("{:.3}", v * 1e3);
    let mut h = String::new();
    let _ = write!(
        h,
        "<h2 id=\"bound\">The bound</h2><p>On the sliding surface s = ė + λ<sub>P</sub>e + λ<sub>I</sub>∫e the plant \
         under the law of eq 31 obeys m ṡ = p̃ − F η σ(ŝ), where p̃ collects the mismatch between the true m, b, k, F, \
         payload and the controller's nominal ones at the <i>true</i> state, the disturbance, the friction the \
         controller's model leaves out and what the sensor's estimates carry into the law's cancellation. \
         V = m s²/2 decreases at least as fast as ε|s| when F η ≥ |p̃| + ε (docs/model.md; the printed eq 25 has the \
         sign of ε wrong).</p>\
         <p><b>Reaching phase.</b> Every run starts at |s(0)| = {} mm/s, {} × the widest band of the study's points \
         (or the study's own value if larger), so that every run starts outside its band. While |s| ≤ s₀ the \
         surface's filters bound the errors: |ė| ≤ ‖G<sub>v</sub>‖₁ s₀ = {} mm/s and |e| ≤ ‖G<sub>x</sub>‖₁ s₀ = {:.4} mm \
         (‖G<sub>v</sub>‖₁ = {:.3}, ‖G<sub>x</sub>‖₁ = {:.3e} s{}), and p̃ is evaluated over those errors.{}</p>\
         <p><b>Friction.</b> {}</p>\
         <p class=\"meta\">Continuous time: <b>η_min = {:.4}</b> (|p̃|<sub>max</sub> = {:.3} N, ε = {} N; reached \
         {:.3} s into the path on leg {}, at {}).</p>\
         <p><b>Sensing.</b> The controller's velocity is the filtered difference of {}-bit readings: quantisation \
         α q/T = {} mm/s, the filter's lag on the path's acceleration {} mm/s (q = {:.4} mm, α = {:.4}); sensor noise \
         of {} counts (v̂ standard deviation {} mm/s) is allowed at k = {:.2} standard deviations, so that a run's \
         noise exceeds the allowance anywhere with probability at most {} (union bound over its samples): \
         ε<sub>v</sub> = {} mm/s, ε<sub>x</sub> = {:.4} mm. <b>The bound holds with probability at least {} per run.</b> \
         {}</p>\
         <p class=\"meta\"><b>The bound this study checks: η_min = {:.4}</b> (r = max |p̃|/F = {:.4}; reached at {}).</p>\
         <p><b>The band</b>, one definition at every η: above the bound φ·atanh(r/η), at and below it the band at the \
         bound φ·atanh(r/η_min) (the theory promises nothing there; a run that keeps to it shows how conservative \
         the bound is), plus the sampling terms at the run's η: |ŝ − s| ≤ {} mm/s, the filter's lag τ_f = {:.2} ms and \
         one held {} ms period on the acceleration (|p̃| + Fη)/m. For sgn(s) the continuous band is 0.</p>\
         <p>Saturation: with the nominal model the equivalent duty on the path and the reaching errors reaches {:.3}, \
         so for η above <b>η_sat = {:.3}</b> the law saturates and the reaching condition can fail.{}</p>",
        mm(re.initial_s_m_s),
        crate::analysis::gain_study::START_OUTSIDE,
        mm(re.velocity_error_m_s),
        re.position_error_m * 1e3,
        re.velocity_gain,
        re.position_gain_s,
        if re.offset_m > 0.0 {
            format!(
                "; with the start offset's free response: + sup|ė<sub>h</sub>| E₀ and + sup|e<sub>h</sub>| E₀, sup|ė<sub>h</sub>| = {:.3} 1/s, sup|e<sub>h</sub>| = {:.4}",
                re.offset_velocity_gain_per_s, re.offset_position_gain
            )
        } else {
            String::new()
        },
        if re.offset_m > 0.0 {
            format!(
                " Every leg also starts up to E₀ = {} mm off its first set-point (switching_gain.initial_offset_stroke_fraction of the stroke), e₀ = σ u E₀ on the side σ of its s(0) with u uniform in [0, 1], and its velocity error is lowered by λ<sub>P</sub> e₀, so that |s(0)| is s₀ whatever the offset; every controller of the study starts from that state.",
                mm(re.offset_m)
            )
        } else {
            " Every leg starts on its first set-point (no start offset).".to_string()
        },
        friction_html(b),
        r.eta_min,
        b.continuous.p_tilde_max_n,
        b.epsilon_n,
        b.continuous.step as f64 * study.dt_s,
        b.continuous.leg + 1,
        esc(&b.continuous.vertex),
        study.sensor_bits,
        mm(t.velocity_quantisation_m_s),
        mm(t.velocity_lag_m_s),
        t.q_m * 1e3,
        t.alpha,
        t.noise_counts,
        mm(t.velocity_noise_sd_m_s),
        t.noise_k,
        t.noise_probability,
        mm(t.velocity_error_m_s),
        t.position_error_m * 1e3,
        1.0 - t.noise_probability,
        match b.void_noise_counts {
            Some(v) => format!("Beyond {v:.2} counts of noise no η below saturation satisfies the bound: there it is void."),
            None => String::new(),
        },
        r.eta_min_sampled,
        b.sampled.ratio_max,
        esc(&b.sampled.vertex),
        mm(t.surface_error_m_s),
        t.filter_lag_s * 1e3,
        study.dt_s * 1e3,
        b.max_equivalent_duty,
        r.eta_saturation,
        match &b.admissible {
            Some(why) => format!(" <b>{}</b>", esc(why)),
            None => String::new(),
        },
    );
    h
}

fn tightness_html(r: &SwitchingGainResults) -> String {
    let mut h = String::from("<h3 id=\"tightness\">How tight the bound is</h3>");
    if let Some(why) = &r.bound.admissible {
        let _ = write!(h, "<p class=\"meta\"><b>{}</b></p>", esc(why));
    }
    h.push_str("<ul>");
    for t in &r.tightness {
        let name = match t.switching {
            Switching::Tanh => "tanh(s/φ)",
            Switching::Sign => "sgn(s)",
        };
        let line = match (t.smallest_clean_eta, t.bound_over_smallest_clean) {
            (Some(c), Some(ratio)) => format!(
                "{name}: no violation from η = {c:.4} on (the grid's points up to saturation); the bound {:.4} is {ratio:.2} × that{}",
                r.eta_min_sampled,
                match t.largest_violating_eta {
                    Some(v) => format!("; the largest η with a violation is {v:.4}"),
                    None => "; no point had a violation".into(),
                }
            ),
            _ => format!("{name}: every point up to saturation had a violation"),
        };
        let line = match (t.tightness, t.tightness_interval, t.violation_probability_upper95_at_smallest_clean) {
            (Some(k), Some([lo, hi]), p) => format!(
                "{line}. Tightness (threshold / bound) {k:.3}, between {lo:.3} and {hi:.3} by the grid{}",
                p.map_or(String::new(), |p| format!(
                    "; at the smallest clean η, 0 violations in {} runs: violation probability below {:.4} (95 %)",
                    t.runs_at_smallest_clean, p
                ))
            ),
            _ => line,
        };
        let cost = r.eta_min_sampled - t.eta_min_settled;
        let line = match t.tightness_against_settled {
            Some(k) => format!(
                "{line}. The reaching phase's allowance is {cost:.4} of the bound ({:.0} %): the settled bound, the same derivation with no reaching errors, is {:.4}, and against it the tightness would be {k:.3}",
                100.0 * cost / r.eta_min_sampled,
                t.eta_min_settled
            ),
            None => line,
        };
        let _ = write!(h, "<li>{}</li>", esc(&line));
    }
    h.push_str("</ul>");
    h
}

fn verdict_html(r: &SwitchingGainResults) -> String {
    use crate::analysis::gain_study::{BoundStatus, Tally};
    let v = &r.verdict;
    let line = |t: &Tally, what: &str| {
        format!(
            "<li>{what}: <b>{} violations in {} counted runs</b> (runs that started outside their band); {} of {} distinct platforms violated at one of these points \
             (95 % interval over platforms {}){}{}</li>",
            t.violations,
            t.instances,
            t.platforms_violating,
            t.platforms,
            interval(t.ci95_platforms),
            if t.not_reached > 0 {
                format!("; {} runs never entered their band", t.not_reached)
            } else {
                String::new()
            },
            if t.started_inside_band.runs > 0 {
                format!(
                    ". Not counted: {} runs started inside their band ({} of them left it)",
                    t.started_inside_band.runs, t.started_inside_band.violations
                )
            } else {
                String::new()
            }
        )
    };
    let u = &v.above_eta_min_sampled_unsaturated_path;
    let tested = u.instances > 0;
    let held = r.status == BoundStatus::Held && u.not_reached == 0;
    let cont = v.above_eta_min.instances > 0 && v.above_eta_min.violations == 0;
    format!(
        "<div class=\"{}\"><p id=\"bound-status\"><b>{}</b></p><p><b>Did the bound hold?</b> {}</p><ul>{}{}{}{}</ul>\
         <p class=\"note\">Every point runs the same platforms, so runs at different points are not independent; \
         the intervals are over distinct platforms (one that violated at any of the points counts once), the \
         conservative reading. A run counts only if every leg's true sliding variable started outside the band it \
         is checked against: one that started inside had nothing to reach, and its check could not fail.</p></div>",
        if held { "exact" } else { "warn" },
        esc(&r.status_line),
        if r.status == BoundStatus::Inadmissible {
            "Untested, and it cannot be: no η is admissible for this box, so no point is above a bound that can be met."
        } else if !tested {
            "Untested: no run at a point with η above the sampled η_min and below η_sat started outside its band; extend the sweep, or find why the runs start inside their bands."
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
        line(&v.above_eta_min, "η above η_min (continuous)"),
        line(&v.above_eta_min_sampled, "η above the sampled η_min"),
        line(u, "η above the sampled η_min and below η_sat"),
        line(
            &v.below_eta_min,
            "η at or below η_min: how the failure rate behaves without the bound"
        ),
    )
}

fn sampler_text(k: crate::study::sampling::SamplerKind) -> &'static str {
    use crate::study::sampling::SamplerKind;
    match k {
        SamplerKind::Random => "random",
        SamplerKind::LatinHypercube => "latin hypercube",
        SamplerKind::Sobol => "sobol",
    }
}

fn mark(b: bool) -> String {
    if b {
        "●".into()
    } else {
        String::new()
    }
}

/// The study's own gains of a point, as the tables print them.
fn gains_text(c: &Coords) -> String {
    let mut parts = Vec::new();
    for (k, v) in [
        ("η", c.eta),
        ("φ", c.phi_mm_s),
        ("k₁", c.k1_per_sqrt_m_s),
        ("k₂", c.k2_per_s),
    ] {
        if let Some(v) = v {
            parts.push(format!("{k} = {}", sig(v)));
        }
    }
    parts.join(", ")
}

fn references_table(h: &mut String, study: &Study, refs: &[ReferencePoint]) {
    if refs.is_empty() {
        return;
    }
    h.push_str(
        "<h2>Reference points</h2><p>The study's other controllers, each at its own gains, on the same instances \
         and from the same start.</p>",
    );
    table(
        h,
        &[
            "controller",
            "gains",
            "mean error (mm)",
            "p95 error (mm)",
            "chattering",
            "reversals/s",
            "power (W)",
            "diverged",
        ],
        refs.iter()
            .map(|p| {
                let m = &p.measures;
                vec![
                    controller_label(study, &p.id.controller),
                    gains_text(&p.coords),
                    or_dash(m.mean_error_sum_mm),
                    or_dash(m.p95_error_sum_mm),
                    or_dash(m.chattering),
                    or_dash(m.duty_sign_reversals_per_s),
                    or_dash(m.mean_power_w),
                    format!("{}/{}", m.diverged.count, m.instances),
                ]
            })
            .collect(),
    );
}

fn points_table(study: &Study, s: &Summary) -> String {
    let mut h = String::new();
    match &s.results {
        Results::SwitchingGain(r) => {
            table(
                &mut h,
                &[
                    "σ",
                    "η/η_min",
                    "η",
                    "band (mm/s)",
                    "band",
                    "reached",
                    "violations (counted runs)",
                    "95 % interval",
                    "started inside the band: runs, violations (not counted)",
                    "|s(0)| (mm/s)",
                    "median reach (s)",
                    "p99 settled max|s|/band",
                    "max|s| after entry / band: p95, max",
                    "p95 error (mm)",
                    "chattering",
                    "power (W)",
                ],
                r.points
                    .iter()
                    .map(|p| {
                        vec![
                            p.id.law_label().into(),
                            or_dash(p.ratio()),
                            or_dash(p.eta()),
                            or_dash(p.band_mm_s),
                            match p.band_kind {
                                crate::analysis::bound::BandKind::Ultimate => "ultimate",
                                crate::analysis::bound::BandKind::AtBound => "at_bound",
                            }
                            .into(),
                            or_dash(p.reached_fraction),
                            format!("{}/{}", p.violations, p.counted),
                            interval(p.violations_ci95),
                            format!(
                                "{}, {}",
                                p.started_inside_band.runs, p.started_inside_band.violations
                            ),
                            format!(
                                "{}{}",
                                or_dash(p.initial_s_mm_s),
                                if p.starts_outside_band {
                                    ""
                                } else {
                                    " (inside the band)"
                                }
                            ),
                            or_dash(opt(p.reach_time_s.median)),
                            or_dash(opt(p.settled_max_s_over_band.p99)),
                            format!(
                                "{}, {}",
                                or_dash(opt(p.overshoot_after_entry.p95)),
                                or_dash(opt(p.overshoot_after_entry.max))
                            ),
                            or_dash(p.measures.p95_error_sum_mm),
                            or_dash(p.measures.chattering),
                            or_dash(p.measures.mean_power_w),
                        ]
                    })
                    .collect(),
            );
            references_table(&mut h, study, &r.references);
        }
        Results::Chattering(r) => {
            table(
                &mut h,
                &[
                    "controller",
                    "law",
                    "η",
                    "φ (mm/s)",
                    "k₁",
                    "k₂",
                    "mean error (mm)",
                    "p95 error (mm)",
                    "chattering",
                    "reversals/s",
                    "power (W)",
                    "diverged",
                    "Pareto",
                    "Pareto (own law)",
                    "study's gains",
                ],
                r.points
                    .iter()
                    .map(|p| {
                        let m = &p.measures;
                        vec![
                            p.id.controller.clone(),
                            p.id.law_label().into(),
                            or_dash(opt(p.coords.eta)),
                            or_dash(opt(p.coords.phi_mm_s)),
                            or_dash(opt(p.coords.k1_per_sqrt_m_s)),
                            or_dash(opt(p.coords.k2_per_s)),
                            or_dash(m.mean_error_sum_mm),
                            or_dash(m.p95_error_sum_mm),
                            or_dash(m.chattering),
                            or_dash(m.duty_sign_reversals_per_s),
                            or_dash(m.mean_power_w),
                            format!("{}/{}", m.diverged.count, m.instances),
                            mark(p.pareto),
                            mark(p.pareto_within_controller),
                            mark(p.id.paper_gains),
                        ]
                    })
                    .collect(),
            );
            references_table(&mut h, study, &r.references);
        }
        Results::GainMargin(r) => {
            let _ = write!(
                h,
                "<h2>Gain tolerance ranges</h2><p>The range of scales on the study's gains, around 1, over which the \
                 failure probability stays at or under {} (a range that ends at the grid's edge may extend beyond it). \
                 This is a tolerance of the gains for a performance specification on the sampled platforms, not a \
                 classical gain margin: that is a factor on the whole loop gain at which the linearised loop loses \
                 stability, in dB (the robustness report's “Classical margins”, or <code>hexrobust margins</code>).</p>\
                 <p class=\"note\">Each edge's interval: with {} % joint confidence the true edge lies in it. Every point \
                 of a line gets the Clopper–Pearson interval of its failure probability at level 1 − {}/m (Bonferroni \
                 over the line's m points, which run the same platforms); a point passes with confidence when its \
                 interval lies below the threshold and fails with confidence when it lies above. Walking out from 1, the \
                 interval runs from the last point of the confident passes to the last point before the first confident \
                 failure. “1?”: the study's own gains are not confirmed to pass, so the range may be empty.</p>",
                sig(r.failure_threshold),
                sig(100.0 * r.edge_confidence),
                sig(1.0 - r.edge_confidence)
            );
            let mut rows = Vec::new();
            for m in &r.gain_tolerance_ranges {
                let [a, b] = m.axes.map(gain_symbol);
                for (label, e) in [(a, &m.along[0]), (b, &m.along[1]), ("both", &m.both)] {
                    let none = || e.note.unwrap_or("none").to_string();
                    let edge = |i: usize| e.at_grid_edge.is_some_and(|g| g[i]);
                    rows.push(vec![
                        controller_label(study, &m.controller),
                        label.to_string(),
                        e.down_to
                            .map_or_else(none, |v| format!("{}{}", if edge(0) { "≤ " } else { "" }, sig(v))),
                        edge_words(e.down_to_interval, true),
                        e.up_to
                            .map_or_else(none, |v| format!("{}{}", if edge(1) { "≥ " } else { "" }, sig(v))),
                        edge_words(e.up_to_interval, false),
                    ]);
                }
            }
            table(
                &mut h,
                &[
                    "controller",
                    "gain",
                    "scale down to",
                    "its interval",
                    "scale up to",
                    "its interval",
                ],
                rows,
            );
            h.push_str("<h2>Points</h2>");
            table(
                &mut h,
                &[
                    "controller",
                    "gains scaled",
                    "scale 1",
                    "scale 2",
                    "P(fail)",
                    "diverged or saturating",
                    "p95 error (mm)",
                    "chattering",
                    "power (W)",
                ],
                r.points
                    .iter()
                    .map(|p| {
                        let [a, b] = p.scales();
                        vec![
                            p.id.controller.clone(),
                            p.axes.map(gain_symbol).join(", "),
                            or_dash(a),
                            or_dash(b),
                            or_dash(p.failures.probability),
                            or_dash(p.diverged_or_saturated.probability),
                            or_dash(p.measures.p95_error_sum_mm),
                            or_dash(p.measures.chattering),
                            or_dash(p.measures.mean_power_w),
                        ]
                    })
                    .collect(),
            );
        }
    }
    h
}

fn page(
    study: &Study,
    s: &Summary,
    verdict: &crate::analysis::verdict::Verdict,
    figs: &[McFigure],
    pngs: &[Vec<u8>],
) -> String {
    let (title, points) = match &s.results {
        Results::SwitchingGain(r) => ("the switching-gain bound, validated", r.points.len()),
        Results::Chattering(r) => ("chattering against gain", r.points.len()),
        Results::GainMargin(r) => ("gain tolerance ranges", r.points.len()),
    };
    let refs = match &s.results {
        Results::SwitchingGain(r) => r.references.len(),
        Results::Chattering(r) => r.references.len(),
        Results::GainMargin(_) => 0,
    };
    let label = |name: &str| controller_label(study, name);
    let own_note = match &s.results {
        Results::SwitchingGain(_) => "The specs are judged at the reference points (the study's other controllers at their own gains); the grid of the studied SMC is in units of the bound, so its own η is judged against the bound instead.",
        _ => "The specs are judged at the points at each controller's own gains (the grid's own-gains point, or the reference point); the point numbers are those of points.csv and instances.csv.",
    };
    let mut own_note = own_note.to_string();
    if verdict.specs.is_empty() && study.montecarlo.as_ref().is_some_and(|m| !m.specs.is_empty()) {
        own_note += " This study has no such point, so no spec is judged here.";
    }
    let mut h = format!(
        "<h1>{name}: {title}</h1>{verdict}<p>{desc}</p>",
        name = esc(&study.name),
        desc = esc(&study.description),
        verdict = super::verdict::html(verdict, &label, &[own_note]),
    );
    let meta = format!(
        "<p class=\"meta\">{points} gain points{refs} × {n} instances ({total} runs), \
         {sampler} sampler, seed {seed}, on {engine} in {secs:.1} s. Every point runs the same sampled platforms. \
         Source: <code>{src}</code>.</p>",
        refs = if refs > 0 {
            format!(" and {refs} reference point{}", if refs == 1 { "" } else { "s" })
        } else {
            String::new()
        },
        n = s.instances_per_point,
        total = s.instances,
        sampler = esc(sampler_text(s.sampler)),
        seed = s.seed,
        engine = esc(&s.engine),
        secs = s.seconds,
        src = esc(&study.source.display().to_string()),
    );
    if let Results::SwitchingGain(r) = &s.results {
        h.push_str(&verdict_html(r));
        h.push_str(&tightness_html(r));
        h.push_str(&bound_html(study, r));
    }
    if !matches!(s.results, Results::GainMargin(_)) {
        h.push_str("<h2>Points</h2>");
    }
    h.push_str(&points_table(study, s));
    h.push_str("<h2>Figures</h2>");
    for (i, (fig, png)) in figs.iter().zip(pngs).enumerate() {
        h.push_str(&figure_html(fig, &format!("G{}", i + 1), png));
    }
    h.push_str(
        "<p class=\"note\">Files beside this page: <code>summary.json</code> (every number here), <code>points.csv</code> \
         (one row per gain point and reference point), <code>instances.csv</code> (one row per point and instance).</p>",
    );
    h.push_str("<h2 id=\"implementation\">Implementation notes</h2>");
    h.push_str(&meta);
    super::html::document(&format!("{} — {title}", study.name), &h)
}

// ---------------------------------------------------------------------------------------
// Files
// ---------------------------------------------------------------------------------------

fn csv_bytes(path: &Path, header: &[String], rows: &[Vec<String>]) -> Result<Vec<u8>, ReportError> {
    let err = |e: csv::Error| ReportError::Io {
        path: path.to_path_buf(),
        source: e.into(),
    };
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header).map_err(err)?;
    for r in rows {
        w.write_record(r).map_err(err)?;
    }
    w.into_inner().map_err(|e| ReportError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    })
}

/// A row of `points.csv`: (column, value).
type CsvRow = Vec<(&'static str, String)>;

fn id_and_coords(role: &str, id: &PointId, c: &Coords) -> CsvRow {
    let mut row = vec![
        ("role", role.to_string()),
        ("controller", id.controller.clone()),
        ("law", id.law.name().to_string()),
        (
            "switching",
            id.switching.map_or(String::new(), |s| match s {
                Switching::Tanh => "tanh".into(),
                Switching::Sign => "sign".into(),
            }),
        ),
        ("paper_gains", flag(id.paper_gains)),
        ("off_grid", flag(id.off_grid)),
    ];
    row.extend(c.columns().map(|(k, v)| (k, onum(v))));
    row
}

fn measure_columns(m: &Measures) -> CsvRow {
    vec![
        ("instances_count", count(m.instances)),
        ("diverged_count", count(m.diverged.count)),
        ("diverged_fraction", num(m.diverged.probability)),
        ("p95_error_sum_mm", num(m.p95_error_sum_mm)),
        ("p95_peak_leg_error_mm", num(m.p95_peak_leg_error_mm)),
        ("mean_error_sum_mm", num(m.mean_error_sum_mm)),
        ("chattering_mean_abs_duty_change_per_step", num(m.chattering)),
        ("duty_sign_reversals_per_s", num(m.duty_sign_reversals_per_s)),
        ("mean_power_w", num(m.mean_power_w)),
        ("mean_saturated_fraction", num(m.mean_saturated_fraction)),
    ]
}

fn reference_row(p: &ReferencePoint) -> CsvRow {
    let mut row = id_and_coords("reference", &p.id, &p.coords);
    row.extend(measure_columns(&p.measures));
    row
}

/// The rows of `points.csv`, from the summary.
fn points_rows(s: &Summary) -> Vec<CsvRow> {
    match &s.results {
        Results::SwitchingGain(r) => r
            .points
            .iter()
            .map(|p| {
                let mut row = id_and_coords("grid", &p.id, &p.coords);
                row.extend(measure_columns(&p.measures));
                row.extend([
                    ("eta_over_eta_min_sampled_1", num(p.eta_over_eta_min_sampled)),
                    ("above_eta_min", flag(p.above_eta_min)),
                    ("above_eta_min_sampled", flag(p.above_eta_min_sampled)),
                    ("band_mm_s", num(p.band_mm_s)),
                    (
                        "band_kind",
                        match p.band_kind {
                            crate::analysis::bound::BandKind::Ultimate => "ultimate",
                            crate::analysis::bound::BandKind::AtBound => "at_bound",
                        }
                        .into(),
                    ),
                    ("reached_count", count(p.reached)),
                    ("reached_fraction", num(p.reached_fraction)),
                    ("reach_time_median_s", onum(p.reach_time_s.median)),
                    ("reach_time_p95_s", onum(p.reach_time_s.p95)),
                    ("violations_count", count(p.violations)),
                    ("violations_fraction", num(p.violation_probability)),
                    (
                        "violations_ci95_low_fraction",
                        onum(p.violations_ci95.map(|c| c[0])),
                    ),
                    (
                        "violations_ci95_high_fraction",
                        onum(p.violations_ci95.map(|c| c[1])),
                    ),
                    (
                        "settled_max_s_over_band_p99_1",
                        onum(p.settled_max_s_over_band.p99),
                    ),
                    ("above_saturation", flag(p.above_saturation)),
                    ("starts_outside_band", flag(p.starts_outside_band)),
                    ("counted_count", count(p.counted)),
                    ("started_inside_band_count", count(p.started_inside_band.runs)),
                    (
                        "started_inside_band_violations_count",
                        count(p.started_inside_band.violations),
                    ),
                    ("initial_s_mm_s", num(p.initial_s_mm_s)),
                    (
                        "overshoot_after_entry_median_1",
                        onum(p.overshoot_after_entry.median),
                    ),
                    ("overshoot_after_entry_p95_1", onum(p.overshoot_after_entry.p95)),
                    ("overshoot_after_entry_p99_1", onum(p.overshoot_after_entry.p99)),
                    ("overshoot_after_entry_max_1", onum(p.overshoot_after_entry.max)),
                ]);
                row
            })
            .chain(r.references.iter().map(reference_row))
            .collect(),
        Results::Chattering(r) => r
            .points
            .iter()
            .map(|p| {
                let mut row = id_and_coords("grid", &p.id, &p.coords);
                row.extend(measure_columns(&p.measures));
                row.push(("pareto", flag(p.pareto)));
                row.push(("pareto_within_controller", flag(p.pareto_within_controller)));
                row
            })
            .chain(r.references.iter().map(reference_row))
            .collect(),
        Results::GainMargin(r) => r
            .points
            .iter()
            .map(|p| {
                let mut row = id_and_coords("grid", &p.id, &p.coords);
                row.insert(6, ("axis1_gain", p.axes[0].to_string()));
                row.insert(7, ("axis2_gain", p.axes[1].to_string()));
                row.extend(measure_columns(&p.measures));
                row.push(("failures_count", count(p.failures.count)));
                row.push(("failures_fraction", num(p.failures.probability)));
                row.push((
                    "diverged_or_saturated_fraction",
                    num(p.diverged_or_saturated.probability),
                ));
                row
            })
            .collect(),
    }
}

/// `points.csv`: one row per point (grid and reference) with the headline measures;
/// the columns are every row's, in order (a row lacking one leaves it empty), and a
/// coordinate no point has is left out.
fn points_csv(path: &Path, s: &Summary, run: &StudyRun) -> Result<Vec<u8>, ReportError> {
    let mut rows = points_rows(s);
    // `point`: the point's place in the run, the number instances.csv and the verdict
    // give it. The summary lists the grid points, then the references, each in the
    // run's order.
    let mut grid = (0..run.points.len()).filter(|&k| !run.points[k].point.reference);
    let mut refs = (0..run.points.len()).filter(|&k| run.points[k].point.reference);
    for r in &mut rows {
        let grid_row = r.iter().any(|(c, v)| *c == "role" && v == "grid");
        let k = if grid_row { grid.next() } else { refs.next() };
        let k = k.ok_or_else(|| ReportError::Results {
            message: "points.csv: the summary has more points than the run".into(),
        })?;
        r.insert(0, ("point", k.to_string()));
    }
    let coord_cols = Coords::default().columns().map(|c| c.0);
    let mut header: Vec<&str> = Vec::new();
    for r in &rows {
        for (k, _) in r {
            if !header.contains(k) {
                header.push(k);
            }
        }
    }
    header.retain(|k| {
        !coord_cols.contains(k)
            || rows
                .iter()
                .any(|r| r.iter().any(|(c, v)| c == k && !v.is_empty()))
    });
    let body: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            header
                .iter()
                .map(|k| {
                    r.iter()
                        .find(|(c, _)| c == k)
                        .map_or(String::new(), |(_, v)| v.clone())
                })
                .collect()
        })
        .collect();
    let header: Vec<String> = header.into_iter().map(String::from).collect();
    csv_bytes(path, &header, &body)
}

/// `instances.csv`: one row per point and instance, with the instance's sampled values
/// and metrics under the Monte Carlo `instances.csv`'s column names and cells
/// ([`montecarlo::metric_cells`]): empty for a diverged run's metrics, for what a law
/// does not have and for the band check of a point without one.
fn instances_csv(path: &Path, run: &StudyRun) -> Result<Vec<u8>, ReportError> {
    let cols = Coords::default().columns().map(|c| c.0);
    let used: Vec<usize> = (0..cols.len())
        .filter(|&i| run.points.iter().any(|p| p.point.coords.columns()[i].1.is_some()))
        .collect();
    let mut header = vec![
        "point".to_string(),
        "controller".into(),
        "law".into(),
        "switching".into(),
    ];
    header.extend(used.iter().map(|&i| cols[i].to_string()));
    header.push("instance".into());
    header.extend(run.csv_columns.iter().cloned());
    header.extend(METRICS.iter().map(|m| m.to_string()));
    header.extend(
        [
            "diverged",
            "band_mm_s",
            "reached",
            "reach_time_s",
            "max_abs_s_after_mm_s",
            "max_abs_s_settled_mm_s",
            "violated",
        ]
        .map(String::from),
    );
    // a switching-gain study's runs: where each started, and whether it counts
    let starts = run.points.iter().any(|p| p.point.band.is_some());
    if starts {
        header.extend(["initial_s_min_mm_s", "started_outside_band"].map(String::from));
    }
    let mut rows = Vec::new();
    for (k, p) in run.points.iter().enumerate() {
        let coords = p.point.coords.columns();
        for r in &p.records {
            let mut rec = vec![
                k.to_string(),
                p.point.controller.clone(),
                p.point.law.name().to_string(),
                p.point.switching.map_or(String::new(), |s| match s {
                    Switching::Tanh => "tanh".into(),
                    Switching::Sign => "sign".into(),
                }),
            ];
            rec.extend(used.iter().map(|&i| onum(coords[i].1)));
            rec.push(r.index.to_string());
            let values = run
                .values
                .get(r.index as usize)
                .filter(|v| v.len() == run.csv_columns.len());
            let values = values.ok_or_else(|| ReportError::Results {
                message: format!("instances.csv: no sampled values for instance {}", r.index),
            })?;
            rec.extend(values.iter().map(|&v| num(v)));
            rec.extend(montecarlo::metric_cells(p.point.law, &r.metrics));
            rec.push(flag(r.diverged));
            match r.band {
                Some(b) => {
                    rec.push(num(b.band_mm_s));
                    rec.push(flag(b.reached));
                    rec.push(onum(b.reach_time_s));
                    rec.push(num(b.max_abs_s_after_mm_s));
                    rec.push(num(b.max_abs_s_settled_mm_s));
                    rec.push(flag(r.violated()));
                }
                None => rec.extend(std::iter::repeat_n(String::new(), 6)),
            }
            match r.initial_s_min_m_s.filter(|_| starts) {
                Some(s0) => {
                    rec.push(num(s0 * 1e3));
                    rec.push(flag(r.started_outside));
                }
                None if starts => rec.extend(std::iter::repeat_n(String::new(), 2)),
                None => {}
            }
            rows.push(rec);
        }
    }
    csv_bytes(path, &header, &rows)
}

/// Writes a gain study's report into `dir` (a fresh staging directory the caller
/// installs whole): `summary.json`, `points.csv` and `instances.csv` from the summary
/// and the run, the figures (`dir/figures/`) and `report.html`.
pub fn write(dir: &Path, study: &Study, summary: &Summary, run: &StudyRun) -> Result<(), ReportError> {
    ensure_font()?;
    let mut staging = Staging {
        dir: dir.to_path_buf(),
        files: Vec::new(),
    };
    let verdict = crate::analysis::verdict::of_gain_study(study, summary, run);
    let json = summary_json(study, summary, &verdict)?;
    staging.write(Path::new(SUMMARY_JSON), json.as_bytes())?;
    let csv = points_csv(&staging.path(Path::new("points.csv")), summary, run)?;
    staging.write(Path::new("points.csv"), &csv)?;
    let csv = instances_csv(&staging.path(Path::new("instances.csv")), run)?;
    staging.write(Path::new("instances.csv"), &csv)?;
    let fig_dir = dir.join(FIGURES_DIR);
    std::fs::create_dir_all(&fig_dir).map_err(io_error(&fig_dir))?;
    let figs = match &summary.results {
        Results::SwitchingGain(r) => sg_figures(study, summary, r, run),
        Results::Chattering(r) => ch_figures(study, summary, r),
        Results::GainMargin(r) => gm_figures(study, summary, r),
    };
    let mut pngs = Vec::with_capacity(figs.len());
    for fig in &figs {
        pngs.push(render(fig, &mut staging)?);
    }
    staging.write(
        Path::new(REPORT_HTML),
        page(study, summary, &verdict, &figs, &pngs).as_bytes(),
    )
}

/// A gain study's `summary.json` body: the summary and its `verdict`
/// ([`crate::analysis::verdict::of_gain_study`]), which keeps a switching-gain
/// study's tallies at its top level.
#[derive(serde::Serialize, schemars::JsonSchema)]
pub struct GainStudyJson<'a> {
    #[serde(flatten)]
    pub summary: &'a Summary,
    pub verdict: &'a crate::analysis::verdict::Verdict,
}

/// `summary.json`: [`GainStudyJson`] with the provenance of `study`
/// ([`super::provenance`]).
fn summary_json(
    study: &Study,
    summary: &Summary,
    verdict: &crate::analysis::verdict::Verdict,
) -> Result<String, ReportError> {
    super::provenance::stamped_json(&GainStudyJson { summary, verdict }, study)
}

/// What [`run_study`] did, for the caller to print.
#[derive(Debug)]
pub struct Outcome {
    pub summary: Summary,
    /// Every point run, reference points included.
    pub points: usize,
    /// The engine's notices (a fallback, a device it could not use).
    pub notices: Vec<String>,
    /// Where the report was installed.
    pub out: PathBuf,
    /// The lines to print ([`headline`]).
    pub headline: Vec<String>,
    /// The study's verdict, as `summary.json` holds it.
    pub verdict: crate::analysis::verdict::Verdict,
}

/// Runs the gain study `gs` of `study` ([`execute`]: `instances` per point and `seed`
/// overriding its `[montecarlo]`) and writes its report into `dir`, installed whole
/// or not at all. `progress(done, total)` counts instance runs.
#[allow(clippy::too_many_arguments)]
pub fn run_study(
    study: &Study,
    gs: &GainStudy,
    sp: &Setpoints,
    instances: Option<u64>,
    seed: Option<u32>,
    choice: BackendChoice,
    adapter: Option<&str>,
    dir: ReportDir,
    progress: impl FnMut(u64, u64),
) -> Result<Outcome, ReportError> {
    let done = execute(study, gs, sp, instances, seed, choice, adapter, progress)?;
    write(dir.path(), &done.study, &done.summary, &done.run)?;
    let out = dir.out().to_path_buf();
    dir.commit()?;
    let verdict = crate::analysis::verdict::of_gain_study(&done.study, &done.summary, &done.run);
    Ok(Outcome {
        verdict,
        headline: headline(&done.summary),
        points: done.run.points.len(),
        notices: done.run.notices,
        summary: done.summary,
        out,
    })
}
