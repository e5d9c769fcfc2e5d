//! The reports' "Classical margins" section: each controller's linearised leg loop
//! ([`crate::analysis::margins`]) as a Bode diagram and a Nyquist diagram, a table of
//! its nominal margins and, for a Monte Carlo study, their quantiles over the sampled
//! platforms; and the same table for the terminal (`hexrobust margins`).
//!
//! Figures, by file name (without extension): `margins_bode_<name>` (|L| in dB and
//! ∠L in degrees against frequency in Hz, log x) and `margins_nyquist_<name>` (L in
//! the complex plane near −1), one of each per controller.

use super::chart::{figure_html, line, sig, Axis, Chart, Mark, McFigure};
use super::figures::{controller_color, extent, padded, GREY};
use super::html::{esc, table_html};
use crate::analysis::margins::{
    frequency_response, LegLoop, Linearisation, LoopAnalysis, MarginDistribution, MarginQuantiles, Margins,
    NominalMargins, C64,
};
use crate::study::Study;
use plotters::style::RGBColor;
use std::f64::consts::PI;
use std::fmt::Write as _;

const CRITICAL: RGBColor = RGBColor(0, 0, 0);
const DISK: RGBColor = RGBColor(214, 39, 40);
const MARKS: RGBColor = RGBColor(44, 160, 44);
/// The Nyquist figure's height (px): its chart's plotting area then spans about as
/// many pixels up as across (1000 px wide less the legend and the axis labels), so
/// that circles are round.
const NYQUIST_HEIGHT: u32 = 770;

fn loop_words(l: Linearisation) -> &'static str {
    match l {
        Linearisation::WholeLaw => "whole law",
        Linearisation::EquivalentControlOnly => "equivalent control only",
    }
}

fn opt(v: Option<f64>, none: &str) -> String {
    v.map_or_else(|| none.to_string(), sig)
}

fn at_hz(v: Option<f64>, hz: Option<f64>, none: &str) -> String {
    match (v, hz) {
        (Some(v), Some(h)) => format!("{} at {} Hz", sig(v), sig(h)),
        (Some(v), None) => sig(v),
        _ => none.to_string(),
    }
}

fn poles_words(a: &LoopAnalysis, dt_s: f64) -> String {
    let r = a.largest_pole_magnitude;
    if a.stable {
        // the slowest mode's time constant, −T / ln |z|
        format!("stable, largest |pole| {r:.6} (τ = {} s)", sig(-dt_s / r.ln()))
    } else {
        format!("UNSTABLE, largest |pole| {r:.6}: no margins")
    }
}

/// A signed number with a true minus sign.
fn signed(v: f64) -> String {
    let s = sig(v);
    match s.strip_prefix('-') {
        Some(rest) => format!("−{rest}"),
        None => format!("+{s}"),
    }
}

fn disk_gain_words(g: Option<[f64; 2]>) -> String {
    g.map_or_else(
        || "every gain".into(),
        |[lo, hi]| format!("{} / {}", signed(lo), signed(hi)),
    )
}

/// The cells of one nominal row: every margin, or nothing but the verdict when the
/// loop is unstable.
fn nominal_cells(m: &NominalMargins, label: String, dt_s: f64) -> Vec<String> {
    let mut row = vec![
        label,
        loop_words(m.linearisation).into(),
        poles_words(&m.analysis, dt_s),
    ];
    match &m.analysis.margins {
        Some(g) => row.extend(margin_cells(g)),
        None => row.extend(std::iter::repeat_n(String::new(), 7)),
    }
    row
}

fn margin_cells(g: &Margins) -> Vec<String> {
    vec![
        at_hz(g.gain_margin_db, g.phase_crossover_hz, "∞ (no phase crossover)"),
        at_hz(g.lower_gain_margin_db, g.lower_phase_crossover_hz, "none"),
        at_hz(g.phase_margin_deg, g.gain_crossover_hz, "none (|L| never 1)"),
        opt(g.delay_margin_s.map(|s| s * 1e3), "—"),
        format!("{} at {} Hz", sig(g.disk_margin), sig(g.disk_margin_hz)),
        disk_gain_words(g.disk_gain_margin_db),
        sig(g.disk_phase_margin_deg),
    ]
}

const NOMINAL_HEADER: [&str; 10] = [
    "controller",
    "loop",
    "closed loop",
    "gain margin (dB)",
    "lower gain margin (dB)",
    "phase margin (deg)",
    "delay margin (ms)",
    "disk margin α",
    "disk gain margin (dB)",
    "disk phase margin (deg)",
];

const LEG_HEADER: [&str; 11] = [
    "controller",
    "leg",
    "operating pose (t, s)",
    "leg speed (mm/s)",
    "m + reflected payload (kg)",
    "b + Stribeck slope (N·s/m)",
    "closed loop",
    "gain margin (dB)",
    "phase margin (deg)",
    "delay margin (ms)",
    "disk margin α",
];

/// One row per leg and operating pose of every controller.
fn leg_rows(
    margins: &[NominalMargins],
    label: &dyn Fn(&NominalMargins) -> String,
    dt_s: f64,
) -> Vec<Vec<String>> {
    let mut rows = Vec::new();
    for m in margins {
        for l in &m.legs {
            let weakest = l.leg == m.weakest_leg && l.operating_pose == m.weakest_pose;
            let (gm, pm, dm, disk) = match &l.analysis.margins {
                Some(g) => (
                    at_hz(g.gain_margin_db, g.phase_crossover_hz, "∞"),
                    at_hz(g.phase_margin_deg, g.gain_crossover_hz, "none"),
                    opt(g.delay_margin_s.map(|s| s * 1e3), "—"),
                    sig(g.disk_margin),
                ),
                None => (String::new(), String::new(), String::new(), String::new()),
            };
            rows.push(vec![
                label(m),
                format!("{}{}", l.leg, if weakest { " (weakest)" } else { "" }),
                format!("{} ({} s)", l.operating_pose.words(), sig(l.time_s)),
                sig(l.leg_speed_mm_s),
                format!(
                    "{} + {} = {}",
                    sig(l.actuator_mass_kg),
                    sig(l.reflected_mass_kg),
                    sig(l.effective_mass_kg)
                ),
                format!(
                    "{} {} {} = {}",
                    sig(l.actuator_damping_n_s_per_m),
                    if l.friction_damping_n_s_per_m < 0.0 {
                        "−"
                    } else {
                        "+"
                    },
                    sig(l.friction_damping_n_s_per_m.abs()),
                    sig(l.effective_damping_n_s_per_m)
                ),
                poles_words(&l.analysis, dt_s),
                gm,
                pm,
                dm,
                disk,
            ]);
        }
    }
    rows
}

fn setting_words(study: &Study) -> String {
    let a = &study.actuator;
    format!(
        "nominal actuator m = {} kg, b = {} N·s/m, k = {} N/m, F_max = {} N, plus each leg's share of a {} kg payload (centre of mass at ({}, {}, {}) mm) and the friction's Stribeck slope; control period T = {} ms (Nyquist {} Hz); velocity filter {} Hz",
        sig(a.m),
        sig(a.b),
        sig(a.k),
        sig(a.f_max),
        sig(study.payload_kg),
        sig(study.com_offset_m[0] * 1e3),
        sig(study.com_offset_m[1] * 1e3),
        sig(study.com_offset_m[2] * 1e3),
        sig(study.dt_s * 1e3),
        sig(0.5 / study.dt_s),
        sig(study.velocity_cutoff_hz)
    )
}

/// The nominal margins as an aligned plain-text table for the terminal, with a line
/// on what the loop holds.
pub fn nominal_table(study: &Study, margins: &[NominalMargins]) -> String {
    let header: Vec<String> = NOMINAL_HEADER.iter().map(|s| s.to_string()).collect();
    let rows: Vec<Vec<String>> = margins
        .iter()
        .map(|m| nominal_cells(m, m.controller.clone(), study.dt_s))
        .collect();
    let width = |s: &str| s.chars().count();
    let mut widths: Vec<usize> = header.iter().map(|h| width(h)).collect();
    for r in &rows {
        for (w, c) in widths.iter_mut().zip(r) {
            *w = (*w).max(width(c));
        }
    }
    let line = |cells: &[String]| {
        let parts: Vec<String> = cells
            .iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c}{}", " ".repeat(w - width(c))))
            .collect();
        parts.join(" | ").trim_end().to_string() + "\n"
    };
    let mut out = format!(
        "Classical margins of each controller's linearised leg loop, study \"{}\" ({})\n",
        study.name,
        setting_words(study)
    );
    out.push_str(&line(&header));
    let rule: Vec<String> = widths.iter().map(|w| "-".repeat(*w)).collect();
    out.push_str(&rule.join("-+-"));
    out.push('\n');
    for r in &rows {
        out.push_str(&line(r));
    }
    out.push_str(&format!(
        "Each controller's row is its weakest leg ({}).\n",
        margins
            .iter()
            .map(|m| format!(
                "{}: leg {} at the {}",
                m.controller,
                m.weakest_leg,
                m.weakest_pose.words()
            ))
            .collect::<Vec<_>>()
            .join("; ")
    ));
    let leg_header: Vec<String> = LEG_HEADER.iter().map(|s| s.to_string()).collect();
    let leg_rows = leg_rows(margins, &|m| m.controller.clone(), study.dt_s);
    let mut lw: Vec<usize> = leg_header.iter().map(|h| width(h)).collect();
    for r in &leg_rows {
        for (w, c) in lw.iter_mut().zip(r) {
            *w = (*w).max(width(c));
        }
    }
    let leg_line = |cells: &[String]| {
        let parts: Vec<String> = cells
            .iter()
            .zip(&lw)
            .map(|(c, w)| format!("{c}{}", " ".repeat(w - width(c))))
            .collect();
        parts.join(" | ").trim_end().to_string() + "\n"
    };
    out.push_str("\nEvery leg at each operating pose:\n");
    out.push_str(&leg_line(&leg_header));
    let rule: Vec<String> = lw.iter().map(|w| "-".repeat(*w)).collect();
    out.push_str(&rule.join("-+-"));
    out.push('\n');
    for r in &leg_rows {
        out.push_str(&leg_line(r));
    }
    out.push_str(
        "Each leg's loop has its actuator's m plus the payload's mass reflected onto it at the operating pose \
         ((J⁻ᵀ M_b J⁻¹)_ii, the other legs held by their loops) and its b plus the Stribeck curve's slope at the \
         set-point leg speed there (the thread's load-dependent loss is constant at constant load: it moves the \
         operating point, not the dynamics). ",
    );
    out.push_str(
        "Linearised about zero error: friction, saturation, end-stops and anti-windup off, the quantiser as unity gain; \
         the plant under an exact zero-order hold, no computation delay (the duty computed from sample k acts from t_k). \
         Gain margins are factors on the whole loop; the disk margin is the balanced (σ = 0) one.",
    );
    if margins
        .iter()
        .any(|m| m.linearisation == Linearisation::EquivalentControlOnly)
    {
        out.push_str(&format!(
            "\n\"equivalent control only\": {}.",
            Linearisation::EquivalentControlOnly.describe()
        ));
    }
    out
}

// ---------------------------------------------------------------------------------------
// Figures
// ---------------------------------------------------------------------------------------

/// The pieces of `points` inside the window, each a polyline, the segments that cross
/// its edge cut there (Liang–Barsky).
fn clip(points: &[(f64, f64)], (x0, x1): (f64, f64), (y0, y1): (f64, f64)) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut open = false;
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
        let mut inside = true;
        for (p, q) in [(-dx, a.0 - x0), (dx, x1 - a.0), (-dy, a.1 - y0), (dy, y1 - a.1)] {
            if p == 0.0 {
                if q < 0.0 {
                    inside = false;
                }
            } else {
                let r = q / p;
                if p < 0.0 {
                    t0 = t0.max(r);
                } else {
                    t1 = t1.min(r);
                }
            }
        }
        if !inside || t0 > t1 || !(dx.is_finite() && dy.is_finite()) {
            open = false;
            continue;
        }
        let p0 = (a.0 + t0 * dx, a.1 + t0 * dy);
        let p1 = (a.0 + t1 * dx, a.1 + t1 * dy);
        if !open || t0 > 0.0 {
            out.push(vec![p0]);
        }
        out.last_mut().expect("a piece is open").push(p1);
        open = t1 >= 1.0;
    }
    out
}

/// `(Hz, L)` over the Bode diagram's frequencies: four decades below Nyquist.
fn bode_points(lp: &LegLoop) -> Vec<(f64, C64)> {
    let nyquist = 0.5 / lp.dt_s;
    frequency_response(&lp.open_loop(), lp.dt_s)
        .into_iter()
        .filter(|(f, _)| *f >= 1e-4 * nyquist)
        .collect()
}

/// The phase in degrees, unwrapped along the frequencies and started in (−270°, 90°].
fn unwrapped_deg(values: &[C64]) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::with_capacity(values.len());
    for v in values {
        let a = v.arg().to_degrees();
        let a = match out.last() {
            None => {
                if a > 90.0 {
                    a - 360.0
                } else {
                    a
                }
            }
            Some(prev) => a - 360.0 * ((a - prev) / 360.0).round(),
        };
        out.push(a);
    }
    out
}

fn margin_caption(a: &LoopAnalysis) -> String {
    match &a.margins {
        None => format!(
            "The closed loop is unstable (largest closed-loop pole |z| = {:.4}): it has no margins.",
            a.largest_pole_magnitude
        ),
        Some(m) => {
            format!(
            "Gain margin {} dB{}, phase margin {}°{}, disk margin α = {} at {} Hz (gain {} dB, phase ±{}°).",
            opt(m.gain_margin_db, "∞"),
            m.phase_crossover_hz.map_or(String::new(), |h| format!(" at {} Hz", sig(h))),
            opt(m.phase_margin_deg, "—"),
            m.gain_crossover_hz.map_or(String::new(), |h| format!(" at {} Hz", sig(h))),
            sig(m.disk_margin),
            sig(m.disk_margin_hz),
            disk_gain_words(m.disk_gain_margin_db),
            sig(m.disk_phase_margin_deg)
        )
        }
    }
}

fn vline(label: impl Into<String>, color: RGBColor, x: f64, tag: impl Into<String>) -> Mark {
    Mark::VLine {
        label: label.into(),
        color,
        x,
        dashed: true,
        tag: tag.into(),
    }
}

/// The loop the figures draw: the weakest leg's, at its operating pose.
fn weakest_loop(study: &Study, k: usize, nm: &NominalMargins) -> LegLoop {
    let a = nm.weakest().map_or(study.actuator, |w| {
        w.effective_actuator(study.actuator.k, study.actuator.f_max)
    });
    LegLoop::of_study(study, &study.controllers[k], &a)
}

fn bode_figure(study: &Study, k: usize, nm: &NominalMargins) -> McFigure {
    let c = &study.controllers[k];
    let lp = weakest_loop(study, k, nm);
    let pts = bode_points(&lp);
    let hz: Vec<f64> = pts.iter().map(|p| p.0).collect();
    let vals: Vec<C64> = pts.iter().map(|p| p.1).collect();
    let mag: Vec<(f64, f64)> = hz
        .iter()
        .zip(&vals)
        .map(|(f, v)| (*f, 20.0 * v.abs().log10()))
        .collect();
    let phase: Vec<(f64, f64)> = hz.iter().copied().zip(unwrapped_deg(&vals)).collect();
    let x = (hz[0], 0.5 / study.dt_s);
    let color = controller_color(k);
    let mut mag_marks = vec![
        line(format!("|L| of {}", c.label()), color, mag.clone()),
        super::chart::hline("0 dB", GREY, 0.0, x),
    ];
    let mut phase_marks = vec![line(format!("∠L of {}", c.label()), color, phase.clone())];
    // −180° and its multiples the curve reaches
    let (p_lo, p_hi) = extent(phase.iter().map(|p| p.1)).unwrap_or((-180.0, 0.0));
    let mut first = true;
    let mut level = -180.0 + 360.0 * ((p_hi + 180.0) / 360.0).floor();
    while level >= p_lo - 1e-9 {
        phase_marks.push(super::chart::hline(
            if first { "−180° (mod 360°)" } else { "" },
            GREY,
            level,
            x,
        ));
        first = false;
        level -= 360.0;
    }
    if let Some(m) = &nm.analysis.margins {
        if let Some(f) = m.gain_crossover_hz {
            let tag = format!("PM {}°", opt(m.phase_margin_deg, "—"));
            mag_marks.push(vline("gain crossover", MARKS, f, tag.clone()));
            phase_marks.push(vline("", MARKS, f, tag));
        }
        if let Some(f) = m.phase_crossover_hz {
            let tag = format!("GM {} dB", opt(m.gain_margin_db, "∞"));
            mag_marks.push(vline("phase crossover", CRITICAL, f, tag.clone()));
            phase_marks.push(vline("", CRITICAL, f, tag));
        }
    }
    let mag_y = padded(extent(mag.iter().map(|p| p.1).chain([0.0])));
    let phase_y = padded(extent(phase.iter().map(|p| p.1).chain([-180.0])));
    McFigure {
        name: format!("margins_bode_{}", c.name),
        title: format!("Bode diagram of the leg loop L(z): {}", c.label()),
        caption: format!(
            "The open loop L(e^(jωT)) = K G of one leg under {} ({}), on the nominal actuator: magnitude 20 log₁₀ |L| (dB, top) and phase ∠L (degrees, unwrapped, bottom) against frequency (Hz, log scale) from {} Hz to the Nyquist frequency {} Hz. Dashed green: the gain crossover (|L| = 1); dashed black: the phase crossover of the gain margin. {}",
            c.label(),
            loop_words(lp.linearisation),
            sig(x.0),
            sig(x.1),
            margin_caption(&nm.analysis)
        ),
        charts: vec![
            Chart {
                title: "magnitude".into(),
                x: Axis::log("frequency f (Hz)", x),
                y: Axis::linear("20 log₁₀ |L| (dB)", mag_y),
                marks: mag_marks,
            },
            Chart {
                title: "phase".into(),
                x: Axis::log("frequency f (Hz)", x),
                y: Axis::linear("∠L (deg)", phase_y),
                marks: phase_marks,
            },
        ],
        cols: 1,
        height: 820,
    }
}

/// A circle as a closed polyline of 1440 segments (a large disk's arc in the window
/// stays smooth; the clip drops the rest).
fn circle(centre: (f64, f64), r: f64) -> Vec<(f64, f64)> {
    (0..=1440)
        .map(|i| {
            let t = 2.0 * PI * i as f64 / 1440.0;
            (centre.0 + r * t.cos(), centre.1 + r * t.sin())
        })
        .collect()
}

fn dashed(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Mark {
    Mark::Line {
        label: label.into(),
        color,
        points,
        dashed: true,
        width: 2,
    }
}

fn nyquist_figure(study: &Study, k: usize, nm: &NominalMargins) -> McFigure {
    let c = &study.controllers[k];
    let lp = weakest_loop(study, k, nm);
    let curve: Vec<(f64, f64)> = frequency_response(&lp.open_loop(), lp.dt_s)
        .into_iter()
        .map(|(_, v)| (v.re, v.im))
        .collect();
    // the disk −1/f, f in the disk margin's D(α): its diameter on the real axis
    let disk = nm.analysis.margins.and_then(|m| {
        let a = m.disk_margin;
        (a < 2.0).then(|| (-(2.0 - a) / (2.0 + a), -(2.0 + a) / (2.0 - a)))
    });
    // a window around −1 and the unit circle, y spanning as many pixels per unit as x
    let (x, y) = ((-2.5, 1.5), (-2.0, 2.0));
    let color = controller_color(k);
    let mut marks = Vec::new();
    for (i, piece) in clip(&curve, x, y).into_iter().enumerate() {
        marks.push(Mark::Line {
            label: if i == 0 {
                format!("L(e^(jωT)), 0 < f ≤ {} Hz", sig(0.5 / study.dt_s))
            } else {
                String::new()
            },
            color,
            points: piece,
            dashed: false,
            width: 2,
        });
    }
    marks.push(dashed("unit circle |L| = 1", GREY, circle((0.0, 0.0), 1.0)));
    if let Some((near, far)) = disk {
        let centre = 0.5 * (near + far);
        let r = 0.5 * (near - far);
        let alpha = nm.analysis.margins.map_or(f64::NAN, |m| m.disk_margin);
        for (i, piece) in clip(&circle((centre, 0.0), r), x, y).into_iter().enumerate() {
            let label = if i == 0 {
                format!("disk of α = {}", sig(alpha))
            } else {
                String::new()
            };
            marks.push(dashed(label, DISK, piece));
        }
    }
    marks.push(Mark::Dots {
        label: "critical point −1".into(),
        color: CRITICAL,
        points: vec![(-1.0, 0.0)],
        radius: 5,
    });
    McFigure {
        name: format!("margins_nyquist_{}", c.name),
        title: format!("Nyquist diagram of the leg loop L(z): {}", c.label()),
        caption: format!(
            "L(e^(jωT)) of one leg under {} ({}) on the nominal actuator, for 0 < f ≤ {} Hz (negative frequencies mirror it about the real axis), within Re L ∈ [{}, {}], Im L ∈ [{}, {}] at equal scales (the curve comes from infinity at low frequency, where the loop's integrators act). Black dot: the critical point −1; dashed grey: the unit circle; dashed red: the points −1/f for every perturbation f of the balanced disk margin, which the curve touches where |S − T| peaks. {}",
            c.label(),
            loop_words(lp.linearisation),
            sig(0.5 / study.dt_s),
            sig(x.0),
            sig(x.1),
            sig(y.0),
            sig(y.1),
            margin_caption(&nm.analysis)
        ),
        charts: vec![Chart {
            title: String::new(),
            x: Axis::linear("Re L (loop gain, dimensionless)", x),
            y: Axis::linear("Im L (loop gain, dimensionless)", y),
            marks,
        }],
        cols: 1,
        height: NYQUIST_HEIGHT,
    }
}

/// The Bode and Nyquist figures of every controller, in the study's order (each
/// controller's Bode diagram, then its Nyquist diagram).
pub(crate) fn figures(study: &Study, nominal: &[NominalMargins]) -> Vec<McFigure> {
    let mut out = Vec::new();
    for (k, nm) in nominal.iter().enumerate() {
        out.push(bode_figure(study, k, nm));
        out.push(nyquist_figure(study, k, nm));
    }
    out
}

/// The figures' file names (without extension), in [`figures`]' order.
pub(crate) fn figure_names(study: &Study) -> Vec<String> {
    study
        .controllers
        .iter()
        .flat_map(|c| {
            [
                format!("margins_bode_{}", c.name),
                format!("margins_nyquist_{}", c.name),
            ]
        })
        .collect()
}

// ---------------------------------------------------------------------------------------
// The page
// ---------------------------------------------------------------------------------------

fn quantile_cells(q: &MarginQuantiles, none: &str) -> String {
    format!(
        "{} / {} / {} / {}",
        opt(q.min, none),
        opt(q.p5, none),
        opt(q.p50, none),
        opt(q.p95, none)
    )
}

/// The section: what the loop holds, the nominal table, the platforms' quantiles
/// when there are any, then the figures, numbered `<prefix><first>`, `<prefix><first + 1>`, …
pub(crate) fn html(
    study: &Study,
    nominal: &[NominalMargins],
    platforms: &[MarginDistribution],
    figs: &[McFigure],
    pngs: &[Vec<u8>],
    (prefix, first): (&str, usize),
) -> String {
    let mut h = String::from("<h2 id=\"margins\">Classical margins of the leg loop</h2>\n");
    let _ = writeln!(
        h,
        "<p class=\"note\">Each controller's loop around one leg, linearised about zero error as the kernel implements it: \
         the actuator m ẍ + b ẋ + k x = F_max d under an exact zero-order hold at the control period, no computation delay \
         (the duty computed from sample k acts from t_k), the velocity estimate's backward difference and first-order \
         low-pass, and the law's linear part — PI on the position error; the SMC's equivalent-control feedback plus \
         −η tanh(s/φ) by its slope η/φ. Friction, saturation, the end-stops and the anti-windup clamps are off and \
         the quantiser is unity gain. Setting: {}. Gain margins multiply the whole loop (dB); the phase margin is at the \
         gain crossover; the delay margin is the least extra delay that destabilises the loop (exact for whole control \
         periods); the disk margin α is the balanced (σ = 0) one of Seiler, Packard and Gahinet (2020), \
         α = 2 / max |S − T|, with its gain interval ((2 − α)/(2 + α), (2 + α)/(2 − α)) and phase ±2 atan(α/2). \
         A loop whose closed-loop poles are not all inside the unit circle is reported unstable, without margins.</p>",
        esc(&setting_words(study))
    );
    if nominal
        .iter()
        .any(|m| m.linearisation == Linearisation::EquivalentControlOnly)
    {
        let _ = writeln!(
            h,
            "<p class=\"note\"><b>Equivalent control only</b> (sgn(s) switching, super-twisting): {}. The describing function of η sgn(s) for an amplitude A of s is 4η/(πA), every gain from ∞ to 0, and super-twisting's |s|^½ sgn(s) and ∫sgn(s) have an infinite slope at s = 0; what such a loop has near s = 0 is a chattering limit cycle, not a margin.</p>",
            esc(Linearisation::EquivalentControlOnly.describe())
        );
    }
    let rows: Vec<Vec<String>> = nominal
        .iter()
        .map(|m| {
            let label = study
                .controller(&m.controller)
                .map_or_else(|| m.controller.clone(), |c| c.label());
            nominal_cells(m, label, study.dt_s)
        })
        .collect();
    h.push_str("<h3>On the nominal platform, its weakest leg</h3>\n");
    h.push_str(&table_html(&NOMINAL_HEADER, &rows));
    h.push_str(
        "<h3>Every leg at each operating pose</h3>\n<p class=\"note\">Each leg's loop has the actuator's m plus the \
         payload's mass reflected onto that leg at the pose, (J⁻ᵀ M_b J⁻¹)_ii with the other legs held by their loops, \
         and the actuator's b plus the Stribeck curve's slope dF₀/d|v| at the set-point leg speed there (≤ 0: friction \
         that falls with speed takes damping away). The thread's load-dependent loss is constant at a constant load, so \
         it shifts the operating point, not the linear dynamics. Operating poses: the path's start, and the logged \
         frame where that leg's reflected mass is largest. The figures draw the weakest leg's loop.</p>\n",
    );
    let label = |m: &NominalMargins| {
        study
            .controller(&m.controller)
            .map_or_else(|| m.controller.clone(), |c| c.label())
    };
    h.push_str(&table_html(&LEG_HEADER, &leg_rows(nominal, &label, study.dt_s)));
    if !platforms.is_empty() {
        h.push_str("<h3>Over the sampled platforms</h3>\n");
        h.push_str(
            "<p class=\"note\">Each sampled platform's per-leg actuators (its m, b, k and F_max), its payload's reflected \
             mass and its friction's Stribeck slope at each leg's operating points (the controllers keep the \
             nominal model), each platform counted by its weakest leg: the least gain margin, phase margin and disk margin \
             of its six legs. Type-7 quantiles over the platforms whose six loops are stable; a platform with an unstable \
             leg is counted apart. ∞: no phase crossover bounds the gain.</p>\n",
        );
        let rows: Vec<Vec<String>> = platforms
            .iter()
            .map(|d| {
                let label = study
                    .controller(&d.controller)
                    .map_or_else(|| d.controller.clone(), |c| c.label());
                vec![
                    label,
                    loop_words(d.linearisation).into(),
                    d.platforms.to_string(),
                    d.unstable.to_string(),
                    quantile_cells(&d.gain_margin_db, "∞"),
                    quantile_cells(&d.phase_margin_deg, "∞"),
                    quantile_cells(&d.disk_margin, "—"),
                    quantile_cells(&d.reflected_mass_kg, "—"),
                    quantile_cells(&d.friction_damping_n_s_per_m, "—"),
                    d.weakest.map_or_else(
                        || "—".into(),
                        |w| format!("#{} leg {}: α = {}", w.instance, w.leg, sig(w.disk_margin)),
                    ),
                ]
            })
            .collect();
        h.push_str(&table_html(
            &[
                "controller",
                "loop",
                "platforms",
                "unstable",
                "gain margin (dB): min / p5 / p50 / p95",
                "phase margin (deg): min / p5 / p50 / p95",
                "disk margin α: min / p5 / p50 / p95",
                "largest reflected mass (kg): min / p5 / p50 / p95",
                "Stribeck slope (N·s/m): min / p5 / p50 / p95",
                "least disk margin",
            ],
            &rows,
        ));
    }
    for (i, (f, png)) in figs.iter().zip(pngs).enumerate() {
        h.push_str(&figure_html(f, &format!("{prefix}{}", first + i), png));
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A polyline leaving and re-entering the window comes back as two pieces, cut on
    /// the window's edge; a segment across the window from outside to outside is kept.
    #[test]
    fn clipping_cuts_on_the_edges() {
        let pts = [(-0.5, 0.0), (0.5, 0.0), (1.5, 0.0), (1.5, 0.5), (0.5, 0.5)];
        let pieces = clip(&pts, (-1.0, 1.0), (-1.0, 1.0));
        assert_eq!(
            pieces,
            vec![
                vec![(-0.5, 0.0), (0.5, 0.0), (1.0, 0.0)],
                vec![(1.0, 0.5), (0.5, 0.5)]
            ]
        );
        let across = clip(&[(-2.0, 0.0), (2.0, 0.0)], (-1.0, 1.0), (-1.0, 1.0));
        assert_eq!(across, vec![vec![(-1.0, 0.0), (1.0, 0.0)]]);
        assert!(clip(&[(2.0, 2.0), (3.0, 3.0)], (-1.0, 1.0), (-1.0, 1.0)).is_empty());
    }

    /// Unwrapping removes the 360° jumps of the principal argument.
    #[test]
    fn the_phase_unwraps() {
        let vals: Vec<C64> = (0..50).map(|i| C64::polar(1.0, -0.2 * i as f64)).collect();
        let ph = unwrapped_deg(&vals);
        for (i, p) in ph.iter().enumerate() {
            let want = -(0.2 * i as f64).to_degrees();
            assert!((p - want).abs() < 1e-9, "{i}: {p} vs {want}");
        }
    }

    #[test]
    fn the_nominal_table_has_a_row_per_controller_with_its_margins() {
        let study = Study::parse(
            include_str!("../../studies/paper.toml"),
            std::path::Path::new("studies/paper.toml"),
        )
        .unwrap();
        let m = crate::analysis::margins::nominal(&study);
        let t = nominal_table(&study, &m);
        for c in &study.controllers {
            let row = t
                .lines()
                .find(|l| l.starts_with(&c.name))
                .unwrap_or_else(|| panic!("{t}"));
            assert!(row.contains("stable") && row.contains(" Hz"), "{row}");
        }
    }
}
