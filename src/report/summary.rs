//! `summary.json` and the paper-vs-simulation comparison: the rows of the comparison
//! (shared by the JSON, the terminal table and the HTML page), the definitions of the
//! metrics, and number formatting.

use super::{find, ordered, ControllerResult, CPU_ENGINE};
use crate::model::controller::Law;
use crate::study::Study;
use serde_json::{json, Map, Value};

/// A paper value and a simulated one.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Cell {
    pub paper: Option<f64>,
    pub sim: Option<f64>,
}

/// One metric of the comparison, for PI and for SMC.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct ComparisonRow {
    /// Machine name (a `RunMetrics` field where there is one).
    pub key: &'static str,
    /// What a reader sees.
    pub label: String,
    pub unit: &'static str,
    /// Decimals shown.
    pub decimals: usize,
    pub pi: Cell,
    pub smc: Cell,
    /// True when the row compares the two controllers (shown in the SMC columns).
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
/// section or the paper gives no number; simulated values are `None` where a
/// controller was not run.
pub(crate) fn comparison_rows(study: &Study, results: &[ControllerResult]) -> Vec<ComparisonRow> {
    let sim = |kind: Law, f: fn(&crate::kernel::metrics::RunMetrics) -> f64| {
        find(results, kind).map(|r| f(&r.metrics))
    };
    let p = study.paper.as_ref();
    let cell = |kind, paper: Option<f64>, f| Cell {
        paper,
        sim: sim(kind, f),
    };
    use Law::{Pi, Smc};
    let mut rows = vec![
        ComparisonRow {
            key: "mean_abs_error_sum_mm",
            label: "average accumulated absolute error".into(),
            unit: "mm",
            decimals: 2,
            pi: cell(Pi, p.map(|p| p.pi_mean_abs_error_sum_mm), |m| {
                m.mean_abs_error_sum_mm
            }),
            smc: cell(Smc, p.map(|p| p.smc_mean_abs_error_sum_mm), |m| {
                m.mean_abs_error_sum_mm
            }),
            ratio: false,
        },
        ComparisonRow {
            key: "peak_leg_error_mm",
            label: "peak leg error".into(),
            unit: "mm",
            decimals: 2,
            pi: cell(Pi, p.map(|p| p.pi_peak_leg_error_mm), |m| m.peak_leg_error_mm),
            smc: cell(Smc, p.map(|p| p.smc_peak_leg_error_mm), |m| m.peak_leg_error_mm),
            ratio: false,
        },
        ComparisonRow {
            key: "mean_power_w",
            label: "average total power".into(),
            unit: "W",
            decimals: 2,
            pi: cell(Pi, p.map(|p| p.pi_mean_power_w), |m| m.mean_power_w),
            smc: cell(Smc, p.map(|p| p.smc_mean_power_w), |m| m.mean_power_w),
            ratio: false,
        },
        ComparisonRow {
            key: "focus_yield",
            label: format!("focus yield (|z error| ≤ {} mm)", study.focus_tol_mm),
            unit: "fraction",
            decimals: 3,
            pi: cell(Pi, None, |m| m.focus_yield),
            smc: cell(Smc, None, |m| m.focus_yield),
            ratio: false,
        },
    ];
    let e = |kind| sim(kind, |m| m.mean_abs_error_sum_mm);
    rows.push(ComparisonRow {
        key: "error_ratio_pi_over_smc",
        label: "error ratio PI / SMC".into(),
        unit: "ratio",
        decimals: 2,
        pi: Cell::default(),
        smc: Cell {
            paper: p.map(|p| p.pi_mean_abs_error_sum_mm / p.smc_mean_abs_error_sum_mm),
            sim: e(Pi).zip(e(Smc)).map(|(a, b)| a / b),
        },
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
/// to `see` (e.g. " (see report.html)"); `None` where the study marks none.
pub(crate) fn calibration_line(study: &Study, see: &str) -> Option<String> {
    let n = study.calibrated.len();
    (n > 0).then(|| {
        format!(
            "Calibrated to the paper's figures: {n} parameter{}{see}; the simulated figures are a calibration, not a prediction.",
            if n == 1 { "" } else { "s" }
        )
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

/// summary.json's content, for metrics computed by the CPU ([`CPU_ENGINE`]).
pub fn summary_json(study: &Study, results: &[ControllerResult]) -> Value {
    summary_json_with(study, results, CPU_ENGINE)
}

/// summary.json's content, for metrics computed by the backend `engine`.
pub fn summary_json_with(study: &Study, results: &[ControllerResult], engine: &str) -> Value {
    let to = |v: Result<Value, serde_json::Error>| v.unwrap_or(Value::Null);
    let mut root = Map::new();
    root.insert("study".into(), json!(study.name));
    root.insert("description".into(), json!(study.description));
    root.insert("source".into(), json!(study.source.display().to_string()));
    root.insert("engine".into(), json!(engine));
    root.insert(
        "figures_time_series_engine".into(),
        json!(if engine == CPU_ENGINE {
            CPU_ENGINE
        } else {
            "cpu (f32)"
        }),
    );
    root.insert("engine_note".into(), json!(backend_note(engine)));
    root.insert("calibrated".into(), json!(study.calibrated));
    root.insert("geometry".into(), study.written_json()["geometry"].clone());
    root.insert("parameters".into(), study.written_json());
    root.insert(
        "definitions".into(),
        Value::Object(
            definitions(study)
                .into_iter()
                .map(|(k, v)| (k.to_string(), Value::String(v)))
                .collect(),
        ),
    );
    let controllers: Map<String, Value> = ordered(results)
        .into_iter()
        .map(|r| (r.controller.name.clone(), to(serde_json::to_value(&r.metrics))))
        .collect();
    root.insert("controllers".into(), Value::Object(controllers));
    if let Some(paper) = &study.paper {
        root.insert("paper".into(), to(serde_json::to_value(paper)));
        let mut rows = Vec::new();
        for row in comparison_rows(study, results) {
            let cells: Vec<(&str, Cell)> = if row.ratio {
                vec![("pi/smc", row.smc)]
            } else {
                vec![(Law::Pi.name(), row.pi), (Law::Smc.name(), row.smc)]
            };
            for (controller, c) in cells {
                rows.push(json!({
                    "metric": row.key,
                    "label": row.label,
                    "unit": row.unit,
                    "controller": controller,
                    "paper": c.paper,
                    "simulation": c.sim,
                    "relative_difference": relative_difference(c),
                }));
            }
        }
        root.insert("comparison".into(), Value::Array(rows));
    }
    Value::Object(root)
}

/// The header and body cells of the comparison table, as strings.
pub(crate) fn table_cells(study: &Study, results: &[ControllerResult]) -> (Vec<String>, Vec<Vec<String>>) {
    let paper = study.paper.is_some();
    let mut header = vec!["metric".to_string()];
    for k in Law::PI_SMC {
        if paper {
            header.push(format!("{} paper", k.label()));
        }
        header.push(format!("{} sim", k.label()));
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
            for c in [row.pi, row.smc] {
                if paper {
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
