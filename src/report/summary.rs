//! `summary.json` and the paper-vs-simulation comparison: the rows of the comparison
//! (shared by the JSON, the terminal table and the HTML page), the definitions of the
//! metrics, and number formatting.

use super::{find, ordered, ControllerResult, CPU_ENGINE};
use crate::model::controller::Law;
use crate::study::Study;
use serde::Serialize;
use serde_json::Value;

/// A paper value and a simulated one.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Cell {
    pub paper: Option<f64>,
    pub sim: Option<f64>,
}

/// A column of the comparison: one controller that ran, with the paper's figures
/// where it is the paper's PI or SMC ([`Study::paper_controller`]).
#[derive(Clone, Debug)]
pub(crate) struct Column<'a> {
    pub result: &'a ControllerResult,
    /// The paper law whose figures this column is compared with.
    pub paper_law: Option<Law>,
}

/// The comparison's columns: every controller that ran, in the study's order.
pub(crate) fn columns<'a>(study: &Study, results: &'a [ControllerResult]) -> Vec<Column<'a>> {
    ordered(results)
        .into_iter()
        .map(|r| Column {
            result: r,
            paper_law: [Law::Pi, Law::Smc].into_iter().find(|&l| {
                study
                    .paper_controller(l)
                    .is_some_and(|c| c.name == r.controller.name)
                    && find(results, l).is_some_and(|f| f.controller.name == r.controller.name)
            }),
        })
        .collect()
}

/// One metric of the comparison, a cell per [`columns`] entry.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct ComparisonRow {
    /// Machine name (a `RunMetrics` field where there is one).
    pub key: &'static str,
    /// What a reader sees.
    pub label: String,
    pub unit: &'static str,
    /// Decimals shown.
    pub decimals: usize,
    pub cells: Vec<Cell>,
    /// True when the row compares the paper's two controllers (shown in the SMC's
    /// column).
    pub ratio: bool,
}
/// The paper's ±1 mm focus requirement, worded for the table's footnote.
pub(crate) fn focus_note(study: &Study) -> String {
    format!(
        "The paper gives no focus-yield figure; it only states the ±{} mm focus requirement on z.",
        study.focus_tol_mm
    )
}

/// The ratio row's footnote.
pub(crate) fn ratio_note(study: &Study) -> String {
    match &study.paper {
        Some(p) => format!(
            "Error ratio = PI's average accumulated absolute error ÷ SMC's (paper: {} / {} = {}).",
            fmt_num(p.pi_mean_abs_error_sum_mm, 2),
            fmt_num(p.smc_mean_abs_error_sum_mm, 2),
            fmt_num(p.pi_mean_abs_error_sum_mm / p.smc_mean_abs_error_sum_mm, 2)
        ),
        None => "Error ratio = PI's average accumulated absolute error ÷ SMC's.".into(),
    }
}

/// The comparison's rows. Paper values are `None` where the study has no `[paper]`
/// section, the paper gives no number, or the column is not the paper's PI or SMC.
pub(crate) fn comparison_rows(study: &Study, results: &[ControllerResult]) -> Vec<ComparisonRow> {
    type Metric = fn(&crate::kernel::metrics::RunMetrics) -> f64;
    type Paper = fn(&crate::study::PaperFigures, Law) -> Option<f64>;
    let cols = columns(study, results);
    let p = study.paper.as_ref();
    let row = |key, label: String, unit, decimals, paper: Paper, f: Metric| ComparisonRow {
        key,
        label,
        unit,
        decimals,
        cells: cols
            .iter()
            .map(|c| Cell {
                paper: p.zip(c.paper_law).and_then(|(p, l)| paper(p, l)),
                sim: Some(f(&c.result.metrics)),
            })
            .collect(),
        ratio: false,
    };
    let mut rows = vec![
        row(
            "mean_abs_error_sum_mm",
            "average accumulated absolute error".into(),
            "mm",
            2,
            |p, l| match l {
                Law::Pi => Some(p.pi_mean_abs_error_sum_mm),
                Law::Smc => Some(p.smc_mean_abs_error_sum_mm),
                Law::SuperTwisting => None,
            },
            |m| m.mean_abs_error_sum_mm,
        ),
        row(
            "peak_leg_error_mm",
            "peak leg error".into(),
            "mm",
            2,
            |p, l| match l {
                Law::Pi => Some(p.pi_peak_leg_error_mm),
                Law::Smc => Some(p.smc_peak_leg_error_mm),
                Law::SuperTwisting => None,
            },
            |m| m.peak_leg_error_mm,
        ),
        row(
            "mean_power_w",
            "average total power".into(),
            "W",
            2,
            |p, l| match l {
                Law::Pi => Some(p.pi_mean_power_w),
                Law::Smc => Some(p.smc_mean_power_w),
                Law::SuperTwisting => None,
            },
            |m| m.mean_power_w,
        ),
        row(
            "focus_yield_fraction",
            format!("focus yield (|z error| ≤ {} mm)", study.focus_tol_mm),
            "fraction",
            3,
            |_, _| None,
            |m| m.focus_yield,
        ),
    ];
    let e = |l: Law| find(results, l).map(|r| r.metrics.mean_abs_error_sum_mm);
    let ratio = Cell {
        paper: p.map(|p| p.pi_mean_abs_error_sum_mm / p.smc_mean_abs_error_sum_mm),
        sim: e(Law::Pi).zip(e(Law::Smc)).map(|(a, b)| a / b),
    };
    rows.push(ComparisonRow {
        key: "error_ratio_pi_over_smc",
        label: "error ratio PI / SMC".into(),
        unit: "ratio",
        decimals: 2,
        cells: cols
            .iter()
            .map(|c| {
                if c.paper_law == Some(Law::Smc) {
                    ratio
                } else {
                    Cell::default()
                }
            })
            .collect(),
        ratio: true,
    });
    rows
}

/// `(sim − paper) / |paper|`, where both exist and the paper value is not zero.
pub(crate) fn relative_difference(c: Cell) -> Option<f64> {
    match (c.paper, c.sim) {
        (Some(p), Some(s)) if p != 0.0 && p.is_finite() && s.is_finite() => Some((s - p) / p.abs()),
        _ => None,
    }
}

/// A number with `decimals` decimals; "—" for none.
pub(crate) fn fmt_opt(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "—".into(), |v| fmt_num(v, decimals))
}

/// A number with `decimals` decimals (non-finite values spelled out).
pub(crate) fn fmt_num(v: f64, decimals: usize) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 { "∞" } else { "−∞" }.into()
    } else {
        format!("{v:.decimals$}")
    }
}

/// The definitions of the metrics, keyed by metric.
pub(crate) fn definitions(study: &Study) -> Vec<(&'static str, String)> {
    vec![
        (
            "accumulated_absolute_error",
            "Sum over the six legs of |l − l_d| (true leg length minus set-point, mm), time-averaged over every 1 kHz control step: the paper's \"average accumulated absolute EMA error\" (mean_abs_error_sum_mm).".into(),
        ),
        ("peak_leg_error", "Largest |l − l_d| over all legs and all control steps (mm).".into()),
        (
            "power",
            format!(
                "Each actuator's power is |duty| × power_max_w (here {} W at full duty), summed over the six actuators; mean_power_w is its time average over every control step (W).",
                study.power_max_w
            ),
        ),
        (
            "focus_yield",
            format!(
                "Fraction of the 50 Hz frames whose |z error| ≤ the focus tolerance ({} mm); a frame whose pose cannot be computed counts as out of focus.",
                study.focus_tol_mm
            ),
        ),
        (
            "pose_error",
            "At the 50 Hz frames, forward kinematics of the true leg lengths minus the desired pose: x, y, z in mm, α, β, γ in degrees; max is the largest |error|, RMS the root mean square over the frames.".into(),
        ),
        (
            "chattering",
            "mean |Δd_c| per 1 kHz control step, averaged over legs; and duty sign reversals per second per leg (a reversal is a change of sign between two consecutive nonzero duties).".into(),
        ),
        (
            "sliding",
            "SMC only: the sliding variable s (mm/s) over all legs and control steps: mean |s|, RMS and max |s|.".into(),
        ),
        (
            "relative_difference",
            "(simulation − paper) / |paper| in the comparison rows.".into(),
        ),
    ]
}

/// The closing line of the terminal table about the calibrated parameters, pointing
/// to `see` (e.g. " (see report.html)"); `None` where the study marks none. It names
/// the paper only where the study has `[paper]`.
pub(crate) fn calibration_line(study: &Study, see: &str) -> Option<String> {
    let n = study.calibrated.len();
    let s = if n == 1 { "" } else { "s" };
    (n > 0).then(|| {
        if study.paper.is_some() {
            format!(
                "Calibrated to the paper's figures: {n} parameter{s}{see}; the simulated figures are a calibration, not a prediction."
            )
        } else {
            format!("Calibrated: {n} parameter{s}{see} fitted, not measured (study.calibrated).")
        }
    })
}

/// What the page and summary.json say about where the numbers come from.
pub(crate) fn backend_note(engine: &str) -> String {
    if is_cpu(engine) {
        format!(
            "Metrics computed by the {engine} backend; the figures' time series come from the same CPU runs."
        )
    } else {
        format!(
            "Metrics (the tables, the comparison, the dashed means and the numbers in the captions) computed by the {engine} backend; the figures' time series were replayed on the CPU by the f32 kernel that the shader mirrors (sim::simulate::<f32>), with the same study."
        )
    }
}

/// Whether `engine` names the CPU backend.
pub(crate) fn is_cpu(engine: &str) -> bool {
    engine.trim_start().to_ascii_lowercase().starts_with("cpu")
}

/// A list of named values that serialises as a JSON object in the list's order.
#[derive(Clone, Debug, PartialEq)]
pub struct Named<T>(pub Vec<(String, T)>);

impl<T: Serialize> Serialize for Named<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

/// One row of the paper comparison in `summary.json`: a metric of one controller
/// (or, for the ratio, of the pair `pi/smc`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ComparisonEntry {
    pub metric: &'static str,
    pub label: String,
    pub unit: &'static str,
    /// The controller's name, or `"<pi>/<smc>"` for the ratio.
    pub controller: String,
    pub paper: Option<f64>,
    pub simulation: Option<f64>,
    pub relative_difference: Option<f64>,
}

/// The paper study's `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct PaperSummary {
    pub study: String,
    pub description: String,
    pub source: String,
    /// The backend that computed the metrics.
    pub engine: String,
    /// What computed the figures' time series.
    pub figures_time_series_engine: String,
    pub engine_note: String,
    /// Dotted names of the calibrated fields.
    pub calibrated: Vec<String>,
    /// `[geometry]` as written (mm, degrees).
    pub geometry: Value,
    /// The study as written (after `extends` and `--set`), a record of the input.
    pub parameters: Value,
    pub definitions: Named<String>,
    /// Each controller's metrics, by name, in the study's order.
    pub controllers: Named<crate::kernel::metrics::RunMetrics>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper: Option<crate::study::PaperFigures>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub comparison: Option<Vec<ComparisonEntry>>,
    /// The paper's figures and qualitative facts beside the model's, the calibrated
    /// figures' sensitivities and the readings of the gains' units.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration: Option<crate::analysis::calibration::Calibration>,
    /// The calibration targets met ([`crate::analysis::verdict::of_paper`]).
    pub verdict: crate::analysis::verdict::Verdict,
    /// Each controller's linearised leg loop on the nominal platform, leg by leg at
    /// each operating pose: its stability and classical margins
    /// ([`crate::analysis::margins`]).
    pub classical_margins: Vec<crate::analysis::margins::NominalMargins>,
    /// How far the decoupled kernel is from the coupled rigid-body reference on this
    /// path ([`crate::analysis::coupled::coupling_gap`]); absent when not measured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub coupling_gap: Option<crate::analysis::coupled::CouplingGap>,
}

/// summary.json's content, for metrics computed by the CPU ([`CPU_ENGINE`]).
pub fn summary_json(study: &Study, results: &[ControllerResult]) -> Value {
    summary_json_with(study, results, CPU_ENGINE)
}

/// summary.json's content, for metrics computed by the backend `engine`.
pub fn summary_json_with(study: &Study, results: &[ControllerResult], engine: &str) -> Value {
    summary_json_calibrated(study, results, engine, None)
}

/// [`summary_json_with`] with the comparison with the paper.
pub fn summary_json_calibrated(
    study: &Study,
    results: &[ControllerResult],
    engine: &str,
    calibration: Option<&crate::analysis::calibration::Calibration>,
) -> Value {
    summary_json_coupled(study, results, engine, calibration, None)
}

/// [`summary_json_calibrated`] with the coupling gap.
pub fn summary_json_coupled(
    study: &Study,
    results: &[ControllerResult],
    engine: &str,
    calibration: Option<&crate::analysis::calibration::Calibration>,
    coupling: Option<&crate::analysis::coupled::CouplingGap>,
) -> Value {
    let mut s = paper_summary(study, results, engine);
    s.calibration = calibration.cloned();
    s.coupling_gap = coupling.cloned();
    s.verdict = crate::analysis::verdict::of_paper(calibration);
    serde_json::to_value(s).expect("a summary serialises")
}

/// The paper study's summary, for metrics computed by the backend `engine`.
pub fn paper_summary(study: &Study, results: &[ControllerResult], engine: &str) -> PaperSummary {
    let written = study.written_json();
    let comparison = study.paper.as_ref().map(|_| {
        let cols = columns(study, results);
        let pair = || {
            let n = |l| find(results, l).map_or(l.name().to_string(), |r| r.controller.name.clone());
            format!("{}/{}", n(Law::Pi), n(Law::Smc))
        };
        let mut rows = Vec::new();
        for row in comparison_rows(study, results) {
            for (col, c) in cols.iter().zip(&row.cells) {
                // the paper's figures are compared for its PI and SMC; the ratio once
                let shown = if row.ratio {
                    col.paper_law == Some(Law::Smc)
                } else {
                    col.paper_law.is_some()
                };
                if !shown {
                    continue;
                }
                rows.push(ComparisonEntry {
                    metric: row.key,
                    label: row.label.clone(),
                    unit: row.unit,
                    controller: if row.ratio {
                        pair()
                    } else {
                        col.result.controller.name.clone()
                    },
                    paper: c.paper,
                    simulation: c.sim,
                    relative_difference: relative_difference(*c),
                });
            }
        }
        rows
    });
    PaperSummary {
        study: study.name.clone(),
        description: study.description.clone(),
        source: study.source.display().to_string(),
        engine: engine.to_string(),
        figures_time_series_engine: if engine == CPU_ENGINE {
            CPU_ENGINE
        } else {
            "cpu (f32)"
        }
        .to_string(),
        engine_note: backend_note(engine),
        calibrated: study.calibrated.clone(),
        geometry: written["geometry"].clone(),
        parameters: written,
        definitions: Named(
            definitions(study)
                .into_iter()
                .map(|(k, v)| (k.to_string(), v))
                .collect(),
        ),
        controllers: Named(
            ordered(results)
                .into_iter()
                .map(|r| (r.controller.name.clone(), r.metrics.clone()))
                .collect(),
        ),
        paper: study.paper.clone(),
        comparison,
        calibration: None,
        verdict: crate::analysis::verdict::of_paper(None),
        classical_margins: crate::analysis::margins::nominal(study),
        coupling_gap: None,
    }
}

/// The header and body cells of the comparison table, as strings.
pub(crate) fn table_cells(study: &Study, results: &[ControllerResult]) -> (Vec<String>, Vec<Vec<String>>) {
    let cols = columns(study, results);
    let paper = study.paper.is_some();
    let mut header = vec!["metric".to_string()];
    for c in &cols {
        let label = c.result.controller.label();
        if paper && c.paper_law.is_some() {
            header.push(format!("{label} paper"));
        }
        header.push(format!("{label} sim"));
    }
    let rows = comparison_rows(study, results)
        .into_iter()
        .map(|row| {
            let unit = if row.unit == "ratio" {
                String::new()
            } else {
                format!(" ({})", row.unit)
            };
            let mut cells = vec![format!("{}{unit}", row.label)];
            for (col, c) in cols.iter().zip(&row.cells) {
                if paper && col.paper_law.is_some() {
                    cells.push(fmt_opt(c.paper, row.decimals));
                }
                cells.push(fmt_opt(c.sim, row.decimals));
            }
            cells
        })
        .collect();
    (header, rows)
}

/// The paper-vs-simulation comparison as a plain-text table for the terminal.
pub fn comparison_table(study: &Study, results: &[ControllerResult]) -> String {
    let (header, rows) = table_cells(study, results);
    let width = |s: &str| s.chars().count();
    let mut widths: Vec<usize> = header.iter().map(|h| width(h)).collect();
    for r in &rows {
        for (w, c) in widths.iter_mut().zip(r) {
            *w = (*w).max(width(c));
        }
    }
    let line = |cells: &[String]| {
        let mut s = String::new();
        for (i, (c, w)) in cells.iter().zip(&widths).enumerate() {
            let pad = " ".repeat(w - width(c));
            if i == 0 {
                s.push_str(&format!("{c}{pad}"));
            } else {
                s.push_str(&format!(" | {pad}{c}"));
            }
        }
        s.push('\n');
        s
    };
    let title = if study.paper.is_some() {
        format!("Paper vs simulation, study \"{}\"", study.name)
    } else {
        format!(
            "Simulation, study \"{}\" (no [paper] figures to compare with)",
            study.name
        )
    };
    let mut out = format!("{title}\n");
    out.push_str(&line(&header));
    let rule: Vec<String> = widths.iter().map(|w| "-".repeat(*w)).collect();
    out.push_str(&rule.join("-+-"));
    out.push('\n');
    for r in &rows {
        out.push_str(&line(r));
    }
    if study.paper.is_some() {
        out.push_str(&focus_note(study));
        out.push('\n');
    }
    out.push_str(&ratio_note(study));
    out.push('\n');
    if let Some(l) = calibration_line(study, " (see report.html)") {
        out.push_str(&l);
        out.push('\n');
    }
    out
}
