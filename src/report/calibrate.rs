//! The calibration report ([`crate::analysis::calibrate`]): `calibration.json` (the
//! [`CalibrationResult`] with its provenance), `structures.csv`, `parameters.csv`,
//! `targets.csv`, `pairs.csv`, `sensitivity.csv`, two figures (the targets met per
//! structure; the sensitivity matrix as a heat map) and `report.html`, every number
//! read from the result. [`write`] fills a staged report directory; [`table`] is the
//! terminal's summary.

use super::chart::{figure_html, render, sig, Axis, Cell, Chart, Interval, Mark, McFigure, Scale};
use super::html::esc;
use super::writer::Plan;
use super::{io_error, ReportError, Staging, FIGURES_DIR, REPORT_HTML};
use crate::analysis::calibrate::{CalibrationResult, SensitivityMatrix, StructureFit, TARGETS};
use crate::study::Study;
use plotters::style::RGBColor;
use std::fmt::Write as _;
use std::path::Path;

pub const CALIBRATION_JSON: &str = "calibration.json";
pub const STRUCTURES_CSV: &str = "structures.csv";
pub const PARAMETERS_CSV: &str = "parameters.csv";
pub const TARGETS_CSV: &str = "targets.csv";
pub const PAIRS_CSV: &str = "pairs.csv";
pub const SENSITIVITY_CSV: &str = "sensitivity.csv";

const MET_COLOR: RGBColor = RGBColor(31, 80, 160);

/// The names the report writes at the top of its directory.
pub fn plan() -> Plan {
    let s = |v: &[&str]| v.iter().map(|s| s.to_string()).collect();
    Plan {
        files: s(&[
            REPORT_HTML,
            CALIBRATION_JSON,
            STRUCTURES_CSV,
            PARAMETERS_CSV,
            TARGETS_CSV,
            PAIRS_CSV,
            SENSITIVITY_CSV,
        ]),
        dirs: s(&[FIGURES_DIR]),
        dir_prefixes: Vec::new(),
    }
}

/// A CSV field: quoted when it holds a comma, a quote or a line break.
fn field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        String::new()
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(String::new, num)
}

fn csv(rows: &[Vec<String>]) -> String {
    let mut out = String::new();
    for r in rows {
        out.push_str(&r.iter().map(|c| field(c)).collect::<Vec<_>>().join(","));
        out.push('\n');
    }
    out
}

fn structures_csv(r: &CalibrationResult) -> String {
    let mut rows = vec![vec![
        "structure".to_string(),
        "label".into(),
        "plant".into(),
        "targets_met_count".into(),
        "targets_count".into(),
        "objective".into(),
        "feasible".into(),
        "evaluations_count".into(),
        "missed".into(),
    ]];
    for f in &r.structures {
        rows.push(vec![
            f.structure.clone(),
            f.label.clone(),
            format!("{:?}", f.plant).to_lowercase(),
            f.met_count.to_string(),
            f.of_count.to_string(),
            num(f.objective),
            f.feasible.to_string(),
            f.evaluations_count.to_string(),
            f.missed.join("; "),
        ]);
    }
    for s in &r.skipped {
        rows.push(vec![
            s.structure.clone(),
            s.structure.clone(),
            String::new(),
            String::new(),
            String::new(),
            String::new(),
            "false".into(),
            "0".into(),
            s.why.clone(),
        ]);
    }
    csv(&rows)
}

fn parameters_csv(r: &CalibrationResult) -> String {
    let mut rows = vec![[
        "label",
        "parameter",
        "unit",
        "value",
        "study_value",
        "lo",
        "hi",
        "log_scaled",
        "at_bound",
        "source",
    ]
    .map(String::from)
    .to_vec()];
    for f in &r.structures {
        for p in &f.parameters {
            rows.push(vec![
                f.label.clone(),
                p.parameter.clone(),
                p.unit.clone(),
                num(p.value),
                opt(p.study_value),
                num(p.lo),
                num(p.hi),
                p.log_scaled.to_string(),
                p.at_bound.clone().unwrap_or_default(),
                p.source.clone(),
            ]);
        }
    }
    csv(&rows)
}

fn targets_csv(r: &CalibrationResult) -> String {
    let mut rows = vec![[
        "label",
        "target_id",
        "target",
        "paper",
        "model",
        "met",
        "figure",
        "figure_unit",
        "weighted_term",
    ]
    .map(String::from)
    .to_vec()];
    for f in &r.structures {
        for t in &f.targets {
            rows.push(vec![
                f.label.clone(),
                t.id.clone(),
                t.target.clone(),
                t.paper.clone(),
                t.model.clone(),
                t.met.to_string(),
                num(t.figure),
                t.figure_unit.clone(),
                num(t.weighted_term),
            ]);
        }
    }
    csv(&rows)
}

/// How two targets relate over the evaluated points.
fn relation(r: &CalibrationResult, a: usize, b: usize) -> &'static str {
    let c = &r.compatibility;
    if c.met_alone_count[a] == 0 || c.met_alone_count[b] == 0 {
        "never met (one of them)"
    } else if c.met_together_count[a][b] > 0 {
        "met together"
    } else {
        "trade off"
    }
}

fn pairs_csv(r: &CalibrationResult) -> String {
    let mut rows = vec![[
        "target_a",
        "target_b",
        "points_meeting_a_count",
        "points_meeting_b_count",
        "points_meeting_both_count",
        "relation",
    ]
    .map(String::from)
    .to_vec()];
    let c = &r.compatibility;
    for a in 0..TARGETS.len() {
        for b in a + 1..TARGETS.len() {
            rows.push(vec![
                TARGETS[a].0.into(),
                TARGETS[b].0.into(),
                c.met_alone_count[a].to_string(),
                c.met_alone_count[b].to_string(),
                c.met_together_count[a][b].to_string(),
                relation(r, a, b).into(),
            ]);
        }
    }
    csv(&rows)
}

fn sensitivity_csv(s: &SensitivityMatrix) -> String {
    let mut rows = vec![[
        "structure",
        "parameter",
        "minus_step",
        "plus_step",
        "target_id",
        "target_unit",
        "at_best",
        "minus_change",
        "plus_change",
    ]
    .map(String::from)
    .to_vec()];
    for (i, p) in s.parameters.iter().enumerate() {
        for (k, t) in s.targets.iter().enumerate() {
            rows.push(vec![
                s.structure.clone(),
                p.clone(),
                num(s.minus_step[i]),
                num(s.plus_step[i]),
                t.clone(),
                s.target_units[k].clone(),
                num(s.at_best[k]),
                opt(s.minus_change[i][k]),
                opt(s.plus_change[i][k]),
            ]);
        }
    }
    csv(&rows)
}

/// The targets met by each structure's best point, as bars.
fn met_figure(r: &CalibrationResult) -> McFigure {
    let n = r.structures.len();
    let names: Vec<String> = r.structures.iter().map(|f| f.label.clone()).collect();
    let items = r
        .structures
        .iter()
        .enumerate()
        .map(|(i, f)| Interval {
            y: (n - 1 - i) as f64,
            lo: 0.0,
            hi: f.met_count as f64,
            value: f.met_count as f64,
            note: format!(
                "{} of {} (objective {})",
                f.met_count,
                f.of_count,
                sig(f.objective)
            ),
        })
        .collect();
    McFigure {
        name: "targets_met".into(),
        title: "Paper targets met at each structure's best point".into(),
        caption: format!(
            "The number of the paper's ten targets met at the best point each model structure's fit found (bar from 0 to the count, labelled with the count and the objective), within the physical ranges; seed {}, {} evaluations per restart, {} restarts. The study as written meets {} of 10.",
            r.seed, r.evaluations_per_restart, r.restarts, r.as_written_met_count
        ),
        charts: vec![Chart {
            title: String::new(),
            x: Axis::counts("paper targets met (count of 10)", (0.0, 10.5)),
            y: Axis {
                label: "model structure".into(),
                lo: -0.6,
                hi: n as f64 - 0.4,
                scale: Scale::Categories(names),
            },
            marks: vec![Mark::Intervals {
                label: "targets met".into(),
                color: MET_COLOR,
                items,
            }],
        }],
        cols: 1,
        height: (200 + 56 * n as u32).clamp(320, 1400),
    }
}

/// The scale each target's change is read against: the paper's value, or the
/// allowance of a qualitative fact.
fn target_scale(k: usize) -> f64 {
    match k {
        0 => 3.45,
        1 => 0.78,
        2 => 9.41,
        3 => 9.62,
        7 => 2.0,
        8 => 1.5,
        9 => 0.5,
        // the PI-minus-SMC differences and upper − |lower|: read against 1 mm
        _ => 1.0,
    }
}

/// The sensitivity matrix as a heat map: parameters down, targets across.
fn sensitivity_figure(s: &SensitivityMatrix) -> McFigure {
    let np = s.parameters.len();
    let mut cells = Vec::new();
    for (i, _) in s.parameters.iter().enumerate() {
        for k in 0..s.targets.len() {
            let biggest = [s.minus_change[i][k], s.plus_change[i][k]]
                .iter()
                .flatten()
                .map(|v| v.abs())
                .fold(f64::NAN, f64::max);
            let y = (np - 1 - i) as f64;
            let x = (k + 1) as f64;
            cells.push(Cell {
                x: (x - 0.5, x + 0.5),
                y: (y - 0.5, y + 0.5),
                centre: (x, y),
                value: biggest / target_scale(k),
                text: s.plus_change[i][k].map_or("–".into(), |v| format!("{v:+.2}")),
            });
        }
    }
    let hi = cells
        .iter()
        .map(|c| c.value)
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        .max(1e-9);
    let legend: Vec<String> = TARGETS
        .iter()
        .enumerate()
        .map(|(k, t)| format!("{} {} ({})", k + 1, t.1, t.2))
        .collect();
    McFigure {
        name: "sensitivity".into(),
        title: format!("Sensitivity of the targets at the best point of {}", s.structure),
        caption: format!(
            "Each target's figure (columns 1–10: {}) moved by each fitted parameter (rows), one parameter at a time by {} % of its range up and down from the best point of {}. The number in a cell is the figure's change for the move up, in the target's unit; the colour is the larger change of the two moves divided by the target's scale (the paper's value for the numeric targets, 1 mm for the PI − SMC differences and upper − |lower|): 1 means a change as large as the target itself. A dash: the moved point is infeasible.",
            legend.join("; "),
            100.0 * s.fraction_of_range,
            s.structure
        ),
        charts: vec![Chart {
            title: String::new(),
            x: Axis::counts("target (number, see the caption)", (0.5, TARGETS.len() as f64 + 0.5)),
            y: Axis {
                label: "parameter".into(),
                lo: -0.5,
                hi: np as f64 - 0.5,
                scale: Scale::Categories(s.parameters.clone()),
            },
            marks: vec![Mark::Cells {
                label: "largest |change| over the target's scale (fraction)".into(),
                cells,
                lo: 0.0,
                hi,
                log: false,
            }],
        }],
        cols: 1,
        height: (220 + 44 * np as u32).clamp(360, 1600),
    }
}

fn fit_html(f: &StructureFit) -> String {
    let mut h = format!(
        "<h3>{}</h3><p>{} — {} of {} targets met, objective {}{}.</p>\n",
        esc(&f.label),
        esc(&f.what),
        f.met_count,
        f.of_count,
        sig(f.objective),
        if f.feasible { "" } else { " (infeasible)" }
    );
    h.push_str("<table><tr><th>parameter</th><th>best</th><th>study's</th><th>range</th><th>source</th><th>on a bound</th></tr>\n");
    for p in &f.parameters {
        let _ = writeln!(
            h,
            "<tr><td class=\"key\">{}</td><td class=\"num\">{} {}</td><td class=\"num\">{}</td><td class=\"num\">[{}, {}]{}</td><td>{}</td><td>{}</td></tr>",
            esc(&p.parameter),
            sig(p.value),
            esc(&p.unit),
            p.study_value.map_or("—".into(), sig),
            sig(p.lo),
            sig(p.hi),
            if p.log_scaled { " (log)" } else { "" },
            esc(&p.source),
            p.at_bound.as_deref().map_or(String::new(), |b| format!("<b>{b}: the fit wants to leave the range</b>"))
        );
    }
    h.push_str("</table>\n<table><tr><th>target</th><th>paper</th><th>model</th><th>met</th><th>weighted term</th></tr>\n");
    for t in &f.targets {
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"num\">{}</td></tr>",
            esc(&t.target),
            esc(&t.paper),
            esc(&t.model),
            if t.met { "met" } else { "<b>missed</b>" },
            sig(t.weighted_term)
        );
    }
    h.push_str("</table>\n");
    h
}

fn page(study: &Study, r: &CalibrationResult, figs: &[McFigure], pngs: &[Vec<u8>]) -> String {
    let mut h = format!(
        "<h1>{}: calibration per model structure</h1>\
         <p>Each structure's free parameters fitted to the paper's ten targets by Nelder–Mead in the box of their physical ranges \
         ({} evaluations per restart, {} restarts: base's first from the study's values, every other structure's first from base's best point, each later restart round the best point so far, offset by the quasi-random points of seed {}). \
         The objective sums each numeric target's squared relative miss and each qualitative fact's squared normalised violation (0 where it holds). \
         The study as written meets {} of 10 (objective {}). Source: <code>{}</code>.</p>\n",
        esc(&study.name),
        r.evaluations_per_restart,
        r.restarts,
        r.seed,
        r.as_written_met_count,
        sig(r.as_written_objective),
        esc(&study.source.display().to_string()),
    );
    h.push_str("<h2>Structures</h2><table><tr><th>structure</th><th>targets met</th><th>objective</th><th>missed</th></tr>\n");
    for f in &r.structures {
        let _ = writeln!(
            h,
            "<tr><td class=\"key\">{}</td><td class=\"num\">{} of {}</td><td class=\"num\">{}</td><td>{}</td></tr>",
            esc(&f.label),
            f.met_count,
            f.of_count,
            sig(f.objective),
            esc(&f.missed.join("; "))
        );
    }
    for s in &r.skipped {
        let _ = writeln!(
            h,
            "<tr><td class=\"key\">{}</td><td colspan=\"3\">{}</td></tr>",
            esc(&s.structure),
            esc(&s.why)
        );
    }
    h.push_str("</table>\n");
    if let (Some(f), Some(png)) = (figs.first(), pngs.first()) {
        h.push_str(&figure_html(f, "1", png));
    }
    h.push_str("<h2>Which targets can be met together</h2>\n");
    let c = &r.compatibility;
    let _ = writeln!(
        h,
        "<p>Over the {} feasible points evaluated in every restart of every structure ({} infeasible points left out): the largest set of targets one point meets is {} ({}), at a point of {}.</p>",
        c.points_count,
        c.infeasible_points_count,
        c.largest_set.len(),
        esc(&c.largest_set.join(", ")),
        esc(c.largest_set_structure.as_deref().unwrap_or("—"))
    );
    h.push_str("<table><tr><th>points meeting both</th>");
    for k in 0..TARGETS.len() {
        let _ = write!(h, "<th>{}</th>", k + 1);
    }
    h.push_str("</tr>\n");
    for (a, t) in TARGETS.iter().enumerate() {
        let _ = write!(h, "<tr><td>{} {}</td>", a + 1, esc(t.1));
        for b in 0..TARGETS.len() {
            let rel = relation(r, a, b);
            let cell = c.met_together_count[a][b];
            let _ = write!(
                h,
                "<td class=\"num\" title=\"{rel}\">{}</td>",
                if a != b && rel == "trade off" {
                    "<b>0</b>".to_string()
                } else {
                    cell.to_string()
                }
            );
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n");
    if c.trade_offs.is_empty() {
        h.push_str("<p>No pair of targets, each met by some point, trades against the other.</p>\n");
    } else {
        let pairs: Vec<String> = c
            .trade_offs
            .iter()
            .map(|p| format!("{} with {}", p[0], p[1]))
            .collect();
        let _ = writeln!(
            h,
            "<p>Pairs each met by some point but never by the same one (they trade against each other): {}.</p>",
            esc(&pairs.join("; "))
        );
    }
    if let Some(s) = &r.sensitivity {
        let _ = writeln!(
            h,
            "<h2>Sensitivities at the best point of {}</h2>",
            esc(&s.structure)
        );
        if let (Some(f), Some(png)) = (figs.get(1), pngs.get(1)) {
            h.push_str(&figure_html(f, "2", png));
        }
    }
    h.push_str("<h2>Best points</h2>\n");
    for f in &r.structures {
        h.push_str(&fit_html(f));
    }
    let _ = writeln!(
        h,
        "<p class=\"note\">Every number is in <code>{CALIBRATION_JSON}</code>; the tables in <code>{STRUCTURES_CSV}</code>, <code>{PARAMETERS_CSV}</code>, <code>{TARGETS_CSV}</code>, <code>{PAIRS_CSV}</code> and <code>{SENSITIVITY_CSV}</code>.</p>"
    );
    super::html::document(&format!("{} — calibration", study.name), &h)
}

/// Writes the report of `result` into the staged directory `dir`.
pub fn write(dir: &Path, study: &Study, result: &CalibrationResult) -> Result<(), ReportError> {
    super::figures::ensure_font()?;
    let mut staging = Staging {
        dir: dir.to_path_buf(),
        files: Vec::new(),
    };
    let json = super::provenance::stamped_json(result, study)?;
    staging.write(Path::new(CALIBRATION_JSON), json.as_bytes())?;
    staging.write(Path::new(STRUCTURES_CSV), structures_csv(result).as_bytes())?;
    staging.write(Path::new(PARAMETERS_CSV), parameters_csv(result).as_bytes())?;
    staging.write(Path::new(TARGETS_CSV), targets_csv(result).as_bytes())?;
    staging.write(Path::new(PAIRS_CSV), pairs_csv(result).as_bytes())?;
    if let Some(s) = &result.sensitivity {
        staging.write(Path::new(SENSITIVITY_CSV), sensitivity_csv(s).as_bytes())?;
    }
    let fig_dir = dir.join(FIGURES_DIR);
    std::fs::create_dir_all(&fig_dir).map_err(io_error(&fig_dir))?;
    let mut figs = Vec::new();
    if !result.structures.is_empty() {
        figs.push(met_figure(result));
    }
    if let Some(s) = result.sensitivity.as_ref().filter(|s| !s.parameters.is_empty()) {
        figs.push(sensitivity_figure(s));
    }
    let mut pngs = Vec::with_capacity(figs.len());
    for f in &figs {
        pngs.push(render(f, &mut staging)?);
    }
    staging.write(
        Path::new(REPORT_HTML),
        page(study, result, &figs, &pngs).as_bytes(),
    )
}

/// The terminal's table: structure, targets met, objective, targets missed; the
/// skipped structures; parameters on a bound.
pub fn table(r: &CalibrationResult) -> String {
    let mut t = format!("{:<48} {:>7} {:>12}  missed\n", "structure", "met", "objective");
    let _ = writeln!(
        t,
        "{:<48} {:>7} {:>12}  (the study's own values)",
        "study as written",
        format!("{}/10", r.as_written_met_count),
        sig(r.as_written_objective)
    );
    for f in &r.structures {
        let missed: Vec<&str> = f
            .targets
            .iter()
            .filter(|x| !x.met)
            .map(|x| {
                TARGETS
                    .iter()
                    .find(|t| t.0 == x.id)
                    .map_or(x.id.as_str(), |t| t.1)
            })
            .collect();
        let _ = writeln!(
            t,
            "{:<48} {:>7} {:>12}  {}",
            f.label,
            format!("{}/{}", f.met_count, f.of_count),
            sig(f.objective),
            if f.feasible {
                if missed.is_empty() {
                    "none".to_string()
                } else {
                    missed.join(", ")
                }
            } else {
                "infeasible".into()
            }
        );
    }
    for s in &r.skipped {
        let _ = writeln!(t, "{:<48} {}", s.structure, s.why);
    }
    for f in &r.structures {
        for p in f.parameters.iter().filter(|p| p.at_bound.is_some()) {
            let _ = writeln!(
                t,
                "on a bound: {} {} = {} {} at its {} bound [{}, {}] ({})",
                f.label,
                p.parameter,
                sig(p.value),
                p.unit,
                p.at_bound.as_deref().unwrap_or(""),
                sig(p.lo),
                sig(p.hi),
                p.source
            );
        }
    }
    let c = &r.compatibility;
    let _ = write!(
        t,
        "largest set met together: {} of 10 ({}) by {}",
        c.largest_set.len(),
        c.largest_set.join(", "),
        c.largest_set_structure.as_deref().unwrap_or("-")
    );
    t
}
