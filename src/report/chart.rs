//! The report's chart vocabulary: figures as data ([`McFigure`] of [`Chart`]s with
//! [`Axis`]es and [`Mark`]s), drawn to PNG and SVG ([`render`]) and placed on a page
//! ([`figure_html`]), and the units and number formats their labels use. Every report
//! (paper, Monte Carlo, sweeps, gain studies, margins, sensitivity, worst case, rare
//! events, calibration) builds its figures from these and from nothing else, so a
//! figure looks and reads the same wherever it stands.

use super::figures::{decimate, ensure_font, extent, tick, tick_decimals, FONT_FAMILY, GREY, MAX_POINTS};
use super::html::{esc, img};
use super::summary::fmt_num;
use super::{io_error, ReportError, Staging, FIGURES_DIR};
use crate::study::sampling::SamplerKind;
use crate::study::uncertainty::Spec;
use plotters::coord::ranged1d::{AsRangedCoord, DefaultFormatting, KeyPointHint, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

/// Width of a figure (layout pixels).
pub(crate) const WIDTH: u32 = 1000;
/// Width of a figure's legend column (layout pixels).
pub(crate) const LEGEND_WIDTH: i32 = 230;
/// Characters per legend line before it wraps.
pub(crate) const LEGEND_WRAP: usize = 26;

// ---------------------------------------------------------------------------------------
// Units and numbers
// ---------------------------------------------------------------------------------------

/// The unit a metric or parameter name carries in its suffix (`_mm`, `_w`, `_n_s_per_m`, …).
pub fn unit(name: &str) -> &'static str {
    let key = name.rsplit('.').next().unwrap_or(name);
    let key = key.split('[').next().unwrap_or(key);
    match key {
        "focus_yield_fraction" => return "fraction of frames in focus",
        "saturated_fraction" => return "fraction of control steps",
        "end_stop_contacts_count" | "fk_failures_count" => return "count",
        _ => {}
    }
    const SUFFIXES: [(&str, &str); 16] = [
        ("_n_s_per_m", "N·s/m"),
        ("_n_per_m", "N/m"),
        ("_mm_s", "mm/s"),
        ("_m_s2", "m/s²"),
        ("_per_step", "1/step"),
        ("_per_s2", "1/s²"),
        ("_per_s", "1/s"),
        ("_mm", "mm"),
        ("_kg", "kg"),
        ("_w", "W"),
        ("_deg", "deg"),
        ("_hz", "Hz"),
        ("_counts", "counts"),
        ("_n", "N"),
        ("_s", "s"),
        ("_bits", "bits"),
    ];
    SUFFIXES
        .iter()
        .find(|(s, _)| key.ends_with(s))
        .map_or("", |(_, u)| u)
}

/// `name (unit)`, the label of an axis showing `name`.
pub(crate) fn axis_label(name: &str) -> String {
    match unit(name) {
        "" => name.to_string(),
        u => format!("{name} ({u})"),
    }
}

/// ` unit` after a number, or nothing.
pub(crate) fn with_unit(name: &str) -> String {
    match unit(name) {
        "" => String::new(),
        u if u.starts_with("fraction") || u == "count" => String::new(),
        u => format!(" {u}"),
    }
}

/// A number to four significant digits (scientific outside 10⁻³…10⁶).
pub(crate) fn sig(v: f64) -> String {
    if !v.is_finite() {
        return fmt_num(v, 0);
    }
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e6).contains(&a) {
        return format!("{v:.3e}");
    }
    let d = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
    format!("{v:.d$}")
}

/// [`sig`] without trailing zeros: for values the study file gave (0.5, 40, 4.5).
pub(crate) fn short(v: f64) -> String {
    let s = sig(v);
    if s.contains('.') && !s.contains('e') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

pub(crate) fn sig_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), sig)
}

pub(crate) fn interval(ci: Option<[f64; 2]>) -> String {
    ci.map_or_else(String::new, |[a, b]| format!(" [{}, {}]", sig(a), sig(b)))
}

pub(crate) fn signed(v: Option<f64>) -> String {
    match v {
        Some(r) if r.is_finite() => format!("{r:+.2}").replace('-', "−"),
        _ => "—".into(),
    }
}

pub(crate) fn slug(s: &str) -> String {
    let s: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect();
    s.trim_matches('_').to_string()
}

pub(crate) fn sampler_words(kind: SamplerKind) -> &'static str {
    match kind {
        SamplerKind::Random => "independent random (counter-based generator)",
        SamplerKind::LatinHypercube => "Latin hypercube (one point per stratum in every dimension)",
        SamplerKind::Sobol => "Sobol' sequence with a random digital shift",
    }
}

/// The spec's threshold and whether it fails above it.
pub(crate) fn threshold(s: &Spec) -> Option<(f64, bool)> {
    s.above.map(|a| (a, true)).or(s.below.map(|b| (b, false)))
}

pub(crate) fn criterion(s: &Spec) -> String {
    match threshold(s) {
        Some((t, true)) => format!("{} > {}{}", s.metric, t, with_unit(&s.metric)),
        Some((t, false)) => format!("{} < {}{}", s.metric, t, with_unit(&s.metric)),
        None => s.metric.clone(),
    }
}

// ---------------------------------------------------------------------------------------
// Figures as data
// ---------------------------------------------------------------------------------------

#[derive(Clone, Debug)]
pub(crate) enum Scale {
    Linear,
    /// Linear, ticked at whole numbers (instance counts).
    Counts,
    Log,
    /// Named positions 0, 1, … (the first name at the top of a y-axis).
    Categories(Vec<String>),
}

#[derive(Clone, Debug)]
pub(crate) struct Axis {
    pub(crate) label: String,
    pub(crate) lo: f64,
    pub(crate) hi: f64,
    pub(crate) scale: Scale,
}

impl Axis {
    pub(crate) fn linear(label: impl Into<String>, (lo, hi): (f64, f64)) -> Axis {
        Axis {
            label: label.into(),
            lo,
            hi,
            scale: Scale::Linear,
        }
    }
    pub(crate) fn counts(label: impl Into<String>, (lo, hi): (f64, f64)) -> Axis {
        Axis {
            label: label.into(),
            lo,
            hi,
            scale: Scale::Counts,
        }
    }
    pub(crate) fn log(label: impl Into<String>, (lo, hi): (f64, f64)) -> Axis {
        Axis {
            label: label.into(),
            lo,
            hi,
            scale: Scale::Log,
        }
    }
    /// Tick label of the value `v` on this axis.
    fn format(&self, v: f64) -> String {
        match &self.scale {
            Scale::Linear => tick(v, tick_decimals(self.lo, self.hi)),
            Scale::Log => short(v),
            // whole numbers only: a short axis (three levels) is not ticked 0, 0, 1, 2, 2
            Scale::Counts if (v - v.round()).abs() < 1e-9 => format!("{v:.0}"),
            Scale::Counts => String::new(),
            Scale::Categories(names) => {
                let n = names.len();
                let i = v.round();
                if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < n {
                    names[n - 1 - i as usize].clone()
                } else {
                    String::new()
                }
            }
        }
    }
}

/// Tick positions 1-2-5 per decade inside `[lo, hi]` (every integer multiple when that
/// gives fewer than three).
pub(crate) fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let mut out = Vec::new();
    if !(lo > 0.0 && hi > lo && hi.is_finite()) {
        return out;
    }
    for mults in [
        &[1.0, 2.0, 5.0][..],
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0][..],
    ] {
        out.clear();
        let mut e = lo.log10().floor() as i32 - 1;
        while 10f64.powi(e) <= hi * 1.000001 {
            for m in mults {
                // m / 10^k rather than m · 10^−k: 6 / 10 is 0.6, 6 · 0.1 is not.
                let v = if e < 0 {
                    m / 10f64.powi(-e)
                } else {
                    m * 10f64.powi(e)
                };
                if v >= lo * 0.999999 && v <= hi * 1.000001 {
                    out.push(v);
                }
            }
            e += 1;
        }
        if out.len() >= 3 {
            break;
        }
    }
    out
}

/// Whole-number ticks from 0 to `hi`, about six, in steps of 1, 2 or 5 × 10^k.
pub(crate) fn count_ticks(hi: f64) -> Vec<f64> {
    let raw = (hi / 6.0).max(1.0);
    let e = 10f64.powi(raw.log10().floor() as i32);
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * e)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * e);
    (0..).map(|i| i as f64 * step).take_while(|v| *v <= hi).collect()
}

/// A range for a log axis: the positive data padded by 5 % of a decade either way.
pub(crate) fn log_range(r: Option<(f64, f64)>) -> (f64, f64) {
    match r {
        Some((lo, hi)) if lo > 0.0 && hi >= lo => {
            let (a, b) = (lo.log10(), hi.log10());
            let d = ((b - a) * 0.05).max(0.02);
            (10f64.powf(a - d), 10f64.powf(b + d))
        }
        _ => (0.1, 10.0),
    }
}

#[derive(Clone, Debug)]
pub(crate) struct Interval {
    pub(crate) y: f64,
    pub(crate) lo: f64,
    pub(crate) hi: f64,
    pub(crate) value: f64,
    pub(crate) note: String,
}

#[derive(Clone, Debug)]
pub(crate) enum Mark {
    Line {
        label: String,
        color: RGBColor,
        points: Vec<(f64, f64)>,
        dashed: bool,
        /// Solid lines only (dashed ones are 2 px).
        width: u32,
    },
    /// A filled band: `(x, lower, upper)`.
    Band {
        label: String,
        color: RGBColor,
        points: Vec<(f64, f64, f64)>,
    },
    /// Histogram bars `(x0, x1, count)`: semi-transparent with a solid step outline.
    Bars {
        label: String,
        color: RGBColor,
        bins: Vec<(f64, f64, f64)>,
    },
    Dots {
        label: String,
        color: RGBColor,
        points: Vec<(f64, f64)>,
        radius: u32,
    },
    /// A vertical line across the chart with a tag at its top.
    VLine {
        label: String,
        color: RGBColor,
        x: f64,
        dashed: bool,
        tag: String,
    },
    /// Points with horizontal interval bars (the failure chart).
    Intervals {
        label: String,
        color: RGBColor,
        items: Vec<Interval>,
    },
    /// Heat-map cells coloured by value on `[lo, hi]` (a light-to-dark ramp, on a log
    /// scale when `log`: see [`colour_scale`]), each with its value written in it; a
    /// NaN value is grey. `label` (what the colour is, with its unit) titles the
    /// chart's colour bar, drawn at its right.
    Cells {
        label: String,
        cells: Vec<Cell>,
        lo: f64,
        hi: f64,
        log: bool,
    },
}

/// A heat map's colour scale over the finite `values`, or over `range` when given:
/// `(lo, hi, log)`. The scale is logarithmic where the values span more than a decade
/// (every value positive and hi / lo > 10), so that a few large cells do not wash the
/// rest into one colour; linear otherwise (and always for a fixed range such as a
/// probability's [0, 1]).
pub(crate) fn colour_scale(values: impl Iterator<Item = f64>, range: Option<(f64, f64)>) -> (f64, f64, bool) {
    if let Some((lo, hi)) = range {
        return (lo, hi, false);
    }
    match extent(values) {
        Some((lo, hi)) if lo > 0.0 && hi / lo > 10.0 => (lo, hi, true),
        Some((lo, hi)) => (lo, hi, false),
        None => (0.0, 1.0, false),
    }
}

/// Where `v` falls on a colour scale, from 0 (`lo`) to 1 (`hi`); 0.5 on an empty scale.
pub(crate) fn scale_position(v: f64, lo: f64, hi: f64, log: bool) -> f64 {
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return 0.5;
    }
    if log {
        (v.max(f64::MIN_POSITIVE).ln() - lo.ln()) / (hi.ln() - lo.ln())
    } else {
        (v - lo) / (hi - lo)
    }
}

/// Tick values of a colour bar over `[lo, hi]`: 1-2-5 per decade on a log scale, about
/// five round steps on a linear one.
pub(crate) fn colour_ticks(lo: f64, hi: f64, log: bool) -> Vec<f64> {
    if !(hi > lo && lo.is_finite() && hi.is_finite()) {
        return vec![lo];
    }
    if log {
        let t = log_ticks(lo, hi);
        // at most about eight labels: drop the 2s, then the 5s, on a long scale
        if t.len() > 8 {
            let decades: Vec<f64> = t
                .iter()
                .copied()
                .filter(|v| {
                    let m = v / 10f64.powf(v.log10().floor());
                    (m - 1.0).abs() < 1e-6 || (m - 5.0).abs() < 1e-6
                })
                .collect();
            if decades.len() >= 3 && decades.len() <= 8 {
                return decades;
            }
            return t
                .into_iter()
                .filter(|v| {
                    let m = v / 10f64.powf(v.log10().floor());
                    (m - 1.0).abs() < 1e-6
                })
                .collect();
        }
        return t;
    }
    let raw = (hi - lo) / 5.0;
    let exp = raw.log10().floor() as i32;
    // k m 10^exp, written so that round values come out exact (6 / 10 is 0.6; 3 · 0.2 is not)
    let at = |km: f64| {
        if exp < 0 {
            km / 10f64.powi(-exp)
        } else {
            km * 10f64.powi(exp)
        }
    };
    let m = [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .find(|m| at(*m) >= raw * 0.999)
        .unwrap_or(10.0);
    let step = at(m);
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last).map(|k| at(k as f64 * m)).collect()
}

/// One heat-map cell: its corners, centre (for the text), value and text.
#[derive(Clone, Debug)]
pub(crate) struct Cell {
    pub(crate) x: (f64, f64),
    pub(crate) y: (f64, f64),
    pub(crate) centre: (f64, f64),
    pub(crate) value: f64,
    pub(crate) text: String,
}

/// The heat maps' colour for `t` in [0, 1]: pale yellow through orange to dark purple
/// (a perceptually ordered ramp, readable in grey print).
pub(crate) fn ramp(t: f64) -> RGBColor {
    const STOPS: [(f64, (f64, f64, f64)); 5] = [
        (0.0, (255.0, 250.0, 205.0)),
        (0.25, (253.0, 190.0, 110.0)),
        (0.5, (240.0, 110.0, 60.0)),
        (0.75, (170.0, 40.0, 90.0)),
        (1.0, (60.0, 15.0, 80.0)),
    ];
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
    let k = STOPS.iter().position(|s| s.0 >= t).unwrap_or(4).max(1);
    let (t0, a) = STOPS[k - 1];
    let (t1, b) = STOPS[k];
    let f = (t - t0) / (t1 - t0);
    let mix = |x: f64, y: f64| (x + f * (y - x)).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Key {
    Line,
    Dashed,
    Fill,
    Dot,
    Bar,
}

impl Mark {
    fn legend(&self) -> Option<(&str, RGBColor, Key)> {
        let (label, color, key) = match self {
            Mark::Line {
                label, color, dashed, ..
            } => (label, *color, if *dashed { Key::Dashed } else { Key::Line }),
            Mark::Band { label, color, .. } | Mark::Bars { label, color, .. } => (label, *color, Key::Fill),
            Mark::Dots { label, color, .. } => (label, *color, Key::Dot),
            Mark::VLine {
                label, color, dashed, ..
            } => (label, *color, if *dashed { Key::Dashed } else { Key::Line }),
            Mark::Intervals { label, color, .. } => (label, *color, Key::Bar),
            // a heat map's colours are read off its colour bar, not the legend
            Mark::Cells { .. } => return None,
        };
        (!label.is_empty()).then_some((label.as_str(), color, key))
    }
}

#[derive(Clone, Debug)]
pub(crate) struct Chart {
    pub(crate) title: String,
    pub(crate) x: Axis,
    pub(crate) y: Axis,
    pub(crate) marks: Vec<Mark>,
}

/// One figure of the Monte Carlo report.
#[derive(Clone, Debug)]
pub(crate) struct McFigure {
    /// File name without extension.
    pub name: String,
    pub title: String,
    /// What the figure shows, for the page.
    pub caption: String,
    pub(crate) charts: Vec<Chart>,
    /// Charts per row (small multiples); 1 stacks them.
    pub(crate) cols: usize,
    pub(crate) height: u32,
}

impl McFigure {
    pub(crate) fn png(&self) -> PathBuf {
        Path::new(FIGURES_DIR).join(format!("{}.png", self.name))
    }
    pub(crate) fn svg(&self) -> PathBuf {
        Path::new(FIGURES_DIR).join(format!("{}.svg", self.name))
    }
    /// Width and height in layout pixels (the PNG has twice as many each way).
    pub(crate) fn size(&self) -> (u32, u32) {
        (WIDTH, self.height)
    }
}

pub(crate) fn line(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Mark {
    Mark::Line {
        label: label.into(),
        color,
        points: decimate(points, MAX_POINTS),
        dashed: false,
        width: 1,
    }
}

pub(crate) fn hline(label: impl Into<String>, color: RGBColor, y: f64, (x0, x1): (f64, f64)) -> Mark {
    Mark::Line {
        label: label.into(),
        color,
        points: if y.is_finite() {
            vec![(x0, y), (x1, y)]
        } else {
            Vec::new()
        },
        dashed: true,
        width: 2,
    }
}

// ---------------------------------------------------------------------------------------
// Drawing
// ---------------------------------------------------------------------------------------

pub(crate) type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

pub(crate) fn stroke(color: RGBColor, width: u32) -> ShapeStyle {
    ShapeStyle {
        color: color.to_rgba(),
        filled: false,
        stroke_width: width,
    }
}

/// Splits `text` into lines of at most about `width` characters, at spaces.
pub(crate) fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for word in text.split(' ') {
        match lines.last_mut() {
            Some(l) if l.chars().count() + 1 + word.chars().count() <= width => {
                l.push(' ');
                l.push_str(word);
            }
            _ => lines.push(word.to_string()),
        }
    }
    lines
}

pub(crate) fn draw_figure<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, f: &McFigure) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let body = root.titled(&f.title, (FONT_FAMILY, 22))?;
    let w = body.dim_in_pixel().0 as i32;
    let (grid, legend) = body.split_horizontally(w - LEGEND_WIDTH);
    let cols = f.cols.max(1);
    let rows = f.charts.len().div_ceil(cols).max(1);
    let cells = grid.split_evenly((rows, cols));
    let small = cols > 1;
    for (cell, chart) in cells.iter().zip(&f.charts) {
        let (x0, x1) = (chart.x.lo, chart.x.hi);
        let scale = chart.marks.iter().find_map(|m| match m {
            Mark::Cells {
                label, lo, hi, log, ..
            } => Some((label.as_str(), *lo, *hi, *log)),
            _ => None,
        });
        let area = match scale {
            Some(sc) => {
                let cw = cell.dim_in_pixel().0 as i32;
                let (plot, bar) = cell.split_horizontally(cw - COLOUR_BAR_WIDTH);
                draw_colour_bar(&bar, sc, chart, small)?;
                plot
            }
            None => cell.clone(),
        };
        match chart.x.scale {
            Scale::Log => draw_y(&area, chart, Ticked::log(x0, x1), small)?,
            _ => draw_y(&area, chart, x0..x1, small)?,
        }
    }
    draw_legend(&legend, f)
}

/// The width (px) of a heat map's colour bar with its ticks and title.
pub(crate) const COLOUR_BAR_WIDTH: i32 = 92;

/// A heat map's colour bar: the ramp from `lo` (bottom) to `hi` (top), ticked, with its
/// title (what the colour is, with its unit, and the scale) written up its right side.
/// It spans the chart's plotting height: below the title and above the x-axis labels.
pub(crate) fn draw_colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    (label, lo, hi, log): (&str, f64, f64, bool),
    chart: &Chart,
    small: bool,
) -> DrawResult<DB> {
    let h = area.dim_in_pixel().1 as i32;
    // the chart's margin and caption above, its x label area and margin below
    let top = if small { 6 } else { 8 }
        + if chart.title.is_empty() {
            0
        } else if small {
            22
        } else {
            26
        };
    let bottom = h - if small { 6 + 38 } else { 8 + 44 };
    if bottom - top < 20 {
        return Ok(());
    }
    let (x0, x1) = (6, 20);
    for y in top..=bottom {
        let t = f64::from(bottom - y) / f64::from(bottom - top);
        area.draw(&PathElement::new(vec![(x0, y), (x1, y)], stroke(ramp(t), 1)))?;
    }
    area.draw(&Rectangle::new([(x0, top), (x1, bottom)], stroke(GREY, 1)))?;
    let px = if small { 10 } else { 12 };
    let tick_font = (FONT_FAMILY, px)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Left, VPos::Center));
    for v in colour_ticks(lo, hi, log) {
        let t = scale_position(v, lo, hi, log);
        if !(-1e-9..=1.0 + 1e-9).contains(&t) {
            continue;
        }
        let y = bottom - (t * f64::from(bottom - top)).round() as i32;
        area.draw(&PathElement::new(vec![(x1, y), (x1 + 4, y)], stroke(BLACK, 1)))?;
        area.draw(&Text::new(short(v), (x1 + 6, y), tick_font.clone()))?;
    }
    let title = format!("{label}{}", if log { ", log scale" } else { "" });
    let title_font = (FONT_FAMILY, if small { 11 } else { 13 })
        .into_font()
        .color(&BLACK)
        .transform(FontTransform::Rotate270)
        .pos(Pos::new(HPos::Center, VPos::Top));
    area.draw(&Text::new(
        title,
        (COLOUR_BAR_WIDTH - 18, (top + bottom) / 2),
        title_font,
    ))
}

pub(crate) fn draw_y<DB, XR>(area: &DrawingArea<DB, Shift>, c: &Chart, xr: XR, small: bool) -> DrawResult<DB>
where
    DB: DrawingBackend,
    XR: AsRangedCoord<Value = f64>,
    XR::CoordDescType: ValueFormatter<f64>,
{
    let (y0, y1) = (c.y.lo, c.y.hi);
    match &c.y.scale {
        Scale::Linear => draw_chart(area, c, xr, y0..y1, small),
        Scale::Log => draw_chart(area, c, xr, Ticked::log(y0, y1), small),
        Scale::Counts | Scale::Categories(_) => {
            let keys = match &c.y.scale {
                Scale::Categories(names) => (0..names.len()).map(|i| i as f64).collect(),
                _ => count_ticks(y1),
            };
            let ticked = Ticked {
                inner: RangedCoordf64::from(y0..y1),
                keys,
            };
            draw_chart(area, c, xr, ticked, small)
        }
    }
}

/// A coordinate with the given tick positions (and no light grid lines).
pub(crate) struct Ticked<R> {
    inner: R,
    keys: Vec<f64>,
}

impl Ticked<LogCoord<f64>> {
    /// A log axis ticked 1-2-5 per decade ([`log_ticks`]).
    fn log(lo: f64, hi: f64) -> Self {
        Ticked {
            inner: (lo..hi).log_scale().into(),
            keys: log_ticks(lo, hi),
        }
    }
}

impl<R: Ranged<ValueType = f64>> Ranged for Ticked<R> {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;
    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }
    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.keys.clone()
        }
    }
    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }
}

pub(crate) fn draw_chart<DB, XR, YR>(
    area: &DrawingArea<DB, Shift>,
    c: &Chart,
    xr: XR,
    yr: YR,
    small: bool,
) -> DrawResult<DB>
where
    DB: DrawingBackend,
    XR: AsRangedCoord<Value = f64>,
    YR: AsRangedCoord<Value = f64>,
    XR::CoordDescType: ValueFormatter<f64>,
    YR::CoordDescType: ValueFormatter<f64>,
{
    let categories = matches!(c.y.scale, Scale::Categories(_));
    let (label_px, desc_px) = if small { (11, 12) } else { (14, 15) };
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(if small { 6 } else { 8 })
        .margin_right(if small { 12 } else { 20 })
        .x_label_area_size(if small { 38 } else { 44 })
        .y_label_area_size(if categories {
            250
        } else if small {
            62
        } else {
            84
        });
    if !c.title.is_empty() {
        builder.caption(&c.title, (FONT_FAMILY, if small { 13 } else { 16 }));
    }
    let mut chart = builder.build_cartesian_2d(xr, yr)?;
    let x_fmt = |v: &f64| c.x.format(*v);
    let y_fmt = |v: &f64| c.y.format(*v);
    let mut mesh = chart.configure_mesh();
    mesh.x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .max_light_lines(if small { 0 } else { 4 })
        .x_desc(c.x.label.as_str())
        .y_desc(c.y.label.as_str())
        .label_style((FONT_FAMILY, label_px))
        .axis_desc_style((FONT_FAMILY, desc_px))
        .light_line_style(RGBColor(238, 238, 238))
        .bold_line_style(RGBColor(215, 215, 215))
        .x_labels(if small { 5 } else { 10 })
        .y_labels(if small { 6 } else { 8 });
    if categories {
        mesh.disable_y_mesh();
    }
    mesh.draw()?;

    let in_x = |x: f64| x >= c.x.lo && x <= c.x.hi;
    let font = |px: u32, h: HPos, v: VPos| (FONT_FAMILY, px).into_font().color(&BLACK).pos(Pos::new(h, v));
    // Fills first, then outlines and dots, lines, intervals and vertical lines on top.
    for mk in &c.marks {
        if let Mark::Cells {
            cells, lo, hi, log, ..
        } = mk
        {
            for cell in cells {
                let t = scale_position(cell.value, *lo, *hi, *log);
                let fill = if cell.value.is_finite() {
                    ramp(t)
                } else {
                    RGBColor(225, 225, 225)
                };
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(cell.x.0, cell.y.0), (cell.x.1, cell.y.1)],
                    fill.filled(),
                )))?;
                let ink = if t > 0.55 && cell.value.is_finite() {
                    WHITE
                } else {
                    BLACK
                };
                let style = (FONT_FAMILY, if small { 10 } else { 12 })
                    .into_font()
                    .color(&ink)
                    .pos(Pos::new(HPos::Center, VPos::Center));
                chart.draw_series(std::iter::once(Text::new(cell.text.clone(), cell.centre, style)))?;
            }
        }
    }
    for mk in &c.marks {
        match mk {
            Mark::Band { color, points, .. } if points.len() >= 2 => {
                let poly: Vec<(f64, f64)> = points
                    .iter()
                    .map(|p| (p.0, p.2))
                    .chain(points.iter().rev().map(|p| (p.0, p.1)))
                    .collect();
                chart.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.22).filled())))?;
            }
            Mark::Bars { color, bins, .. } => {
                let base = c.y.lo.max(0.0);
                chart.draw_series(
                    bins.iter()
                        .filter(|b| b.2 > 0.0)
                        .map(|b| Rectangle::new([(b.0, base), (b.1, b.2)], color.mix(0.3).filled())),
                )?;
            }
            _ => {}
        }
    }
    for mk in &c.marks {
        match mk {
            Mark::Bars { color, bins, .. } if !bins.is_empty() => {
                let base = c.y.lo.max(0.0);
                let mut outline = vec![(bins[0].0, base)];
                for b in bins {
                    outline.push((b.0, b.2.max(base)));
                    outline.push((b.1, b.2.max(base)));
                }
                outline.push((bins[bins.len() - 1].1, base));
                chart.draw_series(std::iter::once(PathElement::new(outline, stroke(*color, 2))))?;
            }
            Mark::Dots {
                color,
                points,
                radius,
                ..
            } => {
                chart.draw_series(
                    points
                        .iter()
                        .map(|p| Circle::new(*p, *radius, color.mix(0.5).filled())),
                )?;
            }
            _ => {}
        }
    }
    // Solid lines in reverse order (the first on top), then the dashed ones.
    let lines = c
        .marks
        .iter()
        .rev()
        .filter(|m| matches!(m, Mark::Line { dashed: false, .. }));
    let dashed = c
        .marks
        .iter()
        .filter(|m| matches!(m, Mark::Line { dashed: true, .. }));
    for mk in lines.chain(dashed) {
        if let Mark::Line {
            color,
            points,
            dashed,
            width,
            ..
        } = mk
        {
            if points.is_empty() {
                continue;
            }
            if *dashed {
                chart.draw_series(DashedLineSeries::new(
                    points.iter().copied(),
                    10,
                    6,
                    stroke(*color, 2),
                ))?;
            } else {
                chart.draw_series(LineSeries::new(points.iter().copied(), stroke(*color, *width)))?;
            }
        }
    }
    for mk in &c.marks {
        if let Mark::Intervals { color, items, .. } = mk {
            let st = stroke(*color, 2);
            for it in items {
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(it.lo, it.y), (it.hi, it.y)],
                    st,
                )))?;
                for x in [it.lo, it.hi] {
                    chart.draw_series(std::iter::once(
                        EmptyElement::at((x, it.y)) + PathElement::new(vec![(0, -6), (0, 6)], st),
                    ))?;
                }
                chart.draw_series(std::iter::once(
                    EmptyElement::at((it.value, it.y)) + Circle::new((0, 0), 5, color.filled()),
                ))?;
                let span = c.x.hi - c.x.lo;
                let (at, offset, anchor) = if it.hi <= c.x.lo + 0.8 * span {
                    ((it.hi, it.y), (8, 0), font(13, HPos::Left, VPos::Center))
                } else if it.lo >= c.x.lo + 0.2 * span {
                    ((it.lo, it.y), (-8, 0), font(13, HPos::Right, VPos::Center))
                } else {
                    ((it.value, it.y), (0, -8), font(13, HPos::Center, VPos::Bottom))
                };
                chart.draw_series(std::iter::once(
                    EmptyElement::at(at) + Text::new(it.note.clone(), offset, anchor),
                ))?;
            }
        }
    }
    // tags of vertical lines: (left, right, row) in pixels; a tag that would overlap
    // one already placed goes a row lower
    let mut placed: Vec<(i32, i32, i32)> = Vec::new();
    for mk in &c.marks {
        if let Mark::VLine {
            color,
            x,
            dashed,
            tag,
            ..
        } = mk
        {
            if !(x.is_finite() && in_x(*x)) {
                continue;
            }
            let pts = vec![(*x, c.y.lo), (*x, c.y.hi)];
            if *dashed {
                chart.draw_series(DashedLineSeries::new(pts, 8, 5, stroke(*color, 2)))?;
            } else {
                chart.draw_series(LineSeries::new(pts, stroke(*color, 2)))?;
            }
            if !tag.is_empty() {
                let left = chart.backend_coord(&(*x, c.y.hi)).0;
                let right = left + 8 + 7 * tag.chars().count() as i32;
                let row = (0..)
                    .find(|row| !placed.iter().any(|p| p.2 == *row && p.0 < right && left < p.1))
                    .unwrap_or(0);
                placed.push((left, right, row));
                chart.draw_series(std::iter::once(
                    EmptyElement::at((*x, c.y.hi))
                        + Text::new(tag.clone(), (4, 4 + 15 * row), font(12, HPos::Left, VPos::Top)),
                ))?;
            }
        }
    }
    Ok(())
}

pub(crate) fn draw_legend<DB: DrawingBackend>(
    legend: &DrawingArea<DB, Shift>,
    f: &McFigure,
) -> DrawResult<DB> {
    let mut seen: Vec<(String, RGBColor, Key)> = Vec::new();
    for m in f.charts.iter().flat_map(|c| &c.marks) {
        if let Some((label, color, key)) = m.legend() {
            if !seen.iter().any(|s| s.0 == label) {
                seen.push((label.to_string(), color, key));
            }
        }
    }
    let font = (FONT_FAMILY, 13)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Left, VPos::Center));
    let mut y = 36;
    for (label, color, key) in seen {
        let st = stroke(color, 2);
        match key {
            Key::Line => legend.draw(&PathElement::new(vec![(4, y), (28, y)], st))?,
            Key::Dashed => {
                legend.draw(&PathElement::new(vec![(4, y), (12, y)], st))?;
                legend.draw(&PathElement::new(vec![(18, y), (28, y)], st))?;
            }
            Key::Fill => {
                legend.draw(&Rectangle::new(
                    [(4, y - 6), (28, y + 6)],
                    color.mix(0.3).filled(),
                ))?;
                legend.draw(&Rectangle::new([(4, y - 6), (28, y + 6)], stroke(color, 1)))?;
            }
            Key::Dot => legend.draw(&Circle::new((16, y), 4, color.mix(0.7).filled()))?,
            Key::Bar => {
                legend.draw(&PathElement::new(vec![(4, y), (28, y)], st))?;
                legend.draw(&Circle::new((16, y), 4, color.filled()))?;
            }
        }
        for (i, l) in wrap(&label, LEGEND_WRAP).into_iter().enumerate() {
            if i > 0 {
                y += 17;
            }
            legend.draw(&Text::new(l, (34, y), font.clone()))?;
        }
        y += 24;
    }
    Ok(())
}

pub(crate) fn plot_error(f: &McFigure, e: impl std::fmt::Display) -> ReportError {
    ReportError::Plot {
        figure: f.name.clone(),
        message: e.to_string(),
    }
}

/// Draws `f` as PNG and SVG; returns the PNG's bytes.
pub(crate) fn render(f: &McFigure, staging: &mut Staging) -> Result<Vec<u8>, ReportError> {
    ensure_font()?;
    let size = f.size();
    let png = f.png();
    let path = staging.path(&png);
    {
        let root = super::raster::HiDpi::new(&path, size).into_drawing_area();
        draw_figure(&root, f).map_err(|e| plot_error(f, e))?;
        root.present()
            .map_err(|e| plot_error(f, format!("{}: {e}", path.display())))?;
    }
    staging.written(&png)?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        draw_figure(&root, f).map_err(|e| plot_error(f, e))?;
        root.present().map_err(|e| plot_error(f, e))?;
    }
    staging.write(&f.svg(), svg.as_bytes())?;
    std::fs::read(&path).map_err(io_error(&path))
}

/// A figure on a page: the PNG inline, its caption and a link to the SVG; `label` is
/// its number with the page's prefix (`MC3`, `G3`).
pub(crate) fn figure_html(f: &McFigure, label: &str, png: &[u8]) -> String {
    format!(
        "<figure id=\"fig-{name}\">\n{img}\n\
         <figcaption><b>Fig. {label}.</b> {caption} <a href=\"{svg}\">SVG</a></figcaption>\n</figure>\n",
        name = esc(&f.name),
        img = img(png, f.size(), &format!("Fig. {label}: {}", f.title)),
        caption = esc(&f.caption),
        svg = esc(&f.svg().to_string_lossy().replace('\\', "/")),
    )
}
