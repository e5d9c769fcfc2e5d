//! The report page, `report.html`: one self-contained file (inline CSS, figures as
//! base64 PNG data URIs) with the comparison, the figures, per-controller tables,
//! the definitions of the metrics and every parameter of the study.

use super::figures::Figure;
use super::html::{document, esc, flatten, img, is_calibrated, CALIBRATION_BADGE};
use super::summary::{
    backend_note, calibration_line, comparison_rows, definitions, fmt_num, fmt_opt, focus_note, ratio_note,
    relative_difference, table_cells,
};
use super::{ordered, ControllerResult};
use crate::kernel::metrics::RunMetrics;
use crate::study::Study;
use serde_json::Value;
use std::fmt::Write as _;

fn td_num(s: &str) -> String {
    format!("<td class=\"num\">{}</td>", esc(s))
}

fn comparison_html(study: &Study, results: &[ControllerResult]) -> String {
    let (header, rows) = table_cells(study, results);
    let mut h = String::from("<table class=\"comparison\">\n<tr>");
    for c in &header {
        let _ = write!(h, "<th>{}</th>", esc(c));
    }
    let cols = super::summary::columns(study, results);
    if study.paper.is_some() {
        for c in cols.iter().filter(|c| c.paper_law.is_some()) {
            let _ = write!(h, "<th>{} sim − paper</th>", esc(&c.result.controller.label()));
        }
    }
    h.push_str("</tr>\n");
    let rel = |v: Option<f64>| v.map_or_else(|| "—".to_string(), |r| format!("{:+.1} %", 100.0 * r));
    for (cells, row) in rows.iter().zip(comparison_rows(study, results)) {
        h.push_str("<tr>");
        for (i, c) in cells.iter().enumerate() {
            if i == 0 {
                let _ = write!(h, "<td>{}</td>", esc(c));
            } else {
                h.push_str(&td_num(c));
            }
        }
        if study.paper.is_some() {
            for (col, c) in cols.iter().zip(&row.cells) {
                if col.paper_law.is_some() {
                    h.push_str(&td_num(&rel(relative_difference(*c))));
                }
            }
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n");
    if study.paper.is_some() {
        let _ = writeln!(h, "<p class=\"note\">{}</p>", esc(&focus_note(study)));
    }
    let _ = writeln!(h, "<p class=\"note\">{}</p>", esc(&ratio_note(study)));
    if let Some(l) = calibration_line(study, "") {
        let _ = writeln!(
            h,
            "<p class=\"note\">{CALIBRATION_BADGE} {} <a href=\"#model\">Model and calibration</a> says which.</p>",
            esc(&l)
        );
    }
    h
}

fn parameters_html(study: &Study) -> String {
    let raw = study.written_json();
    let n = study.calibrated.len();
    let mut h = String::new();
    if n > 0 && study.paper.is_some() {
        let _ = writeln!(
            h,
            "<p class=\"note\">Rows marked {CALIBRATION_BADGE} (highlighted) are calibrations: {} value{} fitted so that the nominal runs land near the paper's headline figures, not sourced from the paper or the vendor, nor chosen independently (the study's <code>study.calibrated</code> list). Agreement with the paper on the figures they were fitted to is by construction; see “Model and calibration”.</p>",
            n,
            if n == 1 { "" } else { "s" }
        );
    } else if n > 0 {
        let _ = writeln!(
            h,
            "<p class=\"note\">Rows marked {CALIBRATION_BADGE} (highlighted) are calibrations: {} value{} fitted rather than measured or sourced (the study's <code>study.calibrated</code> list); see “Model and calibration”.</p>",
            n,
            if n == 1 { "" } else { "s" }
        );
    }
    h.push_str("<table class=\"parameters\">\n<tr><th>section</th><th>key (unit in the name)</th><th>value</th></tr>\n");
    if let Value::Object(sections) = &raw {
        for (section, body) in sections {
            let mut leaves = Vec::new();
            flatten("", body, &mut leaves);
            for (key, value) in leaves {
                let field = if key.is_empty() {
                    section.clone()
                } else {
                    format!("{section}.{key}")
                };
                let calibrated = is_calibrated(study, &field);
                let _ = writeln!(
                    h,
                    "<tr{}><td>[{}]</td><td class=\"key\">{}{}</td><td class=\"value\">{}</td></tr>",
                    if calibrated { " class=\"calibrated\"" } else { "" },
                    esc(section),
                    esc(if key.is_empty() { "—" } else { &key }),
                    if calibrated { CALIBRATION_BADGE } else { "" },
                    esc(&value)
                );
            }
        }
    }
    h.push_str("</table>\n");
    h
}

fn legs_html(m: &RunMetrics) -> String {
    let mut h = String::from(
        "<table>\n<tr><th>leg</th><th>max |e| (mm)</th><th>RMS e (mm)</th><th>max e (mm)</th><th>min e (mm)</th>\
         <th>mean power (W)</th><th>max power (W)</th><th>end-stop contacts</th><th>saturated fraction</th></tr>\n",
    );
    for l in &m.legs {
        let _ = writeln!(
            h,
            "<tr><td>l{}</td>{}{}{}{}{}{}{}{}</tr>",
            l.leg,
            td_num(&fmt_num(l.max_abs_error_mm, 3)),
            td_num(&fmt_num(l.rms_error_mm, 3)),
            td_num(&fmt_num(l.max_error_mm, 3)),
            td_num(&fmt_num(l.min_error_mm, 3)),
            td_num(&fmt_num(l.mean_power_w, 3)),
            td_num(&fmt_num(l.max_power_w, 3)),
            td_num(&l.end_stop_contacts.to_string()),
            td_num(&fmt_num(l.saturated_fraction, 4)),
        );
    }
    h.push_str("</table>\n");
    h
}

fn pose_html(results: &[&ControllerResult]) -> String {
    let mut h = String::from("<table>\n<tr><th>coordinate</th>");
    for r in results {
        let _ = write!(
            h,
            "<th>{0} max |error|</th><th>{0} RMS error</th>",
            r.controller.label()
        );
    }
    h.push_str("</tr>\n");
    let names = ["x (mm)", "y (mm)", "z (mm)", "α (deg)", "β (deg)", "γ (deg)"];
    for (c, name) in names.iter().enumerate() {
        let _ = write!(h, "<tr><td>{}</td>", esc(name));
        for r in results {
            h.push_str(&td_num(&fmt_num(r.metrics.max_pose_error.to_array()[c], 4)));
            h.push_str(&td_num(&fmt_num(r.metrics.rms_pose_error.to_array()[c], 4)));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n");
    h
}

fn run_stats_html(results: &[&ControllerResult]) -> String {
    let mut h = String::from("<table>\n<tr><th>quantity</th>");
    for r in results {
        let _ = write!(h, "<th>{}</th>", r.controller.label());
    }
    h.push_str("</tr>\n");
    type Stat = fn(&RunMetrics) -> String;
    let stats: [(&str, Stat); 16] = [
        ("chattering: mean |Δd_c| per control step", |m| {
            fmt_num(m.chattering.mean_abs_duty_change_per_step, 5)
        }),
        ("chattering: duty sign reversals per second per leg", |m| {
            fmt_num(m.chattering.duty_sign_reversals_per_s, 2)
        }),
        ("sliding: mean |s| (mm/s)", |m| {
            fmt_opt(m.sliding.map(|s| s.mean_abs_s_mm_s), 4)
        }),
        ("sliding: RMS s (mm/s)", |m| {
            fmt_opt(m.sliding.map(|s| s.rms_s_mm_s), 4)
        }),
        ("sliding: max |s| (mm/s)", |m| {
            fmt_opt(m.sliding.map(|s| s.max_abs_s_mm_s), 4)
        }),
        ("most positive leg error (mm)", |m| fmt_num(m.max_leg_error_mm, 3)),
        ("most negative leg error (mm)", |m| fmt_num(m.min_leg_error_mm, 3)),
        ("peak total power (W)", |m| fmt_num(m.peak_total_power_w, 2)),
        ("focus yield (fraction of frames)", |m| fmt_num(m.focus_yield, 4)),
        ("duration (s)", |m| fmt_num(m.duration_s, 3)),
        ("control steps", |m| m.control_steps.to_string()),
        ("50 Hz frames", |m| m.frames.to_string()),
        ("forward-kinematics failures", |m| m.fk_failures.to_string()),
        ("end-stop contacts (all legs)", |m| {
            m.end_stop_contacts.to_string()
        }),
        ("diverged", |m| if m.diverged { "yes" } else { "no" }.into()),
        ("average accumulated absolute error (mm)", |m| {
            fmt_num(m.mean_abs_error_sum_mm, 3)
        }),
    ];
    for (name, f) in stats {
        let _ = write!(h, "<tr><td>{}</td>", esc(name));
        for r in results {
            h.push_str(&td_num(&f(&r.metrics)));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n");
    h
}

fn warnings(results: &[&ControllerResult]) -> Vec<String> {
    let mut w = Vec::new();
    for r in results {
        let m = &r.metrics;
        let l = r.controller.label();
        if m.diverged {
            w.push(format!(
                "The {l} run diverged and stopped after {} s; its metrics cover only that part.",
                fmt_num(m.duration_s, 3)
            ));
        }
        if m.fk_failures > 0 {
            w.push(format!(
                "The {l} run had {} frames whose pose could not be computed (counted out of focus).",
                m.fk_failures
            ));
        }
        if m.end_stop_contacts > 0 {
            w.push(format!(
                "The {l} run hit the actuators' end stops {} times.",
                m.end_stop_contacts
            ));
        }
    }
    w
}

/// The whole page. `pngs[i]` holds the bytes of `figs[i]`'s PNG; `margins` is the
/// "Classical margins" section, figures included ([`super::margins::html`]).
pub(crate) fn render(
    study: &Study,
    results: &[ControllerResult],
    engine: &str,
    figs: &[Figure],
    pngs: &[Vec<u8>],
    calibration: Option<&crate::analysis::calibration::Calibration>,
    margins: &str,
) -> String {
    let runs = ordered(results);
    let mut h = String::new();
    let _ = writeln!(
        h,
        "<h1>Stewart platform leg control: PI vs sliding mode — study “{}”</h1>",
        esc(&study.name)
    );
    let label = |name: &str| {
        results
            .iter()
            .find(|r| r.controller.name == name)
            .map_or_else(|| name.to_string(), |r| r.controller.label())
    };
    let verdict = crate::analysis::verdict::of_paper(calibration);
    let note = if calibration.is_some() {
        "Each target, with how it is judged, is in “The paper's targets” below."
    } else {
        "The study has no [paper] figures, so there are no calibration targets to meet."
    };
    h.push_str(&super::verdict::html(&verdict, &label, &[note.to_string()]));
    if !study.description.is_empty() {
        let _ = writeln!(h, "<p class=\"meta\">{}</p>", esc(&study.description));
    }
    let _ = writeln!(
        h,
        "<p class=\"meta\">Study file: <code>{}</code></p>",
        esc(&study.source.display().to_string())
    );
    let _ = writeln!(
        h,
        "<p class=\"meta\">Controllers: {}. Written by hexrobust {}.</p>",
        runs.iter()
            .map(|r| r.controller.label())
            .collect::<Vec<_>>()
            .join(", "),
        env!("CARGO_PKG_VERSION")
    );
    let warns = warnings(&runs);
    if !warns.is_empty() {
        h.push_str("<div class=\"warn\">\n");
        for w in warns {
            let _ = writeln!(h, "<p>{}</p>", esc(&w));
        }
        h.push_str("</div>\n");
    }

    let title = if study.paper.is_some() {
        "Paper vs simulation"
    } else {
        "Headline figures"
    };
    let _ = writeln!(h, "<h2>{title}</h2>");
    h.push_str(&comparison_html(study, results));
    if let Some(c) = calibration {
        h.push_str(&super::calibration::html(c, &study.notices));
    }
    h.push_str(&super::model::model_html(study, results));

    h.push_str("<h2 id=\"figures\">Figures</h2>\n");
    for (fig, png) in figs.iter().zip(pngs) {
        let _ = writeln!(
            h,
            "<figure id=\"fig-{name}\">\n{img}\n\
             <figcaption><b>{number}.</b> {caption} <a href=\"{svg}\">SVG</a></figcaption>\n</figure>",
            name = esc(&fig.name),
            img = img(png, fig.size(), &format!("{}: {}", fig.number, fig.title)),
            number = esc(&fig.number),
            caption = esc(&fig.caption),
            svg = esc(&fig.svg().to_string_lossy().replace('\\', "/")),
        );
    }

    h.push_str("<h2>Per-leg metrics</h2>\n");
    for r in &runs {
        let _ = writeln!(h, "<h3>{}</h3>", r.controller.label());
        h.push_str(&legs_html(&r.metrics));
    }
    h.push_str("<h2>Pose error (50 Hz frames)</h2>\n");
    h.push_str(&pose_html(&runs));
    h.push_str("<h2>Chattering, sliding variable and run statistics</h2>\n");
    h.push_str(&run_stats_html(&runs));
    h.push_str(margins);

    h.push_str("<h2>Definitions</h2>\n<dl>\n");
    for (k, v) in definitions(study) {
        let _ = writeln!(h, "<dt>{}</dt><dd>{}</dd>", esc(&k.replace('_', " ")), esc(&v));
    }
    h.push_str("</dl>\n");

    h.push_str("<h2>Parameters</h2>\n<p class=\"note\">The validated study, every section and key; units are in the key names.</p>\n");
    h.push_str(&parameters_html(study));
    h.push_str("<h2 id=\"implementation\">Implementation notes</h2>\n");
    let _ = writeln!(
        h,
        "<p class=\"meta\" id=\"backend\">Backend: {}</p>",
        esc(&backend_note(engine))
    );
    document(&format!("hexrobust report: {}", study.name), &h)
}
